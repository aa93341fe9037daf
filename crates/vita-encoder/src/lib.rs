//! VITA's frozen encoder (paper sec. 3.1.1, appendix D; docs/METHOD.md "The encoder"): OpenCLIP towers
//! exported to TorchScript by `scripts/export_openclip.py`, with open_clip's preprocessing and
//! tokenization reproduced in Rust so that embeddings match open_clip's own pipeline.
//!
//! - [`Encoder`]: loads an encoder folder; [`Encoder::encode_images`] /
//!   [`Encoder::encode_texts`] give L2-normalized `[B, D]` f32 embeddings.
//! - [`preprocess`] / [`resize_crop`]: shortest side to the image size (bicubic,
//!   antialiased), center crop, [0, 1], mean/std.
//! - [`ClipTokenizer`] and [`clean_text`]: open_clip's cleaning, CLIP BPE, context 77, pad 0.
//! - [`load_image`] (JPEG through libjpeg-turbo, like PIL; PNG) and [`decode_video`] (ffmpeg).
//!
//! Preprocessing alone, on any image (shortest side to 224, center crop, normalized):
//!
//! ```
//! use image::{DynamicImage, RgbImage};
//!
//! let frame = DynamicImage::ImageRgb8(RgbImage::from_pixel(640, 480, image::Rgb([128, 64, 32])));
//! let mean = [0.48145466, 0.4578275, 0.40821073];
//! let std = [0.26862954, 0.26130258, 0.27577711];
//! let pixels = vita_encoder::preprocess(&frame, 224, mean, std); // 3 × 224 × 224, channel-major
//! assert_eq!(pixels.len(), 3 * 224 * 224);
//! assert!((pixels[0] - (128.0 / 255.0 - mean[0]) / std[0]).abs() < 1e-5);
//! ```
//!
//! An exported encoder folder:
//!
//! ```no_run
//! use vita_encoder::{load_image, Encoder};
//!
//! let encoder = Encoder::load("encoders/tiny".as_ref(), tch::Device::Cpu)?;
//! let frame = load_image("im_0.jpg".as_ref())?;
//! let img = encoder.encode_images(&[frame])?; // [1, D]
//! let txt = encoder.encode_texts(&["put the red block in the bowl"])?; // [1, D]
//! let cosine = (img * txt).sum(tch::Kind::Float).double_value(&[]);
//! # Ok::<(), vita_encoder::Error>(())
//! ```

mod clean;
mod config;
mod error;
mod model;
mod precision;
mod preprocess;
mod resample;
mod tokenizer;
mod video;

pub use clean::clean_text;
pub use config::{image_tower_file, read_config};
pub use error::{Error, Result};
pub use model::Encoder;
pub use precision::{choose_precision, cpu_flags, PrecisionChoice, PrecisionPick};
pub use preprocess::{
    check_frame_size, decode_image, decode_image_within, image_dimensions, load_image,
    load_image_within, preprocess, resize_crop, to_chw, DEFAULT_MAX_PIXELS, MAX_ASPECT,
};
pub use tokenizer::{ClipTokenizer, EOT_TOKEN, PAD_TOKEN, SOT_TOKEN};
pub use video::{
    decode_video, decode_video_at, ffmpeg_command, ffmpeg_problem, TIMESTAMP_TOLERANCE_S,
};
pub use vita_artifacts::{EncoderConfig, EncoderFiles, Precision, Weights, ENCODER_SCHEMA_VERSION};
