//! The model file (`reachpose-model/1`), its validation, and the compiled [`Model`].
//!
//! A model is read once, validated once, and then shared read-only (across threads too).
//! Units: metres and radians. Frame 0 (the global frame) has x to the body's left, y up,
//! z forward, with its origin at the lowest spine joint.

use nalgebra::{IsometryMatrix3, Matrix3, Matrix4, Rotation3, Translation3, Vector3};
use serde::{Deserialize, Serialize};
use thiserror::Error;

/// The format tag every model file carries.
pub const MODEL_FORMAT: &str = "reachpose-model/1";

/// The identity transform as the file writes it.
pub const IDENTITY_ROWS: [[f64; 4]; 4] = [
    [1.0, 0.0, 0.0, 0.0],
    [0.0, 1.0, 0.0, 0.0],
    [0.0, 0.0, 1.0, 0.0],
    [0.0, 0.0, 0.0, 1.0],
];

/// How far from rigid a `fixed` transform may be: the largest entry of its difference
/// from the nearest rigid transform (so a rotation written to six decimals is rigid).
pub const RIGID_TOLERANCE: f64 = 1e-6;

/// The longest length (metres) a model may hold in `d`, `a`, a `fixed` translation or an
/// effector point: as far as the farthest target a solve accepts. Longer ones are no
/// body, and squaring them in forward kinematics and its misses overflowed.
pub const MAX_LENGTH: f64 = crate::solve::MAX_TARGET_COORDINATE;

/// The largest angle (radians) a model may hold in a limit, a neutral value, `theta` or
/// `alpha`: 16 turns, past any joint. Limits of 1e308 made a range overflow to infinity
/// and the solvers' postures NaN.
pub const MAX_ANGLE: f64 = 100.0;

/// The largest weight of eq. 9. Weights are relative (scaling all of them changes no
/// optimum); one of 1e308 overflowed twice itself, and the fast solver's QP never ended.
pub const MAX_WEIGHT: f64 = 1e12;

