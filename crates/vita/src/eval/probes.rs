//! Shortcut probes (`EvalPlan::probes`): every expert trajectory of the table's rows scored
//! again reversed in time, shuffled (seeded), and with another task's instruction of the same
//! dataset. A value function that reads progress from the frames flips its VOC when time runs
//! backwards and falls to about 0 when the order is gone; one that listens to the language
//! falls when the instruction is not the video's. A drift that ignores the frames (the clock
//! of sequential test-time training) keeps its VOC under both.

use rand::seq::SliceRandom;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::Serialize;

use super::load::{Dataset, Trajectory};
use super::{cell, score_dataset, Cell, Scoring};
use crate::error::Result;
use crate::event::OnEvent;
use crate::method::Method;

/// One method's probes on one dataset.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ProbeCells {
    /// VOC with every trajectory played backwards.
    pub reversed: Cell,
    /// VOC with every trajectory's frames in a seeded random order.
    pub shuffled: Cell,
    /// VOC with each trajectory's instruction replaced by that of the next trajectory of the
    /// dataset with another task (`None` when the dataset has one task).
    pub other_task: Option<Cell>,
    /// The mean value over the frames of the trajectories with their own instruction.
    pub value_own_task: f64,
    /// The same with another task's instruction, over the same trajectories.
    pub value_other_task: Option<f64>,
}

/// The probes of one method, per row of [`super::EvalReport::rows`].
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Probes {
    /// The method's label.
    pub label: String,
    /// One entry per row.
    pub rows: Vec<ProbeCells>,
}

/// `ds` with each trajectory changed by `f` (trajectories `f` drops are left out).
fn probed(ds: &Dataset, mut f: impl FnMut(usize, &Trajectory) -> Option<Trajectory>) -> Dataset {
    Dataset {
        name: ds.name.clone(),
        expert: ds.expert,
        trajectories: ds
            .trajectories
            .iter()
            .enumerate()
            .filter_map(|(i, t)| f(i, t))
            .collect(),
    }
}

/// A trajectory with its frames in the order `order` and the instruction `text`.
fn reordered(t: &Trajectory, order: &[usize], text: &[f32]) -> Trajectory {
    let d = t.text.len().max(1);
    let mut image = Vec::with_capacity(t.image.len());
    for &k in order {
        image.extend_from_slice(&t.image[k * d..(k + 1) * d]);
    }
    Trajectory {
        id: t.id.clone(),
        task: t.task.clone(),
        image,
        text: text.to_vec(),
    }
}

/// The probes of `method` (scored as `how`) on `ds`; `seed` makes the shuffles.
pub(super) fn probe_dataset(
    method: &Method,
    ds: &Dataset,
    how: &Scoring<'_>,
    boot: &vita_metrics::BootstrapConfig,
    seed: u64,
    on_event: OnEvent<'_>,
) -> Result<ProbeCells> {
    let frames = |t: &Trajectory| t.image.len() / t.text.len().max(1);
    let reversed = probed(ds, |_, t| {
        let order: Vec<usize> = (0..frames(t)).rev().collect();
        Some(reordered(t, &order, &t.text))
    });
    let shuffled = probed(ds, |i, t| {
        let mut order: Vec<usize> = (0..frames(t)).collect();
        order.shuffle(&mut ChaCha8Rng::seed_from_u64(
            seed ^ (i as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15),
        ));
        Some(reordered(t, &order, &t.text))
    });
    // The next trajectory (cyclically) whose task is another.
    let n = ds.trajectories.len();
    let other = |i: usize| {
        (1..n)
            .map(|k| &ds.trajectories[(i + k) % n])
            .find(|o| o.task != ds.trajectories[i].task)
    };
    let swapped = probed(ds, |i, t| {
        let o = other(i)?;
        let order: Vec<usize> = (0..frames(t)).collect();
        Some(reordered(t, &order, &o.text))
    });
    let own = probed(ds, |i, t| {
        other(i).map(|_| reordered(t, &(0..frames(t)).collect::<Vec<_>>(), &t.text))
    });
    let name = &ds.name;
    let score = |d: &Dataset, on_event: OnEvent<'_>| -> Result<(Cell, f64)> {
        let scored = score_dataset(method, d, how, on_event)?;
        Ok((cell(&scored, boot, name)?, scored.mean_value()))
    };
    let (reversed, _) = score(&reversed, on_event)?;
    let (shuffled, _) = score(&shuffled, on_event)?;
    let (other_task, value_own_task, value_other_task) = if swapped.trajectories.is_empty() {
        let (_, v) = score(ds, on_event)?;
        (None, v, None)
    } else {
        let (c, v_other) = score(&swapped, on_event)?;
        let (_, v_own) = score(&own, on_event)?;
        (Some(c), v_own, Some(v_other))
    };
    Ok(ProbeCells {
        reversed,
        shuffled,
        other_task,
        value_own_task,
        value_other_task,
    })
}
