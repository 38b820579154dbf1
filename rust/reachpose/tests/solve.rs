//! The posture solve: the paper's experiments, random reachable targets, optimality,
//! unreachable targets, warm starts, locks and bad input.

use proptest::prelude::*;
use reachpose::paper::TARGET_SETS;
use reachpose::sampling::{Lcg, reachable_problem};
use reachpose::solve::{ConstraintForm, kkt_residuals};
use reachpose::{
    Model, Problem, SolveError, SolveOptions, Solver, SolverKind, Status, Workspace, kinematics,
    solve,
};

const VARIANT: &str = include_str!("data/variant.json");

/// This file tests the reference (SLSQP) solver, the oracle of tests/fast.rs; the default
/// solver is the fast one.
fn options() -> SolveOptions {
    SolveOptions {
        solver: SolverKind::Reference,
        ..SolveOptions::default()
    }
}

fn hands(model: &Model) -> (usize, usize) {
    (
        model.effector_index("right_hand").unwrap(),
        model.effector_index("left_hand").unwrap(),
    )
}

/// Every converged answer: targets within tolerance, limits held, KKT conditions hold.
fn assert_converged_answer(model: &Model, problem: &Problem, solution: &reachpose::Solution) {
    let options = options();
    assert_eq!(solution.status, Status::Converged, "{:?}", solution.message);
    assert!(model.within_limits(&solution.q), "limits broken");
    for e in &solution.effectors {
        assert!(e.error <= options.tolerance, "miss {}", e.error);
        let fk = kinematics::effector_positions(model, &solution.q)[e.effector];
        assert!((fk - e.reached).norm() < 1e-12, "reached is not FK of q");
    }
    let mut ws = Workspace::new(model);
    let kkt = kkt_residuals(model, &mut ws, problem, &solution.q);
    assert!(
        kkt.holds(options.kkt_tolerance, options.tolerance),
        "{kkt:?}"
    );
    let objective = reachpose::measure::joint_displacement(model, &solution.q);
    assert!((objective - solution.objective).abs() < 1e-12);
}

#[test]
fn the_papers_target_sets_are_reached_with_both_hands() {
    let model = Model::default_model();
    let (r, l) = hands(&model);
    for set in TARGET_SETS {
        let problem = set.problem(r, l);
        let solution = solve(&model, &problem, &options()).unwrap();
        assert_converged_answer(&model, &problem, &solution);
        assert_eq!(solution.effectors.len(), 2);
        // The dual-arm answer is displaced from neutral, but moderately.
        assert!(solution.objective > 0.01 && solution.objective < 50.0);
    }
}

#[test]
fn single_arm_solves_leave_the_other_hand_free() {
    let model = Model::default_model();
    let (r, l) = hands(&model);
    for set in TARGET_SETS {
        let problem = Problem::new().with_target(r, set.right());
        let solution = solve(&model, &problem, &options()).unwrap();
        assert_converged_answer(&model, &problem, &solution);
        assert_eq!(solution.effectors.len(), 1);
        // The free arm stays at neutral: nothing pulls it away.
        for k in 21..30 {
            assert!(solution.q[k].abs() < 1e-6, "left arm dof {k} moved");
        }
        let _ = l;
    }
}

#[test]
fn the_second_hand_shifts_the_shared_spine() {
    // Paper fig. 6: with dual-arm coordination the spine DOFs differ from a single-arm
    // solve for the same right-hand target.
    let model = Model::default_model();
    let (r, l) = hands(&model);
    let set = TARGET_SETS[0];
    let single = solve(
        &model,
        &Problem::new().with_target(r, set.right()),
        &options(),
    )
    .unwrap();
    let dual = solve(&model, &set.problem(r, l), &options()).unwrap();
    let shift = (0..12)
        .map(|k| (dual.q[k] - single.q[k]).abs())
        .fold(0.0, f64::max);
    assert!(shift > 0.01, "largest spine shift {shift} rad");
    assert!(dual.objective > single.objective);
}

#[test]
fn every_constraint_form_reaches_the_papers_sets() {
    let model = Model::default_model();
    let (r, l) = hands(&model);
    for form in [
        ConstraintForm::SquaredDistance,
        ConstraintForm::Distance,
        ConstraintForm::Components,
    ] {
        let options = SolveOptions {
            constraint_form: form,
            ..options()
        };
        for set in TARGET_SETS {
            let problem = set.problem(r, l);
            let solution = solve(&model, &problem, &options).unwrap();
            assert_eq!(solution.status, Status::Converged, "{form:?}");
            assert!(solution.max_error() <= options.tolerance);
        }
    }
}

