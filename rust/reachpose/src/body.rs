//! The simple body mesh shared by the Blender rig and the glTF and USD exports: a capsule
//! per body segment, rigidly skinned to the frame it moves with, plus an unposed pelvis,
//! legs (standing or seated) and a neck and head that follow the top of the trunk.
//!
//! It is built from the compiled model alone, so any valid model gets a body: segments
//! run between consecutive frame origins in the neutral posture (the bind pose); the
//! frames every end-effector depends on are the trunk; the sizes of the parts the model
//! does not describe (head, legs) scale with the trunk's height.

use std::ops::Range;

use nalgebra::{IsometryMatrix3, Point3, Vector3};

use crate::kinematics;
use crate::model::Model;

/// How the unposed legs stand.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum BodyPosture {
    /// Legs straight down (the default).
    #[default]
    Standing,
    /// A driver's: thighs forward, shanks forward and down, feet on pedals; the heels
    /// 0.15 of stature below the hips (0.27 m for m50), so that the feet rest on a car's
    /// floor with the H-point (the hip) that far above it, a sedan's (the shipped cabin's;
    /// a chair's seat is higher: there they reach forward above the floor).
    Seated,
}

impl BodyPosture {
    /// `standing` or `seated`.
    pub fn as_str(&self) -> &'static str {
        match self {
            BodyPosture::Standing => "standing",
            BodyPosture::Seated => "seated",
        }
    }

    /// Parses `standing` or `seated`.
    pub fn from_name(name: &str) -> Option<BodyPosture> {
        match name {
            "standing" => Some(BodyPosture::Standing),
            "seated" => Some(BodyPosture::Seated),
            _ => None,
        }
    }
}

/// One named piece of the mesh and the frame it moves with.
#[derive(Debug, Clone, PartialEq)]
pub struct BodyPart {
    /// What it is: a segment named after its frame, `neck`, `head`, `pelvis`,
    /// `right_thigh`, ...
    pub name: String,
    /// The frame this part is skinned to; `None`: frame 0, which never moves.
    pub frame: Option<usize>,
    /// Its vertices' indices into [`BodyMesh::positions`].
    pub vertices: Range<u32>,
}

/// A triangle mesh in frame 0 coordinates (metres) in the neutral posture, each vertex
/// skinned with weight 1 to one frame.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct BodyMesh {
    /// Vertex positions, metres in frame 0, neutral posture.
    pub positions: Vec<[f64; 3]>,
    /// Unit vertex normals, one per vertex.
    pub normals: Vec<[f64; 3]>,
    /// Counter-clockwise seen from outside.
    pub triangles: Vec<[u32; 3]>,
    /// Per vertex: the frame it moves with; `None` for frame 0 (pelvis and legs).
    pub vertex_frames: Vec<Option<usize>>,
    /// The named pieces, each a contiguous range of vertices.
    pub parts: Vec<BodyPart>,
}

/// The stature the body proportions below are written for (the built-in m50), metres.
const REFERENCE_STATURE: f64 = 1.756;
/// The trunk's height (frame 0 to the top trunk frame) as a fraction of stature.
const TRUNK_FRACTION: f64 = 0.29;
/// Segments shorter than this are joints with no length of their own (DH artefacts).
const MIN_SEGMENT: f64 = 1e-3;
/// How much of its length a trunk rises from frame 0 to its top, at least: less, and the
/// model has none (a serial arm reaching sideways). Relative, so that a body of any size
/// has its trunk (an absolute 0.1 m took the head off a body of 0.33 m).
const TRUNK_RISE: f64 = 0.5;
/// How far beyond the trunk's top an effector must lie for its branch to be a limb, as a
/// fraction of the trunk's length (an arm is 1.5 of it, a fingertip beyond a palm 0.06).
const LIMB_FRACTION: f64 = 0.25;
const TRUNK_RADIUS: f64 = 0.11;
const AROUND: usize = 12;
const CAP_RINGS: usize = 4;

impl BodyMesh {
    /// Vertex positions in posture `q`: each vertex carried by its frame from the
    /// neutral posture to `q` (linear blend skinning with one influence).
    ///
    /// # Panics
    ///
    /// If `q` is not a posture of `model` (see
    /// [`check_posture`](crate::kinematics::check_posture)), or the mesh was built from a
    /// model with more frames.
    pub fn posed_positions(&self, model: &Model, q: &[f64]) -> Vec<[f64; 3]> {
        let rest = kinematics::frame_transforms(model, &model.neutral());
        let posed = kinematics::frame_transforms(model, q);
        let carry: Vec<_> = rest
            .iter()
            .zip(&posed)
            .map(|(r, p)| p * r.inverse())
            .collect();
        self.positions
            .iter()
            .zip(&self.vertex_frames)
            .map(|(p, frame)| match frame {
                Some(f) => carry[*f].transform_point(&Point3::from(*p)).coords.into(),
                None => *p,
            })
            .collect()
    }