/// What is wrong with a model file. Every variant names the part of the file at fault.
#[non_exhaustive]
#[derive(Debug, Clone, PartialEq, Error)]
pub enum ModelError {
    /// The text is not JSON of the file's shape (the parser's message: line, column and
    /// what it expected, or the unknown or missing field).
    #[error("model file is not valid reachpose-model/1 JSON: {0}")]
    Parse(String),
    /// The `format` field is not [`MODEL_FORMAT`].
    #[error("model format is {found:?}; expected {MODEL_FORMAT:?}")]
    Format {
        /// The file's `format`.
        found: String,
    },
    /// A name is not an identifier (`[A-Za-z_][A-Za-z0-9_]*`).
    #[error("{what} name {name:?} is not an identifier ([A-Za-z_][A-Za-z0-9_]*)")]
    BadName {
        /// `dof`, `frame` or `end-effector`.
        what: &'static str,
        /// The name.
        name: String,
    },
    /// Two DOFs, frames or end-effectors share a name.
    #[error("duplicate {what} name {name:?}")]
    DuplicateName {
        /// `dof`, `frame` or `end-effector`.
        what: &'static str,
        /// The name.
        name: String,
    },
    /// A number is NaN or infinite.
    #[error("{field} is not a finite number ({value})")]
    NonFinite {
        /// Where it is, e.g. `dof "elbow" field upper`.
        field: String,
        /// The number.
        value: f64,
    },
    /// A length (`d`, `a`, a fixed translation, an effector point) beyond [`MAX_LENGTH`].
    #[error("{field} is {value:e} m, longer than any body ({MAX_LENGTH:e} m)")]
    TooLong {
        /// Where it is, e.g. `frame "forearm" field a`.
        field: String,
        /// The length, metres.
        value: f64,
    },
    /// An angle (a limit, `neutral`, `theta`, `alpha`) beyond [`MAX_ANGLE`].
    #[error(
        "{field} is {value:e} rad, beyond the {MAX_ANGLE} rad (16 turns) a joint angle may have"
    )]
    AngleTooLarge {
        /// Where it is, e.g. `dof "elbow" field upper`.
        field: String,
        /// The angle, radians.
        value: f64,
    },
    /// A weight above [`MAX_WEIGHT`].
    #[error(
        "{field} is {value:e}, above the largest weight {MAX_WEIGHT:e} (weights are relative: scale them all down)"
    )]
    WeightTooLarge {
        /// Where it is, e.g. `dof "elbow" field weight_pos`.
        field: String,
        /// The weight.
        value: f64,
    },
    /// A DOF's `lower` is above its `upper`.
    #[error("dof {dof:?}: lower limit {lower} is above upper limit {upper}")]
    LimitsReversed {
        /// The DOF's name.
        dof: String,
        /// Its lower limit, radians.
        lower: f64,
        /// Its upper limit, radians.
        upper: f64,
    },
    /// A DOF's `neutral` lies outside `[lower, upper]`.
    #[error("dof {dof:?}: neutral {neutral} is outside its limits [{lower}, {upper}]")]
    NeutralOutsideLimits {
        /// The DOF's name.
        dof: String,
        /// Its neutral value, radians.
        neutral: f64,
        /// Its lower limit, radians.
        lower: f64,
        /// Its upper limit, radians.
        upper: f64,
    },
    /// A weight of eq. 9 is negative.
    #[error("dof {dof:?}: {field} is negative ({value}); weights must be >= 0")]
    NegativeWeight {
        /// The DOF's name.
        dof: String,
        /// `weight_neg` or `weight_pos`.
        field: &'static str,
        /// The weight.
        value: f64,
    },
    /// A frame's `parent` names no frame.
    #[error("frame {frame:?}: parent {parent:?} is not a frame of the model")]
    UnknownParent {
        /// The frame's name.
        frame: String,
        /// The parent it names.
        parent: String,
    },
    /// A frame's parent comes after it in `frames`.
    #[error(
        "frame {frame:?}: parent {parent:?} is listed after it (frames must be in topological order)"
    )]
    ParentAfterChild {
        /// The frame's name.
        frame: String,
        /// Its parent's name.
        parent: String,
    },
    /// A frame names itself as its parent.
    #[error("frame {frame:?} is its own parent")]
    OwnParent {
        /// The frame's name.
        frame: String,
    },
    /// A frame's `dof` is not an index into `dofs`.
    #[error("frame {frame:?}: dof index {dof} is out of range (the model has {dof_count} dofs)")]
    DofOutOfRange {
        /// The frame's name.
        frame: String,
        /// The index it gives.
        dof: usize,
        /// How many DOFs the file has.
        dof_count: usize,
    },
    /// Two frames name the same DOF.
    #[error("dof {dof:?} is driven by two frames, {first:?} and {second:?}")]
    DofDrivenTwice {
        /// The DOF's name.
        dof: String,
        /// The first frame naming it.
        first: String,
        /// The second.
        second: String,
    },
    /// No frame names this DOF.
    #[error("dof {dof:?} is driven by no frame")]
    DofUnused {
        /// The DOF's name.
        dof: String,
    },
    /// A `fixed` transform is not a rotation and a translation (within
    /// [`RIGID_TOLERANCE`]).
    #[error("frame {frame:?}: fixed transform is not rigid: {reason}")]
    FixedNotRigid {
        /// The frame's name.
        frame: String,
        /// What is wrong with the matrix.
        reason: String,
    },
    /// An end-effector's `frame` names no frame.
    #[error("end-effector {effector:?}: frame {frame:?} is not a frame of the model")]
    UnknownEffectorFrame {
        /// The end-effector's name.
        effector: String,
        /// The frame it names.
        frame: String,
    },
    /// The file has no DOFs, frames or end-effectors.
    #[error("the model has no {what}")]
    Empty {
        /// `dofs`, `frames` or `end_effectors`.
        what: &'static str,
    },
    /// [`Model::builtin`] was given a name it does not know.
    #[error("unknown built-in model {name:?}; built-in models are {known}")]
    UnknownBuiltin {
        /// The name asked for.
        name: String,
        /// The built-in names, comma-separated.
        known: String,
    },
}

// ---------------------------------------------------------------------------------------
// The file schema
// ---------------------------------------------------------------------------------------

