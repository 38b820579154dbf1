//! `--gltf`, `--usd`, `paper --out` and `pose-scene`: files written by the engine through
//! `reachpose-export`. No existing file is replaced unless `--force` says so; every file
//! is written through `output_file::Outputs`, so a failure leaves nothing half-written
//! and no file of a run beside another's.

use std::path::{Path, PathBuf};

use clap::{Args, ValueEnum};
use reachpose::body::BodyPosture;
use reachpose::{Model, Problem, Solution, SolverKind};
use reachpose_export::{Format, HumanExport, MarkedTargets};

use crate::error::{CliError, CliResult};
use crate::output_file::{Outputs, check_writable};

#[derive(Debug, Args)]
pub struct ExportArgs {
    /// Also write the posture(s) as glTF 2.0 binary (a batch becomes an animation).
    #[arg(long, value_name = "OUT.glb")]
    pub gltf: Option<PathBuf>,
    /// Also write the posture(s) as USD text with UsdSkel.
    #[arg(long, value_name = "OUT.usda")]
    pub usd: Option<PathBuf>,
    /// Replace output files that already exist.
    #[arg(long)]
    pub force: bool,
    /// How the unposed legs of the exported body stand.
    #[arg(long, value_enum, default_value_t = Legs::Standing)]
    pub legs: Legs,
}

/// The legs of the exported body.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum Legs {
    Standing,
    Seated,
}

impl From<Legs> for BodyPosture {
    fn from(legs: Legs) -> BodyPosture {
        match legs {
            Legs::Standing => BodyPosture::Standing,
            Legs::Seated => BodyPosture::Seated,
        }
    }
}

impl ExportArgs {
    /// Refuses outputs that exist (without `--force`), two outputs on one path (with the
    /// command's `other` output, flag and path) and a model whose names would clash in
    /// the files: checked before any solve.
    pub fn check(&self, model: &Model, other: Option<(&str, &Path)>) -> CliResult<()> {
        if self.gltf.is_some() || self.usd.is_some() {
            check_exportable(model)?;
        }
        let mut outputs: Vec<(&str, &Path)> = other.into_iter().collect();
        for (flag, path, format) in [
            ("--gltf", &self.gltf, Format::Glb),
            ("--usd", &self.usd, Format::UsdText),
        ] {
            if let Some(path) = path {
                check_export_path(flag, path, format, self.force)?;
                outputs.push((flag, path));
            }
        }
        for (k, (flag, path)) in outputs.iter().enumerate() {
            if let Some((earlier, _)) = outputs[..k].iter().find(|(_, p)| same_file(p, path)) {
                return Err(CliError::bad_input(format!(
                    "{flag}: {} is also the {earlier} file",
                    path.display()
                )));
            }
        }
        Ok(())
    }

    /// Adds `export`, as the files `--gltf` and `--usd` name (if any), to `outputs`.
    pub fn add_to(&self, outputs: &mut Outputs, export: &HumanExport) -> CliResult<()> {
        if let Some(path) = &self.gltf {
            let bytes = reachpose_export::glb(export).map_err(export_failed)?;
            outputs.add("--gltf", path, &bytes)?;
        }
        if let Some(path) = &self.usd {
            let text = reachpose_export::usd(export).map_err(export_failed)?;
            outputs.add("--usd", path, text.as_bytes())?;
        }
        Ok(())
    }
}

/// Bad input if `path` names another format than `format` by its extension, or
/// [`check_writable`] refuses it.
pub fn check_export_path(flag: &str, path: &Path, format: Format, force: bool) -> CliResult<()> {
    if let Some(problem) = reachpose_export::extension_problem(path, format) {
        return Err(CliError::bad_input(format!("{flag}: {problem}")));
    }
    check_writable(flag, path, force)
}

/// Bad input if `model`'s names would clash in an export (checked before any solve).
pub fn check_exportable(model: &Model) -> CliResult<()> {
    reachpose_export::check_names(model).map_err(export_failed)
}

/// Whether two paths name one file, existing or not: `t/../t/x` is `t/x`, and so is a
/// path through a link to `t` (`std::path::absolute` resolves neither, and two outputs
/// on one new file were written one over the other).
pub fn same_file(a: &Path, b: &Path) -> bool {
    match (resolved(a), resolved(b)) {
        (Some(a), Some(b)) => a == b,
        _ => std::path::absolute(a).ok() == std::path::absolute(b).ok(),
    }
}

/// `path` canonicalised, or, for a file that does not exist yet, its folder canonicalised
/// with its file name joined on; None when neither exists.
fn resolved(path: &Path) -> Option<PathBuf> {
    if let Ok(existing) = path.canonicalize() {
        return Some(existing);
    }
    let name = path.file_name()?;
    let folder = reachpose_export::replace::folder_of(path);
    Some(folder.canonicalize().ok()?.join(name))
}

/// The targets of each problem, as the exporters mark them.
pub fn marked_targets<'a>(problems: impl IntoIterator<Item = &'a Problem>) -> Vec<MarkedTargets> {
    problems
        .into_iter()
        .map(|p| {
            p.targets
                .iter()
                .map(|t| (t.effector, t.position.into()))
                .collect()
        })
        .collect()
}

/// What the files record about how they were made.
pub fn provenance<'a>(
    model: &Model,
    solver: SolverKind,
    solutions: impl IntoIterator<Item = &'a Solution>,
) -> serde_json::Value {
    let rows: Vec<serde_json::Value> = solutions
        .into_iter()
        .map(|s| {
            let targets: serde_json::Map<String, serde_json::Value> = s
                .effectors
                .iter()
                .map(|e| {
                    let target: [f64; 3] = e.target.into();
                    (
                        model.effectors()[e.effector].name.clone(),
                        serde_json::json!(target),
                    )
                })
                .collect();
            serde_json::json!({"status": s.status.as_str(), "targets": targets})
        })
        .collect();
    serde_json::json!({
        "generator": format!("reachpose {}", env!("CARGO_PKG_VERSION")),
        "model": model.name(),
        "solver": solver.as_str(),
        "units": reachpose_export::PROVENANCE_UNITS,
        "postures": rows,
    })
}

pub fn export_failed(error: reachpose_export::ExportError) -> CliError {
    match error {
        // The model's names and size: the user's input.
        reachpose_export::ExportError::NameClash { .. }
        | reachpose_export::ExportError::SceneNameClash { .. }
        | reachpose_export::ExportError::TooManyJoints { .. } => {
            CliError::bad_input(format!("cannot export: {error}"))
        }
        _ => CliError::internal(format!("cannot export: {error}")),
    }
}