    fn add_capsule(
        &mut self,
        name: String,
        frame: Option<usize>,
        a: Vector3<f64>,
        b: Vector3<f64>,
        radius: f64,
    ) {
        let first = self.positions.len() as u32;
        let axis = b - a;
        let length = axis.norm();
        let up = if length > 1e-9 {
            axis / length
        } else {
            Vector3::y()
        };
        let helper = if up.x.abs() < 0.9 {
            Vector3::x()
        } else {
            Vector3::z()
        };
        let side = up.cross(&helper).normalize();
        let front = up.cross(&side);
        let push = |mesh: &mut BodyMesh, position: Vector3<f64>, normal: Vector3<f64>| {
            mesh.positions.push(position.into());
            mesh.normals.push(normal.into());
            mesh.vertex_frames.push(frame);
        };
        // A pole vertex at each end and rings in between (no degenerate triangles): the
        // cap at `a` from just above its pole to the equator, then the cap at `b`.
        push(self, a - up * radius, -up);
        let quarter = std::f64::consts::FRAC_PI_2;
        let mut rings = 0u32;
        let step = quarter / CAP_RINGS as f64;
        let below: Vec<f64> = (1..=CAP_RINGS)
            .map(|i| -quarter + step * i as f64)
            .collect();
        let above: Vec<f64> = (0..CAP_RINGS).map(|i| step * i as f64).collect();
        for (centre, angles) in [(a, below), (b, above)] {
            for angle in angles {
                for k in 0..AROUND {
                    let phi = std::f64::consts::TAU * k as f64 / AROUND as f64;
                    let normal =
                        (side * phi.cos() + front * phi.sin()) * angle.cos() + up * angle.sin();
                    push(self, centre + normal * radius, normal);
                }
                rings += 1;
            }
        }
        push(self, b + up * radius, up);
        let around = AROUND as u32;
        let ring = |r: u32, k: u32| first + 1 + r * around + k % around;
        let top = first + 1 + rings * around;
        for k in 0..around {
            self.triangles.push([first, ring(0, k + 1), ring(0, k)]);
            for r in 0..rings - 1 {
                let (p, q) = (ring(r, k), ring(r, k + 1));
                let (s, t) = (ring(r + 1, k), ring(r + 1, k + 1));
                self.triangles.push([p, q, t]);
                self.triangles.push([p, t, s]);
            }
            self.triangles
                .push([top, ring(rings - 1, k), ring(rings - 1, k + 1)]);
        }
        self.parts.push(BodyPart {
            name,
            frame,
            vertices: first..self.positions.len() as u32,
        });
    }
}

/// A closed capsule from `a` to `b` (a sphere when they coincide), skinned to frame 0:
/// for markers and props that share the body's mesh format.
pub fn capsule_mesh(a: [f64; 3], b: [f64; 3], radius: f64) -> BodyMesh {
    let mut mesh = BodyMesh::default();
    mesh.add_capsule(
        "capsule".into(),
        None,
        Vector3::from(a),
        Vector3::from(b),
        radius,
    );
    mesh
}

/// Frame `f`'s two segments at neutral (`rest`): from its parent's origin (frame 0's for a
/// root frame) to its joint, rigid with the parent, and from the joint to its own origin.
fn segment_points(
    model: &Model,
    rest: &[IsometryMatrix3<f64>],
    f: usize,
) -> (Vector3<f64>, Vector3<f64>, Vector3<f64>) {
    let frame = &model.frames()[f];
    let (start, joint) = match frame.parent {
        Some(p) => (
            rest[p].translation.vector,
            (rest[p] * frame.fixed).translation.vector,
        ),
        None => (Vector3::zeros(), frame.fixed.translation.vector),
    };
    (start, joint, rest[f].translation.vector)
}

/// Whether `frame` is `of` or one of its ancestors.
fn is_ancestor_or_self(model: &Model, frame: usize, of: usize) -> bool {
    let mut cursor = Some(of);
    while let Some(c) = cursor {
        if c == frame {
            return true;
        }
        cursor = model.frames()[c].parent;
    }
    false
}

