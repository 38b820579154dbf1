//! The fast solver against the reference (SLSQP) as the oracle (issue 3).
//! The 10,000-row comparison is `examples/compare_solvers.rs` (release build).

use nalgebra::{DMatrix, Vector3};
use reachpose::kinematics::{
    Workspace, add_weighted_position_hessian, effector_jacobians, forward_kinematics,
};
use reachpose::sampling::Lcg;
use reachpose::{
    Model, Problem, Solution, SolveOptions, Solver, SolverKind, Status, kinematics, paper,
};

fn fast() -> SolveOptions {
    SolveOptions {
        solver: SolverKind::Fast,
        ..Default::default()
    }
}

fn reference() -> SolveOptions {
    SolveOptions {
        solver: SolverKind::Reference,
        ..Default::default()
    }
}

fn hands(model: &Model) -> (usize, usize) {
    (
        model.effector_index("right_hand").unwrap(),
        model.effector_index("left_hand").unwrap(),
    )
}

/// Paper target set `set`, both hands.
fn paper_problem(model: &Model, set: &paper::TargetSet) -> Problem {
    let (right, left) = hands(model);
    set.problem(right, left)
}

/// Paper target set `set` with the right target moved 1 cm up: the warm-start move.
fn paper_problem_right_raised(model: &Model, set: &paper::TargetSet) -> Problem {
    let (right, left) = hands(model);
    set.problem_with_right_moved(right, left, [0.0, 0.0, 0.01])
}

fn reachable_problem(model: &Model, q: &[f64]) -> Problem {
    let (right, left) = hands(model);
    let p = kinematics::effector_positions(model, q);
    Problem::new()
        .with_target(right, p[right].into())
        .with_target(left, p[left].into())
}

fn assert_sane(model: &Model, solution: &Solution) {
    assert!(solution.q.iter().all(|v| v.is_finite()), "NaN in q");
    assert!(model.within_limits(&solution.q), "q outside the limits");
    assert!(solution.objective.is_finite());
}

fn kkt_holds(solver: &mut Solver, problem: &Problem, solution: &Solution) -> bool {
    let options = fast();
    solver
        .kkt(problem, &solution.q)
        .holds(options.kkt_tolerance, options.tolerance)
}

#[test]
fn position_hessian_matches_finite_differences() {
    let model = Model::default_model();
    let n = model.dof_count();
    let mut rng = Lcg(7);
    let mut ws = Workspace::new(&model);
    for _ in 0..5 {
        let q = rng.posture(&model);
        let weight = Vector3::new(
            rng.next_unit() - 0.5,
            rng.next_unit() - 0.5,
            rng.next_unit() - 0.5,
        );
        for effector in 0..model.effector_count() {
            forward_kinematics(&model, &mut ws, &q);
            effector_jacobians(&model, &mut ws);
            let mut exact = DMatrix::zeros(n, n);
            add_weighted_position_hessian(&model, &ws, effector, &weight, &mut exact);
            // Central differences of weight . J columns.
            let h = 1e-6;
            for j in 0..n {
                let mut plus = q.clone();
                plus[j] += h;
                let mut minus = q.clone();
                minus[j] -= h;
                forward_kinematics(&model, &mut ws, &plus);
                effector_jacobians(&model, &mut ws);
                let up = weight.transpose() * ws.jacobian(effector);
                forward_kinematics(&model, &mut ws, &minus);
                effector_jacobians(&model, &mut ws);
                let down = weight.transpose() * ws.jacobian(effector);
                for i in 0..n {
                    let numeric = (up[i] - down[i]) / (2.0 * h);
                    assert!(
                        (numeric - exact[(i, j)]).abs() < 1e-6,
                        "d2x/dq{i}dq{j}: exact {} numeric {numeric}",
                        exact[(i, j)]
                    );
                }
            }
        }
    }
}

