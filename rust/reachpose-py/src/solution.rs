//! `reachpose.Solution`: one predicted posture, as Python values.

use numpy::{PyArray1, PyArrayMethods};
use pyo3::prelude::*;
use pyo3::types::PyDict;
use reachpose::{Model, Solution};

use crate::convert::vector3_array;
use crate::error::Result;

/// A predicted posture. Distances are metres, angles radians, whatever unit the targets
/// were given in. Immutable: its arrays are read-only and its dicts are handed out as
/// copies, so `q` always belongs with `objective` and `errors`.
#[pyclass(name = "Solution", module = "reachpose", frozen)]
pub struct PySolution {
    /// "converged", "unreachable" or "not_converged".
    #[pyo3(get)]
    status: &'static str,
    /// Joint angles, radians, shape (dof_count,).
    q: Py<PyArray1<f64>>,
    /// Joint displacement (the paper's eq. 9) at `q`.
    #[pyo3(get)]
    objective: f64,
    /// Miss distance, metres, per targeted end-effector.
    errors: Py<PyDict>,
    /// Where each targeted end-effector is at `q`, metres, shape (3,).
    reached: Py<PyDict>,
    /// Each targeted end-effector's target, metres, shape (3,).
    targets: Py<PyDict>,
    #[pyo3(get)]
    iterations: usize,
    /// Forward-kinematics evaluations.
    #[pyo3(get)]
    evaluations: usize,
    #[pyo3(get)]
    solve_time_us: f64,
    /// Why the solver stopped early, or None.
    #[pyo3(get)]
    message: Option<String>,
    /// (effector name, miss) for `__repr__`, without going back through Python.
    error_summary: Vec<(String, f64)>,
}

/// `array` made read-only (numpy's `setflags(write=False)`).
fn read_only<'py>(array: Bound<'py, PyArray1<f64>>) -> PyResult<Bound<'py, PyArray1<f64>>> {
    let keywords = PyDict::new(array.py());
    keywords.set_item("write", false)?;
    array.call_method("setflags", (), Some(&keywords))?;
    Ok(array)
}

/// A read-only copy of `array` that owns no data numpy could make writeable again (as
/// `PyArray1::from_vec`'s arrays do not; an unpickled array does).
fn read_only_copy<'py>(array: &Bound<'py, PyAny>) -> PyResult<Bound<'py, PyArray1<f64>>> {
    let values = array.cast::<PyArray1<f64>>()?.to_vec()?;
    read_only(PyArray1::from_vec(array.py(), values))
}

/// A new dict of read-only copies of the arrays of `points` (name -> (3,) array).
fn read_only_points<'py>(points: &Bound<'py, PyDict>) -> PyResult<Bound<'py, PyDict>> {
    let copies = PyDict::new(points.py());
    for (name, point) in points.iter() {
        copies.set_item(name, read_only_copy(&point)?)?;
    }
    Ok(copies)
}

impl PySolution {
    pub fn new(py: Python<'_>, model: &Model, solution: &Solution) -> Result<PySolution> {
        let errors = PyDict::new(py);
        let reached = PyDict::new(py);
        let targets = PyDict::new(py);
        let mut error_summary = Vec::with_capacity(solution.effectors.len());
        for result in &solution.effectors {
            let name = &model.effectors()[result.effector].name;
            errors.set_item(name, result.error)?;
            reached.set_item(name, read_only(vector3_array(py, &result.reached))?)?;
            targets.set_item(name, read_only(vector3_array(py, &result.target))?)?;
            error_summary.push((name.clone(), result.error));
        }
        Ok(PySolution {
            status: solution.status.as_str(),
            q: read_only(PyArray1::from_vec(py, solution.q.clone()))?.unbind(),
            objective: solution.objective,
            errors: errors.unbind(),
            reached: reached.unbind(),
            targets: targets.unbind(),
            iterations: solution.iterations,
            evaluations: solution.evaluations,
            solve_time_us: solution.solve_time_us,
            message: solution.message.clone(),
            error_summary,
        })
    }
}

