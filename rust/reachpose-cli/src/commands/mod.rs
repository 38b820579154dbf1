//! One module per subcommand. Each converts its arguments, calls the core, prints.

pub mod model;
pub mod paper;
pub mod pose_scene;
pub mod solve;
pub mod solve_batch;

use reachpose::{Model, SolveOptions, SolverKind};

use crate::args::SolverArgs;
use crate::error::{CliError, CliResult};

/// The solve options the flags ask for; everything else as the core's defaults.
pub fn solve_options(args: &SolverArgs) -> SolveOptions {
    let mut options = SolveOptions {
        solver: SolverKind::from(args.solver),
        ..SolveOptions::default()
    };
    if let Some(tolerance) = args.tolerance {
        options.tolerance = tolerance;
    }
    if let Some(starts) = args.starts {
        options.starts = starts.into();
    }
    options
}

/// The index of the end-effector `name`, or a bad-input error listing the model's.
pub fn effector_index(model: &Model, name: &str, field: &str) -> CliResult<usize> {
    model.effector_index(name).ok_or_else(|| {
        let known: Vec<&str> = model.effectors().iter().map(|e| e.name.as_str()).collect();
        CliError::bad_input(format!(
            "{field}: model {:?} has no end-effector {name:?} (its end-effectors: {})",
            model.name(),
            known.join(", ")
        ))
    })
}
