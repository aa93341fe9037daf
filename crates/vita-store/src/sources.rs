//! Dataset readers: what `vita encode` reads, listed as trajectories of frame files or videos.
//!
//! - BridgeData V2 raw layout: `…/raw/traj_group*/traj*/<camera>/im_<t>.jpg`, frames sorted by
//!   the integer `t`, task = first line of `traj*/lang.txt`, `lmdb` folders skipped. Dataset =
//!   the first folder under the input root (or the root's own name), scripted when that folder
//!   (or the root) is named `scripted*`, expert otherwise.
//! - A JSONL manifest, one trajectory per line: `id`, `task`, and `frames` (a folder, or a
//!   list of image files) or `video` (decoded with ffmpeg by the encoder); optional `dataset`
//!   (default: the manifest's file stem), `split`, `expert` (default true). Relative paths are
//!   relative to the manifest's folder.
//!
//! Problems of one trajectory (no `lang.txt`, an empty folder, a missing file) come back as
//! an [`ErrorRecord`] in its place, so the caller records it and goes on; problems of the
//! input as a whole (no such folder, a malformed manifest line) are errors.

use std::path::{Path, PathBuf};

use serde::Deserialize;

use crate::error::{io, Error, Result};
use crate::format::{ErrorRecord, SourceKind, SourceSpec};

/// Where a trajectory's frames are.
#[derive(Debug, Clone, PartialEq)]
pub enum FrameSource {
    /// Image files in time order (stride and frame limit already applied).
    Files(Vec<PathBuf>),
    /// A video file; the decoder applies the stride and frame limit ([`select_frames`]).
    Video(PathBuf),
    /// The frames of a video shown at these times (seconds on the file's clock, increasing;
    /// stride and frame limit already applied): a LeRobot episode, maybe one of many in the
    /// file.
    Clip {
        /// The video file.
        video: PathBuf,
        /// When each frame is shown.
        times: Vec<f64>,
    },
    /// Pictures inside a LeRobot data table (a camera of dtype `image`): column `column` of
    /// the Parquet file `table` at these row positions (stride and limit applied), read with
    /// `lerobot::read_images`; a picture stored by path is relative to `root`.
    TableImages {
        /// The data table.
        table: PathBuf,
        /// The camera's column.
        column: String,
        /// Row positions in the file, increasing.
        rows: Vec<usize>,
        /// The dataset's folder.
        root: PathBuf,
    },
}

/// One trajectory to encode.
#[derive(Debug, Clone, PartialEq)]
pub struct TrajectorySource {
    /// Unique id.
    pub id: String,
    /// Dataset name.
    pub dataset: String,
    /// Task text.
    pub task: String,
    /// Expert (true) or scripted (false).
    pub expert: bool,
    /// Split, if any.
    pub split: Option<String>,
    /// The frames.
    pub frames: FrameSource,
    /// The trajectory's folder, video or manifest line, for the manifest's `source`.
    pub source: String,
    /// Where it sits in the LeRobot dataset it came from (`None` for other readers).
    pub lerobot: Option<crate::format::LeRobotFrames>,
}

/// A listed trajectory, or why it cannot be encoded.
pub type Listed = std::result::Result<TrajectorySource, ErrorRecord>;

/// Lists the trajectories of `spec` (`kind` = `bridge`, `manifest` or `lerobot`) in a fixed
/// order.
pub fn list_trajectories(spec: &SourceSpec) -> Result<Vec<Listed>> {
    match spec.kind {
        SourceKind::Bridge => list_bridge(spec),
        SourceKind::Manifest => list_manifest(spec),
        #[cfg(feature = "lerobot")]
        SourceKind::Lerobot => crate::lerobot::list_lerobot(spec),
        #[cfg(not(feature = "lerobot"))]
        SourceKind::Lerobot => Err(Error::Malformed {
            path: PathBuf::from(&spec.path),
            line: None,
            reason: "this build of vita-store reads no LeRobot datasets (its `lerobot` feature is off); build it with that feature".into(),
        }),
    }
}

/// Every `stride`-th item, then at most `max_frames` of them.
pub fn select_frames<T>(items: Vec<T>, stride: usize, max_frames: Option<usize>) -> Vec<T> {
    items
        .into_iter()
        .step_by(stride.max(1))
        .take(max_frames.unwrap_or(usize::MAX))
        .collect()
}

