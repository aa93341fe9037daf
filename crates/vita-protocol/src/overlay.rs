//! Videos of a scored trajectory: its frames with the value curve under them (feature
//! `plot`).
//!
//! [`load_frames`] gives the frames a [`FeatureSource`] scores (same files or video frames,
//! order, stride and limit, as RGB at their own size); [`overlay_video`] turns them and their
//! values into a video: each frame scaled up to at least [`MIN_WIDTH`] pixels wide, and
//! under it a panel with the whole value curve drawn faintly, the curve up to the frame
//! solidly, a marker at the frame and `label  t = k  value = 0.xxxx`. The panel is drawn
//! with plotters and the bundled font; ffmpeg encodes the frames (H.264 where it has
//! libx264, else MPEG-4 part 2) into a temporary file beside the output, renamed when
//! complete.
//!
//! ```no_run
//! use vita_core::{FeatureSource, Method, MethodKind, MethodOptions, ScoreOptions};
//!
//! let source = FeatureSource::Encode {
//!     input: vita_core::FrameInput::Folder("episode/frames".into()),
//!     task: "put the spoon in the pot".into(),
//!     encoder: "encoders/vit-b-32".into(),
//!     stride: 1,
//!     max_frames: None,
//!     max_pixels: vita_core::DEFAULT_MAX_PIXELS,
//! };
//! let method = Method::training_free(MethodKind::VlmCl, &MethodOptions::default())?;
//! let scored =
//!     vita_core::score_trajectory(&method, &source, &ScoreOptions::default(), vita_core::Device::Cpu)?;
//! // The frames that were scored, their values, the method's name as the label.
//! let frames = vita_protocol::overlay::load_frames(&source)?;
//! let out = std::path::Path::new("episode.mp4");
//! vita_protocol::overlay::overlay_video(out, &frames, &scored.values, scored.method, 10.0)?;
//! // The same in one call.
//! vita_protocol::overlay::overlay_scored(out, &source, &scored, 10.0)?;
//! # Ok::<(), vita_core::Error>(())
//! ```

use std::io::{Read, Write};
use std::path::Path;
use std::process::{Command, Stdio};

use image::{imageops, RgbImage};
use plotters::prelude::*;
use rayon::prelude::*;
use vita_encoder::ffmpeg_command;

use crate::eval::plot::{frame_label, register_font, value_range, FONT_FAMILY};
use vita_core::{Error, Result};
use vita_core::{FeatureSource, FrameInput, ScoredTrajectory};

/// Frames narrower than this many pixels are scaled up to it.
pub const MIN_WIDTH: u32 = 384;

/// Height of the value panel under each frame, in pixels.
pub const PANEL_HEIGHT: u32 = 160;

/// What draws on a bitmap.
type DrawResult = std::result::Result<(), Box<dyn std::error::Error>>;

/// The frames of a trajectory exactly as [`FeatureSource::load`] scores them, as RGB at
/// their own size: a folder's `.jpg`/`.jpeg`/`.png` files in natural order or a video's
/// frames (decoded by ffmpeg), every `stride`-th from the first, at most `max_frames`.
///
/// Features (a safetensors file or a store) have no frames: an error.
pub fn load_frames(source: &FeatureSource) -> Result<Vec<RgbImage>> {
    let FeatureSource::Encode {
        input,
        stride,
        max_frames,
        max_pixels,
        ..
    } = source
    else {
        return Err(Error::invalid(
            "the trajectory's frames",
            "features (a safetensors file or a store) hold no frames; give a folder of frames or a video",
        ));
    };
    let dir = match input {
        FrameInput::Folder(dir) => dir,
        FrameInput::Video(video) => {
            let mut frames = Vec::new();
            vita_encoder::decode_video(video, *stride, *max_frames, *max_pixels, |frame| {
                frames.push(frame);
                Ok(())
            })?;
            return Ok(frames);
        }
    };
    let files = vita_store::image_files(dir)?;
    if files.is_empty() {
        return Err(Error::invalid(dir.display(), "no .jpg/.jpeg/.png frames"));
    }
    vita_store::select_frames(files, *stride, *max_frames)
        .par_iter()
        .map(|file| Ok(vita_encoder::load_image_within(file, *max_pixels)?.to_rgb8()))
        .collect()
}

