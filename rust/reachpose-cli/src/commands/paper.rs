//! `reachpose paper`: the source paper's experiments (PAPER.md, "The experiments").
//!
//! Each of the three target sets is solved dual-arm (both hands) and single-arm (the
//! right hand only, the left arm free), as the paper does, and the shift of the shared
//! spine DOFs between the two answers is tabulated (the paper's Fig. 6).

use std::path::{Path, PathBuf};

use reachpose::paper::{PAPER_DUAL_ARM_SECONDS, PAPER_SINGLE_ARM_SECONDS, TARGET_SETS, TargetSet};
use reachpose::{Model, Problem, Solution, Solver, SolverKind};
use reachpose_export::HumanExport;

use crate::args::PaperArgs;
use crate::commands::{effector_index, solve_options};
use crate::error::{CliError, CliResult};
use crate::export::{check_exportable, export_failed, provenance};
use crate::model_source::load_model;
use crate::output::{Table, format_point, print_stdout};
use crate::output_file::{Outputs, check_writable};

struct Experiment {
    set: TargetSet,
    dual: Solution,
    single: Solution,
}

pub fn run(args: &PaperArgs) -> CliResult<()> {
    let model = load_model(&args.model.source)?;
    if let Some(directory) = &args.out {
        if directory.exists() && !directory.is_dir() {
            return Err(CliError::bad_input(format!(
                "--out: {} is not a directory",
                directory.display()
            )));
        }
        check_exportable(&model)?;
    }
    let right = effector_index(&model, "right_hand", "paper")?;
    let left = effector_index(&model, "left_hand", "paper")?;
    if let Some(directory) = &args.out {
        // Made before the solves, so that a directory that cannot be made or written is
        // bad input before the table.
        std::fs::create_dir_all(directory).map_err(|e| {
            CliError::bad_input(format!("--out: cannot create {}: {e}", directory.display()))
        })?;
        for path in output_paths(directory) {
            check_writable("--out", &path, args.force)?;
        }
    }
    let options = solve_options(&args.solver);
    let mut solver = Solver::new(&model);
    let mut solve = |problem: Problem| {
        solver
            .solve(&problem, &options)
            .map_err(|e| CliError::internal(format!("a paper target set was rejected: {e}")))
    };
    let mut experiments = Vec::with_capacity(TARGET_SETS.len());
    for set in TARGET_SETS {
        let dual = solve(set.problem(right, left))?;
        let single = solve(Problem::new().with_target(right, set.right()))?;
        experiments.push(Experiment { set, dual, single });
    }
    let shared = shared_dofs(&model, right, left);
    print_stdout(&report(&model, options.solver, &experiments, &shared))?;
    if let Some(directory) = &args.out {
        write_files(&model, options.solver, &experiments, directory, args.force)?;
    }
    Ok(())
}

fn report(
    model: &Model,
    solver: SolverKind,
    experiments: &[Experiment],
    shared: &[usize],
) -> String {
    let mut out = format!(
        "Farrell, Marler & Abdel-Malek (SAE 2005-01-2686): the paper's target sets on \
         model {} ({} dofs), solver {}\n\n",
        model.name(),
        model.dof_count(),
        solver.as_str()
    );
    out.push_str(&results_table(model, experiments));
    out.push_str(&mean_times(experiments));
    out.push_str(&spine_shifts(model, experiments, shared));
    out
}

/// One row per set and mode: targets, misses, objective, effort and time beside the
/// paper's.
fn results_table(model: &Model, experiments: &[Experiment]) -> String {
    let mut table = Table::new(&[
        ">set",
        "mode",
        "targets (cm)",
        "errors (mm)",
        ">objective",
        ">iterations",
        ">time (ms)",
        ">paper (ms)",
        "status",
    ]);
    for experiment in experiments {
        let set = &experiment.set;
        for (mode, solution, targets, paper_seconds) in [
            (
                "dual",
                &experiment.dual,
                format!(
                    "R {} L {}",
                    format_point(set.right_cm, 1),
                    format_point(set.left_cm, 1)
                ),
                PAPER_DUAL_ARM_SECONDS,
            ),
            (
                "single",
                &experiment.single,
                format!("R {}", format_point(set.right_cm, 1)),
                PAPER_SINGLE_ARM_SECONDS,
            ),
        ] {
            table.row(vec![
                set.number.to_string(),
                mode.to_string(),
                targets,
                errors_mm(model, solution),
                format!("{:.4}", solution.objective),
                solution.iterations.to_string(),
                format!("{:.2}", solution.solve_time_us / 1000.0),
                format!("{:.0}", paper_seconds * 1000.0),
                status_text(solution),
            ]);
        }
    }
    table.render()
}

