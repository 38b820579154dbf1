//! Compares the fast solver with the reference (SLSQP) on the paper's target sets and on
//! random reachable targets (forward kinematics of uniformly random postures within the
//! limits), and prints the issue-3 figures.
//!
//! `cargo run --release -p reachpose --example compare_solvers -- [rows] [seed]`, on the
//! default model or `MODEL=builtin:NAME` / `MODEL=path/to/model.json`
//! (`EFFECTORS=name,name,...` for other end-effectors than the two hands; `STARTS=N` for
//! the fast solver's cold starts; `TARGETS=box` for targets drawn in boxes in front of
//! the shoulders instead of reachable ones).

use rayon::prelude::*;
use reachpose::sampling::{Lcg, reachable_problem, shoulder_box_problem};
use reachpose::{Model, Problem, Solution, SolveOptions, Solver, SolverKind, Status, paper};

/// What the comparison needs of one answer.
#[derive(Debug, Clone)]
struct Summary {
    status: Status,
    objective: f64,
    max_error: f64,
    iterations: usize,
    evaluations: usize,
    solve_time_us: f64,
    message: Option<String>,
}

impl Summary {
    fn of(s: &Solution) -> Summary {
        Summary {
            status: s.status,
            objective: s.objective,
            max_error: s.max_error(),
            iterations: s.iterations,
            evaluations: s.evaluations,
            solve_time_us: s.solve_time_us,
            message: s.message.clone(),
        }
    }
    fn max_error(&self) -> f64 {
        self.max_error
    }
    fn to_line(&self) -> String {
        format!(
            "{} {:e} {:e} {} {} {:e}",
            self.status.as_str(),
            self.objective,
            self.max_error,
            self.iterations,
            self.evaluations,
            self.solve_time_us
        )
    }
    fn from_line(line: &str) -> Option<Summary> {
        let mut f = line.split_whitespace();
        let status = match f.next()? {
            "converged" => Status::Converged,
            "unreachable" => Status::Unreachable,
            _ => Status::NotConverged,
        };
        Some(Summary {
            status,
            objective: f.next()?.parse().ok()?,
            max_error: f.next()?.parse().ok()?,
            iterations: f.next()?.parse().ok()?,
            evaluations: f.next()?.parse().ok()?,
            solve_time_us: f.next()?.parse().ok()?,
            message: None,
        })
    }
}

struct Row {
    reference: Summary,
    fast: Summary,
    kkt_ok: bool,
}