#[test]
fn paper_sets_match_the_reference() {
    let model = Model::default_model();
    let mut solver = Solver::new(&model);
    for set in paper::TARGET_SETS {
        let problem = paper_problem(&model, &set);
        let oracle = solver.solve(&problem, &reference()).unwrap();
        let answer = solver.solve(&problem, &fast()).unwrap();
        assert_sane(&model, &answer);
        assert_eq!(answer.status, Status::Converged, "set {}", set.number);
        assert_eq!(oracle.status, Status::Converged, "set {}", set.number);
        assert!(answer.max_error() <= fast().tolerance);
        assert!(kkt_holds(&mut solver, &problem, &answer));
        let relative = (answer.objective - oracle.objective) / oracle.objective;
        assert!(
            relative <= 1e-4,
            "set {}: fast {} reference {}",
            set.number,
            answer.objective,
            oracle.objective
        );
        // A cold solve runs the SQP from 4 designed and 3 spread postures (the lowest
        // objective wins), each after up to 30 approach steps: iterations count them all.
        assert!(
            answer.iterations <= 9 * 30,
            "set {}: {}",
            set.number,
            answer.iterations
        );
    }
}

/// The fast solver converges on `problem` (random row `row`) to the reference's
/// objective or lower, at a KKT point.
fn assert_reaches_the_reference_optimum(solver: &mut Solver, problem: &Problem, row: usize) {
    assert_reaches_the_reference_optimum_with(solver, problem, row, &fast());
}

/// [`assert_reaches_the_reference_optimum`] with these fast-solver options.
fn assert_reaches_the_reference_optimum_with(
    solver: &mut Solver,
    problem: &Problem,
    row: usize,
    options: &SolveOptions,
) {
    let oracle = solver.solve(problem, &reference()).unwrap();
    let answer = solver.solve(problem, options).unwrap();
    assert_eq!(answer.status, Status::Converged, "row {row}");
    assert!(
        answer.objective <= oracle.objective * (1.0 + 1e-4),
        "row {row}: fast {} reference {}",
        answer.objective,
        oracle.objective
    );
    assert!(kkt_holds(solver, problem, &answer));
}

#[test]
fn a_straight_elbow_at_neutral_does_not_trap_a_cold_solve() {
    // Rows 25, 159 and 172 of seed 2024: neutral (where the elbows sit on their limit,
    // straight) and the spread starts all end 5-8 % above the reference's objective; a
    // designed start with a bent elbow finds the reference's optimum.
    let model = Model::default_model();
    let mut solver = Solver::new(&model);
    let mut rng = Lcg(2024);
    let postures: Vec<Vec<f64>> = (0..173).map(|_| rng.posture(&model)).collect();
    for row in [25, 159, 172] {
        let problem = reachable_problem(&model, &postures[row]);
        assert_reaches_the_reference_optimum(&mut solver, &problem, row);
    }
}

#[test]
fn the_first_run_approaches_as_the_reference_does() {
    // Rows 15, 42 and 58 of seed 12345, one start: approaching by the hand equations, the
    // run ended 2-13 % above the reference's objective; approaching by the paper's squared
    // distance, as SLSQP linearises it, it reaches the reference's optimum.
    let model = Model::default_model();
    let mut solver = Solver::new(&model);
    let mut rng = Lcg(12345);
    let postures: Vec<Vec<f64>> = (0..59).map(|_| rng.posture(&model)).collect();
    let one_start = SolveOptions {
        starts: 1,
        ..fast()
    };
    for row in [15, 42, 58] {
        let problem = reachable_problem(&model, &postures[row]);
        assert_reaches_the_reference_optimum_with(&mut solver, &problem, row, &one_start);
    }
}

/// The repository's variant model (other names, 29 DOFs, three end-effectors) with its
/// elbows bent 0.5 rad at neutral, a fifth of their range.
fn variant_with_bent_elbows() -> Model {
    let mut file = Model::from_json(include_str!("data/variant.json"))
        .unwrap()
        .to_file();
    for dof in &mut file.dofs {
        if dof.name.ends_with("elbow_flexion") {
            dof.neutral = 0.5;
        }
    }
    Model::compile(&file).unwrap()
}

#[test]
fn an_elbow_bent_at_neutral_is_still_tried_straight() {
    // Rows 259, 332 and 357 of seed 31: the reference's optima have an arm straight on
    // its elbow limit. When only elbows whose neutral sat on that limit got a straight
    // and a bent start, every start ended 5-22 % above it.
    let model = variant_with_bent_elbows();
    let (grip, other_grip) = (0, 1);
    let mut solver = Solver::new(&model);
    let mut rng = Lcg(31);
    let postures: Vec<Vec<f64>> = (0..358).map(|_| rng.posture(&model)).collect();
    for row in [259, 332, 357] {
        let problem =
            reachpose::sampling::reachable_problem(&model, &postures[row], &[grip, other_grip]);
        assert_reaches_the_reference_optimum(&mut solver, &problem, row);
    }
}

