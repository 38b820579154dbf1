//! The exported skeleton, the same for glTF and USD: a root joint for frame 0 (which the
//! legs and pelvis are bound to), one joint per model frame named after it, and one
//! `<effector>_end` joint per end-effector at its point. Transforms come from the
//! engine's forward kinematics, so any valid model exports correctly.

use nalgebra::{IsometryMatrix3, Translation3, UnitQuaternion, Vector3};
use reachpose::Model;
use reachpose::kinematics;

/// The name of the root joint (frame 0); in a model with a frame of this name, the root
/// takes it with underscores added until no frame has it (consumers find the frames'
/// joints by name).
pub const ROOT_JOINT: &str = "reachpose_root";

/// One joint of the exported skeleton.
#[derive(Debug, Clone, PartialEq)]
pub struct Joint {
    pub name: String,
    /// Index into `Skeleton::joints`; `None` for the root.
    pub parent: Option<usize>,
}

/// The skeleton and its transforms for a sequence of postures.
#[derive(Debug, Clone)]
pub struct Skeleton {
    pub joints: Vec<Joint>,
    /// Per joint: the transform in frame 0 (the skeleton's space) in the neutral posture.
    pub bind: Vec<IsometryMatrix3<f64>>,
    /// Per posture, per joint: the transform relative to the parent joint.
    pub local: Vec<Vec<IsometryMatrix3<f64>>>,
}

impl Skeleton {
    /// Index of the joint of model frame `frame`.
    pub fn frame_joint(frame: usize) -> usize {
        frame + 1
    }

    pub fn new(model: &Model, postures: &[Vec<f64>]) -> Skeleton {
        let mut root_name = ROOT_JOINT.to_string();
        while model.frame_index(&root_name).is_some() {
            root_name.push('_');
        }
        let mut joints = vec![Joint {
            name: root_name,
            parent: None,
        }];
        for frame in model.frames() {
            joints.push(Joint {
                name: frame.name.clone(),
                parent: Some(frame.parent.map(Skeleton::frame_joint).unwrap_or(0)),
            });
        }
        for effector in model.effectors() {
            joints.push(Joint {
                name: crate::end_joint_name(&effector.name),
                parent: Some(Skeleton::frame_joint(effector.frame)),
            });
        }
        let world_of = |q: &[f64]| {
            let frames = kinematics::frame_transforms(model, q);
            let mut world = vec![IsometryMatrix3::identity()];
            world.extend(frames.iter().copied());
            for effector in model.effectors() {
                world.push(frames[effector.frame] * Translation3::from(effector.point));
            }
            world
        };
        let bind = world_of(&model.neutral());
        // Only the local transforms are kept: a posture's world ones were 6.7 KB, half of
        // a glTF export's memory, and read by nothing.
        let mut local = Vec::with_capacity(postures.len());
        for q in postures {
            let w = world_of(q);
            local.push(
                joints
                    .iter()
                    .enumerate()
                    .map(|(j, joint)| match joint.parent {
                        Some(p) => w[p].inverse() * w[j],
                        None => w[j],
                    })
                    .collect(),
            );
        }
        Skeleton {
            joints,
            bind,
            local,
        }
    }

    /// Per posture, per joint: the local rotation, each in the hemisphere of the same
    /// joint's in the posture before, so that interpolation between postures takes the
    /// short way (glTF's slerp as much as Blender's curve per component of USD's).
    pub fn local_rotations(&self) -> Vec<Vec<UnitQuaternion<f64>>> {
        let mut rotations: Vec<Vec<UnitQuaternion<f64>>> = Vec::with_capacity(self.local.len());
        for local in &self.local {
            let mut row: Vec<UnitQuaternion<f64>> = local
                .iter()
                .map(|t| UnitQuaternion::from_rotation_matrix(&t.rotation))
                .collect();
            if let Some(previous) = rotations.last() {
                for (q, p) in row.iter_mut().zip(previous) {
                    if q.coords.dot(&p.coords) < 0.0 {
                        *q = UnitQuaternion::new_unchecked(-q.into_inner());
                    }
                }
            }
            rotations.push(row);
        }
        rotations
    }

    /// Index of the joint a body-mesh vertex is bound to (`None` = frame 0 = the root).
    pub fn vertex_joint(frame: Option<usize>) -> usize {
        frame.map(Skeleton::frame_joint).unwrap_or(0)
    }
}

/// Translation and unit quaternion (x, y, z, w) of a rigid transform, in f32.
pub fn translation_rotation(t: &IsometryMatrix3<f64>) -> ([f32; 3], [f32; 4]) {
    let v: Vector3<f64> = t.translation.vector;
    let q = UnitQuaternion::from_rotation_matrix(&t.rotation);
    (
        [v.x as f32, v.y as f32, v.z as f32],
        [q.i as f32, q.j as f32, q.k as f32, q.w as f32],
    )
}
