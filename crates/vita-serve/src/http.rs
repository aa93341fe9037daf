//! Routes, request parsing and the answers: everything between the socket and the model
//! thread's queue. Images are decoded and preprocessed here, on tokio's blocking threads,
//! so the model thread only runs the encoder and the steps.

use std::sync::atomic::Ordering;
use std::sync::mpsc::{SyncSender, TrySendError};
use std::sync::Arc;
use std::time::{Duration, Instant};

use axum::body::Bytes;
use axum::extract::rejection::BytesRejection;
use axum::extract::{DefaultBodyLimit, MatchedPath, Path, Request};
use axum::http::{header, HeaderMap, StatusCode};
use axum::middleware::Next;
use axum::response::{IntoResponse, Response};
use axum::routing::{delete, get, post};
use axum::{Json, Router};
use base64::Engine;
use serde::Deserialize;
use tokio::sync::oneshot;
use vita_core::{Encoder, Method, ScoreOptions};

use crate::metrics::Metrics;
use crate::worker::{EpisodeInfo, Frame, FrameInput, FrameValue, Job, Reply};
use crate::{ApiError, Error, ServeConfig};

impl IntoResponse for ApiError {
    fn into_response(self) -> Response {
        let status = StatusCode::from_u16(self.status).unwrap_or(StatusCode::INTERNAL_SERVER_ERROR);
        let body = serde_json::json!({"error": {"status": self.status, "message": self.message}});
        (status, Json(body)).into_response()
    }
}

/// How images become the encoder's input.
#[derive(Debug, Clone)]
struct Pixels {
    size: u32,
    mean: [f32; 3],
    std: [f32; 3],
}

/// What every handler shares.
#[derive(Debug, Clone)]
pub(crate) struct State {
    jobs: SyncSender<Job>,
    metrics: Arc<Metrics>,
    config: Arc<ServeConfig>,
    pixels: Option<Pixels>,
    embed_dim: Option<usize>,
    health: Arc<serde_json::Value>,
    /// Image decoding at once at most (each may hold a large decoded image).
    decoders: Arc<tokio::sync::Semaphore>,
}

impl State {
    pub(crate) fn new(
        method: &Method,
        encoder: Option<&Encoder>,
        options: &ScoreOptions,
        config: &ServeConfig,
        jobs: SyncSender<Job>,
        metrics: Arc<Metrics>,
    ) -> State {
        let pixels = encoder.map(|e| {
            let c = e.config();
            Pixels {
                size: c.image_size as u32,
                mean: c.mean.map(|m| m as f32),
                std: c.std.map(|s| s as f32),
            }
        });
        let embed_dim = method.embed_dim().or(encoder.map(|e| e.embed_dim()));
        let (mode, inner) = method
            .resolve(options)
            .unwrap_or((vita_core::Mode::Vita, None));
        let health = serde_json::json!({
            "status": "ok",
            "vita_version": env!("CARGO_PKG_VERSION"),
            "method": method.kind().name(),
            "checkpoint": method.checkpoint().map(|p| p.display().to_string()),
            "mode": mode.name(),
            "inner": inner,
            "encoder": encoder.map(|e| e.config().model.clone()),
            "embed_dim": embed_dim,
            "config": config,
        });
        State {
            jobs,
            metrics,
            config: Arc::new(config.clone()),
            pixels,
            embed_dim,
            health: Arc::new(health),
            decoders: Arc::new(tokio::sync::Semaphore::new(
                std::thread::available_parallelism().map_or(2, |n| n.get()) * 2,
            )),
        }
    }

