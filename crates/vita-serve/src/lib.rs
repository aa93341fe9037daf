//! `vita serve`: VITA values over HTTP/JSON for closed-loop control. An RL actor or a robot
//! controller opens an episode for its task, sends one frame at a time and gets back the
//! frame's value given everything the episode has seen (VITA's fast weights, CLIP-GRU's
//! hidden state), with the difference from the last value as a ready-made reward.
//!
//! One model thread owns the method, the encoder and every episode. Frames of concurrent
//! episodes that arrive within [`ServeConfig::max_wait`] are encoded in one encoder call (up
//! to [`ServeConfig::max_batch`]), then stepped in arrival order; values equal `vita score`'s
//! on the same frames bit for bit on the CPU (both run [`vita_core::Method::step_episode`]).
//!
//! The API (`docs/SERVE.md` has it whole, with `curl` lines):
//!
//! | request | answer |
//! |---|---|
//! | `POST /v1/episodes` `{"task": "..."}` (or with `"text_embedding": [...]`) | `201 {"id", "task", "frames"}` |
//! | `POST /v1/episodes/{id}/frames`, body an image (JPEG/PNG bytes), or JSON `{"image_b64"}` or `{"embedding": [...]}` | `{"episode", "t", "value", "delta"}` |
//! | `POST /v1/frames:batch` `{"frames": [{"episode", "image_b64" \| "embedding"}, ...]}` | `{"results": [...]}`, one per frame, each a value or an `error` |
//! | `POST /v1/episodes/{id}/reset` | `{"id", "task", "frames": 0}` |
//! | `DELETE /v1/episodes/{id}` | `{"id", "task", "frames"}` |
//! | `GET /healthz`, `GET /metrics` | status JSON; Prometheus text |
//!
//! Errors are JSON `{"error": {"status", "message"}}` with a 4xx status that names the
//! problem (and 429 when the queue is full); they never touch other episodes.
//!
//! ```no_run
//! let method = vita_core::Method::open("runs/vita", &vita_core::MethodOptions::default())?;
//! let encoder = vita_core::Encoder::load("encoders/vit-b-32".as_ref(), vita_core::Device::Cpu)?;
//! let config = vita_serve::ServeConfig::default();
//! let server = vita_serve::start(method, Some(encoder), Default::default(), config)?;
//! println!("listening on http://{}", server.addr());
//! server.wait()?;
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```

mod http;
mod metrics;
mod worker;

use std::net::SocketAddr;
use std::sync::Arc;
use std::time::Duration;

pub use metrics::Metrics;
use vita_core::{Encoder, Method, ScoreOptions};

/// The server's limits and batching; every field is a `vita serve` flag.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct ServeConfig {
    /// Where to listen (loopback unless told otherwise).
    pub addr: SocketAddr,
    /// Open episodes at most; creating one more is a 429.
    pub max_episodes: usize,
    /// Bytes of one encoded image at most (413 above).
    pub max_frame_bytes: usize,
    /// Pixels of one decoded image at most, read from its header before decoding.
    pub max_pixels: u64,
    /// Frames of one `frames:batch` request at most.
    pub max_request_frames: usize,
    /// Bytes of one `frames:batch` request body at most (413 above).
    pub max_request_bytes: usize,
    /// An episode without a frame, reset or create for this long is evicted (then 404).
    #[serde(with = "secs")]
    pub idle_timeout: Duration,
    /// A frame still queued after this long is answered 503 without being applied.
    #[serde(with = "secs")]
    pub request_timeout: Duration,
    /// Requests waiting for the model thread at most; more get 429.
    pub queue_depth: usize,
    /// Frames per model-thread batch (one encoder call) at most.
    pub max_batch: usize,
    /// How long the model thread waits for more frames before it runs a batch.
    #[serde(with = "secs")]
    pub max_wait: Duration,
    /// A bearer token every request but `/healthz` must carry.
    #[serde(skip)]
    pub token: Option<String>,
}

mod secs {
    pub fn serialize<S: serde::Serializer>(
        d: &std::time::Duration,
        s: S,
    ) -> Result<S::Ok, S::Error> {
        s.serialize_f64(d.as_secs_f64())
    }
}

impl Default for ServeConfig {
    fn default() -> Self {
        ServeConfig {
            addr: SocketAddr::from(([127, 0, 0, 1], 8080)),
            max_episodes: 1024,
            max_frame_bytes: 8 << 20,
            max_pixels: 16_000_000,
            max_request_frames: 256,
            max_request_bytes: 64 << 20,
            idle_timeout: Duration::from_secs(300),
            request_timeout: Duration::from_secs(30),
            queue_depth: 256,
            max_batch: 16,
            max_wait: Duration::from_millis(5),
            token: None,
        }
    }
}

impl ServeConfig {
    /// Rejects zero limits, naming the flag.
    pub fn validate(&self) -> Result<(), Error> {
        for (flag, v) in [
            ("--max-episodes", self.max_episodes),
            ("--max-frame-bytes", self.max_frame_bytes),
            ("--max-request-frames", self.max_request_frames),
            ("--queue-depth", self.queue_depth),
            ("--max-batch", self.max_batch),
        ] {
            if v == 0 {
                return Err(Error::Config {
                    flag,
                    reason: "must be at least 1".to_string(),
                });
            }
        }
        let year = Duration::from_secs(365 * 24 * 3600);
        for (flag, d, least) in [
            (
                "--idle-timeout",
                self.idle_timeout,
                Duration::from_millis(1),
            ),
            (
                "--request-timeout",
                self.request_timeout,
                Duration::from_millis(1),
            ),
            ("--max-wait-ms", self.max_wait, Duration::ZERO),
        ] {
            if d > year || d < least {
                return Err(Error::Config {
                    flag,
                    reason: format!("must be from {least:?} to a year"),
                });
            }
        }
        if self.max_request_bytes == 0 {
            return Err(Error::Config {
                flag: "--max-request-bytes",
                reason: "must be at least 1".to_string(),
            });
        }
        if self.max_pixels == 0 {
            return Err(Error::Config {
                flag: "--max-pixels",
                reason: "must be at least 1".to_string(),
            });
        }
        if self.token.as_deref().is_some_and(|t| t.trim().is_empty()) {
            return Err(Error::Config {
                flag: "--token",
                reason: "must not be empty".to_string(),
            });
        }
        Ok(())
    }
}

/// Why the server could not start or stopped.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// A setting is out of range.
    #[error("{flag}: {reason}")]
    Config {
        /// The flag.
        flag: &'static str,
        /// What is wrong.
        reason: String,
    },
    /// The address could not be bound.
    #[error("cannot listen on {addr} (is another server on that port? pick another with --addr)")]
    Bind {
        /// The address.
        addr: SocketAddr,
        /// The OS error.
        source: std::io::Error,
    },
    /// The server failed while running.
    #[error("the server stopped: {0}")]
    Io(#[from] std::io::Error),
}

/// An HTTP error: a status and a message naming the problem.
#[derive(Debug, Clone)]
pub(crate) struct ApiError {
    pub(crate) status: u16,
    pub(crate) message: String,
}

impl ApiError {
    pub(crate) fn new(status: u16, message: impl Into<String>) -> ApiError {
        ApiError {
            status,
            message: message.into(),
        }
    }
    pub(crate) fn bad_request(m: impl Into<String>) -> ApiError {
        ApiError::new(400, m)
    }
    pub(crate) fn not_found(m: impl Into<String>) -> ApiError {
        ApiError::new(404, m)
    }
    pub(crate) fn too_large(m: impl Into<String>) -> ApiError {
        ApiError::new(413, m)
    }
    pub(crate) fn unprocessable(m: impl Into<String>) -> ApiError {
        ApiError::new(422, m)
    }
    pub(crate) fn too_many(m: impl Into<String>) -> ApiError {
        ApiError::new(429, m)
    }
    pub(crate) fn internal(m: impl Into<String>) -> ApiError {
        ApiError::new(500, m)
    }
    pub(crate) fn timeout(m: impl Into<String>) -> ApiError {
        ApiError::new(503, m)
    }
}

/// A running server.
#[derive(Debug)]
pub struct Server {
    addr: SocketAddr,
    metrics: Arc<Metrics>,
    shutdown: Option<tokio::sync::oneshot::Sender<()>>,
    thread: Option<std::thread::JoinHandle<Result<(), Error>>>,
}

impl Server {
    /// The address it listens on (the port the OS chose, for port 0).
    pub fn addr(&self) -> SocketAddr {
        self.addr
    }

    /// Its counters.
    pub fn metrics(&self) -> &Metrics {
        &self.metrics
    }

    /// Blocks until the server stops (Ctrl-C or SIGTERM: in-flight requests finish first).
    pub fn wait(mut self) -> Result<(), Error> {
        let thread = self.thread.take().expect("joined once");
        thread.join().unwrap_or_else(|_| {
            Err(Error::Io(std::io::Error::other(
                "the server thread panicked",
            )))
        })
    }

    /// Stops the server after the requests in flight and waits for it.
    pub fn shutdown(mut self) -> Result<(), Error> {
        if let Some(tx) = self.shutdown.take() {
            let _ = tx.send(());
        }
        self.wait()
    }
}

impl Drop for Server {
    fn drop(&mut self) {
        if let Some(tx) = self.shutdown.take() {
            let _ = tx.send(());
        }
        if let Some(thread) = self.thread.take() {
            let _ = thread.join();
        }
    }
}

/// Binds `config.addr` and serves `method` (with `encoder` for images and task texts; without
/// one, clients send embeddings) in background threads; `options` are the test-time settings
/// every episode uses.
pub fn start(
    method: Method,
    encoder: Option<Encoder>,
    options: ScoreOptions,
    config: ServeConfig,
) -> Result<Server, Error> {
    config.validate()?;
    // The method must be able to stream before anything listens.
    method
        .resolve(&options)
        .and_then(|_| {
            let d = method
                .embed_dim()
                .or(encoder.as_ref().map(|e| e.embed_dim()));
            let mut unit = vec![0.0; d.unwrap_or(1)];
            unit[0] = 1.0;
            method.start_episode(&unit, &options).map(|_| ())
        })
        .map_err(|e| Error::Config {
            flag: match method.kind() {
                vita_core::MethodKind::Clock => "--method",
                _ => "--mode",
            },
            reason: e.to_string(),
        })?;
    let listener = std::net::TcpListener::bind(config.addr).map_err(|source| Error::Bind {
        addr: config.addr,
        source,
    })?;
    listener.set_nonblocking(true)?;
    let addr = listener.local_addr()?;
    let metrics = Arc::new(Metrics::default());
    let (jobs, queue) = std::sync::mpsc::sync_channel(config.queue_depth);
    let state = http::State::new(
        &method,
        encoder.as_ref(),
        &options,
        &config,
        jobs,
        metrics.clone(),
    );
    let worker = worker::Worker::new(method, encoder, options, config, metrics.clone());
    std::thread::Builder::new()
        .name("vita-model".to_string())
        .spawn(move || worker.run(queue))?;
    let (shutdown, stop) = tokio::sync::oneshot::channel();
    let thread = std::thread::Builder::new()
        .name("vita-http".to_string())
        .spawn(move || http::run(listener, state, stop))?;
    Ok(Server {
        addr,
        metrics,
        shutdown: Some(shutdown),
        thread: Some(thread),
    })
}