/// The mean time per solve of each mode, here and in the paper.
fn mean_times(experiments: &[Experiment]) -> String {
    let mean_ms = |pick: fn(&Experiment) -> &Solution| {
        let total: f64 = experiments.iter().map(|e| pick(e).solve_time_us).sum();
        total / 1000.0 / experiments.len().max(1) as f64
    };
    format!(
        "\nTime per solve: dual-arm {:.2} ms here vs {:.0} ms in the paper; single-arm \
         {:.2} ms here vs {:.0} ms in the paper (2.6 GHz Pentium 4).\n",
        mean_ms(|e| &e.dual),
        PAPER_DUAL_ARM_SECONDS * 1000.0,
        mean_ms(|e| &e.single),
        PAPER_SINGLE_ARM_SECONDS * 1000.0,
    )
}

/// The DOFs both hands' chains share, in DOF order: the spine (q1..q12) of the built-in
/// bodies, whatever order or tree another model has.
fn shared_dofs(model: &Model, right: usize, left: usize) -> Vec<usize> {
    let left_support = &model.effectors()[left].support;
    model.effectors()[right]
        .support
        .iter()
        .copied()
        .filter(|dof| left_support.contains(dof))
        .collect()
}

/// The paper's Fig. 6: how far each spine DOF (`shared`, the DOFs both hands' chains
/// share) moves when the second hand is added.
fn spine_shifts(model: &Model, experiments: &[Experiment], shared: &[usize]) -> String {
    if shared.is_empty() {
        return String::from(
            "\nSpine DOF shift: none, the hands' chains share no DOF on this model\n",
        );
    }
    let mut out = String::from(
        "\nSpine DOF shift, dual-arm minus single-arm (degrees): the shared DOFs move when \
         the second hand is added\n",
    );
    let set_columns: Vec<String> = experiments
        .iter()
        .map(|e| format!(">set {}", e.set.number))
        .collect();
    let mut header = vec![">#", "dof"];
    header.extend(set_columns.iter().map(String::as_str));
    let mut shifts = Table::new(&header);
    for &i in shared {
        let mut row = vec![format!("q{}", i + 1), model.dofs()[i].name.clone()];
        row.extend(
            experiments
                .iter()
                .map(|e| format!("{:+.3}", (e.dual.q[i] - e.single.q[i]).to_degrees())),
        );
        shifts.row(row);
    }
    out.push_str(&shifts.render());
    out
}

fn errors_mm(model: &Model, solution: &Solution) -> String {
    solution
        .effectors
        .iter()
        .map(|result| {
            let side = match model.effectors().get(result.effector) {
                Some(e) if e.name == "right_hand" => "R",
                Some(e) if e.name == "left_hand" => "L",
                _ => "?",
            };
            format!("{side} {:.4}", result.error * 1000.0)
        })
        .collect::<Vec<_>>()
        .join(" ")
}

fn status_text(solution: &Solution) -> String {
    match &solution.message {
        Some(message) => format!("{} ({message})", solution.status),
        None => solution.status.to_string(),
    }
}

/// The files `paper --out DIR` writes, in the order [`write_files`] writes them.
fn output_paths(directory: &Path) -> Vec<PathBuf> {
    let mut paths = Vec::new();
    for set in TARGET_SETS {
        for mode in ["dual", "single"] {
            for extension in ["glb", "usda"] {
                paths.push(directory.join(format!("set{}_{mode}.{extension}", set.number)));
            }
        }
    }
    paths
}

fn write_files(
    model: &Model,
    solver: SolverKind,
    experiments: &[Experiment],
    directory: &Path,
    force: bool,
) -> CliResult<()> {
    let mut paths = output_paths(directory).into_iter();
    let mut outputs = Outputs::new(force);
    for experiment in experiments {
        for solution in [&experiment.dual, &experiment.single] {
            let postures = [solution.q.clone()];
            let targets = vec![
                solution
                    .effectors
                    .iter()
                    .map(|e| (e.effector, e.target.into()))
                    .collect(),
            ];
            let export = HumanExport {
                targets: &targets,
                provenance: provenance(model, solver, [solution]),
                ..HumanExport::new(model, &postures)
            };
            let glb = reachpose_export::glb(&export).map_err(export_failed)?;
            let usda = reachpose_export::usd(&export).map_err(export_failed)?;
            for bytes in [glb, usda.into_bytes()] {
                let path = paths.next().expect("one path per file");
                check_writable("--out", &path, force)?;
                outputs.add("--out", &path, &bytes)?;
            }
        }
    }
    outputs.persist()
}
