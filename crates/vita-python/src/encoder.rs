//! `vita.Encoder`: a frozen CLIP encoder (an exported folder) embedding frames and texts.

use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};

use numpy::{PyArray1, PyArray2, PyArrayMethods};
use pyo3::prelude::*;
use vita_core::{Encoder, Precision};

use crate::convert::{self, IntoPy};

/// The encoder shared by an `Encoder` and the `Method`s loaded with it.
#[derive(Clone)]
pub struct SharedEncoder {
    pub encoder: Arc<Mutex<Encoder>>,
    pub dir: PathBuf,
    pub hash: String,
}

impl SharedEncoder {
    /// Loads the exported encoder in `dir`.
    pub fn load(
        py: Python<'_>,
        dir: &Path,
        device: &str,
        precision: Option<&str>,
    ) -> PyResult<SharedEncoder> {
        let device = convert::device(device)?;
        let precision = match precision {
            None => Precision::default(),
            Some(text) => text
                .parse::<Precision>()
                .map_err(|e| convert::invalid("precision", e))?,
        };
        let dir = dir.to_path_buf();
        py.detach(|| {
            let encoder = Encoder::load_precision(&dir, device, precision)?;
            let hash = vita_core::crates::artifacts::encoder_dir_hash(&dir)?;
            Ok(SharedEncoder {
                encoder: Arc::new(Mutex::new(encoder)),
                dir,
                hash,
            })
        })
        .py()
    }

    /// The embeddings `[T, D]` of `T` frames of `H × W × 3` bytes, preprocessed as the
    /// encoder's own (`vita encode`).
    pub fn embed_frames(
        &self,
        py: Python<'_>,
        bytes: &[u8],
        (height, width): (usize, usize),
        batch: usize,
    ) -> PyResult<Vec<f32>> {
        py.detach(|| {
            let encoder = self.encoder.lock().expect("not poisoned");
            vita_encoder_check(&encoder, width, height)?;
            let pixels = encoder.preprocess_rgb(bytes, height, width);
            Ok(encoder.encode_preprocessed(&pixels, batch.max(1))?)
        })
        .py()
    }

    /// The text embedding `[D]` of `task` (refused when blank).
    pub fn embed_text(&self, py: Python<'_>, task: &str) -> PyResult<Vec<f32>> {
        vita_core::check_task(task).py()?;
        py.detach(|| {
            Ok(self
                .encoder
                .lock()
                .expect("not poisoned")
                .encode_text(task)?)
        })
        .py()
    }
}

/// The frame size against the encoder's pixel limit (the rule of every frame source).
fn vita_encoder_check(encoder: &Encoder, width: usize, height: usize) -> vita_core::Result<()> {
    vita_core::crates::encoder::check_frame_size(width as u64, height as u64, encoder.max_pixels())
        .map_err(|why| vita_core::Error::invalid("frames", format!("frames of {why}")))
}

/// A frozen CLIP encoder exported by `scripts/export_openclip.py` (or shipped, like
/// `encoders/vita-synth-clip`): `Encoder.load(dir)`, then `encode_images` and `encode_text`.
#[pyclass(name = "Encoder", module = "vita", frozen)]
pub struct PyEncoder {
    pub shared: SharedEncoder,
    embed_dim: usize,
}

#[pymethods]
impl PyEncoder {
    /// Loads the encoder exported in `dir` on `device` (`cpu`, `cuda`, `cuda:N`), in
    /// `precision` (`fp32` by default; `int8`, `bf16`, `fp16` where the folder has them).
    #[staticmethod]
    #[pyo3(signature = (dir, *, device = "cpu", precision = None))]
    fn load(
        py: Python<'_>,
        dir: PathBuf,
        device: &str,
        precision: Option<&str>,
    ) -> PyResult<PyEncoder> {
        let shared = SharedEncoder::load(py, &dir, device, precision)?;
        let embed_dim = shared.encoder.lock().expect("not poisoned").embed_dim();
        Ok(PyEncoder { shared, embed_dim })
    }

    /// Embeds RGB frames: one `H × W × 3` uint8 array, a list of them, a `[T, H, W, 3]`
    /// array or a uint8 torch tensor → float32 `[T, D]`, L2-normalized rows.
    #[pyo3(signature = (frames, *, batch = 32))]
    fn encode_images<'py>(
        &self,
        py: Python<'py>,
        frames: &Bound<'py, PyAny>,
        batch: usize,
    ) -> PyResult<Bound<'py, PyArray2<f32>>> {
        let (bytes, t, h, w) = convert::frames(frames)?;
        let embeds = self.shared.embed_frames(py, &bytes, (h, w), batch)?;
        rows(py, embeds, t)
    }

    /// Embeds task texts: a string → float32 `[D]`, a list of strings → `[B, D]`.
    fn encode_text<'py>(
        &self,
        py: Python<'py>,
        texts: &Bound<'py, PyAny>,
    ) -> PyResult<Bound<'py, PyAny>> {
        if let Ok(text) = texts.extract::<String>() {
            let embeds = self.shared.embed_text(py, &text)?;
            return Ok(PyArray1::from_vec(py, embeds).into_any());
        }
        let texts: Vec<String> = texts
            .extract()
            .map_err(|_| convert::invalid("texts", "expected a string or a list of strings"))?;
        let mut all = Vec::with_capacity(texts.len() * self.embed_dim);
        for text in &texts {
            all.extend(self.shared.embed_text(py, text)?);
        }
        Ok(rows(py, all, texts.len())?.into_any())
    }

    /// The width `D` of the embeddings.
    #[getter]
    fn embed_dim(&self) -> usize {
        self.embed_dim
    }

    /// The folder it was loaded from.
    #[getter]
    fn dir(&self) -> PathBuf {
        self.shared.dir.clone()
    }

    /// The hash of its `encoder.json` (what a store's and a checkpoint's `encoder_hash` hold).
    #[getter]
    fn hash(&self) -> String {
        self.shared.hash.clone()
    }

    fn __repr__(&self) -> String {
        format!(
            "Encoder({:?}, embed_dim={})",
            self.shared.dir.display().to_string(),
            self.embed_dim
        )
    }
}

/// `values` as a `[t, len / t]` float32 array.
pub fn rows<'py>(
    py: Python<'py>,
    values: Vec<f32>,
    t: usize,
) -> PyResult<Bound<'py, PyArray2<f32>>> {
    let d = values.len() / t.max(1);
    PyArray1::from_vec(py, values).reshape([t, d])
}

/// The `.jpg` / `.jpeg` / `.png` files of `folder` in the order `vita score --frames` and
/// `vita encode` take them: natural order (`frame2` before `frame10`).
#[pyfunction]
pub fn frame_files(folder: PathBuf) -> PyResult<Vec<PathBuf>> {
    vita_core::crates::store::image_files(&folder)
        .map_err(vita_core::Error::from)
        .py()
}
