//! Kinematics inside the solve loop allocates nothing, and a solve allocates only its
//! answer (issue 3: no allocation per iteration): counted by a global allocator, per
//! thread, so that tests running side by side do not count each other's.

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;

use reachpose::sampling::{Lcg, reachable_problem};
use reachpose::{
    Model, Problem, Solution, SolveOptions, Solver, Status, Workspace, effector_jacobians,
    forward_kinematics, paper,
};

struct Counting;

thread_local! {
    static ALLOCATIONS: Cell<usize> = const { Cell::new(0) };
}

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        // `try_with`: a thread being torn down has no counter left, and is not counted.
        let _ = ALLOCATIONS.try_with(|count| count.set(count.get() + 1));
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

/// How many allocations `f` makes on this thread, and what it returns.
fn allocations_during<T>(f: impl FnOnce() -> T) -> (usize, T) {
    let before = ALLOCATIONS.with(Cell::get);
    let value = f();
    (ALLOCATIONS.with(Cell::get) - before, value)
}

#[test]
fn forward_kinematics_and_jacobians_do_not_allocate() {
    let model = Model::default_model();
    let mut ws = Workspace::new(&model);
    let mut q = model.neutral();
    let (count, ()) = allocations_during(|| {
        for k in 0..1000 {
            q[k % 30] = 0.001 * k as f64;
            forward_kinematics(&model, &mut ws, &q);
            effector_jacobians(&model, &mut ws);
        }
    });
    assert_eq!(count, 0);
    assert!(ws.effector_position(0).norm() > 0.0);
}

#[test]
fn a_fast_solve_allocates_its_answer_only() {
    let model = Model::default_model();
    let right = model.effector_index("right_hand").unwrap();
    let left = model.effector_index("left_hand").unwrap();
    let set = paper::TARGET_SETS[0];
    let options = SolveOptions::default();
    let mut solver = Solver::new(&model);
    let paper_set = set.problem(right, left);
    // The first solve on a thread sizes its scratch.
    let first = solver.solve(&paper_set, &options).unwrap();
    let warm = set
        .problem_with_right_moved(right, left, [0.0, 0.0, 0.01])
        .with_initial(first.q.clone());
    let out_of_reach = Problem::new()
        .with_target(right, [-1.5, 0.3, 0.4])
        .with_target(left, set.left());
    let mut rng = Lcg(12345);
    let mut problems = vec![paper_set, warm, out_of_reach.clone(), out_of_reach];
    problems
        .extend((0..20).map(|_| reachable_problem(&model, &rng.posture(&model), &[right, left])));

    let answers: Vec<(usize, Solution)> = problems
        .iter()
        .map(|problem| allocations_during(|| solver.solve(problem, &options).unwrap()))
        .collect();
    // The answer: the posture, the effector results, and the solve's own copies of the
    // targets, the start and the free DOFs; never anything per iteration or per start.
    let per_solve = answers[1].0;
    assert!(per_solve <= 8, "a warm solve allocated {per_solve} times");
    for (count, answer) in &answers {
        assert_eq!(
            *count, per_solve,
            "a solve of {} iterations ({}) allocated {count} times, a warm one {per_solve}",
            answer.iterations, answer.status
        );
    }
    assert_eq!(answers[2].1.status, Status::Unreachable);
    let most = answers.iter().map(|(_, a)| a.iterations).max().unwrap();
    assert!(
        most > 20 * answers[1].1.iterations,
        "{most} iterations at most"
    );
}

#[test]
fn a_wide_tolerance_allocates_nothing_more() {
    // The rounds into a wide tolerance ball reuse the solver's scratch too.
    let model = Model::default_model();
    let right = model.effector_index("right_hand").unwrap();
    let left = model.effector_index("left_hand").unwrap();
    let set = paper::TARGET_SETS[0];
    let mut solver = Solver::new(&model);
    let paper_set = set.problem(right, left);
    let narrow = SolveOptions::default();
    let wide = SolveOptions {
        tolerance: 0.05,
        ..Default::default()
    };
    solver.solve(&paper_set, &wide).unwrap();
    let (narrow_count, _) = allocations_during(|| solver.solve(&paper_set, &narrow).unwrap());
    let (wide_count, answer) = allocations_during(|| solver.solve(&paper_set, &wide).unwrap());
    assert_eq!(answer.status, Status::Converged);
    assert!(
        answer.max_error() > 0.02,
        "on the ball, {}",
        answer.max_error()
    );
    assert_eq!(wide_count, narrow_count);
}
