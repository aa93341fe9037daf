//! Shortcut probes (`EvalPlan::probes`): every expert trajectory of the table's rows scored
//! again reversed in time, shuffled (seeded), with another task's instruction of the same
//! dataset, and with the opposite instruction where there is one ([`opposite_instruction`]:
//! open ↔ close, put in ↔ take out, …). A value function that reads progress from the frames
//! flips its VOC when time runs backwards and falls to about 0 when the order is gone; one
//! that listens to the language falls when the instruction is not the video's, and should
//! fall along the video with the opposite one. A drift that ignores the frames (the clock of
//! sequential test-time training) keeps its VOC under all of them.

use std::collections::HashMap;

use rand::seq::SliceRandom;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::Serialize;

use super::load::{Dataset, Trajectory};
use super::{cell, score_dataset, Cell, Scoring};
use vita_core::Method;
use vita_core::OnEvent;
use vita_core::Result;

/// The trajectories of a dataset scored with another instruction than their own.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct InstructionSwap {
    /// VOC with the other instruction.
    pub voc: Cell,
    /// Mean VOC of the same trajectories with their own instruction.
    pub own_voc: f64,
    /// Mean value over their frames with the other instruction.
    pub value: f64,
    /// Mean value over their frames with their own instruction.
    pub own_value: f64,
}

/// One method's probes on one dataset.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ProbeCells {
    /// VOC with every trajectory played backwards.
    pub reversed: Cell,
    /// VOC with every trajectory's frames in a seeded random order.
    pub shuffled: Cell,
    /// Each trajectory with the instruction of the next trajectory of the dataset with
    /// another task (`None` when the dataset has one task).
    pub other_task: Option<InstructionSwap>,
    /// Each trajectory whose instruction has an opposite ([`opposite_instruction`]) with that
    /// opposite (`None` when none has one, or its embedding is not at hand: neither the
    /// text of a trajectory of the stores nor embedded with the plan's encoder).
    pub opposite_task: Option<InstructionSwap>,
}

/// The probes of one method, per row of [`super::EvalReport::rows`].
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Probes {
    /// The method's label.
    pub label: String,
    /// One entry per row.
    pub rows: Vec<ProbeCells>,
}

/// Word pairs swapped to make an instruction's opposite.
const OPPOSITE_WORDS: [(&str, &str); 10] = [
    ("open", "close"),
    ("close", "open"),
    ("opened", "closed"),
    ("closed", "open"),
    ("left", "right"),
    ("right", "left"),
    ("push", "pull"),
    ("pull", "push"),
    ("raise", "lower"),
    ("lower", "raise"),
];

/// The instruction that undoes `task`, where the wording makes one plain: "put the X in
/// (into, on) the Y" ↔ "take the X out of (off) the Y" for a single clause, "turn on" ↔ "turn
/// off", and otherwise the words open ↔ close (closed, opened), left ↔ right, push ↔ pull,
/// raise ↔ lower. `None` when no rule applies (stacking, picking up and putting back, …).
///
/// ```
/// use vita_protocol::opposite_instruction as opp;
/// assert_eq!(opp("put the red ball in the bowl").unwrap(), "take the red ball out of the bowl");
/// assert_eq!(opp("take the red ball off the plate").unwrap(), "put the red ball on the plate");
/// assert_eq!(opp("Close the drawer.").unwrap(), "open the drawer.");
/// assert_eq!(opp("sweep the objects to the left side").unwrap(), "sweep the objects to the right side");
/// assert_eq!(opp("stack the red block on the blue block"), None);
/// ```
pub fn opposite_instruction(task: &str) -> Option<String> {
    let t = task.trim().to_lowercase();
    if !t.contains(" and ") {
        let forms = [
            ("put the ", " into the ", "take the ", " out of the "),
            ("put the ", " in the ", "take the ", " out of the "),
            ("put the ", " on the ", "take the ", " off the "),
            ("take the ", " out of the ", "put the ", " in the "),
            ("take the ", " off the ", "put the ", " on the "),
        ];
        for (verb, prep, to_verb, to_prep) in forms {
            if let Some((x, y)) = t.strip_prefix(verb).and_then(|r| r.split_once(prep)) {
                return Some(format!("{to_verb}{x}{to_prep}{y}"));
            }
        }
        for (a, b) in [("turn on ", "turn off "), ("turn off ", "turn on ")] {
            if let Some(rest) = t.strip_prefix(a) {
                return Some(format!("{b}{rest}"));
            }
        }
    }
    let mut changed = false;
    let words: Vec<String> = t
        .split(' ')
        .map(|w| {
            let core = w.trim_end_matches(|c: char| c.is_ascii_punctuation());
            match OPPOSITE_WORDS.iter().find(|(a, _)| *a == core) {
                Some((_, b)) => {
                    changed = true;
                    format!("{b}{}", &w[core.len()..])
                }
                None => w.to_string(),
            }
        })
        .collect();
    changed.then(|| words.join(" "))
}