#[test]
fn random_reachable_targets_converge() {
    let model = Model::default_model();
    let (r, l) = hands(&model);
    let mut solver = Solver::new(&model);
    let mut rng = Lcg(2026);
    let count = 120;
    let mut converged = 0;
    for _ in 0..count {
        let q = rng.posture(&model);
        let problem = reachable_problem(&model, &q, &[r, l]);
        let solution = solver.solve(&problem, &options()).unwrap();
        assert_ne!(
            solution.status,
            Status::Unreachable,
            "a reachable target was called unreachable"
        );
        assert!(model.within_limits(&solution.q));
        if solution.status == Status::Converged {
            assert_converged_answer(&model, &problem, &solution);
            converged += 1;
        }
    }
    assert!(converged * 100 >= 99 * count, "{converged}/{count}");
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 24, .. ProptestConfig::default() })]

    /// Any posture within the limits gives targets the solve reaches, one hand or two,
    /// on the default model and on the variant model (29 DOFs, three effectors).
    #[test]
    fn fk_of_random_postures_is_solved(
        fractions in prop::collection::vec(0.0f64..1.0, 30),
        which in 0usize..4,
    ) {
        let (model, effectors): (Model, Vec<usize>) = match which {
            0 => (Model::default_model(), vec![0, 1]),
            1 => (Model::default_model(), vec![0]),
            2 => (Model::default_model(), vec![1]),
            _ => (Model::from_json(VARIANT).unwrap(), vec![0, 1, 2]),
        };
        let q: Vec<f64> = model
            .dofs()
            .iter()
            .zip(&fractions)
            .map(|(d, f)| d.lower + f * (d.upper - d.lower))
            .collect();
        let problem = reachable_problem(&model, &q, &effectors);
        let solution = solve(&model, &problem, &options()).unwrap();
        // The reference ends not_converged on a few rows in a thousand, so a case may;
        // how many is random_reachable_targets_converge's to count (at least 99 %
        // converged), which fails where every solve does.
        prop_assert_ne!(solution.status, Status::Unreachable);
        prop_assert!(model.within_limits(&solution.q));
        if solution.status == Status::Converged {
            prop_assert!(solution.max_error() <= 1e-5);
        }
    }
}

#[test]
fn the_kkt_check_can_fail() {
    // A reached but needlessly displaced posture is feasible yet not optimal.
    let model = Model::default_model();
    let (r, _) = hands(&model);
    let set = TARGET_SETS[0];
    let problem = Problem::new().with_target(r, set.right());
    let solution = solve(&model, &problem, &options()).unwrap();
    let mut ws = Workspace::new(&model);
    let mut q = solution.q.clone();
    // Bend the left (free) elbow: the hand constraint still holds, the objective grows.
    q[model.dof_index("left_elbow_flexion").unwrap()] = 0.5;
    let kkt = kkt_residuals(&model, &mut ws, &problem, &q);
    assert!(kkt.max_miss <= 1e-5);
    assert!(!kkt.holds(1e-3, 1e-5), "{kkt:?}");
    // And a posture at the neutral misses the target.
    let kkt = kkt_residuals(&model, &mut ws, &problem, &model.neutral());
    assert!(!kkt.holds(1e-3, 1e-5));
    // A DOF on a limit the objective pulls it away from: the left (free) elbow on its
    // upper limit. Stationarity holds on the DOFs off their limits; the limit's
    // multiplier has the wrong sign. (No test failed with the sign condition deleted.)
    let elbow = model.dof_index("left_elbow_flexion").unwrap();
    q = solution.q.clone();
    q[elbow] = model.dofs()[elbow].upper;
    let kkt = kkt_residuals(&model, &mut ws, &problem, &q);
    assert!(kkt.max_miss <= 1e-5 && kkt.stationarity < 1e-6, "{kkt:?}");
    assert!(kkt.min_limit_multiplier < -1e-3, "{kkt:?}");
    assert!(!kkt.holds(1e-3, 1e-5), "{kkt:?}");
}