#[test]
fn random_reachable_targets_converge_with_kkt() {
    let model = Model::default_model();
    let mut solver = Solver::new(&model);
    let mut rng = Lcg(2024);
    let rows = 200;
    let mut converged = 0;
    for _ in 0..rows {
        let q = rng.posture(&model);
        let problem = reachable_problem(&model, &q);
        let answer = solver.solve(&problem, &fast()).unwrap();
        assert_sane(&model, &answer);
        if answer.status == Status::Converged {
            converged += 1;
            // At the aim, half the tolerance, as the reference's answers are (the move
            // into the ball once took hands to 0.996 of the tolerance).
            assert!(
                answer.max_error() <= 0.6 * fast().tolerance,
                "miss {}",
                answer.max_error()
            );
            assert!(kkt_holds(&mut solver, &problem, &answer));
        }
    }
    // The release-build comparison over 10,000 rows is in examples/compare_solvers.rs.
    assert!(
        converged as f64 >= 0.995 * rows as f64,
        "{converged} of {rows} converged"
    );
}

/// `SolveOptions::starts`: a cold solve runs at most that many starts, the first of
/// them the same run whatever the count, so more starts never end higher.
#[test]
fn fewer_starts_cost_fewer_iterations_and_never_end_lower() {
    let model = Model::default_model();
    let mut solver = Solver::new(&model);
    let mut rng = Lcg(77);
    let one = SolveOptions {
        starts: 1,
        ..fast()
    };
    let (mut iterations_one, mut iterations_all, mut lower_with_all) = (0, 0, 0);
    for _ in 0..100 {
        let problem = reachable_problem(&model, &rng.posture(&model));
        let single = solver.solve(&problem, &one).unwrap();
        let all = solver.solve(&problem, &fast()).unwrap();
        assert_eq!(single.status, Status::Converged);
        assert_eq!(all.status, Status::Converged);
        assert!(kkt_holds(&mut solver, &problem, &single));
        assert!(
            all.objective <= single.objective * (1.0 + 1e-12),
            "{} starts ended at {}, one at {}",
            reachpose::solve::DEFAULT_STARTS,
            all.objective,
            single.objective
        );
        if all.objective < single.objective * (1.0 - 1e-4) {
            lower_with_all += 1;
        }
        iterations_one += single.iterations;
        iterations_all += all.iterations;
    }
    // A few rows need the other starts (about 6 % of random reachable rows).
    assert!(
        lower_with_all >= 1,
        "no row found a lower optimum with more starts"
    );
    assert!(
        2 * iterations_one < iterations_all,
        "one start: {iterations_one} iterations, all: {iterations_all}"
    );
}

#[test]
fn zero_starts_is_bad_input() {
    let model = Model::default_model();
    let problem = paper_problem(&model, &paper::TARGET_SETS[0]);
    let none = SolveOptions {
        starts: 0,
        ..fast()
    };
    let error = Solver::new(&model).solve(&problem, &none).unwrap_err();
    assert!(error.to_string().contains("starts"), "{error}");
}

