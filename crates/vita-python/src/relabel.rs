//! `relabel_arrays`: the native half of `vita.relabel` (offline-RL data in memory).

use numpy::PyArray1;
use pyo3::prelude::*;
use vita_datasets::in_memory::{relabel_arrays as relabel, ArraysPlan, StepFrames, StepTasks};
use vita_datasets::relabel::RewardKind;

use crate::convert::{self, IntoPy};
use crate::method::PyMethod;

/// `(values, rewards, provenance_json)`.
type Relabelled<'py> = (Bound<'py, PyArray1<f32>>, Bound<'py, PyArray1<f32>>, String);

/// Per-step values and rewards of an in-memory dataset: episodes cut at `ends` (`terminals
/// | timeouts`, bool `[N]`), frames (`[N, H, W, 3]` uint8) or `embeddings` (`[N, D]`
/// float32), the task as one `task`, per-step `tasks` or a `text_embedding`; `reward` is
/// `value` (`r_t = V_t`) or `delta` (`V_{t+1} − V_t`, 0 at an episode's last step).
/// → `(values, rewards, provenance_json)`, float32 `[N]` each, as `vita relabel` writes them.
#[pyfunction]
#[pyo3(signature = (method, ends, *, frames = None, embeddings = None, task = None, tasks = None, text_embedding = None, reward = "value", mode = None, inner_lr = None, inner_steps = None, window = None, batch = 32))]
#[allow(clippy::too_many_arguments)] // Python keyword arguments, each optional.
pub fn relabel_arrays<'py>(
    py: Python<'py>,
    method: &PyMethod,
    ends: Vec<bool>,
    frames: Option<&Bound<'py, PyAny>>,
    embeddings: Option<&Bound<'py, PyAny>>,
    task: Option<String>,
    tasks: Option<Vec<String>>,
    text_embedding: Option<&Bound<'py, PyAny>>,
    reward: &str,
    mode: Option<&str>,
    inner_lr: Option<f64>,
    inner_steps: Option<usize>,
    window: Option<usize>,
    batch: usize,
) -> PyResult<Relabelled<'py>> {
    let reward = match reward {
        "value" => RewardKind::Value,
        "delta" => RewardKind::Delta,
        other => {
            return Err(convert::py_err(vita_core::Error::setting(
                "reward",
                other,
                "expected value or delta",
            )))
        }
    };
    let options = crate::method::options(mode, inner_lr, inner_steps, window)?;
    let frames = Frames::of(frames, embeddings)?;
    let text = text_embedding
        .map(|t| convert::embeddings("text_embedding", t, false).map(|e| e.0))
        .transpose()?;
    let tasks = match (&task, &tasks, &text) {
        (Some(task), None, None) => {
            vita_core::check_task(task).py()?;
            StepTasks::One(task)
        }
        (None, Some(tasks), None) => StepTasks::PerStep(tasks),
        (None, None, Some(text)) => StepTasks::Embedding(text),
        _ => {
            return Err(convert::invalid(
                "task",
                "give exactly one of `task`, `tasks` (one per step) and `text_embedding`",
            ))
        }
    };
    let (core, encoder) = method.parts();
    let plan = ArraysPlan {
        ends: &ends,
        frames: frames.view(),
        tasks,
        reward,
        options: &options,
        batch,
    };
    let out = py
        .detach(|| {
            let method = core.lock().expect("not poisoned");
            let encoder = encoder.map(|e| e.encoder.lock().expect("not poisoned"));
            relabel(&method, encoder.as_deref(), &plan)
        })
        .py()?;
    Ok((
        PyArray1::from_vec(py, out.values),
        PyArray1::from_vec(py, out.rewards),
        out.provenance.to_string(),
    ))
}

/// The per-step frames as converted from Python: RGB bytes or embeddings.
enum Frames {
    Rgb(Vec<u8>, usize, usize),
    Embeddings(Vec<f32>, usize),
}

impl Frames {
    fn of(
        frames: Option<&Bound<'_, PyAny>>,
        embeddings: Option<&Bound<'_, PyAny>>,
    ) -> PyResult<Frames> {
        match (frames, embeddings) {
            (Some(frames), None) => {
                let (bytes, _, h, w) = convert::frames(frames)?;
                Ok(Frames::Rgb(bytes, h, w))
            }
            (None, Some(embeddings)) => {
                let (values, _, d) = convert::embeddings("embeddings", embeddings, true)?;
                Ok(Frames::Embeddings(values, d))
            }
            _ => Err(convert::invalid(
                "frames",
                "give exactly one of `frames` and `embeddings`",
            )),
        }
    }

    fn view(&self) -> StepFrames<'_> {
        match self {
            Frames::Rgb(frames, height, width) => StepFrames::Rgb {
                frames,
                height: *height,
                width: *width,
            },
            Frames::Embeddings(image, dim) => StepFrames::Embeddings { image, dim: *dim },
        }
    }
}