fn record(id: &str, path: &Path, message: impl Into<String>) -> ErrorRecord {
    ErrorRecord {
        id: id.to_string(),
        path: path.display().to_string(),
        message: message.into(),
    }
}

/// Sorted entries of a folder.
pub(crate) fn read_dir_sorted(dir: &Path) -> Result<Vec<PathBuf>> {
    let mut paths: Vec<PathBuf> = std::fs::read_dir(dir)
        .map_err(io(dir))?
        .map(|e| e.map(|e| e.path()).map_err(io(dir)))
        .collect::<Result<_>>()?;
    paths.sort();
    Ok(paths)
}

fn name_of(path: &Path) -> &str {
    path.file_name().and_then(|n| n.to_str()).unwrap_or("")
}

/// Lists a BridgeData V2 raw download (see the module doc).
pub fn list_bridge(spec: &SourceSpec) -> Result<Vec<Listed>> {
    let root = Path::new(&spec.path);
    if root.is_file() {
        return Err(Error::Malformed {
            path: root.to_path_buf(),
            line: None,
            reason: "is a file; `bridge` takes the folder of a BridgeData V2 raw download \
                     (the one holding <dataset>/…/raw/traj_group*/traj*/)"
                .to_string(),
        });
    }
    if !root.is_dir() {
        return Err(Error::Io {
            path: root.to_path_buf(),
            source: std::io::Error::new(std::io::ErrorKind::NotFound, "no such folder"),
        });
    }
    let mut trajectories = Vec::new();
    let mut seen = std::collections::HashSet::new();
    if let Ok(real) = std::fs::canonicalize(root) {
        seen.insert(real);
    }
    collect_bridge(root, &mut trajectories, &mut seen)?;
    if trajectories.is_empty() {
        return Err(Error::Malformed {
            path: root.to_path_buf(),
            line: None,
            reason: "no BridgeData trajectories here (expected …/raw/traj_group*/traj*/)"
                .to_string(),
        });
    }
    Ok(trajectories
        .iter()
        .map(|t| bridge_trajectory(root, t, spec))
        .collect())
}

/// Every trajectory folder under `dir`, each once: a folder reached a second time (through
/// a symlink loop, or two links to one folder) is skipped, by its canonical path in `seen`.
fn collect_bridge(
    dir: &Path,
    out: &mut Vec<PathBuf>,
    seen: &mut std::collections::HashSet<PathBuf>,
) -> Result<()> {
    for path in read_dir_sorted(dir)? {
        if !path.is_dir() || name_of(&path) == "lmdb" {
            continue;
        }
        if let Ok(real) = std::fs::canonicalize(&path) {
            if !seen.insert(real) {
                continue;
            }
        }
        let parent = path.parent().map(name_of).unwrap_or("");
        let grandparent = path
            .parent()
            .and_then(Path::parent)
            .map(name_of)
            .unwrap_or("");
        if name_of(&path).starts_with("traj")
            && parent.starts_with("traj_group")
            && grandparent == "raw"
        {
            out.push(path);
        } else {
            collect_bridge(&path, out, seen)?;
        }
    }
    Ok(())
}

fn bridge_trajectory(root: &Path, traj: &Path, spec: &SourceSpec) -> Listed {
    let rel = traj.strip_prefix(root).unwrap_or(traj);
    let id = rel.to_string_lossy().replace('\\', "/");
    let components: Vec<&str> = rel.iter().filter_map(|c| c.to_str()).collect();
    let top = if components.len() > 3 {
        components[0]
    } else {
        name_of(root)
    };
    let dataset = spec.dataset.clone().unwrap_or_else(|| top.to_string());
    let expert = spec.expert.unwrap_or(!top.starts_with("scripted"));

    let task = bridge_task(&id, &traj.join("lang.txt"))?;
    let camera = traj.join(&spec.camera);
    let files = match read_dir_sorted(&camera) {
        Err(_) => {
            return Err(record(
                &id,
                &camera,
                format!("no {} folder (see `camera`)", spec.camera),
            ))
        }
        Ok(files) => files,
    };
    let mut frames: Vec<(u64, PathBuf)> = files
        .into_iter()
        .filter_map(|p| {
            let t = name_of(&p)
                .strip_prefix("im_")?
                .split('.')
                .next()?
                .parse()
                .ok()?;
            Some((t, p))
        })
        .collect();
    frames.sort();
    if frames.is_empty() {
        return Err(record(&id, &camera, "no frames (im_<t>.jpg) in the folder"));
    }
    let frames = select_frames(
        frames.into_iter().map(|(_, p)| p).collect(),
        spec.stride,
        spec.max_frames,
    );
    Ok(TrajectorySource {
        id,
        dataset,
        task,
        expert,
        split: spec.split.clone(),
        frames: FrameSource::Files(frames),
        source: traj.display().to_string(),
        lerobot: None,
    })
}