#[test]
fn unreachable_targets_miss_as_the_reference_does() {
    let model = Model::default_model();
    let (right, left) = hands(&model);
    let mut solver = Solver::new(&model);
    // Paper set 2 with the right target 1.5 m further out: every start's least-miss run
    // ended with the left elbow straight on its limit, the left hand 3.5 cm short of a
    // target it reaches with the elbow bent (the total miss 8 mm above the reference's).
    let set = paper::TARGET_SETS[1];
    let mut far = set.right();
    far[0] += 1.5;
    let problems = [
        Problem::new().with_target(right, [-2.0, 0.3, 0.5]),
        Problem::new()
            .with_target(right, [-0.3, 0.2, 2.0])
            .with_target(left, [0.3, 0.2, 0.3]),
        Problem::new()
            .with_target(right, [-2.0, 0.0, 0.0])
            .with_target(left, [2.0, 0.0, 0.0]),
        Problem::new()
            .with_target(right, far)
            .with_target(left, set.left()),
    ];
    for problem in &problems {
        let oracle = solver.solve(problem, &reference()).unwrap();
        let answer = solver.solve(problem, &fast()).unwrap();
        assert_sane(&model, &answer);
        assert_eq!(answer.status, Status::Unreachable);
        assert_eq!(oracle.status, Status::Unreachable);
        // The contract's miss: the least total (root of the summed squares). The
        // reference trades up to ~1e-6 m of it for a lower objective, so the split
        // between the hands may differ by more than the total does.
        let total = |s: &Solution| {
            s.effectors
                .iter()
                .map(|e| e.error * e.error)
                .sum::<f64>()
                .sqrt()
        };
        assert!(
            (total(&answer) - total(&oracle)).abs() <= 1e-4,
            "total miss {} vs reference {}",
            total(&answer),
            total(&oracle)
        );
    }
}