/// [`overlay_video`] of a trajectory `scored` from `source` (a folder of frames or a video):
/// its frames as [`load_frames`] gives them, its values, labelled with its method's name.
pub fn overlay_scored(
    out: &Path,
    source: &FeatureSource,
    scored: &ScoredTrajectory,
    fps: f64,
) -> Result<()> {
    let frames = load_frames(source)?;
    overlay_video(out, &frames, &scored.values, scored.method, fps)
}

/// The size a `width × height` frame is shown at: at least [`MIN_WIDTH`] wide, its aspect
/// kept, both sides even (as yuv420p needs).
pub fn shown_size(width: u32, height: u32) -> (u32, u32) {
    let even = |x: u32| x + x % 2;
    let w = even(width.max(MIN_WIDTH));
    let h = (height as f64 * w as f64 / width.max(1) as f64).round() as u32;
    (w, even(h.max(2)))
}

/// Containers the video may be written as (by the extension of its file).
const CONTAINERS: [&str; 4] = ["mp4", "mkv", "mov", "avi"];

/// Writes the video `out` (`.mp4`, `.mkv`, `.mov` or `.avi`) of `frames` at `fps` frames per
/// second: frame `t` scaled up to the size [`shown_size`] gives, and under it a
/// [`PANEL_HEIGHT`] panel with `values` (one per frame; the value axis [0, 1] widened to
/// hold every value): the whole curve faint, the curve up to `t` solid, a marker at `t`
/// and `label  t = k  value = 0.xxxx`. The video is `W × (H + PANEL_HEIGHT)` for the shown
/// size `W × H`, one video frame per frame.
///
/// ffmpeg (`$VITA_FFMPEG`, else `ffmpeg` on the PATH) encodes raw RGB frames from a pipe
/// with libx264 (yuv420p), or MPEG-4 part 2 where it lacks libx264, into a temporary file
/// beside `out`, renamed to `out` when complete; on failure the temporary file is removed
/// and the error names `out` with ffmpeg's last messages. Frames of different sizes, a
/// value count other than the frame count, no frames and an `fps` that is not a positive
/// number are errors.
pub fn overlay_video(
    out: &Path,
    frames: &[RgbImage],
    values: &[f64],
    label: &str,
    fps: f64,
) -> Result<()> {
    let (w, h) = check(out, frames, values, fps)?;
    let dir = out
        .parent()
        .filter(|p| !p.as_os_str().is_empty())
        .unwrap_or(Path::new("."));
    std::fs::create_dir_all(dir).map_err(vita_core::io(dir))?;
    let ffmpeg = ffmpeg_command();
    let codec = video_codec(&ffmpeg, out)?;
    register_font();
    let video = Video {
        frames,
        values,
        label,
        shown: (w, h),
        range: value_range(values.iter().copied()),
    };
    let mut failure = None;
    let written = vita_artifacts::write_atomic_with(out, |tmp| {
        video.encode(&ffmpeg, codec, fps, tmp).map_err(|reason| {
            failure = Some(reason);
            std::io::Error::other("ffmpeg failed")
        })
    });
    match (written, failure) {
        (_, Some(reason)) => Err(Error::invalid(out.display(), reason)),
        (result, None) => Ok(result?),
    }
}