/// The task text of a Bridge trajectory: the first line of its `lang.txt` (at `lang`), or
/// the record of why it has none.
fn bridge_task(id: &str, lang: &Path) -> std::result::Result<String, ErrorRecord> {
    let task = match std::fs::read(lang) {
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
            return Err(record(
                id,
                lang,
                "missing lang.txt: the trajectory has no task text",
            ))
        }
        Err(e) => return Err(record(id, lang, format!("cannot read lang.txt: {e}"))),
        Ok(bytes) => match String::from_utf8(bytes) {
            Ok(text) => text
                .trim_start_matches('\u{feff}')
                .lines()
                .next()
                .unwrap_or("")
                .trim()
                .to_string(),
            Err(e) => {
                let at = e.utf8_error().valid_up_to();
                return Err(record(
                    id,
                    lang,
                    format!("lang.txt is not UTF-8 text (byte {at}); save it as UTF-8"),
                ));
            }
        },
    };
    if task.is_empty() {
        return Err(record(
            id,
            lang,
            "lang.txt is empty: the trajectory has no task text",
        ));
    }
    Ok(task)
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct ManifestLine {
    id: String,
    task: String,
    #[serde(default)]
    frames: Option<FramesField>,
    #[serde(default)]
    video: Option<String>,
    #[serde(default)]
    dataset: Option<String>,
    #[serde(default)]
    split: Option<String>,
    #[serde(default)]
    expert: Option<bool>,
}

#[derive(Debug, Deserialize)]
#[serde(untagged)]
enum FramesField {
    Folder(String),
    Files(Vec<String>),
}

/// Lists a JSONL manifest (see the module doc).
pub fn list_manifest(spec: &SourceSpec) -> Result<Vec<Listed>> {
    let path = Path::new(&spec.path);
    let bytes = std::fs::read(path).map_err(io(path))?;
    let text = match String::from_utf8(bytes) {
        Ok(text) => text,
        Err(e) => {
            let at = e.utf8_error().valid_up_to();
            let line = e.as_bytes()[..at].iter().filter(|&&b| b == b'\n').count() + 1;
            return Err(Error::Malformed {
                path: path.to_path_buf(),
                line: Some(line),
                reason: format!(
                    "not UTF-8 text (byte {at} of the file); save the manifest as UTF-8"
                ),
            });
        }
    };
    // A byte-order mark (some Windows editors write one) is no JSON: skip it.
    let text = text.strip_prefix('\u{feff}').unwrap_or(&text);
    let base = path.parent().unwrap_or(Path::new("."));
    let stem = path
        .file_stem()
        .and_then(|s| s.to_str())
        .unwrap_or("default");
    let mut out = Vec::new();
    let mut seen = std::collections::HashSet::new();
    for (i, raw) in text.lines().enumerate() {
        if raw.trim().is_empty() {
            continue;
        }
        let bad = |reason: String| Error::Malformed {
            path: path.to_path_buf(),
            line: Some(i + 1),
            reason,
        };
        if !raw.trim_start().starts_with('{') {
            return Err(bad(
                "expected one JSON object per line ({\"id\": …, \"task\": …, \"frames\" | \"video\": …}); \
                 a JSON array or other value is not a manifest line"
                    .to_string(),
            ));
        }
        let line: ManifestLine = serde_json::from_str(raw).map_err(|source| Error::Json {
            path: path.to_path_buf(),
            line: Some(i + 1),
            source,
        })?;
        if line.id.is_empty() || line.task.trim().is_empty() {
            return Err(bad(
                "field `id` and field `task` must be non-empty".to_string()
            ));
        }
        if !seen.insert(line.id.clone()) {
            return Err(bad(format!("field `id`: '{}' appears twice", line.id)));
        }
        let frames = match (&line.frames, &line.video) {
            (Some(_), Some(_)) | (None, None) => {
                return Err(bad(
                    "give exactly one of field `frames` and field `video`".to_string()
                ))
            }
            (None, Some(video)) => {
                let video = base.join(video);
                if !video.is_file() {
                    out.push(Err(record(&line.id, &video, "video file not found")));
                    continue;
                }
                FrameSource::Video(video)
            }
            (Some(FramesField::Files(files)), None) => {
                let files: Vec<PathBuf> = files.iter().map(|f| base.join(f)).collect();
                if files.is_empty() {
                    out.push(Err(record(
                        &line.id,
                        path,
                        "field `frames` is an empty list",
                    )));
                    continue;
                }
                if let Some(missing) = files.iter().find(|f| !f.is_file()) {
                    out.push(Err(record(&line.id, missing, "frame file not found")));
                    continue;
                }
                FrameSource::Files(select_frames(files, spec.stride, spec.max_frames))
            }
            (Some(FramesField::Folder(folder)), None) => {
                let folder = base.join(folder);
                match image_files(&folder) {
                    Err(_) => {
                        out.push(Err(record(&line.id, &folder, "frames folder not found")));
                        continue;
                    }
                    Ok(files) if files.is_empty() => {
                        out.push(Err(record(
                            &line.id,
                            &folder,
                            "frames folder has no .jpg/.jpeg/.png files",
                        )));
                        continue;
                    }
                    Ok(files) => {
                        FrameSource::Files(select_frames(files, spec.stride, spec.max_frames))
                    }
                }
            }
        };
        out.push(Ok(TrajectorySource {
            id: line.id,
            dataset: spec
                .dataset
                .clone()
                .or(line.dataset)
                .unwrap_or_else(|| stem.to_string()),
            task: line.task,
            expert: spec.expert.or(line.expert).unwrap_or(true),
            split: spec.split.clone().or(line.split),
            frames,
            source: format!("{}:{}", path.display(), i + 1),
            lerobot: None,
        }));
    }
    if out.is_empty() {
        return Err(Error::Malformed {
            path: path.to_path_buf(),
            line: None,
            reason: "no trajectories (one JSON object per line)".to_string(),
        });
    }
    Ok(out)
}