/// The statuses a solution can have, as `Status::as_str` spells them.
const STATUSES: [&str; 3] = ["converged", "unreachable", "not_converged"];

#[pymethods]
impl PySolution {
    /// Joint angles, radians, shape (dof_count,), read-only.
    #[getter]
    fn q(&self, py: Python<'_>) -> Py<PyArray1<f64>> {
        self.q.clone_ref(py)
    }

    /// Miss distance, metres, per targeted end-effector (a copy).
    #[getter]
    fn errors<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        self.errors.bind(py).copy()
    }

    /// Where each targeted end-effector is at `q`, metres, shape (3,), read-only (a copy
    /// of the dict).
    #[getter]
    fn reached<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        self.reached.bind(py).copy()
    }

    /// Each targeted end-effector's target, metres, shape (3,), read-only (a copy of the
    /// dict).
    #[getter]
    fn targets<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        self.targets.bind(py).copy()
    }

    /// Pickling (so a solution can come back from another process) and copying: the
    /// solution rebuilt from its fields by `Solution._restore`.
    fn __reduce__<'py>(
        slf: &Bound<'py, Self>,
    ) -> PyResult<(Bound<'py, PyAny>, Bound<'py, pyo3::types::PyTuple>)> {
        let py = slf.py();
        let this = slf.get();
        let fields = (
            this.status,
            this.q.clone_ref(py),
            this.objective,
            // Copies: the fields' own dicts, handed out, could be changed through them.
            this.errors.bind(py).copy()?,
            this.reached.bind(py).copy()?,
            this.targets.bind(py).copy()?,
            this.iterations,
            this.evaluations,
            this.solve_time_us,
            this.message.clone(),
        );
        Ok((
            slf.get_type().getattr("_restore")?,
            fields.into_pyobject(py)?,
        ))
    }

    /// The inverse of `__reduce__`; not for other use.
    #[staticmethod]
    #[allow(clippy::too_many_arguments)] // one argument per field
    fn _restore(
        status: &str,
        q: Py<PyArray1<f64>>,
        objective: f64,
        errors: Bound<'_, PyDict>,
        reached: Py<PyDict>,
        targets: Py<PyDict>,
        iterations: usize,
        evaluations: usize,
        solve_time_us: f64,
        message: Option<String>,
    ) -> PyResult<PySolution> {
        let status = STATUSES
            .into_iter()
            .find(|known| *known == status)
            .ok_or_else(|| {
                pyo3::exceptions::PyValueError::new_err(format!("unknown status {status:?}"))
            })?;
        // Unpickled arrays own their data, which numpy lets a caller make writeable again.
        let py = errors.py();
        let q = read_only_copy(q.bind(py).as_any())?.unbind();
        let reached = read_only_points(reached.bind(py))?.unbind();
        let targets = read_only_points(targets.bind(py))?.unbind();
        let error_summary = errors
            .iter()
            .map(|(name, error)| Ok((name.extract::<String>()?, error.extract::<f64>()?)))
            .collect::<PyResult<_>>()?;
        Ok(PySolution {
            status,
            q,
            objective,
            // Its own copy: the caller's dict stays the caller's.
            errors: errors.copy()?.unbind(),
            reached,
            targets,
            iterations,
            evaluations,
            solve_time_us,
            message,
            error_summary,
        })
    }

    fn __repr__(&self) -> String {
        let errors: Vec<String> = self
            .error_summary
            .iter()
            .map(|(name, error)| format!("'{name}': {error:.3e}"))
            .collect();
        let message = match &self.message {
            Some(message) => format!(", message={message:?}"),
            None => String::new(),
        };
        format!(
            "Solution(status='{}', objective={:.6}, errors_m={{{}}}, iterations={}, \
             solve_time_us={:.0}{message})",
            self.status,
            self.objective,
            errors.join(", "),
            self.iterations,
            self.solve_time_us,
        )
    }
}
