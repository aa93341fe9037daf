//! A procedural benchmark world for VITA, shipped as code: an arm (links, gripper) moving
//! objects on a table, with a language task per trajectory, camera noise and distractors,
//! rendered in pure Rust and written in the BridgeData V2 raw layout
//! (`<dataset>/raw/traj_group0/traj<i>/images0/im_<t>.jpg` + `lang.txt`) so that it goes
//! through the same reader as real data. Deterministic for a seed.
//!
//! Two versions of the world's looks and rules can be written ([`SynthConfig::world_version`]):
//! **3**, the default, where every fact a task's progress depends on is geometry an encoder
//! can read — square frames the table fills; objects about a seventh of the frame across,
//! containers and the drawer a third; an object in (on) a container well inside its rim and
//! any other a clear gap outside it; a held object lifted over its shadow between closed
//! fingers; a stacked block half over the one below; an open drawer's inside dark — and
//! **2**, the world through vita 0.2 (objects a few pixels across in a 4:3 frame), rendered
//! bit-identically so that its stores and results keep their meaning.
//!
//! The splits mirror the paper's evaluation (sec. 4.3, Table 1): `synth_train` (putting an
//! object in or on a container and taking one out, one arm, four scenes), `synth_test_id`
//! (the same distribution, other seeds), `synth_env_shift` (new backgrounds and layouts),
//! `synth_new_tasks` (sweeping, stacking, opening and closing a drawer),
//! `synth_embodiment` (another arm and viewpoint), `synth_both_shifts` (both),
//! `scripted_synth_pnp` (a non-expert controller in the training world, for BinVOC: missed
//! grasps and retries, drops, long pauses, the wrong object, moving away and back, stopping
//! short; its folder name marks it scripted for the reader), `synth_val` (the training
//! distribution, other seeds: the validation split that the epochs' validation VOC, the
//! inner-lr sweep and the tuning of the TTT variants read) and `synth_revisit` (tasks whose
//! first and last frames look alike: open the drawer and close it again, pick a block up and
//! put it back, put an object in and take it out again; only the history tells how far
//! along they are). Expert progress is t/T, as in the paper.
//!
//! [`generate_corpus`] writes the other half of the world: single frames of random states
//! with captions generated from each state (objects, colours, where each object is, the
//! gripper, the drawer, the arm and table) and the instructions of the tasks each frame
//! shows done or not done, for contrastive pretraining of an in-house CLIP
//! (`scripts/pretrain_clip.py`). It shares no frame with any trajectory.
//!
//! Beside the raw layout, `manifest.jsonl` lists every trajectory with its dataset, split
//! (`train`, `val`, `test`) and expert flag, for `vita encode --manifest`, so the store
//! records the splits and `vita train --split train` cannot take test trajectories.
//!
//! ```
//! use vita_synth::{generate, SynthConfig};
//!
//! let out = tempfile::tempdir()?;
//! let config = SynthConfig { train_trajectories: 1, eval_trajectories: 1, width: 64, ..SynthConfig::default() };
//! let summary = generate(&out.path().join("world"), &config, |_, _| {})?;
//! assert_eq!(summary.trajectories, 9); // one per dataset
//! let traj = out.path().join("world/synth_train/raw/traj_group0/traj0");
//! assert!(traj.join("lang.txt").is_file() && traj.join("images0/im_0.jpg").is_file());
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```

mod canvas;
mod corpus;
mod world;

pub use corpus::{generate_corpus, CorpusConfig, CorpusSummary};

use std::path::{Path, PathBuf};

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use world::{episode, Behaviour, TaskKind};

/// What can go wrong writing the world.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum Error {
    /// A file could not be written.
    #[error("{}", path.display())]
    Io {
        /// The file or folder.
        path: PathBuf,
        /// The underlying error.
        #[source]
        source: std::io::Error,
    },
    /// The output folder holds something else: a world or corpus made with other settings
    /// or by another version of the world's rules, or files that are not ours.
    #[error("{}: holds a synthetic world or corpus made with other settings or another vita version (see its {marker}), or other files; use another --out", path.display())]
    Mismatch {
        /// The folder.
        path: PathBuf,
        /// The record file that says what a folder holds (`synth.json`, `corpus.json`).
        marker: String,
    },
    /// A crash-safe write failed.
    #[error(transparent)]
    Artifact(#[from] vita_artifacts::Error),
    /// A setting out of range.
    #[error("invalid {field}: {reason}")]
    InvalidConfig {
        /// The field.
        field: &'static str,
        /// Why.
        reason: String,
    },
}

/// `Result` with this crate's [`Error`].
pub type Result<T> = std::result::Result<T, Error>;

/// The world's size and seed.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SynthConfig {
    /// Seed of everything.
    pub seed: u64,
    /// Trajectories of the training split.
    pub train_trajectories: usize,
    /// Trajectories of every held-out split.
    pub eval_trajectories: usize,
    /// Fewest frames per trajectory.
    pub min_frames: usize,
    /// Most frames per trajectory of a plan of four motions (the pick-and-place expert's);
    /// longer plans (the revisit tasks, the scripted controller's detours and pauses) take
    /// proportionally more frames, up to twice this.
    pub max_frames: usize,
    /// Frame width in pixels (the height is the same in world version 3, 3/4 of it in 2).
    pub width: usize,
    /// Camera noise amplitude (0-255 levels).
    pub noise: i16,
    /// The world's rules and looks: 3 (the default: objects several encoder patches across,
    /// "in", "on", "held" and "stacked" drawn as clear geometry, square frames) or 2 (the
    /// world through vita 0.2, rendered bit-identically, so that its stores keep their
    /// meaning). Recorded in `synth.json` as `world_version`.
    #[serde(skip_serializing, default = "latest")]
    pub world_version: u32,
}

fn latest() -> u32 {
    WORLD_VERSION
}

impl Default for SynthConfig {
    fn default() -> Self {
        SynthConfig {
            seed: 0,
            train_trajectories: 200,
            eval_trajectories: 40,
            min_frames: 12,
            max_frames: 24,
            width: 128,
            noise: 6,
            world_version: WORLD_VERSION,
        }
    }
}

/// One split: its dataset folder, tasks, scenes, arm and controller.
struct Split {
    dataset: &'static str,
    kinds: &'static [TaskKind],
    scenes: &'static [usize],
    arm: usize,
    behaviour: Behaviour,
    /// `train`, `val` or `test` (the manifest's `split`).
    split: &'static str,
}

const SPLITS: [Split; 9] = [
    Split {
        dataset: "synth_train",
        kinds: &[TaskKind::PickPlace, TaskKind::TakeOut],
        scenes: &[0, 1, 2, 3],
        arm: 0,
        behaviour: Behaviour::Expert,
        split: "train",
    },
    Split {
        dataset: "synth_test_id",
        kinds: &[TaskKind::PickPlace, TaskKind::TakeOut],
        scenes: &[0, 1, 2, 3],
        arm: 0,
        behaviour: Behaviour::Expert,
        split: "test",
    },
    Split {
        dataset: "synth_env_shift",
        kinds: &[TaskKind::PickPlace, TaskKind::TakeOut],
        scenes: &[4, 5],
        arm: 0,
        behaviour: Behaviour::Expert,
        split: "test",
    },
    Split {
        dataset: "synth_new_tasks",
        kinds: &[
            TaskKind::Sweep,
            TaskKind::Stack,
            TaskKind::DrawerClose,
            TaskKind::DrawerOpen,
        ],
        scenes: &[0, 1, 2, 3],
        arm: 0,
        behaviour: Behaviour::Expert,
        split: "test",
    },
    Split {
        dataset: "synth_embodiment",
        kinds: &[TaskKind::PickPlace, TaskKind::TakeOut],
        scenes: &[0, 1, 2, 3],
        arm: 1,
        behaviour: Behaviour::Expert,
        split: "test",
    },
    Split {
        dataset: "synth_both_shifts",
        kinds: &[TaskKind::PickPlace, TaskKind::TakeOut, TaskKind::Stack],
        scenes: &[4, 5],
        arm: 1,
        behaviour: Behaviour::Expert,
        split: "test",
    },
    Split {
        dataset: "scripted_synth_pnp",
        kinds: &[TaskKind::PickPlace],
        scenes: &[0, 1, 2, 3],
        arm: 0,
        behaviour: Behaviour::Scripted,
        split: "test",
    },
    // Last, so that adding it left the other splits' seeds as they were.
    Split {
        dataset: "synth_val",
        kinds: &[TaskKind::PickPlace, TaskKind::TakeOut],
        scenes: &[0, 1, 2, 3],
        arm: 0,
        behaviour: Behaviour::Expert,
        split: "val",
    },
    Split {
        dataset: "synth_revisit",
        kinds: &[
            TaskKind::DrawerOpenClose,
            TaskKind::LiftBack,
            TaskKind::InOut,
        ],
        scenes: &[0, 1, 2, 3],
        arm: 0,
        behaviour: Behaviour::Expert,
        split: "test",
    },
];

/// The latest version of the world's rules (tasks, controllers, rendering, captions), the
/// default; a world or corpus written by another version is not reused.
pub const WORLD_VERSION: u32 = 3;

/// Every version [`generate`] and [`generate_corpus`] can write.
pub const WORLD_VERSIONS: [u32; 2] = [2, 3];

/// The geometry of `version`, or an error naming the setting.
fn geometry_of(version: u32) -> Result<&'static world::Geometry> {
    world::geometry(version).ok_or_else(|| Error::InvalidConfig {
        field: "world_version",
        reason: format!("{version}: the world versions are 2 and 3 (the default)"),
    })
}

/// The frame size of a world (or corpus) `version` of frame width `width`.
pub fn frame_size(version: u32, width: usize) -> Option<(usize, usize)> {
    let g = world::geometry(version)?;
    Some((width, width * g.aspect.0 / g.aspect.1))
}

/// The number of trajectories [`generate`] writes for `config`.
pub fn total_trajectories(config: &SynthConfig) -> usize {
    SPLITS.iter().map(|s| s.trajectories(config)).sum()
}

impl Split {
    /// How many trajectories `config` asks of this split.
    fn trajectories(&self, config: &SynthConfig) -> usize {
        if self.split == "train" {
            config.train_trajectories
        } else {
            config.eval_trajectories
        }
    }
}

/// The dataset folder names, in order.
pub fn datasets() -> Vec<&'static str> {
    SPLITS.iter().map(|s| s.dataset).collect()
}

/// Each dataset's split (`train`, `val` or `test`), in the order of [`datasets`].
pub fn splits() -> Vec<(&'static str, &'static str)> {
    SPLITS.iter().map(|s| (s.dataset, s.split)).collect()
}

/// What [`generate`] wrote.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Summary {
    /// Trajectories written (0 when the folder already held this world).
    pub trajectories: usize,
    /// Frames written.
    pub frames: usize,
}

fn io(path: &Path) -> impl FnOnce(std::io::Error) -> Error + '_ {
    move |source| Error::Io {
        path: path.to_path_buf(),
        source,
    }
}

/// Writes the world into `out`: built in a temporary folder beside it and renamed, so `out`
/// is complete or absent. If `out` already holds the same world (its `synth.json` matches),
/// nothing is done; another world there is an error. `synth.json` records the config, seed
/// and vita version.
pub fn generate(
    out: &Path,
    config: &SynthConfig,
    mut on_trajectory: impl FnMut(usize, usize),
) -> Result<Summary> {
    if config.min_frames < 2 || config.max_frames < config.min_frames {
        return Err(Error::InvalidConfig {
            field: "frames",
            reason: "need 2 <= min_frames <= max_frames".into(),
        });
    }
    if !(32..=4096).contains(&config.width) {
        return Err(Error::InvalidConfig {
            field: "width",
            reason: "from 32 to 4096 pixels".into(),
        });
    }
    geometry_of(config.world_version)?;
    if config.train_trajectories == 0 && config.eval_trajectories == 0 {
        return Err(Error::InvalidConfig {
            field: "train",
            reason: "--train and --eval are both 0: the world would hold no trajectory; ask for \
                     at least one of either"
                .into(),
        });
    }
    let record = serde_json::json!({"vita_version": env!("CARGO_PKG_VERSION"), "world_version": config.world_version, "config": config, "datasets": datasets()});
    let written = write_once(out, "synth.json", &record, |tmp| {
        write_world(tmp, config, &mut on_trajectory)
    })?;
    Ok(written.unwrap_or(Summary {
        trajectories: 0,
        frames: 0,
    }))
}

/// Builds `out` with `build` in a temporary folder beside it, writes `record` as its
/// `marker` file and renames it into place; `None` when `out` already holds `record`'s
/// output, an error when it holds anything else.
fn write_once<T>(
    out: &Path,
    marker: &str,
    record: &serde_json::Value,
    build: impl FnOnce(&Path) -> Result<T>,
) -> Result<Option<T>> {
    let marker_path = out.join(marker);
    if marker_path.is_file() {
        let text = std::fs::read_to_string(&marker_path).map_err(io(&marker_path))?;
        let found: serde_json::Value = serde_json::from_str(&text).unwrap_or_default();
        if &found == record {
            return Ok(None);
        }
        return Err(Error::Mismatch {
            path: out.to_path_buf(),
            marker: marker.to_string(),
        });
    }
    if out.exists() {
        return Err(Error::Mismatch {
            path: out.to_path_buf(),
            marker: marker.to_string(),
        });
    }
    vita_artifacts::build_dir_atomic(out, |tmp| {
        let built = build(tmp)?;
        let text = serde_json::to_string_pretty(record).expect("serializes") + "\n";
        std::fs::write(tmp.join(marker), text).map_err(io(tmp))?;
        Ok(Some(built))
    })
}

/// An RGB frame as a quality-90 baseline JPEG with 4:2:0 chroma (the `jpeg-encoder` crate,
/// AVX2 where the CPU has it, chosen at run time).
pub(crate) fn encode_jpeg(rgb: &[u8], w: usize, h: usize) -> std::io::Result<Vec<u8>> {
    let mut out = Vec::with_capacity(8 * 1024);
    let mut enc = jpeg_encoder::Encoder::new(&mut out, 90);
    enc.set_sampling_factor(jpeg_encoder::SamplingFactor::F_2_2);
    enc.encode(rgb, w as u16, h as u16, jpeg_encoder::ColorType::Rgb)
        .map_err(std::io::Error::other)?;
    Ok(out)
}

/// Trajectory `i` of split `k` (of [`SPLITS`]): a generator of its own, seeded from the
/// world's seed, the split and the index.
fn trajectory(config: &SynthConfig, k: usize, i: usize) -> world::Episode {
    let g = world::geometry(config.world_version).expect("checked by generate");
    let split = &SPLITS[k];
    let mut rng = ChaCha8Rng::seed_from_u64(
        config.seed ^ ((k as u64) << 40) ^ (i as u64).wrapping_mul(0x9E37_79B9),
    );
    let kind = split.kinds[rng.random_range(0..split.kinds.len())];
    let scene = split.scenes[rng.random_range(0..split.scenes.len())];
    let len = rng.random_range(config.min_frames..=config.max_frames);
    episode(
        &mut rng,
        g,
        scene,
        split.arm,
        kind,
        split.behaviour,
        len,
        2 * config.max_frames,
        frame_size(config.world_version, config.width).expect("checked by generate"),
        config.noise,
    )
}

fn write_world(
    root: &Path,
    config: &SynthConfig,
    on_trajectory: &mut impl FnMut(usize, usize),
) -> Result<Summary> {
    let (w, h) = frame_size(config.world_version, config.width).expect("checked by generate");
    let total = total_trajectories(config);
    let (mut done, mut frames) = (0, 0);
    let mut manifest = String::new();
    for (k, split) in SPLITS.iter().enumerate() {
        let n = split.trajectories(config);
        for i in 0..n {
            let ep = trajectory(config, k, i);
            let dir = root
                .join(split.dataset)
                .join("raw/traj_group0")
                .join(format!("traj{i}"));
            let images = dir.join("images0");
            std::fs::create_dir_all(&images).map_err(io(&images))?;
            std::fs::write(dir.join("lang.txt"), format!("{}\n", ep.task)).map_err(io(&dir))?;
            let line = serde_json::json!({
                "id": format!("{}/traj{i}", split.dataset),
                "task": ep.task,
                "frames": format!("{}/raw/traj_group0/traj{i}/images0", split.dataset),
                "dataset": split.dataset,
                "split": split.split,
                "expert": split.behaviour == Behaviour::Expert,
            });
            manifest.push_str(&format!("{line}\n"));
            for (t, rgb) in ep.frames.iter().enumerate() {
                let path = images.join(format!("im_{t}.jpg"));
                let bytes = encode_jpeg(rgb, w, h).map_err(io(&path))?;
                std::fs::write(&path, bytes).map_err(io(&path))?;
            }
            frames += ep.frames.len();
            done += 1;
            on_trajectory(done, total);
        }
    }
    let path = root.join("manifest.jsonl");
    std::fs::write(&path, manifest).map_err(io(&path))?;
    Ok(Summary {
        trajectories: done,
        frames,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// FNV-1a, 64 bits: enough to tell whether two streams of bytes are the same.
    fn fnv(hash: &mut u64, bytes: &[u8]) {
        for &b in bytes {
            *hash = (*hash ^ u64::from(b)).wrapping_mul(0x0100_0000_01B3);
        }
    }

    /// A hash of every trajectory's task and raw frames (before JPEG, whose bytes depend on the
    /// CPU's code path) of a small world of every split.
    fn world_hash(config: &SynthConfig) -> u64 {
        let mut hash = 0xCBF2_9CE4_8422_2325;
        for (k, split) in SPLITS.iter().enumerate() {
            let n = split.trajectories(config);
            for i in 0..n {
                let ep = trajectory(config, k, i);
                fnv(&mut hash, ep.task.as_bytes());
                for f in &ep.frames {
                    fnv(&mut hash, f);
                }
            }
        }
        hash
    }

    /// A hash of corpus frames: raw pixels, captions and tasks.
    fn corpus_hash(config: &CorpusConfig, n: usize) -> u64 {
        let mut hash = 0xCBF2_9CE4_8422_2325;
        for i in 0..n {
            let (state, rgb) = corpus::frame(config, i);
            fnv(&mut hash, &rgb);
            for c in world::captions(&state) {
                fnv(&mut hash, c.as_bytes());
            }
            for (t, done) in world::tasks(&state) {
                fnv(&mut hash, t.as_bytes());
                fnv(&mut hash, &[done as u8]);
            }
        }
        hash
    }

    /// World version 2 stays what it was when version 3 came: these hashes were printed by
    /// this test (`cargo test -p vita-synth version_2 -- --nocapture`) at commit a4ff18d,
    /// the last commit with version 2 only.
    #[test]
    fn version_2_renders_bit_identically_to_before_version_3() {
        let world = SynthConfig {
            seed: 4,
            train_trajectories: 6,
            eval_trajectories: 3,
            world_version: 2,
            ..SynthConfig::default()
        };
        let corpus = CorpusConfig {
            seed: 7,
            world_version: 2,
            ..CorpusConfig::default()
        };
        let (w, c) = (world_hash(&world), corpus_hash(&corpus, 200));
        println!("world {w:#018x} corpus {c:#018x}");
        assert_eq!(
            w, 0x82ed_a603_a0c0_3c73,
            "world version 2's trajectories changed"
        );
        assert_eq!(c, 0xd13c_c454_b75d_891b, "world version 2's corpus changed");
    }
}
