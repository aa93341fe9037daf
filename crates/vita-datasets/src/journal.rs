//! Resume files of long runs (`vita relabel`, the LeRobot tables): a header line with the
//! run's settings, then one JSON line per finished unit of work (an episode), appended and
//! flushed as each finishes. A rerun with the same settings takes the finished units back; a
//! line cut by a crash is the last one and is done again; other settings start over.
//!
//! Each line carries a check (`sha256` of the settings and the unit), so a line edited by
//! hand, or damaged, is done again rather than copied into the output. A run that stops with
//! an error before it finishes any unit leaves no resume file.

use std::io::Write;
use std::path::{Path, PathBuf};

use serde::de::DeserializeOwned;
use serde::{Deserialize, Serialize};

use vita_core::{io, Result};
use vita_core::{log, OnEvent};

/// The resume file of `output`: `.<name>.<kind>.jsonl` beside it.
pub(crate) fn resume_file(output: &Path, kind: &str) -> PathBuf {
    let name = output
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    output.with_file_name(format!(".{name}.{kind}.jsonl"))
}

/// sha256 of the weights of `method`'s checkpoint (`None` for a training-free method): what
/// a resume journal and the provenance of a relabelled file record, so that a checkpoint
/// retrained in place starts the work over.
pub(crate) fn checkpoint_sha256(method: &vita_core::Method) -> Result<Option<String>> {
    use sha2::Digest;
    let Some(dir) = method.checkpoint() else {
        return Ok(None);
    };
    let path = dir.join("model.safetensors");
    let mut file = std::fs::File::open(&path).map_err(io(&path))?;
    let mut hasher = sha2::Sha256::new();
    std::io::copy(&mut file, &mut hasher).map_err(io(&path))?;
    Ok(Some(
        hasher
            .finalize()
            .iter()
            .map(|b| format!("{b:02x}"))
            .collect(),
    ))
}

/// The first line.
#[derive(Serialize, Deserialize)]
struct Header {
    settings: serde_json::Value,
}

/// One finished unit and its check.
#[derive(Serialize, Deserialize)]
struct Line<T> {
    #[serde(flatten)]
    unit: T,
    check: String,
}

/// The check of `unit` under `settings`: sha256 of both as JSON.
fn check_of(settings: &serde_json::Value, unit: &impl Serialize) -> String {
    use sha2::Digest;
    let mut hasher = sha2::Sha256::new();
    hasher.update(settings.to_string().as_bytes());
    hasher.update(b"\n");
    hasher.update(serde_json::to_string(unit).expect("json").as_bytes());
    hasher
        .finalize()
        .iter()
        .map(|b| format!("{b:02x}"))
        .collect()
}

/// Prepares writing the file `output` (the `--out` of the run): its folder must exist and
/// it must not be a folder (both refused before any work); takes the lock beside it, so a
/// second run writing the same file is refused at once; and removes the temporary files a
/// killed run left beside it. Hold the lock until the output is written.
pub(crate) fn claim_output(output: &Path) -> Result<vita_artifacts::FolderLock> {
    if let Some(why) = vita_artifacts::output_file_problem(output) {
        return Err(vita_core::Error::setting("out", output.display(), why));
    }
    let lock = vita_artifacts::FolderLock::acquire_beside(output)?;
    vita_artifacts::remove_stale_temporaries(output)?;
    Ok(lock)
}

/// A resume file open for appending.
pub(crate) struct Journal {
    path: PathBuf,
    file: Option<std::fs::File>,
    settings: serde_json::Value,
    /// Units in the file (resumed and appended).
    units: usize,
}

impl Drop for Journal {
    /// A run that ends before finishing a unit leaves nothing to resume: the file goes.
    fn drop(&mut self) {
        if self.file.take().is_some() && self.units == 0 {
            let _ = std::fs::remove_file(&self.path);
        }
    }
}

impl Journal {
    /// Opens the resume file `path` of a run with `settings`: returns the lines an interrupted
    /// run with the same settings finished that `keep` accepts, and writes the file anew
    /// (atomically) with the header and just those. `total` and `unit` say in the log how
    /// much there is ("resuming: 2 of 3 episodes done earlier").
    pub(crate) fn open<T: Serialize + DeserializeOwned>(
        path: &Path,
        settings: &serde_json::Value,
        mut keep: impl FnMut(&T) -> bool,
        (total, unit): (usize, &str),
        on_event: OnEvent<'_>,
    ) -> Result<(Journal, Vec<T>)> {
        let mut done = Vec::new();
        if let Ok(text) = std::fs::read_to_string(path) {
            let mut lines = text.lines();
            let header: Option<Header> = lines.next().and_then(|l| serde_json::from_str(l).ok());
            if header.is_some_and(|h| h.settings == *settings) {
                let mut damaged = 0;
                for line in lines {
                    let Ok(line) = serde_json::from_str::<Line<T>>(line) else {
                        break;
                    };
                    if line.check != check_of(settings, &line.unit) {
                        damaged += 1;
                    } else if keep(&line.unit) {
                        done.push(line.unit);
                    }
                }
                let n = done.len();
                let message = format!(
                    "resuming: {n} of {total} {unit} done earlier ({})",
                    path.display()
                );
                log(on_event, &message);
                if damaged > 0 {
                    let message = format!("note: {damaged} line(s) of {} do not match their check (edited or damaged): those {unit} are done again", path.display());
                    log(on_event, &message);
                }
            } else {
                let message = format!(
                    "note: {} was made with other settings or input; starting over",
                    path.display()
                );
                log(on_event, &message);
            }
        }
        let header = Header {
            settings: settings.clone(),
        };
        let mut text = serde_json::to_string(&header).expect("json") + "\n";
        for unit in &done {
            text.push_str(&line_of(settings, unit));
            text.push('\n');
        }
        vita_artifacts::write_atomic(path, text.as_bytes())?;
        let file = std::fs::OpenOptions::new()
            .append(true)
            .open(path)
            .map_err(io(path))?;
        let journal = Journal {
            path: path.to_path_buf(),
            file: Some(file),
            settings: settings.clone(),
            units: done.len(),
        };
        Ok((journal, done))
    }

    /// Appends one finished unit, flushed.
    pub(crate) fn append<T: Serialize>(&mut self, unit: &T) -> Result<()> {
        let text = line_of(&self.settings, unit);
        let file = self.file.as_mut().expect("open until dropped");
        writeln!(file, "{text}")
            .and_then(|()| file.flush())
            .map_err(io(&self.path))?;
        self.units += 1;
        Ok(())
    }

    /// Finished units in the file (resumed and appended).
    pub(crate) fn units(&self) -> usize {
        self.units
    }

    /// The file's path.
    pub(crate) fn path(&self) -> &Path {
        &self.path
    }

    /// Removes the file: the run's output is written.
    pub(crate) fn finish(mut self) {
        self.file.take();
        let _ = std::fs::remove_file(&self.path);
    }
}

/// `unit` as a line of the file, with its check.
fn line_of<T: Serialize>(settings: &serde_json::Value, unit: &T) -> String {
    let line = Line {
        unit,
        check: check_of(settings, unit),
    };
    serde_json::to_string(&line).expect("serializable")
}
