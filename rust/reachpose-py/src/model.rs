//! `reachpose.Model`: a compiled model, its kinematics and single solves.

use std::path::PathBuf;
use std::sync::Arc;

use numpy::ndarray::{Array2, Array4};
use numpy::{PyArray1, PyArray2, PyArrayDyn};
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyMapping};
use reachpose::{Model, ModelError, Problem, Solver, kinematics};

use crate::batch::InterruptLook;
use crate::body::body_mesh_dict;
use crate::convert::{
    count, effector_index, float_array, point, posture_rows, real, solve_options, units_per_metre,
    vector,
};
use crate::error::{Error, Result, input_error};
use crate::solution::PySolution;

/// The effectors the `right=` and `left=` shorthands name.
pub const RIGHT_HAND: &str = "right_hand";
pub const LEFT_HAND: &str = "left_hand";

/// A validated kinematic model (immutable; safe to share between threads).
#[pyclass(name = "Model", module = "reachpose", frozen)]
pub struct PyModel {
    /// Shared so that a batch can borrow it while the GIL is released.
    pub model: Arc<Model>,
}

impl PyModel {
    fn new(model: Model) -> PyModel {
        PyModel {
            model: Arc::new(model),
        }
    }
}

#[pymethods]
impl PyModel {
    /// The default built-in model (`m50`, a 50th-percentile adult male).
    #[staticmethod]
    #[pyo3(name = "default")]
    fn default_model() -> PyModel {
        PyModel::new(Model::default_model())
    }

    /// A built-in model by name (see `Model.builtin_names()`).
    #[staticmethod]
    fn builtin(name: &str) -> Result<PyModel> {
        Ok(PyModel::new(Model::builtin(name)?))
    }