#[test]
fn a_heavy_weight_does_not_trade_the_miss_for_displacement() {
    // The least-miss phase minimises the miss plus a small multiple of the displacement.
    // A weight far above the built-in bodies' largest (1,000), as a model may give a DOF
    // it wants held, made that multiple outweigh the miss: the arm stayed near neutral,
    // up to 13 cm farther from the target than the closest posture.
    for weight in [1e7, 1e10, 1e12] {
        let json = PLANAR_TWO_LINKS.replacen(
            r#""weight_neg": 1.0, "weight_pos": 1.0"#,
            &format!(r#""weight_neg": {weight:e}, "weight_pos": {weight:e}"#),
            1,
        );
        let model = Model::from_json(&json).unwrap();
        let tip = model.effector_index("tip").unwrap();
        let problem = Problem::new().with_target(tip, [2.0, 2.0, 0.0]);
        let mut solver = Solver::new(&model);
        let answer = solver.solve(&problem, &fast()).unwrap();
        let oracle = solver.solve(&problem, &reference()).unwrap();
        assert_eq!(answer.status, Status::Unreachable);
        assert_eq!(oracle.status, Status::Unreachable);
        // Closest: the arm straight along the target's direction, q0 = pi / 4.
        let miss = answer.effectors[0].error;
        assert!(
            miss <= oracle.effectors[0].error + 1e-6,
            "weight {weight:e}: miss {miss} against the reference's {}",
            oracle.effectors[0].error
        );
        assert!(
            (answer.q[0] - std::f64::consts::FRAC_PI_4).abs() < 1e-3,
            "{:?}",
            answer.q
        );
    }
}

#[test]
fn one_hand_out_of_reach_costs_no_displacement_crawl_per_start() {
    // The least-miss phase compares its starts on the miss alone and settles the
    // displacement of the one it keeps: settling every start (hundreds of steps each
    // along the valley of equally close postures) took 6,773 iterations here, 447 now.
    let model = Model::default_model();
    let (right, left) = hands(&model);
    let mut solver = Solver::new(&model);
    let problem = Problem::new()
        .with_target(right, [-2.0, 0.5, 0.3])
        .with_target(left, [0.3, 0.4, 0.2]);
    let answer = solver.solve(&problem, &fast()).unwrap();
    assert_sane(&model, &answer);
    assert_eq!(answer.status, Status::Unreachable);
    assert!(answer.iterations < 1500, "{} iterations", answer.iterations);
    let error = |solution: &Solution, effector: usize| {
        let result = solution.effectors.iter().find(|e| e.effector == effector);
        result.unwrap().error
    };
    assert!(error(&answer, left) < 1e-5, "{}", error(&answer, left));
    let oracle = solver.solve(&problem, &reference()).unwrap();
    assert_eq!(oracle.status, Status::Unreachable);
    assert!((error(&answer, right) - error(&oracle, right)).abs() < 1e-5);
}

#[test]
fn degenerate_cases_give_the_reference_status() {
    let model = Model::default_model();
    let (right, left) = hands(&model);
    let mut solver = Solver::new(&model);
    let neutral = model.neutral();
    // The right arm straight out forward at full stretch (elbow on its limit).
    let mut stretched = neutral.clone();
    stretched[model.dof_index("right_shoulder_flexion").unwrap()] = std::f64::consts::FRAC_PI_2;
    let reach = kinematics::effector_positions(&model, &stretched)[right];
    // Full stretch from the most extended spine and clavicle: the farthest point ahead.
    let mut farthest = stretched.clone();
    for (i, d) in model.dofs().iter().enumerate().take(12) {
        farthest[i] = if d.name.ends_with("flexion") {
            d.upper
        } else {
            d.neutral
        };
    }
    farthest[model.dof_index("right_clavicle_protraction").unwrap()] =
        model.dofs()[model.dof_index("right_clavicle_protraction").unwrap()].upper;
    let far = kinematics::effector_positions(&model, &farthest)[right];
    let spine = model.frame_index("spine_3_twist").unwrap();
    let on_spine = kinematics::frame_transforms(&model, &neutral)[spine]
        .translation
        .vector;
    let cases = [
        (
            "arm at full stretch",
            Problem::new().with_target(right, reach.into()),
        ),
        (
            "farthest reach",
            Problem::new().with_target(right, far.into()),
        ),
        (
            "hands at the same point",
            Problem::new()
                .with_target(right, [0.0, 0.3, 0.35])
                .with_target(left, [0.0, 0.3, 0.35]),
        ),
        (
            "target on the spine",
            Problem::new().with_target(right, on_spine.into()),
        ),
        ("neutral hands", reachable_problem(&model, &neutral)),
    ];
    for (name, problem) in &cases {
        let oracle = solver.solve(problem, &reference()).unwrap();
        let answer = solver.solve(problem, &fast()).unwrap();
        assert_sane(&model, &answer);
        assert_eq!(
            answer.status,
            oracle.status,
            "{name}: fast {:?} (miss {:.2e}), reference (miss {:.2e})",
            answer.message,
            answer.max_error(),
            oracle.max_error()
        );
        if answer.status == Status::Converged {
            assert!(kkt_holds(&mut solver, problem, &answer), "{name}");
        }
    }
}

#[test]
fn limit_bound_targets_give_the_reference_status() {
    let model = Model::default_model();
    let mut solver = Solver::new(&model);
    // Every DOF on a limit: the answer has many active limits.
    let mut rng = Lcg(99);
    for _ in 0..5 {
        let q: Vec<f64> = model
            .dofs()
            .iter()
            .map(|d| {
                if rng.next_unit() < 0.5 {
                    d.lower
                } else {
                    d.upper
                }
            })
            .collect();
        let problem = reachable_problem(&model, &q);
        let oracle = solver.solve(&problem, &reference()).unwrap();
        let answer = solver.solve(&problem, &fast()).unwrap();
        assert_sane(&model, &answer);
        if oracle.status == Status::Converged {
            assert_eq!(answer.status, Status::Converged, "{:?}", answer.message);
        }
    }
}

#[test]
fn locked_dofs_keep_their_start_values() {
    let model = Model::default_model();
    let (right, _) = hands(&model);
    let mut solver = Solver::new(&model);
    let mut start = model.neutral();
    let locked = vec![0, 4, 14, 17];
    start[4] = 0.1;
    start[14] = 0.3;
    start[17] = 0.5;
    let problem = Problem::new()
        .with_target(right, [-0.35, 0.15, 0.35])
        .with_initial(start.clone())
        .with_locked(locked.clone());
    let answer = solver.solve(&problem, &fast()).unwrap();
    assert_sane(&model, &answer);
    assert_eq!(answer.status, Status::Converged, "{:?}", answer.message);
    for &i in &locked {
        assert_eq!(answer.q[i], start[i]);
    }
    assert!(kkt_holds(&mut solver, &problem, &answer));
}

#[test]
fn locked_dofs_stay_put_after_a_free_solve_moved_them() {
    // The scratch postures of a thread outlive a solve: locking the DOFs a free solve
    // moved most must still keep them at their start.
    let model = Model::default_model();
    let (right, _) = hands(&model);
    let mut solver = Solver::new(&model);
    let target = [-0.35, 0.15, 0.35];
    let free = solver
        .solve(&Problem::new().with_target(right, target), &fast())
        .unwrap();
    let neutral = model.neutral();
    let mut moved: Vec<usize> = (0..model.dof_count()).collect();
    moved.sort_by(|&a, &b| {
        let (da, db) = (
            (free.q[a] - neutral[a]).abs(),
            (free.q[b] - neutral[b]).abs(),
        );
        db.total_cmp(&da)
    });
    moved.truncate(2);
    assert!((free.q[moved[1]] - neutral[moved[1]]).abs() > 0.1);
    let problem = Problem::new()
        .with_target(right, target)
        .with_locked(moved.clone());
    let answer = solver.solve(&problem, &fast()).unwrap();
    assert_sane(&model, &answer);
    for &i in &moved {
        assert_eq!(answer.q[i], neutral[i], "locked DOF {i} moved");
    }
}

#[test]
fn warm_start_after_a_small_move_is_cheap() {
    let model = Model::default_model();
    let mut solver = Solver::new(&model);
    for set in paper::TARGET_SETS {
        let problem = paper_problem(&model, &set);
        let first = solver.solve(&problem, &fast()).unwrap();
        assert_eq!(first.status, Status::Converged);
        let next = paper_problem_right_raised(&model, &set).with_initial(first.q.clone());
        let warm = solver.solve(&next, &fast()).unwrap();
        assert_eq!(warm.status, Status::Converged, "{:?}", warm.message);
        assert!(
            warm.iterations <= 6 && warm.iterations < first.iterations,
            "set {}: warm {} iterations, cold {}",
            set.number,
            warm.iterations,
            first.iterations
        );
        assert!(kkt_holds(&mut solver, &next, &warm));
    }
}

/// Live posing solves each frame from the last answer. A target moved back and forth must
/// bring the posture back, not let it creep along a flat valley of the objective (a
/// first step on the last frame's QP, tried, did: 1e-3 rad after 2,000 frames).
#[test]
fn warm_frames_back_and_forth_do_not_creep() {
    let model = Model::default_model();
    let mut solver = Solver::new(&model);
    for set in paper::TARGET_SETS {
        let home = paper_problem(&model, &set);
        let away = paper_problem_right_raised(&model, &set);
        let mut q = solver.solve(&home, &fast()).unwrap().q;
        let mut first_return: Option<Solution> = None;
        for frame in 0..400 {
            let problem = if frame % 2 == 0 { &away } else { &home };
            let solution = solver
                .solve(&problem.clone().with_initial(q.clone()), &fast())
                .unwrap();
            assert_eq!(
                solution.status,
                Status::Converged,
                "set {} frame {frame}",
                set.number
            );
            if frame % 2 == 1 {
                let first = first_return.get_or_insert_with(|| solution.clone());
                let creep = first
                    .q
                    .iter()
                    .zip(&solution.q)
                    .fold(0.0f64, |a, (x, y)| a.max((x - y).abs()));
                assert!(
                    creep < 1e-5,
                    "set {} frame {frame}: crept {creep} rad",
                    set.number
                );
                assert!(kkt_holds(&mut solver, problem, &solution));
            }
            q = solution.q;
        }
    }
}

#[test]
fn no_targets_or_nothing_free() {
    let model = Model::default_model();
    let (right, _) = hands(&model);
    let mut solver = Solver::new(&model);
    let answer = solver.solve(&Problem::new(), &fast()).unwrap();
    assert_eq!(answer.status, Status::Converged);
    assert_eq!(answer.q, model.neutral());
    let all: Vec<usize> = (0..model.dof_count()).collect();
    let problem = Problem::new()
        .with_target(right, [-0.3, 0.2, 0.3])
        .with_locked(all);
    let answer = solver.solve(&problem, &fast()).unwrap();
    assert_eq!(answer.status, Status::Unreachable);
    assert_eq!(answer.q, model.neutral());
}

/// A two-link planar arm (2 DOFs) with one end-effector `tip`.
const PLANAR_TWO_LINKS: &str = r#"{
  "format": "reachpose-model/1", "name": "planar2", "description": "two links",
  "dofs": [
    {"name": "q0", "lower": -1.5, "upper": 1.5, "neutral": 0.0, "weight_neg": 1.0, "weight_pos": 1.0},
    {"name": "q1", "lower": -1.5, "upper": 1.5, "neutral": 0.0, "weight_neg": 1.0, "weight_pos": 1.0}
  ],
  "frames": [
    {"name": "link0", "parent": null, "theta": 0.0, "d": 0.0, "a": 0.2, "alpha": 1.5708, "dof": 0},
    {"name": "link1", "parent": "link0", "theta": 0.0, "d": 0.0, "a": 0.2, "alpha": 0.0, "dof": 1}
  ],
  "end_effectors": [{"name": "tip", "frame": "link1", "point": [0.0, 0.0, 0.0]}]
}"#;

