//! How long work reports what it is doing: the library never prints; it calls the caller's
//! `on_event` with an [`Event`], and the caller draws a progress bar, logs, or ignores it.

/// What a long-running call reports.
#[derive(Debug, Clone, Copy, PartialEq)]
#[non_exhaustive]
pub enum Event<'a> {
    /// Work of `total` units called `unit` (frames, trajectories, steps) begins.
    Begin {
        /// Units to do.
        total: u64,
        /// What a unit is.
        unit: &'static str,
    },
    /// `n` more units are done; `message` says what is going on.
    Advance {
        /// Units just done.
        n: u64,
        /// What is going on (a trajectory id, the loss, a method's label).
        message: &'a str,
    },
    /// The work that began last is over.
    End,
    /// A line worth telling the user (`note: …`, `resuming …`, a summary).
    Log(&'a str),
    /// The demo starts one of its steps; `command` is the `vita` command that does the same.
    Step {
        /// What the step does.
        what: &'a str,
        /// The equivalent command line.
        command: &'a str,
    },
}

/// An `on_event` that ignores everything.
pub fn quiet(_: Event<'_>) {}

/// `on_event` as the functions take it.
pub type OnEvent<'f> = &'f mut dyn FnMut(Event<'_>);

/// Sends `Event::Log(text)`.
pub fn log(on_event: &mut dyn FnMut(Event<'_>), text: &str) {
    on_event(Event::Log(text));
}
