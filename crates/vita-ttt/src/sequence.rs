//! The joint input of the value head: one trajectory's `z_t = [img_t ; txt]` (sec. 3.1.1),
//! for training and for scoring.

use std::borrow::Cow;

use tch::{Device, Kind, Tensor};

use crate::config::{InnerConfig, Mode};
use crate::error::{Error, Result};
use crate::model::ValueHead;

/// One trajectory's joint features `[T, 2D]`, row-major.
#[derive(Debug, Clone, PartialEq)]
pub struct Sequence {
    /// `T · 2D` values.
    pub joint: Vec<f32>,
    /// `T`.
    pub frames: usize,
}

impl Sequence {
    /// Joins `[T, D]` image embeddings (row-major) and a `[D]` text embedding into
    /// `[T, 2D]`; a trailing partial row of `image` is dropped.
    pub fn from_embeddings(image: &[f32], text: &[f32]) -> Sequence {
        let d = text.len();
        let frames = image.len() / d.max(1);
        let mut joint = Vec::with_capacity(frames * 2 * d);
        for row in image.chunks_exact(d.max(1)).take(frames) {
            joint.extend_from_slice(row);
            joint.extend_from_slice(text);
        }
        Sequence { joint, frames }
    }

    /// [`Sequence::from_embeddings`] for input that must fit: at least one frame and
    /// `image.len()` a multiple of `text.len()`.
    pub fn checked(image: &[f32], text: &[f32]) -> Result<Sequence> {
        let d = text.len();
        if d == 0 || image.is_empty() || !image.len().is_multiple_of(d) {
            return Err(Error::Shape {
                what: "image embeddings",
                expected: format!("[T, {d}] with T >= 1 (the text embedding is {d} wide)"),
                got: vec![image.len() as i64],
            });
        }
        Ok(Sequence::from_embeddings(image, text))
    }

    /// The width `2D` of a row.
    pub fn width(&self) -> usize {
        self.joint.len() / self.frames.max(1)
    }

    /// As a batch of one, on `device`.
    ///
    /// # Shapes
    /// → `z: [1, T, 2D]` f32 and `mask: [1, T]` f32 of ones.
    pub fn to_batch(&self, device: Device) -> (Tensor, Tensor) {
        let t = self.frames as i64;
        let z = Tensor::from_slice(&self.joint)
            .view([1, t, self.width() as i64])
            .to_device(device);
        let mask = Tensor::ones([1, t], (Kind::Float, device));
        (z, mask)
    }
}

/// Training trajectories, held in memory (`[Sequence]`, `Vec<Sequence>`) or read when a
/// batch needs them (a feature store larger than memory). [`crate::train`] asks for a
/// step's trajectories by index, never for all at once.
pub trait Trajectories {
    /// How many.
    fn len(&self) -> usize;

    /// Whether there are none.
    fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Frames `T` of trajectory `i`, without reading it.
    fn frames(&self, i: usize) -> usize;

    /// Trajectory `i`.
    fn get(&self, i: usize) -> Result<Cow<'_, Sequence>>;

    /// Appends frame `t` of trajectory `i`, its `2D` values `[img_t; txt]`, to `out`
    /// (frame-level training takes single frames of many trajectories).
    fn push_row(&self, i: usize, t: usize, out: &mut Vec<f32>) -> Result<()> {
        let s = self.get(i)?;
        let w = s.width();
        out.extend_from_slice(&s.joint[t * w..(t + 1) * w]);
        Ok(())
    }
}

impl Trajectories for [Sequence] {
    fn len(&self) -> usize {
        <[Sequence]>::len(self)
    }

    fn frames(&self, i: usize) -> usize {
        self[i].frames
    }

    fn get(&self, i: usize) -> Result<Cow<'_, Sequence>> {
        Ok(Cow::Borrowed(&self[i]))
    }
}

impl Trajectories for Vec<Sequence> {
    fn len(&self) -> usize {
        self.as_slice().len()
    }

    fn frames(&self, i: usize) -> usize {
        self[i].frames
    }

    fn get(&self, i: usize) -> Result<Cow<'_, Sequence>> {
        Ok(Cow::Borrowed(&self[i]))
    }
}

/// The values of a batch of one as numbers.
///
/// # Shapes
/// `values: [1, T]` → `T` values.
pub fn batch_values(values: &Tensor) -> Result<Vec<f64>> {
    Ok(Vec::<f64>::try_from(
        values
            .flatten(0, -1)
            .to_kind(Kind::Double)
            .to_device(Device::Cpu),
    )?)
}

impl ValueHead {
    /// Per-frame values of one trajectory ([`ValueHead::score`] on a batch of one).
    pub fn score_sequence(
        &self,
        sequence: &Sequence,
        mode: Mode,
        inner: &InnerConfig,
    ) -> Result<Vec<f64>> {
        let (z, mask) = sequence.to_batch(self.device_kind().0);
        batch_values(&self.score(&z, &mask, mode, inner)?)
    }

    /// Per-frame values of one trajectory from its embeddings.
    ///
    /// # Shapes
    /// `image: [T, D]` row-major and `text: [D]` (L2-normalized, as the encoder gives them)
    /// → `T` values in (0, 1).
    pub fn score_features(
        &self,
        image: &[f32],
        text: &[f32],
        mode: Mode,
        inner: &InnerConfig,
    ) -> Result<Vec<f64>> {
        self.score_sequence(&Sequence::checked(image, text)?, mode, inner)
    }
}
