//! `reachpose model`: the kinematic model as JSON or as tables.

use reachpose::Model;

use crate::args::ModelArgs;
use crate::error::CliResult;
use crate::model_source::load_model;
use crate::output::{Table, format_point, print_stdout};

pub fn run(args: &ModelArgs) -> CliResult<()> {
    let model = load_model(&args.model.source)?;
    if args.json {
        let mut text = model.to_json();
        text.push('\n');
        print_stdout(&text)
    } else {
        print_stdout(&model_report(&model))
    }
}

fn model_report(model: &Model) -> String {
    let mut out = format!(
        "model {}: {} dofs, {} frames, {} end-effectors\n",
        model.name(),
        model.dof_count(),
        model.frame_count(),
        model.effector_count()
    );
    if !model.description().is_empty() {
        out.push_str(&wrap(model.description(), DESCRIPTION_WIDTH));
    }

    out.push_str("\nDOFs (angles in degrees; weights of eq. 9 below/above neutral)\n");
    let mut dofs = Table::new(&[
        ">#",
        "name",
        ">lower",
        ">upper",
        ">neutral",
        ">weight_neg",
        ">weight_pos",
        "frame",
    ]);
    for (i, dof) in model.dofs().iter().enumerate() {
        dofs.row(vec![
            format!("q{}", i + 1),
            dof.name.clone(),
            format!("{:.1}", dof.lower.to_degrees()),
            format!("{:.1}", dof.upper.to_degrees()),
            format!("{:.1}", dof.neutral.to_degrees()),
            format!("{}", dof.weight_neg),
            format!("{}", dof.weight_pos),
            frame_name(model, dof.frame),
        ]);
    }
    out.push_str(&dofs.render());

    out.push_str("\nFrames (Denavit-Hartenberg; theta and alpha in degrees, d and a in metres)\n");
    let mut frames = Table::new(&[
        ">#", "name", "parent", "dof", ">theta", ">d", ">a", ">alpha", "fixed",
    ]);
    for (i, frame) in model.frames().iter().enumerate() {
        let is_identity = frame.fixed == nalgebra::IsometryMatrix3::identity();
        frames.row(vec![
            format!("{i}"),
            frame.name.clone(),
            frame
                .parent
                .map_or("(frame 0)".to_string(), |p| frame_name(model, p)),
            frame.dof.map_or(String::new(), |d| format!("q{}", d + 1)),
            format!("{:.1}", frame.dh.theta.to_degrees()),
            format!("{:.4}", frame.dh.d),
            format!("{:.4}", frame.dh.a),
            format!("{:.1}", frame.dh.alpha.to_degrees()),
            if is_identity { "" } else { "yes" }.to_string(),
        ]);
    }
    out.push_str(&frames.render());

    out.push_str("\nEnd-effectors (point in the frame's coordinates, metres)\n");
    let mut effectors = Table::new(&["name", "frame", "point"]);
    for effector in model.effectors() {
        effectors.row(vec![
            effector.name.clone(),
            frame_name(model, effector.frame),
            format_point(effector.point.into(), 4),
        ]);
    }
    out.push_str(&effectors.render());
    out
}

/// Width the free-text description is wrapped to.
const DESCRIPTION_WIDTH: usize = 88;

/// `text` broken into lines of at most `width` characters at spaces (a longer word
/// stands on a line of its own), each ending in a newline.
fn wrap(text: &str, width: usize) -> String {
    let mut out = String::new();
    let mut line_length = 0;
    for word in text.split_whitespace() {
        let length = word.chars().count();
        if line_length > 0 && line_length + 1 + length > width {
            out.push('\n');
            line_length = 0;
        }
        if line_length > 0 {
            out.push(' ');
            line_length += 1;
        }
        out.push_str(word);
        line_length += length;
    }
    if line_length > 0 {
        out.push('\n');
    }
    out
}

/// The name of frame `index` (empty if the model has no such frame).
fn frame_name(model: &Model, index: usize) -> String {
    model
        .frames()
        .get(index)
        .map_or(String::new(), |f| f.name.clone())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn wrapping_breaks_at_spaces() {
        assert_eq!(wrap("aa bb cc", 5), "aa bb\ncc\n");
        assert_eq!(wrap("aaaaaaa b", 3), "aaaaaaa\nb\n");
        assert_eq!(wrap("", 10), "");
    }

    #[test]
    fn report_lists_every_dof_and_effector() {
        let model = Model::default_model();
        let report = model_report(&model);
        for dof in model.dofs() {
            assert!(report.contains(&dof.name), "{} missing", dof.name);
        }
        assert!(report.contains("right_palm") && report.contains("left_hand"));
    }
}
