//! Python values in, Rust values out (and back): array-likes to checked shapes, units,
//! solver names. Every rejection says which argument is wrong and why.

use numpy::ndarray::ArrayD;
use numpy::{PyArray1, PyArrayDyn, PyArrayMethods};
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyMapping};
use reachpose::{Model, SolveOptions, SolverKind};

use crate::error::{Result, input_error};

/// `value` as a float64 array: lists, tuples and arrays of integers and floats, as
/// `numpy.asarray(value, dtype=numpy.float64)` converts them. Values that numpy would
/// also turn into numbers but are none are refused: strings ('0.3'), bools, None (NaN),
/// datetimes, complex numbers (their real part), records, and masked arrays (the mask
/// would be lost).
pub fn float_array(value: &Bound<'_, PyAny>, argument: &str) -> Result<ArrayD<f64>> {
    let py = value.py();
    let numpy = py.import("numpy")?;
    let not_real = |error: PyErr| {
        input_error(format!(
            "{argument} must be an array of real numbers ({error})"
        ))
    };
    let refused = |what: String| {
        input_error(format!(
            "{argument} must be an array of real numbers; got {what}"
        ))
    };
    if value.is_instance(&numpy.getattr("ma")?.getattr("MaskedArray")?)? {
        return Err(refused(
            "a masked array (its mask would be lost: fill it, e.g. with NaN)".into(),
        ));
    }
    // numpy.asarray((True, 0.1, 0.35)) is float64 [1.0, 0.1, 0.35]: a bool among numbers
    // is seen only in the items themselves (walked here, not in Python: a numpy object
    // array of every item made list input eight times slower).
    if let Some(found) = bool_in(value, &numpy.getattr("bool_")?, 0)? {
        return Err(refused(format!("bools ({found} among the values)")));
    }
    let plain = numpy
        .getattr("asarray")?
        .call1((value,))
        .map_err(not_real)?;
    let dtype = plain.getattr("dtype")?;
    let kind: String = dtype.getattr("kind")?.extract()?;
    match kind.as_str() {
        "f" | "i" | "u" => {}
        "O" => {
            // Python objects: numbers are fine (Fraction, Decimal, a mix of int and float
            // in a ragged-looking list); None, bools (numpy's too), strings, bytes and
            // numpy's masked value (which became NaN) are not.
            let masked = numpy.getattr("ma")?.getattr("masked")?;
            for item in plain.call_method0("ravel")?.try_iter()? {
                let item = item?;
                if item.is_none() {
                    return Err(refused("None where a number belongs".into()));
                }
                if item.is(&masked) {
                    return Err(refused(
                        "numpy.ma.masked (a masked value: fill it, e.g. with NaN)".into(),
                    ));
                }
                if is_bool(&item)?
                    || item.is_instance_of::<pyo3::types::PyString>()
                    || item.is_instance_of::<pyo3::types::PyBytes>()
                {
                    return Err(refused(format!("a {}", item.get_type().name()?)));
                }
            }
        }
        "b" => return Err(refused("bools".into())),
        "c" => return Err(refused(format!("complex numbers (dtype {dtype})"))),
        "U" | "S" => return Err(refused("strings".into())),
        _ => return Err(refused(format!("dtype {dtype}"))),
    }
    let keywords = PyDict::new(py);
    keywords.set_item("dtype", numpy.getattr("float64")?)?;
    let converted = numpy
        .getattr("asarray")?
        .call((plain,), Some(&keywords))
        .map_err(not_real)?;
    let array = converted.cast_into::<PyArrayDyn<f64>>().map_err(|_| {
        input_error(format!(
            "{argument} must be an array of real numbers (numpy did not give float64)"
        ))
    })?;
    // Row-major whatever the strides (a reversed view too), so callers can take slices.
    Ok(array
        .readonly()
        .as_array()
        .as_standard_layout()
        .into_owned())
}

