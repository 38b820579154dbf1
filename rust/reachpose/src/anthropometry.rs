//! The parametric 30-DOF human the built-in models are generated from.
//!
//! The body is described the way an anatomist would: where each joint is and about which
//! world axis it turns (in the neutral posture: standing, arms hanging at the sides,
//! palms facing the thighs). [`dh_chain`] turns those joint axis lines into
//! Denavit-Hartenberg parameters, so the neutral posture is q = 0 by construction and
//! the left arm is the exact mirror of the right.
//!
//! The built-in model files in `models/` are this module's output
//! (`cargo run -p reachpose --example generate_models`); a test keeps them in step.

use nalgebra::{IsometryMatrix3, Matrix3, Rotation3, Translation3, Vector3};

use crate::model::{
    DofSpec, EffectorSpec, FrameSpec, IDENTITY_ROWS, MODEL_FORMAT, ModelFile, rows_from_rigid,
};

/// A joint axis in the neutral posture: a world line and the direction about which a
/// positive joint value turns (right-hand rule).
#[derive(Debug, Clone, Copy)]
pub struct AxisLine {
    /// A point on the line, metres in frame 0.
    pub point: Vector3<f64>,
    /// The unit direction a positive joint value turns about.
    pub direction: Vector3<f64>,
}

impl AxisLine {
    /// The line through `point` along `direction` (normalised here).
    pub fn new(point: [f64; 3], direction: [f64; 3]) -> AxisLine {
        AxisLine {
            point: Vector3::from(point),
            direction: Vector3::from(direction).normalize(),
        }
    }

    /// The mirror image through the body's mid-sagittal plane (x = 0). The direction is
    /// reflected and negated, so that the same joint value is the same anatomical motion
    /// on the other side.
    pub fn mirrored(&self) -> AxisLine {
        let m = Vector3::new(-1.0, 1.0, 1.0);
        AxisLine {
            point: self.point.component_mul(&m),
            direction: -self.direction.component_mul(&m),
        }
    }
}

/// Standard DH parameters taking a frame whose z axis is one joint line to a frame whose
/// z axis is the next, and the resulting frame.
#[derive(Debug, Clone, Copy)]
pub struct DhStep {
    /// Radians, about the previous z.
    pub theta: f64,
    /// Metres, along the previous z.
    pub d: f64,
    /// Metres, along the new x.
    pub a: f64,
    /// Radians, about the new x.
    pub alpha: f64,
    /// World transform of the new frame in the neutral posture.
    pub frame: IsometryMatrix3<f64>,
}

/// Denavit-Hartenberg parameters for a chain: `start`'s z axis is the first joint's axis;
/// `next_axes[k]` is the z axis of frame k of the chain (the axis of the joint after it,
/// or any line for a terminal frame). Each step is the classic construction: x along the
/// common normal of consecutive z axes (through the previous origin when they are
/// parallel), theta and alpha the angles about z and x.
pub fn dh_chain(start: &IsometryMatrix3<f64>, next_axes: &[AxisLine]) -> Vec<DhStep> {
    const PARALLEL: f64 = 1e-9;
    let mut previous = *start;
    let mut steps = Vec::with_capacity(next_axes.len());
    for next in next_axes {
        let o = previous.translation.vector;
        let z = previous.rotation * Vector3::z();
        let x_prev = previous.rotation * Vector3::x();
        let u = next.direction;
        let w = next.point - o;
        let cross = z.cross(&u);
        let (x, d, a) = if cross.norm() > PARALLEL {
            // Closest points o + s z and p + t u of the two lines.
            let normal = cross.normalize();
            let b = z.dot(&u);
            let denom = 1.0 - b * b;
            let s = (w.dot(&z) - b * w.dot(&u)) / denom;
            let a = w.dot(&normal);
            (normal, s, a)
        } else {
            let perpendicular = w - z * w.dot(&z);
            if perpendicular.norm() > PARALLEL {
                (perpendicular.normalize(), 0.0, perpendicular.norm())
            } else {
                // Collinear axes: keep x, slide along z.
                (x_prev, w.dot(&z), 0.0)
            }
        };
        let theta = x_prev.cross(&x).dot(&z).atan2(x_prev.dot(&x));
        let alpha = z.cross(&u).dot(&x).atan2(z.dot(&u));
        let y = u.cross(&x);
        let frame = IsometryMatrix3::from_parts(
            Translation3::from(o + z * d + x * a),
            Rotation3::from_matrix_unchecked(Matrix3::from_columns(&[x, y, u])),
        );
        steps.push(DhStep {
            theta,
            d,
            a,
            alpha,
            frame,
        });
        previous = frame;
    }
    steps
}