/// A `reachpose-model/1` file as written on disk. [`Model::compile`] validates it.
///
/// It is also how a model is built in code:
///
/// ```
/// use reachpose::model::{DofSpec, EffectorSpec, FrameSpec, MODEL_FORMAT, ModelFile};
/// use reachpose::{Model, Problem, SolveOptions, Status, solve};
///
/// let joint = |name: &str| DofSpec {
///     name: name.into(), lower: -2.0, upper: 2.0, neutral: 0.0,
///     weight_neg: 1.0, weight_pos: 1.0,
/// };
/// let link = |name: &str, parent: Option<&str>, dof: usize| FrameSpec {
///     name: name.into(), parent: parent.map(Into::into), fixed: None,
///     theta: 0.0, d: 0.0, a: 0.3, alpha: 0.0, dof: Some(dof),
/// };
/// let file = ModelFile {
///     format: MODEL_FORMAT.into(),
///     name: "planar_arm".into(),
///     description: "two 30 cm links turning about z".into(),
///     dofs: vec![joint("shoulder"), joint("elbow")],
///     frames: vec![link("upper_arm", None, 0), link("forearm", Some("upper_arm"), 1)],
///     end_effectors: vec![EffectorSpec {
///         name: "hand".into(), frame: "forearm".into(), point: [0.0; 3],
///     }],
/// };
/// let model = Model::compile(&file)?;
/// let hand = model.effector_index("hand").unwrap();
/// let problem = Problem::new().with_target(hand, [0.3, 0.3, 0.0]);
/// let solution = solve(&model, &problem, &SolveOptions::default())?;
/// assert_eq!(solution.status, Status::Converged);
/// # Ok::<(), Box<dyn std::error::Error>>(())
/// ```
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ModelFile {
    /// Always [`MODEL_FORMAT`].
    pub format: String,
    /// The model's name (free text).
    pub name: String,
    /// Free text: sources of the anthropometry, percentile, ... (optional in the file).
    #[serde(default)]
    pub description: String,
    /// The generalized coordinates, in DOF order (index 0 is the paper's q1).
    pub dofs: Vec<DofSpec>,
    /// The frames, each after its parent.
    pub frames: Vec<FrameSpec>,
    /// The points that can be given targets.
    pub end_effectors: Vec<EffectorSpec>,
}

/// One generalized coordinate: limits, neutral value and the sign-dependent weight of eq. 9.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DofSpec {
    /// An identifier, unique among the DOFs.
    pub name: String,
    /// Radians.
    pub lower: f64,
    /// Radians.
    pub upper: f64,
    /// Radians; the comfortable neutral posture.
    pub neutral: f64,
    /// Weight where q - neutral < 0.
    pub weight_neg: f64,
    /// Weight where q - neutral > 0.
    pub weight_pos: f64,
}

/// One frame: `T_world = T_world(parent) * fixed * DH(theta + q[dof], d, a, alpha)`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FrameSpec {
    /// An identifier, unique among the frames.
    pub name: String,
    /// `None`: the global frame 0.
    #[serde(default)]
    pub parent: Option<String>,
    /// Row-major rigid 4x4; identity when absent.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub fixed: Option<[[f64; 4]; 4]>,
    /// Radians.
    pub theta: f64,
    /// Metres, along z of the previous frame.
    pub d: f64,
    /// Metres, along x of this frame.
    pub a: f64,
    /// Radians, about x of this frame.
    pub alpha: f64,
    /// Index of the DOF that adds to `theta`; `None` for a frame with no joint.
    #[serde(default)]
    pub dof: Option<usize>,
}

/// A point fixed in a frame whose world position can be given a target.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EffectorSpec {
    /// An identifier, unique among the end-effectors.
    pub name: String,
    /// The name of the frame the point is fixed in.
    pub frame: String,
    /// Metres, in the frame's coordinates.
    pub point: [f64; 3],
}

// ---------------------------------------------------------------------------------------
// The compiled model
// ---------------------------------------------------------------------------------------

/// A generalized coordinate of a compiled model.
#[derive(Debug, Clone, PartialEq)]
pub struct Dof {
    /// Its name (an identifier).
    pub name: String,
    /// Lower limit, radians.
    pub lower: f64,
    /// Upper limit, radians.
    pub upper: f64,
    /// Neutral value, radians (within the limits).
    pub neutral: f64,
    /// Weight of eq. 9 where q - neutral < 0.
    pub weight_neg: f64,
    /// Weight of eq. 9 where q - neutral > 0.
    pub weight_pos: f64,
    /// The frame whose joint this DOF is.
    pub frame: usize,
}

impl Dof {
    /// Whether its limits meet (to within [`crate::solve::AT_LIMIT`], so that it would be
    /// on both at once): a fixed joint, held where the start puts it by every solve.
    pub fn is_fixed(&self) -> bool {
        self.upper - self.lower <= crate::solve::AT_LIMIT
    }
}

/// The four Denavit-Hartenberg parameters of a frame (paper eq. 2).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Dh {
    /// Radians, about z of the previous frame (the joint value adds to it).
    pub theta: f64,
    /// Metres, along z of the previous frame.
    pub d: f64,
    /// Metres, along x of this frame.
    pub a: f64,
    /// Radians, about x of this frame.
    pub alpha: f64,
}

impl Dh {
    /// The DH matrix `Rz(theta) Tz(d) Tx(a) Rx(alpha)` with the joint value added to theta.
    pub fn transform(&self, joint: f64) -> IsometryMatrix3<f64> {
        rotation_z(self.theta + joint) * self.tail()
    }

    /// The part of the DH matrix that does not depend on the joint: `Tz(d) Tx(a) Rx(alpha)`.
    pub fn tail(&self) -> IsometryMatrix3<f64> {
        IsometryMatrix3::from_parts(
            Translation3::new(self.a, 0.0, self.d),
            Rotation3::from_axis_angle(&Vector3::x_axis(), self.alpha),
        )
    }
}

