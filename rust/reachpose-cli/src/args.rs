//! The command line (INTERFACES.md section 3) and the parsers of its values.
//!
//! Values are parsed here, so a malformed one is reported by clap with the flag it was
//! given to; what needs the model (effector names) is checked by the commands.

use std::path::PathBuf;

use clap::{Args, Parser, Subcommand, ValueEnum};
use reachpose::SolverKind;

use crate::export::ExportArgs;

/// The model used when `--model` is not given.
pub const DEFAULT_MODEL_SOURCE: &str = "builtin:m50";

#[derive(Debug, Parser)]
#[command(
    name = "reachpose",
    version,
    about = "Optimization-based posture prediction for a dual-arm digital human",
    long_about = "Optimization-based posture prediction for a dual-arm digital human \
                  (Farrell, Marler & Abdel-Malek, SAE 2005-01-2686).\n\n\
                  Coordinates are in the model's frame 0: origin at the lumbosacral joint, \
                  x to the body's left, y up, z forward. Outputs are in metres and radians."
)]
pub struct Cli {
    #[command(subcommand)]
    pub command: Command,
}

#[derive(Debug, Subcommand)]
pub enum Command {
    /// Print the kinematic model: a table, or reachpose-model/1 JSON with --json.
    Model(ModelArgs),
    /// Predict one posture.
    Solve(SolveArgs),
    /// Predict many postures from a CSV file (rx,ry,rz,lx,ly,lz), as JSON Lines.
    SolveBatch(SolveBatchArgs),
    /// Run the source paper's experiments (its three target sets, dual- and single-arm).
    Paper(PaperArgs),
    /// Pose a seated human into a glTF scene: frame 0 at a seat node, hands at target nodes.
    PoseScene(PoseSceneArgs),
}

/// Where the model comes from.
#[derive(Debug, Args)]
pub struct ModelSourceArgs {
    /// `builtin:NAME` (m50, f05, m95) or the path of a reachpose-model/1 file.
    #[arg(long = "model", value_name = "M", default_value = DEFAULT_MODEL_SOURCE)]
    pub source: String,
}

#[derive(Debug, Args)]
pub struct ModelArgs {
    #[command(flatten)]
    pub model: ModelSourceArgs,
    /// Print the model as reachpose-model/1 JSON.
    #[arg(long)]
    pub json: bool,
}

/// How the solver is set up: shared by every command that solves.
#[derive(Debug, Args)]
pub struct SolverArgs {
    /// Which solver answers.
    #[arg(long, value_enum, default_value_t = SolverChoice::default())]
    pub solver: SolverChoice,
    /// Reach tolerance in metres (default 1e-5, 0.01 mm).
    #[arg(
        long,
        value_name = "METRES",
        allow_negative_numbers = true,
        value_parser = parse_tolerance
    )]
    pub tolerance: Option<f64>,
    /// The most start postures a cold fast solve runs, keeping the lowest optimum
    /// (default 8; 10 or more runs all ten); fewer is faster and more often a worse optimum.
    #[arg(
        long,
        value_name = "N",
        allow_negative_numbers = true,
        value_parser = clap::value_parser!(u16).range(1..)
    )]
    pub starts: Option<u16>,
}

#[derive(Debug, Args)]
pub struct SolveArgs {
    #[command(flatten)]
    pub model: ModelSourceArgs,
    /// Right-hand target (shorthand for --target right_hand=X,Y,Z).
    #[arg(long, value_name = "X,Y,Z", allow_hyphen_values = true, value_parser = parse_point)]
    pub right: Option<[f64; 3]>,
    /// Left-hand target (shorthand for --target left_hand=X,Y,Z).
    #[arg(long, value_name = "X,Y,Z", allow_hyphen_values = true, value_parser = parse_point)]
    pub left: Option<[f64; 3]>,
    /// A target for any end-effector of the model; may be repeated.
    #[arg(long = "target", value_name = "NAME=X,Y,Z", value_parser = parse_named_target)]
    pub targets: Vec<NamedTarget>,
    /// Print the solution as reachpose-solution/1 JSON.
    #[arg(long)]
    pub json: bool,
    /// Unit of the input coordinates; outputs are always in metres.
    #[arg(long, value_enum, default_value_t = Unit::M)]
    pub unit: Unit,
    #[command(flatten)]
    pub solver: SolverArgs,
    #[command(flatten)]
    pub export: ExportArgs,
}

#[derive(Debug, Args)]
pub struct SolveBatchArgs {
    #[command(flatten)]
    pub model: ModelSourceArgs,
    /// CSV file with the header rx,ry,rz,lx,ly,lz; a hand's three cells empty = that hand free.
    #[arg(long, value_name = "FILE.csv")]
    pub input: PathBuf,
    /// Where to write the JSON Lines (overwritten); stdout when absent.
    #[arg(long, value_name = "FILE")]
    pub output: Option<PathBuf>,
    /// Worker threads (default: all cores).
    #[arg(
        long,
        value_name = "N",
        allow_negative_numbers = true,
        value_parser = clap::value_parser!(u16).range(1..)
    )]
    pub threads: Option<u16>,
    /// Solve the rows in order as the frames of one motion, each from the previous row's
    /// answer: the postures follow one local optimum without jumping between optima, and
    /// solve several times faster. On one thread (`--threads` above 1 is refused); each
    /// answer then depends on the rows before it.
    #[arg(long)]
    pub follow: bool,
    /// Unit of the input coordinates; outputs are always in metres.
    #[arg(long, value_enum, default_value_t = Unit::M)]
    pub unit: Unit,
    #[command(flatten)]
    pub solver: SolverArgs,
    #[command(flatten)]
    pub export: ExportArgs,
}

