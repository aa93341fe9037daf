//! LeRobot datasets (v2.0, v2.1, v3.0): each episode listed as a trajectory whose frames are
//! read from one camera's video at the times the dataset's own tables give, or, for a camera
//! of dtype `image`, from the pictures inside the data tables (the HF Image struct).
//!
//! - `meta/info.json`: `codebase_version` (major 2 or 3), `fps`, `features` (the camera is a
//!   `dtype: "video"` feature), `data_path` / `video_path` templates, `chunks_size`, `splits`.
//! - Tasks: v3 `meta/tasks.parquet` (`task_index`, `task`), v2 `meta/tasks.jsonl`.
//! - Episodes: v3 `meta/episodes/chunk-*/file-*.parquet` (`episode_index`, `tasks`, `length`,
//!   `data/chunk_index`, `data/file_index`, `dataset_from_index`, `dataset_to_index`, and per
//!   camera `videos/<key>/chunk_index`, `file_index`, `from_timestamp`); v2
//!   `meta/episodes.jsonl` (`episode_index`, `tasks`, `length`).
//! - Frames: the data tables' `episode_index`, `frame_index`, `index`, `timestamp` and
//!   `task_index` columns (v3: many episodes per file; v2: one file per episode). Frame `k`
//!   of an episode is the video frame shown at `from_timestamp + timestamp_k` (v3; v2 without
//!   the offset), the nearest one within 10⁻⁴ s, as LeRobot's own loader picks it; for an
//!   image camera, the picture in the episode's `k`-th row (its bytes, or the file its path
//!   names, relative to the dataset).
//!
//! Checked per episode, each problem recorded as an [`ErrorRecord`] naming the file and the
//! episode (the rest are still encoded): the data rows' count against `length`, `frame_index`
//! running 0, 1, …, `index` consecutive (and equal to `dataset_from_index..dataset_to_index`
//! in v3), a known `task_index`, the video file present, a data table that reads. A missing
//! or malformed `info.json`, task table or episode table is an error of the whole input.
//!
//! The trajectory id is `<dataset>/episode_<index:06>`; its task is the text of its first
//! frame's `task_index`; `split` comes from `info.json`'s `splits` (`"train": "0:40"`); every
//! episode is expert unless the command line says otherwise.

use std::collections::{BTreeMap, HashMap};
use std::fs::File;
use std::path::{Path, PathBuf};

use arrow_array::cast::AsArray;
use arrow_array::types::{Float32Type, Float64Type, Int32Type, Int64Type};
use arrow_array::{Array, BinaryArray, LargeBinaryArray, RecordBatch, StructArray};
use arrow_schema::DataType;
use parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder;
use parquet::arrow::ProjectionMask;
use serde::Deserialize;
use serde_json::Value;

use crate::error::{io, Error, Result};
use crate::format::{ErrorRecord, SourceSpec};
use crate::sources::{select_frames, FrameSource, Listed, TrajectorySource};

pub use crate::format::LeRobotFrames;

/// A Parquet file opened for reading (its footer read); a damaged file is said so.
fn open_parquet(path: &Path) -> std::result::Result<ParquetRecordBatchReaderBuilder<File>, String> {
    let file = File::open(path).map_err(|e| e.to_string())?;
    ParquetRecordBatchReaderBuilder::try_new(file)
        .map_err(|e| format!("{e} (the file is damaged or cut short: copy or download it again)"))
}

/// Column `name` of a batch, which must have a value in every row.
fn full_column<'a>(
    batch: &'a RecordBatch,
    name: &str,
) -> std::result::Result<&'a arrow_array::ArrayRef, String> {
    let col = batch
        .column_by_name(name)
        .ok_or_else(|| format!("no column '{name}'"))?;
    if col.null_count() > 0 {
        return Err(format!("column '{name}' has empty (null) cells"));
    }
    Ok(col)
}

/// A Parquet file's columns `names` (those it has), as record batches; the file named in errors.
fn read_columns(path: &Path, names: &[&str]) -> std::result::Result<Vec<RecordBatch>, String> {
    let builder = open_parquet(path)?;
    let schema = builder.schema().clone();
    let roots: Vec<usize> = names
        .iter()
        .filter_map(|n| schema.index_of(n).ok())
        .collect();
    let mask = ProjectionMask::roots(builder.parquet_schema(), roots);
    let reader = builder
        .with_projection(mask)
        .build()
        .map_err(|e| e.to_string())?;
    reader
        .collect::<std::result::Result<Vec<_>, _>>()
        .map_err(|e| e.to_string())
}