/// A frame at `axis.point` whose z axis is `axis.direction` and whose x axis points
/// toward `toward` (perpendicular to z), expressed relative to `parent`: the `fixed`
/// transform that starts a branch (the paper's T_transform).
pub fn branch_start(
    parent: &IsometryMatrix3<f64>,
    axis: &AxisLine,
    toward: &Vector3<f64>,
) -> IsometryMatrix3<f64> {
    let z = axis.direction;
    let seed = toward - axis.point;
    let x = (seed - z * seed.dot(&z)).normalize();
    let world = IsometryMatrix3::from_parts(
        Translation3::from(axis.point),
        Rotation3::from_matrix_unchecked(Matrix3::from_columns(&[x, z.cross(&x), z])),
    );
    parent.inverse() * world
}

/// Body dimensions as fractions of stature. Segment lengths: Drillis & Contini (1966) as
/// tabulated in Winter, Biomechanics and Motor Control of Human Movement, 4th ed. (2009),
/// fig. 4.1; joint heights above the lumbosacral joint estimated from the same figure.
#[derive(Debug, Clone, Copy)]
pub struct Proportions {
    /// Heights of the four spine joints above the lumbosacral joint (L5/S1, L3/L4,
    /// T12/L1, T6/T7) and of the top of the thorax (C7/T1).
    pub spine_joints: [f64; 4],
    /// Height of the top of the thorax (C7/T1) above the lumbosacral joint.
    pub spine_top: f64,
    /// Right sternoclavicular joint (x, y, z) from frame 0.
    pub sternoclavicular: [f64; 3],
    /// Right glenohumeral joint centre (x, y, z) from frame 0.
    pub glenohumeral: [f64; 3],
    /// Shoulder (glenohumeral) to elbow.
    pub upper_arm: f64,
    /// Elbow to wrist.
    pub forearm: f64,
    /// Wrist to the centre of the palm (the grip centre).
    pub palm: f64,
}

/// The proportions used for every built-in model.
pub const WINTER_PROPORTIONS: Proportions = Proportions {
    spine_joints: [0.0, 0.065, 0.125, 0.205],
    spine_top: 0.29,
    sternoclavicular: [-0.012, 0.25, 0.033],
    glenohumeral: [-0.100, 0.232, 0.0],
    upper_arm: 0.186,
    forearm: 0.146,
    palm: 0.045,
};

/// Weights of the paper's Table 1 for the spine DOFs of one joint: (lateral bend,
/// flexion(+)/extension(-), axial twist) as (weight_neg, weight_pos).
const SPINE_WEIGHTS: [(f64, f64); 3] = [(100.0, 100.0), (1000.0, 100.0), (5.0, 5.0)];
/// Per spine joint, limits in radians: lateral bend, flexion/extension, twist.
const SPINE_LIMITS: [(f64, f64); 3] = [(-0.16, 0.16), (-0.10, 0.35), (-0.20, 0.20)];

/// One arm DOF: name suffix, limits (radians) and Table 1 weights (neg, pos).
struct ArmDof {
    name: &'static str,
    lower: f64,
    upper: f64,
    weights: (f64, f64),
}

const ARM_DOFS: [ArmDof; 9] = [
    // q13 / q22: weight 75 either sign.
    ArmDof {
        name: "clavicle_protraction",
        lower: -0.26,
        upper: 0.26,
        weights: (75.0, 75.0),
    },
    ArmDof {
        name: "clavicle_elevation",
        lower: -0.17,
        upper: 0.52,
        weights: (1.0, 1.0),
    },
    ArmDof {
        name: "shoulder_flexion",
        lower: -0.87,
        upper: 3.05,
        weights: (1.0, 1.0),
    },
    ArmDof {
        name: "shoulder_abduction",
        lower: -0.52,
        upper: 2.97,
        weights: (1.0, 1.0),
    },
    // q17 / q26: weight 50 where q - neutral > 0 (internal rotation).
    ArmDof {
        name: "shoulder_rotation",
        lower: -1.57,
        upper: 1.22,
        weights: (1.0, 50.0),
    },
    ArmDof {
        name: "elbow_flexion",
        lower: 0.0,
        upper: 2.53,
        weights: (1.0, 1.0),
    },
    ArmDof {
        name: "forearm_pronation",
        lower: -1.40,
        upper: 1.40,
        weights: (1.0, 1.0),
    },
    ArmDof {
        name: "wrist_flexion",
        lower: -1.22,
        upper: 1.31,
        weights: (1.0, 1.0),
    },
    ArmDof {
        name: "wrist_deviation",
        lower: -0.35,
        upper: 0.52,
        weights: (1.0, 1.0),
    },
];