/// A frame of a compiled model.
#[derive(Debug, Clone, PartialEq)]
pub struct Frame {
    /// Its name (an identifier).
    pub name: String,
    /// `None`: the global frame 0. Always a lower index than this frame.
    pub parent: Option<usize>,
    /// The fixed transform from the parent frame to this frame's joint (identity if absent).
    pub fixed: IsometryMatrix3<f64>,
    /// Its Denavit-Hartenberg parameters.
    pub dh: Dh,
    /// The index of the DOF that turns this frame's joint; `None` for a jointless frame.
    pub dof: Option<usize>,
    /// The DH transform's constant part, precomputed for forward kinematics.
    pub(crate) dh_tail: IsometryMatrix3<f64>,
    /// Whether `fixed` was given in the file (so that writing the file back omits it).
    fixed_given: bool,
    /// Whether `fixed` is exactly the identity (forward kinematics then skips it).
    pub(crate) fixed_is_identity: bool,
}

/// An end-effector of a compiled model.
#[derive(Debug, Clone, PartialEq)]
pub struct Effector {
    /// Its name (an identifier).
    pub name: String,
    /// The index of the frame the point is fixed in.
    pub frame: usize,
    /// The point, metres, in that frame's coordinates.
    pub point: Vector3<f64>,
    /// The DOFs that move this effector (those of the frame and its ancestors), in
    /// increasing order: the effector's Jacobian is zero elsewhere.
    pub support: Vec<usize>,
    /// The same DOFs from the root to the effector (each an ancestor of the next).
    pub(crate) chain: Vec<usize>,
}

/// A validated kinematic model: immutable, cheap to share across threads.
#[derive(Debug, Clone, PartialEq)]
pub struct Model {
    name: String,
    description: String,
    dofs: Vec<Dof>,
    frames: Vec<Frame>,
    effectors: Vec<Effector>,
    /// Per DOF, the limit at which it straightens effectors' chains and which (see
    /// `kinematics::straightening_limits`): derived from the rest, once.
    straightening: Vec<Option<crate::kinematics::Straightening>>,
    /// See [`Model::weight_unit`].
    weight_unit: f64,
}

/// The built-in models, by name, embedded in the binary.
const BUILTIN: &[(&str, &str)] = &[
    ("m50", include_str!("../models/m50.json")),
    ("f05", include_str!("../models/f05.json")),
    ("m95", include_str!("../models/m95.json")),
];

/// The name of the default built-in model.
pub const DEFAULT_MODEL: &str = "m50";

impl Model {
    /// The default built-in model (`m50`, a 50th-percentile adult male).
    pub fn default_model() -> Model {
        Model::builtin(DEFAULT_MODEL).expect("the default built-in model is valid")
    }

    /// A built-in model by name (`m50`, `f05`, `m95`).
    pub fn builtin(name: &str) -> Result<Model, ModelError> {
        let text = BUILTIN
            .iter()
            .find(|(builtin, _)| *builtin == name)
            .map(|(_, text)| *text)
            .ok_or_else(|| ModelError::UnknownBuiltin {
                name: name.to_string(),
                known: Model::builtin_names().join(", "),
            })?;
        Model::from_json(text)
    }

    /// The median positive weight of the DOFs that move (1 when none has one; 1 for the
    /// built-in models): the unit the solvers measure the objective and its gradient in
    /// where they are small, so that a model with every weight multiplied by k has the same
    /// answers. (A floor of 1 in the KKT check's reference made it absolute for light
    /// weights: at weights times 1e-6 it accepted any posture that reaches.)
    pub fn weight_unit(&self) -> f64 {
        self.weight_unit
    }

