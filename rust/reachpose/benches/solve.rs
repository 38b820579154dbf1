//! Speed of kinematics and of the reference (SLSQP) solve:
//! `cargo bench -p reachpose --bench solve`.

use std::hint::black_box;

use criterion::{BenchmarkId, Criterion, Throughput, criterion_group, criterion_main};
use rayon::prelude::*;
use reachpose::paper::TARGET_SETS;
use reachpose::sampling::{Lcg, reachable_problem};
use reachpose::{
    Model, Problem, SolveOptions, Solver, SolverKind, Workspace, effector_jacobians,
    forward_kinematics,
};

fn random_problems(model: &Model, count: usize) -> Vec<Problem> {
    let mut rng = Lcg(42);
    (0..count)
        .map(|_| reachable_problem(model, &rng.posture(model), &[0, 1]))
        .collect()
}

fn options(solver: SolverKind) -> SolveOptions {
    SolveOptions {
        solver,
        ..SolveOptions::default()
    }
}

fn kinematics_bench(c: &mut Criterion) {
    let model = Model::default_model();
    let mut ws = Workspace::new(&model);
    let q = model.neutral();
    c.bench_function("fk_and_jacobians/m50", |b| {
        b.iter(|| {
            forward_kinematics(&model, &mut ws, black_box(&q));
            effector_jacobians(&model, &mut ws);
            black_box(ws.effector_position(0));
        })
    });
}

fn solve_bench(c: &mut Criterion) {
    let model = Model::default_model();
    let solver_kind = SolverKind::Reference;
    let mut group = c.benchmark_group(format!("solve_{}", solver_kind.as_str()));
    group.sample_size(20);
    let mut solver = Solver::new(&model);
    for set in TARGET_SETS {
        let dual = Problem::new()
            .with_target(0, set.right())
            .with_target(1, set.left());
        group.bench_with_input(
            BenchmarkId::new("cold_dual_paper_set", set.number),
            &dual,
            |b, p| b.iter(|| solver.solve(p, &options(solver_kind)).unwrap()),
        );
        let single = Problem::new().with_target(0, set.right());
        group.bench_with_input(
            BenchmarkId::new("cold_single_paper_set", set.number),
            &single,
            |b, p| b.iter(|| solver.solve(p, &options(solver_kind)).unwrap()),
        );
    }
    // Warm: the previous frame's posture, right-hand target moved 1 cm.
    let set = TARGET_SETS[0];
    let previous = solver
        .solve(
            &Problem::new()
                .with_target(0, set.right())
                .with_target(1, set.left()),
            &options(solver_kind),
        )
        .unwrap();
    let mut moved = set.right();
    moved[0] -= 0.01;
    let warm = Problem::new()
        .with_target(0, moved)
        .with_target(1, set.left())
        .with_initial(previous.q);
    group.bench_function("warm_dual_1cm", |b| {
        b.iter(|| solver.solve(&warm, &options(solver_kind)).unwrap())
    });
    // Cold, random reachable targets: one iteration solves them all in turn.
    let problems = random_problems(&model, 16);
    group.throughput(Throughput::Elements(problems.len() as u64));
    group.bench_function("cold_dual_random_x16", |b| {
        b.iter(|| {
            for p in &problems {
                black_box(solver.solve(p, &options(solver_kind)).unwrap());
            }
        })
    });
    // Batch throughput on every core (rayon, one solver per thread).
    let problems = random_problems(&model, 64);
    group.throughput(Throughput::Elements(problems.len() as u64));
    group.bench_function("batch_all_cores_x64", |b| {
        b.iter(|| {
            problems
                .par_iter()
                .map_init(
                    || Solver::new(&model),
                    |s, p| s.solve(p, &options(solver_kind)).unwrap().objective,
                )
                .sum::<f64>()
        })
    });
    group.finish();
}

criterion_group!(benches, kinematics_bench, solve_bench);
criterion_main!(benches);
