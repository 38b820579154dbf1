//! glTF 2.0 (.glb) and USD (.usda) of postures predicted by reachpose, and posing a
//! human into an existing glTF scene (a vehicle interior).
//!
//! Every file holds one joint per model frame named after it, plus `<effector>_end`
//! joints at the end-effector points, under a root joint for frame 0; each joint's world
//! transform is the engine's frame transform for the posture. The body is the engine's
//! body mesh (`reachpose::body`), skinned with the neutral posture as the bind pose. One
//! posture is held in the joints' own transforms; several become an animation, posture k
//! at k/24 s (glTF) and time code k at 24 per second (USD).

pub mod cabin;
mod gltf_writer;
pub mod replace;
mod scene;
mod skeleton;
mod usd_writer;

use nalgebra::{IsometryMatrix3, Quaternion, UnitQuaternion};
use reachpose::Model;
use reachpose::body::{BodyMesh, BodyPosture, capsule_mesh};
use thiserror::Error;

pub use scene::Scene;
pub use skeleton::ROOT_JOINT;

/// Postures per second of exported animations: glTF keyframe times and USD time codes.
pub const FPS: f32 = 24.0;

/// The units and frame an export's provenance states (`HumanExport::provenance`).
pub const PROVENANCE_UNITS: &str = "metres, radians; frame 0: x left, y up, z forward";

/// What cannot be exported, and why.
#[non_exhaustive]
#[derive(Debug, Clone, PartialEq, Error)]
pub enum ExportError {
    #[error("nothing to export: no postures")]
    NoPostures,
    #[error("posture {index} has {found} values; the model has {expected} dofs")]
    PostureLength {
        index: usize,
        expected: usize,
        found: usize,
    },
    #[error("posture {index}: dof {dof:?} is not a finite number")]
    NonFinite { index: usize, dof: String },
    #[error("{targets} target rows for {postures} postures")]
    TargetRows { targets: usize, postures: usize },
    #[error(
        "posture {index}: a target is marked for effector {effector}; the model has {count} effectors"
    )]
    UnknownEffector {
        index: usize,
        effector: usize,
        count: usize,
    },
    #[error("posture {index}: the target of {effector:?} is {point:?}, not a point within 1e6 m")]
    BadTarget {
        index: usize,
        effector: String,
        point: [f64; 3],
    },
    #[error("the placement of frame 0 is no rigid transform of finite numbers within 1e6 m")]
    BadPlacement,
    #[error("the scene is not a readable glTF binary: {0}")]
    Scene(String),
    #[error("the scene has no node named {0:?}")]
    MissingNode(String),
    /// A node name that does not pick one node of the scene posed into.
    #[error("{0}")]
    NodeLookup(String),
    #[error(
        "node {node:?} is sheared or mirrored; a seat must be placed by a rotation and a translation (and any scale)"
    )]
    NotRigid { node: String },
    #[error(
        "two nodes of the export would be named {name:?}: {first} and {second}; rename one in the model"
    )]
    NameClash {
        name: String,
        first: String,
        second: String,
    },
    #[error(
        "the scene already has a node named {name:?}, the name of {what} (a human posed into it \
         before?): consumers find the human's nodes by name"
    )]
    SceneNameClash { name: String, what: String },
    #[error(
        "node {node}'s rotation {rotation:?} is no rotation: a quaternion's norm must not be \
         below 1e-6"
    )]
    NoRotation { node: String, rotation: [f32; 4] },
    #[error(
        "the model would export {joints} joints; glTF's JOINTS_0 holds joint indices up to \
         65,535"
    )]
    TooManyJoints { joints: usize },
    #[error("internal export error: {0}")]
    Internal(String),
}

/// The rotation of quaternion `[x, y, z, w]`: None when a component is not finite or
/// the norm is below 1e-6 (zero, or too small to have a direction). Divided by its
/// largest component before the norm is taken, so that components near f64::MAX do not
/// overflow it (a norm of infinity made every component 0).
pub fn unit_quaternion(xyzw: [f64; 4]) -> Option<UnitQuaternion<f64>> {
    if !xyzw.iter().all(|v| v.is_finite()) {
        return None;
    }
    let largest = xyzw.iter().fold(0.0_f64, |m, v| m.max(v.abs()));
    if largest == 0.0 {
        return None;
    }
    let scaled = xyzw.map(|v| v / largest);
    let norm = scaled.iter().map(|v| v * v).sum::<f64>().sqrt(); // between 1 and 2
    if largest * norm < 1e-6 {
        return None;
    }
    let [x, y, z, w] = scaled.map(|v| v / norm);
    Some(UnitQuaternion::new_unchecked(Quaternion::new(w, x, y, z)))
}