/// The 30-DOF dual-arm human of the given stature (metres), as a model file.
pub fn human_model(name: &str, description: &str, stature: f64, p: &Proportions) -> ModelFile {
    let h = stature;
    let scaled = |v: [f64; 3]| [v[0] * h, v[1] * h, v[2] * h];
    let mut dofs = Vec::new();
    let mut frames = Vec::new();

    // Spine: four joints of (lateral bend about z, flexion about x, twist about y).
    let spine_axes = [[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]];
    let spine_roles = ["lateral", "flexion", "twist"];
    let mut spine_next = Vec::new();
    for j in 0..4 {
        let at = [0.0, p.spine_joints[j] * h, 0.0];
        let above = if j + 1 < 4 {
            [0.0, p.spine_joints[j + 1] * h, 0.0]
        } else {
            [0.0, p.spine_top * h, 0.0]
        };
        // The axis after the twist is the next joint's lateral bend; after the last
        // joint a line of the same direction at the top of the thorax ends the spine.
        spine_next.push(AxisLine::new(at, spine_axes[1]));
        spine_next.push(AxisLine::new(at, spine_axes[2]));
        spine_next.push(AxisLine::new(above, spine_axes[0]));
    }
    let spine = dh_chain(&IsometryMatrix3::identity(), &spine_next);
    let mut parent: Option<String> = None;
    for (k, step) in spine.iter().enumerate() {
        let (joint, role) = (k / 3 + 1, k % 3);
        let dof_name = format!("spine_{joint}_{}", spine_roles[role]);
        let (weight_neg, weight_pos) = SPINE_WEIGHTS[role];
        let (lower, upper) = SPINE_LIMITS[role];
        dofs.push(DofSpec {
            name: dof_name.clone(),
            lower,
            upper,
            neutral: 0.0,
            weight_neg,
            weight_pos,
        });
        frames.push(frame_spec(&dof_name, parent.take(), None, step, Some(k)));
        parent = Some(dof_name);
    }
    let spine_top_name = parent.expect("the spine has frames");
    let spine_top = spine.last().expect("the spine has frames").frame;

    // Right arm axis lines in the neutral posture; the left arm is their mirror image.
    let sc = scaled(p.sternoclavicular);
    let gh = scaled(p.glenohumeral);
    let elbow = [gh[0], gh[1] - p.upper_arm * h, gh[2]];
    let wrist = [gh[0], elbow[1] - p.forearm * h, gh[2]];
    let palm = [gh[0], wrist[1] - p.palm * h, gh[2]];
    // The shoulder frame (no joint) sits at the glenohumeral centre: its parent's z runs
    // along the clavicle, so the DH construction puts it there and not at the foot of
    // the common normal of the clavicle and shoulder axes.
    let clavicle = [gh[0] - sc[0], gh[1] - sc[1], gh[2] - sc[2]];
    let right_axes = [
        AxisLine::new(sc, [0.0, 1.0, 0.0]),     // clavicle protraction
        AxisLine::new(sc, [0.0, 0.0, -1.0]),    // clavicle elevation
        AxisLine::new(sc, clavicle),            // the shoulder frame (no joint)
        AxisLine::new(gh, [-1.0, 0.0, 0.0]),    // shoulder flexion
        AxisLine::new(gh, [0.0, 0.0, -1.0]),    // shoulder abduction
        AxisLine::new(gh, [0.0, 1.0, 0.0]),     // shoulder internal rotation
        AxisLine::new(elbow, [-1.0, 0.0, 0.0]), // elbow flexion
        AxisLine::new(elbow, [0.0, 1.0, 0.0]),  // forearm pronation
        AxisLine::new(wrist, [0.0, 0.0, 1.0]),  // wrist flexion
        AxisLine::new(wrist, [1.0, 0.0, 0.0]),  // wrist ulnar deviation
        // Frames without joints: the hand's long axis at the wrist, then the palm centre.
        AxisLine::new(wrist, [0.0, -1.0, 0.0]),
        AxisLine::new(palm, [0.0, -1.0, 0.0]),
    ];
    // Which frames of the arm chain are driven by which DOF (an index into ARM_DOFS);
    // the jointless ones are named here.
    let arm_frames: [Result<usize, &str>; 11] = [
        Ok(0),
        Ok(1),
        Err("shoulder"),
        Ok(2),
        Ok(3),
        Ok(4),
        Ok(5),
        Ok(6),
        Ok(7),
        Ok(8),
        Err("palm"),
    ];
    let mut end_effectors = Vec::new();
    for (side, mirror) in [("right", false), ("left", true)] {
        let axes: Vec<AxisLine> = right_axes
            .iter()
            .map(|a| if mirror { a.mirrored() } else { *a })
            .collect();
        let fixed = branch_start(&spine_top, &axes[0], &axes[3].point);
        let start = spine_top * fixed;
        let chain = dh_chain(&start, &axes[1..]);
        let mut parent = Some(spine_top_name.clone());
        for (k, (step, role)) in chain.iter().zip(arm_frames).enumerate() {
            let fixed = (k == 0).then_some(rows_from_rigid(&fixed));
            let (frame_name, dof) = match role {
                Ok(arm_dof) => {
                    let spec = &ARM_DOFS[arm_dof];
                    let dof_name = format!("{side}_{}", spec.name);
                    dofs.push(DofSpec {
                        name: dof_name.clone(),
                        lower: spec.lower,
                        upper: spec.upper,
                        neutral: 0.0,
                        weight_neg: spec.weights.0,
                        weight_pos: spec.weights.1,
                    });
                    (dof_name, Some(dofs.len() - 1))
                }
                Err(jointless) => (format!("{side}_{jointless}"), None),
            };
            frames.push(frame_spec(&frame_name, parent.take(), fixed, step, dof));
            parent = Some(frame_name);
        }
        end_effectors.push(EffectorSpec {
            name: format!("{side}_hand"),
            frame: format!("{side}_palm"),
            point: [0.0, 0.0, 0.0],
        });
    }

    ModelFile {
        format: MODEL_FORMAT.to_string(),
        name: name.to_string(),
        description: description.to_string(),
        dofs,
        frames,
        end_effectors,
    }
}