    /// Queues a job; a full queue is a 429.
    fn submit(&self, job: Job) -> Result<(), ApiError> {
        self.metrics.queued.fetch_add(1, Ordering::Relaxed);
        match self.jobs.try_send(job) {
            Ok(()) => Ok(()),
            Err(e) => {
                self.metrics.queued.fetch_sub(1, Ordering::Relaxed);
                Err(match e {
                    TrySendError::Full(_) => {
                        self.metrics.rejected.fetch_add(1, Ordering::Relaxed);
                        ApiError::too_many(format!(
                            "the queue is full ({} requests wait for the model, --queue-depth); \
                             retry shortly",
                            self.config.queue_depth
                        ))
                    }
                    TrySendError::Disconnected(_) => ApiError::internal("the model thread stopped"),
                })
            }
        }
    }

    /// Waits for the model thread's answer (it answers expired frames itself; this bound
    /// only guards against a wedged thread).
    async fn answer<T>(&self, rx: oneshot::Receiver<T>) -> Result<T, ApiError> {
        let bound = self.config.request_timeout + Duration::from_secs(60);
        match tokio::time::timeout(bound, rx).await {
            Ok(Ok(v)) => Ok(v),
            Ok(Err(_)) => Err(ApiError::internal("the model thread dropped the request")),
            Err(_) => Err(ApiError::timeout("no answer from the model thread")),
        }
    }
}

/// Serves until `stop` fires or the process gets Ctrl-C / SIGTERM.
pub(crate) fn run(
    listener: std::net::TcpListener,
    state: State,
    stop: oneshot::Receiver<()>,
) -> Result<(), Error> {
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .thread_name("vita-http")
        .build()?;
    runtime.block_on(async move {
        let listener = tokio::net::TcpListener::from_std(listener)?;
        let shutdown = async move {
            let term = async {
                #[cfg(unix)]
                if let Ok(mut s) =
                    tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate())
                {
                    s.recv().await;
                    return;
                }
                std::future::pending::<()>().await
            };
            tokio::select! {
                _ = stop => {}
                _ = tokio::signal::ctrl_c() => {}
                _ = term => {}
            }
        };
        axum::serve(listener, router(state))
            .with_graceful_shutdown(shutdown)
            .await?;
        Ok(())
    })
}

fn router(state: State) -> Router {
    let c = &state.config;
    // Base64 makes an image 4/3 larger; JSON embeddings are small.
    let frame_limit = (c.max_frame_bytes / 3)
        .saturating_mul(4)
        .saturating_add(64 << 10);
    let batch_limit = c.max_request_bytes;
    Router::new()
        .route("/healthz", get(health))
        .route("/metrics", get(metrics))
        .route(
            "/v1/episodes",
            post(create).layer(DefaultBodyLimit::max(1 << 20)),
        )
        .route(
            "/v1/episodes/{id}/frames",
            post(frame).layer(DefaultBodyLimit::max(frame_limit)),
        )
        .route("/v1/episodes/{id}/reset", post(reset))
        .route("/v1/episodes/{id}", delete(close))
        .route(
            "/v1/frames:batch",
            post(batch).layer(DefaultBodyLimit::max(batch_limit)),
        )
        .fallback(|| async {
            ApiError::not_found("no such route (see GET /healthz and docs/SERVE.md)")
        })
        .method_not_allowed_fallback(|| async {
            ApiError::new(
                405,
                "this route does not take that method (see docs/SERVE.md)",
            )
        })
        .layer(axum::middleware::from_fn_with_state(state.clone(), guard))
        .with_state(state)
}

/// The bearer token, then the request counted and timed.
async fn guard(
    axum::extract::State(state): axum::extract::State<State>,
    request: Request,
    next: Next,
) -> Response {
    let start = Instant::now();
    let route = request
        .extensions()
        .get::<MatchedPath>()
        .map_or("unmatched".to_string(), |p| p.as_str().to_string());
    let response = match &state.config.token {
        Some(token) if route != "/healthz" && !authorized(request.headers(), token) => {
            ApiError::new_unauthorized().into_response()
        }
        _ => next.run(request).await,
    };
    state
        .metrics
        .request(&route, response.status().as_u16(), start.elapsed());
    response
}