/// The largest coordinate an export takes (m): the solver's bound on targets.
const MAX_COORDINATE: f64 = reachpose::solve::MAX_TARGET_COORDINATE;

/// Whether `placement` is finite, within `MAX_COORDINATE` and rigid (its rotation part
/// orthonormal to 1e-6: nalgebra lets a caller build an IsometryMatrix3 of any matrix).
fn is_placement(placement: &IsometryMatrix3<f64>) -> bool {
    let rotation = placement.rotation.matrix();
    placement
        .translation
        .vector
        .iter()
        .all(|v| v.abs() <= MAX_COORDINATE)
        && rotation.iter().all(|v| v.is_finite())
        && (rotation.transpose() * rotation - nalgebra::Matrix3::identity()).amax() < 1e-6
        && rotation.determinant() > 0.0
}

/// The targets marked in one posture: (effector index, target in frame 0) pairs.
pub type MarkedTargets = Vec<(usize, [f64; 3])>;

/// A human to export: the model, its postures, the targets shown as markers.
#[derive(Debug, Clone)]
pub struct HumanExport<'a> {
    pub model: &'a Model,
    /// One posture (held still) or several (an animation at 24 per second).
    pub postures: &'a [Vec<f64>],
    /// Per posture, the (effector index, target in frame 0) pairs to mark; empty for no
    /// markers.
    pub targets: &'a [MarkedTargets],
    pub body_posture: BodyPosture,
    /// Where frame 0 sits in the file's world (identity: the file's frame is frame 0).
    pub placement: IsometryMatrix3<f64>,
    /// Recorded in glTF `asset.extras` and USD `customLayerData`.
    pub provenance: serde_json::Value,
}

impl<'a> HumanExport<'a> {
    /// A human standing at the origin of the file, without markers or provenance.
    pub fn new(model: &'a Model, postures: &'a [Vec<f64>]) -> HumanExport<'a> {
        HumanExport {
            model,
            postures,
            targets: &[],
            body_posture: BodyPosture::Standing,
            placement: IsometryMatrix3::identity(),
            provenance: serde_json::Value::Null,
        }
    }

    fn validate(&self) -> Result<(), ExportError> {
        if self.postures.is_empty() {
            return Err(ExportError::NoPostures);
        }
        for (index, q) in self.postures.iter().enumerate() {
            if q.len() != self.model.dof_count() {
                return Err(ExportError::PostureLength {
                    index,
                    expected: self.model.dof_count(),
                    found: q.len(),
                });
            }
            if let Some((dof, _)) = self
                .model
                .dofs()
                .iter()
                .zip(q)
                .find(|(_, v)| !v.is_finite())
            {
                return Err(ExportError::NonFinite {
                    index,
                    dof: dof.name.clone(),
                });
            }
        }
        if !self.targets.is_empty() && self.targets.len() != self.postures.len() {
            return Err(ExportError::TargetRows {
                targets: self.targets.len(),
                postures: self.postures.len(),
            });
        }
        self.check_targets()?;
        if !is_placement(&self.placement) {
            return Err(ExportError::BadPlacement);
        }
        self.check_names()
    }

    /// Every marked target is of an effector of the model, at a finite point within the
    /// solver's own bound (a glTF's single-precision positions turn 1e300 into infinity,
    /// which JSON writes as null).
    fn check_targets(&self) -> Result<(), ExportError> {
        let effectors = self.model.effectors();
        for (index, row) in self.targets.iter().enumerate() {
            for &(effector, point) in row {
                let Some(marked) = effectors.get(effector) else {
                    return Err(ExportError::UnknownEffector {
                        index,
                        effector,
                        count: effectors.len(),
                    });
                };
                if !point.iter().all(|v| v.abs() <= MAX_COORDINATE) {
                    return Err(ExportError::BadTarget {
                        index,
                        effector: marked.name.clone(),
                        point,
                    });
                }
            }
        }
        Ok(())
    }

    fn check_names(&self) -> Result<(), ExportError> {
        check_names(self.model)
    }
}