/// The shown size of `frames` once the input is found usable.
fn check(out: &Path, frames: &[RgbImage], values: &[f64], fps: f64) -> Result<(u32, u32)> {
    let ext = out
        .extension()
        .and_then(|e| e.to_str())
        .unwrap_or("")
        .to_ascii_lowercase();
    if !CONTAINERS.contains(&ext.as_str()) {
        return Err(Error::setting(
            "overlay",
            out.display(),
            "name a .mp4, .mkv, .mov or .avi file",
        ));
    }
    if !(fps.is_finite() && fps > 0.0) {
        return Err(Error::setting(
            "overlay_fps",
            fps,
            "must be a positive number of frames per second",
        ));
    }
    let bad = |reason: String| Error::invalid(out.display(), reason);
    let Some(first) = frames.first() else {
        return Err(bad("no frames to show".to_string()));
    };
    if values.len() != frames.len() {
        return Err(bad(format!(
            "{} values for {} frames; give one value per frame",
            values.len(),
            frames.len()
        )));
    }
    let size = first.dimensions();
    if size.0 == 0 || size.1 == 0 {
        return Err(bad("the frames have no pixels".to_string()));
    }
    if let Some(t) = frames.iter().position(|f| f.dimensions() != size) {
        let (a, b) = frames[t].dimensions();
        return Err(bad(format!(
            "frame {t} is {a}×{b} but frame 0 is {}×{}; the frames of one video must share a size",
            size.0, size.1
        )));
    }
    Ok(shown_size(size.0, size.1))
}

/// `libx264` if `ffmpeg` has it, else `mpeg4`.
fn video_codec(ffmpeg: &Path, out: &Path) -> Result<&'static str> {
    let listed = Command::new(ffmpeg)
        .args(["-hide_banner", "-encoders"])
        .stdin(Stdio::null())
        .stderr(Stdio::null())
        .output()
        .map_err(|e| Error::invalid(out.display(), cannot_run(ffmpeg, &e)))?;
    let text = String::from_utf8_lossy(&listed.stdout);
    let has_x264 = text
        .lines()
        .any(|l| l.split_whitespace().nth(1) == Some("libx264"));
    Ok(if has_x264 { "libx264" } else { "mpeg4" })
}

fn cannot_run(ffmpeg: &Path, e: &std::io::Error) -> String {
    format!(
        "cannot run {} ({e}); install ffmpeg (e.g. apt-get install ffmpeg) or set VITA_FFMPEG",
        ffmpeg.display()
    )
}

/// A video to encode.
struct Video<'a> {
    frames: &'a [RgbImage],
    values: &'a [f64],
    label: &'a str,
    /// The size frames are shown at.
    shown: (u32, u32),
    /// The value axis.
    range: (f64, f64),
}

