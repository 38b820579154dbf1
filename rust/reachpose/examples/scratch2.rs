use reachpose::solve::ConstraintForm;
use reachpose::{Model, Problem, SolveOptions, Status, kinematics, solve};
fn main() {
    let model = Model::default_model();
    let r = model.effector_index("right_hand").unwrap();
    let l = model.effector_index("left_hand").unwrap();
    let mut seed: u64 = 12345;
    let mut rnd = || {
        seed = seed
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        ((seed >> 11) as f64) / ((1u64 << 53) as f64)
    };
    let mut probs = vec![];
    for _ in 0..300 {
        let q: Vec<f64> = model
            .dofs()
            .iter()
            .map(|d| d.lower + rnd() * (d.upper - d.lower))
            .collect();
        let p = kinematics::effector_positions(&model, &q);
        probs.push(
            Problem::new()
                .with_target(r, p[r].into())
                .with_target(l, p[l].into()),
        );
    }
    for form in [ConstraintForm::Distance, ConstraintForm::SquaredDistance] {
        let opts = SolveOptions {
            constraint_form: form,
            ..Default::default()
        };
        let mut times = vec![];
        let mut evals = vec![];
        let mut conv = 0;
        let mut other = std::collections::HashMap::new();
        for pr in &probs {
            let s = solve(&model, pr, &opts).unwrap();
            times.push(s.solve_time_us);
            evals.push(s.evaluations);
            if s.status == Status::Converged {
                conv += 1
            } else {
                if conv < 1000 && other.values().sum::<i32>() < 4 {
                    let mut sv = reachpose::Solver::new(&model);
                    println!(
                        "  {:?} {:?} evals {}",
                        s.message,
                        sv.kkt(pr, &s.q),
                        s.evaluations
                    );
                }
                *other
                    .entry(format!(
                        "{:?} {:?}",
                        s.status,
                        s.message.map(|m| m.chars().take(60).collect::<String>())
                    ))
                    .or_insert(0) += 1;
            }
        }
        times.sort_by(|a, b| a.partial_cmp(b).unwrap());
        evals.sort();
        println!(
            "{:?}: converged {}/{} median {:.0}us p90 {:.0}us median evals {} {:?}",
            form,
            conv,
            probs.len(),
            times[times.len() / 2],
            times[times.len() * 9 / 10],
            evals[evals.len() / 2],
            other
        );
    }
}
