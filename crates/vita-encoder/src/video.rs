//! Video frames through an `ffmpeg` process: decoded to a stream of PPM images on a pipe.

use std::io::{BufRead, BufReader, Read};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};

use image::RgbImage;

use crate::error::{Error, Result};

/// The ffmpeg to run: `$VITA_FFMPEG` if set, else `ffmpeg` on the PATH.
pub fn ffmpeg_command() -> PathBuf {
    std::env::var_os("VITA_FFMPEG").map_or_else(|| PathBuf::from("ffmpeg"), PathBuf::from)
}

/// Why the ffmpeg of [`ffmpeg_command`] cannot be used (it does not start: missing, not
/// executable), with what to do; `None` when it starts. For a run over many videos, to stop at once
/// rather than fail every video the same way.
pub fn ffmpeg_problem() -> Option<String> {
    let ffmpeg = ffmpeg_command();
    let how =
        "install ffmpeg (e.g. apt-get install ffmpeg) or set VITA_FFMPEG to an ffmpeg executable";
    let from = match std::env::var_os("VITA_FFMPEG") {
        Some(_) => format!("{} (VITA_FFMPEG)", ffmpeg.display()),
        None => format!("{} (on the PATH)", ffmpeg.display()),
    };
    // Only whether it starts: what it can decode is each video's own error.
    match Command::new(&ffmpeg)
        .arg("-version")
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .status()
    {
        Ok(_) => None,
        Err(e) => Some(format!("cannot run {from} ({e}); {how}")),
    }
}

/// Decodes `video`, calling `on_frame` with every `stride`-th frame (from the first), at most
/// `max_frames` of them; returns how many were passed on. Stops ffmpeg early once enough
/// frames are read.
///
/// Errors: ffmpeg missing (says how to get it), a file ffmpeg cannot decode (with ffmpeg's
/// message), a video with no frames, or frames over `max_pixels` or the aspect limit
/// ([`crate::check_frame_size`], checked on each frame's header before its pixels are read) —
/// each naming the file.
pub fn decode_video(
    video: &Path,
    stride: usize,
    max_frames: Option<usize>,
    max_pixels: u64,
    mut on_frame: impl FnMut(RgbImage) -> Result<()>,
) -> Result<usize> {
    let bad = |reason: String| Error::Video {
        path: video.to_path_buf(),
        reason,
    };
    let mut child = spawn_ppm_decoder(&["-v", "error", "-nostdin"], video, &[]).map_err(bad)?;
    let mut out = BufReader::new(child.stdout.take().expect("piped stdout"));
    let (mut index, mut kept) = (0usize, 0usize);
    let limit = max_frames.unwrap_or(usize::MAX);
    let stride = stride.max(1);
    let mut failure = None;
    while kept < limit {
        match read_ppm(&mut out, max_pixels) {
            Ok(Some(frame)) => {
                if index % stride == 0 {
                    if let Err(e) = on_frame(frame) {
                        failure = Some(e);
                        break;
                    }
                    kept += 1;
                }
                index += 1;
            }
            Ok(None) => break,
            Err(reason) => {
                failure = Some(bad(reason));
                break;
            }
        }
    }
    let stopped_early = kept >= limit || failure.is_some();
    drop(out);
    if stopped_early {
        let _ = child.kill();
    }
    let mut stderr = String::new();
    if let Some(mut e) = child.stderr.take() {
        let _ = e.read_to_string(&mut stderr);
    }
    let status = child
        .wait()
        .map_err(|e| bad(format!("waiting for ffmpeg: {e}")))?;
    if let Some(e) = failure {
        return Err(e);
    }
    if !status.success() && !stopped_early {
        let first = stderr
            .lines()
            .find(|l| !l.trim().is_empty())
            .unwrap_or("no message");
        return Err(bad(format!("ffmpeg cannot decode it: {first}")));
    }
    if kept == 0 {
        return Err(bad("no frames decoded".to_string()));
    }
    Ok(kept)
}