#[derive(Debug, Args)]
pub struct PaperArgs {
    #[command(flatten)]
    pub model: ModelSourceArgs,
    #[command(flatten)]
    pub solver: SolverArgs,
    /// Write set{1,2,3}_{dual,single}.{glb,usda} into this directory (created if absent).
    #[arg(long, value_name = "DIR")]
    pub out: Option<PathBuf>,
    /// Replace files in --out that already exist.
    #[arg(long)]
    pub force: bool,
}

#[derive(Debug, Args)]
pub struct PoseSceneArgs {
    #[command(flatten)]
    pub model: ModelSourceArgs,
    /// The glTF binary scene to pose a human into (a vehicle interior).
    #[arg(long, value_name = "IN.glb")]
    pub scene: PathBuf,
    /// Where to write the scene with the posed human added.
    #[arg(long, value_name = "OUT.glb")]
    pub out: PathBuf,
    /// The node whose world transform frame 0 (the lumbosacral joint) takes.
    #[arg(
        long,
        value_name = "NODE",
        default_value = "seat",
        conflicts_with = "seat_transform"
    )]
    pub seat: String,
    /// Frame 0's placement instead of a seat node: X,Y,Z[,QX,QY,QZ,QW] in the scene.
    #[arg(long, value_name = "X,Y,Z[,QX,QY,QZ,QW]", allow_hyphen_values = true, value_parser = parse_placement)]
    pub seat_transform: Option<[f64; 7]>,
    /// The node the right hand reaches for ("" leaves the right hand free) [default:
    /// target_right_hand, if the model has a right_hand]
    #[arg(long, value_name = "NODE")]
    pub right: Option<String>,
    /// The node the left hand reaches for ("" leaves the left hand free) [default:
    /// target_left_hand, if the model has a left_hand]
    #[arg(long, value_name = "NODE")]
    pub left: Option<String>,
    /// Print the solution as reachpose-solution/1 JSON.
    #[arg(long)]
    pub json: bool,
    /// Replace --out if it exists.
    #[arg(long)]
    pub force: bool,
    #[command(flatten)]
    pub solver: SolverArgs,
}

/// Unit of input coordinates.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum Unit {
    /// Metres.
    #[value(name = "m")]
    M,
    /// Centimetres.
    #[value(name = "cm")]
    Cm,
}

impl Unit {
    /// The input value in metres.
    pub fn to_metres(self, point: [f64; 3]) -> [f64; 3] {
        match self {
            Unit::M => point,
            // Division, not multiplication by 0.01, so that centimetres convert exactly
            // as `reachpose::paper::TargetSet::right` does.
            Unit::Cm => point.map(|v| v / 100.0),
        }
    }
}

/// The solvers as command-line values; mirrors `reachpose::SolverKind`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum SolverChoice {
    /// SLSQP: the established general-purpose solver.
    Reference,
    /// The structure-exploiting SQP.
    Fast,
}

impl Default for SolverChoice {
    fn default() -> Self {
        SolverChoice::from(SolverKind::default())
    }
}

impl From<SolverKind> for SolverChoice {
    fn from(kind: SolverKind) -> Self {
        match kind {
            SolverKind::Fast => SolverChoice::Fast,
            // `SolverKind` is non-exhaustive; a solver added to the core is not
            // selectable here until it is named above.
            _ => SolverChoice::Reference,
        }
    }
}

impl From<SolverChoice> for SolverKind {
    fn from(choice: SolverChoice) -> Self {
        match choice {
            SolverChoice::Reference => SolverKind::Reference,
            SolverChoice::Fast => SolverKind::Fast,
        }
    }
}

/// `--target NAME=X,Y,Z`, in the input unit.
#[derive(Debug, Clone, PartialEq)]
pub struct NamedTarget {
    pub effector: String,
    pub point: [f64; 3],
}

const AXES: [&str; 3] = ["x", "y", "z"];

/// Parses `X,Y,Z`: three finite numbers separated by commas.
pub fn parse_point(text: &str) -> Result<[f64; 3], String> {
    let parts: Vec<&str> = text.split(',').map(str::trim).collect();
    if parts.len() != 3 {
        return Err(format!(
            "expected three numbers X,Y,Z separated by commas, found {}",
            parts.len()
        ));
    }
    let mut point = [0.0; 3];
    for ((value, part), axis) in point.iter_mut().zip(&parts).zip(AXES) {
        *value = parse_finite(part).map_err(|reason| format!("{axis} {reason}"))?;
    }
    Ok(point)
}