    /// The names of the built-in models; the first is the default.
    pub fn builtin_names() -> Vec<&'static str> {
        BUILTIN.iter().map(|(name, _)| *name).collect()
    }

    /// Parses and validates a `reachpose-model/1` document.
    /// (A leading byte-order mark, which some editors write, is skipped.)
    pub fn from_json(text: &str) -> Result<Model, ModelError> {
        let text = text.strip_prefix('\u{feff}').unwrap_or(text);
        // Through serde_path_to_error, so that an error names the field (`frames[3]:
        // missing field `theta``), not only a line and column of a one-line file.
        let mut reader = serde_json::Deserializer::from_str(text);
        let parsed = serde_path_to_error::deserialize::<_, ModelFile>(&mut reader)
            .map_err(|e| (e.path().to_string(), e.into_inner()))
            .and_then(|file| match reader.end() {
                Ok(()) => Ok(file),
                Err(e) => Err((".".to_string(), e)),
            });
        let file = parsed.map_err(|(path, e)| {
            let message = if path == "." {
                e.to_string()
            } else {
                format!("{path}: {e}")
            };
            // JSON has no NaN or infinity: say so where the parser stopped at one.
            let at = text
                .lines()
                .nth(e.line().saturating_sub(1))
                .and_then(|line| line.get(e.column().saturating_sub(1)..));
            let non_finite = ["NaN", "Infinity", "-Infinity", "inf", "nan"];
            match at {
                Some(rest) if non_finite.iter().any(|t| rest.starts_with(t)) => ModelError::Parse(
                    format!("{message}: a number must be finite (JSON has no NaN or Infinity)"),
                ),
                _ => ModelError::Parse(message),
            }
        })?;
        Model::compile(&file)
    }

    /// Validates a model file and compiles it.
    pub fn compile(file: &ModelFile) -> Result<Model, ModelError> {
        if file.format != MODEL_FORMAT {
            return Err(ModelError::Format {
                found: file.format.clone(),
            });
        }
        if file.dofs.is_empty() {
            return Err(ModelError::Empty { what: "dofs" });
        }
        if file.frames.is_empty() {
            return Err(ModelError::Empty { what: "frames" });
        }
        if file.end_effectors.is_empty() {
            return Err(ModelError::Empty {
                what: "end_effectors",
            });
        }

        // Names to indices in hash maps: a model of 50,000 frames took 9 s to check
        // with a search per name.
        let mut dofs = compile_dofs(&file.dofs)?;
        let (frames, frame_indices) = compile_frames(&file.frames, &mut dofs)?;
        let effectors = compile_effectors(&file.end_effectors, &frames, &frame_indices)?;

        let mut model = Model {
            name: file.name.clone(),
            description: file.description.clone(),
            dofs,
            frames,
            effectors,
            straightening: Vec::new(),
            weight_unit: 1.0,
        };
        model.straightening = crate::kinematics::straightening_limits(&model);
        model.weight_unit = median_weight(&model.dofs);
        Ok(model)
    }

    /// The model as a `reachpose-model/1` file.
    pub fn to_file(&self) -> ModelFile {
        ModelFile {
            format: MODEL_FORMAT.to_string(),
            name: self.name.clone(),
            description: self.description.clone(),
            dofs: self
                .dofs
                .iter()
                .map(|d| DofSpec {
                    name: d.name.clone(),
                    lower: d.lower,
                    upper: d.upper,
                    neutral: d.neutral,
                    weight_neg: d.weight_neg,
                    weight_pos: d.weight_pos,
                })
                .collect(),
            frames: self
                .frames
                .iter()
                .map(|f| FrameSpec {
                    name: f.name.clone(),
                    parent: f.parent.map(|p| self.frames[p].name.clone()),
                    fixed: f.fixed_given.then(|| rows_from_rigid(&f.fixed)),
                    theta: f.dh.theta,
                    d: f.dh.d,
                    a: f.dh.a,
                    alpha: f.dh.alpha,
                    dof: f.dof,
                })
                .collect(),
            end_effectors: self
                .effectors
                .iter()
                .map(|e| EffectorSpec {
                    name: e.name.clone(),
                    frame: self.frames[e.frame].name.clone(),
                    point: e.point.into(),
                })
                .collect(),
        }
    }

    /// The model as pretty-printed `reachpose-model/1` JSON.
    pub fn to_json(&self) -> String {
        serde_json::to_string_pretty(&self.to_file()).expect("a model file always serializes")
    }

    /// The model's name (the file's `name`).
    pub fn name(&self) -> &str {
        &self.name
    }
    /// The file's free-text `description`.
    pub fn description(&self) -> &str {
        &self.description
    }
    /// The DOFs, in DOF order (the order of a posture's values).
    pub fn dofs(&self) -> &[Dof] {
        &self.dofs
    }
    /// The frames, each after its parent.
    pub fn frames(&self) -> &[Frame] {
        &self.frames
    }
    /// The end-effectors; [`Problem::with_target`](crate::Problem::with_target) takes an
    /// index into this slice.
    pub fn effectors(&self) -> &[Effector] {
        &self.effectors
    }
    /// How many DOFs (the length of a posture).
    pub fn dof_count(&self) -> usize {
        self.dofs.len()
    }
    /// How many frames.
    pub fn frame_count(&self) -> usize {
        self.frames.len()
    }
    /// How many end-effectors.
    pub fn effector_count(&self) -> usize {
        self.effectors.len()
    }

    /// Index of the DOF with this name.
    pub fn dof_index(&self, name: &str) -> Option<usize> {
        self.dofs.iter().position(|d| d.name == name)
    }
    /// Index of the frame with this name.
    pub fn frame_index(&self, name: &str) -> Option<usize> {
        self.frames.iter().position(|f| f.name == name)
    }
    /// Index of the end-effector with this name.
    pub fn effector_index(&self, name: &str) -> Option<usize> {
        self.effectors.iter().position(|e| e.name == name)
    }

    /// The limit at which DOF `dof` straightens the chain of an effector it moves (an
    /// elbow at full extension), if it has one (None for an index out of range too).
    pub fn straightening_limit(&self, dof: usize) -> Option<f64> {
        self.straightening(dof).map(|s| s.limit)
    }

    /// [`Self::straightening_limit`] with the effectors whose chains it straightens.
    pub(crate) fn straightening(&self, dof: usize) -> Option<crate::kinematics::Straightening> {
        self.straightening.get(dof).copied().flatten()
    }

    /// The neutral posture.
    pub fn neutral(&self) -> Vec<f64> {
        self.dofs.iter().map(|d| d.neutral).collect()
    }
    /// Whether every coordinate of `q` lies within its limits (and `q` has the right length).
    pub fn within_limits(&self, q: &[f64]) -> bool {
        q.len() == self.dofs.len()
            && q.iter()
                .zip(&self.dofs)
                .all(|(v, d)| *v >= d.lower && *v <= d.upper)
    }
}