/// Starts ffmpeg decoding `video` (with `input` options before `-i` and `output` options
/// after it) into a stream of PPM frames on its stdout, stderr piped; the error says how to
/// get an ffmpeg when there is none.
fn spawn_ppm_decoder(
    input: &[&str],
    video: &Path,
    output: &[&str],
) -> std::result::Result<std::process::Child, String> {
    let ffmpeg = ffmpeg_command();
    Command::new(&ffmpeg)
        .args(input)
        .arg("-i")
        .arg(video)
        .args(output)
        .args(["-f", "image2pipe", "-c:v", "ppm", "-"])
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .map_err(|e| {
            format!(
                "cannot run {} ({e}); install ffmpeg (e.g. apt-get install ffmpeg) or set VITA_FFMPEG",
                ffmpeg.display()
            )
        })
}

/// How far from a requested time a frame's presentation time may be (seconds): LeRobot's
/// default `tolerance_s`.
pub const TIMESTAMP_TOLERANCE_S: f64 = 1e-4;

/// Decodes the frames of `video` shown at `times` (seconds on the file's own clock, in
/// increasing order), calling `on_frame` once per time with the frame whose presentation time
/// is nearest, as LeRobot looks frames up; returns how many were passed on.
///
/// ffmpeg seeks to just before the first time and decodes from there (a span of a long file
/// holding many episodes costs only its own frames), reporting each frame's presentation time
/// (its `showinfo` filter) beside the frames; it stops once the last time is served.
///
/// Errors, naming the file: ffmpeg missing, a codec this ffmpeg cannot decode (named, with
/// where to get one that can), a time with no frame within [`TIMESTAMP_TOLERANCE_S`] (the
/// nearest one given), a time past the video's last frame, times out of order, frames over
/// `max_pixels` or the aspect limit ([`crate::check_frame_size`]).
pub fn decode_video_at(
    video: &Path,
    times: &[f64],
    max_pixels: u64,
    on_frame: impl FnMut(RgbImage) -> Result<()>,
) -> Result<usize> {
    match decode_at(video, times, "-fps_mode", max_pixels, on_frame) {
        // ffmpeg before 5.1 knows the option by its old name (removed in ffmpeg 8).
        Err(Retry::OldFfmpeg(on_frame)) => {
            match decode_at(video, times, "-vsync", max_pixels, on_frame) {
                Err(Retry::OldFfmpeg(_)) => Err(Error::Video {
                    path: video.to_path_buf(),
                    reason: "this ffmpeg knows neither -fps_mode nor -vsync".to_string(),
                }),
                Err(Retry::Failed(e)) => Err(e),
                Ok(n) => Ok(n),
            }
        }
        Err(Retry::Failed(e)) => Err(e),
        Ok(n) => Ok(n),
    }
}

/// Why [`decode_at`] stopped: an ffmpeg too old for the option (try the other), or an error.
enum Retry<F> {
    OldFfmpeg(F),
    Failed(Error),
}

/// What ffmpeg's messages say, line by line: a frame's presentation time, or a message.
enum Said {
    Pts(Option<f64>),
    Message(String),
}

