//! Cold fast-solver solves of random reachable dual-arm targets on one thread, for
//! profiling (`perf record`) and for the time and iteration distribution:
//! `cargo run --release -p reachpose --example profile_fast -- [rows] [seed]`
//! (`STARTS=N` for the cold starts, `SolveOptions::starts`).
use reachpose::sampling::{Lcg, reachable_problem};
use reachpose::{Model, SolveOptions, Solver, SolverKind};

fn main() {
    let mut args = std::env::args().skip(1);
    let rows: usize = args.next().and_then(|a| a.parse().ok()).unwrap_or(1000);
    let seed: u64 = args.next().and_then(|a| a.parse().ok()).unwrap_or(12345);
    let model = Model::default_model();
    let right = model.effector_index("right_hand").unwrap();
    let left = model.effector_index("left_hand").unwrap();
    let mut rng = Lcg(seed);
    // STARTS=N: the fast solver's cold starts (SolveOptions::starts).
    let options = SolveOptions {
        solver: SolverKind::Fast,
        starts: std::env::var("STARTS")
            .map(|n| n.parse().expect("STARTS=N, a number"))
            .unwrap_or(reachpose::solve::DEFAULT_STARTS),
        ..Default::default()
    };
    let mut solver = Solver::new(&model);
    // (solve time in microseconds, iterations) per row.
    let mut per_row: Vec<(f64, usize)> = Vec::with_capacity(rows);
    for _ in 0..rows {
        let problem = reachable_problem(&model, &rng.posture(&model), &[right, left]);
        let s = solver.solve(&problem, &options).unwrap();
        per_row.push((s.solve_time_us, s.iterations));
    }
    let total_us: f64 = per_row.iter().map(|r| r.0).sum();
    let total_iterations: usize = per_row.iter().map(|r| r.1).sum();
    let mut times: Vec<f64> = per_row.iter().map(|r| r.0).collect();
    let mut iterations: Vec<usize> = per_row.iter().map(|r| r.1).collect();
    times.sort_by(f64::total_cmp);
    iterations.sort_unstable();
    let at = |f: f64| ((rows as f64 * f) as usize).min(rows - 1);
    println!(
        "{rows} cold solves: time median {:.0} us (p10 {:.0}, p90 {:.0}, p99 {:.0}; mean {:.0}, \
         which sets a batch's throughput); iterations median {} (p90 {}); {:.1} us per \
         iteration",
        times[at(0.5)],
        times[at(0.1)],
        times[at(0.9)],
        times[at(0.99)],
        total_us / rows as f64,
        iterations[at(0.5)],
        iterations[at(0.9)],
        total_us / total_iterations as f64
    );
}