/// The DOFs of a model file, checked one by one (their `frame` is set by
/// [`compile_frames`]).
fn compile_dofs(specs: &[DofSpec]) -> Result<Vec<Dof>, ModelError> {
    let mut dof_names = std::collections::HashSet::with_capacity(specs.len());
    let mut dofs = Vec::with_capacity(specs.len());
    for spec in specs {
        check_identifier("dof", &spec.name)?;
        if !dof_names.insert(spec.name.as_str()) {
            return Err(duplicate("dof", &spec.name));
        }
        for (field, value) in [
            ("lower", spec.lower),
            ("upper", spec.upper),
            ("neutral", spec.neutral),
            ("weight_neg", spec.weight_neg),
            ("weight_pos", spec.weight_pos),
        ] {
            check_finite(|| format!("dof {:?} field {field}", spec.name), value)?;
        }
        for (field, value) in [
            ("lower", spec.lower),
            ("upper", spec.upper),
            ("neutral", spec.neutral),
        ] {
            check_angle(|| format!("dof {:?} field {field}", spec.name), value)?;
        }
        for (field, value) in [
            ("weight_neg", spec.weight_neg),
            ("weight_pos", spec.weight_pos),
        ] {
            if value > MAX_WEIGHT {
                return Err(ModelError::WeightTooLarge {
                    field: format!("dof {:?} field {field}", spec.name),
                    value,
                });
            }
        }
        if spec.lower > spec.upper {
            return Err(ModelError::LimitsReversed {
                dof: spec.name.clone(),
                lower: spec.lower,
                upper: spec.upper,
            });
        }
        if spec.neutral < spec.lower || spec.neutral > spec.upper {
            return Err(ModelError::NeutralOutsideLimits {
                dof: spec.name.clone(),
                neutral: spec.neutral,
                lower: spec.lower,
                upper: spec.upper,
            });
        }
        for (field, value) in [
            ("weight_neg", spec.weight_neg),
            ("weight_pos", spec.weight_pos),
        ] {
            if value < 0.0 {
                return Err(ModelError::NegativeWeight {
                    dof: spec.name.clone(),
                    field,
                    value,
                });
            }
        }
        dofs.push(Dof {
            name: spec.name.clone(),
            lower: spec.lower,
            upper: spec.upper,
            neutral: spec.neutral,
            weight_neg: spec.weight_neg,
            weight_pos: spec.weight_pos,
            frame: usize::MAX,
        });
    }
    Ok(dofs)
}

