//! Frame-at-a-time scoring: an [`Episode`] holds what a method remembers of the frames so
//! far (VITA's fast weights θ_t, CLIP-GRU's hidden state), and [`Method::step_episode`] gives
//! the value of the next frame given them. [`Method::score_embeddings`] scores a trajectory
//! on the CPU by exactly these steps, so a streamed episode's values equal `vita score`'s
//! on the same frames bit for bit (on a GPU `vita score` takes libtorch's batched path,
//! whose last bits differ).
//!
//! ```
//! use vita_core::{Method, MethodKind, MethodOptions, ScoreOptions};
//!
//! let method = Method::training_free(MethodKind::VlmCl, &MethodOptions::default())?;
//! let mut episode = method.start_episode(&[1.0, 0.0], &ScoreOptions::default())?;
//! let first = method.step_episode(&mut episode, &[0.0, 1.0])?;
//! let second = method.step_episode(&mut episode, &[0.6, 0.8])?;
//! assert_eq!((first.t, second.t), (0, 1));
//! assert!((second.value - 0.6).abs() < 1e-6 && (second.delta - 0.6).abs() < 1e-6);
//! # Ok::<(), vita_core::Error>(())
//! ```

use vita_baselines::learned::LearnedStream;
use vita_ttt::{HeadStream, InnerConfig, Mode};

use crate::error::{Error, Result};
use crate::method::{Method, MethodKind, ScoreOptions};

/// One episode being scored frame by frame (see the module docs). It belongs to the
/// [`Method`] that started it.
#[derive(Debug, Clone)]
pub struct Episode {
    state: State,
    kind: MethodKind,
    mode: Mode,
    text: Vec<f32>,
    frames: usize,
    last: Option<f64>,
}

#[derive(Debug, Clone)]
enum State {
    Vita(HeadStream),
    Learned(LearnedStream),
    TrainingFree,
}

/// The value of one streamed frame.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct StepValue {
    /// The frame's index in its episode (0 for the first).
    pub t: usize,
    /// `V_t`.
    pub value: f64,
    /// `V_t − V_{t−1}` (0 for the first frame): the reward of the transition that led to
    /// this frame, as `vita relabel --reward delta` gives it.
    pub delta: f64,
}

impl Episode {
    /// Frames scored so far.
    pub fn frames(&self) -> usize {
        self.frames
    }

    /// The value of the last frame, if there was one.
    pub fn last_value(&self) -> Option<f64> {
        self.last
    }

    /// The method that started it.
    pub fn method(&self) -> MethodKind {
        self.kind
    }

    /// The test-time mode it is scored in.
    pub fn mode(&self) -> Mode {
        self.mode
    }

    /// The task's text embedding `[D]`.
    pub fn text(&self) -> &[f32] {
        &self.text
    }
}

/// Refuses an embedding that is not what the encoder gives (finite, L2 norm 1:
/// [`vita_store::embedding_problem`]); a vector of ones or zeros would otherwise move the
/// value without a word.
fn check_embedding(what: &str, x: &[f32]) -> Result<()> {
    match vita_store::embedding_problem(x) {
        None => Ok(()),
        Some(problem) => Err(Error::invalid(what, problem)),
    }
}

impl Method {
    /// Starts an episode for the task `text` (its `[D]` text embedding, as the encoder gives
    /// it), with `options` overriding the test-time settings as in [`Method::score_with`].
    /// The clock (it needs the episode's length) and `trajectory` mode (it needs every frame
    /// first) cannot stream.
    pub fn start_episode(&self, text: &[f32], options: &ScoreOptions) -> Result<Episode> {
        self.check_width(text)?;
        check_embedding("text embedding", text)?;
        let (mode, inner) = self.resolve(options)?;
        self.start_episode_with(text, mode, &inner.unwrap_or_default())
    }

    /// [`Method::start_episode`] with settings already resolved.
    pub(crate) fn start_episode_with(
        &self,
        text: &[f32],
        mode: Mode,
        inner: &InnerConfig,
    ) -> Result<Episode> {
        self.check_width(text)?;
        let state = match (self.plain_head(), self.plain_learned(), self.kind()) {
            (Some(head), _, _) => State::Vita(head.start(text, mode, inner)?),
            (_, Some(model), _) => State::Learned(model.start(text)?),
            (_, _, MethodKind::Clock) => {
                return Err(Error::setting(
                    "method",
                    "clock",
                    "cannot stream: its value t/T needs the episode's length T",
                ))
            }
            _ => State::TrainingFree,
        };
        Ok(Episode {
            state,
            kind: self.kind(),
            mode,
            text: text.to_vec(),
            frames: 0,
            last: None,
        })
    }

    /// The value of `episode`'s next frame from its image embedding `[D]`. A frame of the
    /// wrong width, with NaN or not a unit vector is refused and leaves the episode as it was.
    pub fn step_episode(&self, episode: &mut Episode, image: &[f32]) -> Result<StepValue> {
        self.check_width(image)?;
        check_embedding("image embedding", image)?;
        self.step_values(episode, image)
    }

    /// [`Method::step_episode`] without the NaN check (the callers of
    /// [`Method::score_embeddings`] check the whole trajectory once).
    pub(crate) fn step_values(&self, episode: &mut Episode, image: &[f32]) -> Result<StepValue> {
        if episode.kind != self.kind() {
            return Err(Error::setting(
                "episode",
                episode.kind,
                format!("was started by another method than this {}", self.kind()),
            ));
        }
        self.check_width(image)?;
        let value = match &mut episode.state {
            State::Vita(stream) => f64::from(self.plain_head().expect("vita").step(stream, image)?),
            State::Learned(stream) => {
                f64::from(self.plain_learned().expect("learned").step(stream, image)?)
            }
            State::TrainingFree => self.training_free_value(image, &episode.text)?,
        };
        let step = StepValue {
            t: episode.frames,
            value,
            delta: episode.last.map_or(0.0, |last| value - last),
        };
        episode.frames += 1;
        episode.last = Some(value);
        Ok(step)
    }

    fn check_width(&self, x: &[f32]) -> Result<()> {
        self.check_embed_width(x.len())?;
        if x.is_empty() {
            return Err(Error::invalid("features", "an empty embedding"));
        }
        Ok(())
    }
}
