//! The frozen encoder: TorchScript image and text towers, L2-normalized embeddings (sec. 3.1.1).

use std::path::{Path, PathBuf};

use image::DynamicImage;
use tch::{CModule, Device, Kind, Tensor};

use vita_artifacts::{EncoderConfig, Precision};

use crate::config::read_config;
use crate::error::{Error, Result};
use crate::preprocess::{load_image_within, preprocess, DEFAULT_MAX_PIXELS};
use crate::tokenizer::ClipTokenizer;
use crate::video::{decode_video, decode_video_at};

/// A loaded encoder folder (see `scripts/export_openclip.py`).
#[derive(Debug)]
pub struct Encoder {
    config: EncoderConfig,
    dir: PathBuf,
    precision: Precision,
    /// The image tower's file name (of `precision`).
    image_file: String,
    image_tower: CModule,
    text_tower: CModule,
    tokenizer: ClipTokenizer,
    device: Device,
    max_pixels: u64,
}

/// The first line of a libtorch error, without tch's "Internal torch error: " prefix.
fn first_line(e: &tch::TchError) -> String {
    let text = e.to_string();
    let line = text.lines().next().unwrap_or("").trim();
    line.strip_prefix("Internal torch error: ")
        .unwrap_or(line)
        .to_string()
}

fn device_name(device: Device) -> &'static str {
    match device {
        Device::Cpu => "cpu",
        Device::Cuda(_) => "cuda",
        Device::Mps => "mps",
        Device::Vulkan => "vulkan",
    }
}

impl Encoder {
    /// Loads `dir` (its `encoder.json`, both towers and the tokenizer) onto `device`.
    ///
    /// Errors say what to run: a missing folder or `encoder.json` (export one), another
    /// schema version or a device other than the one traced on (re-export), a TorchScript
    /// file that does not load.
    pub fn load(dir: &Path, device: Device) -> Result<Self> {
        Encoder::load_precision(dir, device, Precision::Fp32)
    }

    /// [`Encoder::load`] with the image tower of `precision` (exported with
    /// `scripts/export_openclip.py --precision`); an error says how to export it when the
    /// folder lacks it.
    pub fn load_precision(dir: &Path, device: Device, precision: Precision) -> Result<Self> {
        let config = read_config(dir)?;
        let image_file = crate::config::image_tower_file(dir, &config, precision)?.to_string();
        if config.traced_device != device_name(device) {
            return Err(Error::Device {
                dir: dir.to_path_buf(),
                traced: config.traced_device.clone(),
                asked: device_name(device).to_string(),
            });
        }
        let load = |name: &str| -> Result<CModule> {
            let path = dir.join(name);
            if !path.is_file() {
                return Err(Error::MissingEncoder {
                    dir: dir.to_path_buf(),
                    missing: if name == image_file.as_str() {
                        "the image tower"
                    } else {
                        "the text tower"
                    },
                });
            }
            let mut module =
                CModule::load_on_device(&path, device).map_err(|e| Error::TorchScript {
                    path,
                    reason: first_line(&e),
                })?;
            module.set_eval();
            Ok(module)
        };
        let image_tower = load(&image_file)?;
        let text_tower = load(&config.files.text)?;
        let tokenizer_path = dir.join(&config.files.tokenizer);
        if !tokenizer_path.is_file() {
            return Err(Error::MissingEncoder {
                dir: dir.to_path_buf(),
                missing: "tokenizer.json",
            });
        }
        let tokenizer = ClipTokenizer::from_file(&tokenizer_path, config.context_length)?;
        let encoder = Encoder {
            config,
            dir: dir.to_path_buf(),
            precision,
            image_file,
            image_tower,
            text_tower,
            tokenizer,
            device,
            max_pixels: DEFAULT_MAX_PIXELS,
        };
        encoder.probe()?;
        Ok(encoder)
    }

    /// Runs both towers once on a blank input, so that an `encoder.json` that does not
    /// describe its towers (another `embed_dim` or `image_size`) fails at load, before
    /// anything is written.
    fn probe(&self) -> Result<()> {
        let s = self.config.image_size as i64;
        let blank = Tensor::zeros([1, 3, s, s], (Kind::Float, Device::Cpu));
        let check = |e: Error| match e {
            Error::Shape { what, got, .. } => Error::BadConfig {
                path: self.dir.join("encoder.json"),
                reason: format!(
                    "the towers do not match it: {what} of a blank input is {got:?}, for \
                     embed_dim {} and image_size {s}",
                    self.config.embed_dim
                ),
            },
            other => other,
        };
        let _ = self.encode_pixels(&blank).map_err(check)?;
        let _ = self.encode_texts(&["a"]).map_err(check)?;
        Ok(())
    }

    /// The most pixels a frame may have (default [`DEFAULT_MAX_PIXELS`]) in image files,
    /// encoded pictures and videos; larger ones are refused from their header, before
    /// decoding ([`crate::check_frame_size`]).
    pub fn with_max_pixels(mut self, max_pixels: u64) -> Self {
        self.max_pixels = max_pixels;
        self
    }