/// One light DOF does not rescale the rest: a weight unit taken as the lightest weight
/// (a right wrist at 1e-4) scaled every other variable of the reference solver a
/// hundredfold, and it ended not_converged on 15 of 200 random reachable rows, where m50
/// converges on all (found reviewing the change). The unit is the median weight.
#[test]
fn one_light_dof_leaves_the_reference_solver_as_it_was() {
    let mut file = Model::default_model().to_file();
    for d in file
        .dofs
        .iter_mut()
        .filter(|d| d.name.starts_with("right_wrist"))
    {
        d.weight_neg *= 1e-4;
        d.weight_pos *= 1e-4;
    }
    let model = Model::compile(&file).unwrap();
    assert_eq!(model.weight_unit(), 1.0);
    let mut rng = Lcg(77);
    let mut solver = Solver::new(&model);
    let mut failed = 0;
    for _ in 0..100 {
        let q = rng.posture(&model);
        let problem = reachable_problem(&model, &q, &[0, 1]);
        if solver.solve(&problem, &options()).unwrap().status != Status::Converged {
            failed += 1;
        }
    }
    assert!(failed <= 1, "{failed} of 100 reachable rows not converged");
}

/// A posture with every DOF on a limit, the only one that reaches its target: the hand
/// multipliers were fitted over no DOFs (so taken as 0), the limits' multipliers then
/// had the wrong sign, and the fast solver answered `not_converged` at the optimum
/// (found by an outside review). With the multipliers left free, they hold.
#[test]
fn an_optimum_with_every_dof_on_a_limit_passes_the_kkt_check() {
    let arm = r#"{"format": "reachpose-model/1", "name": "two_link",
        "dofs": [
          {"name": "shoulder", "lower": 0, "upper": 2, "neutral": 0, "weight_neg": 1, "weight_pos": 1},
          {"name": "elbow", "lower": 0, "upper": 2, "neutral": 0, "weight_neg": 1, "weight_pos": 1}],
        "frames": [
          {"name": "upper_arm", "parent": null, "theta": 0, "d": 0, "a": 0.3, "alpha": 0, "dof": 0},
          {"name": "forearm", "parent": "upper_arm", "theta": 0, "d": 0, "a": 0.3, "alpha": 0, "dof": 1}],
        "end_effectors": [{"name": "hand", "frame": "forearm", "point": [0, 0, 0]}]}"#;
    let model = Model::from_json(arm).unwrap();
    let corner = [2.0, 2.0];
    let hand = kinematics::effector_positions(&model, &corner)[0];
    let problem = Problem::new().with_target(0, hand.into());
    let mut ws = Workspace::new(&model);
    let kkt = kkt_residuals(&model, &mut ws, &problem, &corner);
    assert!(kkt.holds(1e-3, 1e-5), "{kkt:?}");
    assert_eq!(kkt.active_limits, 2);
    for solver in [SolverKind::Fast, SolverKind::Reference] {
        let options = SolveOptions {
            solver,
            ..options()
        };
        let solution = solve(&model, &problem, &options).unwrap();
        assert_eq!(
            solution.status,
            Status::Converged,
            "{solver:?}: {:?}",
            solution.message
        );
        assert!((solution.q[0] - 2.0).abs() < 1e-3 && (solution.q[1] - 2.0).abs() < 1e-3);
    }
}

