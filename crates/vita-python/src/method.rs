//! `vita.Method` (any method: a checkpoint, `vlm-cl`, `vlm-rm`) and `vita.Episode` (frame by
//! frame scoring for closed-loop control).

use std::path::PathBuf;
use std::sync::{Arc, Mutex};

use numpy::{PyArray1, PyArrayMethods};
use pyo3::prelude::*;
use vita_core::{
    Episode, Method, MethodKind, MethodOptions, Mode, ScoreOptions, TrajectoryFeatures,
};

use crate::convert::{self, IntoPy};
use crate::encoder::{PyEncoder, SharedEncoder};

/// The test-time settings a call overrides (`None`: the method's own).
pub fn options(
    mode: Option<&str>,
    inner_lr: Option<f64>,
    inner_steps: Option<usize>,
    window: Option<usize>,
) -> PyResult<ScoreOptions> {
    let mode = mode
        .map(|m| m.parse::<Mode>().map_err(|e| convert::invalid("mode", e)))
        .transpose()?;
    Ok(ScoreOptions {
        mode,
        inner_lr,
        inner_steps,
        window,
    })
}

/// A method ready to score: `Method.load(checkpoint_dir | "vlm-cl" | "vlm-rm", encoder=…)`.
#[pyclass(name = "Method", module = "vita", frozen)]
pub struct PyMethod {
    method: Arc<Mutex<Method>>,
    encoder: Option<SharedEncoder>,
    kind: MethodKind,
}

impl PyMethod {
    /// The task's text embedding: `text_embedding` as given, or `task` embedded by the
    /// method's encoder.
    fn text(
        &self,
        py: Python<'_>,
        task: Option<&str>,
        text_embedding: Option<&Bound<'_, PyAny>>,
    ) -> PyResult<Vec<f32>> {
        match (task, text_embedding) {
            (_, Some(embedding)) => Ok(convert::embeddings("text_embedding", embedding, false)?.0),
            (Some(task), None) => self.encoder(py)?.embed_text(py, task),
            (None, None) => Err(convert::invalid(
                "task",
                "give the task's instruction (`task`) or its `text_embedding`",
            )),
        }
    }

    fn encoder(&self, _py: Python<'_>) -> PyResult<&SharedEncoder> {
        self.encoder.as_ref().ok_or_else(|| {
            convert::py_err(vita_core::Error::setting(
                "encoder",
                "",
                "is needed to embed frames and task texts: load the method with encoder=",
            ))
        })
    }
}

#[pymethods]
impl PyMethod {
    /// Loads a checkpoint folder (any method's, from `vita train`) or a training-free
    /// method by name (`vlm-cl`, `vlm-rm`, `clock`), on `device`. `encoder` (an `Encoder` or
    /// its folder) embeds frames and task texts; a checkpoint's must be the encoder it was
    /// trained with (checked here), and `vlm-rm` needs one for its baseline prompt.
    #[staticmethod]
    #[pyo3(signature = (spec, *, encoder = None, device = "cpu"))]
    fn load(
        py: Python<'_>,
        spec: PathBuf,
        encoder: Option<&Bound<'_, PyAny>>,
        device: &str,
    ) -> PyResult<PyMethod> {
        let encoder = match encoder {
            None => None,
            Some(e) => match e.cast::<PyEncoder>() {
                Ok(e) => Some(e.get().shared.clone()),
                Err(_) => {
                    let dir: PathBuf = e.extract().map_err(|_| {
                        convert::invalid("encoder", "expected an Encoder or its folder")
                    })?;
                    Some(SharedEncoder::load(py, &dir, device, None)?)
                }
            },
        };
        let options = MethodOptions {
            device: convert::device(device)?,
            encoder: encoder.as_ref().map(|e| e.dir.clone()),
            ..MethodOptions::default()
        };
        let spec = spec.to_string_lossy().into_owned();
        let method = py
            .detach(|| {
                let method = Method::open(&spec, &options)?;
                if let Some(e) = &encoder {
                    method.check_encoder(&e.hash)?;
                }
                Ok(method)
            })
            .py()?;
        Ok(PyMethod {
            kind: method.kind(),
            method: Arc::new(Mutex::new(method)),
            encoder,
        })
    }