#[test]
fn fewer_free_dofs_than_hand_rows_are_answered() {
    // Three equations for two DOFs: the QP's buffers over the hand rows are longer than
    // those over the DOFs (this once indexed past the end of one).
    let model = Model::from_json(PLANAR_TWO_LINKS).unwrap();
    let tip = model.effector_index("tip").unwrap();
    let reached = kinematics::effector_positions(&model, &[0.4, 0.4])[tip];
    let problem = Problem::new().with_target(tip, reached.into());
    let mut solver = Solver::new(&model);
    let answer = solver.solve(&problem, &fast()).unwrap();
    assert_sane(&model, &answer);
    assert_eq!(answer.status, Status::Converged, "{:?}", answer.message);
    assert!((answer.q[0] - 0.4).abs() < 1e-4 && (answer.q[1] - 0.4).abs() < 1e-4);
    let reference = solver.solve(&problem, &reference()).unwrap();
    assert_eq!(reference.status, Status::Converged);
    assert!((answer.objective - reference.objective).abs() <= 1e-4 * reference.objective);

    // The built-in body with all but the right elbow and shoulder flexion locked: 2 free
    // DOFs, 6 hand rows (the left hand's target where it stays).
    let model = Model::default_model();
    let (right, left) = hands(&model);
    let (shoulder, elbow) = (
        model.dof_index("right_shoulder_flexion").unwrap(),
        model.dof_index("right_elbow_flexion").unwrap(),
    );
    let mut bent = model.neutral();
    bent[shoulder] += 0.5;
    bent[elbow] += 0.7;
    let hands_there = kinematics::effector_positions(&model, &bent);
    let problem = Problem::new()
        .with_target(right, hands_there[right].into())
        .with_target(left, hands_there[left].into())
        .with_locked(
            (0..model.dof_count())
                .filter(|&i| i != shoulder && i != elbow)
                .collect(),
        );
    let answer = Solver::new(&model).solve(&problem, &fast()).unwrap();
    assert_eq!(answer.status, Status::Converged, "{:?}", answer.message);
    assert!((answer.q[shoulder] - bent[shoulder]).abs() < 1e-4);
    assert!((answer.q[elbow] - bent[elbow]).abs() < 1e-4);
}