/// Weights are relative: a model with every weight multiplied by k has the same optima.
/// The KKT check's reference had a floor of 1 (with weights times 1e-6 it accepted any
/// posture that reaches), and the reference solver's variables were scaled by the
/// weights themselves (with weights times 1e-4 it answered `unreachable`, 11 cm short,
/// for a target m50 reaches; found by an outside review).
#[test]
fn scaling_every_weight_changes_no_answer() {
    let m50 = Model::default_model();
    let scaled = |factor: f64| {
        let mut file = m50.to_file();
        for d in &mut file.dofs {
            d.weight_neg *= factor;
            d.weight_pos *= factor;
        }
        Model::compile(&file).unwrap()
    };
    // Random postures reach their own hands but are no optima, at any weight scale.
    let light = scaled(1e-6);
    let mut rng = Lcg(5);
    let mut ws = Workspace::new(&m50);
    for _ in 0..20 {
        let q = rng.posture(&m50);
        let problem = reachable_problem(&m50, &q, &[0, 1]);
        for model in [&m50, &light] {
            let kkt = kkt_residuals(model, &mut ws, &problem, &q);
            assert!(!kkt.holds(1e-3, 1e-5), "{kkt:?}");
        }
    }
    let (r, l) = hands(&m50);
    let row = Problem::new()
        .with_target(r, [-0.6180, -0.2142, 0.5812])
        .with_target(l, [0.0525, 0.3624, 0.0200]);
    let mut problems = vec![row];
    problems.extend(TARGET_SETS.iter().map(|set| set.problem(r, l)));
    // One hand out of reach, the other reachable: the reachable one stays within the
    // tolerance, also with the heavy DOFs locked (a least-miss displacement weight grown
    // with the free DOFs' lightness had pulled it 70 µm off; found reviewing the change).
    let heavy: Vec<usize> = (0..m50.dof_count())
        .filter(|&i| {
            let name = &m50.dofs()[i].name;
            name.starts_with("spine")
                || name.contains("clavicle")
                || name.contains("shoulder_rotation")
        })
        .collect();
    for factor in [1.0, 1e-4, 1e3] {
        let model = scaled(factor);
        for locked in [vec![], heavy.clone()] {
            let problem = Problem::new()
                .with_target(r, [-1.5, 0.3, 0.4])
                .with_target(l, [0.3, 0.25, 0.35])
                .with_locked(locked.clone());
            let solution = solve(&model, &problem, &SolveOptions::default()).unwrap();
            assert_eq!(solution.status, Status::Unreachable);
            let left = solution.effectors.iter().find(|e| e.effector == l).unwrap();
            assert!(
                left.error <= 1e-5,
                "x{factor}, {} locked: left misses by {:.2e}",
                locked.len(),
                left.error
            );
        }
    }
    for factor in [1e-4, 1e3] {
        let model = scaled(factor);
        assert_eq!(model.weight_unit(), factor);
        for solver in [SolverKind::Reference, SolverKind::Fast] {
            let options = SolveOptions {
                solver,
                ..options()
            };
            for problem in &problems {
                let base = solve(&m50, problem, &options).unwrap();
                let other = solve(&model, problem, &options).unwrap();
                assert_eq!(
                    base.status,
                    Status::Converged,
                    "{solver:?} {:?}",
                    base.message
                );
                assert_eq!(
                    other.status, base.status,
                    "{solver:?} x{factor}: {:?}",
                    other.message
                );
                let relative = (other.objective / factor - base.objective).abs() / base.objective;
                assert!(
                    relative < 1e-4,
                    "{solver:?} x{factor}: objective {relative:.2e} apart"
                );
            }
        }
    }
}

#[test]
fn unreachable_targets_give_the_closest_posture() {
    let model = Model::default_model();
    let (r, l) = hands(&model);
    // Two metres to the right: beyond any arm.
    let far = [-2.0, 0.4, 0.2];
    let problem = Problem::new().with_target(r, far);
    let solution = solve(&model, &problem, &options()).unwrap();
    assert_eq!(solution.status, Status::Unreachable);
    assert!(model.within_limits(&solution.q));
    let miss = solution.effectors[0].error;
    // The whole body leans toward it: the miss is the distance less the reach.
    assert!(miss > 0.8 && miss < 1.6, "miss {miss}");
    // No posture from a sample of random ones comes closer.
    let mut rng = Lcg(99);
    for _ in 0..2000 {
        let q = rng.posture(&model);
        let hand = kinematics::effector_positions(&model, &q)[r];
        let d = (hand - nalgebra::Vector3::from(far)).norm();
        assert!(d >= miss - 1e-6, "a random posture misses by {d} < {miss}");
    }
    // The least miss is the fast solver's too (another method, from other starts; a band
    // and random postures alone had let answers 13 cm short pass), and among the
    // closest postures the least displaced: the free arm stays at neutral.
    let fast = solve(
        &model,
        &problem,
        &SolveOptions {
            solver: SolverKind::Fast,
            ..options()
        },
    )
    .unwrap();
    assert_eq!(fast.status, Status::Unreachable);
    assert!(
        (fast.effectors[0].error - miss).abs() < 1e-4,
        "{} against {miss}",
        fast.effectors[0].error
    );
    for answer in [&solution, &fast] {
        for (i, dof) in model.dofs().iter().enumerate() {
            if dof.name.starts_with("left_") {
                assert!(
                    (answer.q[i] - dof.neutral).abs() < 1e-5,
                    "{} at {}",
                    dof.name,
                    answer.q[i]
                );
            }
        }
    }
    // One unreachable hand does not stop the other from reaching.
    let problem = problem.with_target(l, TARGET_SETS[0].left());
    let solution = solve(&model, &problem, &options()).unwrap();
    assert_eq!(solution.status, Status::Unreachable);
    let left = solution.effectors.iter().find(|e| e.effector == l).unwrap();
    assert!(left.error < 1e-4, "left misses by {}", left.error);
}

