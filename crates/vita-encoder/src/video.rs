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

/// Decodes `video`, calling `on_frame` with every `stride`-th frame (from the first), at most
/// `max_frames` of them; returns how many were passed on. Stops ffmpeg early once enough
/// frames are read.
///
/// Errors: ffmpeg missing (says how to get it), a file ffmpeg cannot decode (with ffmpeg's
/// message), or a video with no frames — each naming the file.
pub fn decode_video(
    video: &Path,
    stride: usize,
    max_frames: Option<usize>,
    mut on_frame: impl FnMut(RgbImage) -> Result<()>,
) -> Result<usize> {
    let ffmpeg = ffmpeg_command();
    let bad = |reason: String| Error::Video {
        path: video.to_path_buf(),
        reason,
    };
    let mut child = Command::new(&ffmpeg)
        .args(["-v", "error", "-nostdin", "-i"])
        .arg(video)
        .args(["-f", "image2pipe", "-c:v", "ppm", "-"])
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .map_err(|e| {
            bad(format!(
                "cannot run {} ({e}); install ffmpeg (e.g. apt-get install ffmpeg) or set VITA_FFMPEG",
                ffmpeg.display()
            ))
        })?;
    let mut out = BufReader::new(child.stdout.take().expect("piped stdout"));
    let (mut index, mut kept) = (0usize, 0usize);
    let limit = max_frames.unwrap_or(usize::MAX);
    let stride = stride.max(1);
    let mut failure = None;
    while kept < limit {
        match read_ppm(&mut out) {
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

/// Reads one binary PPM (`P6 W H 255\n` + RGB bytes); `None` at the end of the stream.
fn read_ppm(r: &mut impl BufRead) -> std::result::Result<Option<RgbImage>, String> {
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
        assert_eq!(
            read_ppm(&mut r).unwrap().unwrap().as_raw(),
            &[1, 2, 3, 4, 5, 6]
        );
        assert_eq!(read_ppm(&mut r).unwrap().unwrap().as_raw(), &[7, 8, 9]);
        assert!(read_ppm(&mut r).unwrap().is_none());
    }
}