/// Embeds a text with the stores' encoder.
pub(super) type Embed<'a> = dyn FnMut(&str) -> Result<Vec<f32>> + 'a;

/// The embeddings of the opposite instructions of `tasks`, keyed by the task: taken from
/// `known` (task text → embedding, e.g. every trajectory of the stores) when the opposite is
/// one of those texts, else made by `embed` (the stores' encoder), else left out.
pub(super) fn opposite_embeddings<'a>(
    tasks: impl IntoIterator<Item = &'a str>,
    known: &HashMap<String, Vec<f32>>,
    mut embed: Option<&mut Embed<'_>>,
) -> Result<HashMap<String, Vec<f32>>> {
    let mut out = HashMap::new();
    for task in tasks {
        if out.contains_key(task) {
            continue;
        }
        let Some(opposite) = opposite_instruction(task) else {
            continue;
        };
        let found = known
            .iter()
            .find(|(k, _)| k.trim().to_lowercase() == opposite)
            .map(|(_, v)| v.clone());
        let embedding = match (found, embed.as_mut()) {
            (Some(v), _) => v,
            (None, Some(f)) => f(&opposite)?,
            (None, None) => continue,
        };
        out.insert(task.to_string(), embedding);
    }
    Ok(out)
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

/// The probes of `method` (scored as `how`) on `ds`; `seed` makes the shuffles; `opposites`
/// holds the embeddings of the opposite instructions by task ([`opposite_embeddings`]).
pub(super) fn probe_dataset(
    method: &Method,
    ds: &Dataset,
    how: &Scoring<'_>,
    boot: &vita_metrics::BootstrapConfig,
    seed: u64,
    opposites: &HashMap<String, Vec<f32>>,
    on_event: OnEvent<'_>,
) -> Result<ProbeCells> {
    let frames = |t: &Trajectory| t.image.len() / t.text.len().max(1);
    let in_order = |t: &Trajectory| (0..frames(t)).collect::<Vec<_>>();
    let reversed = probed(ds, |_, t| {
        let order: Vec<usize> = (0..frames(t)).rev().collect();
        Some(reordered(t, &order, &t.text))
    });
    let shuffled = probed(ds, |i, t| {
        let mut order = in_order(t);
        order.shuffle(&mut ChaCha8Rng::seed_from_u64(
            seed ^ (i as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15),
        ));
        Some(reordered(t, &order, &t.text))
    });
    let name = &ds.name;
    let score = |d: &Dataset, on_event: OnEvent<'_>| -> Result<(Cell, f64)> {
        let scored = score_dataset(method, d, how, on_event)?;
        Ok((cell(&scored, boot, name)?, scored.mean_value()))
    };
    // The trajectories that `text` gives another instruction, scored with it and with
    // their own.
    let swap = |text: &dyn Fn(usize) -> Option<Vec<f32>>,
                on_event: OnEvent<'_>|
     -> Result<Option<InstructionSwap>> {
        let swapped = probed(ds, |i, t| Some(reordered(t, &in_order(t), &text(i)?)));
        if swapped.trajectories.is_empty() {
            return Ok(None);
        }
        let own = probed(ds, |i, t| {
            text(i).map(|_| reordered(t, &in_order(t), &t.text))
        });
        let (voc, value) = score(&swapped, on_event)?;
        let (own_cell, own_value) = score(&own, on_event)?;
        Ok(Some(InstructionSwap {
            voc,
            own_voc: own_cell.voc,
            value,
            own_value,
        }))
    };
    let (reversed, _) = score(&reversed, on_event)?;
    let (shuffled, _) = score(&shuffled, on_event)?;
    // The next trajectory (cyclically) whose task is another.
    let n = ds.trajectories.len();
    let other = |i: usize| {
        (1..n)
            .map(|k| &ds.trajectories[(i + k) % n])
            .find(|o| o.task != ds.trajectories[i].task)
            .map(|o| o.text.clone())
    };
    let opposite = |i: usize| opposites.get(&ds.trajectories[i].task).cloned();
    Ok(ProbeCells {
        reversed,
        shuffled,
        other_task: swap(&other, on_event)?,
        opposite_task: swap(&opposite, on_event)?,
    })
}