impl Video<'_> {
    /// Pipes every frame through `ffmpeg` into `tmp`; the error is what to tell.
    fn encode(
        &self,
        ffmpeg: &Path,
        codec: &str,
        fps: f64,
        tmp: &Path,
    ) -> std::result::Result<(), String> {
        let (w, h) = (self.shown.0, self.shown.1 + PANEL_HEIGHT);
        let quality: &[&str] = match codec {
            "libx264" => &["-preset", "medium", "-crf", "20"],
            _ => &["-q:v", "3"],
        };
        let mut child = Command::new(ffmpeg)
            .args(["-hide_banner", "-loglevel", "error", "-y"])
            .args(["-f", "rawvideo", "-pix_fmt", "rgb24"])
            .args([
                "-s",
                &format!("{w}x{h}"),
                "-r",
                &format!("{fps}"),
                "-i",
                "-",
            ])
            .args(["-c:v", codec, "-pix_fmt", "yuv420p"])
            .args(quality)
            .arg(tmp)
            .stdin(Stdio::piped())
            .stdout(Stdio::null())
            .stderr(Stdio::piped())
            .spawn()
            .map_err(|e| cannot_run(ffmpeg, &e))?;
        // Read ffmpeg's messages as they come, so that it never blocks on a full pipe.
        let mut stderr = child.stderr.take().expect("piped stderr");
        let messages = std::thread::spawn(move || {
            let mut text = String::new();
            let _ = stderr.read_to_string(&mut text);
            text
        });
        let mut stdin = child.stdin.take().expect("piped stdin");
        let mut canvas = vec![0u8; w as usize * h as usize * 3];
        let mut drawn = Ok(());
        for t in 0..self.frames.len() {
            if let Err(e) = self.draw(&mut canvas, t) {
                drawn = Err(format!("cannot draw frame {t}: {e}"));
                break;
            }
            // A write fails when ffmpeg has quit; its messages say why.
            if stdin.write_all(&canvas).is_err() {
                break;
            }
        }
        drop(stdin);
        if drawn.is_err() {
            let _ = child.kill();
        }
        let status = child.wait();
        let messages = messages.join().unwrap_or_default();
        drawn?;
        match status {
            Ok(s) if s.success() => Ok(()),
            Ok(s) => Err(format!(
                "ffmpeg ({}, {codec}) could not write the video ({s}): {}",
                ffmpeg.display(),
                last_lines(&messages, 3)
            )),
            Err(e) => Err(format!("waiting for ffmpeg: {e}")),
        }
    }

    /// Draws video frame `t` into `canvas` (RGB, the shown frame over the panel).
    fn draw(&self, canvas: &mut [u8], t: usize) -> DrawResult {
        let (w, h) = self.shown;
        let frame = &self.frames[t];
        let top = w as usize * h as usize * 3;
        if frame.dimensions() == (w, h) {
            canvas[..top].copy_from_slice(frame.as_raw());
        } else {
            let scaled = imageops::resize(frame, w, h, imageops::FilterType::Triangle);
            canvas[..top].copy_from_slice(scaled.as_raw());
        }
        let root =
            BitMapBackend::with_buffer(&mut canvas[top..], (w, PANEL_HEIGHT)).into_drawing_area();
        self.panel(&root, t)?;
        root.present()?;
        Ok(())
    }

    /// The value panel of frame `t`.
    fn panel(
        &self,
        root: &DrawingArea<BitMapBackend, plotters::coord::Shift>,
        t: usize,
    ) -> DrawResult {
        root.fill(&WHITE)?;
        let value = self.values[t];
        let text = format!("{}  t = {t}  value = {value:.4}", self.label);
        let font = (FONT_FAMILY, 16).into_font().color(&BLACK);
        root.draw(&Text::new(text, (10, 6), font))?;
        let (lo, hi) = self.range;
        let last = (self.values.len().max(2) - 1) as f64;
        let mut chart = ChartBuilder::on(root)
            .margin(8)
            .margin_top(30)
            .margin_right(14)
            .x_label_area_size(22)
            .y_label_area_size(38)
            .build_cartesian_2d(0f64..last, lo..hi)?;
        chart
            .configure_mesh()
            .x_labels(6)
            .y_labels(3)
            .light_line_style(BLACK.mix(0.05))
            .x_label_formatter(&frame_label)
            .label_style((FONT_FAMILY, 12))
            .draw()?;
        let color = Palette99::pick(0).to_rgba();
        let points = |n: usize| {
            self.values
                .iter()
                .take(n)
                .enumerate()
                .filter(|(_, v)| v.is_finite())
                .map(|(t, &v)| (t as f64, v))
        };
        let now = BLACK.mix(0.2).stroke_width(1);
        chart.draw_series(std::iter::once(PathElement::new(
            vec![(t as f64, lo), (t as f64, hi)],
            now,
        )))?;
        let faint = color.mix(0.3).stroke_width(2);
        chart.draw_series(LineSeries::new(points(self.values.len()), faint))?;
        chart.draw_series(LineSeries::new(points(t + 1), color.stroke_width(3)))?;
        if value.is_finite() {
            let marker = Circle::new((t as f64, value), 5, color.filled());
            chart.draw_series(std::iter::once(marker))?;
        }
        Ok(())
    }
}

/// The last `n` non-empty lines of `text`, joined by ` | ` (`no message` if none).
fn last_lines(text: &str, n: usize) -> String {
    let lines: Vec<&str> = text
        .lines()
        .map(str::trim)
        .filter(|l| !l.is_empty())
        .collect();
    if lines.is_empty() {
        return "no message".to_string();
    }
    lines[lines.len().saturating_sub(n)..].join(" | ")
}

#[cfg(test)]
mod tests {
    use super::*;

