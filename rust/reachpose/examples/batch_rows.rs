//! Writes `solve-batch` input rows (CSV, metres) to stdout, for the README's batch
//! figures:
//! `cargo run --release -p reachpose --example batch_rows -- KIND [rows] [seed]`, KIND one of
//! - `random`: the hands of uniformly random postures (`sampling::reachable_problem`;
//!   seed default 12345), the rows `compare_solvers` compares;
//! - `box`: points in boxes in front of the shoulders (`sampling::shoulder_box_problem`;
//!   seed default 7), the rows of `compare_solvers` with `TARGETS=box`;
//! - `loop`: the frames of both hands moving around a loop from paper set `seed` (1-3,
//!   default 2; `sampling::hand_loops`), the rows `--follow` is timed on.
//!
//! On the default model.
use reachpose::sampling::{Lcg, hand_loops, reachable_problem, shoulder_box_problem};
use reachpose::{Model, Problem, paper};

fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let kind = args.first().map(String::as_str).unwrap_or("random");
    let rows: usize = args.get(1).and_then(|a| a.parse().ok()).unwrap_or(2000);
    let seed: Option<u64> = args.get(2).and_then(|a| a.parse().ok());
    let model = Model::default_model();
    let right = model.effector_index("right_hand").unwrap();
    let left = model.effector_index("left_hand").unwrap();
    let problems: Vec<Problem> = match kind {
        "random" => {
            let mut rng = Lcg(seed.unwrap_or(12345));
            (0..rows)
                .map(|_| reachable_problem(&model, &rng.posture(&model), &[right, left]))
                .collect()
        }
        "box" => {
            let mut rng = Lcg(seed.unwrap_or(7));
            (0..rows)
                .map(|_| shoulder_box_problem(&mut rng, right, left))
                .collect()
        }
        "loop" => {
            let set = seed.unwrap_or(2) as usize;
            let set = &paper::TARGET_SETS[set.clamp(1, paper::TARGET_SETS.len()) - 1];
            hand_loops((right, set.right()), (left, set.left()), rows)
        }
        other => {
            eprintln!("KIND must be random, box or loop (got {other})");
            std::process::exit(2);
        }
    };
    println!("rx,ry,rz,lx,ly,lz");
    for problem in &problems {
        let at = |effector: usize| -> [f64; 3] {
            let target = problem.targets.iter().find(|t| t.effector == effector);
            target
                .expect("every row targets both hands")
                .position
                .into()
        };
        let (r, l) = (at(right), at(left));
        println!("{},{},{},{},{},{}", r[0], r[1], r[2], l[0], l[1], l[2]);
    }
}