    /// Per-frame values of one trajectory, as `vita score` gives them: from RGB `frames`
    /// (`[T, H, W, 3]` uint8, a list of `H × W × 3` arrays or a uint8 torch tensor; the
    /// method's encoder embeds them) or from `embeddings` (`[T, D]` float32, unit rows), for
    /// the `task` (embedded by the encoder) or its `text_embedding` (`[D]`). `mode`,
    /// `inner_lr`, `inner_steps` and `window` override the method's test-time settings.
    /// → float64 `[T]`.
    #[pyo3(signature = (frames = None, *, embeddings = None, task = None, text_embedding = None, mode = None, inner_lr = None, inner_steps = None, window = None, batch = 32))]
    #[allow(clippy::too_many_arguments)] // Python keyword arguments, each optional.
    fn score<'py>(
        &self,
        py: Python<'py>,
        frames: Option<&Bound<'py, PyAny>>,
        embeddings: Option<&Bound<'py, PyAny>>,
        task: Option<&str>,
        text_embedding: Option<&Bound<'py, PyAny>>,
        mode: Option<&str>,
        inner_lr: Option<f64>,
        inner_steps: Option<usize>,
        window: Option<usize>,
        batch: usize,
    ) -> PyResult<Bound<'py, PyArray1<f64>>> {
        let options = options(mode, inner_lr, inner_steps, window)?;
        let text = self.text(py, task, text_embedding)?;
        let (image, input) = match (frames, embeddings) {
            (Some(frames), None) => {
                let (bytes, _, h, w) = convert::frames(frames)?;
                let image = self.encoder(py)?.embed_frames(py, &bytes, (h, w), batch)?;
                (image, "frames")
            }
            (None, Some(embeddings)) => {
                let (image, _, d) = convert::embeddings("embeddings", embeddings, true)?;
                if d != text.len() {
                    return Err(convert::invalid(
                        "embeddings",
                        format!("rows of width {d}, the text embedding {}", text.len()),
                    ));
                }
                (image, "embeddings")
            }
            _ => {
                return Err(convert::invalid(
                    "frames",
                    "give exactly one of `frames` and `embeddings`",
                ))
            }
        };
        let features = TrajectoryFeatures {
            frames: image.len() / text.len(),
            dim: text.len(),
            image_embeds: image,
            text_embeds: text,
        };
        let given = input == "embeddings" || text_embedding.is_some();
        let values = py
            .detach(|| {
                if given {
                    vita_core::check_normalized(input, &features)?;
                }
                let method = self.method.lock().expect("not poisoned");
                vita_core::score_features(&method, features, input.to_string(), &options)
            })
            .py()?
            .values;
        Ok(PyArray1::from_vec(py, values))
    }

    /// Starts an episode for closed-loop control: `step` gives each new frame's value from
    /// what the method remembers of the frames before (VITA's fast weights), equal to
    /// `score` on the same frames. The task as in `score`.
    #[pyo3(signature = (task = None, *, text_embedding = None, mode = None, inner_lr = None, inner_steps = None, window = None))]
    #[allow(clippy::too_many_arguments)] // Python keyword arguments, each optional.
    fn start_episode(
        &self,
        py: Python<'_>,
        task: Option<&str>,
        text_embedding: Option<&Bound<'_, PyAny>>,
        mode: Option<&str>,
        inner_lr: Option<f64>,
        inner_steps: Option<usize>,
        window: Option<usize>,
    ) -> PyResult<PyEpisode> {
        let options = options(mode, inner_lr, inner_steps, window)?;
        let text = self.text(py, task, text_embedding)?;
        let episode = py
            .detach(|| {
                self.method
                    .lock()
                    .expect("not poisoned")
                    .start_episode(&text, &options)
            })
            .py()?;
        Ok(PyEpisode {
            method: Arc::clone(&self.method),
            encoder: self.encoder.clone(),
            episode: Mutex::new(episode),
            text,
            options,
        })
    }

    /// The method's name: `vita`, `clip-ft`, `clip-gru`, `vlm-cl`, `vlm-rm` or `clock`.
    #[getter]
    fn name(&self) -> &'static str {
        self.kind.name()
    }

    /// The checkpoint's description (its config, training data, settings) as `vita info`
    /// prints it, as a JSON string.
    fn describe(&self, py: Python<'_>) -> String {
        py.detach(|| {
            self.method
                .lock()
                .expect("not poisoned")
                .describe()
                .to_string()
        })
    }

    /// The encoder it embeds frames and texts with, if it was given one.
    #[getter]
    fn encoder_dir(&self) -> Option<PathBuf> {
        self.encoder.as_ref().map(|e| e.dir.clone())
    }

    fn __repr__(&self) -> String {
        let checkpoint = self
            .method
            .lock()
            .expect("not poisoned")
            .checkpoint()
            .map(|p| p.display().to_string());
        match checkpoint {
            Some(dir) => format!("Method({:?}, name={:?})", dir, self.kind.name()),
            None => format!("Method({:?})", self.kind.name()),
        }
    }
}