fn main() {
    let mut args = std::env::args().skip(1);
    let rows: usize = args.next().and_then(|a| a.parse().ok()).unwrap_or(1000);
    let seed: u64 = args.next().and_then(|a| a.parse().ok()).unwrap_or(12345);
    // MODEL=builtin:NAME or MODEL=path/to/model.json compares on another model.
    let model_choice = std::env::var("MODEL").unwrap_or_else(|_| "builtin:m50".into());
    let model = match model_choice.strip_prefix("builtin:") {
        Some(name) => Model::builtin(name).unwrap(),
        None => Model::from_json(&std::fs::read_to_string(&model_choice).unwrap()).unwrap(),
    };
    // A model without the default hands' names: its first two end-effectors.
    let right = model.effector_index("right_hand").unwrap_or(0);
    let left = model.effector_index("left_hand").unwrap_or(1);

    let mut problems: Vec<(String, Problem)> = paper::TARGET_SETS
        .iter()
        .map(|set| {
            (
                format!("paper set {}", set.number),
                set.problem(right, left),
            )
        })
        .collect();
    // EFFECTORS=a,b,c targets those end-effectors in the random rows (default: the hands).
    let effectors: Vec<usize> = match std::env::var("EFFECTORS") {
        Ok(names) => names
            .split(',')
            .map(|name| {
                model
                    .effector_index(name)
                    .expect("an effector of the model")
            })
            .collect(),
        Err(_) => vec![right, left],
    };
    // TARGETS=box: points drawn in boxes in front of the shoulders instead
    // (`sampling::shoulder_box_problem`; the rows out of reach are answered `unreachable`
    // and left out of the comparison).
    let boxes = std::env::var("TARGETS").is_ok_and(|t| t == "box");
    let mut rng = Lcg(seed);
    for i in 0..rows {
        let problem = if boxes {
            shoulder_box_problem(&mut rng, right, left)
        } else {
            reachable_problem(&model, &rng.posture(&model), &effectors)
        };
        problems.push((format!("random {i}"), problem));
    }

    let reference_options = SolveOptions {
        solver: SolverKind::Reference,
        ..Default::default()
    };
    // STARTS=N: the fast solver's cold starts (SolveOptions::starts).
    let fast_options = SolveOptions {
        solver: SolverKind::Fast,
        starts: std::env::var("STARTS")
            .map(|n| n.parse().expect("STARTS=N, a number"))
            .unwrap_or(reachpose::solve::DEFAULT_STARTS),
        ..Default::default()
    };
    // The reference's answers do not change while the fast solver is worked on: with
    // REFERENCE_CACHE=path they are read from (or written to) that file.
    let cache_path = std::env::var_os("REFERENCE_CACHE").map(|p| {
        let mut tag = if model_choice == "builtin:m50" {
            String::new()
        } else {
            format!(".{}", model.name())
        };
        if boxes {
            tag += ".box";
        }
        if let Ok(names) = std::env::var("EFFECTORS") {
            tag += &format!(".{}", names.replace(',', "+"));
        }
        format!("{}{tag}.{rows}.{seed}", p.to_string_lossy())
    });
    let cached: Option<Vec<Summary>> = cache_path
        .as_ref()
        .and_then(|p| std::fs::read_to_string(p).ok())
        .map(|text| text.lines().filter_map(Summary::from_line).collect())
        .filter(|v: &Vec<Summary>| v.len() == problems.len());
    let references: Vec<Summary> = match cached {
        Some(v) => v,
        None => {
            let v: Vec<Summary> = problems
                .par_iter()
                .map_init(
                    || Solver::new(&model),
                    |solver, (_, problem)| {
                        Summary::of(&solver.solve(problem, &reference_options).unwrap())
                    },
                )
                .collect();
            if let Some(p) = &cache_path {
                let text: Vec<String> = v.iter().map(Summary::to_line).collect();
                std::fs::write(p, text.join("\n") + "\n").unwrap();
            }
            v
        }
    };
    let results: Vec<Row> = problems
        .par_iter()
        .zip(references)
        .map_init(
            || Solver::new(&model),
            |solver, ((_, problem), reference)| {
                let fast = solver.solve(problem, &fast_options).unwrap();
                let kkt_ok = fast.status != Status::Converged
                    || solver
                        .kkt(problem, &fast.q)
                        .holds(fast_options.kkt_tolerance, fast_options.tolerance);
                Row {
                    reference,
                    fast: Summary::of(&fast),
                    kkt_ok,
                }
            },
        )
        .collect();

    for ((name, _), row) in problems.iter().zip(&results).take(3) {
        println!(
            "{name}: reference {} f={:.6} ({} evals, {:.0} us); fast {} f={:.6} ({} iterations, \
             {} evals, {:.0} us)",
            row.reference.status,
            row.reference.objective,
            row.reference.evaluations,
            row.reference.solve_time_us,
            row.fast.status,
            row.fast.objective,
            row.fast.iterations,
            row.fast.evaluations,
            row.fast.solve_time_us
        );
    }

    let random = &results[3..];
    let count = random.len() as f64;
    let converged = |s: &Summary| s.status == Status::Converged;
    let fast_converged = random.iter().filter(|r| converged(&r.fast)).count();
    let reference_converged = random.iter().filter(|r| converged(&r.reference)).count();
    let both: Vec<&Row> = random
        .iter()
        .filter(|r| converged(&r.fast) && converged(&r.reference))
        .collect();
    let relative = |r: &Row| {
        (r.fast.objective - r.reference.objective) / r.reference.objective.abs().max(1e-12)
    };
    let within = both.iter().filter(|r| relative(r) <= 1e-4).count();
    let better = both.iter().filter(|r| relative(r) < -1e-4).count();
    let worse_1pc: Vec<f64> = both
        .iter()
        .map(|r| relative(r))
        .filter(|d| *d > 1e-2)
        .collect();
    let worse_any = both.iter().filter(|r| relative(r) > 1e-4).count();
    let kkt_failures = results.iter().filter(|r| !r.kkt_ok).count();
    let median = |mut v: Vec<f64>| {
        v.sort_by(f64::total_cmp);
        if v.is_empty() {
            f64::NAN
        } else {
            v[v.len() / 2]
        }
    };
    let kind = if boxes { "box" } else { "reachable" };
    println!("random {kind} rows: {}", random.len());
    println!(
        "converged: fast {:.2}% ({fast_converged}), reference {:.2}% ({reference_converged})",
        100.0 * fast_converged as f64 / count,
        100.0 * reference_converged as f64 / count
    );
    println!(
        "both converged: {}; fast objective within 1e-4 relative or lower: {:.2}%; lower by \
         > 1e-4: {better}; higher by > 1e-4: {worse_any}; higher by > 1%: {} ({:.2}%), \
         median excess of those {:.3}, worst {:.3}",
        both.len(),
        100.0 * within as f64 / both.len() as f64,
        worse_1pc.len(),
        100.0 * worse_1pc.len() as f64 / both.len() as f64,
        median(worse_1pc.clone()),
        worse_1pc.iter().cloned().fold(0.0, f64::max)
    );
    println!("KKT check fails at a converged fast answer: {kkt_failures}");
    let statuses = |pick: fn(&Row) -> Status| {
        let mut counts = [0usize; 3];
        for r in random {
            counts[match pick(r) {
                Status::Converged => 0,
                Status::Unreachable => 1,
                Status::NotConverged => 2,
            }] += 1;
        }
        counts
    };
    println!(
        "statuses [converged, unreachable, not_converged]: fast {:?}, reference {:?}",
        statuses(|r| r.fast.status),
        statuses(|r| r.reference.status)
    );
    let fast_iterations: Vec<f64> = random.iter().map(|r| r.fast.iterations as f64).collect();
    let fast_evaluations: Vec<f64> = random.iter().map(|r| r.fast.evaluations as f64).collect();
    println!(
        "fast iterations median {} mean {:.1} max {}; evaluations median {}; time median \
         {:.1} us (reference {:.0} us)",
        median(fast_iterations.clone()),
        fast_iterations.iter().sum::<f64>() / fast_iterations.len() as f64,
        fast_iterations.iter().cloned().fold(0.0, f64::max),
        median(fast_evaluations),
        median(random.iter().map(|r| r.fast.solve_time_us).collect()),
        median(random.iter().map(|r| r.reference.solve_time_us).collect())
    );
    for (i, r) in random.iter().enumerate() {
        if !converged(&r.fast) && std::env::var_os("SHOW_FAILURES").is_some() {
            println!(
                "row {i}: fast {} ({:?}) err {:.2e}, reference {} err {:.2e}",
                r.fast.status,
                r.fast.message,
                r.fast.max_error(),
                r.reference.status,
                r.reference.max_error()
            );
        }
    }
}
