//! `reachpose pose-scene`: a seated human posed into a glTF scene. Frame 0 goes to the
//! seat node's world transform (or `--seat-transform`); the hand targets are the world
//! positions of named nodes, expressed in frame 0 for the solve; the scene is written
//! back with the human added and everything it had kept.

use std::path::Path;

use nalgebra::{IsometryMatrix3, Point3, Quaternion, Translation3, UnitQuaternion};
use reachpose::body::BodyPosture;
use reachpose::{Model, Problem, Solver};
use reachpose_export::{ExportError, Format, HumanExport, Scene};

use crate::args::PoseSceneArgs;
use crate::commands::{effector_index, solve_options};
use crate::error::{CliError, CliResult};
use crate::export::{
    check_export_path, check_exportable, export_failed, marked_targets, provenance, same_file,
};
use crate::model_source::load_model;
use crate::output::print_solution;
use crate::output_file::write_replacing;

pub fn run(args: &PoseSceneArgs) -> CliResult<()> {
    let model = load_model(&args.model.source)?;
    check_exportable(&model)?;
    check_export_path("--out", &args.out, Format::Glb, args.force)?;
    if same_file(&args.out, &args.scene) {
        // --force replaces an output, not the scene it is made from.
        return Err(CliError::bad_input(format!(
            "--out: {} is the --scene file; write the posed scene beside it",
            args.out.display()
        )));
    }
    let bytes = std::fs::read(&args.scene).map_err(|e| {
        CliError::bad_input(format!(
            "--scene: cannot read {}: {e}",
            args.scene.display()
        ))
    })?;
    let bad_scene = scene_error(&args.scene);
    let scene = Scene::from_glb(&bytes).map_err(bad_scene)?;
    scene.check_human_names(&model).map_err(bad_scene)?;
    let seat = match args.seat_transform {
        Some(placement) => rigid_transform(placement),
        None => scene.node_world(&args.seat).map_err(bad_scene)?,
    };
    let problem = hand_targets(&model, &scene, args, &seat)?;
    let options = solve_options(&args.solver);
    let solution = Solver::new(&model)
        .solve(&problem, &options)
        .map_err(|e| CliError::bad_input(e.to_string()))?;
    let postures = [solution.q.clone()];
    let targets = marked_targets([&problem]);
    let out = scene
        .with_human(&HumanExport {
            targets: &targets,
            body_posture: BodyPosture::Seated,
            placement: seat,
            provenance: provenance(&model, options.solver, [&solution]),
            ..HumanExport::new(&model, &postures)
        })
        .map_err(export_failed)?;
    write_replacing("--out", &args.out, &out, args.force)?;
    print_solution(&model, options.solver, &solution, args.json)
}

/// A bad-input error about the `--scene` file at `path`.
fn scene_error(path: &Path) -> impl Fn(ExportError) -> CliError + Copy + '_ {
    move |e| CliError::bad_input(format!("--scene {}: {e}", path.display()))
}

/// `--seat-transform X,Y,Z,QX,QY,QZ,QW` as a rigid transform (the quaternion normalised
/// already, by `parse_placement`).
fn rigid_transform(p: [f64; 7]) -> IsometryMatrix3<f64> {
    IsometryMatrix3::from_parts(
        Translation3::new(p[0], p[1], p[2]),
        UnitQuaternion::from_quaternion(Quaternion::new(p[6], p[3], p[4], p[5]))
            .to_rotation_matrix(),
    )
}

/// The problem of reaching the `--right` and `--left` nodes (an empty name leaves that
/// hand free), their world positions expressed in frame 0, which sits at `seat`.
fn hand_targets(
    model: &Model,
    scene: &Scene,
    args: &PoseSceneArgs,
    seat: &IsometryMatrix3<f64>,
) -> CliResult<Problem> {
    // A hand not named takes its default node, if the model has that hand: a one-armed
    // model was refused for the other arm's default.
    let node_of = |given: &Option<String>, effector: &str| match given {
        Some(node) => Some(node.clone()),
        None => model
            .effector_index(effector)
            .map(|_| format!("target_{effector}")),
    };
    let hands = [
        ("right_hand", node_of(&args.right, "right_hand"), "--right"),
        ("left_hand", node_of(&args.left, "left_hand"), "--left"),
    ];
    let wanted = |node: &Option<String>| node.as_deref().is_some_and(|n| !n.is_empty());
    if !hands.iter().any(|(_, node, _)| wanted(node)) {
        return Err(CliError::bad_input(
            "--right and --left are both empty (or the model has neither hand): at least one hand needs a target node",
        ));
    }
    let to_frame0 = seat.inverse();
    let mut problem = Problem::new();
    for (effector, node, flag) in hands {
        let Some(node) = node.filter(|n| !n.is_empty()) else {
            continue; // this hand is free
        };
        let index = effector_index(model, effector, flag)?;
        let world = scene
            .node_world_position(&node)
            .map_err(scene_error(&args.scene))?;
        let target = to_frame0 * Point3::from(world);
        problem = problem.with_target(index, target.coords.into());
    }
    Ok(problem)
}
