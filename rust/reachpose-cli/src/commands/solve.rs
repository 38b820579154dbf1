//! `reachpose solve`: one posture.

use reachpose::{Model, Problem, Solver};
use reachpose_export::HumanExport;

use crate::args::{NamedTarget, SolveArgs};
use crate::commands::{effector_index, solve_options};
use crate::error::{CliError, CliResult};
use crate::export::{marked_targets, provenance};
use crate::model_source::load_model;
use crate::output::print_solution;
use crate::output_file::Outputs;

pub fn run(args: &SolveArgs) -> CliResult<()> {
    let model = load_model(&args.model.source)?;
    let problem = problem_from_args(&model, args)?;
    let options = solve_options(&args.solver);
    args.export.check(&model, None)?;
    let solution = Solver::new(&model)
        .solve(&problem, &options)
        .map_err(|e| CliError::bad_input(e.to_string()))?;
    let postures = [solution.q.clone()];
    let targets = marked_targets([&problem]);
    let mut outputs = Outputs::new(args.export.force);
    args.export.add_to(
        &mut outputs,
        &HumanExport {
            targets: &targets,
            body_posture: args.export.legs.into(),
            provenance: provenance(&model, options.solver, [&solution]),
            ..HumanExport::new(&model, &postures)
        },
    )?;
    outputs.persist()?;
    print_solution(&model, options.solver, &solution, args.json)
}

/// The targets of `--right`, `--left` and `--target`, in metres.
fn problem_from_args(model: &Model, args: &SolveArgs) -> CliResult<Problem> {
    let shorthands = [
        ("right_hand", "--right", args.right),
        ("left_hand", "--left", args.left),
    ];
    let mut named: Vec<(String, String, [f64; 3])> = shorthands
        .into_iter()
        .filter_map(|(effector, flag, point)| {
            point.map(|p| (effector.to_string(), flag.to_string(), p))
        })
        .collect();
    named.extend(args.targets.iter().map(|NamedTarget { effector, point }| {
        (effector.clone(), format!("--target {effector}"), *point)
    }));
    if named.is_empty() {
        return Err(CliError::bad_input(
            "no target given: use --right X,Y,Z, --left X,Y,Z or --target NAME=X,Y,Z",
        ));
    }

    let mut problem = Problem::new();
    let mut seen: Vec<(usize, &str)> = Vec::new();
    for (effector, field, point) in &named {
        let index = effector_index(model, effector, field)?;
        // The core rejects a second target too, but cannot say which flags clashed.
        if let Some((_, first)) = seen.iter().find(|(i, _)| *i == index) {
            return Err(CliError::bad_input(format!(
                "{field}: {effector} already has a target (from {first})"
            )));
        }
        seen.push((index, field));
        problem = problem.with_target(index, args.unit.to_metres(*point));
    }
    Ok(problem)
}