/// The first bool (Python's or numpy's) in `value` or in the lists and tuples it nests.
fn bool_in(
    value: &Bound<'_, PyAny>,
    numpy_bool: &Bound<'_, PyAny>,
    depth: usize,
) -> PyResult<Option<String>> {
    if value.is_instance_of::<pyo3::types::PyBool>() || value.is_instance(numpy_bool)? {
        return Ok(Some(value.to_string()));
    }
    // Deeper than any point, row or posture array nests.
    if depth >= 8 {
        return Ok(None);
    }
    if let Ok(list) = value.cast::<pyo3::types::PyList>() {
        for item in list.iter() {
            if let Some(found) = bool_in(&item, numpy_bool, depth + 1)? {
                return Ok(Some(found));
            }
        }
    } else if let Ok(tuple) = value.cast::<pyo3::types::PyTuple>() {
        for item in tuple.iter() {
            if let Some(found) = bool_in(&item, numpy_bool, depth + 1)? {
                return Ok(Some(found));
            }
        }
    }
    Ok(None)
}

fn shape_text(shape: &[usize]) -> String {
    match shape {
        [n] => format!("({n},)"),
        _ => format!(
            "({})",
            shape
                .iter()
                .map(usize::to_string)
                .collect::<Vec<_>>()
                .join(", ")
        ),
    }
}

/// One point `(x, y, z)` in metres, given in a unit with `per_metre` units to the metre.
pub fn point(value: &Bound<'_, PyAny>, argument: &str, per_metre: f64) -> Result<[f64; 3]> {
    let array = float_array(value, argument)?;
    match array.as_slice() {
        Some(&[x, y, z]) if array.ndim() == 1 => Ok([x / per_metre, y / per_metre, z / per_metre]),
        _ => Err(input_error(format!(
            "{argument} must be one point (x, y, z) of shape (3,); got shape {}",
            shape_text(array.shape())
        ))),
    }
}

/// A one-dimensional array of numbers (any length; the caller or the engine checks it).
pub fn vector(value: &Bound<'_, PyAny>, argument: &str) -> Result<Vec<f64>> {
    let array = float_array(value, argument)?;
    if array.ndim() != 1 {
        return Err(input_error(format!(
            "{argument} must be one-dimensional; got shape {}",
            shape_text(array.shape())
        )));
    }
    Ok(array.iter().copied().collect())
}

/// A posture: one finite angle (radians) per dof of `model`.
pub fn posture(model: &Model, value: &Bound<'_, PyAny>, argument: &str) -> Result<Vec<f64>> {
    checked_posture(model, vector(value, argument)?, argument)
}

/// `q` if it is a posture of `model`: one finite angle per dof.
pub fn checked_posture(model: &Model, q: Vec<f64>, argument: &str) -> Result<Vec<f64>> {
    if q.len() != model.dof_count() {
        return Err(input_error(format!(
            "{argument} has {} values; model {:?} has {} dofs",
            q.len(),
            model.name(),
            model.dof_count()
        )));
    }
    if let Some((index, value)) = q.iter().enumerate().find(|(_, v)| !v.is_finite()) {
        return Err(input_error(format!(
            "{argument}[{index}] (dof {:?}) is not a finite number ({value})",
            model.dofs()[index].name
        )));
    }
    Ok(q)
}

/// One posture `(n,)` or a sequence `(N, n)` of them (N may be 0), of an array converted
/// already.
pub fn posture_rows(model: &Model, array: ArrayD<f64>) -> Result<Vec<Vec<f64>>> {
    match array.ndim() {
        1 => Ok(vec![checked_posture(
            model,
            array.iter().copied().collect(),
            "q",
        )?]),
        2 if array.shape()[1] != model.dof_count() => Err(input_error(format!(
            "q must have shape (N, {}); got shape ({}, {})",
            model.dof_count(),
            array.shape()[0],
            array.shape()[1]
        ))),
        2 => {
            let rows: Vec<Vec<f64>> = array.rows().into_iter().map(|r| r.to_vec()).collect();
            for (k, row) in rows.iter().enumerate() {
                if let Some(i) = row.iter().position(|v| !v.is_finite()) {
                    return Err(input_error(format!(
                        "q[{k}, {i}] (dof {:?}) is not a finite number",
                        model.dofs()[i].name
                    )));
                }
            }
            Ok(rows)
        }
        _ => Err(input_error(format!(
            "q must be one posture (n,) or postures (N, n); got {} dimensions",
            array.ndim()
        ))),
    }
}

