//! The model thread: it owns the method, the encoder and every episode, and takes jobs from
//! one bounded queue in order. Frames that arrive close together (within `max_wait`, up to
//! `max_batch`, and no longer than until every open episode has a frame in the batch) are
//! encoded in one encoder call and then stepped episode by episode in arrival order; any
//! other job ends the gathering first, so an episode's frames, resets and deletion apply in
//! the order they were queued.

use std::collections::{BTreeMap, HashMap};
use std::sync::atomic::Ordering;
use std::sync::mpsc::{Receiver, RecvTimeoutError};
use std::sync::Arc;
use std::time::{Duration, Instant};

use tokio::sync::oneshot;
use vita_core::{Encoder, Episode, Method, ScoreOptions, StepValue};

use crate::metrics::Metrics;
use crate::{ApiError, ServeConfig};

/// What a frame brings: preprocessed pixels for the encoder, or an embedding.
#[derive(Debug)]
pub(crate) enum FrameInput {
    /// `3 · S · S` f32, as [`Encoder::preprocess`] gives.
    Pixels(Vec<f32>),
    /// `[D]`, already checked to be finite.
    Embedding(Vec<f32>),
}

/// One frame for one episode.
#[derive(Debug)]
pub(crate) struct Frame {
    pub(crate) episode: u64,
    pub(crate) input: FrameInput,
}

/// A frame's answer.
#[derive(Debug, serde::Serialize)]
pub(crate) struct FrameValue {
    pub(crate) episode: u64,
    #[serde(flatten)]
    pub(crate) step: StepValue,
}

pub(crate) type Reply<T> = oneshot::Sender<Result<T, ApiError>>;

/// A request for the model thread.
#[derive(Debug)]
pub(crate) enum Job {
    Create {
        task: String,
        text_embedding: Option<Vec<f32>>,
        reply: Reply<EpisodeInfo>,
    },
    Frames {
        frames: Vec<Frame>,
        deadline: Instant,
        reply: oneshot::Sender<Vec<Result<FrameValue, ApiError>>>,
    },
    Reset {
        episode: u64,
        reply: Reply<EpisodeInfo>,
    },
    Delete {
        episode: u64,
        reply: Reply<EpisodeInfo>,
    },
}

/// What the episode endpoints answer.
#[derive(Debug, Clone, serde::Serialize)]
pub(crate) struct EpisodeInfo {
    pub(crate) id: u64,
    pub(crate) task: String,
    /// Frames scored so far.
    pub(crate) frames: usize,
}

struct Open {
    episode: Episode,
    task: String,
    used: Instant,
}

/// Why an id no longer answers.
#[derive(Debug, Clone, Copy)]
enum Closed {
    Deleted,
    Evicted(Duration),
}

/// Ids of closed episodes remembered for their 404 message.
const CLOSED_MEMORY: usize = 100_000;
/// Distinct task texts whose embeddings are kept.
const TEXT_CACHE: usize = 4096;

pub(crate) struct Worker {
    method: Method,
    encoder: Option<Encoder>,
    options: ScoreOptions,
    config: ServeConfig,
    metrics: Arc<Metrics>,
    open: HashMap<u64, Open>,
    closed: BTreeMap<u64, Closed>,
    texts: HashMap<String, Vec<f32>>,
    next_id: u64,
    last_sweep: Instant,
}

impl Worker {
    pub(crate) fn new(
        method: Method,
        encoder: Option<Encoder>,
        options: ScoreOptions,
        config: ServeConfig,
        metrics: Arc<Metrics>,
    ) -> Worker {
        Worker {
            method,
            encoder,
            options,
            config,
            metrics,
            open: HashMap::new(),
            closed: BTreeMap::new(),
            texts: HashMap::new(),
            next_id: 1,
            last_sweep: Instant::now(),
        }
    }