/// Column `name` of every batch as integers.
fn ints(batches: &[RecordBatch], name: &str) -> std::result::Result<Vec<i64>, String> {
    let mut out = Vec::new();
    for b in batches {
        let col = full_column(b, name)?;
        match col.data_type() {
            DataType::Int64 => out.extend(col.as_primitive::<Int64Type>().values().iter()),
            DataType::Int32 => out.extend(
                col.as_primitive::<Int32Type>()
                    .values()
                    .iter()
                    .map(|&v| v as i64),
            ),
            other => return Err(format!("column '{name}' is {other}, expected int64")),
        }
    }
    Ok(out)
}

/// Column `name` of every batch as floats.
fn floats(batches: &[RecordBatch], name: &str) -> std::result::Result<Vec<f64>, String> {
    let mut out = Vec::new();
    for b in batches {
        let col = full_column(b, name)?;
        match col.data_type() {
            DataType::Float64 => out.extend(col.as_primitive::<Float64Type>().values().iter()),
            DataType::Float32 => out.extend(
                col.as_primitive::<Float32Type>()
                    .values()
                    .iter()
                    .map(|&v| v as f64),
            ),
            other => return Err(format!("column '{name}' is {other}, expected a float")),
        }
    }
    Ok(out)
}

/// Column `name` of every batch as text (Utf8 or LargeUtf8).
fn strings(batches: &[RecordBatch], name: &str) -> std::result::Result<Vec<String>, String> {
    let mut out = Vec::new();
    for b in batches {
        let col = b
            .column_by_name(name)
            .ok_or_else(|| format!("no column '{name}'"))?;
        match col.data_type() {
            DataType::Utf8 => out.extend(
                col.as_string::<i32>()
                    .iter()
                    .map(|s| s.unwrap_or("").to_string()),
            ),
            DataType::LargeUtf8 => out.extend(
                col.as_string::<i64>()
                    .iter()
                    .map(|s| s.unwrap_or("").to_string()),
            ),
            other => return Err(format!("column '{name}' is {other}, expected text")),
        }
    }
    Ok(out)
}

/// The encoded pictures (PNG, JPEG) of column `column` of the data table `table` at the row
/// positions `rows` (increasing): the HF Image struct's `bytes`, or where it has none its
/// `path` (relative to the dataset's `root`). The error says which row and why.
pub fn read_images(
    table: &Path,
    column: &str,
    rows: &[usize],
    root: &Path,
) -> std::result::Result<Vec<Vec<u8>>, String> {
    use parquet::arrow::arrow_reader::{RowSelection, RowSelector};
    let builder = open_parquet(table)?;
    let root_index = builder
        .schema()
        .index_of(column)
        .map_err(|_| format!("no column '{column}' in the data table"))?;
    let mask = ProjectionMask::roots(builder.parquet_schema(), [root_index]);
    // Runs of wanted rows between skipped ones.
    let mut selectors = Vec::new();
    let mut next = 0;
    for &r in rows {
        if r < next {
            return Err("image rows out of order".to_string());
        }
        if r > next {
            selectors.push(RowSelector::skip(r - next));
        }
        selectors.push(RowSelector::select(1));
        next = r + 1;
    }
    let reader = builder
        .with_projection(mask)
        .with_row_selection(RowSelection::from(selectors))
        .build()
        .map_err(|e| e.to_string())?;
    let mut out = Vec::with_capacity(rows.len());
    for batch in reader {
        let batch = batch.map_err(|e| e.to_string())?;
        let col = batch.column(0);
        let DataType::Struct(_) = col.data_type() else {
            return Err(format!(
                "column '{column}' is {}, expected the image struct {{bytes, path}}",
                col.data_type()
            ));
        };
        let image = col.as_struct();
        for i in 0..image.len() {
            let at = rows.get(out.len()).copied().unwrap_or(0);
            out.push(image_bytes(image, i, at, column, root)?);
        }
    }
    if out.len() != rows.len() {
        return Err(format!(
            "the data table has {} of the {} image rows asked for",
            out.len(),
            rows.len()
        ));
    }
    Ok(out)
}