fn frame_spec(
    name: &str,
    parent: Option<String>,
    fixed: Option<[[f64; 4]; 4]>,
    step: &DhStep,
    dof: Option<usize>,
) -> FrameSpec {
    FrameSpec {
        name: name.to_string(),
        parent,
        fixed: fixed.filter(|rows| *rows != IDENTITY_ROWS).map(round_rows),
        theta: round(step.theta),
        d: round(step.d),
        a: round(step.a),
        alpha: round(step.alpha),
        dof,
    }
}

/// Rounds away floating-point dust (1e-15) so the files read cleanly; 1e-12 m and rad.
fn round(v: f64) -> f64 {
    let r = (v * 1e12).round() / 1e12;
    if r == 0.0 { 0.0 } else { r }
}

fn round_rows(rows: [[f64; 4]; 4]) -> [[f64; 4]; 4] {
    rows.map(|row| row.map(round))
}

/// A built-in model: its name, stature (m) and the description stored in the file.
pub struct BuiltinSpec {
    /// The built-in's short name (`m50`, as in `builtin:m50`).
    pub name: &'static str,
    /// The model file's `name`.
    pub model_name: &'static str,
    /// Stature, metres.
    pub stature: f64,
    /// Who the body stands for, for the description.
    pub who: &'static str,
}

/// The built-in models. Statures: ANSUR II (Gordon et al. 2014, 2012 US Army
/// anthropometric survey) summary statistics, percentile = mean +- 1.645 SD.
pub const BUILTINS: [BuiltinSpec; 3] = [
    BuiltinSpec {
        name: "m50",
        model_name: "santos30_m50",
        stature: 1.756,
        who: "50th-percentile adult male (stature 1.756 m)",
    },
    BuiltinSpec {
        name: "f05",
        model_name: "santos30_f05",
        stature: 1.523,
        who: "5th-percentile adult female (stature 1.523 m)",
    },
    BuiltinSpec {
        name: "m95",
        model_name: "santos30_m95",
        stature: 1.869,
        who: "95th-percentile adult male (stature 1.869 m)",
    },
];

/// The model file of a built-in model, as generated.
pub fn builtin_model_file(spec: &BuiltinSpec) -> ModelFile {
    let description = format!(
        "30-DOF dual-arm upper body (Farrell, Marler & Abdel-Malek, SAE 2005-01-2686): \
         {who}. Stature from ANSUR II (Gordon et al. 2014; percentile = mean +/- 1.645 SD). \
         Segment lengths as fractions of stature from Drillis & Contini (1966) as tabulated \
         in Winter, Biomechanics and Motor Control of Human Movement, 4th ed. (2009), \
         fig. 4.1: upper arm 0.186 H, forearm 0.146 H, wrist to palm centre 0.045 H \
         (0.42 of the 0.108 H hand); glenohumeral joints 0.100 H either side of the \
         mid-line; spine joint heights estimated. Joint limits from common clinical ranges \
         of motion, spread evenly over the four spine joints. Weights: Table 1 of the \
         paper. Frame 0 at the lumbosacral joint, x left, y up, z forward; metres, radians. \
         Neutral posture (q = 0): standing, arms hanging at the sides, palms facing the \
         thighs. Generated by reachpose::anthropometry.",
        who = spec.who
    );
    human_model(
        spec.model_name,
        &description,
        spec.stature,
        &WINTER_PROPORTIONS,
    )
}
