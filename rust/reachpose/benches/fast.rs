//! Fast-solver timings (issue 3): cold dual-arm solve, warm solve after a 1 cm move,
//! a path of frames each from the last answer, and cold batch throughput on two threads.

use criterion::{Criterion, criterion_group, criterion_main};
use rayon::prelude::*;
use reachpose::{Model, Problem, SolveOptions, Solver, SolverKind, paper};

fn options() -> SolveOptions {
    SolveOptions {
        solver: SolverKind::Fast,
        ..Default::default()
    }
}

fn benches(c: &mut Criterion) {
    let model = Model::default_model();
    let right = model.effector_index("right_hand").unwrap();
    let left = model.effector_index("left_hand").unwrap();
    let set = paper::TARGET_SETS[0];
    let problem = set.problem(right, left);
    let mut solver = Solver::new(&model);
    let options = options();
    c.bench_function("fast cold dual-arm (paper set 1)", |b| {
        b.iter(|| solver.solve(&problem, &options).unwrap())
    });
    let one_start = SolveOptions {
        starts: 1,
        ..options
    };
    c.bench_function("fast cold dual-arm, one start (paper set 1)", |b| {
        b.iter(|| solver.solve(&problem, &one_start).unwrap())
    });
    let first = solver.solve(&problem, &options).unwrap();
    let warm = set
        .problem_with_right_moved(right, left, [0.0, 0.0, 0.01])
        .with_initial(first.q.clone());
    c.bench_function("fast warm dual-arm (1 cm move)", |b| {
        b.iter(|| solver.solve(&warm, &options).unwrap())
    });
    // 256 frames along a path (the right hand rising 1 mm a frame), each solved from
    // the previous answer: `Solver::follow`, what `solve-batch --follow` does.
    let frames: Vec<Problem> = (0..256)
        .map(|k| {
            let mut p = set.right();
            p[2] += 0.001 * k as f64;
            Problem::new()
                .with_target(right, p)
                .with_target(left, set.left())
        })
        .collect();
    c.bench_function("fast follow 256 frames along a path, one thread", |b| {
        b.iter(|| {
            solver
                .follow(&frames, &options)
                .map(|answer| answer.unwrap().objective)
                .sum::<f64>()
        })
    });
}

/// Cold solves of independent random reachable targets on two threads: what
/// `solve-batch` does with a table of unrelated tasks.
fn cold_batch(c: &mut Criterion) {
    let model = Model::default_model();
    let right = model.effector_index("right_hand").unwrap();
    let left = model.effector_index("left_hand").unwrap();
    let mut rng = reachpose::sampling::Lcg(2026);
    let problems: Vec<Problem> = (0..256)
        .map(|_| {
            reachpose::sampling::reachable_problem(&model, &rng.posture(&model), &[right, left])
        })
        .collect();
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(2)
        .build()
        .unwrap();
    let mut group = c.benchmark_group("fast cold batch");
    group.sample_size(10);
    for (name, starts) in [
        (
            "256 random reachable targets, 2 threads",
            reachpose::solve::DEFAULT_STARTS,
        ),
        ("256 random reachable targets, 2 threads, one start", 1),
    ] {
        let options = SolveOptions {
            starts,
            ..options()
        };
        group.bench_function(name, |b| {
            b.iter(|| {
                pool.install(|| {
                    problems
                        .par_iter()
                        .map_init(
                            || Solver::new(&model),
                            |solver, problem| solver.solve(problem, &options).unwrap().objective,
                        )
                        .sum::<f64>()
                })
            })
        });
    }
    group.finish();
}

criterion_group!(fast, benches, cold_batch);
criterion_main!(fast);