    /// Takes jobs until every sender is gone.
    pub(crate) fn run(mut self, jobs: Receiver<Job>) {
        let tick = Duration::from_millis(250);
        loop {
            let job = match jobs.recv_timeout(tick) {
                Ok(job) => job,
                Err(RecvTimeoutError::Timeout) => {
                    self.sweep();
                    continue;
                }
                Err(RecvTimeoutError::Disconnected) => return,
            };
            self.metrics.queued.fetch_sub(1, Ordering::Relaxed);
            self.sweep();
            let mut next = Some(job);
            while let Some(job) = next.take() {
                // A bug in one request must not take every episode down: its answers are
                // dropped (the handlers say 500) and the thread goes on.
                let run = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| match job {
                    Job::Frames { .. } => self.gather_and_run(job, &jobs),
                    other => {
                        self.run_one(other);
                        None
                    }
                }));
                next = run.unwrap_or(None);
            }
        }
    }

    /// Gathers frame jobs after `first` for up to `max_wait` or `max_batch` frames, runs them
    /// as one batch, and returns the job that ended the gathering early, if one did.
    fn gather_and_run(&mut self, first: Job, jobs: &Receiver<Job>) -> Option<Job> {
        let until = Instant::now() + self.config.max_wait;
        // Frames gathered, and the episodes they are for: once every open episode has a frame
        // in the batch, nobody else is coming (a client waits for its answer before it sends
        // the next frame).
        let (mut frames, mut senders) = (0, std::collections::HashSet::new());
        let mut take = |job: &Job| {
            if let Job::Frames { frames: f, .. } = job {
                frames += f.len();
                senders.extend(f.iter().map(|f| f.episode));
            }
            (frames, senders.len())
        };
        let (mut count, mut distinct) = take(&first);
        let mut batch = vec![first];
        let mut leftover = None;
        while count < self.config.max_batch && distinct < self.open.len() {
            let now = Instant::now();
            if now >= until {
                break;
            }
            match jobs.recv_timeout(until - now) {
                Ok(job) => {
                    self.metrics.queued.fetch_sub(1, Ordering::Relaxed);
                    if matches!(job, Job::Frames { .. }) {
                        (count, distinct) = take(&job);
                        batch.push(job);
                    } else {
                        leftover = Some(job);
                        break;
                    }
                }
                Err(_) => break,
            }
        }
        self.run_frames(batch);
        leftover
    }

    fn run_one(&mut self, job: Job) {
        match job {
            Job::Create {
                task,
                text_embedding,
                reply,
            } => {
                let _ = reply.send(self.create(task, text_embedding));
            }
            Job::Reset { episode, reply } => {
                let _ = reply.send(self.reset(episode));
            }
            Job::Delete { episode, reply } => {
                let _ = reply.send(self.delete(episode));
            }
            Job::Frames { .. } => unreachable!("frames go through gather_and_run"),
        }
    }

    fn create(&mut self, task: String, given: Option<Vec<f32>>) -> Result<EpisodeInfo, ApiError> {
        if self.open.len() >= self.config.max_episodes {
            return Err(ApiError::too_many(format!(
                "{} episodes are open, the limit (--max-episodes); close finished ones with \
                 DELETE /v1/episodes/ID or raise the limit",
                self.open.len()
            )));
        }
        let text = match given {
            Some(text) => text,
            None => self.text_embedding(&task)?,
        };
        let episode = self
            .method
            .start_episode(&text, &self.options)
            .map_err(|e| ApiError::unprocessable(format!("text_embedding: {e}")))?;
        let id = self.next_id;
        self.next_id += 1;
        self.open.insert(
            id,
            Open {
                episode,
                task: task.clone(),
                used: Instant::now(),
            },
        );
        self.metrics
            .episodes
            .store(self.open.len(), Ordering::Relaxed);
        Ok(EpisodeInfo {
            id,
            task,
            frames: 0,
        })
    }

    fn text_embedding(&mut self, task: &str) -> Result<Vec<f32>, ApiError> {
        if let Some(text) = self.texts.get(task) {
            return Ok(text.clone());
        }
        let Some(encoder) = &self.encoder else {
            return Err(ApiError::bad_request(
                "this server has no encoder (start it with --encoder DIR): give the task's \
                 text_embedding",
            ));
        };
        let text = encoder
            .encode_text(task)
            .map_err(|e| ApiError::unprocessable(format!("task: {e}")))?;
        if self.texts.len() >= TEXT_CACHE {
            self.texts.clear();
        }
        self.texts.insert(task.to_string(), text.clone());
        Ok(text)
    }

    fn delete(&mut self, id: u64) -> Result<EpisodeInfo, ApiError> {
        self.lookup(id)?;
        let open = self.open.remove(&id).expect("looked up");
        self.close(id, Closed::Deleted);
        Ok(EpisodeInfo {
            id,
            task: open.task,
            frames: open.episode.frames(),
        })
    }

    fn reset(&mut self, id: u64) -> Result<EpisodeInfo, ApiError> {
        self.lookup(id)?;
        let open = self.open.get_mut(&id).expect("looked up");
        let text = open.episode.text().to_vec();
        open.episode = self
            .method
            .start_episode(&text, &self.options)
            .map_err(|e| ApiError::internal(e.to_string()))?;
        open.used = Instant::now();
        Ok(EpisodeInfo {
            id,
            task: open.task.clone(),
            frames: 0,
        })
    }

    /// The error for an id that is not open, naming why.
    fn lookup(&self, id: u64) -> Result<(), ApiError> {
        if self.open.contains_key(&id) {
            return Ok(());
        }
        Err(ApiError::not_found(match self.closed.get(&id) {
            Some(Closed::Deleted) => format!("episode {id} was deleted"),
            Some(Closed::Evicted(idle)) => format!(
                "episode {id} was evicted after {:.1} s without a frame (--idle-timeout); start \
                 a new one",
                idle.as_secs_f64()
            ),
            None if id > 0 && id < self.next_id => format!("episode {id} is closed"),
            None => format!("no episode {id}: create one with POST /v1/episodes"),
        }))
    }

    fn close(&mut self, id: u64, why: Closed) {
        self.closed.insert(id, why);
        while self.closed.len() > CLOSED_MEMORY {
            self.closed.pop_first();
        }
        self.metrics
            .episodes
            .store(self.open.len(), Ordering::Relaxed);
    }

    /// Evicts the episodes idle longer than the timeout (at most once a second).
    fn sweep(&mut self) {
        if self.last_sweep.elapsed() < Duration::from_secs(1) {
            return;
        }
        self.last_sweep = Instant::now();
        let timeout = self.config.idle_timeout;
        let idle: Vec<u64> = self
            .open
            .iter()
            .filter(|(_, o)| o.used.elapsed() > timeout)
            .map(|(&id, _)| id)
            .collect();
        for id in idle {
            self.open.remove(&id);
            self.close(id, Closed::Evicted(timeout));
            self.metrics.evicted.fetch_add(1, Ordering::Relaxed);
        }
    }

    /// Encodes the batch's images in one call, then steps every frame in arrival order.
    fn run_frames(&mut self, batch: Vec<Job>) {
        let now = Instant::now();
        let mut live = Vec::with_capacity(batch.len());
        for job in batch {
            let Job::Frames {
                frames,
                deadline,
                reply,
            } = job
            else {
                unreachable!("only frame jobs are gathered")
            };
            if reply.is_closed() {
                // The client went away (disconnected or timed out): not applied.
                continue;
            }
            if now > deadline {
                let error = ApiError::timeout(format!(
                    "waited in the queue past --request-timeout ({} ms); the frame was not \
                     applied",
                    self.config.request_timeout.as_millis()
                ));
                let _ = reply.send(frames.iter().map(|_| Err(error.clone())).collect());
                continue;
            }
            live.push((frames, reply));
        }
        let pixels: Vec<&[f32]> = live
            .iter()
            .flat_map(|(frames, _)| frames)
            .filter(|f| self.open.contains_key(&f.episode))
            .filter_map(|f| match &f.input {
                FrameInput::Pixels(p) => Some(p.as_slice()),
                FrameInput::Embedding(_) => None,
            })
            .collect();
        let frames_in_batch = live.iter().map(|(f, _)| f.len()).sum::<usize>();
        self.metrics.batch(frames_in_batch, pixels.len());
        let encoded = self.encode(&pixels);
        let encoded = match encoded {
            Ok(e) if !pixels.is_empty() && e.len() % pixels.len() != 0 => {
                Err(ApiError::internal(format!(
                    "the encoder gave {} values for {} images",
                    e.len(),
                    pixels.len()
                )))
            }
            other => other,
        };
        let width = match &encoded {
            Ok(e) if !pixels.is_empty() => (e.len() / pixels.len()).max(1),
            _ => 1,
        };
        let mut embeds = match &encoded {
            Ok(e) => Some(e.chunks(width)),
            Err(_) => None,
        };
        for (frames, reply) in live {
            let results = frames
                .iter()
                .map(|frame| {
                    self.lookup(frame.episode)?;
                    let embedding = match &frame.input {
                        FrameInput::Embedding(e) => e.as_slice(),
                        FrameInput::Pixels(_) => match (&mut embeds, &encoded) {
                            (Some(it), _) => it.next().expect("one embedding per image"),
                            (None, Err(e)) => return Err(e.clone()),
                            (None, Ok(_)) => unreachable!(),
                        },
                    };
                    self.step(frame.episode, embedding)
                })
                .collect();
            let _ = reply.send(results);
        }
    }

    fn encode(&self, pixels: &[&[f32]]) -> Result<Vec<f32>, ApiError> {
        if pixels.is_empty() {
            return Ok(Vec::new());
        }
        let encoder = self.encoder.as_ref().ok_or_else(|| {
            ApiError::bad_request(
                "this server has no encoder (start it with --encoder DIR): send embeddings",
            )
        })?;
        let flat = pixels.concat();
        encoder
            .encode_preprocessed(&flat, self.config.max_batch)
            .map_err(|e| ApiError::internal(format!("the encoder failed: {e}")))
    }

    fn step(&mut self, id: u64, embedding: &[f32]) -> Result<FrameValue, ApiError> {
        let open = self.open.get_mut(&id).expect("looked up");
        open.used = Instant::now();
        // Stepped on a copy (a few tens of KB of fast weights), kept only when the value is
        // finite: a refused frame leaves the episode as it was.
        let mut next = open.episode.clone();
        let step = self
            .method
            .step_episode(&mut next, embedding)
            .map_err(|e| ApiError::unprocessable(e.to_string()))?;
        if !step.value.is_finite() {
            return Err(ApiError::unprocessable(format!(
                "the value of frame {} is not finite (the fast weights diverged); the frame was \
                 not applied: serve with a lower --inner-lr",
                step.t
            )));
        }
        open.episode = next;
        self.metrics.frames.fetch_add(1, Ordering::Relaxed);
        Ok(FrameValue { episode: id, step })
    }
}
