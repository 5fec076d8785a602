//! Conversions between Python and the library: numpy arrays in and out, settings as JSON, and
//! the library's errors as Python exceptions whose message names the argument.

use ihmpc::error::Error;
use ihmpc::model::{Dyn, Matrix, MatrixOf, Vector, VectorOf};
use numpy::ndarray::{Array1, Array2, Array3};
use numpy::{
    AllowTypeChange, IntoPyArray, PyArray1, PyArray2, PyArray3, PyArrayLikeDyn, PyUntypedArrayMethods,
};
use pyo3::exceptions::{PyOSError, PyRuntimeError, PyTypeError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::{PyBool, PyDict, PyFloat, PyInt, PyList, PyString, PyTuple};
use serde::Serialize;
use serde::de::DeserializeOwned;
use serde_json::{Map, Value};

/// A 1-D float64 numpy array.
pub type Array1F<'py> = Bound<'py, PyArray1<f64>>;
/// A 2-D float64 numpy array.
pub type Array2F<'py> = Bound<'py, PyArray2<f64>>;
/// A step and its first derivatives: `(next, fx, fu)`.
pub type Linearized<'py> = (Array1F<'py>, Array2F<'py>, Array2F<'py>);

/// The library's error as a Python exception: `ValueError` for a bad input (the message starts
/// with the name of the offending field), `OSError` for a file, `RuntimeError` for a solver.
pub fn py_err(e: Error) -> PyErr {
    match e {
        Error::InvalidInput { field, reason } => PyValueError::new_err(format!("{field}: {reason}")),
        Error::Dimension { field, expected, got } => {
            PyValueError::new_err(format!("{field}: expected {expected} entries, got {got}"))
        }
        Error::NonFinite(what) => PyValueError::new_err(format!("non-finite value in {what}")),
        Error::Solver { .. } => PyRuntimeError::new_err(e.to_string()),
        Error::Io { ref path, ref source } => PyOSError::new_err(format!("{path}: {source}")),
    }
}

/// `.py()` on the library's results: the error as a Python exception ([`py_err`]).
pub trait OrPyErr<T> {
    /// The value, or the error as a Python exception.
    fn py(self) -> PyResult<T>;
}

impl<T> OrPyErr<T> for ihmpc::error::Result<T> {
    fn py(self) -> PyResult<T> {
        self.map_err(py_err)
    }
}

/// A `ValueError` naming `name`.
pub fn value_error(name: &str, reason: impl std::fmt::Display) -> PyErr {
    PyValueError::new_err(format!("{name}: {reason}"))
}

fn shape_text(shape: &[usize]) -> String {
    match shape {
        [n] => format!("({n},)"),
        _ => format!(
            "({})",
            shape.iter().map(usize::to_string).collect::<Vec<_>>().join(", ")
        ),
    }
}

/// The argument `name` as an array of float64 of exactly `shape`, in row-major order, its
/// entries as they are (`NaN` included).
pub fn array_unchecked(obj: &Bound<'_, PyAny>, name: &str, shape: &[usize]) -> PyResult<Vec<f64>> {
    let array: PyArrayLikeDyn<'_, f64, AllowTypeChange> = obj
        .extract()
        .map_err(|e| PyTypeError::new_err(format!("{name}: expected an array of numbers: {e}")))?;
    if array.shape() != shape {
        return Err(value_error(
            name,
            format!(
                "expected shape {}, got {}",
                shape_text(shape),
                shape_text(array.shape())
            ),
        ));
    }
    Ok(array.as_array().iter().copied().collect())
}

/// The argument `name` as an array of float64 of exactly `shape`, with every entry finite, in
/// row-major order.
pub fn array_of(obj: &Bound<'_, PyAny>, name: &str, shape: &[usize]) -> PyResult<Vec<f64>> {
    let values = array_unchecked(obj, name, shape)?;
    check_finite(&values, name, shape)?;
    Ok(values)
}

/// The rows of the argument `name`, a 2-D array of `columns` columns and `rows` rows (a range),
/// every entry finite: `what` describes the rows in the message (`"N"`, `"T"`).
pub fn array_rows(
    obj: &Bound<'_, PyAny>,
    name: &str,
    columns: usize,
    rows: std::ops::RangeInclusive<usize>,
    what: &str,
) -> PyResult<Vec<VectorOf<Dyn>>> {
    let array: PyArrayLikeDyn<'_, f64, AllowTypeChange> = obj
        .extract()
        .map_err(|e| PyTypeError::new_err(format!("{name}: expected an array of numbers: {e}")))?;
    let shape = array.shape().to_vec();
    if shape.len() != 2 || shape[1] != columns || !rows.contains(&shape[0]) {
        return Err(value_error(
            name,
            format!(
                "expected shape ({what}, {columns}) with {} <= {what} <= {}, got {}",
                rows.start(),
                rows.end(),
                shape_text(&shape)
            ),
        ));
    }
    let values: Vec<f64> = array.as_array().iter().copied().collect();
    check_finite(&values, name, &shape)?;
    Ok(values
        .chunks(columns.max(1))
        .take(shape[0])
        .map(VectorOf::<Dyn>::from_column_slice)
        .collect())
}