/// Targets far beyond reach, as far as a solve accepts: the reference's closest posture
/// comes as close as the fast solver's (within 1 mm; it had been 0.22 m short at 100 m,
/// its squared misses of 1e8 cm^2 throwing SLSQP's first steps far off), and a miss of
/// 1e6 m no longer lets the displacement pull the hands back to neutral (its slack had
/// been 1e-6 of the miss: a metre). Found by an outside review.
#[test]
fn far_targets_give_the_closest_posture_too() {
    let model = Model::default_model();
    let (r, l) = hands(&model);
    let fast_options = SolveOptions {
        solver: SolverKind::Fast,
        ..options()
    };
    let right = |d: f64| Problem::new().with_target(r, [d, 0.0, 0.0]);
    let apart = Problem::new()
        .with_target(r, [-1e6, 0.0, 0.0])
        .with_target(l, [1e6, 0.0, 0.0]);
    for (what, problem) in [
        ("100 m", right(100.0)),
        ("500 m", right(500.0)),
        ("1e6 m", right(1e6)),
        ("both 1e6 m apart", apart),
    ] {
        let reference = solve(&model, &problem, &options()).unwrap();
        let fast = solve(&model, &problem, &fast_options).unwrap();
        assert_eq!(reference.status, Status::Unreachable, "{what}");
        // The sum of the misses (far off, the sum of their squares falls with it).
        let total = |s: &reachpose::Solution| s.effectors.iter().map(|e| e.error).sum::<f64>();
        let (a, b) = (total(&reference), total(&fast));
        assert!(a <= b + 1e-3, "{what}: {a} against {b}");
        // Each hand at least 0.7 m along toward its target (neutral's right hand is 0.18
        // m to the right of frame 0: its miss of a target 1e6 m to the left was 1e6 + 0.18).
        let target_distance = problem.targets[0].position.norm();
        assert!(
            reference.effectors[0].error < target_distance - 0.7,
            "{what}"
        );
    }
}

#[test]
fn warm_starts_converge_to_the_same_posture() {
    let model = Model::default_model();
    let (r, l) = hands(&model);
    let set = TARGET_SETS[0];
    let problem = set.problem(r, l);
    let cold = solve(&model, &problem, &options()).unwrap();
    let next = set.problem_with_right_moved(r, l, [0.0, 0.0, 0.01]);
    let cold_next = solve(&model, &next, &options()).unwrap();
    let warm_next = solve(
        &model,
        &next.clone().with_initial(cold.q.clone()),
        &options(),
    )
    .unwrap();
    assert_converged_answer(&model, &next, &warm_next);
    // SLSQP cannot be handed its quasi-Newton model, so a warm start saves it little
    // (README); the fast solver is the one that profits.
    assert!((warm_next.objective - cold_next.objective).abs() < 1e-6);
    let largest_change = warm_next
        .q
        .iter()
        .zip(&cold_next.q)
        .map(|(a, b)| (a - b).abs())
        .fold(0.0, f64::max);
    assert!(largest_change < 1e-3, "{largest_change}");
}

#[test]
fn locked_dofs_stay_at_their_start_values() {
    let model = Model::default_model();
    let (r, l) = hands(&model);
    let set = TARGET_SETS[0];
    let mut start = model.neutral();
    start[model.dof_index("spine_1_flexion").unwrap()] = 0.1;
    let spine: Vec<usize> = (0..12).collect();
    let problem = set
        .problem(r, l)
        .with_initial(start.clone())
        .with_locked(spine.clone());
    let solution = solve(&model, &problem, &options()).unwrap();
    assert_eq!(solution.status, Status::Converged, "{:?}", solution.message);
    for k in spine {
        assert_eq!(solution.q[k], start[k]);
    }
    assert!(solution.max_error() <= 1e-5);
}