/// The frames of a model file, each after its parent, and the index of each name; sets
/// the frame of each DOF, every one of which a frame must drive.
fn compile_frames<'f>(
    specs: &'f [FrameSpec],
    dofs: &mut [Dof],
) -> Result<(Vec<Frame>, std::collections::HashMap<&'f str, usize>), ModelError> {
    let dof_count = dofs.len();
    let mut frame_indices = std::collections::HashMap::with_capacity(specs.len());
    let mut frames: Vec<Frame> = Vec::with_capacity(specs.len());
    for (i, spec) in specs.iter().enumerate() {
        check_identifier("frame", &spec.name)?;
        if frame_indices.insert(spec.name.as_str(), i).is_some() {
            return Err(duplicate("frame", &spec.name));
        }
        let parent = match &spec.parent {
            None => None,
            Some(parent) => match frame_indices.get(parent.as_str()) {
                Some(&p) if p < i => Some(p),
                _ if parent == &spec.name => {
                    return Err(ModelError::OwnParent {
                        frame: spec.name.clone(),
                    });
                }
                _ if specs[i..].iter().any(|f| &f.name == parent) => {
                    return Err(ModelError::ParentAfterChild {
                        frame: spec.name.clone(),
                        parent: parent.clone(),
                    });
                }
                _ => {
                    return Err(ModelError::UnknownParent {
                        frame: spec.name.clone(),
                        parent: parent.clone(),
                    });
                }
            },
        };
        for (field, value) in [
            ("theta", spec.theta),
            ("d", spec.d),
            ("a", spec.a),
            ("alpha", spec.alpha),
        ] {
            check_finite(|| format!("frame {:?} field {field}", spec.name), value)?;
        }
        for (field, value) in [("d", spec.d), ("a", spec.a)] {
            check_length(|| format!("frame {:?} field {field}", spec.name), value)?;
        }
        for (field, value) in [("theta", spec.theta), ("alpha", spec.alpha)] {
            check_angle(|| format!("frame {:?} field {field}", spec.name), value)?;
        }
        let fixed = match &spec.fixed {
            None => IsometryMatrix3::identity(),
            Some(rows) => rigid_from_rows(&spec.name, rows)?,
        };
        if let Some(dof) = spec.dof {
            let Some(driven) = dofs.get_mut(dof) else {
                return Err(ModelError::DofOutOfRange {
                    frame: spec.name.clone(),
                    dof,
                    dof_count,
                });
            };
            if driven.frame != usize::MAX {
                return Err(ModelError::DofDrivenTwice {
                    dof: driven.name.clone(),
                    first: specs[driven.frame].name.clone(),
                    second: spec.name.clone(),
                });
            }
            driven.frame = i;
        }
        let dh = Dh {
            theta: spec.theta,
            d: spec.d,
            a: spec.a,
            alpha: spec.alpha,
        };
        frames.push(Frame {
            name: spec.name.clone(),
            parent,
            fixed,
            dh,
            dof: spec.dof,
            dh_tail: dh.tail(),
            fixed_given: spec.fixed.is_some(),
            fixed_is_identity: fixed == IsometryMatrix3::identity(),
        });
    }
    if let Some(unused) = dofs.iter().find(|d| d.frame == usize::MAX) {
        return Err(ModelError::DofUnused {
            dof: unused.name.clone(),
        });
    }
    Ok((frames, frame_indices))
}

/// The end-effectors of a model file, each with the DOFs that move it.
fn compile_effectors(
    specs: &[EffectorSpec],
    frames: &[Frame],
    frame_indices: &std::collections::HashMap<&str, usize>,
) -> Result<Vec<Effector>, ModelError> {
    let mut effectors: Vec<Effector> = Vec::with_capacity(specs.len());
    let mut effector_names = std::collections::HashSet::with_capacity(specs.len());
    for spec in specs {
        check_identifier("end-effector", &spec.name)?;
        if !effector_names.insert(spec.name.as_str()) {
            return Err(duplicate("end-effector", &spec.name));
        }
        for (axis, value) in ["x", "y", "z"].iter().zip(spec.point) {
            let field = || format!("end-effector {:?} point {axis}", spec.name);
            check_finite(field, value)?;
            check_length(field, value)?;
        }
        let frame = frame_indices
            .get(spec.frame.as_str())
            .copied()
            .ok_or_else(|| ModelError::UnknownEffectorFrame {
                effector: spec.name.clone(),
                frame: spec.frame.clone(),
            })?;
        let mut support = Vec::new();
        let mut cursor = Some(frame);
        while let Some(f) = cursor {
            if let Some(dof) = frames[f].dof {
                support.push(dof);
            }
            cursor = frames[f].parent;
        }
        let chain: Vec<usize> = support.iter().rev().copied().collect();
        support.sort_unstable();
        effectors.push(Effector {
            name: spec.name.clone(),
            frame,
            point: Vector3::from(spec.point),
            support,
            chain,
        });
    }
    Ok(effectors)
}

/// The median positive weight of the DOFs that move, 1 when none has one (see
/// [`Model::weight_unit`]). The median, not the lightest: one light DOF (a wrist at
/// 1e-4) rescaled every other variable of the reference solver a hundredfold, and it
/// stopped short on 15 of 200 random rows (found reviewing the change).
fn median_weight(dofs: &[Dof]) -> f64 {
    let mut weights: Vec<f64> = dofs
        .iter()
        .filter(|d| !d.is_fixed())
        .flat_map(|d| [d.weight_neg, d.weight_pos])
        .filter(|&w| w > 0.0)
        .collect();
    if weights.is_empty() {
        return 1.0;
    }
    weights.sort_by(f64::total_cmp);
    weights[(weights.len() - 1) / 2]
}