/// The names the exports give their nodes beside the frames' own (the one place they
/// are spelt).
pub(crate) fn end_joint_name(effector: &str) -> String {
    format!("{effector}_end")
}
pub(crate) fn marker_name(effector: &str) -> String {
    format!("target_{effector}")
}
/// The model's name made an identifier, as the joints' names are: a model's name is free
/// text, and three.js rewrites node names with spaces, dots, slashes or brackets, so that a
/// lookup by the file's name failed. Names the body node and the skin.
pub(crate) fn model_identifier(model: &Model) -> String {
    let name: String = model
        .name()
        .chars()
        .map(|c| if c.is_ascii_alphanumeric() { c } else { '_' })
        .collect();
    let lead = if name.starts_with(|c: char| c.is_ascii_digit()) {
        "_"
    } else {
        ""
    };
    format!("{lead}{name}")
}
/// `<model identifier>_body` (a free name in its place when a frame has it).
pub(crate) fn body_node_name(model: &Model) -> String {
    format!("{}_body", model_identifier(model))
}

/// Whether `model` can be exported: consumers find the joints and end points by name
/// (three.js `getObjectByName`, USD joint tokens), so a model whose frame is named like
/// an end point (a frame `tool_end` beside the end point of effector `tool`) cannot be.
/// The export's other nodes (the root, the body, the target markers) take free names
/// where a frame has theirs.
/// So is a model of more joints than glTF's 16-bit JOINTS_0 indices can name (they
/// wrapped past 65,535 without a word).
pub fn check_names(model: &Model) -> Result<(), ExportError> {
    let names = joint_names(model);
    // The root joint beside the frames' and end points'.
    let joints = names.len() + 1;
    if joints > usize::from(u16::MAX) + 1 {
        return Err(ExportError::TooManyJoints { joints });
    }
    let mut seen: std::collections::HashMap<&str, &str> = std::collections::HashMap::new();
    for (name, what) in &names {
        if let Some(first) = seen.insert(name, what) {
            return Err(ExportError::NameClash {
                name: name.clone(),
                first: first.to_string(),
                second: what.clone(),
            });
        }
    }
    Ok(())
}

/// The names the contract gives the human's joints (a frame's own, `<effector>_end`),
/// each with what it is. The root, body and markers take other names in a scene that
/// has theirs already; these cannot.
pub(crate) fn joint_names(model: &Model) -> Vec<(String, String)> {
    let frames = model
        .frames()
        .iter()
        .map(|frame| (frame.name.clone(), format!("frame {:?}", frame.name)));
    let ends = model.effectors().iter().map(|effector| {
        let what = format!("the end point of effector {:?}", effector.name);
        (end_joint_name(&effector.name), what)
    });
    frames.chain(ends).collect()
}

/// The file formats the exporters write.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Format {
    /// glTF 2.0 binary (`.glb`).
    Glb,
    /// USD text (`.usda`, or `.usd`).
    UsdText,
}

/// Why `path`'s extension would mislead a reader about a file written in `format`
/// (viewers pick the parser by it: a `.gltf` is JSON, a `.usdc` binary), if it would.
pub fn extension_problem(path: &std::path::Path, format: Format) -> Option<String> {
    let extension = path
        .extension()
        .map(|e| e.to_string_lossy().to_ascii_lowercase());
    let (misleading, wanted): (&[&str], &str) = match format {
        Format::Glb => (
            &["gltf", "usd", "usda", "usdc", "usdz"],
            "binary glTF: name the file .glb",
        ),
        Format::UsdText => (
            &["usdc", "usdz", "glb", "gltf"],
            "USD text: name the file .usda or .usd",
        ),
    };
    match extension {
        Some(e) if misleading.contains(&e.as_str()) => Some(format!(
            "{} is a .{e} name, but the file written is {wanted}",
            path.display()
        )),
        _ => None,
    }
}

/// The .glb file of a human alone.
pub fn glb(export: &HumanExport) -> Result<Vec<u8>, ExportError> {
    export.validate()?;
    let mut builder = gltf_writer::Builder::new();
    builder.root.asset = asset(export);
    let added = gltf_writer::add_human(&mut builder, export);
    builder.push_default_scene(Some("reachpose"), added.scene_nodes);
    builder.finish()
}