fn authorized(headers: &HeaderMap, token: &str) -> bool {
    let Some(given) = headers
        .get(header::AUTHORIZATION)
        .and_then(|v| v.to_str().ok())
        .and_then(|v| v.strip_prefix("Bearer "))
    else {
        return false;
    };
    // Constant-time in the token's length.
    given.len() == token.len()
        && given
            .bytes()
            .zip(token.bytes())
            .fold(0u8, |acc, (a, b)| acc | (a ^ b))
            == 0
}

impl ApiError {
    fn new_unauthorized() -> ApiError {
        ApiError {
            status: 401,
            message: "this server needs `Authorization: Bearer TOKEN` (the --token it was \
                      started with)"
                .to_string(),
        }
    }
}

async fn health(axum::extract::State(state): axum::extract::State<State>) -> Response {
    let mut health = (*state.health).clone();
    health["episodes"] = state.metrics.episodes().into();
    health["frames"] = state.metrics.frames().into();
    Json(health).into_response()
}

async fn metrics(axum::extract::State(state): axum::extract::State<State>) -> Response {
    (
        [(header::CONTENT_TYPE, "text/plain; version=0.0.4")],
        state.metrics.render(),
    )
        .into_response()
}

/// A body within the route's limit, or the error that names the flag.
fn body(body: Result<Bytes, BytesRejection>, flag: &str) -> Result<Bytes, ApiError> {
    body.map_err(|e| match e.status() {
        StatusCode::PAYLOAD_TOO_LARGE => {
            ApiError::too_large(format!("the request body is larger than {flag} allows"))
        }
        _ => ApiError::bad_request(format!("cannot read the request body: {}", e.body_text())),
    })
}

fn json<T: serde::de::DeserializeOwned>(bytes: &[u8], what: &str) -> Result<T, ApiError> {
    serde_json::from_slice(bytes)
        .map_err(|e| ApiError::bad_request(format!("{what}: not the JSON expected: {e}")))
}

fn episode_id(text: &str) -> Result<u64, ApiError> {
    text.parse()
        .map_err(|_| ApiError::not_found(format!("'{text}' is not an episode id (a number)")))
}

/// The longest task text taken.
const MAX_TASK_BYTES: usize = 4096;

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct CreateBody {
    task: String,
    #[serde(default)]
    text_embedding: Option<Vec<f32>>,
}

async fn create(
    axum::extract::State(state): axum::extract::State<State>,
    raw: Result<Bytes, BytesRejection>,
) -> Result<Response, ApiError> {
    let request: CreateBody = json(
        &body(raw, "the 1 MiB limit of this route")?,
        "POST /v1/episodes",
    )?;
    if request.task.len() > MAX_TASK_BYTES {
        return Err(ApiError::bad_request(format!(
            "task: {} bytes, more than {MAX_TASK_BYTES} (an instruction, not a document)",
            request.task.len()
        )));
    }
    if request.task.trim().is_empty() && request.text_embedding.is_none() {
        return Err(ApiError::bad_request(
            "task: must not be empty (the episode's instruction)",
        ));
    }
    if let Some(text) = &request.text_embedding {
        check_embedding(&state, text, "text_embedding")?;
    }
    let (reply, rx) = oneshot::channel();
    state.submit(Job::Create {
        task: request.task,
        text_embedding: request.text_embedding,
        reply,
    })?;
    let info: EpisodeInfo = state.answer(rx).await??;
    Ok((StatusCode::CREATED, Json(info)).into_response())
}

async fn reset(
    axum::extract::State(state): axum::extract::State<State>,
    Path(id): Path<String>,
) -> Result<Json<EpisodeInfo>, ApiError> {
    episode_job(&state, &id, |episode, reply| Job::Reset { episode, reply }).await
}

async fn close(
    axum::extract::State(state): axum::extract::State<State>,
    Path(id): Path<String>,
) -> Result<Json<EpisodeInfo>, ApiError> {
    episode_job(&state, &id, |episode, reply| Job::Delete { episode, reply }).await
}