/// A `ValueError` naming the first entry of `values` (an array of `shape`, row-major) that is not
/// finite, as `name[i, j]`.
fn check_finite(values: &[f64], name: &str, shape: &[usize]) -> PyResult<()> {
    if let Some(i) = values.iter().position(|v| !v.is_finite()) {
        let index = if shape.len() == 1 {
            format!("{name}[{i}]")
        } else {
            let mut rest = i;
            let mut idx = vec![0; shape.len()];
            for (k, &n) in shape.iter().enumerate().rev() {
                idx[k] = rest % n;
                rest /= n;
            }
            format!(
                "{name}[{}]",
                idx.iter().map(usize::to_string).collect::<Vec<_>>().join(", ")
            )
        };
        return Err(value_error(&index, format!("must be finite, got {}", values[i])));
    }
    Ok(())
}

/// The argument `name` as a vector of `N` finite numbers.
pub fn vector<const N: usize>(obj: &Bound<'_, PyAny>, name: &str) -> PyResult<Vector<N>> {
    Ok(Vector::<N>::from_column_slice(&array_of(obj, name, &[N])?))
}

/// The argument `name` as a runtime-sized vector of `n` finite numbers.
pub fn vector_dyn(obj: &Bound<'_, PyAny>, name: &str, n: usize) -> PyResult<VectorOf<Dyn>> {
    Ok(VectorOf::<Dyn>::from_vec(array_of(obj, name, &[n])?))
}

/// Runtime-sized vectors, each of `width` entries, as the rows of a 2-D numpy array.
pub fn rows_dyn<'py>(py: Python<'py>, vs: &[VectorOf<Dyn>], width: usize) -> Bound<'py, PyArray2<f64>> {
    Array2::from_shape_fn((vs.len(), width), |(i, j)| vs[i][j]).into_pyarray(py)
}

/// Runtime-sized `rows x columns` matrices stacked along the first axis of a 3-D numpy array.
pub fn stack_dyn<'py>(
    py: Python<'py>,
    ms: &[MatrixOf<Dyn, Dyn>],
    rows: usize,
    columns: usize,
) -> Bound<'py, PyArray3<f64>> {
    Array3::from_shape_fn((ms.len(), rows, columns), |(k, i, j)| ms[k][(i, j)]).into_pyarray(py)
}

/// A vector as a 1-D numpy array.
pub fn array1<'py, const N: usize>(py: Python<'py>, v: &Vector<N>) -> Bound<'py, PyArray1<f64>> {
    PyArray1::from_slice(py, v.as_slice())
}

/// A matrix as a 2-D numpy array (row-major, as numpy indexes it).
pub fn array2<'py, const R: usize, const C: usize>(
    py: Python<'py>,
    m: &Matrix<R, C>,
) -> Bound<'py, PyArray2<f64>> {
    Array2::from_shape_fn((R, C), |(i, j)| m[(i, j)]).into_pyarray(py)
}

/// Vectors as the rows of a 2-D numpy array (`len x N`).
pub fn rows<'py, const N: usize>(py: Python<'py>, vs: &[Vector<N>]) -> Bound<'py, PyArray2<f64>> {
    Array2::from_shape_fn((vs.len(), N), |(i, j)| vs[i][j]).into_pyarray(py)
}

/// Matrices stacked along the first axis of a 3-D numpy array (`len x R x C`).
pub fn stack<'py, const R: usize, const C: usize>(
    py: Python<'py>,
    ms: &[Matrix<R, C>],
) -> Bound<'py, PyArray3<f64>> {
    Array3::from_shape_fn((ms.len(), R, C), |(k, i, j)| ms[k][(i, j)]).into_pyarray(py)
}

/// Numbers as a 1-D numpy array.
pub fn floats<'py>(py: Python<'py>, v: &[f64]) -> Bound<'py, PyArray1<f64>> {
    PyArray1::from_slice(py, v)
}

/// Counts as a 1-D numpy array of int64.
pub fn counts<'py>(py: Python<'py>, v: &[usize]) -> Bound<'py, PyArray1<i64>> {
    Array1::from_iter(v.iter().map(|&n| i64::try_from(n).unwrap_or(i64::MAX))).into_pyarray(py)
}

