//! Python values to the core's and back: errors, devices, frames and embeddings.

use numpy::{PyArrayDyn, PyArrayMethods, PyUntypedArray, PyUntypedArrayMethods};
use pyo3::exceptions::{PyOSError, PyValueError};
use pyo3::prelude::*;
use vita_core::{Device, Error};

/// The core's error as a Python exception with the message `vita` prints: `OSError` for a
/// file that cannot be read or written, `ValueError` for everything else.
pub fn py_err(err: Error) -> PyErr {
    let message = vita_core::error_chain(&err);
    match err {
        Error::Io { .. } => PyOSError::new_err(message),
        _ => PyValueError::new_err(message),
    }
}

/// `Result<T, vita_core::Error>` → `PyResult<T>`.
pub trait IntoPy<T> {
    /// The value, or the error as a Python exception.
    fn py(self) -> PyResult<T>;
}

impl<T> IntoPy<T> for vita_core::Result<T> {
    fn py(self) -> PyResult<T> {
        self.map_err(py_err)
    }
}

/// A `ValueError` in the core's form: "`what`: reason".
pub fn invalid(what: &str, reason: impl std::fmt::Display) -> PyErr {
    py_err(Error::invalid(what, reason.to_string()))
}

/// `cpu`, `cuda` or `cuda:N` (as `vita --device`); CUDA must be available.
pub fn device(text: &str) -> PyResult<Device> {
    let device = match text {
        "cpu" => return Ok(Device::Cpu),
        "cuda" => Device::Cuda(0),
        other => match other.strip_prefix("cuda:").and_then(|n| n.parse().ok()) {
            Some(n) => Device::Cuda(n),
            None => {
                return Err(py_err(Error::setting(
                    "device",
                    text,
                    "expected cpu, cuda or cuda:N",
                )))
            }
        },
    };
    vita_core::require_device(device).py()?;
    Ok(device)
}

/// A torch tensor as a numpy array (on the CPU, detached); anything else as it is.
fn untorched<'py>(obj: &Bound<'py, PyAny>) -> PyResult<Bound<'py, PyAny>> {
    let is_tensor = obj
        .get_type()
        .module()
        .is_ok_and(|m| m.to_string_lossy().starts_with("torch"));
    if is_tensor && obj.hasattr("detach")? {
        return obj
            .call_method0("detach")?
            .call_method0("cpu")?
            .call_method0("numpy");
    }
    Ok(obj.clone())
}

/// `obj` as a C-contiguous numpy array: a list or tuple of arrays is stacked.
fn array<'py>(what: &str, obj: &Bound<'py, PyAny>) -> PyResult<Bound<'py, PyUntypedArray>> {
    let py = obj.py();
    let obj = untorched(obj)?;
    let obj = if obj.is_instance_of::<pyo3::types::PyList>()
        || obj.is_instance_of::<pyo3::types::PyTuple>()
    {
        let items = obj
            .try_iter()?
            .map(|item| untorched(&item?))
            .collect::<PyResult<Vec<_>>>()?;
        if items.is_empty() {
            return Err(invalid(what, "an empty list: give at least one"));
        }
        let numpy = py.import("numpy")?;
        numpy.call_method1("stack", (items,)).map_err(|e| {
            invalid(
                what,
                format!("cannot be stacked into one array ({e}): give arrays of one shape"),
            )
        })?
    } else {
        obj
    };
    let numpy = py.import("numpy")?;
    let contiguous = numpy.call_method1("ascontiguousarray", (obj,))?;
    contiguous.cast_into::<PyUntypedArray>().map_err(|_| {
        invalid(
            what,
            "is not an array (give a numpy array or a torch tensor)",
        )
    })
}

/// RGB frames: one `H × W × 3` uint8 array, or `T` of them (a list, a `[T, H, W, 3]` array
/// or a uint8 torch tensor). Returns the bytes, `T`, `H` and `W`.
pub fn frames(obj: &Bound<'_, PyAny>) -> PyResult<(Vec<u8>, usize, usize, usize)> {
    let what = "frames";
    let array = array(what, obj)?;
    let shape = array.shape().to_vec();
    let dtype = array.dtype().to_string();
    let Ok(bytes) = array.cast::<PyArrayDyn<u8>>() else {
        return Err(invalid(
            what,
            format!("expected uint8 RGB frames of H x W x 3, got dtype {dtype}"),
        ));
    };
    let (t, h, w) = match shape[..] {
        [h, w, 3] => (1, h, w),
        [t, h, w, 3] => (t, h, w),
        _ => {
            return Err(invalid(
                what,
                format!("expected H x W x 3 (one frame) or T x H x W x 3, got shape {shape:?}"),
            ))
        }
    };
    if t == 0 || h == 0 || w == 0 {
        return Err(invalid(what, format!("no pixels (shape {shape:?})")));
    }
    let data = bytes.readonly().as_slice()?.to_vec();
    Ok((data, t, h, w))
}

/// Embeddings as float32: `[D]` (`rows` false) or `[T, D]`. Returns the values, `T` and `D`.
pub fn embeddings(
    what: &str,
    obj: &Bound<'_, PyAny>,
    rows: bool,
) -> PyResult<(Vec<f32>, usize, usize)> {
    let array = array(what, obj)?;
    let shape = array.shape().to_vec();
    let dtype = array.dtype().to_string();
    let Ok(values) = array.cast::<PyArrayDyn<f32>>() else {
        return Err(invalid(
            what,
            format!("expected float32 embeddings, got dtype {dtype} (use .astype(numpy.float32))"),
        ));
    };
    let (t, d) = match (rows, &shape[..]) {
        (false, [d]) => (1, *d),
        (true, [t, d]) => (*t, *d),
        (true, [d]) => (1, *d),
        _ => {
            let want = if rows { "[T, D]" } else { "[D]" };
            return Err(invalid(
                what,
                format!("expected shape {want}, got {shape:?}"),
            ));
        }
    };
    if t == 0 || d == 0 {
        return Err(invalid(what, format!("no values (shape {shape:?})")));
    }
    Ok((values.readonly().as_slice()?.to_vec(), t, d))
}
