//! Convergence and speed of the reference (SLSQP) solver on random reachable targets (forward
//! kinematics of uniform random postures within the limits), for each way of stating the
//! reach constraint: `cargo run --release -p reachpose --example convergence [COUNT] [all]`.

use std::collections::BTreeMap;

use reachpose::sampling::{Lcg, reachable_problem};
use reachpose::solve::ConstraintForm;
use reachpose::{Model, Problem, SolveOptions, Solver, SolverKind, Status};

fn main() {
    let count: usize = std::env::args()
        .nth(1)
        .and_then(|a| a.parse().ok())
        .unwrap_or(300);
    let model = Model::default_model();
    let mut rng = Lcg(12345);
    let problems: Vec<Problem> = (0..count)
        .map(|_| reachable_problem(&model, &rng.posture(&model), &[0, 1]))
        .collect();
    let mut solver = Solver::new(&model);
    // `all` as the second argument measures every statement; else the default only.
    let forms = if std::env::args().nth(2).as_deref() == Some("all") {
        vec![
            ConstraintForm::SquaredDistance,
            ConstraintForm::Distance,
            ConstraintForm::Components,
        ]
    } else {
        vec![ConstraintForm::default()]
    };
    for form in forms {
        // The constraint statements are the reference solver's.
        let options = SolveOptions {
            constraint_form: form,
            solver: SolverKind::Reference,
            ..SolveOptions::default()
        };
        let mut times = Vec::new();
        let mut evaluations = Vec::new();
        let mut statuses: BTreeMap<&str, usize> = BTreeMap::new();
        for problem in &problems {
            let solution = solver.solve(problem, &options).expect("valid problem");
            times.push(solution.solve_time_us);
            evaluations.push(solution.evaluations);
            *statuses.entry(solution.status.as_str()).or_default() += 1;
        }
        times.sort_by(f64::total_cmp);
        evaluations.sort_unstable();
        let converged = statuses
            .get(Status::Converged.as_str())
            .copied()
            .unwrap_or(0);
        println!(
            "{form:?}: converged {converged}/{count}, statuses {statuses:?}, median {:.0} us, \
             p90 {:.0} us, median evaluations {}",
            times[count / 2],
            times[count * 9 / 10],
            evaluations[count / 2]
        );
    }
}