/// Rows of points, shape `(N, 3)`, in metres (see [`point`]); non-finite values are kept for the
/// caller to interpret (a row of NaN is a free hand in `solve_batch`).
pub fn point_rows(
    value: &Bound<'_, PyAny>,
    argument: &str,
    per_metre: f64,
) -> Result<Vec<[f64; 3]>> {
    let array = float_array(value, argument)?;
    let shape = array.shape();
    if shape.len() != 2 || shape[1] != 3 {
        return Err(input_error(format!(
            "{argument} must have shape (N, 3), one target (x, y, z) per row; got shape {}",
            shape_text(shape)
        )));
    }
    Ok(array
        .rows()
        .into_iter()
        .map(|row| [row[0] / per_metre, row[1] / per_metre, row[2] / per_metre])
        .collect())
}

/// How many of `unit` make a metre. Inputs are divided by it (not multiplied by its
/// inverse) so that 41.7 cm becomes exactly the double nearest 0.417 m, as in the core's
/// `paper` module.
pub fn units_per_metre(unit: &str) -> Result<f64> {
    match unit {
        "m" => Ok(1.0),
        "cm" => Ok(100.0),
        "mm" => Ok(1000.0),
        _ => Err(input_error(format!(
            "unit must be \"m\", \"cm\" or \"mm\"; got {unit:?}"
        ))),
    }
}

/// The solver named `name` (`None`: the default, the fast solver).
pub fn solver_kind(name: Option<&str>) -> Result<SolverKind> {
    const KNOWN: [SolverKind; 2] = [SolverKind::Reference, SolverKind::Fast];
    let Some(name) = name else {
        return Ok(SolverKind::default());
    };
    KNOWN
        .into_iter()
        .find(|kind| kind.as_str() == name)
        .ok_or_else(|| {
            let known: Vec<_> = KNOWN.iter().map(|k| format!("{:?}", k.as_str())).collect();
            input_error(format!(
                "unknown solver {name:?}; solvers are {}",
                known.join(", ")
            ))
        })
}

/// Solve options from the Python keywords, checked (the engine's own checks) before
/// any problem: a bad tolerance is the call's error, not a row's.
pub fn solve_options(
    tolerance: Option<f64>,
    solver: Option<&str>,
    starts: Option<i64>,
) -> Result<SolveOptions> {
    let defaults = SolveOptions::default();
    let starts = match starts {
        None => defaults.starts,
        Some(count) if count >= 1 => usize::try_from(count).unwrap_or(usize::MAX),
        Some(count) => {
            return Err(input_error(format!(
                "starts must be at least 1 (got {count}); None uses the default, {}",
                defaults.starts
            )));
        }
    };
    let options = SolveOptions {
        tolerance: tolerance.unwrap_or(defaults.tolerance),
        solver: solver_kind(solver)?,
        starts,
        ..defaults
    };
    options.check()?;
    Ok(options)
}

/// Whether `value` is a bool, Python's or numpy's (`numpy.bool_` is no int subclass).
fn is_bool(value: &Bound<'_, PyAny>) -> Result<bool> {
    Ok(value.is_instance_of::<pyo3::types::PyBool>()
        || value.is_instance(&value.py().import("numpy")?.getattr("bool_")?)?)
}