#[test]
fn solves_are_deterministic() {
    let model = Model::default_model();
    let (r, l) = hands(&model);
    let set = TARGET_SETS[2];
    let problem = set.problem(r, l);
    let a = solve(&model, &problem, &options()).unwrap();
    let b = Solver::new(&model).solve(&problem, &options()).unwrap();
    assert_eq!(a.q, b.q);
}

#[test]
fn the_variant_model_solves_with_three_effectors() {
    let model = Model::from_json(VARIANT).unwrap();
    let grip = model.effector_index("r_grip").unwrap();
    let fingertip = model.effector_index("r_fingertip").unwrap();
    let left = model.effector_index("l_grip").unwrap();
    // Grip with the palm and point with the fingertip 6 cm further: the hand's
    // orientation is then constrained as well.
    let mut q = model.neutral();
    q[model.dof_index("r_shoulder_flexion").unwrap()] = 1.2;
    q[model.dof_index("r_elbow_flexion").unwrap()] = 0.6;
    let problem = reachable_problem(&model, &q, &[grip, fingertip, left]);
    let solution = solve(&model, &problem, &options()).unwrap();
    assert_converged_answer(&model, &problem, &solution);
    // The posture the targets came from is feasible: the optimum is no worse.
    let generating = reachpose::measure::joint_displacement(&model, &q);
    assert!(solution.objective <= generating + 1e-9);
}

#[test]
fn no_targets_is_the_neutral_posture() {
    let model = Model::from_json(VARIANT).unwrap();
    let solution = solve(&model, &Problem::new(), &options()).unwrap();
    assert_eq!(solution.status, Status::Converged);
    assert_eq!(solution.q, model.neutral());
    assert_eq!(solution.objective, 0.0);
}

#[test]
fn bad_input_is_an_error_naming_what_is_wrong() {
    let model = Model::default_model();
    let (r, _) = hands(&model);
    let cases: Vec<(Problem, SolveOptions, &str)> = vec![
        (
            Problem::new().with_target(r, [f64::NAN, 0.0, 0.0]),
            options(),
            "right_hand",
        ),
        (
            Problem::new().with_target(r, [0.0, f64::INFINITY, 0.0]),
            options(),
            "y",
        ),
        (
            Problem::new().with_target(r, [0.0, 0.0, -1e300]),
            options(),
            "z = -1e300",
        ),
        (
            Problem::new().with_target(7, [0.0, 0.0, 0.0]),
            options(),
            "7",
        ),
        (
            Problem::new()
                .with_target(r, [0.0, 0.0, 0.0])
                .with_target(r, [0.1, 0.0, 0.0]),
            options(),
            "two targets",
        ),
        (Problem::new().with_initial(vec![0.0; 29]), options(), "29"),
        (
            Problem::new().with_initial({
                let mut q = vec![0.0; 30];
                q[17] = f64::NAN;
                q
            }),
            options(),
            "right_elbow_flexion",
        ),
        (Problem::new().with_locked(vec![30]), options(), "30"),
        (
            Problem::new(),
            SolveOptions {
                tolerance: -1.0,
                ..options()
            },
            "tolerance",
        ),
        (
            // Finer than doubles resolve at body scale: reachable targets were answered
            // `unreachable`.
            Problem::new(),
            SolveOptions {
                tolerance: 1e-300,
                ..options()
            },
            "1e-300",
        ),
    ];
    for (problem, options, needle) in cases {
        let err: SolveError = solve(&model, &problem, &options).unwrap_err();
        assert!(err.to_string().contains(needle), "{err} lacks {needle}");
        // The same check on its own, as a batch makes it before solving any row.
        let checked = reachpose::solve::check_problem(&model, &problem, &options);
        assert_eq!(checked.unwrap_err().to_string(), err.to_string());
    }
}