impl PyMethod {
    /// The shared core method and encoder (for `relabel_arrays`).
    pub fn parts(&self) -> (&Arc<Mutex<Method>>, Option<&SharedEncoder>) {
        (&self.method, self.encoder.as_ref())
    }
}

/// One episode scored frame by frame (`Method.start_episode`).
#[pyclass(name = "Episode", module = "vita", frozen)]
pub struct PyEpisode {
    method: Arc<Mutex<Method>>,
    encoder: Option<SharedEncoder>,
    episode: Mutex<Episode>,
    text: Vec<f32>,
    options: ScoreOptions,
}

impl PyEpisode {
    fn step_embedding(&self, py: Python<'_>, image: &[f32]) -> PyResult<f64> {
        py.detach(|| {
            let method = self.method.lock().expect("not poisoned");
            let mut episode = self.episode.lock().expect("not poisoned");
            method.step_episode(&mut episode, image)
        })
        .py()
        .map(|step| step.value)
    }
}

#[pymethods]
impl PyEpisode {
    /// The value of the next frame: an RGB `frame` (`H × W × 3` uint8 array or tensor, embedded
    /// by the method's encoder) or its `embedding` (`[D]` float32, a unit vector). A frame that
    /// is refused leaves the episode as it was.
    #[pyo3(signature = (frame = None, *, embedding = None))]
    fn step(
        &self,
        py: Python<'_>,
        frame: Option<&Bound<'_, PyAny>>,
        embedding: Option<&Bound<'_, PyAny>>,
    ) -> PyResult<f64> {
        match (frame, embedding) {
            (None, Some(embedding)) => {
                // The common case without a copy: a contiguous float32 vector.
                if let Ok(array) = embedding.cast::<PyArray1<f32>>() {
                    if let Ok(slice) = array.readonly().as_slice() {
                        return self.step_embedding(py, slice);
                    }
                }
                let (image, t, _) = convert::embeddings("embedding", embedding, false)?;
                debug_assert_eq!(t, 1);
                self.step_embedding(py, &image)
            }
            (Some(frame), None) => {
                let (bytes, t, h, w) = convert::frames(frame)?;
                if t != 1 {
                    return Err(convert::invalid(
                        "frame",
                        format!("one frame at a time (H x W x 3), got {t}"),
                    ));
                }
                let encoder = self.encoder.as_ref().ok_or_else(|| {
                    convert::invalid(
                        "frame",
                        "the method has no encoder to embed it: load it with encoder= or step with embedding=",
                    )
                })?;
                let image = encoder.embed_frames(py, &bytes, (h, w), 1)?;
                self.step_embedding(py, &image)
            }
            _ => Err(convert::invalid(
                "frame",
                "give exactly one of `frame` and `embedding`",
            )),
        }
    }

    /// Starts the episode again from its first frame (same task and settings).
    fn reset(&self, py: Python<'_>) -> PyResult<()> {
        let fresh = py
            .detach(|| {
                self.method
                    .lock()
                    .expect("not poisoned")
                    .start_episode(&self.text, &self.options)
            })
            .py()?;
        *self.episode.lock().expect("not poisoned") = fresh;
        Ok(())
    }

    /// Frames scored so far.
    #[getter]
    fn frames(&self) -> usize {
        self.episode.lock().expect("not poisoned").frames()
    }

    /// The value of the last frame (`None` before the first).
    #[getter]
    fn last_value(&self) -> Option<f64> {
        self.episode.lock().expect("not poisoned").last_value()
    }

    /// The test-time mode it is scored in.
    #[getter]
    fn mode(&self) -> &'static str {
        self.episode.lock().expect("not poisoned").mode().name()
    }

    fn __repr__(&self) -> String {
        let episode = self.episode.lock().expect("not poisoned");
        format!(
            "Episode(method={:?}, mode={:?}, frames={})",
            episode.method().name(),
            episode.mode().name(),
            episode.frames()
        )
    }
}