/// The top of the trunk (the frame the neck and head follow), from the frames' origins
/// at neutral (`rest`), "reach" being a path's length through the frames:
/// - where the effectors' chains part into limbs: the deepest frame every effector depends
///   on, if at least two of its branches hold an effector that lies beyond it by
///   `LIMB_FRACTION` of the trunk's reach or more (two arms, an arm and a head; not
///   fingertips under a palm);
/// - else (one hand; a palm and a fingertip) the deepest frame above it where the frame
///   tree branches (where the other arm hangs, effector or not);
/// - else, in a serial chain, its highest frame among those that leave at least as long an
///   arm as the trunk below them (the top of the spine an arm hangs from; not the arm
///   itself, raised at neutral).
///
/// A top that rises less than `TRUNK_RISE` of its reach above frame 0 is none (a serial
/// arm). Every frame of one hand's chain had been "shared by every effector", and the
/// head sat on the palm; and limbs had been told by their elbows, which a wrist resting
/// bent hid.
fn trunk_top(model: &Model, rest: &[IsometryMatrix3<f64>]) -> Option<usize> {
    let frames = model.frames();
    let origin = |f: usize| rest[f].translation.vector;
    // Path length from frame 0 through each frame's joint to its origin, at neutral.
    let mut reach = vec![0.0; frames.len()];
    for (f, frame) in frames.iter().enumerate() {
        let (start, joint, end) = segment_points(model, rest, f);
        let before = frame.parent.map_or(0.0, |p| reach[p]);
        reach[f] = before + (joint - start).norm() + (end - joint).norm();
    }
    let effector_reach = |e: &crate::model::Effector| reach[e.frame] + e.point.norm();
    let common = (0..frames.len()).rev().find(|&f| {
        model
            .effectors()
            .iter()
            .all(|e| is_ancestor_or_self(model, f, e.frame))
    })?;
    let limbs = frames
        .iter()
        .enumerate()
        .filter(|(_, c)| c.parent == Some(common))
        .filter(|&(child, _)| {
            model.effectors().iter().any(|e| {
                is_ancestor_or_self(model, child, e.frame)
                    && effector_reach(e) - reach[common] >= LIMB_FRACTION * reach[common]
            })
        })
        .count();
    let branches = |f: usize| frames.iter().filter(|c| c.parent == Some(f)).count();
    let ancestors = std::iter::successors(frames[common].parent, |&c| frames[c].parent);
    let top = if limbs >= 2 {
        common
    } else if let Some(branching) = ancestors.clone().find(|&c| branches(c) >= 2) {
        branching
    } else {
        // Root first; the shallowest of the highest, as a joint's frames share a point.
        let chain: Vec<usize> = ancestors.collect::<Vec<_>>().into_iter().rev().collect();
        let trunks: Vec<usize> = chain
            .into_iter()
            .filter(|&f| reach[common] - reach[f] >= reach[f])
            .collect();
        let highest = trunks.iter().map(|&f| origin(f).y).fold(f64::MIN, f64::max);
        *trunks
            .iter()
            .find(|&&f| origin(f).y >= highest - MIN_SEGMENT)?
    };
    let rise = origin(top).y;
    (rise > MIN_SEGMENT && rise >= TRUNK_RISE * reach[top]).then_some(top)
}

