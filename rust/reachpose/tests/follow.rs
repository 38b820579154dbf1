//! `Solver::follow`: the frames of one motion, each solved from the previous answer.

use reachpose::paper::TARGET_SETS;
use reachpose::sampling::hand_loops;
use reachpose::{Model, Problem, SolveError, SolveOptions, Solver, SolverKind, Status};

/// `count` frames of both hands moving smoothly around the paper's set 2 (the right hand
/// low and to the side, where the dual-arm problem has several close local optima),
/// `frames_per_loop` to a closed loop.
fn path(model: &Model, count: usize, frames_per_loop: usize) -> Vec<Problem> {
    let set = TARGET_SETS[1];
    let right = model.effector_index("right_hand").unwrap();
    let left = model.effector_index("left_hand").unwrap();
    let mut frames = hand_loops((right, set.right()), (left, set.left()), frames_per_loop);
    frames.truncate(count);
    frames
}

fn largest_change(a: &[f64], b: &[f64]) -> f64 {
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f64::max)
}

#[test]
fn each_frame_starts_from_the_previous_answer() {
    let model = Model::default_model();
    let frames = path(&model, 300, 1000);
    for solver_kind in [SolverKind::Fast, SolverKind::Reference] {
        let options = SolveOptions {
            solver: solver_kind,
            ..SolveOptions::default()
        };
        // The reference solver is slower: its first frames are enough.
        let count = if solver_kind == SolverKind::Fast {
            300
        } else {
            20
        };
        let mut solver = Solver::new(&model);
        let answers: Vec<_> = solver
            .follow(&frames[..count], &options)
            .map(|a| a.unwrap())
            .collect();
        assert_eq!(answers.len(), count);
        // The first frame as a plain (cold) solve; each later one exactly as a solve
        // warm-started from the answer before it.
        let first = solver.solve(&frames[0], &options).unwrap();
        assert_eq!(answers[0].q, first.q, "{solver_kind:?}: frame 0");
        for k in 1..count {
            let warm = frames[k].clone().with_initial(answers[k - 1].q.clone());
            let expected = solver.solve(&warm, &options).unwrap();
            assert_eq!(answers[k].q, expected.q, "{solver_kind:?}: frame {k}");
            assert_eq!(answers[k].status, Status::Converged, "frame {k}");
            let change = largest_change(&answers[k - 1].q, &answers[k].q);
            assert!(
                change < 0.1,
                "{solver_kind:?}: frame {k} jumps {change} rad from the one before"
            );
        }
    }
}

#[test]
fn a_bad_frame_gets_its_error_and_the_next_follows_the_last_answer() {
    let model = Model::default_model();
    let mut frames = path(&model, 3, 100);
    frames[1].targets[0].position.x = f64::NAN;
    let options = SolveOptions::default();
    let mut solver = Solver::new(&model);
    let answers: Vec<_> = solver.follow(&frames, &options).collect();
    assert!(
        matches!(answers[1], Err(SolveError::NonFiniteTarget { .. })),
        "{:?}",
        answers[1]
    );
    let before = answers[0].as_ref().unwrap();
    let warm = frames[2].clone().with_initial(before.q.clone());
    let expected = solver.solve(&warm, &options).unwrap();
    assert_eq!(answers[2].as_ref().unwrap().q, expected.q);
}

#[test]
fn the_first_frame_starts_from_its_own_initial_posture() {
    let model = Model::default_model();
    let frames = path(&model, 2, 100);
    let options = SolveOptions::default();
    let mut solver = Solver::new(&model);
    // A start away from neutral: a warm solve runs once from it.
    let start = solver
        .solve(&path(&model, 30, 100)[29], &options)
        .unwrap()
        .q;
    let mut first = frames[0].clone().with_initial(start);
    let expected = solver.solve(&first, &options).unwrap();
    let answers: Vec<_> = solver
        .follow([first.clone(), frames[1].clone()], &options)
        .map(|a| a.unwrap())
        .collect();
    assert_eq!(answers[0].q, expected.q);
    // A later frame's own initial is replaced by the answer before it.
    first.initial = None;
    let mut second = frames[1].clone().with_initial(model.neutral());
    let answers: Vec<_> = solver
        .follow([first, second.clone()], &options)
        .map(|a| a.unwrap())
        .collect();
    second.initial = Some(answers[0].q.clone());
    assert_eq!(answers[1].q, solver.solve(&second, &options).unwrap().q);
}