/// The picture in row `i` of the image struct `image` (row `at` of column `column`): its
/// `bytes`, or where it has none the file its `path` names under `root`.
fn image_bytes(
    image: &StructArray,
    i: usize,
    at: usize,
    column: &str,
    root: &Path,
) -> std::result::Result<Vec<u8>, String> {
    let data = image.column_by_name("bytes").and_then(|b| {
        if b.is_null(i) {
            return None;
        }
        if let Some(b) = b.as_any().downcast_ref::<BinaryArray>() {
            return Some(b.value(i).to_vec());
        }
        b.as_any()
            .downcast_ref::<LargeBinaryArray>()
            .map(|b| b.value(i).to_vec())
    });
    if let Some(d) = data {
        return Ok(d);
    }
    let path = image
        .column_by_name("path")
        .filter(|p| !p.is_null(i))
        .and_then(|p| match p.data_type() {
            DataType::Utf8 => Some(p.as_string::<i32>().value(i).to_string()),
            DataType::LargeUtf8 => Some(p.as_string::<i64>().value(i).to_string()),
            _ => None,
        })
        .ok_or_else(|| {
            format!("row {at} of column '{column}' holds no image (neither bytes nor a path)")
        })?;
    let file = root.join(&path);
    std::fs::read(&file)
        .map_err(|e| format!("row {at} of column '{column}': {}: {e}", file.display()))
}

