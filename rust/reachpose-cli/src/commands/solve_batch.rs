//! `reachpose solve-batch`: many postures from a CSV file, as JSON Lines.
//!
//! The whole input is validated before anything is solved or written. Every row is
//! solved from the neutral posture, so an answer depends on its row only: the output is
//! the same whatever the order, the chunking or the number of threads. With `--follow`
//! the rows are the frames of one motion instead, solved in order on one thread, each
//! from the previous row's answer (`Solver::follow`).

use std::io::{BufWriter, Write};
use std::path::Path;
use std::time::{Duration, Instant};

use reachpose::{Model, Problem, Solution, Solver, Status};
use reachpose_export::HumanExport;

use crate::args::{SolveBatchArgs, Unit};
use crate::commands::{effector_index, solve_options};
use crate::csv_input::{BatchRow, parse_batch};
use crate::error::{CliError, CliResult};
use crate::export::{marked_targets, provenance, same_file};
use crate::model_source::load_model;
use crate::output::SolutionDocument;
use crate::output_file::{Outputs, ReplacingFile};

/// Rows solved between writes: bounds the memory held for answers on a large input
/// while giving every thread plenty of rows to balance.
const CHUNK_ROWS: usize = 4096;

pub fn run(args: &SolveBatchArgs) -> CliResult<()> {
    let input = args.input.display().to_string();
    let rows = read_rows(&args.input, args.unit)?;
    let model = load_model(&args.model.source)?;
    let problems = problems_for_rows(&model, &rows, &input)?;
    let options = solve_options(&args.solver);
    // What only the solver checks (a target beyond any reach) is bad input too, found
    // before any row is solved or written.
    for (row, problem) in rows.iter().zip(&problems) {
        reachpose::solve::check_problem(&model, problem, &options)
            .map_err(|e| CliError::bad_input(format!("{input} line {}: {e}", row.line)))?;
    }
    refuse_outputs_on_input(args)?;
    args.export
        .check(&model, args.output.as_deref().map(|p| ("--output", p)))?;
    let exporting = args.export.gltf.is_some() || args.export.usd.is_some();
    if exporting && rows.is_empty() {
        return Err(CliError::bad_input(format!(
            "{input}: no rows, so nothing to export (--gltf, --usd)"
        )));
    }

    let pool = worker_pool(args, rows.len())?;
    let mut sink = Sink::open(args.output.as_deref())?;
    let mut stats = Stats::default();
    let mut jumps = Jumps::default();
    let mut exported: Vec<Solution> = Vec::new();
    let mut path_solver = Solver::new(&model);
    let mut path = path_solver.follow(&problems, &options);
    for (chunk_rows, chunk_problems) in rows.chunks(CHUNK_ROWS).zip(problems.chunks(CHUNK_ROWS)) {
        let started = Instant::now();
        let solutions: Vec<_> = match &pool {
            Some(pool) => pool.install(|| reachpose::solve_batch(&model, chunk_problems, &options)),
            None => path.by_ref().take(chunk_problems.len()).collect(),
        };
        stats.solve_time += started.elapsed();
        for (row, solution) in chunk_rows.iter().zip(solutions) {
            // Every problem was checked above, so the core has nothing left to reject; if
            // it does, it is still the input's fault, and the line is known.
            let solution = solution
                .map_err(|e| CliError::bad_input(format!("{input} line {}: {e}", row.line)))?;
            stats.record(&solution);
            if args.follow {
                jumps.see(row.line, &solution.q);
            }
            let line = SolutionDocument::new(&model, options.solver, &solution).to_line()?;
            sink.write_line(&line)?;
            if exporting {
                exported.push(solution);
            }
        }
    }
    // The JSON Lines and the exports are replaced together, once all are written.
    let mut outputs = Outputs::new(args.export.force);
    sink.finish(&mut outputs)?;
    if exporting {
        // One keyframe per row, row k at k/24 s.
        let postures: Vec<Vec<f64>> = exported.iter().map(|s| s.q.clone()).collect();
        let targets = marked_targets(&problems);
        args.export.add_to(
            &mut outputs,
            &HumanExport {
                targets: &targets,
                body_posture: args.export.legs.into(),
                provenance: provenance(&model, options.solver, &exported),
                ..HumanExport::new(&model, &postures)
            },
        )?;
    }
    outputs.persist()?;
    if let Some(warning) = jumps.warning(&model) {
        crate::error::report(&warning);
    }
    crate::error::report(&stats.summary());
    Ok(())
}

