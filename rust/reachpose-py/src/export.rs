//! `reachpose.export_gltf` / `reachpose.export_usd`: postures written by the engine's
//! exporters (`reachpose-export`), the same files the CLI's `--gltf` / `--usd` write.

use std::path::{Path, PathBuf};
use std::sync::{Arc, mpsc};

use pyo3::prelude::*;
use reachpose::Model;
use reachpose::body::BodyPosture;
use reachpose_export::{Format, HumanExport, MarkedTargets};

use crate::batch::wait_looking_at_ctrl_c;
use crate::convert::{effector_index, float_array, mapping_items, posture_rows, units_per_metre};
use crate::error::{Error, Result, input_error};
use crate::model::PyModel;

/// One posture `(n,)` or a sequence `(N, n)` of them, at least one: an export of none
/// is refused.
fn postures(model: &Model, value: &Bound<'_, PyAny>) -> Result<Vec<Vec<f64>>> {
    let postures = posture_rows(model, float_array(value, "q")?)?;
    if postures.is_empty() {
        return Err(input_error("q has no postures"));
    }
    Ok(postures)
}

/// `targets={name: (3,) or (N, 3)}` in a unit of `per_metre` to the metre, as the markers
/// of each posture in metres (NaN rows: none).
fn marked(
    model: &Model,
    targets: Option<&Bound<'_, PyAny>>,
    count: usize,
    per_metre: f64,
) -> Result<Vec<MarkedTargets>> {
    let mut rows: Vec<MarkedTargets> = vec![Vec::new(); count];
    if targets.is_none() {
        return Ok(Vec::new());
    }
    for (name, value) in mapping_items(targets, "targets")? {
        let name: String = name
            .extract()
            .map_err(|_| input_error("targets= keys must be end-effector names (str)"))?;
        let argument = format!("targets[{name:?}]");
        let effector = effector_index(model, &name, &argument)?;
        let array = float_array(&value, &argument)?;
        let metres = |x: f64, y: f64, z: f64| [x / per_metre, y / per_metre, z / per_metre];
        let points: Vec<[f64; 3]> = match array.shape() {
            [3] => vec![metres(array[[0]], array[[1]], array[[2]]); count],
            [n, 3] if *n == count => array
                .rows()
                .into_iter()
                .map(|r| metres(r[0], r[1], r[2]))
                .collect(),
            shape => {
                return Err(input_error(format!(
                    "{argument} must have shape (3,) or ({count}, 3); got {shape:?}"
                )));
            }
        };
        let limit = reachpose::solve::MAX_TARGET_COORDINATE;
        for (row, point) in rows.iter_mut().zip(points) {
            if point.iter().all(|v| v.is_finite()) {
                // As a solve's targets: a marker beyond 1e6 m is no reach (and a glTF's
                // single-precision positions would turn 1e300 into infinity).
                if point.iter().any(|v| v.abs() > limit) {
                    return Err(input_error(format!(
                        "{argument} has a coordinate beyond {limit:e} m"
                    )));
                }
                row.push((effector, point));
            } else if !point.iter().all(|v| v.is_nan()) {
                return Err(input_error(format!("{argument} has a non-finite value")));
            }
        }
    }
    Ok(rows)
}

fn legs(name: &str) -> Result<BodyPosture> {
    BodyPosture::from_name(name).ok_or_else(|| {
        input_error(format!(
            "legs must be \"standing\" or \"seated\"; got {name:?}"
        ))
    })
}

/// Refuses a destination the write would refuse, before the export is built (which takes
/// seconds for many postures): a folder, an existing file without `overwrite`, a folder
/// that does not exist.
fn check_destination(path: &Path, overwrite: bool) -> Result<()> {
    let shown = || path.display().to_string();
    if path.is_dir() {
        // Not "exists; pass overwrite=True", which then failed as "Is a directory".
        return Err(Error::Write {
            path: shown(),
            message: "it is a directory; give the path of a file".into(),
        });
    }
    if path.exists() && !overwrite {
        return Err(Error::Exists(shown()));
    }
    let folder = reachpose_export::replace::folder_of(path);
    if !folder.is_dir() {
        return Err(Error::Write {
            path: shown(),
            message: format!("folder {} does not exist", folder.display()),
        });
    }
    Ok(())
}

fn write(path: &Path, bytes: &[u8], overwrite: bool) -> Result<()> {
    check_destination(path, overwrite)?;
    // Replaced only once complete: a failed write (a full disk) leaves the file that was
    // there, not half of the new one; without overwrite, a file that appeared meanwhile
    // is not replaced.
    reachpose_export::replace::replace_with(path, bytes, overwrite).map_err(|e| {
        if e.kind() == std::io::ErrorKind::AlreadyExists && !overwrite {
            Error::Exists(path.display().to_string())
        } else {
            Error::Write {
                path: path.display().to_string(),
                message: e.to_string(),
            }
        }
    })
}