    /// The limit of [`Encoder::with_max_pixels`], for frames that reach the encoder as raw
    /// arrays (check them with [`crate::check_frame_size`] before reading them).
    pub fn max_pixels(&self) -> u64 {
        self.max_pixels
    }

    /// The folder's `encoder.json`.
    pub fn config(&self) -> &EncoderConfig {
        &self.config
    }

    /// Embedding width `D`.
    pub fn embed_dim(&self) -> usize {
        self.config.embed_dim
    }

    /// The image tower's precision.
    pub fn precision(&self) -> Precision {
        self.precision
    }

    /// The device the towers run on.
    pub fn device(&self) -> Device {
        self.device
    }

    /// The tokenizer.
    pub fn tokenizer(&self) -> &ClipTokenizer {
        &self.tokenizer
    }

    /// Preprocesses one image for this encoder (see [`crate::preprocess`]).
    ///
    /// # Shapes
    /// → `3 · S · S` f32 channel-major, `S` = `config().image_size`.
    pub fn preprocess(&self, image: &DynamicImage) -> Vec<f32> {
        preprocess(
            image,
            self.config.image_size as u32,
            self.config.mean.map(|m| m as f32),
            self.config.std.map(|s| s as f32),
        )
    }

    /// Preprocesses frames held in memory as `H × W × 3` RGB bytes each (a dataset's `uint8`
    /// frames array), in parallel (rayon), in order.
    ///
    /// # Shapes
    /// `frames: T · H · W · 3` u8 → `T · 3 · S · S` f32 as [`Encoder::preprocess_files`].
    ///
    /// # Panics
    /// If `frames.len()` is not a multiple of `H · W · 3`.
    pub fn preprocess_rgb(&self, frames: &[u8], height: usize, width: usize) -> Vec<f32> {
        use rayon::prelude::*;
        let size = height * width * 3;
        assert!(
            size > 0 && frames.len().is_multiple_of(size),
            "frames of {height}x{width}x3 bytes"
        );
        let out: Vec<Vec<f32>> = frames
            .par_chunks(size)
            .map(|rgb| {
                let image = image::RgbImage::from_raw(width as u32, height as u32, rgb.to_vec())
                    .expect("sized above");
                self.preprocess(&DynamicImage::ImageRgb8(image))
            })
            .collect();
        out.concat()
    }

    /// Decodes encoded pictures (PNG, JPEG bytes: a LeRobot camera of dtype `image`) in
    /// parallel and preprocesses them, in order; `source` names them in errors, with the
    /// picture's position (a damaged picture, or one over [`Encoder::with_max_pixels`]).
    ///
    /// # Shapes
    /// `images: T` → `T · 3 · S · S` f32 as [`Encoder::preprocess_files`].
    pub fn preprocess_encoded(&self, images: &[Vec<u8>], source: &Path) -> Result<Vec<f32>> {
        use rayon::prelude::*;
        let frames: Vec<Vec<f32>> = images
            .par_iter()
            .enumerate()
            .map(|(k, bytes)| {
                crate::preprocess::decode_image_within(bytes, self.max_pixels)
                    .map(|image| self.preprocess(&image))
                    .map_err(|reason| Error::Image {
                        path: source.to_path_buf(),
                        reason: format!("picture {k} of the episode: {reason}"),
                    })
            })
            .collect::<Result<_>>()?;
        Ok(frames.concat())
    }

    /// Loads and preprocesses image files in parallel (rayon), in order; the error names the
    /// first file that cannot be decoded or has more pixels than [`Encoder::with_max_pixels`]
    /// allows.
    ///
    /// # Shapes
    /// `paths: T` → `T · 3 · S · S` f32, frame-major then channel-major.
    pub fn preprocess_files(&self, paths: &[PathBuf]) -> Result<Vec<f32>> {
        use rayon::prelude::*;
        let frames: Vec<Vec<f32>> = paths
            .par_iter()
            .map(|p| load_image_within(p, self.max_pixels).map(|image| self.preprocess(&image)))
            .collect::<Result<_>>()?;
        Ok(frames.concat())
    }

    /// Decodes a video with ffmpeg ([`crate::decode_video`]: every `stride`-th frame, at most
    /// `max_frames`) and preprocesses its frames; returns the pixels and the frame count.
    ///
    /// # Shapes
    /// → `T · 3 · S · S` f32 as [`Encoder::preprocess_files`], and `T`.
    pub fn preprocess_video(
        &self,
        video: &Path,
        stride: usize,
        max_frames: Option<usize>,
    ) -> Result<(Vec<f32>, usize)> {
        let mut pixels = Vec::new();
        let frames = decode_video(video, stride, max_frames, self.max_pixels, |frame| {
            pixels.extend(self.preprocess(&DynamicImage::ImageRgb8(frame)));
            Ok(())
        })?;
        Ok((pixels, frames))
    }

