//! The synthetic world and the pretraining corpus of `vita-synth`, with progress events.

use std::path::Path;

use vita_core::{Error, Event, Result};
use vita_synth::{CorpusConfig, SynthConfig};

/// Writes the procedural benchmark world into `out` (or finds it there already), reporting
/// progress (trajectories) and a summary through `on_event`.
pub fn synthesize(
    out: &Path,
    config: &SynthConfig,
    on_event: &mut dyn FnMut(Event<'_>),
) -> Result<vita_synth::Summary> {
    let total = vita_synth::total_trajectories(config) as u64;
    on_event(Event::Begin {
        total,
        unit: "trajectories",
    });
    let started = std::time::Instant::now();
    let summary = vita_synth::generate(out, config, |_, _| {
        on_event(Event::Advance { n: 1, message: "" })
    })
    .map_err(Error::other)?;
    on_event(Event::End);
    let line = if summary.trajectories == 0 {
        format!("{}: already holds this world", out.display())
    } else {
        let secs = started.elapsed().as_secs_f64();
        format!(
            "{}: {} trajectories, {} frames in {secs:.1} s ({:.0} trajectories/s)",
            out.display(),
            summary.trajectories,
            summary.frames,
            summary.trajectories as f64 / secs.max(1e-9)
        )
    };
    on_event(Event::Log(&line));
    Ok(summary)
}

/// Writes the pretraining corpus into `out` (or finds it there already), reporting progress
/// (frames) and a summary through `on_event`.
pub fn synthesize_corpus(
    out: &Path,
    config: &CorpusConfig,
    on_event: &mut dyn FnMut(Event<'_>),
) -> Result<vita_synth::CorpusSummary> {
    on_event(Event::Begin {
        total: config.pairs as u64,
        unit: "frames",
    });
    let started = std::time::Instant::now();
    let summary = vita_synth::generate_corpus(out, config, |_, _| {
        on_event(Event::Advance { n: 1, message: "" })
    })
    .map_err(Error::other)?;
    on_event(Event::End);
    let line = if summary.pairs == 0 {
        format!("{}: already holds this corpus", out.display())
    } else {
        format!(
            "{}: {} frames, {} captions in {:.1} s (seed {})",
            out.display(),
            summary.pairs,
            summary.captions,
            started.elapsed().as_secs_f64(),
            config.seed
        )
    };
    on_event(Event::Log(&line));
    Ok(summary)
}