/// Parses `X,Y,Z` or `X,Y,Z,QX,QY,QZ,QW` (the identity rotation when the quaternion is
/// left out). The quaternion need not be of unit length, only non-zero: `pose-scene`
/// normalises it.
pub fn parse_placement(text: &str) -> Result<[f64; 7], String> {
    let parts: Vec<&str> = text.split(',').map(str::trim).collect();
    if parts.len() != 3 && parts.len() != 7 {
        return Err(format!(
            "expected X,Y,Z or X,Y,Z,QX,QY,QZ,QW, found {} numbers",
            parts.len()
        ));
    }
    let names = ["x", "y", "z", "qx", "qy", "qz", "qw"];
    let mut out = [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0];
    for (i, part) in parts.iter().enumerate() {
        out[i] = parse_finite(part).map_err(|reason| format!("{} {reason}", names[i]))?;
    }
    let Some(rotation) = reachpose_export::unit_quaternion([out[3], out[4], out[5], out[6]]) else {
        return Err("the quaternion QX,QY,QZ,QW is zero (its norm is below 1e-6)".into());
    };
    // Normalised here, where huge components cannot overflow the norm.
    out[3..].copy_from_slice(&[rotation.i, rotation.j, rotation.k, rotation.w]);
    Ok(out)
}

/// Parses one finite number; the error completes a sentence naming the field.
pub fn parse_finite(text: &str) -> Result<f64, String> {
    let (cut, length) = shown(text);
    let value: f64 = text
        .parse()
        .map_err(|_| format!("{cut:?}{length} is not a number"))?;
    if value.is_finite() {
        Ok(value)
    } else {
        Err(format!("is not a finite number ({cut}{length})"))
    }
}

/// `text` for a message: its first 40 characters and, when it is longer, its length
/// (" (N characters)"); a cell of megabytes made a message of megabytes.
fn shown(text: &str) -> (&str, String) {
    const SHOWN: usize = 40;
    match text.char_indices().nth(SHOWN) {
        None => (text, String::new()),
        Some((end, _)) => (
            &text[..end],
            format!("... ({} characters)", text.chars().count()),
        ),
    }
}

/// Parses `NAME=X,Y,Z`. Whether NAME is an end-effector of the model is checked later.
pub fn parse_named_target(text: &str) -> Result<NamedTarget, String> {
    let Some((name, point)) = text.split_once('=') else {
        return Err("expected NAME=X,Y,Z".to_string());
    };
    let name = name.trim();
    if !reachpose::model::is_identifier(name) {
        return Err(format!(
            "end-effector name {name:?} is not an identifier ([A-Za-z_][A-Za-z0-9_]*)"
        ));
    }
    Ok(NamedTarget {
        effector: name.to_string(),
        point: parse_point(point).map_err(|reason| format!("{name}: {reason}"))?,
    })
}

fn parse_tolerance(text: &str) -> Result<f64, String> {
    let value = parse_finite(text.trim())?;
    reachpose::solve::check_tolerance(value).map_err(|e| e.to_string())?;
    Ok(value)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn points_parse_with_signs_and_spaces() {
        assert_eq!(parse_point("-0.4, 0.1 ,0.3"), Ok([-0.4, 0.1, 0.3]));
        assert_eq!(parse_point("1e-1,+2,-3"), Ok([0.1, 2.0, -3.0]));
    }

    #[test]
    fn malformed_points_say_what_is_wrong() {
        assert!(parse_point("1,2").unwrap_err().contains("found 2"));
        assert!(parse_point("1,2,3,4").unwrap_err().contains("found 4"));
        assert!(
            parse_point("1,NaN,3")
                .unwrap_err()
                .starts_with("y is not a finite")
        );
        assert!(
            parse_point("1,2,inf")
                .unwrap_err()
                .starts_with("z is not a finite")
        );
        assert!(
            parse_point("a,2,3")
                .unwrap_err()
                .contains("\"a\" is not a number")
        );
        assert!(parse_point("1,,3").is_err());
    }

    #[test]
    fn named_targets_parse() {
        let target = parse_named_target("right_hand=-1,2,3").unwrap();
        assert_eq!(target.effector, "right_hand");
        assert_eq!(target.point, [-1.0, 2.0, 3.0]);
        assert!(parse_named_target("right_hand").is_err());
        assert!(parse_named_target("9x=1,2,3").is_err());
        assert!(
            parse_named_target("hand=1,2")
                .unwrap_err()
                .contains("hand:")
        );
    }

    #[test]
    fn tolerance_must_be_positive() {
        assert_eq!(parse_tolerance("1e-4"), Ok(1e-4));
        assert!(parse_tolerance("0").is_err());
        assert!(parse_tolerance("-1").is_err());
        assert!(parse_tolerance("nan").is_err());
    }

    #[test]
    fn centimetres_convert_like_the_paper_module() {
        let set = reachpose::paper::TARGET_SETS[0];
        assert_eq!(Unit::Cm.to_metres(set.right_cm), set.right());
    }

    #[test]
    fn command_line_is_consistent() {
        use clap::CommandFactory;
        Cli::command().debug_assert();
    }
}