/// A real-number argument (`tolerance=`): any Python number but a bool (True is not 1 m
/// of tolerance), else a TypeError; an int too large for a float is bad input.
pub fn real(value: Option<&Bound<'_, PyAny>>, argument: &str) -> Result<Option<f64>> {
    let Some(value) = value else {
        return Ok(None);
    };
    let not_a_number = || -> Result<Option<f64>> {
        Err(pyo3::exceptions::PyTypeError::new_err(format!(
            "{argument} must be a number or None, not {}",
            value.get_type().name()?
        ))
        .into())
    };
    // A bool is not 1 m of tolerance; an array of one number converts only with numpy's
    // deprecation warning (an error in a later numpy).
    let is_array = value.is_instance(&value.py().import("numpy")?.getattr("ndarray")?)?;
    if is_bool(value)? || (is_array && value.getattr("ndim")?.extract::<usize>()? > 0) {
        return not_a_number();
    }
    match value.extract::<f64>() {
        Ok(number) => Ok(Some(number)),
        Err(error) if error.is_instance_of::<pyo3::exceptions::PyOverflowError>(value.py()) => {
            Err(input_error(format!(
                "{argument} is an int too large to be a finite number"
            )))
        }
        Err(_) => not_a_number(),
    }
}

/// The index of end-effector `name`, or an error listing the model's end-effectors.
/// `argument` is how the caller named it (`right=`, `targets[...]`).
pub fn effector_index(model: &Model, name: &str, argument: &str) -> Result<usize> {
    model.effector_index(name).ok_or_else(|| {
        let known: Vec<_> = model
            .effectors()
            .iter()
            .map(|e| format!("{:?}", e.name))
            .collect();
        input_error(format!(
            "{argument}: model {:?} has no end-effector {name:?}; its end-effectors are {}",
            model.name(),
            known.join(", ")
        ))
    })
}

/// A 3-vector as a new numpy array of shape (3,).
pub fn vector3_array<'py>(
    py: Python<'py>,
    v: &nalgebra::Vector3<f64>,
) -> Bound<'py, PyArray1<f64>> {
    PyArray1::from_vec(py, vec![v.x, v.y, v.z])
}

/// The (key, value) pairs of an optional mapping argument (a dict or any other Mapping);
/// none for None.
pub fn mapping_items<'py>(
    value: Option<&Bound<'py, PyAny>>,
    argument: &str,
) -> Result<Vec<(Bound<'py, PyAny>, Bound<'py, PyAny>)>> {
    let Some(value) = value else {
        return Ok(Vec::new());
    };
    let mapping = value.cast::<PyMapping>().map_err(|_| {
        input_error(format!(
            "{argument} must be a dict of end-effector name -> points"
        ))
    })?;
    let mut items = Vec::new();
    for item in mapping.items()?.iter() {
        items.push(item.extract()?);
    }
    Ok(items)
}

/// A count argument (`threads=`, `starts=`): any Python int. One too large for 64 bits is
/// read as the largest (the engine caps every count), not an OverflowError; one too small
/// is bad input, as any count below 1 is; anything but an int is a TypeError.
pub fn count(value: Option<&Bound<'_, PyAny>>, argument: &str) -> Result<Option<i64>> {
    let Some(value) = value else {
        return Ok(None);
    };
    if is_bool(value)? {
        return Err(pyo3::exceptions::PyTypeError::new_err(format!(
            "{argument} must be an int or None, not bool"
        ))
        .into());
    }
    match value.extract::<i64>() {
        Ok(count) => Ok(Some(count)),
        Err(error) if error.is_instance_of::<pyo3::exceptions::PyOverflowError>(value.py()) => {
            if value.gt(0)? {
                Ok(Some(i64::MAX))
            } else {
                Err(input_error(format!(
                    "{argument} must be at least 1 (got {value})"
                )))
            }
        }
        Err(_) => Err(pyo3::exceptions::PyTypeError::new_err(format!(
            "{argument} must be an int or None, not {}",
            value.get_type().name()?
        ))
        .into()),
    }
}