/// Fills a LeRobot path template (`data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet`):
/// `{name}` and `{name:0Nd}` fields from `values`.
fn fill(template: &str, values: &[(&str, Field<'_>)]) -> std::result::Result<String, String> {
    let mut out = String::new();
    let mut rest = template;
    while let Some(open) = rest.find('{') {
        out.push_str(&rest[..open]);
        let close = rest[open..]
            .find('}')
            .ok_or_else(|| format!("unclosed '{{' in path template '{template}'"))?
            + open;
        let field = &rest[open + 1..close];
        let (name, spec) = field.split_once(':').unwrap_or((field, ""));
        let value = values
            .iter()
            .find(|(n, _)| *n == name)
            .map(|(_, v)| v)
            .ok_or_else(|| format!("unknown field '{{{name}}}' in path template '{template}'"))?;
        match value {
            Field::Text(t) => out.push_str(t),
            Field::Int(i) => {
                let width: usize = spec
                    .trim_start_matches('0')
                    .trim_end_matches('d')
                    .parse()
                    .unwrap_or(0);
                out.push_str(&format!("{i:0width$}"));
            }
        }
        rest = &rest[close + 1..];
    }
    out.push_str(rest);
    Ok(out)
}

/// A template field's value.
enum Field<'a> {
    Text(&'a str),
    Int(i64),
}

/// What `info.json` says (the fields the reader uses).
struct Info {
    major: u32,
    /// The camera is stored as pictures in the data tables (dtype `image`), not as video.
    images: bool,
    data_path: String,
    video_path: String,
    chunks_size: i64,
    /// `(name, from, to)` episode ranges.
    splits: Vec<(String, i64, i64)>,
}

fn malformed(path: &Path, reason: impl Into<String>) -> Error {
    Error::Malformed {
        path: path.to_path_buf(),
        line: None,
        reason: reason.into(),
    }
}

/// Reads `meta/info.json` and resolves the camera (`observation.images.<name>`, or `<name>`
/// alone; empty: the dataset's only video camera).
fn read_info(root: &Path, camera: &str) -> Result<(Info, String)> {
    let (path, info) = load_info_json(root)?;
    let major = codebase_major(&path, &info)?;
    info["fps"]
        .as_f64()
        .filter(|f| *f > 0.0)
        .ok_or_else(|| malformed(&path, "field `fps` is missing or not a positive number"))?;
    let features = info["features"]
        .as_object()
        .ok_or_else(|| malformed(&path, "field `features` is missing or not an object"))?;
    let (key, images) = resolve_key(&path, features, camera)?;
    let text = |field: &str, default: &str| {
        info[field]
            .as_str()
            .filter(|s| !s.is_empty())
            .unwrap_or(default)
            .to_string()
    };
    let (data_default, video_default) = if major == 3 {
        (
            "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet",
            "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4",
        )
    } else {
        (
            "data/chunk-{episode_chunk:03d}/episode_{episode_index:06d}.parquet",
            "videos/chunk-{episode_chunk:03d}/{video_key}/episode_{episode_index:06d}.mp4",
        )
    };
    let splits = parse_splits(&path, &info)?;
    Ok((
        Info {
            major,
            images,
            data_path: text("data_path", data_default),
            video_path: text("video_path", video_default),
            chunks_size: info["chunks_size"]
                .as_i64()
                .filter(|c| *c > 0)
                .unwrap_or(1000),
            splits,
        },
        key,
    ))
}

/// The path of the dataset's `meta/info.json` and its parsed contents; an error if `root` is
/// not a dataset folder or the file is missing or not JSON.
fn load_info_json(root: &Path) -> Result<(PathBuf, Value)> {
    let folder = "`lerobot` takes the folder of a LeRobot dataset (the one holding meta/, data/ and videos/)";
    if root.is_file() {
        return Err(malformed(
            root,
            format!("is a file, not a folder: {folder}"),
        ));
    }
    if !root.exists() {
        return Err(malformed(root, format!("no such folder: {folder}")));
    }
    let path = root.join("meta/info.json");
    let bytes = match std::fs::read(&path) {
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
            return Err(malformed(&path, "no meta/info.json: `lerobot` takes the folder of a LeRobot dataset (the one holding meta/, data/ and videos/)"))
        }
        other => other.map_err(io(&path))?,
    };
    let info = serde_json::from_slice(&bytes).map_err(|source| Error::Json {
        path: path.clone(),
        line: None,
        source,
    })?;
    Ok((path, info))
}

/// The major version (2 or 3) of `info.json`'s `codebase_version` (`info` read from `path`).
fn codebase_major(path: &Path, info: &Value) -> Result<u32> {
    let supported = "vita reads LeRobot datasets v2.0, v2.1 and v3.0 (written by LeRobot as a string such as \"v3.0\")";
    let version = match &info["codebase_version"] {
        Value::String(v) => v.as_str(),
        Value::Null => {
            return Err(malformed(
                path,
                format!("has no field `codebase_version`: {supported}"),
            ))
        }
        other => {
            return Err(malformed(
                path,
                format!("field `codebase_version` is {other}, not a string: {supported}"),
            ))
        }
    };
    let major = version
        .trim_start_matches('v')
        .split('.')
        .next()
        .and_then(|m| m.parse::<u32>().ok());
    match major {
        Some(m @ (2 | 3)) => Ok(m),
        _ => Err(malformed(
            path,
            format!("field `codebase_version` is '{version}': {supported}"),
        )),
    }
}

/// The feature key of the camera `camera` names among `features` (of `info.json` at `path`)
/// and whether it is an image camera (`true`) or a video one.
fn resolve_key(
    path: &Path,
    features: &serde_json::Map<String, Value>,
    camera: &str,
) -> Result<(String, bool)> {
    // Cameras: video features (MP4s) and image features (pictures inside the data tables).
    let cameras: Vec<&String> = features
        .iter()
        .filter(|(_, f)| f["dtype"] == "video" || f["dtype"] == "image")
        .map(|(k, _)| k)
        .collect();
    let listed = || {
        cameras
            .iter()
            .map(|k| k.as_str())
            .collect::<Vec<_>>()
            .join(", ")
    };
    if cameras.is_empty() {
        return Err(malformed(
            path,
            "the dataset has no camera (no feature with dtype \"video\" or \"image\")",
        ));
    }
    let key = if camera.is_empty() {
        match cameras[..] {
            [one] => one.clone(),
            _ => {
                return Err(malformed(
                    path,
                    format!(
                        "the dataset has {} cameras: choose one with `camera` ({})",
                        cameras.len(),
                        listed()
                    ),
                ))
            }
        }
    } else if features.contains_key(camera) {
        camera.to_string()
    } else {
        format!("observation.images.{camera}")
    };
    let images = match features
        .get(&key)
        .map(|f| f["dtype"].as_str().unwrap_or(""))
    {
        Some("video") => false,
        Some("image") => true,
        _ => {
            return Err(malformed(
                path,
                format!("no camera '{camera}' (the dataset's: {})", listed()),
            ))
        }
    };
    Ok((key, images))
}

/// The `(name, from, to)` episode ranges of `info.json`'s `splits` (`"train": "0:40"`).
fn parse_splits(path: &Path, info: &Value) -> Result<Vec<(String, i64, i64)>> {
    let mut splits = Vec::new();
    if let Some(map) = info["splits"].as_object() {
        for (name, range) in map {
            let parsed = range.as_str().and_then(|r| {
                let (a, b) = r.split_once(':')?;
                Some((a.trim().parse().ok()?, b.trim().parse().ok()?))
            });
            match parsed {
                Some((a, b)) => splits.push((name.clone(), a, b)),
                None => {
                    return Err(malformed(
                        path,
                        format!(
                        "field `splits.{name}` is {range}, expected \"FROM:TO\" (episode indices)"
                    ),
                    ))
                }
            }
        }
    }
    Ok(splits)
}

/// `task_index` → task text.
fn read_tasks(root: &Path, major: u32) -> Result<HashMap<i64, String>> {
    if major == 3 {
        let path = root.join("meta/tasks.parquet");
        let batches = read_columns(&path, &["task_index", "task", "__index_level_0__"])
            .map_err(|e| malformed(&path, format!("cannot read the task table: {e}")))?;
        let index = ints(&batches, "task_index").map_err(|e| malformed(&path, e))?;
        let texts = strings(&batches, "task")
            .or_else(|_| strings(&batches, "__index_level_0__"))
            .map_err(|e| malformed(&path, e))?;
        return Ok(index.into_iter().zip(texts).collect());
    }
    #[derive(Deserialize)]
    struct Line {
        task_index: i64,
        task: String,
    }
    let path = root.join("meta/tasks.jsonl");
    Ok(read_jsonl::<Line>(&path)?
        .into_iter()
        .map(|l| (l.task_index, l.task))
        .collect())
}

/// One JSON object per non-blank line.
fn read_jsonl<T: serde::de::DeserializeOwned>(path: &Path) -> Result<Vec<T>> {
    let text = std::fs::read_to_string(path).map_err(io(path))?;
    text.lines()
        .enumerate()
        .filter(|(_, l)| !l.trim().is_empty())
        .map(|(i, l)| {
            serde_json::from_str(l).map_err(|source| Error::Json {
                path: path.to_path_buf(),
                line: Some(i + 1),
                source,
            })
        })
        .collect()
}

/// One episode as the episodes table describes it.
struct EpisodeMeta {
    index: i64,
    length: usize,
    data_file: PathBuf,
    video: PathBuf,
    /// v3: where the episode starts in its video file (seconds).
    from_timestamp: f64,
    /// v3: the global index range `[from, to)`.
    range: Option<(i64, i64)>,
}

/// The episodes of the dataset, sorted by `episode_index`.
fn read_episodes(root: &Path, info: &Info, camera: &str) -> Result<Vec<EpisodeMeta>> {
    let mut out = if info.major == 3 {
        let mut out = Vec::new();
        for path in episode_tables(root)? {
            out.extend(read_episode_table(root, info, camera, &path)?);
        }
        out
    } else {
        read_episodes_v2(root, info, camera)?
    };
    out.sort_by_key(|e| e.index);
    if let Some(w) = out.windows(2).find(|w| w[0].index == w[1].index) {
        return Err(malformed(
            &root.join("meta"),
            format!(
                "episode {} is listed twice in the episode tables",
                w[0].index
            ),
        ));
    }
    Ok(out)
}

/// The v3 episode tables, `meta/episodes/chunk-*/file-*.parquet`, in name order (at least one).
fn episode_tables(root: &Path) -> Result<Vec<PathBuf>> {
    let dir = root.join("meta/episodes");
    let mut files = Vec::new();
    for chunk in crate::sources::read_dir_sorted(&dir)? {
        if chunk.is_dir() {
            files.extend(
                crate::sources::read_dir_sorted(&chunk)?
                    .into_iter()
                    .filter(|p| p.extension().is_some_and(|e| e == "parquet")),
            );
        }
    }
    if files.is_empty() {
        return Err(malformed(
            &dir,
            "no episode tables (meta/episodes/chunk-*/file-*.parquet)",
        ));
    }
    Ok(files)
}

/// The episodes one v3 episode table (at `path`) lists, in its order.
fn read_episode_table(
    root: &Path,
    info: &Info,
    camera: &str,
    path: &Path,
) -> Result<Vec<EpisodeMeta>> {
    let v = |c: &str| format!("videos/{camera}/{c}");
    let names = [
        "episode_index".to_string(),
        "length".to_string(),
        "data/chunk_index".to_string(),
        "data/file_index".to_string(),
        "dataset_from_index".to_string(),
        "dataset_to_index".to_string(),
        v("chunk_index"),
        v("file_index"),
        v("from_timestamp"),
    ];
    let refs: Vec<&str> = names.iter().map(String::as_str).collect();
    let bad = |e: String| malformed(path, format!("cannot read the episode table: {e}"));
    let batches = read_columns(path, &refs).map_err(bad)?;
    let col = |n: &str| ints(&batches, n).map_err(bad);
    let (episode, length) = (col(&names[0])?, col(&names[1])?);
    let (data_chunk, data_file) = (col(&names[2])?, col(&names[3])?);
    let (from, to) = (col(&names[4])?, col(&names[5])?);
    // An image camera has no video columns (its frames are in the data tables).
    let (video_chunk, video_file, from_ts) = if info.images {
        let n = episode.len();
        (vec![0; n], vec![0; n], vec![0.0; n])
    } else {
        let ts = floats(&batches, &names[8]).map_err(bad)?;
        (col(&names[6])?, col(&names[7])?, ts)
    };
    let mut out = Vec::with_capacity(episode.len());
    for i in 0..episode.len() {
        let data = fill(
            &info.data_path,
            &[
                ("chunk_index", Field::Int(data_chunk[i])),
                ("file_index", Field::Int(data_file[i])),
            ],
        )
        .map_err(|e| malformed(&root.join("meta/info.json"), e))?;
        let video = if info.images {
            String::new()
        } else {
            fill(
                &info.video_path,
                &[
                    ("video_key", Field::Text(camera)),
                    ("chunk_index", Field::Int(video_chunk[i])),
                    ("file_index", Field::Int(video_file[i])),
                ],
            )
            .map_err(|e| malformed(&root.join("meta/info.json"), e))?
        };
        out.push(EpisodeMeta {
            index: episode[i],
            length: length[i].max(0) as usize,
            data_file: root.join(data),
            video: root.join(video),
            from_timestamp: from_ts[i],
            range: Some((from[i], to[i])),
        });
    }
    Ok(out)
}

/// The episodes `meta/episodes.jsonl` (v2) lists, in its order.
fn read_episodes_v2(root: &Path, info: &Info, camera: &str) -> Result<Vec<EpisodeMeta>> {
    #[derive(Deserialize)]
    struct Line {
        episode_index: i64,
        length: usize,
    }
    let mut out = Vec::new();
    for line in read_jsonl::<Line>(&root.join("meta/episodes.jsonl"))? {
        let e = line.episode_index;
        let fields = [
            ("episode_chunk", Field::Int(e / info.chunks_size)),
            ("episode_index", Field::Int(e)),
            ("video_key", Field::Text(camera)),
        ];
        let bad = |e: String| malformed(&root.join("meta/info.json"), e);
        out.push(EpisodeMeta {
            index: e,
            length: line.length,
            data_file: root.join(fill(&info.data_path, &fields).map_err(bad)?),
            video: root.join(fill(&info.video_path, &fields).map_err(bad)?),
            from_timestamp: 0.0,
            range: None,
        });
    }
    Ok(out)
}

/// One frame's row of a data table.
#[derive(Debug, Clone, Copy)]
struct Row {
    frame_index: i64,
    index: i64,
    timestamp: f64,
    task_index: i64,
    /// Its position in the file.
    position: usize,
}

/// The rows of a data table by `episode_index`, in file order.
type Rows = BTreeMap<i64, Vec<Row>>;

fn read_rows(path: &Path) -> std::result::Result<Rows, String> {
    let names = [
        "episode_index",
        "frame_index",
        "index",
        "timestamp",
        "task_index",
    ];
    let batches = read_columns(path, &names)?;
    let episode = ints(&batches, names[0])?;
    let frame = ints(&batches, names[1])?;
    let index = ints(&batches, names[2])?;
    let time = floats(&batches, names[3])?;
    let task = ints(&batches, names[4])?;
    let mut rows = Rows::new();
    for i in 0..episode.len() {
        rows.entry(episode[i]).or_default().push(Row {
            frame_index: frame[i],
            index: index[i],
            timestamp: time[i],
            task_index: task[i],
            position: i,
        });
    }
    Ok(rows)
}

/// The video key `camera` names in the dataset at `root` (`observation.images.top` for
/// `top` too; empty: the dataset's only video camera), or why there is none.
pub fn resolve_camera(root: &Path, camera: &str) -> Result<String> {
    read_info(root, camera).map(|(_, key)| key)
}

/// Lists a LeRobot dataset (see the module doc); `spec.camera` is the video key (or empty
/// for the only one).
pub fn list_lerobot(spec: &SourceSpec) -> Result<Vec<Listed>> {
    let root = Path::new(&spec.path);
    let (info, camera) = read_info(root, &spec.camera)?;
    let tasks = read_tasks(root, info.major)?;
    let episodes = read_episodes(root, &info, &camera)?;
    let dataset = spec.dataset.clone().unwrap_or_else(|| {
        root.file_name()
            .and_then(|n| n.to_str())
            .unwrap_or("lerobot")
            .to_string()
    });
    let listing = Listing {
        spec,
        root,
        info: &info,
        camera: &camera,
        tasks: &tasks,
        dataset: &dataset,
    };
    // Each data table read once, however many episodes it holds.
    let mut tables: HashMap<PathBuf, std::result::Result<Rows, String>> = HashMap::new();
    let mut out = Vec::with_capacity(episodes.len());
    for ep in &episodes {
        let rows = tables.entry(ep.data_file.clone()).or_insert_with(|| {
            if ep.data_file.is_file() {
                read_rows(&ep.data_file)
            } else {
                Err("the data table is missing".to_string())
            }
        });
        out.push(listing.episode(ep, rows));
    }
    if out.is_empty() {
        return Err(malformed(root, "the episode tables list no episodes"));
    }
    Ok(out)
}

/// What listing the episodes of one LeRobot dataset needs.
struct Listing<'a> {
    spec: &'a SourceSpec,
    root: &'a Path,
    info: &'a Info,
    /// The camera's feature key.
    camera: &'a str,
    tasks: &'a HashMap<i64, String>,
    dataset: &'a str,
}

