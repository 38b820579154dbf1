//! `Model.body_mesh`: the engine's simple body mesh as numpy arrays.

use numpy::ndarray::Array2;
use numpy::{PyArray1, PyArray2};
use pyo3::prelude::*;
use pyo3::types::PyDict;
use reachpose::Model;
use reachpose::body::{BodyMesh, BodyPosture, body_mesh};

use crate::convert::posture;
use crate::error::{Result, input_error};

/// Frame index as numpy stores it: -1 for frame 0 (vertices that never move).
fn frame_or_minus_one(frame: Option<usize>) -> i64 {
    frame.map_or(-1, |f| f as i64)
}

fn points_array<'py>(py: Python<'py>, points: &[[f64; 3]]) -> Bound<'py, PyArray2<f64>> {
    let array = Array2::from_shape_fn((points.len(), 3), |(i, axis)| points[i][axis]);
    PyArray2::from_owned_array(py, array)
}

/// The mesh of `model` with legs in `posture_name`; with `q`, also its vertices posed.
pub fn body_mesh_dict<'py>(
    py: Python<'py>,
    model: &Model,
    posture_name: &str,
    q: Option<&Bound<'py, PyAny>>,
) -> Result<Bound<'py, PyDict>> {
    let body_posture = BodyPosture::from_name(posture_name).ok_or_else(|| {
        input_error(format!(
            "posture must be \"standing\" or \"seated\"; got {posture_name:?}"
        ))
    })?;
    let posed_q = q.map(|q| posture(model, q, "q")).transpose()?;
    let mesh: BodyMesh = body_mesh(model, body_posture);

    let triangles = Array2::from_shape_fn((mesh.triangles.len(), 3), |(t, corner)| {
        mesh.triangles[t][corner]
    });
    let vertex_frames: Vec<i64> = mesh
        .vertex_frames
        .iter()
        .map(|f| frame_or_minus_one(*f))
        .collect();
    let parts = pyo3::types::PyList::empty(py);
    for part in &mesh.parts {
        let entry = PyDict::new(py);
        entry.set_item("name", &part.name)?;
        entry.set_item("frame", frame_or_minus_one(part.frame))?;
        entry.set_item("vertex_start", part.vertices.start)?;
        entry.set_item("vertex_stop", part.vertices.end)?;
        parts.append(entry)?;
    }

    let output = PyDict::new(py);
    output.set_item("positions", points_array(py, &mesh.positions))?;
    output.set_item("normals", points_array(py, &mesh.normals))?;
    output.set_item("triangles", PyArray2::from_owned_array(py, triangles))?;
    output.set_item("vertex_frames", PyArray1::from_vec(py, vertex_frames))?;
    output.set_item("parts", parts)?;
    if let Some(q) = posed_q {
        let posed = mesh.posed_positions(model, &q);
        output.set_item("posed_positions", points_array(py, &posed))?;
    }
    Ok(output)
}