/// Reads ffmpeg's stderr: `showinfo`'s time base and frame lines become [`Said::Pts`] (exact
/// integer pts × time base; its rounded `pts_time` only when no time base was given), the
/// rest [`Said::Message`].
fn read_messages(stderr: impl Read, tx: std::sync::mpsc::Sender<Said>) {
    let mut time_base: Option<f64> = None;
    let mut stderr = BufReader::new(stderr);
    let mut raw = Vec::new();
    loop {
        raw.clear();
        match stderr.read_until(b'\n', &mut raw) {
            Ok(0) | Err(_) => break,
            Ok(_) => {}
        }
        // Messages may quote a path or metadata that is not UTF-8.
        let line = String::from_utf8_lossy(&raw).trim_end().to_string();
        let said = if line.contains("showinfo") && line.contains("config in time_base:") {
            let field = line.split("time_base:").nth(1).unwrap_or("");
            let tb = field.split(',').next().unwrap_or("").trim();
            time_base = tb.split_once('/').and_then(|(a, b)| {
                let (a, b) = (a.trim().parse::<f64>().ok()?, b.trim().parse::<f64>().ok()?);
                (b > 0.0).then_some(a / b)
            });
            continue;
        } else if line.contains("showinfo") && line.contains(" n:") && line.contains(" pts:") {
            let token = |key: &str| {
                line.split(key)
                    .nth(1)
                    .and_then(|rest| rest.split_whitespace().next())
                    .map(str::to_string)
            };
            let exact =
                time_base.and_then(|tb| Some(token(" pts:")?.parse::<i64>().ok()? as f64 * tb));
            Said::Pts(exact.or_else(|| token("pts_time:")?.parse().ok()))
        } else {
            Said::Message(line)
        };
        if tx.send(said).is_err() {
            break;
        }
    }
}

/// One try of [`decode_video_at`] with `fps_option` (`-fps_mode` or `-vsync`) set to
/// passthrough, so that every decoded frame is written once, in the order `showinfo` saw it.
fn decode_at<F: FnMut(RgbImage) -> Result<()>>(
    video: &Path,
    times: &[f64],
    fps_option: &str,
    max_pixels: u64,
    mut on_frame: F,
) -> std::result::Result<usize, Retry<F>> {
    let bad = |reason: String| {
        Retry::Failed(Error::Video {
            path: video.to_path_buf(),
            reason,
        })
    };
    if times.is_empty() {
        return Ok(0);
    }
    check_times(times).map_err(bad)?;
    // A little before the first time, so that a frame shown just before it can be the nearest.
    let start = (times[0] - 0.25).max(0.0);
    let mut decoder = TimedDecoder::start(video, start, fps_option).map_err(bad)?;
    let mut near = Nearest {
        times,
        want: 0,
        previous: None,
    };
    let mut failure: Option<String> = None;
    while near.want < times.len() {
        let (pts, frame) = match decoder.next_frame(max_pixels) {
            Ok(Some(next)) => next,
            Ok(None) => break,
            Err(reason) => {
                failure = Some(reason);
                break;
            }
        };
        match near.offer(pts, frame, &mut on_frame) {
            Ok(()) => {}
            Err(Missed::Time(reason)) => {
                failure = Some(reason);
                break;
            }
            Err(Missed::Callback(e)) => {
                decoder.finish(true);
                return Err(Retry::Failed(e));
            }
        }
    }
    if failure.is_none() {
        if let Err(e) = near.last(&mut on_frame) {
            decoder.finish(true);
            return Err(Retry::Failed(e));
        }
    }
    let (want, previous) = (near.want, near.previous);
    let done = want == times.len();
    let (failed, messages) = decoder.finish(done || failure.is_some());
    if let Some(reason) = failure {
        return Err(bad(reason));
    }
    if done {
        return Ok(want);
    }
    let last = previous.as_ref().map(|(p, _)| *p);
    match why_it_stopped(&messages, failed, fps_option, last.is_some()) {
        Stopped::OldFfmpeg => Err(Retry::OldFfmpeg(on_frame)),
        Stopped::Because(reason) => Err(bad(reason)),
        Stopped::Short => match last {
            None => Err(bad(format!(
                "no frames at or after {start:.3} s: the video ends before frame time {:.6} s",
                times[0]
            ))),
            Some(last) => Err(bad(format!(
                "frame time {:.6} s (frame {want} of {} asked for) is past the end of the video: its last frame is at {last:.6} s",
                times[want],
                times.len()
            ))),
        },
    }
}