    /// The names of the built-in models; the first is the default.
    #[staticmethod]
    fn builtin_names() -> Vec<&'static str> {
        Model::builtin_names()
    }

    /// Reads and validates a `reachpose-model/1` file.
    #[staticmethod]
    fn from_file(path: PathBuf) -> Result<PyModel> {
        let shown = path.display().to_string();
        let bytes = std::fs::read(&path).map_err(|source| Error::Io {
            path: shown.clone(),
            source,
        })?;
        // Not text at all: a malformed model file (ModelError), not an OS failure.
        let text = String::from_utf8(bytes).map_err(|_| Error::ModelFile {
            path: shown.clone(),
            error: ModelError::Parse("the file is not UTF-8 text".into()),
        })?;
        let model =
            Model::from_json(&text).map_err(|error| Error::ModelFile { path: shown, error })?;
        Ok(PyModel::new(model))
    }

    /// Parses and validates a `reachpose-model/1` document.
    #[staticmethod]
    fn from_json(text: &str) -> Result<PyModel> {
        Ok(PyModel::new(Model::from_json(text)?))
    }

    /// The model as pretty-printed `reachpose-model/1` JSON.
    fn to_json(&self) -> String {
        self.model.to_json()
    }

    #[getter]
    fn name(&self) -> &str {
        self.model.name()
    }

    #[getter]
    fn description(&self) -> &str {
        self.model.description()
    }

    #[getter]
    fn dof_count(&self) -> usize {
        self.model.dof_count()
    }

    #[getter]
    fn dof_names(&self) -> Vec<String> {
        self.model.dofs().iter().map(|d| d.name.clone()).collect()
    }

    /// Joint limits, radians, shape (dof_count, 2): lower, upper.
    #[getter]
    fn dof_limits<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray2<f64>> {
        let dofs = self.model.dofs();
        let limits = Array2::from_shape_fn((dofs.len(), 2), |(i, end)| {
            if end == 0 {
                dofs[i].lower
            } else {
                dofs[i].upper
            }
        });
        PyArray2::from_owned_array(py, limits)
    }

    /// The neutral posture, radians, shape (dof_count,).
    #[getter]
    fn neutral<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<f64>> {
        PyArray1::from_vec(py, self.model.neutral())
    }

    #[getter]
    fn effector_names(&self) -> Vec<String> {
        self.model
            .effectors()
            .iter()
            .map(|e| e.name.clone())
            .collect()
    }

    /// The name of the frame each end-effector is fixed in.
    #[getter]
    fn effector_frames(&self) -> Vec<String> {
        let frames = self.model.frames();
        self.model
            .effectors()
            .iter()
            .map(|e| frames[e.frame].name.clone())
            .collect()
    }

    /// Each end-effector's point in its frame's coordinates, metres, shape (n_effectors, 3).
    #[getter]
    fn effector_points<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray2<f64>> {
        let effectors = self.model.effectors();
        let points =
            Array2::from_shape_fn((effectors.len(), 3), |(e, axis)| effectors[e].point[axis]);
        PyArray2::from_owned_array(py, points)
    }

    #[getter]
    fn frame_names(&self) -> Vec<String> {
        self.model.frames().iter().map(|f| f.name.clone()).collect()
    }

    /// Each frame's parent as an index into `frame_names` (None for the global frame);
    /// a parent always comes before its children.
    #[getter]
    fn frame_parents(&self) -> Vec<Option<usize>> {
        self.model.frames().iter().map(|f| f.parent).collect()
    }

    /// The dof (index into `dof_names`) whose joint each frame is, or None.
    #[getter]
    fn frame_dofs(&self) -> Vec<Option<usize>> {
        self.model.frames().iter().map(|f| f.dof).collect()
    }

    /// End-effector positions (metres, frame 0) of posture `q`, by effector name: shape
    /// (3,) each; for postures `q` of shape (N, dof_count), shape (N, 3) each.
    fn forward<'py>(&self, py: Python<'py>, q: &Bound<'py, PyAny>) -> Result<Bound<'py, PyDict>> {
        let result = PyDict::new(py);
        let array = float_array(q, "q")?;
        let single = array.ndim() == 1;
        let postures = posture_rows(&self.model, array)?;
        // With the GIL released and Ctrl-C looked at: a million postures take a second.
        let rows = py.detach(|| {
            let mut interrupt = InterruptLook::new();
            let mut ws = kinematics::Workspace::new(&self.model);
            let mut rows =
                vec![Array2::<f64>::zeros((postures.len(), 3)); self.model.effector_count()];
            for (k, posture) in postures.iter().enumerate() {
                kinematics::forward_kinematics(&self.model, &mut ws, posture);
                for (e, row) in rows.iter_mut().enumerate() {
                    let p = ws.effector_position(e);
                    row.row_mut(k)
                        .assign(&numpy::ndarray::arr1(&[p.x, p.y, p.z]));
                }
                interrupt.look()?;
            }
            Ok::<_, PyErr>(rows)
        })?;
        for (effector, row) in self.model.effectors().iter().zip(rows) {
            if single {
                result.set_item(&effector.name, PyArray1::from_vec(py, row.row(0).to_vec()))?;
            } else {
                result.set_item(&effector.name, PyArray2::from_owned_array(py, row))?;
            }
        }
        Ok(result)
    }

    /// World transforms (4x4, metres) of every frame for posture `q`, in `frame_names`
    /// order: shape (n_frames, 4, 4); for postures `q` of shape (N, dof_count), shape
    /// (N, n_frames, 4, 4).
    fn frame_transforms<'py>(
        &self,
        py: Python<'py>,
        q: &Bound<'py, PyAny>,
    ) -> Result<Bound<'py, PyArrayDyn<f64>>> {
        let array = float_array(q, "q")?;
        let single = array.ndim() == 1;
        let postures = posture_rows(&self.model, array)?;
        let frames = self.model.frame_count();
        // As in forward: the GIL released, Ctrl-C looked at.
        let matrices = py.detach(|| {
            let mut interrupt = InterruptLook::new();
            let mut ws = kinematics::Workspace::new(&self.model);
            let mut matrices = Array4::<f64>::zeros((postures.len(), frames, 4, 4));
            for (k, posture) in postures.iter().enumerate() {
                kinematics::forward_kinematics(&self.model, &mut ws, posture);
                for f in 0..frames {
                    let homogeneous = ws.frame_transforms()[f].to_homogeneous();
                    for row in 0..4 {
                        for column in 0..4 {
                            matrices[(k, f, row, column)] = homogeneous[(row, column)];
                        }
                    }
                }
                interrupt.look()?;
            }
            Ok::<_, PyErr>(matrices)
        })?;
        let matrices = matrices.into_dyn();
        let matrices = if single {
            matrices.index_axis_move(numpy::ndarray::Axis(0), 0)
        } else {
            matrices
        };
        Ok(PyArrayDyn::from_owned_array(py, matrices))
    }

    /// Predicts the posture that reaches the targets.
    ///
    /// right, left: (x, y, z) targets of the `right_hand` / `left_hand` end-effectors,
    ///     in `unit`; None leaves the hand free.
    /// targets: more targets by end-effector name, in `unit`; an end-effector may be
    ///     given only one target.
    /// initial: start posture (radians, shape (dof_count,)); neutral when None.
    /// unit: the unit of the targets ("m", "cm" or "mm"); results are always metres.
    /// locked: dofs (names or indices) held at their start value.
    /// tolerance: reach tolerance in metres (default DEFAULT_TOLERANCE, 1e-5).
    /// solver: "fast" (the default) or "reference" (SLSQP).
    /// starts: the most start postures a cold fast solve runs, keeping the lowest
    ///     optimum (default DEFAULT_STARTS, 8); fewer is faster and more often a worse
    ///     optimum.
    ///
    /// Returns a Solution; raises ValueError (SolveError, ReachposeError) on bad input.
    #[pyo3(signature = (
        right=None, left=None, targets=None, initial=None, unit="m", locked=None,
        tolerance=None, solver=None, starts=None
    ))]
    #[allow(clippy::too_many_arguments)] // Python keyword arguments, one per option
    fn solve(
        &self,
        py: Python<'_>,
        right: Option<&Bound<'_, PyAny>>,
        left: Option<&Bound<'_, PyAny>>,
        targets: Option<&Bound<'_, PyAny>>,
        initial: Option<&Bound<'_, PyAny>>,
        unit: &str,
        locked: Option<&Bound<'_, PyAny>>,
        tolerance: Option<&Bound<'_, PyAny>>,
        solver: Option<&str>,
        starts: Option<&Bound<'_, PyAny>>,
    ) -> Result<PySolution> {
        let model = &self.model;
        let per_metre = units_per_metre(unit)?;
        let options = solve_options(
            real(tolerance, "tolerance")?,
            solver,
            count(starts, "starts")?,
        )?;

        let mut problem = Problem::new();
        let mut named: Vec<(usize, String)> = Vec::new();
        let mut add_target = |effector: usize, position: [f64; 3], argument: String| {
            if let Some((_, first)) = named.iter().find(|(e, _)| *e == effector) {
                return Err(input_error(format!(
                    "end-effector {:?} is given two targets ({first} and {argument})",
                    model.effectors()[effector].name
                )));
            }
            named.push((effector, argument));
            problem.targets.push(reachpose::solve::Target {
                effector,
                position: position.into(),
            });
            Ok(())
        };
        for (hand, argument, value) in [(RIGHT_HAND, "right", right), (LEFT_HAND, "left", left)] {
            if let Some(value) = value {
                let effector = effector_index(model, hand, argument)?;
                add_target(
                    effector,
                    point(value, argument, per_metre)?,
                    format!("{argument}="),
                )?;
            }
        }
        if let Some(targets) = targets {
            let mapping = targets.cast::<PyMapping>().map_err(|_| {
                input_error("targets must be a dict of end-effector name -> (x, y, z)")
            })?;
            for item in mapping.items()?.iter() {
                let (name, value): (String, Bound<'_, PyAny>) = item.extract().map_err(|_| {
                    input_error("targets must be a dict of end-effector name (str) -> (x, y, z)")
                })?;
                let argument = format!("targets[{name:?}]");
                let effector = effector_index(model, &name, &argument)?;
                add_target(effector, point(&value, &argument, per_metre)?, argument)?;
            }
        }
        if let Some(initial) = initial {
            // The engine checks the length and the values, with its own messages.
            problem.initial = Some(vector(initial, "initial")?);
        }
        if let Some(locked) = locked {
            problem.locked = locked_dofs(model, locked)?;
        }

        // A solve takes milliseconds: let other Python threads run meanwhile.
        let solution = py.detach(|| Solver::new(model).solve(&problem, &options))?;
        PySolution::new(py, model, &solution)
    }

    /// The engine's simple body mesh in the neutral posture (the bind pose), legs
    /// "standing" or "seated": a dict of numpy arrays `positions` (V, 3), `normals`
    /// (V, 3), `triangles` (T, 3), `vertex_frames` (V,) (the frame each vertex moves
    /// with, weight 1; -1 for frame 0) and a list `parts`; with `q`, also
    /// `posed_positions` (V, 3), the vertices carried to posture `q`.
    #[pyo3(signature = (posture="standing", q=None))]
    fn body_mesh<'py>(
        &self,
        py: Python<'py>,
        posture: &str,
        q: Option<&Bound<'py, PyAny>>,
    ) -> Result<Bound<'py, PyDict>> {
        body_mesh_dict(py, &self.model, posture, q)
    }

    /// Pickling (so a model can be sent to other processes): rebuilt from its
    /// reachpose-model/1 JSON, which holds the whole model.
    fn __reduce__<'py>(slf: &Bound<'py, Self>) -> PyResult<(Bound<'py, PyAny>, (String,))> {
        let from_json = slf.get_type().getattr("from_json")?;
        Ok((from_json, (slf.get().model.to_json(),)))
    }

    /// A model is immutable: its copy is the model itself.
    fn __copy__(slf: Bound<'_, Self>) -> Bound<'_, Self> {
        slf
    }

    fn __deepcopy__<'py>(slf: Bound<'py, Self>, _memo: &Bound<'py, PyAny>) -> Bound<'py, Self> {
        slf
    }

    fn __repr__(&self) -> String {
        format!(
            "Model(name={:?}, dofs={}, frames={}, effectors={:?})",
            self.model.name(),
            self.model.dof_count(),
            self.model.frame_count(),
            self.effector_names()
        )
    }
}

