use reachpose::solve::ConstraintForm;
use reachpose::{Model, Problem, SolveOptions, kinematics, paper::TARGET_SETS, solve};
fn main() {
    let model = Model::default_model();
    let q0 = model.neutral();
    let p = kinematics::effector_positions(&model, &q0);
    println!("neutral hands {:?}", p);
    let r = model.effector_index("right_hand").unwrap();
    let l = model.effector_index("left_hand").unwrap();
    for form in [ConstraintForm::Components, ConstraintForm::SquaredDistance] {
        let opts = SolveOptions {
            constraint_form: form,
            ..Default::default()
        };
        for set in TARGET_SETS {
            for dual in [true, false] {
                let mut pr = Problem::new().with_target(r, set.right());
                if dual {
                    pr = pr.with_target(l, set.left());
                }
                let s = solve(&model, &pr, &opts).unwrap();
                println!(
                    "{:?} set {} dual {} {:?} obj {:.4} err {:.2e} evals {} t {:.0}us {:?}",
                    form,
                    set.number,
                    dual,
                    s.status,
                    s.objective,
                    s.max_error(),
                    s.evaluations,
                    s.solve_time_us,
                    s.message
                );
            }
        }
    }
}