/// A running ffmpeg of [`spawn_timed_decoder`]: its frames, the presentation times read from
/// its messages on another thread, and the other messages kept for the diagnosis.
struct TimedDecoder {
    child: std::process::Child,
    out: BufReader<std::process::ChildStdout>,
    said: std::sync::mpsc::Receiver<Said>,
    reader: std::thread::JoinHandle<()>,
    messages: Vec<String>,
}

impl TimedDecoder {
    /// Starts ffmpeg on `video` from `start` s.
    fn start(video: &Path, start: f64, fps_option: &str) -> std::result::Result<Self, String> {
        let mut child = spawn_timed_decoder(video, start, fps_option)?;
        let (tx, said) = std::sync::mpsc::channel();
        let stderr = child.stderr.take().expect("piped stderr");
        let reader = std::thread::spawn(move || read_messages(stderr, tx));
        let out = BufReader::new(child.stdout.take().expect("piped stdout"));
        Ok(TimedDecoder {
            child,
            out,
            said,
            reader,
            messages: Vec::new(),
        })
    }

    /// The next frame and its presentation time; `None` at the end of the stream.
    fn next_frame(
        &mut self,
        max_pixels: u64,
    ) -> std::result::Result<Option<(f64, RgbImage)>, String> {
        let Some(frame) = read_ppm(&mut self.out, max_pixels)? else {
            return Ok(None);
        };
        loop {
            match self.said.recv() {
                Ok(Said::Pts(Some(pts))) => return Ok(Some((pts, frame))),
                Ok(Said::Pts(None)) => return Err("a frame has no presentation time".to_string()),
                Ok(Said::Message(m)) => self.messages.push(m),
                Err(_) => return Err("ffmpeg wrote a frame without its showinfo line".to_string()),
            }
        }
    }

    /// Waits for ffmpeg to end (killing it first with `kill`): whether it failed, and all
    /// its messages (why it stopped, when it did).
    fn finish(self, kill: bool) -> (bool, Vec<String>) {
        let TimedDecoder {
            mut child,
            out,
            said,
            reader,
            mut messages,
        } = self;
        drop(out);
        if kill {
            let _ = child.kill();
        }
        let status = child.wait();
        messages.extend(said.iter().filter_map(|said| match said {
            Said::Message(m) => Some(m),
            Said::Pts(_) => None,
        }));
        let _ = reader.join();
        (status.map(|s| !s.success()).unwrap_or(true), messages)
    }
}

/// ffmpeg decoding `video` from `start` s to PPM frames on stdout, each frame's presentation
/// time in a `showinfo` line on stderr, every frame as it is (`fps_option` passthrough).
fn spawn_timed_decoder(
    video: &Path,
    start: f64,
    fps_option: &str,
) -> std::result::Result<std::process::Child, String> {
    let seek = format!("{start:.6}");
    let input = [
        "-hide_banner",
        "-nostdin",
        "-nostats",
        "-v",
        "info",
        "-copyts",
        "-ss",
        &seek,
    ];
    let output = [
        "-map",
        "0:v:0",
        "-vf",
        "showinfo",
        fps_option,
        "passthrough",
    ];
    spawn_ppm_decoder(&input, video, &output)
}

/// Gives each asked time its nearest decoded frame: the one before it or the one at or after
/// it, whichever is closer, within [`TIMESTAMP_TOLERANCE_S`].
struct Nearest<'t> {
    times: &'t [f64],
    /// The next time asked for.
    want: usize,
    /// The last frame decoded, with its presentation time.
    previous: Option<(f64, RgbImage)>,
}

/// Why [`Nearest::offer`] stopped.
enum Missed {
    /// A time has no frame near it: the reason.
    Time(String),
    /// The caller's callback failed.
    Callback(Error),
}