/// A Python value given as the setting `path` as JSON: `None`, booleans, integers, finite
/// floats, strings, lists and tuples, dictionaries with string keys, and numpy arrays and
/// scalars (through their `tolist`).
pub fn to_json(obj: &Bound<'_, PyAny>, path: &str) -> PyResult<Value> {
    if obj.is_none() {
        return Ok(Value::Null);
    }
    if let Ok(b) = obj.cast::<PyBool>() {
        return Ok(Value::Bool(b.is_true()));
    }
    if obj.is_instance_of::<PyInt>() {
        if let Ok(v) = obj.extract::<i64>() {
            return Ok(Value::from(v));
        }
        if let Ok(v) = obj.extract::<u64>() {
            return Ok(Value::from(v));
        }
        return Err(value_error(path, "integer out of range"));
    }
    if let Ok(f) = obj.cast::<PyFloat>() {
        let v = f.value();
        return serde_json::Number::from_f64(v)
            .map(Value::Number)
            .ok_or_else(|| value_error(path, format!("must be finite, got {v}")));
    }
    if let Ok(s) = obj.cast::<PyString>() {
        return Ok(Value::String(s.to_str()?.to_owned()));
    }
    if let Ok(d) = obj.cast::<PyDict>() {
        let mut map = Map::new();
        for (k, v) in d.iter() {
            let key: String = k
                .extract()
                .map_err(|_| PyTypeError::new_err(format!("{path}: every key must be a string")))?;
            let sub = if path.is_empty() {
                key.clone()
            } else {
                format!("{path}.{key}")
            };
            map.insert(key, to_json(&v, &sub)?);
        }
        return Ok(Value::Object(map));
    }
    if obj.is_instance_of::<PyList>() || obj.is_instance_of::<PyTuple>() {
        let mut out = Vec::new();
        for (i, v) in obj.try_iter()?.enumerate() {
            out.push(to_json(&v?, &format!("{path}[{i}]"))?);
        }
        return Ok(Value::Array(out));
    }
    if obj.hasattr("tolist")? && obj.hasattr("dtype")? {
        return to_json(&obj.call_method0("tolist")?, path);
    }
    Err(PyTypeError::new_err(format!(
        "{path}: a {} cannot be a setting (numbers, strings, booleans, None, lists and dicts can)",
        obj.get_type().name()?
    )))
}

/// JSON as Python values (`dict`, `list`, `float`, `int`, `str`, `bool`, `None`).
pub fn from_json<'py>(py: Python<'py>, v: &Value) -> PyResult<Bound<'py, PyAny>> {
    Ok(match v {
        Value::Null => py.None().into_bound(py),
        Value::Bool(b) => PyBool::new(py, *b).to_owned().into_any(),
        Value::Number(n) => {
            if let Some(i) = n.as_i64() {
                i.into_pyobject(py)?.into_any()
            } else if let Some(u) = n.as_u64() {
                u.into_pyobject(py)?.into_any()
            } else {
                n.as_f64().unwrap_or(f64::NAN).into_pyobject(py)?.into_any()
            }
        }
        Value::String(s) => PyString::new(py, s).into_any(),
        Value::Array(a) => {
            let list = PyList::empty(py);
            for e in a {
                list.append(from_json(py, e)?)?;
            }
            list.into_any()
        }
        Value::Object(m) => {
            let dict = PyDict::new(py);
            for (k, e) in m {
                dict.set_item(k, from_json(py, e)?)?;
            }
            dict.into_any()
        }
    })
}

/// Any serialisable value as Python values ([`from_json`]).
pub fn to_python<'py, T: Serialize>(py: Python<'py>, value: &T) -> PyResult<Bound<'py, PyAny>> {
    let v = serde_json::to_value(value).map_err(|e| PyRuntimeError::new_err(e.to_string()))?;
    from_json(py, &v)
}

/// `base` with the keyword settings `kwargs` put in place of its fields: an unknown key, or a
/// value its field does not accept, is a `ValueError` naming the key (`what` names the object
/// in the message).
pub fn with_settings<T: Serialize + DeserializeOwned>(
    base: &T,
    kwargs: Option<&Bound<'_, PyDict>>,
    what: &str,
) -> PyResult<T> {
    let Some(kwargs) = kwargs else {
        return serde_json::from_value(serde_json::to_value(base).map_err(runtime)?).map_err(runtime);
    };
    let Value::Object(base) = serde_json::to_value(base).map_err(runtime)? else {
        return Err(PyRuntimeError::new_err(format!(
            "{what}: settings are not a JSON object"
        )));
    };
    let mut merged = base.clone();
    let mut given = Vec::new();
    for (k, v) in kwargs.iter() {
        let key: String = k.extract()?;
        if !base.contains_key(&key) {
            let known: Vec<&str> = base.keys().map(String::as_str).collect();
            return Err(value_error(
                &key,
                format!("unknown setting of {what}; the settings are {}", known.join(", ")),
            ));
        }
        let value = to_json(&v, &key)?;
        merged.insert(key.clone(), value.clone());
        given.push((key, value));
    }
    serde_json::from_value(Value::Object(merged)).map_err(|e| {
        // Name the setting that was refused: the first one refused on its own.
        for (key, value) in &given {
            let mut one = base.clone();
            one.insert(key.clone(), value.clone());
            if let Err(e) = serde_json::from_value::<T>(Value::Object(one)) {
                // The library's own message already names the field.
                let text = e.to_string();
                let own = format!("invalid value for `{key}`: ");
                return value_error(key, text.strip_prefix(&own).unwrap_or(&text));
            }
        }
        value_error(what, e)
    })
}

fn runtime(e: impl std::fmt::Display) -> PyErr {
    PyRuntimeError::new_err(e.to_string())
}
