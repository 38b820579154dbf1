//! What the commands print: reachpose-solution/1 JSON and readable tables.

use std::io::Write;

use reachpose::{Model, Solution, SolverKind};
use serde::Serialize;
use serde::ser::SerializeMap;

use crate::error::{CliError, CliResult};

/// The format tag of a solution document.
pub const SOLUTION_FORMAT: &str = "reachpose-solution/1";

/// A solution as `reachpose-solution/1` (INTERFACES.md section 2), plus provenance
/// fields (`evaluations`, `solver`, `model`) the contract allows adding.
#[derive(Serialize)]
pub struct SolutionDocument<'a> {
    format: &'static str,
    status: &'static str,
    q: &'a [f64],
    objective: f64,
    effectors: EffectorMap<'a>,
    iterations: usize,
    evaluations: usize,
    solve_time_us: f64,
    #[serde(skip_serializing_if = "Option::is_none")]
    message: Option<&'a str>,
    solver: &'static str,
    model: &'a str,
}

impl<'a> SolutionDocument<'a> {
    pub fn new(model: &'a Model, solver: SolverKind, solution: &'a Solution) -> Self {
        SolutionDocument {
            format: SOLUTION_FORMAT,
            status: solution.status.as_str(),
            q: &solution.q,
            objective: solution.objective,
            effectors: EffectorMap { model, solution },
            iterations: solution.iterations,
            evaluations: solution.evaluations,
            solve_time_us: solution.solve_time_us,
            message: solution.message.as_deref(),
            solver: solver.as_str(),
            model: model.name(),
        }
    }

    /// One line of JSON (no trailing newline).
    pub fn to_line(&self) -> CliResult<String> {
        serde_json::to_string(self)
            .map_err(|e| CliError::internal(format!("cannot serialize a solution: {e}")))
    }
}

/// `effectors`: constrained end-effector name -> {target, reached, error}, in model
/// order (a JSON map from serde_json would sort the names).
struct EffectorMap<'a> {
    model: &'a Model,
    solution: &'a Solution,
}

#[derive(Serialize)]
struct EffectorEntry {
    target: [f64; 3],
    reached: [f64; 3],
    error: f64,
}

impl Serialize for EffectorMap<'_> {
    fn serialize<S: serde::Serializer>(&self, serializer: S) -> Result<S::Ok, S::Error> {
        let mut map = serializer.serialize_map(Some(self.solution.effectors.len()))?;
        for result in &self.solution.effectors {
            let name = effector_name(self.model, result.effector);
            let entry = EffectorEntry {
                target: result.target.into(),
                reached: result.reached.into(),
                error: result.error,
            };
            map.serialize_entry(name, &entry)?;
        }
        map.end()
    }
}

fn effector_name(model: &Model, index: usize) -> &str {
    model
        .effectors()
        .get(index)
        .map_or("unknown_effector", |e| e.name.as_str())
}

/// Writes `text` to stdout, reporting a failed write instead of panicking as `print!`
/// would (a closed pipe, a full disk).
pub fn print_stdout(text: &str) -> CliResult<()> {
    let mut stdout = std::io::stdout().lock();
    stdout
        .write_all(text.as_bytes())
        .and_then(|()| stdout.flush())
        .map_err(|e| CliError::stdout_write(&e))
}

/// A plain-text table with columns padded to their widest cell.
pub struct Table {
    header: Vec<String>,
    rows: Vec<Vec<String>>,
    right_aligned: Vec<bool>,
}

impl Table {
    /// Columns whose header starts with `>` are right-aligned (numbers); the `>` is
    /// not printed.
    pub fn new(header: &[&str]) -> Table {
        Table {
            header: header
                .iter()
                .map(|h| h.trim_start_matches('>').to_string())
                .collect(),
            right_aligned: header.iter().map(|h| h.starts_with('>')).collect(),
            rows: Vec::new(),
        }
    }

    pub fn row(&mut self, cells: Vec<String>) {
        self.rows.push(cells);
    }

    pub fn render(&self) -> String {
        let columns = self.header.len();
        let mut widths: Vec<usize> = self.header.iter().map(|h| h.chars().count()).collect();
        for row in &self.rows {
            for (width, cell) in widths.iter_mut().zip(row) {
                *width = (*width).max(cell.chars().count());
            }
        }
        let mut out = String::new();
        let mut line = |cells: &[String]| {
            let mut text = String::new();
            for (i, width) in widths.iter().enumerate().take(columns) {
                let cell = cells.get(i).map_or("", String::as_str);
                if i > 0 {
                    text.push_str("  ");
                }
                if self.right_aligned[i] {
                    text.push_str(&format!("{cell:>width$}"));
                } else {
                    text.push_str(&format!("{cell:<width$}"));
                }
            }
            out.push_str(text.trim_end());
            out.push('\n');
        };
        line(&self.header);
        let rule: Vec<String> = widths.iter().map(|w| "-".repeat(*w)).collect();
        line(&rule);
        for row in &self.rows {
            line(row);
        }
        out
    }
}

