//! Cold solves against `Solver::follow` on a smooth motion: both hands moving around a
//! loop about each of the paper's target sets, one thread. Prints, per set and mode, how
//! many frames converged, how often the posture jumps between neighbouring frames, the
//! mean objective and the frames per second:
//! `cargo run --release -p reachpose --example follow_path -- [frames]`
use reachpose::{Model, Problem, SolveOptions, Solver, Status, paper};

fn main() {
    let frames: usize = std::env::args()
        .nth(1)
        .and_then(|a| a.parse().ok())
        .unwrap_or(2000);
    let model = Model::default_model();
    let right = model.effector_index("right_hand").unwrap();
    let left = model.effector_index("left_hand").unwrap();
    let options = SolveOptions::default();
    let mut solver = Solver::new(&model);
    for (set_number, set) in paper::TARGET_SETS.iter().enumerate() {
        let (r, l) = (set.right(), set.left());
        // One closed loop per hand, up to 15 cm from the set's target.
        let path: Vec<Problem> = (0..frames)
            .map(|k| {
                let t = k as f64 / frames as f64 * std::f64::consts::TAU;
                Problem::new()
                    .with_target(
                        right,
                        [
                            r[0] + 0.15 * t.sin(),
                            r[1] + 0.1 * (2.0 * t).sin(),
                            r[2] + 0.15 * (1.0 - t.cos()),
                        ],
                    )
                    .with_target(
                        left,
                        [
                            l[0] - 0.1 * t.sin(),
                            l[1] + 0.1 * (1.0 - t.cos()),
                            l[2] - 0.1 * t.sin(),
                        ],
                    )
            })
            .collect();
        for follow in [false, true] {
            let started = std::time::Instant::now();
            let answers: Vec<_> = if follow {
                solver.follow(&path, &options).map(|a| a.unwrap()).collect()
            } else {
                path.iter()
                    .map(|p| solver.solve(p, &options).unwrap())
                    .collect()
            };
            let seconds = started.elapsed().as_secs_f64();
            let steps: Vec<f64> = answers
                .windows(2)
                .map(|pair| {
                    let (a, b) = (&pair[0].q, &pair[1].q);
                    a.iter()
                        .zip(b)
                        .map(|(x, y)| (x - y).abs())
                        .fold(0.0, f64::max)
                })
                .collect();
            let jumps = steps.iter().filter(|&&s| s > 0.1).count();
            let largest = steps.iter().copied().fold(0.0, f64::max);
            let converged = answers
                .iter()
                .filter(|a| a.status == Status::Converged)
                .count();
            let objective: f64 = answers.iter().map(|a| a.objective).sum::<f64>() / frames as f64;
            println!(
                "set {} {}: converged {converged}/{frames}, steps over 0.1 rad {jumps}, \
                 largest step {largest:.3} rad, mean objective {objective:.4}, {:.0} frames/s",
                set_number + 1,
                if follow { "follow" } else { "cold  " },
                frames as f64 / seconds
            );
        }
    }
}
