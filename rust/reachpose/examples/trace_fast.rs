//! Solves one case with the fast solver and prints what it did: `trace_fast paper <k>` or `trace_fast random <row> [seed]`.
use reachpose::sampling::Lcg;
use reachpose::{Model, Problem, SolveOptions, Solver, SolverKind, kinematics, paper};
fn main() {
    let model = Model::default_model();
    let right = model.effector_index("right_hand").unwrap();
    let left = model.effector_index("left_hand").unwrap();
    let args: Vec<String> = std::env::args().skip(1).collect();
    let index: usize = args.get(1).and_then(|a| a.parse().ok()).unwrap_or(0);
    let problem = if args.first().map(|s| s.as_str()) == Some("random") {
        let mut rng = Lcg(args.get(2).and_then(|a| a.parse().ok()).unwrap_or(12345));
        let mut q = Vec::new();
        for _ in 0..=index {
            q = model
                .dofs()
                .iter()
                .map(|d| d.lower + (d.upper - d.lower) * rng.next_unit())
                .collect();
        }
        let hands = kinematics::effector_positions(&model, &q);
        Problem::new()
            .with_target(right, hands[right].into())
            .with_target(left, hands[left].into())
    } else {
        paper::TARGET_SETS[index].problem(right, left)
    };
    let mut solver = Solver::new(&model);
    if std::env::var_os("WARM").is_some() {
        let options = SolveOptions {
            solver: SolverKind::Fast,
            ..Default::default()
        };
        let first = solver.solve(&problem, &options).unwrap();
        let mut moved = problem.clone();
        moved.targets[0].position.z += 0.01;
        let moved = moved.with_initial(first.q.clone());
        let s = solver.solve(&moved, &options).unwrap();
        let reps = 5000;
        let started = std::time::Instant::now();
        for _ in 0..reps {
            solver.solve(&moved, &options).unwrap();
        }
        println!(
            "warm {} it {} ev {} f {}: {:.1} us per solve",
            s.status,
            s.iterations,
            s.evaluations,
            s.objective,
            started.elapsed().as_secs_f64() * 1e6 / reps as f64
        );
        return;
    }
    // NUDGE=1: start from neutral with one DOF moved by 1e-6 rad, which the fast solver
    // treats as a warm start (one SQP run): the cost of its first start alone.
    let problem = if std::env::var_os("NUDGE").is_some() {
        let mut q = model.neutral();
        q[0] += 1e-6;
        problem.with_initial(q)
    } else {
        problem
    };
    let kinds = if std::env::var_os("FAST_ONLY").is_some() {
        vec![SolverKind::Fast]
    } else {
        vec![SolverKind::Fast, SolverKind::Reference]
    };
    for kind in kinds {
        let options = SolveOptions {
            solver: kind,
            ..Default::default()
        };
        let s = solver.solve(&problem, &options).unwrap();
        let started = std::time::Instant::now();
        let reps = 2000;
        for _ in 0..reps {
            solver.solve(&problem, &options).unwrap();
        }
        println!(
            "{:.1} us per solve",
            started.elapsed().as_secs_f64() * 1e6 / reps as f64
        );
        println!(
            "{:?} {} f {} it {} ev {} err {:.2e} {:?}",
            kind,
            s.status,
            s.objective,
            s.iterations,
            s.evaluations,
            s.max_error(),
            s.message
        );
    }
}