/// A job on the episode `id` (of the path), queued and answered.
async fn episode_job(
    state: &State,
    id: &str,
    job: impl FnOnce(u64, Reply<EpisodeInfo>) -> Job,
) -> Result<Json<EpisodeInfo>, ApiError> {
    let (reply, rx) = oneshot::channel();
    state.submit(job(episode_id(id)?, reply))?;
    Ok(Json(state.answer(rx).await??))
}

/// A frame in JSON: one of the two.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct FrameJson {
    #[serde(default)]
    episode: Option<u64>,
    #[serde(default)]
    image_b64: Option<String>,
    #[serde(default)]
    embedding: Option<Vec<f32>>,
}

fn check_embedding(state: &State, x: &[f32], what: &str) -> Result<(), ApiError> {
    if let Some(d) = state.embed_dim {
        if x.len() != d {
            return Err(ApiError::unprocessable(format!(
                "{what}: {} values, the method needs {d} (its encoder's width)",
                x.len()
            )));
        }
    }
    if x.is_empty() {
        return Err(ApiError::unprocessable(format!("{what}: empty")));
    }
    // The encoder's embeddings are finite unit vectors; anything else would move the value
    // without a word (docs/SERVE.md: L2-normalized).
    match vita_core::crates::store::embedding_problem(x) {
        Some(problem) => Err(ApiError::unprocessable(format!(
            "{what}: {problem}; divide it by its L2 norm"
        ))),
        None => Ok(()),
    }
}

/// Decodes and preprocesses an image (JPEG or PNG bytes).
fn image_input(state: &State, bytes: &[u8]) -> Result<FrameInput, ApiError> {
    let Some(p) = &state.pixels else {
        return Err(ApiError::bad_request(
            "this server has no encoder (start it with --encoder DIR): send {\"embedding\": [...]}",
        ));
    };
    if bytes.len() > state.config.max_frame_bytes {
        return Err(ApiError::too_large(format!(
            "the image is {} bytes, more than --max-frame-bytes ({})",
            bytes.len(),
            state.config.max_frame_bytes
        )));
    }
    let image = vita_core::crates::encoder::decode_image_within(bytes, state.config.max_pixels)
        .map_err(|e| ApiError::unprocessable(format!("the image cannot be decoded: {e}")))?;
    Ok(FrameInput::Pixels(vita_core::crates::encoder::preprocess(
        &image, p.size, p.mean, p.std,
    )))
}

/// A JSON frame's input.
fn json_input(state: &State, frame: FrameJson) -> Result<FrameInput, ApiError> {
    match (frame.image_b64, frame.embedding) {
        (Some(b64), None) => {
            let bytes = base64::engine::general_purpose::STANDARD
                .decode(b64.trim())
                .map_err(|e| ApiError::bad_request(format!("image_b64: not base64: {e}")))?;
            image_input(state, &bytes)
        }
        (None, Some(e)) => {
            check_embedding(state, &e, "embedding")?;
            Ok(FrameInput::Embedding(e))
        }
        _ => Err(ApiError::bad_request(
            "a frame is {\"image_b64\": \"...\"} or {\"embedding\": [...]}: exactly one of them",
        )),
    }
}

/// A JSON body: said so by its content type (any case), or one that starts with `{` (what
/// `curl -d` sends as a form): no JPEG or PNG does.
fn is_json(headers: &HeaderMap, body: &[u8]) -> bool {
    let said = headers
        .get(header::CONTENT_TYPE)
        .and_then(|v| v.to_str().ok())
        .is_some_and(|v| {
            v.trim()
                .to_ascii_lowercase()
                .starts_with("application/json")
        });
    said || body.iter().find(|b| !b.is_ascii_whitespace()) == Some(&b'{')
}