/// The `.jpg`/`.jpeg`/`.png` files of a folder in natural order (`frame2` before `frame10`).
pub fn image_files(folder: &Path) -> Result<Vec<PathBuf>> {
    let mut files: Vec<PathBuf> = read_dir_sorted(folder)?
        .into_iter()
        .filter(|p| {
            let ext = p
                .extension()
                .and_then(|e| e.to_str())
                .unwrap_or("")
                .to_ascii_lowercase();
            p.is_file() && matches!(ext.as_str(), "jpg" | "jpeg" | "png")
        })
        .collect();
    files.sort_by_key(|p| natural_key(name_of(p)));
    Ok(files)
}

/// Sort key splitting a name into text and number runs.
fn natural_key(name: &str) -> Vec<(String, u128)> {
    let mut key = Vec::new();
    let mut text = String::new();
    let mut chars = name.chars().peekable();
    while let Some(&c) = chars.peek() {
        if c.is_ascii_digit() {
            let mut digits = String::new();
            while let Some(&d) = chars.peek().filter(|d| d.is_ascii_digit()) {
                digits.push(d);
                chars.next();
            }
            key.push((
                std::mem::take(&mut text),
                digits.parse().unwrap_or(u128::MAX),
            ));
        } else {
            text.push(c);
            chars.next();
        }
    }
    key.push((text, 0));
    key
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn natural_order() {
        let mut names = vec!["f10.png", "f2.png", "f1.png", "g0.png"];
        names.sort_by_key(|n| natural_key(n));
        assert_eq!(names, ["f1.png", "f2.png", "f10.png", "g0.png"]);
    }

    #[test]
    fn stride_then_limit() {
        assert_eq!(select_frames((0..10).collect(), 3, None), vec![0, 3, 6, 9]);
        assert_eq!(select_frames((0..10).collect(), 2, Some(3)), vec![0, 2, 4]);
    }

    #[test]
    fn shard_spec() {
        use crate::format::ShardSpec;
        assert_eq!(
            ShardSpec::parse("1/4"),
            Some(ShardSpec { index: 1, count: 4 })
        );
        assert_eq!(ShardSpec::parse("4/4"), None);
        assert_eq!(ShardSpec::parse("x"), None);
    }
}