#[test]
fn a_wide_tolerance_is_the_papers_ball() {
    // The hands equations' answer is the centre of each tolerance ball; with a ball of
    // centimetres the optimum lies on it (or inside, for a hand that needs no pull), as
    // the reference's squared-distance constraint finds.
    let model = Model::default_model();
    let (right, left) = hands(&model);
    let mut solver = Solver::new(&model);
    let neutral_hands = kinematics::effector_positions(&model, &model.neutral());
    let near_neutral =
        |e: usize, by: [f64; 3]| -> [f64; 3] { (neutral_hands[e] + Vector3::from(by)).into() };
    let cases = [
        (paper_problem(&model, &paper::TARGET_SETS[0]), 0.02),
        (paper_problem(&model, &paper::TARGET_SETS[0]), 0.1),
        (paper_problem(&model, &paper::TARGET_SETS[1]), 0.04),
        (paper_problem(&model, &paper::TARGET_SETS[2]), 0.06),
        // The left hand needs no pull: inside its ball.
        (
            Problem::new()
                .with_target(right, paper::TARGET_SETS[0].right())
                .with_target(left, near_neutral(left, [0.0, 0.06, 0.04])),
            0.1,
        ),
        // Both hands within reach of neutral.
        (
            Problem::new()
                .with_target(right, near_neutral(right, [0.0, 0.03, 0.0]))
                .with_target(left, near_neutral(left, [0.02, 0.01, 0.0])),
            0.1,
        ),
        // A target 3 cm beyond the right hand's reach, within its 5 cm ball.
        (
            Problem::new().with_target(right, [-0.706, 0.353, 0.883]),
            0.1,
        ),
    ];
    for (k, (problem, tolerance)) in cases.iter().enumerate() {
        let options = |solver| SolveOptions {
            solver,
            tolerance: *tolerance,
            ..Default::default()
        };
        let fast = solver.solve(problem, &options(SolverKind::Fast)).unwrap();
        let reference = solver
            .solve(problem, &options(SolverKind::Reference))
            .unwrap();
        assert_eq!(
            fast.status,
            Status::Converged,
            "case {k}: {:?}",
            fast.message
        );
        assert_eq!(reference.status, Status::Converged, "case {k}");
        assert!(fast.max_error() <= *tolerance, "case {k}");
        assert!(
            fast.objective <= reference.objective * (1.0 + 1e-3) + 1e-9,
            "case {k}: fast {} against the reference's {}",
            fast.objective,
            reference.objective
        );
    }
}