impl Listing<'_> {
    /// Episode `ep` as a trajectory (`table`: the rows of its data table, or why they cannot
    /// be read), or the record of what is wrong with it.
    fn episode(&self, ep: &EpisodeMeta, table: &std::result::Result<Rows, String>) -> Listed {
        let (spec, dataset) = (self.spec, self.dataset);
        let id = format!("{dataset}/episode_{:06}", ep.index);
        let record = |path: &Path, message: String| ErrorRecord {
            id: id.clone(),
            path: path.display().to_string(),
            message: format!("episode {}: {message}", ep.index),
        };
        let rows = match table {
            Err(e) => {
                return Err(record(
                    &ep.data_file,
                    format!("cannot read the data table: {e}"),
                ))
            }
            Ok(rows) => rows.get(&ep.index).cloned().unwrap_or_default(),
        };
        check_rows(ep, &rows).map_err(|message| record(&ep.data_file, message))?;
        let task_index = rows[0].task_index;
        let Some(task) = self.tasks.get(&task_index).map(|t| t.trim().to_string()) else {
            return Err(record(
                &ep.data_file,
                format!("task_index {task_index} of its first frame is not in the task table"),
            ));
        };
        if task.is_empty() {
            return Err(record(
                &ep.data_file,
                format!("task {task_index} has no text"),
            ));
        }
        let frames = self
            .frames(ep, &rows)
            .map_err(|message| record(&ep.video, message))?;
        let split = spec.split.clone().or_else(|| {
            self.info
                .splits
                .iter()
                .find(|(_, a, b)| (*a..*b).contains(&ep.index))
                .map(|(name, _, _)| name.clone())
        });
        Ok(TrajectorySource {
            id,
            dataset: dataset.to_string(),
            task,
            expert: spec.expert.unwrap_or(true),
            split,
            frames,
            source: format!("{}#episode_{}", self.root.display(), ep.index),
            lerobot: Some(LeRobotFrames {
                episode_index: ep.index,
                task_index,
                index: rows[0].index,
                frame_stride: spec.stride.max(1),
                length: rows.len(),
            }),
        })
    }

    /// Where episode `ep`'s frames are read: its `rows`' pictures in the data table, or its
    /// video at the rows' times; an error if that video is missing.
    fn frames(&self, ep: &EpisodeMeta, rows: &[Row]) -> std::result::Result<FrameSource, String> {
        let spec = self.spec;
        if self.info.images {
            // Pictures in the data table: the episode's rows by position in the file.
            let positions = rows.iter().map(|r| r.position).collect();
            return Ok(FrameSource::TableImages {
                table: ep.data_file.clone(),
                column: self.camera.to_string(),
                rows: select_frames(positions, spec.stride, spec.max_frames),
                root: self.root.to_path_buf(),
            });
        }
        if !ep.video.is_file() {
            let camera = self.camera;
            return Err(format!("the video of camera {camera} is missing"));
        }
        let times = rows
            .iter()
            .map(|r| ep.from_timestamp + r.timestamp)
            .collect();
        Ok(FrameSource::Clip {
            video: ep.video.clone(),
            times: select_frames(times, spec.stride, spec.max_frames),
        })
    }
}