/// `(x, y, z)` with `decimals` decimals.
pub fn format_point(point: [f64; 3], decimals: usize) -> String {
    format!(
        "({:.*}, {:.*}, {:.*})",
        decimals, point[0], decimals, point[1], decimals, point[2]
    )
}

/// Prints `solution` as one line of reachpose-solution/1 JSON (`json`) or as the
/// readable report: what `solve` and `pose-scene` answer with.
pub fn print_solution(
    model: &Model,
    solver: SolverKind,
    solution: &Solution,
    json: bool,
) -> CliResult<()> {
    if json {
        let mut line = SolutionDocument::new(model, solver, solution).to_line()?;
        line.push('\n');
        print_stdout(&line)
    } else {
        print_stdout(&solution_report(model, solver, solution))
    }
}

/// A solution as a readable report.
fn solution_report(model: &Model, solver: SolverKind, solution: &Solution) -> String {
    let mut out = String::new();
    out.push_str(&format!(
        "model       {} ({} dofs), solver {}\n",
        model.name(),
        model.dof_count(),
        solver.as_str()
    ));
    out.push_str(&format!("status      {}\n", solution.status));
    if let Some(message) = &solution.message {
        out.push_str(&format!("message     {message}\n"));
    }
    out.push_str(&format!("objective   {:.6}\n", solution.objective));
    out.push_str(&format!(
        "iterations  {} ({} evaluations)\n",
        solution.iterations, solution.evaluations
    ));
    out.push_str(&format!(
        "time        {:.3} ms\n\n",
        solution.solve_time_us / 1000.0
    ));

    let mut effectors = Table::new(&["effector", "target (m)", "reached (m)", ">error (mm)"]);
    for result in &solution.effectors {
        effectors.row(vec![
            effector_name(model, result.effector).to_string(),
            format_point(result.target.into(), 4),
            format_point(result.reached.into(), 4),
            format!("{:.4}", result.error * 1000.0),
        ]);
    }
    out.push_str(&effectors.render());
    out.push('\n');

    let mut dofs = Table::new(&[
        ">#",
        "dof",
        ">q (deg)",
        ">lower (deg)",
        ">upper (deg)",
        "at limit",
    ]);
    for (i, (dof, q)) in model.dofs().iter().zip(&solution.q).enumerate() {
        let at_limit = if *q <= dof.lower {
            "lower"
        } else if *q >= dof.upper {
            "upper"
        } else {
            ""
        };
        dofs.row(vec![
            format!("q{}", i + 1),
            dof.name.clone(),
            format!("{:.3}", q.to_degrees()),
            format!("{:.1}", dof.lower.to_degrees()),
            format!("{:.1}", dof.upper.to_degrees()),
            at_limit.to_string(),
        ]);
    }
    out.push_str(&dofs.render());
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tables_pad_and_align() {
        let mut table = Table::new(&["name", ">value"]);
        table.row(vec!["a".into(), "1.5".into()]);
        table.row(vec!["long name".into(), "10.25".into()]);
        let text = table.render();
        let lines: Vec<&str> = text.lines().collect();
        assert_eq!(lines[0], "name       value");
        assert_eq!(lines[1], "---------  -----");
        assert_eq!(lines[2], "a            1.5");
        assert_eq!(lines[3], "long name  10.25");
    }

    #[test]
    fn effectors_keep_model_order_in_json() {
        let model = Model::default_model();
        let right = model.effector_index("right_hand").unwrap();
        let left = model.effector_index("left_hand").unwrap();
        let problem = reachpose::Problem::new()
            .with_target(left, [0.3, 0.1, 0.35])
            .with_target(right, [-0.3, 0.1, 0.35]);
        let solution = reachpose::Solver::new(&model)
            .solve(&problem, &reachpose::SolveOptions::default())
            .unwrap();
        let line = SolutionDocument::new(&model, SolverKind::Reference, &solution)
            .to_line()
            .unwrap();
        assert!(line.find("right_hand").unwrap() < line.find("left_hand").unwrap());
        assert!(line.starts_with("{\"format\":\"reachpose-solution/1\",\"status\":"));
    }
}