/// Weights above about 1e154: the reference solver's variable scale, the square root of
/// the product of a DOF's two weights, overflowed to infinity, made every scaled variable
/// NaN and panicked in the KKT check's SVD ("Singular value was NaN", exit 1 in the CLI).
/// Such weights are now refused (`MAX_WEIGHT`); the largest allowed one solves.
#[test]
fn huge_weights_do_not_overflow_the_variable_scale() {
    let arm = r#"{"format": "reachpose-model/1", "name": "heavy_arm",
        "dofs": [
          {"name": "shoulder", "lower": -3, "upper": 3, "neutral": 0,
           "weight_neg": 1e12, "weight_pos": 1e12},
          {"name": "elbow", "lower": -3, "upper": 3, "neutral": 0.5,
           "weight_neg": 1, "weight_pos": 2}],
        "frames": [
          {"name": "upper_arm", "parent": null, "theta": 0, "d": 0, "a": 0.3, "alpha": 0, "dof": 0},
          {"name": "forearm", "parent": "upper_arm", "theta": 0, "d": 0, "a": 0.25, "alpha": 0, "dof": 1}],
        "end_effectors": [{"name": "hand", "frame": "forearm", "point": [0, 0, 0]}]}"#;
    let model = Model::from_json(arm).unwrap();
    for solver in [SolverKind::Fast, SolverKind::Reference] {
        for target in [[0.2, 0.3, 0.0], [2.0, 2.0, 0.0]] {
            let problem = Problem::new().with_target(0, target);
            let options = SolveOptions {
                solver,
                ..options()
            };
            let solution = solve(&model, &problem, &options).unwrap();
            assert!(solution.q.iter().all(|v| v.is_finite()), "{solution:?}");
            assert!(model.within_limits(&solution.q));
            assert!(solution.objective.is_finite() && solution.effectors[0].error.is_finite());
        }
    }
    let heavier = arm.replacen("1e12", "1e200", 1);
    let err = Model::from_json(&heavier).unwrap_err();
    assert!(err.to_string().contains("weight_neg"), "{err}");
}

/// A DOF whose limits meet (lower = neutral = upper, which the model format allows, or
/// nearly, within the KKT check's AT_LIMIT) is a fixed joint: both solvers answer as if
/// it were locked. It was a variable on both of
/// its limits at once, whose multiplier the KKT check required to be >= 0: the
/// reference answered not_converged and the fast solver not_converged or a far worse
/// optimum (found by an outside audit on a 7-DOF arm).
#[test]
fn a_dof_whose_limits_meet_is_a_fixed_joint() {
    let model = Model::default_model();
    let (r, l) = hands(&model);
    let fixed = [
        model.dof_index("spine_4_twist").unwrap(),
        model.dof_index("right_shoulder_flexion").unwrap(),
    ];
    let mut document: serde_json::Value = serde_json::from_str(&model.to_json()).unwrap();
    // One exactly, one to round-off (limits converted from degrees, say).
    for (&i, gap) in fixed.iter().zip([0.0, 1e-9]) {
        let dof = &mut document["dofs"][i];
        let value = dof["neutral"].as_f64().unwrap();
        dof["lower"] = value.into();
        dof["upper"] = (value + gap).into();
    }
    let fixed_model = Model::from_json(&document.to_string()).unwrap();
    let mut rng = Lcg(2027);
    for solver in [SolverKind::Reference, SolverKind::Fast] {
        let options = SolveOptions {
            solver,
            ..SolveOptions::default()
        };
        for _ in 0..6 {
            let q = rng.posture(&fixed_model);
            let problem = reachable_problem(&fixed_model, &q, &[r, l]);
            let solution = solve(&fixed_model, &problem, &options).unwrap();
            assert_eq!(
                solution.status,
                Status::Converged,
                "{solver:?}: {:?}",
                solution.message
            );
            for &i in &fixed {
                assert_eq!(solution.q[i], fixed_model.dofs()[i].neutral);
            }
            let mut ws = Workspace::new(&fixed_model);
            let kkt = kkt_residuals(&fixed_model, &mut ws, &problem, &solution.q);
            assert!(
                kkt.holds(options.kkt_tolerance, options.tolerance),
                "{kkt:?}"
            );
            // The same problem stated with locks on the unchanged model.
            let locked = problem.clone().with_locked(fixed.to_vec());
            let by_locks = solve(&model, &locked, &options).unwrap();
            assert!(
                solution.objective <= by_locks.objective * (1.0 + 1e-4) + 1e-9,
                "{solver:?}: {} against {} with locks",
                solution.objective,
                by_locks.objective
            );
        }
    }
}