    fn frames(n: usize, w: u32, h: u32) -> Vec<RgbImage> {
        (0..n)
            .map(|t| RgbImage::from_pixel(w, h, image::Rgb([10 * t as u8, 100, 200])))
            .collect()
    }

    #[test]
    fn shown_sizes_are_wide_enough_and_even() {
        assert_eq!(shown_size(160, 120), (384, 288));
        assert_eq!(shown_size(100, 80), (384, 308));
        assert_eq!(shown_size(640, 480), (640, 480));
        assert_eq!(shown_size(641, 481), (642, 482));
        assert_eq!(shown_size(1000, 1), (1000, 2));
    }

    #[test]
    fn bad_input_is_an_error_not_a_panic() {
        let dir = tempfile::tempdir().unwrap();
        let out = dir.path().join("v.mp4");
        let ok = frames(3, 16, 12);
        let values = [0.1, 0.5, 0.9];
        let err = |out: &Path, f: &[RgbImage], v: &[f64], fps: f64| {
            overlay_video(out, f, v, "vita", fps)
                .unwrap_err()
                .to_string()
        };
        assert!(err(&out, &[], &[], 10.0).contains("no frames"));
        assert!(err(&out, &ok, &values[..2], 10.0).contains("2 values for 3 frames"));
        let mut mixed = ok.clone();
        mixed[2] = RgbImage::new(20, 12);
        let e = err(&out, &mixed, &values, 10.0);
        assert!(e.contains("frame 2 is 20×12 but frame 0 is 16×12"), "{e}");
        for fps in [0.0, -1.0, f64::NAN, f64::INFINITY] {
            assert!(err(&out, &ok, &values, fps).starts_with("overlay_fps"));
        }
        let gif = dir.path().join("v.gif");
        assert!(err(&gif, &ok, &values, 10.0).contains(".mp4, .mkv, .mov or .avi"));
        assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 0);
    }

    #[test]
    fn features_have_no_frames() {
        let source = FeatureSource::File("t.safetensors".into());
        let e = load_frames(&source).unwrap_err().to_string();
        assert!(e.contains("hold no frames"), "{e}");
    }

    #[test]
    fn the_panel_follows_the_frame() {
        register_font();
        let f = frames(5, 40, 30);
        let values = [0.0, 0.25, 0.5, 0.75, 1.0];
        let video = Video {
            frames: &f,
            values: &values,
            label: "vita",
            shown: shown_size(40, 30),
            range: value_range(values.iter().copied()),
        };
        let (w, h) = video.shown;
        let at = |t: usize| {
            let mut canvas = vec![0u8; w as usize * (h + PANEL_HEIGHT) as usize * 3];
            video.draw(&mut canvas, t).unwrap();
            canvas
        };
        let (first, last) = (at(0), at(4));
        let top = w as usize * h as usize * 3;
        // The frame is on top, scaled up: its color fills it.
        let filled = |c: &[u8], want: [u8; 3]| {
            c[..top]
                .chunks(3)
                .all(|p| p.iter().zip(want).all(|(a, b)| a.abs_diff(b) <= 1))
        };
        assert!(filled(&first, [0, 100, 200]) && filled(&last, [40, 100, 200]));
        // The panel is mostly white, and shows more of the solid curve at the last frame.
        let white = first[top..]
            .chunks(3)
            .filter(|p| *p == [255, 255, 255])
            .count();
        assert!(white * 10 > (w * PANEL_HEIGHT) as usize * 7, "{white}");
        let solid = |c: &[u8]| {
            let color = Palette99::pick(0).to_rgba();
            c[top..]
                .chunks(3)
                .filter(|p| *p == [color.0, color.1, color.2])
                .count()
        };
        assert!(solid(&last) > solid(&first) + 100);
    }

    #[test]
    fn last_lines_keep_the_end() {
        assert_eq!(last_lines("a\n\nb\nc\nd\n", 3), "b | c | d");
        assert_eq!(last_lines("", 3), "no message");
    }
}