impl Nearest<'_> {
    /// The frame decoded at `pts`: every asked time up to it is settled, each frame passed to
    /// `on_frame`.
    fn offer<F: FnMut(RgbImage) -> Result<()>>(
        &mut self,
        pts: f64,
        frame: RgbImage,
        on_frame: &mut F,
    ) -> std::result::Result<(), Missed> {
        let (times, tol) = (self.times, TIMESTAMP_TOLERANCE_S);
        while self.want < times.len() && pts >= times[self.want] {
            let (t, want) = (times[self.want], self.want);
            let (at, image) = match &self.previous {
                Some((p, image)) if t - p <= pts - t => (*p, image),
                _ => (pts, &frame),
            };
            if (at - t).abs() > tol {
                return Err(Missed::Time(format!(
                    "no frame within {tol} s of {t:.6} s (frame {want} asked for; the nearest is at {at:.6} s): the timestamps do not match the video"
                )));
            }
            on_frame(image.clone()).map_err(Missed::Callback)?;
            self.want += 1;
        }
        self.previous = Some((pts, frame));
        Ok(())
    }

    /// At the end of the stream: a last time a hair after the last frame is that frame.
    fn last<F: FnMut(RgbImage) -> Result<()>>(&mut self, on_frame: &mut F) -> Result<()> {
        let (times, tol, want) = (self.times, TIMESTAMP_TOLERANCE_S, self.want);
        if want >= times.len() {
            return Ok(());
        }
        if let Some((p, image)) = &self.previous {
            if (times[want] - p).abs() <= tol
                && (want + 1 == times.len() || times[want + 1] > p + tol)
            {
                on_frame(image.clone())?;
                self.want += 1;
            }
        }
        Ok(())
    }
}

/// Why ffmpeg stopped before every frame asked for was found.
enum Stopped {
    /// It does not know the `-fps_mode` option: try the old one.
    OldFfmpeg,
    /// It could not decode the video: the reason.
    Because(String),
    /// The video ended first.
    Short,
}

/// [`Stopped`] from ffmpeg's `messages`, whether it `failed`, and whether it gave any frame.
fn why_it_stopped(messages: &[String], failed: bool, fps_option: &str, any: bool) -> Stopped {
    let first_error = messages
        .iter()
        .find(|l| {
            let l = l.to_ascii_lowercase();
            l.contains("error")
                || l.contains("not found")
                || l.contains("no decoder")
                || l.contains("unrecognized")
                || l.contains("invalid")
        })
        .cloned();
    if let Some(line) = &first_error {
        if line.contains("Unrecognized option") && line.contains(&fps_option[1..]) {
            return Stopped::OldFfmpeg;
        }
    }
    // No decoder for the codec, or only ffmpeg's native AV1 decoder, which needs a GPU.
    let no_decoder = messages.iter().find(|m| {
        let l = m.to_ascii_lowercase();
        l.contains("decoder") && (l.contains("not found") || l.contains("no decoder"))
            || m.contains("hardware accelerated AV1")
    });
    if !any {
        if let Some(line) = no_decoder {
            return Stopped::Because(format!(
                "this ffmpeg cannot decode the video's codec ({line}); LeRobot records AV1 by default: use an ffmpeg built with libdav1d or libaom (e.g. `pip install imageio-ffmpeg` and set VITA_FFMPEG to the path `python -c 'import imageio_ffmpeg; print(imageio_ffmpeg.get_ffmpeg_exe())'` prints)"
            ));
        }
    }
    if failed && !any {
        let line = first_error.unwrap_or_else(|| {
            messages
                .iter()
                .rev()
                .find(|l| !l.trim().is_empty())
                .cloned()
                .unwrap_or_else(|| "no message".to_string())
        });
        return Stopped::Because(format!("ffmpeg cannot decode it: {line}"));
    }
    Stopped::Short
}

