//! Cold solves against `Solver::follow` on a smooth motion: both hands moving around a
//! loop from each of the paper's target sets (`sampling::hand_loops`), one thread.
//! Prints, per set and mode, how many frames converged, how often the posture jumps
//! between neighbouring frames, the mean objective and the frames per second:
//! `cargo run --release -p reachpose --example follow_path -- [frames]`
use reachpose::sampling::hand_loops;
use reachpose::{Model, SolveOptions, Solver, Status, paper};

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
        let path = hand_loops((right, set.right()), (left, set.left()), frames);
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
