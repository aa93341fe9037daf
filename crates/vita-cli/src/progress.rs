//! The one progress printer: an indicatif bar when stderr is a terminal, otherwise a plain
//! line every few seconds (for logs of cluster jobs).

use std::io::IsTerminal;
use std::time::{Duration, Instant};

use indicatif::{ProgressBar, ProgressStyle};

/// Progress over a known number of units (frames, trajectories, steps).
pub struct Progress {
    bar: Option<ProgressBar>,
    what: &'static str,
    total: u64,
    done: u64,
    started: Instant,
    last_line: Instant,
}

impl Progress {
    /// Starts counting `total` units called `what` (e.g. "frames").
    pub fn new(total: u64, what: &'static str) -> Self {
        let bar = std::io::stderr().is_terminal().then(|| {
            let bar = ProgressBar::new(total);
            bar.set_style(
                ProgressStyle::with_template(&format!(
                    "{{elapsed_precise}} [{{bar:40}}] {{pos}}/{{len}} {what} {{per_sec}} ETA {{eta}} {{msg}}"
                ))
                .expect("valid template")
                .progress_chars("=> "),
            );
            bar
        });
        Progress {
            bar,
            what,
            total,
            done: 0,
            started: Instant::now(),
            last_line: Instant::now(),
        }
    }

    /// Adds `n` finished units; `msg` says what is going on.
    pub fn advance(&mut self, n: u64, msg: &str) {
        self.done += n;
        match &self.bar {
            Some(bar) => {
                bar.set_message(msg.to_string());
                bar.inc(n);
            }
            None if self.last_line.elapsed() >= Duration::from_secs(5)
                || self.done >= self.total =>
            {
                self.last_line = Instant::now();
                let secs = self.started.elapsed().as_secs_f64().max(1e-9);
                eprintln!(
                    "{}/{} {} ({:.1}/s) {msg}",
                    self.done,
                    self.total,
                    self.what,
                    self.done as f64 / secs
                );
            }
            None => {}
        }
    }

    /// Ends the bar.
    pub fn finish(self) {
        if let Some(bar) = self.bar {
            bar.finish_and_clear();
        }
    }
}