/// A joint's largest turn (radians) between two rows of `--follow` that goes unreported,
/// as in the Blender bake: each row starts from the last, so the postures follow one local
/// optimum until it ends (a fold), and there the posture jumps however fine the rows.
const POSTURE_JUMP: f64 = 0.5;

/// The rows of `--follow` where some joint turned more than `POSTURE_JUMP` from the row
/// before.
#[derive(Default)]
struct Jumps {
    last: Option<Vec<f64>>,
    /// CSV lines of the rows that jumped.
    lines: Vec<usize>,
    /// The largest turn: (radians, DOF, CSV line).
    largest: Option<(f64, usize, usize)>,
}

impl Jumps {
    fn see(&mut self, line: usize, q: &[f64]) {
        if let Some(last) = &self.last {
            let (dof, turn) = last
                .iter()
                .zip(q)
                .map(|(a, b)| (a - b).abs())
                .enumerate()
                .fold(
                    (0, 0.0),
                    |best, (i, t)| if t > best.1 { (i, t) } else { best },
                );
            if turn > POSTURE_JUMP {
                self.lines.push(line);
                if self.largest.is_none_or(|(t, _, _)| turn > t) {
                    self.largest = Some((turn, dof, line));
                }
            }
        }
        self.last = Some(q.to_vec());
    }

    /// The line for stderr before the summary, if any row jumped.
    fn warning(&self, model: &Model) -> Option<String> {
        let (turn, dof, line) = self.largest?;
        let rows = match self.lines.len() {
            1 => "1 row".to_string(),
            n => format!("{n} rows"),
        };
        Some(format!(
            "warning: --follow: the posture jumps (a joint turns over {POSTURE_JUMP} rad) on \
             {rows}, first on line {}; by up to {turn:.2} rad ({} on line {line}): the local \
             optimum the rows followed ends there",
            self.lines[0],
            model.dofs()[dof].name
        ))
    }
}

/// The rows of the `--input` file, validated, in metres.
fn read_rows(path: &Path, unit: Unit) -> CliResult<Vec<BatchRow>> {
    let input = path.display();
    let bytes = std::fs::read(path)
        .map_err(|e| CliError::bad_input(format!("--input: cannot read {input}: {e}")))?;
    let text = String::from_utf8(bytes).map_err(|e| {
        let valid = &e.as_bytes()[..e.utf8_error().valid_up_to()];
        let line = 1 + valid.iter().filter(|&&b| b == b'\n').count();
        CliError::bad_input(format!("{input} line {line}: not UTF-8 text"))
    })?;
    parse_batch(&text, unit)
        .map_err(|e| CliError::bad_input(format!("{input} line {}: {}", e.line, e.reason)))
}

/// Refuses an output (`--output`, `--gltf`, `--usd`) on the `--input` file, which would
/// be replaced by the answers to it.
fn refuse_outputs_on_input(args: &SolveBatchArgs) -> CliResult<()> {
    for (flag, output) in [
        ("--output", &args.output),
        ("--gltf", &args.export.gltf),
        ("--usd", &args.export.usd),
    ] {
        if let Some(path) = output.as_deref().filter(|p| same_file(p, &args.input)) {
            return Err(CliError::bad_input(format!(
                "{flag}: {} is the --input file",
                path.display()
            )));
        }
    }
    Ok(())
}

/// The worker threads that solve independent rows; `None` with `--follow`, whose frames
/// of one motion are solved in order on this thread.
fn worker_pool(args: &SolveBatchArgs, row_count: usize) -> CliResult<Option<rayon::ThreadPool>> {
    if args.follow {
        return match args.threads {
            Some(threads) if threads > 1 => Err(CliError::bad_input(format!(
                "--follow solves the rows in order on one thread; --threads {threads} cannot \
                 be used with it (leave it out, or give 1)"
            ))),
            _ => Ok(None),
        };
    }
    rayon::ThreadPoolBuilder::new()
        // 0 lets rayon use every core; more threads than rows would only wait.
        .num_threads(
            args.threads
                .map_or(0, |t| usize::from(t).min(row_count.max(1))),
        )
        .build()
        .map(Some)
        .map_err(|e| CliError::internal(format!("cannot start worker threads: {e}")))
}

