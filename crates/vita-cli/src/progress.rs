//! The one progress printer: an indicatif bar when stderr is a terminal, otherwise a plain
//! line every few seconds (for logs of cluster jobs); the libraries' other events as lines
//! on stderr.

use std::io::IsTerminal;
use std::time::{Duration, Instant};

use indicatif::{ProgressBar, ProgressStyle};
use vita::Event;

/// Progress over a known number of units (frames, trajectories, steps).
struct Progress {
    bar: Option<ProgressBar>,
    what: &'static str,
    total: u64,
    done: u64,
    started: Instant,
    last_line: Instant,
    /// Units done when the last line was printed.
    done_at_last_line: u64,
}

impl Progress {
    /// Starts counting `total` units called `what` (e.g. "frames").
    fn new(total: u64, what: &'static str) -> Self {
        let bar = std::io::stderr().is_terminal().then(|| {
            let bar = ProgressBar::new(total);
            let template = format!(
                "{{elapsed_precise}} [{{bar:40}}] {{pos}}/{{len}} {what} {{per_sec}} ETA {{eta}} {{msg}}"
            );
            if let Ok(style) = ProgressStyle::with_template(&template) {
                bar.set_style(style.progress_chars("=> "));
            }
            bar
        });
        let now = Instant::now();
        Progress {
            bar,
            what,
            total,
            done: 0,
            started: now,
            last_line: now,
            done_at_last_line: 0,
        }
    }

    /// Adds `n` finished units; `msg` says what is going on.
    fn advance(&mut self, n: u64, msg: &str) {
        self.done += n;
        match &self.bar {
            Some(bar) => {
                bar.set_message(msg.to_string());
                bar.inc(n);
            }
            None if self.last_line.elapsed() >= Duration::from_secs(5)
                || self.done >= self.total =>
            {
                // The run's average and the rate since the last line (a slow start, a
                // cache or a stall shows in the second).
                let secs = self.started.elapsed().as_secs_f64().max(1e-9);
                let rate = self.done as f64 / secs;
                let since = self.last_line.elapsed().as_secs_f64().max(1e-9);
                let recent = (self.done - self.done_at_last_line) as f64 / since;
                self.last_line = Instant::now();
                self.done_at_last_line = self.done;
                eprintln!(
                    "{}/{} {} ({rate:.1}/s, recent {recent:.1}/s) {msg}",
                    self.done, self.total, self.what
                );
            }
            None => {}
        }
    }
}

/// Shows a library's [`Event`]s on stderr.
#[derive(Default)]
pub struct Printer {
    progress: Option<Progress>,
}

impl Printer {
    /// Shows one event.
    pub fn show(&mut self, event: Event<'_>) {
        match event {
            Event::Begin { total, unit } => self.progress = Some(Progress::new(total, unit)),
            Event::Advance { n, message } => {
                if let Some(p) = &mut self.progress {
                    p.advance(n, message);
                }
            }
            Event::End => {
                if let Some(bar) = self.progress.take().and_then(|p| p.bar) {
                    bar.finish_and_clear();
                }
            }
            Event::Log(line) => {
                let line = crate::output::with_flags(line);
                match self.progress.as_ref().and_then(|p| p.bar.as_ref()) {
                    Some(bar) => bar.suspend(|| eprintln!("{line}")),
                    None => eprintln!("{line}"),
                }
            }
            Event::Step { what, command } => eprintln!("\n==> {what}\n$ {command}"),
            _ => {}
        }
    }
}