/// Rotation about z by `angle` as a rigid transform.
pub(crate) fn rotation_z(angle: f64) -> IsometryMatrix3<f64> {
    let (s, c) = angle.sin_cos();
    IsometryMatrix3::from_parts(
        Translation3::identity(),
        Rotation3::from_matrix_unchecked(Matrix3::new(c, -s, 0.0, s, c, 0.0, 0.0, 0.0, 1.0)),
    )
}

/// Converts a rigid transform to row-major rows, as the file stores `fixed`.
pub fn rows_from_rigid(t: &IsometryMatrix3<f64>) -> [[f64; 4]; 4] {
    let m: Matrix4<f64> = t.to_homogeneous();
    std::array::from_fn(|r| std::array::from_fn(|c| m[(r, c)]))
}

fn rigid_from_rows(frame: &str, rows: &[[f64; 4]; 4]) -> Result<IsometryMatrix3<f64>, ModelError> {
    for (r, row) in rows.iter().enumerate() {
        for (c, value) in row.iter().enumerate() {
            let field = || format!("frame {frame:?} field fixed[{r}][{c}]");
            check_finite(field, *value)?;
            if c == 3 {
                check_length(field, *value)?;
            }
        }
    }
    let not_rigid = |reason: String| ModelError::FixedNotRigid {
        frame: frame.to_string(),
        reason,
    };
    let last_row_off = rows[3]
        .iter()
        .zip([0.0, 0.0, 0.0, 1.0])
        .fold(0.0f64, |worst, (v, e)| worst.max((v - e).abs()));
    if last_row_off > RIGID_TOLERANCE {
        return Err(not_rigid(format!(
            "last row is {:?}, expected [0, 0, 0, 1]",
            rows[3]
        )));
    }
    let rotation = Matrix3::from_fn(|r, c| rows[r][c]);
    // Entry by entry from the nearest rotation (U V^T of the SVD): |R^T R - I| is about
    // twice that, and refused rotations written to six decimals.
    let svd = rotation.svd(true, true);
    let nearest = match (svd.u, svd.v_t) {
        (Some(u), Some(v_t)) => u * v_t,
        _ => return Err(not_rigid("rotation block has no SVD".into())),
    };
    let off_rigid = (rotation - nearest).amax();
    // (NaN entries were refused above, so the comparison is total.)
    if off_rigid > RIGID_TOLERANCE {
        return Err(not_rigid(format!(
            "rotation block is not orthonormal: {off_rigid:.3e} from the nearest rotation \
             (at most {RIGID_TOLERANCE:e})"
        )));
    }
    if rotation.determinant() < 0.0 {
        return Err(not_rigid(
            "rotation block is a reflection (determinant -1)".into(),
        ));
    }
    Ok(IsometryMatrix3::from_parts(
        Translation3::new(rows[0][3], rows[1][3], rows[2][3]),
        Rotation3::from_matrix_unchecked(rotation),
    ))
}

fn check_finite(field: impl FnOnce() -> String, value: f64) -> Result<(), ModelError> {
    if value.is_finite() {
        Ok(())
    } else {
        Err(ModelError::NonFinite {
            field: field(),
            value,
        })
    }
}

fn check_length(field: impl FnOnce() -> String, value: f64) -> Result<(), ModelError> {
    if value.abs() <= MAX_LENGTH {
        Ok(())
    } else {
        Err(ModelError::TooLong {
            field: field(),
            value,
        })
    }
}

fn check_angle(field: impl FnOnce() -> String, value: f64) -> Result<(), ModelError> {
    if value.abs() <= MAX_ANGLE {
        Ok(())
    } else {
        Err(ModelError::AngleTooLarge {
            field: field(),
            value,
        })
    }
}

fn duplicate(what: &'static str, name: &str) -> ModelError {
    ModelError::DuplicateName {
        what,
        name: name.to_string(),
    }
}

/// Whether `name` matches `[A-Za-z_][A-Za-z0-9_]*`.
pub fn is_identifier(name: &str) -> bool {
    let mut chars = name.chars();
    matches!(chars.next(), Some(c) if c.is_ascii_alphabetic() || c == '_')
        && chars.all(|c| c.is_ascii_alphanumeric() || c == '_')
}

fn check_identifier(what: &'static str, name: &str) -> Result<(), ModelError> {
    if is_identifier(name) {
        Ok(())
    } else {
        Err(ModelError::BadName {
            what,
            name: name.to_string(),
        })
    }
}
