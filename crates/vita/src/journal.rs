//! Resume files of long runs (`vita relabel`, the LeRobot tables): a header line with the
//! run's settings, then one JSON line per finished unit of work (an episode), appended and
//! flushed as each finishes. A rerun with the same settings takes the finished units back; a
//! line cut by a crash is the last one and is done again; other settings start over.

use std::io::Write;
use std::path::{Path, PathBuf};

use serde::de::DeserializeOwned;
use serde::{Deserialize, Serialize};

use crate::error::{io, Result};
use crate::event::{log, OnEvent};

/// The resume file of `output`: `.<name>.<kind>.jsonl` beside it.
pub(crate) fn resume_file(output: &Path, kind: &str) -> PathBuf {
    let name = output
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    output.with_file_name(format!(".{name}.{kind}.jsonl"))
}

/// The first line.
#[derive(Serialize, Deserialize)]
struct Header {
    settings: serde_json::Value,
}

/// A resume file open for appending.
pub(crate) struct Journal {
    path: PathBuf,
    file: std::fs::File,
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
                for line in lines {
                    let Ok(line) = serde_json::from_str::<T>(line) else {
                        break;
                    };
                    if keep(&line) {
                        done.push(line);
                    }
                }
                let n = done.len();
                let message = format!(
                    "resuming: {n} of {total} {unit} done earlier ({})",
                    path.display()
                );
                log(on_event, &message);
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
        for line in &done {
            text.push_str(&serde_json::to_string(line).expect("json"));
            text.push('\n');
        }
        vita_artifacts::write_atomic(path, text.as_bytes())?;
        let file = std::fs::OpenOptions::new()
            .append(true)
            .open(path)
            .map_err(io(path))?;
        let journal = Journal {
            path: path.to_path_buf(),
            file,
        };
        Ok((journal, done))
    }

    /// Appends one finished unit, flushed.
    pub(crate) fn append<T: Serialize>(&mut self, line: &T) -> Result<()> {
        let text = serde_json::to_string(line).expect("serializable");
        writeln!(self.file, "{text}")
            .and_then(|()| self.file.flush())
            .map_err(io(&self.path))
    }

    /// Removes the file: the run's output is written.
    pub(crate) fn finish(self) {
        drop(self.file);
        let _ = std::fs::remove_file(&self.path);
    }
}