/// The body mesh of `model` in the neutral posture, legs in `posture`.
pub fn body_mesh(model: &Model, posture: BodyPosture) -> BodyMesh {
    let rest = kinematics::frame_transforms(model, &model.neutral());
    let origin = |f: Option<usize>| match f {
        Some(f) => rest[f].translation.vector,
        None => Vector3::zeros(),
    };
    let trunk_top = trunk_top(model, &rest);
    // A body without a trunk (a serial arm) stands on the reference body's legs.
    let stature = trunk_top.map_or(REFERENCE_STATURE, |f| origin(Some(f)).y / TRUNK_FRACTION);
    let scale = stature / REFERENCE_STATURE;
    let is_trunk = |frame: Option<usize>| match (frame, trunk_top) {
        (None, _) => true,
        (Some(f), Some(top)) => is_ancestor_or_self(model, f, top),
        (Some(_), None) => false,
    };
    let limb_radius = |length: f64| (0.15 * length).clamp(0.03, 0.055) * scale.sqrt();

    let mut mesh = BodyMesh::default();
    for (i, frame) in model.frames().iter().enumerate() {
        let (start, joint, end) = segment_points(model, &rest, i);
        // Parent origin to this frame's joint: rigid with the parent (a fixed offset).
        if (joint - start).norm() > MIN_SEGMENT {
            let radius = if is_trunk(frame.parent) {
                TRUNK_RADIUS * scale
            } else {
                limb_radius((joint - start).norm())
            };
            let name = format!("{}_offset", frame.name);
            mesh.add_capsule(name, frame.parent, start, joint, radius);
        }
        // The joint to this frame's origin moves with this frame: the joint point lies on
        // its axis, so it is fixed in this frame too.
        if (end - joint).norm() > MIN_SEGMENT {
            let radius = if is_trunk(Some(i)) {
                TRUNK_RADIUS * scale
            } else {
                limb_radius((end - joint).norm())
            };
            mesh.add_capsule(frame.name.clone(), Some(i), joint, end, radius);
        }
    }
    // Hands: a short capsule past each end-effector frame, along its last segment (the
    // fingers beyond the palm centre), and a thumb.
    for effector in model.effectors() {
        let f = effector.frame;
        if model.frames().iter().any(|other| other.parent == Some(f)) {
            continue;
        }
        let end = origin(Some(f));
        let direction = end - origin(model.frames()[f].parent);
        if direction.norm() > MIN_SEGMENT {
            let along = direction.normalize();
            let tip = end + along * 0.06 * scale;
            let name = format!("{}_fingers", effector.name);
            mesh.add_capsule(name, Some(f), end, tip, 0.025 * scale.sqrt());
            // A thumb, on the side that faces forward in the neutral posture (standing,
            // arms at the sides, thumbs forward), so that the hand's turn shows: the
            // fingers alone look the same from every side.
            let forward = Vector3::z() - along * along.z;
            if forward.norm() > 0.5 {
                let base = end - along * 0.015 * scale;
                let thumb_tip = base + forward.normalize() * 0.04 * scale + along * 0.02 * scale;
                let name = format!("{}_thumb", effector.name);
                mesh.add_capsule(name, Some(f), base, thumb_tip, 0.014 * scale.sqrt());
            }
        }
    }
    // Neck and head follow the top of the trunk; they have no joints of their own.
    if let Some(top) = trunk_top {
        let base = origin(Some(top));
        let neck_top = base + Vector3::y() * 0.08 * scale;
        mesh.add_capsule("neck".into(), Some(top), base, neck_top, 0.05 * scale);
        let head = neck_top + Vector3::y() * 0.11 * scale;
        mesh.add_capsule(
            "head".into(),
            Some(top),
            head,
            head + Vector3::new(0.0, 0.02, 0.01) * scale,
            0.1 * scale,
        );
    }
    // Pelvis and legs: unposed, with frame 0. Proportions of stature (Winter 2009):
    // hip joints 0.04 H below and 0.05 H either side of the lumbosacral joint, thigh
    // 0.245 H, shank 0.246 H, foot 0.152 H.
    let h = stature;
    mesh.add_capsule(
        "pelvis".into(),
        None,
        Vector3::new(-0.05 * h, -0.02 * h, 0.0),
        Vector3::new(0.05 * h, -0.02 * h, 0.0),
        TRUNK_RADIUS * scale,
    );
    for (side, x) in [("right", -0.05 * h), ("left", 0.05 * h)] {
        let hip = Vector3::new(x, -0.04 * h, 0.0);
        let (knee, ankle) = match posture {
            BodyPosture::Standing => {
                let knee = hip - Vector3::y() * 0.245 * h;
                (knee, knee - Vector3::y() * 0.246 * h)
            }
            BodyPosture::Seated => {
                // The shank 35 degrees below the horizontal (sin 0.574, cos 0.819).
                let knee = hip + Vector3::new(0.0, 0.02 * h, 0.245 * h);
                (knee, knee + Vector3::new(0.0, -0.574, 0.819) * 0.246 * h)
            }
        };
        let toe = match posture {
            BodyPosture::Standing => ankle + Vector3::new(0.0, -0.02 * h, 0.12 * h),
            // On a pedal: the foot tipped up.
            BodyPosture::Seated => ankle + Vector3::new(0.0, 0.03 * h, 0.115 * h),
        };
        mesh.add_capsule(format!("{side}_thigh"), None, hip, knee, 0.075 * scale);
        mesh.add_capsule(format!("{side}_shank"), None, knee, ankle, 0.055 * scale);
        mesh.add_capsule(format!("{side}_foot"), None, ankle, toe, 0.04 * scale);
    }
    mesh
}