async fn frame(
    axum::extract::State(state): axum::extract::State<State>,
    Path(id): Path<String>,
    headers: HeaderMap,
    raw: Result<Bytes, BytesRejection>,
) -> Result<Json<FrameValue>, ApiError> {
    let episode = episode_id(&id)?;
    let bytes = body(raw, "--max-frame-bytes")?;
    let json_body = is_json(&headers, &bytes);
    let decode_state = state.clone();
    let _permit = state.decoders.acquire().await.expect("never closed");
    let input = tokio::task::spawn_blocking(move || {
        if json_body {
            let frame: FrameJson = json(&bytes, "the frame")?;
            if let Some(other) = frame.episode.filter(|e| *e != episode) {
                return Err(ApiError::bad_request(format!(
                    "episode: {other} in the body, {episode} in the path"
                )));
            }
            json_input(&decode_state, frame)
        } else {
            image_input(&decode_state, &bytes)
        }
    })
    .await
    .map_err(|_| ApiError::internal("decoding the frame failed"))??;
    let (reply, rx) = oneshot::channel();
    state.submit(Job::Frames {
        frames: vec![Frame { episode, input }],
        deadline: Instant::now() + state.config.request_timeout,
        reply,
    })?;
    let mut results = state.answer(rx).await?;
    Ok(Json(results.pop().expect("one answer per frame")?))
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct BatchBody {
    frames: Vec<FrameJson>,
}

async fn batch(
    axum::extract::State(state): axum::extract::State<State>,
    raw: Result<Bytes, BytesRejection>,
) -> Result<Json<serde_json::Value>, ApiError> {
    let bytes = body(raw, "--max-request-bytes")?;
    let request: BatchBody = json(&bytes, "POST /v1/frames:batch")?;
    let n = request.frames.len();
    if n == 0 || n > state.config.max_request_frames {
        return Err(ApiError::bad_request(format!(
            "frames: {n} frames; give 1 to {} (--max-request-frames)",
            state.config.max_request_frames
        )));
    }
    let decode_state = state.clone();
    let _permit = state.decoders.acquire().await.expect("never closed");
    // Per frame: its episode and input, or the error that is its answer.
    let decoded: Vec<Result<Frame, (Option<u64>, ApiError)>> =
        tokio::task::spawn_blocking(move || {
            request
                .frames
                .into_iter()
                .map(|f| {
                    let Some(episode) = f.episode else {
                        return Err((None, ApiError::bad_request("episode: missing")));
                    };
                    json_input(&decode_state, f)
                        .map(|input| Frame { episode, input })
                        .map_err(|e| (Some(episode), e))
                })
                .collect()
        })
        .await
        .map_err(|_| ApiError::internal("decoding the frames failed"))?;
    let mut good = Vec::with_capacity(n);
    let mut slots = Vec::with_capacity(n);
    for d in decoded {
        match d {
            Ok(frame) => {
                slots.push(Err(frame.episode));
                good.push(frame);
            }
            Err(e) => slots.push(Ok(e)),
        }
    }
    let mut answers = if good.is_empty() {
        Vec::new().into_iter()
    } else {
        let (reply, rx) = oneshot::channel();
        state.submit(Job::Frames {
            frames: good,
            deadline: Instant::now() + state.config.request_timeout,
            reply,
        })?;
        state.answer(rx).await?.into_iter()
    };
    let results: Vec<serde_json::Value> = slots
        .into_iter()
        .map(|slot| {
            // Ok: refused before the queue; Err(episode): queued, answered by the model.
            let result = match slot {
                Ok((episode, e)) => Err((episode, e)),
                Err(episode) => answers
                    .next()
                    .expect("one answer per frame")
                    .map_err(|e| (Some(episode), e)),
            };
            match result {
                Ok(v) => serde_json::to_value(v).expect("plain numbers"),
                Err((episode, e)) => serde_json::json!({
                    "episode": episode,
                    "error": {"status": e.status, "message": e.message},
                }),
            }
        })
        .collect();
    Ok(Json(serde_json::json!({ "results": results })))
}