/// Checks the episode's rows (in the data table's order) against its metadata.
fn check_rows(ep: &EpisodeMeta, rows: &[Row]) -> std::result::Result<(), String> {
    if rows.is_empty() {
        return Err("the data table has no rows of this episode".to_string());
    }
    if rows.len() != ep.length {
        return Err(format!(
            "the data table has {} rows of this episode, the episode table says length {}",
            rows.len(),
            ep.length
        ));
    }
    for (k, row) in rows.iter().enumerate() {
        if row.frame_index != k as i64 {
            return Err(format!(
                "row {k} of the episode has frame_index {}, expected {k} (frames 0, 1, … in order)",
                row.frame_index
            ));
        }
        let index = rows[0].index.checked_add(k as i64);
        if Some(row.index) != index {
            return Err(format!(
                "frame {k} has index {}, expected {} (consecutive global indices)",
                row.index,
                rows[0].index.saturating_add(k as i64)
            ));
        }
        if !row.timestamp.is_finite() || row.timestamp < 0.0 {
            return Err(format!("frame {k} has timestamp {}", row.timestamp));
        }
        if k > 0 && row.timestamp <= rows[k - 1].timestamp {
            return Err(format!(
                "frame {k} has timestamp {} s, frame {} {} s: timestamps must increase",
                row.timestamp,
                k - 1,
                rows[k - 1].timestamp
            ));
        }
    }
    if let Some((from, to)) = ep.range {
        let (first, end) = (
            rows[0].index,
            rows[0].index.saturating_add(rows.len() as i64),
        );
        if (first, end) != (from, to) {
            return Err(format!("its rows have index {first}..{end}, the episode table says dataset_from_index..dataset_to_index = {from}..{to}"));
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fills_lerobot_path_templates() {
        let v3 = "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4";
        let filled = fill(
            v3,
            &[
                ("video_key", Field::Text("observation.images.top")),
                ("chunk_index", Field::Int(1)),
                ("file_index", Field::Int(12)),
            ],
        )
        .unwrap();
        assert_eq!(
            filled,
            "videos/observation.images.top/chunk-001/file-012.mp4"
        );
        let v2 = "data/chunk-{episode_chunk:03d}/episode_{episode_index:06d}.parquet";
        let filled = fill(
            v2,
            &[
                ("episode_chunk", Field::Int(0)),
                ("episode_index", Field::Int(42)),
            ],
        )
        .unwrap();
        assert_eq!(filled, "data/chunk-000/episode_000042.parquet");
        assert!(fill("{nope}", &[]).unwrap_err().contains("unknown field"));
        assert!(fill("a{b", &[]).unwrap_err().contains("unclosed"));
    }

    #[test]
    fn stored_frames_map_back_to_the_dataset() {
        let frames = LeRobotFrames {
            episode_index: 3,
            task_index: 1,
            index: 100,
            frame_stride: 2,
            length: 8,
        };
        assert_eq!(frames.frame(0), (0, 100));
        assert_eq!(frames.frame(3), (6, 106));
        assert!(!frames.is_whole(4));
        let whole = LeRobotFrames {
            frame_stride: 1,
            ..frames
        };
        assert!(whole.is_whole(8) && !whole.is_whole(7));
    }
}
