//! The library as an outside user sees it: models built in code, options at their
//! extremes, postures of the wrong length, and what the answers promise.

use reachpose::model::{DofSpec, EffectorSpec, FrameSpec, MODEL_FORMAT, ModelFile};
use reachpose::{
    Model, Problem, SolveError, SolveOptions, Solver, SolverKind, Status, Workspace, kinematics,
    measure, solve,
};

/// A planar two-link arm with one or three end-effectors, built in code.
fn arm(effectors: usize) -> Model {
    let dof = |name: &str| DofSpec {
        name: name.into(),
        lower: -2.0,
        upper: 2.0,
        neutral: 0.0,
        weight_neg: 1.0,
        weight_pos: 2.0,
    };
    let frame = |name: &str, parent: Option<&str>, dof: usize| FrameSpec {
        name: name.into(),
        parent: parent.map(Into::into),
        fixed: None,
        theta: 0.0,
        d: 0.0,
        a: 0.3,
        alpha: 0.0,
        dof: Some(dof),
    };
    let effector = |name: &str, frame: &str, x: f64| EffectorSpec {
        name: name.into(),
        frame: frame.into(),
        point: [x, 0.0, 0.0],
    };
    let mut end_effectors = vec![effector("tip", "forearm", 0.0)];
    if effectors == 3 {
        end_effectors.push(effector("elbow", "upper_arm", 0.0));
        end_effectors.push(effector("mid_forearm", "forearm", -0.15));
    }
    Model::compile(&ModelFile {
        format: MODEL_FORMAT.into(),
        name: "two_link".into(),
        description: String::new(),
        dofs: vec![dof("shoulder"), dof("elbow")],
        frames: vec![
            frame("upper_arm", None, 0),
            frame("forearm", Some("upper_arm"), 1),
        ],
        end_effectors,
    })
    .unwrap()
}

fn both_solvers() -> [SolveOptions; 2] {
    [SolverKind::Fast, SolverKind::Reference].map(|solver| SolveOptions {
        solver,
        ..SolveOptions::default()
    })
}

#[test]
fn a_model_built_in_code_solves_with_one_and_three_effectors() {
    for effectors in [1, 3] {
        let model = arm(effectors);
        let reached = kinematics::effector_positions(&model, &[0.4, 0.7]);
        // Targets given out of model order: the answer lists them in model order.
        let mut problem = Problem::new();
        for e in (0..effectors).rev() {
            let p = reached[e];
            problem = problem.with_target(e, [p.x, p.y, p.z]);
        }
        for options in both_solvers() {
            let solution = solve(&model, &problem, &options).unwrap();
            assert_eq!(solution.status, Status::Converged, "{solution:?}");
            let order: Vec<usize> = solution.effectors.iter().map(|e| e.effector).collect();
            assert_eq!(order, (0..effectors).collect::<Vec<_>>());
            let fk = kinematics::effector_positions(&model, &solution.q);
            for e in &solution.effectors {
                assert!(e.error <= options.tolerance);
                assert_eq!(fk[e.effector], e.reached, "reached is not FK of q");
                assert_eq!(e.error, (e.reached - e.target).norm());
            }
            assert_eq!(
                solution.objective,
                measure::joint_displacement(&model, &solution.q)
            );
        }
    }
}

/// A Model is shared by reference across threads, each thread with its own Solver.
#[test]
fn a_model_is_shared_across_threads_with_a_solver_each() {
    fn send_sync<T: Send + Sync>() {}
    send_sync::<Model>();
    send_sync::<Solver<'static>>();
    send_sync::<Problem>();
    send_sync::<reachpose::Solution>();
    send_sync::<SolveError>();
    send_sync::<reachpose::ModelError>();
    let model = Model::default_model();
    let right = model.effector_index("right_hand").unwrap();
    let statuses: Vec<Status> = std::thread::scope(|scope| {
        let handles: Vec<_> = (0..2)
            .map(|k| {
                let model = &model;
                scope.spawn(move || {
                    let mut solver = Solver::new(model);
                    let problem =
                        Problem::new().with_target(right, [-0.3, 0.1 + 0.02 * k as f64, 0.35]);
                    solver
                        .solve(&problem, &SolveOptions::default())
                        .unwrap()
                        .status
                })
            })
            .collect();
        handles.into_iter().map(|h| h.join().unwrap()).collect()
    });
    assert_eq!(statuses, [Status::Converged, Status::Converged]);
}