/// `locked=`: dof names or indices.
fn locked_dofs(model: &Model, locked: &Bound<'_, PyAny>) -> Result<Vec<usize>> {
    let not_a_list = || input_error("locked must be a list of dof names (str) or indices (int)");
    if locked.is_instance_of::<pyo3::types::PyString>() {
        return Err(not_a_list());
    }
    let mut dofs = Vec::new();
    for item in locked.try_iter().map_err(|_| not_a_list())? {
        let item = item?;
        // Python's bool is an int: a mask [False, True, ...] would lock DOFs 0 and 1.
        if item.is_instance_of::<pyo3::types::PyBool>() {
            return Err(input_error(format!(
                "locked: {item} is a bool; give dof names or indices (for a mask, the indices of its True entries)"
            )));
        }
        if let Ok(name) = item.extract::<String>() {
            let index = model
                .dof_index(&name)
                .ok_or_else(|| input_error(format!("locked: the model has no dof {name:?}")))?;
            dofs.push(index);
        } else if let Ok(index) = item.extract::<i64>() {
            // The engine checks the upper end of the range.
            let index = usize::try_from(index)
                .map_err(|_| input_error(format!("locked: dof index {index} is negative")))?;
            dofs.push(index);
        } else if item.is_instance_of::<pyo3::types::PyInt>() {
            return Err(input_error(format!(
                "locked: dof index {item} is out of range (the model has {} dofs)",
                model.dof_count()
            )));
        } else {
            return Err(not_a_list());
        }
    }
    Ok(dofs)
}