#[test]
fn a_ball_of_decimetres_is_the_papers_ball_too() {
    // On balls of 20 to 50 cm radius the aims' direction turns far from where the hand is
    // first pulled, and the rounds that bisect distance and direction stopped short: at a
    // 0.5 m tolerance the answer was 2.9 times the reference's objective, and higher than
    // at 0.4 m. A wider tolerance must never answer higher.
    let model = Model::default_model();
    let (right, _) = hands(&model);
    let problem = Problem::new().with_target(right, [-0.3, 0.1, 0.35]);
    let mut solver = Solver::new(&model);
    let mut narrower = f64::INFINITY;
    for tolerance in [0.3, 0.4, 0.5, 0.6, 1.0] {
        let options = |solver| SolveOptions {
            solver,
            tolerance,
            ..Default::default()
        };
        let fast = solver.solve(&problem, &options(SolverKind::Fast)).unwrap();
        let reference = solver
            .solve(&problem, &options(SolverKind::Reference))
            .unwrap();
        assert_eq!(
            fast.status,
            Status::Converged,
            "{tolerance}: {:?}",
            fast.message
        );
        assert!(fast.max_error() <= tolerance);
        assert!(
            fast.objective <= reference.objective * (1.0 + 1e-3) + 1e-6,
            "tolerance {tolerance}: fast {} against the reference's {}",
            fast.objective,
            reference.objective
        );
        assert!(fast.objective <= narrower, "tolerance {tolerance}");
        narrower = fast.objective;
    }
}

/// m50 with a sternum point listed before the hands: an end-effector no target names.
fn m50_with_a_sternum_effector_first() -> Model {
    let mut file = Model::default_model().to_file();
    let mut sternum = file.end_effectors[0].clone();
    sternum.name = "sternum".into();
    sternum.frame = "spine_4_twist".into();
    file.end_effectors.insert(0, sternum);
    Model::compile(&file).unwrap()
}

#[test]
fn the_answer_does_not_depend_on_effectors_without_targets() {
    // The designed starts vary the elbows of the effectors with targets. They used to
    // look at every effector: a sternum point made a spine DOF an "elbow" (it
    // straightens the sternum's chain) and, listed first, left the left elbow bent in
    // every designed start; row 4 ended 2 % higher.
    let plain = Model::default_model();
    let with_sternum = m50_with_a_sternum_effector_first();
    let mut rng = Lcg(31);
    let postures: Vec<Vec<f64>> = (0..40).map(|_| rng.posture(&plain)).collect();
    let (mut plain_solver, mut sternum_solver) = (Solver::new(&plain), Solver::new(&with_sternum));
    for (row, q) in postures.iter().enumerate() {
        let expected = plain_solver
            .solve(&reachable_problem(&plain, q), &fast())
            .unwrap();
        let positions = kinematics::effector_positions(&plain, q);
        let (right, left) = hands(&with_sternum);
        let problem = Problem::new()
            .with_target(right, positions[0].into())
            .with_target(left, positions[1].into());
        let answer = sternum_solver.solve(&problem, &fast()).unwrap();
        assert_eq!(answer.status, expected.status, "row {row}");
        assert!(
            (answer.objective - expected.objective).abs() <= 1e-6 * expected.objective.max(1.0),
            "row {row}: {} with a sternum effector, {} without",
            answer.objective,
            expected.objective
        );
    }
}