    /// Decodes the frames of `video` shown at `times` (seconds, increasing; each the frame
    /// with the nearest presentation time, [`crate::decode_video_at`]) and preprocesses them.
    ///
    /// # Shapes
    /// → `times.len() · 3 · S · S` f32 as [`Encoder::preprocess_files`].
    pub fn preprocess_video_at(&self, video: &Path, times: &[f64]) -> Result<Vec<f32>> {
        let mut pixels = Vec::new();
        decode_video_at(video, times, self.max_pixels, |frame| {
            pixels.extend(self.preprocess(&DynamicImage::ImageRgb8(frame)));
            Ok(())
        })?;
        Ok(pixels)
    }

    /// Embeds preprocessed frames `batch` at a time.
    ///
    /// # Shapes
    /// `pixels: T · 3 · S · S` f32 (as [`Encoder::preprocess_files`]) → `T · D` f32,
    /// row-major `[T, D]`, L2-normalized rows.
    pub fn encode_preprocessed(&self, pixels: &[f32], batch: usize) -> Result<Vec<f32>> {
        let s = self.config.image_size as i64;
        let per_frame = (3 * s * s) as usize;
        if !pixels.len().is_multiple_of(per_frame) {
            return Err(Error::Shape {
                what: "pixels",
                expected: format!("a multiple of 3·{s}·{s} values"),
                got: vec![pixels.len() as i64],
            });
        }
        let mut out = Vec::with_capacity(pixels.len() / per_frame * self.config.embed_dim);
        for chunk in pixels.chunks(per_frame * batch.max(1)) {
            let n = (chunk.len() / per_frame) as i64;
            let embeds = self.encode_pixels(&Tensor::from_slice(chunk).view([n, 3, s, s]))?;
            out.extend(Vec::<f32>::try_from(embeds.flatten(0, -1))?);
        }
        Ok(out)
    }

    /// Embeds preprocessed images.
    ///
    /// # Shapes
    /// `pixels: [B, 3, S, S]` f32 (any device) → `[B, D]` f32 on the CPU, L2-normalized.
    pub fn encode_pixels(&self, pixels: &Tensor) -> Result<Tensor> {
        let s = self.config.image_size as i64;
        let size = pixels.size();
        if size.len() != 4 || size[1..] != [3, s, s] {
            return Err(Error::Shape {
                what: "pixels",
                expected: format!("[B, 3, {s}, {s}]"),
                got: size,
            });
        }
        let input = pixels.to_device(self.device).to_kind(Kind::Float);
        self.run(&self.image_tower, &input, &self.image_file)
    }

    /// Embeds images: preprocessing, then the image tower, in one batch.
    ///
    /// # Shapes
    /// `images: B` → `[B, D]` f32 on the CPU, L2-normalized.
    pub fn encode_images(&self, images: &[DynamicImage]) -> Result<Tensor> {
        let s = self.config.image_size as i64;
        let mut flat = Vec::with_capacity(images.len() * (3 * s * s) as usize);
        for image in images {
            flat.extend(self.preprocess(image));
        }
        let pixels = Tensor::from_slice(&flat).view([images.len() as i64, 3, s, s]);
        self.encode_pixels(&pixels)
    }

    /// Embeds one task text: `[D]` f32, L2-normalized (what a store's `text_embeds` holds).
    pub fn encode_text(&self, text: &str) -> Result<Vec<f32>> {
        Ok(Vec::<f32>::try_from(
            self.encode_texts(&[text])?.flatten(0, -1),
        )?)
    }

    /// Embeds task texts (tokenized as `open_clip.tokenize`).
    ///
    /// # Shapes
    /// `texts: B` → `[B, D]` f32 on the CPU, L2-normalized.
    pub fn encode_texts(&self, texts: &[&str]) -> Result<Tensor> {
        let tokens = self.tokenizer.encode_batch(texts)?.to_device(self.device);
        self.run(&self.text_tower, &tokens, &self.config.files.text)
    }

    fn run(&self, tower: &CModule, input: &Tensor, file: &str) -> Result<Tensor> {
        let path = || self.dir.join(file);
        let out = tch::no_grad(|| tower.forward_ts(&[input])).map_err(|e| Error::TorchScript {
            path: path(),
            reason: first_line(&e),
        })?;
        let (b, d) = (input.size()[0], self.config.embed_dim as i64);
        if out.size() != [b, d] {
            return Err(Error::Shape {
                what: "tower output",
                expected: format!("[{b}, {d}] (embed_dim of encoder.json)"),
                got: out.size(),
            });
        }
        // Normalized in f32 whatever the tower's precision, so every row is a unit vector to
        // f32 rounding (the rule every reader of embeddings checks).
        let out = out.to_kind(Kind::Float);
        let norm = out.f_norm_scalaropt_dim(2, [-1].as_slice(), true)?;
        Ok((out / norm.clamp_min(1e-12)).to_device(Device::Cpu))
    }
}