/// `max_evaluations: 0` meant no limit at all to SLSQP (the reference answered
/// `converged` after thousands of evaluations) and no evaluation to the fast solver (it
/// answered `not_converged`); a KKT tolerance that is NaN, zero or negative can never be
/// met, and every reachable target was answered `not_converged`. A tolerance over 1e6 m
/// overflowed its square from about 1e154 m. All are bad input.
#[test]
fn options_no_solve_can_meet_are_errors_naming_the_field() {
    let model = Model::default_model();
    let problem = Problem::new().with_target(0, [-0.3, 0.1, 0.35]);
    for base in both_solvers() {
        let cases = [
            (
                SolveOptions {
                    max_evaluations: 0,
                    ..base.clone()
                },
                "max_evaluations",
            ),
            (
                SolveOptions {
                    kkt_tolerance: f64::NAN,
                    ..base.clone()
                },
                "kkt_tolerance",
            ),
            (
                SolveOptions {
                    kkt_tolerance: 0.0,
                    ..base.clone()
                },
                "kkt_tolerance",
            ),
            (
                SolveOptions {
                    kkt_tolerance: -1e-3,
                    ..base.clone()
                },
                "kkt_tolerance",
            ),
            // Wider than any reach: from about 1e154 m its square overflowed.
            (
                SolveOptions {
                    tolerance: 1e160,
                    ..base.clone()
                },
                "tolerance",
            ),
            (
                SolveOptions {
                    tolerance: 2e6,
                    ..base.clone()
                },
                "tolerance",
            ),
        ];
        for (options, field) in cases {
            let err = solve(&model, &problem, &options).unwrap_err();
            assert!(err.to_string().contains(field), "{err} lacks {field}");
            let err: &dyn std::error::Error = &err;
            assert!(err.to_string().contains(field));
            let checked = reachpose::solve::check_problem(&model, &problem, &options);
            assert!(checked.is_err());
        }
    }
}

/// The reference solver with a small evaluation budget answered a reachable target
/// `unreachable` (0.2 mm to 39 cm short, for budgets of 30 to 1): `unreachable` promises
/// that no posture within the limits reaches, and only a budget ran out.
#[test]
fn a_spent_evaluation_budget_is_not_an_unreachable_answer() {
    let model = Model::default_model();
    let right = model.effector_index("right_hand").unwrap();
    let problem = Problem::new().with_target(right, [-0.3, 0.1, 0.35]);
    for max_evaluations in [1, 5, 30] {
        for base in both_solvers() {
            let options = SolveOptions {
                max_evaluations,
                ..base
            };
            let solution = solve(&model, &problem, &options).unwrap();
            assert_ne!(
                solution.status,
                Status::Unreachable,
                "{max_evaluations} evaluations, {:?}: {solution:?}",
                options.solver
            );
            if solution.status == Status::NotConverged {
                assert!(solution.message.is_some());
            }
        }
    }
    // A target truly out of reach is still `unreachable` with the default budget.
    let far = Problem::new().with_target(right, [-1.5, 0.1, 0.35]);
    for options in both_solvers() {
        assert_eq!(
            solve(&model, &far, &options).unwrap().status,
            Status::Unreachable
        );
    }
}

/// A posture of the wrong length: eq. 9 summed only the first values (0 for a posture of
/// three zeros on a 30-DOF model), and forward kinematics in a release build ignored the
/// values past the model's DOFs. `check_posture` says what is wrong without panicking;
/// the kernels refuse such a posture with a message naming both lengths.
#[test]
fn a_posture_of_the_wrong_length_is_refused() {
    let model = Model::default_model();
    let err = kinematics::check_posture(&model, &[0.0; 3]).unwrap_err();
    assert!(
        err.to_string().contains('3') && err.to_string().contains("30"),
        "{err}"
    );
    let mut q = model.neutral();
    q[17] = f64::NAN;
    let err = kinematics::check_posture(&model, &q).unwrap_err();
    assert!(err.to_string().contains("right_elbow_flexion"), "{err}");
    assert!(kinematics::check_posture(&model, &model.neutral()).is_ok());

    let refused = |f: &(dyn Fn() + std::panic::RefUnwindSafe)| std::panic::catch_unwind(f).is_err();
    let long = vec![0.0; 31];
    assert!(refused(&|| {
        measure::joint_displacement(&model, &[0.5; 3]);
    }));
    assert!(refused(&|| {
        kinematics::effector_positions(&model, &long);
    }));
    assert!(refused(&|| {
        kinematics::frame_transforms(&model, &long);
    }));
    // A workspace sized for another model.
    let other = arm(1);
    assert!(refused(&|| {
        let mut ws = Workspace::new(&other);
        kinematics::forward_kinematics(&model, &mut ws, &model.neutral());
    }));
}

/// `solve_batch` answers each problem as `solve` does, in input order, on any thread
/// pool; a bad problem is its own error and leaves the others answered.
#[test]
fn a_batch_answers_as_single_solves_in_input_order() {
    let model = Model::default_model();
    let right = model.effector_index("right_hand").unwrap();
    let left = model.effector_index("left_hand").unwrap();
    let mut rng = reachpose::sampling::Lcg(99);
    let mut problems: Vec<Problem> = (0..12)
        .map(|_| {
            let q = rng.posture(&model);
            reachpose::sampling::reachable_problem(&model, &q, &[right, left])
        })
        .collect();
    problems[5] = Problem::new().with_target(right, [f64::NAN, 0.0, 0.0]);
    let options = SolveOptions::default();
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(2)
        .build()
        .unwrap();
    let answers = pool.install(|| reachpose::solve_batch(&model, &problems, &options));
    assert_eq!(answers.len(), problems.len());
    for (k, (problem, answer)) in problems.iter().zip(&answers).enumerate() {
        match solve(&model, problem, &options) {
            Ok(alone) => assert_eq!(answer.as_ref().unwrap().q, alone.q, "row {k}"),
            Err(error) => {
                assert_eq!(k, 5);
                assert_eq!(answer.as_ref().unwrap_err().to_string(), error.to_string());
            }
        }
    }
}