/// Frame times must rise strictly and lie in the video (finite, not negative).
fn check_times(times: &[f64]) -> std::result::Result<(), String> {
    let increasing =
        |i: usize| times[i].partial_cmp(&times[i - 1]) == Some(std::cmp::Ordering::Greater);
    if let Some(i) = (1..times.len()).find(|&i| !increasing(i)) {
        return Err(format!(
            "frame times out of order: {} s then {} s (frame {i})",
            times[i - 1],
            times[i]
        ));
    }
    if !times[0].is_finite() || times[0] < 0.0 || !times[times.len() - 1].is_finite() {
        return Err(format!(
            "frame time {} s is not a time in the video",
            times[0]
        ));
    }
    Ok(())
}

/// Reads one binary PPM (`P6 W H 255\n` + RGB bytes); `None` at the end of the stream. The
/// size in the header is checked ([`crate::check_frame_size`]) before the pixels are allocated.
fn read_ppm(
    r: &mut impl BufRead,
    max_pixels: u64,
) -> std::result::Result<Option<RgbImage>, String> {
    let mut fields = Vec::with_capacity(4);
    while fields.len() < 4 {
        let mut token = Vec::new();
        loop {
            let mut byte = [0u8; 1];
            match r.read(&mut byte) {
                Ok(0) if fields.is_empty() && token.is_empty() => return Ok(None),
                Ok(0) => return Err("ffmpeg's frame stream ended inside a header".to_string()),
                Ok(_) if byte[0].is_ascii_whitespace() => {
                    if !token.is_empty() {
                        break;
                    }
                }
                Ok(_) => token.push(byte[0]),
                Err(e) => return Err(format!("reading from ffmpeg: {e}")),
            }
        }
        fields.push(String::from_utf8_lossy(&token).into_owned());
    }
    let num = |s: &str| {
        s.parse::<u32>()
            .map_err(|_| format!("bad PPM header field '{s}'"))
    };
    if fields[0] != "P6" || num(&fields[3])? != 255 {
        return Err(format!(
            "unexpected frame format {} (maxval {})",
            fields[0], fields[3]
        ));
    }
    let (w, h) = (num(&fields[1])?, num(&fields[2])?);
    crate::check_frame_size(u64::from(w), u64::from(h), max_pixels)
        .map_err(|why| format!("its frames are {why}"))?;
    let mut data = vec![0u8; w as usize * h as usize * 3];
    r.read_exact(&mut data)
        .map_err(|e| format!("ffmpeg's frame stream ended inside a frame: {e}"))?;
    Ok(RgbImage::from_raw(w, h, data))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_a_ppm_stream() {
        let mut stream = b"P6\n2 1\n255\n".to_vec();
        stream.extend([1, 2, 3, 4, 5, 6]);
        stream.extend(b"P6 1 1 255\n");
        stream.extend([7, 8, 9]);
        let mut r = std::io::Cursor::new(stream);
        let max = crate::DEFAULT_MAX_PIXELS;
        assert_eq!(
            read_ppm(&mut r, max).unwrap().unwrap().as_raw(),
            &[1, 2, 3, 4, 5, 6]
        );
        assert_eq!(read_ppm(&mut r, max).unwrap().unwrap().as_raw(), &[7, 8, 9]);
        assert!(read_ppm(&mut r, max).unwrap().is_none());
    }

    #[test]
    fn a_frame_header_over_the_limits_is_refused_before_its_pixels_are_read() {
        // Headers alone: no pixel bytes follow, so reading them would fail differently.
        let mut r = std::io::Cursor::new(b"P6 8000 8000 255\n".to_vec());
        let err = read_ppm(&mut r, 1_000_000).unwrap_err();
        assert!(
            err.contains("8000 × 8000") && err.contains("`max_pixels`"),
            "{err}"
        );
        let mut r = std::io::Cursor::new(b"P6 60000 2 255\n".to_vec());
        let err = read_ppm(&mut r, crate::DEFAULT_MAX_PIXELS).unwrap_err();
        assert!(err.contains("aspect ratio"), "{err}");
    }
}