/// What an export from Python records of where it came from: as the CLI's, but with the
/// targets given as markers (the postures are given, not solved here: no solver, no
/// statuses).
fn provenance(model: &Model, count: usize, marks: &[MarkedTargets]) -> serde_json::Value {
    let postures: Vec<serde_json::Value> = (0..count)
        .map(|k| {
            let targets: serde_json::Map<String, serde_json::Value> = marks
                .get(k)
                .into_iter()
                .flatten()
                .map(|(effector, point)| {
                    (
                        model.effectors()[*effector].name.clone(),
                        serde_json::json!(point),
                    )
                })
                .collect();
            serde_json::json!({ "targets": targets })
        })
        .collect();
    serde_json::json!({
        "generator": format!("reachpose {} (Python)", env!("CARGO_PKG_VERSION")),
        "model": model.name(),
        "units": reachpose_export::PROVENANCE_UNITS,
        "postures": postures,
    })
}

/// The keyword arguments both exports take.
struct ExportArguments<'a, 'py> {
    targets: Option<&'a Bound<'py, PyAny>>,
    unit: &'a str,
    legs: &'a str,
    overwrite: bool,
}

/// Checks the arguments, builds the export and writes it in `format`.
fn export_to(
    model: &PyModel,
    q: &Bound<'_, PyAny>,
    path: &Path,
    format: Format,
    arguments: ExportArguments<'_, '_>,
) -> Result<()> {
    if let Some(problem) = reachpose_export::extension_problem(path, format) {
        return Err(input_error(problem));
    }
    let per_metre = units_per_metre(arguments.unit)?;
    let postures = postures(&model.model, q)?;
    let marks = marked(&model.model, arguments.targets, postures.len(), per_metre)?;
    let body_posture = legs(arguments.legs)?;
    let overwrite = arguments.overwrite;
    check_destination(path, overwrite)?;
    let provenance = provenance(&model.model, postures.len(), &marks);
    let model = Arc::clone(&model.model);
    // Built on a thread of its own with the GIL released (thousands of postures take
    // seconds) while this one looks at Ctrl-C: an interrupt is raised at once and leaves
    // the file as it was (the build, which cannot be stopped, ends unwritten).
    let (built, answers) = mpsc::channel();
    std::thread::Builder::new()
        .name("reachpose-export".into())
        .spawn(move || {
            let export = HumanExport {
                targets: &marks,
                body_posture,
                provenance,
                ..HumanExport::new(&model, &postures)
            };
            let answer = match format {
                Format::Glb => reachpose_export::glb(&export),
                Format::UsdText => reachpose_export::usd(&export).map(String::into_bytes),
            };
            let _ = built.send(answer);
        })
        .map_err(|error| Error::Threads(format!("cannot start the export's thread: {error}")))?;
    let py = q.py();
    py.detach(move || match wait_looking_at_ctrl_c(&answers)? {
        Some(answer) => {
            let bytes = answer.map_err(|e| input_error(e.to_string()))?;
            // An interrupt that came with the last of the build: nothing written.
            Python::attach(|py| py.check_signals())?;
            write(path, &bytes, overwrite)
        }
        None => Err(Error::Write {
            path: path.display().to_string(),
            message: "the export's thread ended without an answer".into(),
        }),
    })
}

/// Writes posture `q` (n,) — or postures (N, n), an animation at 24 per second — as glTF
/// binary at `path`; `targets` ({effector: (3,) or (N, 3)}, in `unit`: "m", "cm" or
/// "mm") are shown as markers.
#[pyfunction]
#[pyo3(signature = (model, q, path, *, targets=None, unit="m", legs="standing", overwrite=false))]
pub fn export_gltf(
    model: &PyModel,
    q: &Bound<'_, PyAny>,
    path: PathBuf,
    targets: Option<&Bound<'_, PyAny>>,
    unit: &str,
    legs: &str,
    overwrite: bool,
) -> Result<()> {
    export_to(
        model,
        q,
        &path,
        Format::Glb,
        ExportArguments {
            targets,
            unit,
            legs,
            overwrite,
        },
    )
}

/// Writes posture `q` (n,) — or postures (N, n), one time sample each at 24 per second —
/// as USD text with UsdSkel at `path`; `targets` as in `export_gltf`.
#[pyfunction]
#[pyo3(signature = (model, q, path, *, targets=None, unit="m", legs="standing", overwrite=false))]
pub fn export_usd(
    model: &PyModel,
    q: &Bound<'_, PyAny>,
    path: PathBuf,
    targets: Option<&Bound<'_, PyAny>>,
    unit: &str,
    legs: &str,
    overwrite: bool,
) -> Result<()> {
    export_to(
        model,
        q,
        &path,
        Format::UsdText,
        ExportArguments {
            targets,
            unit,
            legs,
            overwrite,
        },
    )
}