/// One problem per row; a hand the model lacks is an error on the first row using it.
fn problems_for_rows(model: &Model, rows: &[BatchRow], input: &str) -> CliResult<Vec<Problem>> {
    let mut right_index = None;
    let mut left_index = None;
    rows.iter()
        .map(|row| {
            let field = format!("{input} line {}", row.line);
            let mut problem = Problem::new();
            if let Some(point) = row.right {
                let index = cached_index(&mut right_index, model, "right_hand", &field)?;
                problem = problem.with_target(index, point);
            }
            if let Some(point) = row.left {
                let index = cached_index(&mut left_index, model, "left_hand", &field)?;
                problem = problem.with_target(index, point);
            }
            Ok(problem)
        })
        .collect()
}

fn cached_index(
    cache: &mut Option<usize>,
    model: &Model,
    name: &str,
    field: &str,
) -> CliResult<usize> {
    if let Some(index) = *cache {
        return Ok(index);
    }
    let index = effector_index(model, name, field)?;
    *cache = Some(index);
    Ok(index)
}

/// Counts and per-solve times for the summary line.
#[derive(Default)]
struct Stats {
    converged: usize,
    unreachable: usize,
    not_converged: usize,
    solve_times_us: Vec<f64>,
    /// Wall time of the solve phase only (not reading, writing or validating).
    solve_time: Duration,
}

impl Stats {
    fn record(&mut self, solution: &Solution) {
        match solution.status {
            Status::Converged => self.converged += 1,
            Status::Unreachable => self.unreachable += 1,
            Status::NotConverged => self.not_converged += 1,
        }
        self.solve_times_us.push(solution.solve_time_us);
    }

    fn summary(&mut self) -> String {
        let count = self.solve_times_us.len();
        self.solve_times_us.sort_by(f64::total_cmp);
        let seconds = self.solve_time.as_secs_f64();
        let throughput = if count > 0 && seconds > 0.0 {
            count as f64 / seconds
        } else {
            0.0
        };
        format!(
            "summary: count={count} converged={} unreachable={} not_converged={} \
             median_us={:.1} p99_us={:.1} throughput_per_s={:.1}",
            self.converged,
            self.unreachable,
            self.not_converged,
            median(&self.solve_times_us),
            nearest_rank(&self.solve_times_us, 0.99),
            throughput
        )
    }
}

/// The median of sorted values (0 when there are none).
fn median(sorted: &[f64]) -> f64 {
    match sorted.len() {
        0 => 0.0,
        n if n % 2 == 1 => sorted[n / 2],
        n => (sorted[n / 2 - 1] + sorted[n / 2]) / 2.0,
    }
}

/// The nearest-rank percentile of sorted values: the smallest value with at least a
/// fraction `p` of the values at or below it (0 when there are none).
fn nearest_rank(sorted: &[f64], p: f64) -> f64 {
    if sorted.is_empty() {
        return 0.0;
    }
    let rank = (p * sorted.len() as f64).ceil() as usize;
    sorted[rank.clamp(1, sorted.len()) - 1]
}

/// Where the JSON Lines go: stdout, or a file replaced only once complete.
enum Sink {
    Stdout(BufWriter<std::io::Stdout>),
    File(ReplacingFile),
}

impl Sink {
    fn open(output: Option<&Path>) -> CliResult<Sink> {
        match output {
            None => Ok(Sink::Stdout(BufWriter::new(std::io::stdout()))),
            Some(path) => Ok(Sink::File(ReplacingFile::create("--output", path, true)?)),
        }
    }

    fn write_line(&mut self, line: &str) -> CliResult<()> {
        match self {
            Sink::Stdout(w) => w
                .write_all(line.as_bytes())
                .and_then(|()| w.write_all(b"\n"))
                .map_err(|e| CliError::stdout_write(&e)),
            Sink::File(f) => {
                f.write_all(line.as_bytes())?;
                f.write_all(b"\n")
            }
        }
    }

    /// Flushes stdout, or adds the file to the `outputs` persisted together.
    fn finish(self, outputs: &mut Outputs) -> CliResult<()> {
        match self {
            Sink::Stdout(mut w) => w.flush().map_err(|e| CliError::stdout_write(&e)),
            Sink::File(f) => outputs.add_file(f),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn percentiles() {
        assert_eq!(median(&[]), 0.0);
        assert_eq!(median(&[1.0, 2.0, 9.0]), 2.0);
        assert_eq!(median(&[1.0, 2.0, 4.0, 9.0]), 3.0);
        let hundred: Vec<f64> = (1..=100).map(f64::from).collect();
        assert_eq!(nearest_rank(&hundred, 0.99), 99.0);
        assert_eq!(nearest_rank(&[5.0], 0.99), 5.0);
        assert_eq!(nearest_rank(&[], 0.99), 0.0);
    }
}