/// The .usda text of a human alone (validated like [`glb`]).
pub fn usd(export: &HumanExport) -> Result<String, ExportError> {
    export.validate()?;
    Ok(usd_writer::usda(export))
}

fn asset(export: &HumanExport) -> gltf_json::Asset {
    gltf_writer::asset(
        format!("reachpose {}", env!("CARGO_PKG_VERSION")),
        provenance_extras(export),
    )
}

pub(crate) fn provenance_extras(export: &HumanExport) -> gltf_json::Extras {
    if export.provenance.is_null() {
        return None;
    }
    serde_json::value::to_raw_value(&export.provenance).ok()
}

/// The colour of the body (linear RGB), in both formats.
pub(crate) const SKIN_COLOR: [f32; 3] = [0.8, 0.62, 0.5];
/// The colour of the target markers (linear RGB), in both formats.
pub(crate) const MARKER_COLOR: [f32; 3] = [0.9, 0.15, 0.1];
/// The radius of a target marker's sphere, metres.
pub(crate) const MARKER_RADIUS: f64 = 0.015;

/// A target marker's sphere, at the origin.
pub(crate) fn marker_sphere() -> BodyMesh {
    capsule_mesh([0.0; 3], [0.0; 3], MARKER_RADIUS)
}

impl HumanExport<'_> {
    /// The effectors that get a marker: those with a target in any posture, in index
    /// order.
    pub(crate) fn marked_effectors(&self) -> Vec<usize> {
        let mut effectors: Vec<usize> = self.targets.iter().flatten().map(|(e, _)| *e).collect();
        effectors.sort_unstable();
        effectors.dedup();
        effectors
    }

    /// Effector `e`'s target in posture `k`, if it has one there.
    fn target_of(&self, k: usize, e: usize) -> Option<[f64; 3]> {
        self.targets[k]
            .iter()
            .find(|(effector, _)| *effector == e)
            .map(|(_, p)| *p)
    }

    /// Whether effector `e` has a target in posture `k` (its marker is shown then only).
    pub(crate) fn is_marked(&self, k: usize, e: usize) -> bool {
        self.target_of(k, e).is_some()
    }

    /// Where effector `e`'s marker is in each posture: its target; in a posture that
    /// leaves that hand free (where the marker is hidden), the target of the nearest
    /// earlier posture that has one, else of the nearest later one, so that the marker
    /// does not slide between rows toward a hand no target is for; the hand itself when
    /// no posture targets it. One pass (a search from each posture had made a long run
    /// of free rows quadratic: 100,000 rows took 11 s).
    pub(crate) fn marker_positions(&self, e: usize) -> Vec<[f64; 3]> {
        let mut last = None;
        let held: Vec<Option<[f64; 3]>> = (0..self.targets.len())
            .map(|k| {
                last = self.target_of(k, e).or(last);
                last
            })
            .collect();
        let first = held.iter().flatten().next().copied();
        held.into_iter()
            .enumerate()
            .map(|(k, target)| {
                target.or(first).unwrap_or_else(|| {
                    reachpose::kinematics::effector_positions(self.model, &self.postures[k])[e]
                        .into()
                })
            })
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_free_rows_marker_waits_at_the_nearest_earlier_target_else_the_next() {
        let model = Model::default_model();
        let postures = vec![model.neutral(); 6];
        let (a, b) = ([0.1, 0.2, 0.3], [0.4, 0.5, 0.6]);
        let targets: Vec<MarkedTargets> = vec![
            vec![],
            vec![(0, a)],
            vec![(1, b)],
            vec![],
            vec![(0, b)],
            vec![],
        ];
        let export = HumanExport {
            targets: &targets,
            ..HumanExport::new(&model, &postures)
        };
        assert_eq!(export.marker_positions(0), vec![a, a, a, a, b, b]);
        assert_eq!(export.marker_positions(1), vec![b; 6]);
        // An effector no row targets: the hand itself.
        let hand = reachpose::kinematics::effector_positions(&model, &model.neutral())[0];
        let none: Vec<MarkedTargets> = vec![vec![(1, b)]; 6];
        let export = HumanExport {
            targets: &none,
            ..HumanExport::new(&model, &postures)
        };
        assert_eq!(export.marker_positions(0), vec![<[f64; 3]>::from(hand); 6]);
    }
}
