//! `vita serve`: values over HTTP for closed-loop control (the `vita-serve` crate).

use std::net::SocketAddr;
use std::path::PathBuf;
use std::time::Duration;

use anyhow::{Context, Result};

use crate::args::{self, MethodArgs};

/// Flags of `vita serve`.
#[derive(Debug, clap::Args)]
pub struct Args {
    #[command(flatten)]
    method: MethodArgs,
    /// The encoder folder the checkpoint was trained with: images and task texts are encoded
    /// with it. Without it clients send embeddings.
    #[arg(long, value_name = "DIR")]
    encoder: Option<PathBuf>,
    /// Address to listen on; loopback unless you give another (then also give --token).
    #[arg(long, default_value = "127.0.0.1:8080")]
    addr: SocketAddr,
    /// cpu, cuda or cuda:N (the encoder's device; the value head steps on the CPU).
    #[arg(long, default_value = "cpu", value_parser = args::device)]
    device: vita::Device,
    /// Open episodes at most (creating one more answers 429).
    #[arg(long, default_value_t = 1024, value_parser = args::count, allow_negative_numbers = true)]
    max_episodes: usize,
    /// Bytes of one image at most (413 above).
    #[arg(long, default_value_t = 8 << 20, value_parser = args::count, allow_negative_numbers = true)]
    max_frame_bytes: usize,
    /// Pixels of one image at most, from its header before decoding.
    #[arg(long, default_value_t = 16_000_000, value_parser = clap::value_parser!(u64).range(1..), allow_negative_numbers = true)]
    max_pixels: u64,
    /// Frames of one `POST /v1/frames:batch` at most.
    #[arg(long, default_value_t = 256, value_parser = args::count, allow_negative_numbers = true)]
    max_request_frames: usize,
    /// Bytes of one `POST /v1/frames:batch` body at most.
    #[arg(long, default_value_t = 64 << 20, value_parser = args::count, allow_negative_numbers = true)]
    max_request_bytes: usize,
    /// Seconds without a frame after which an episode is evicted (then 404).
    #[arg(long, default_value_t = 300.0, value_parser = args::positive, allow_negative_numbers = true)]
    idle_timeout: f64,
    /// Seconds a frame may wait in the queue; later it is answered 503, not applied.
    #[arg(long, default_value_t = 30.0, value_parser = args::positive, allow_negative_numbers = true)]
    request_timeout: f64,
    /// Requests waiting for the model at most (429 beyond).
    #[arg(long, default_value_t = 256, value_parser = args::count, allow_negative_numbers = true)]
    queue_depth: usize,
    /// Frames encoded together at most (16: on CPUs larger batches cost more per frame; on a
    /// GPU raise it).
    #[arg(long, default_value_t = 16, value_parser = args::count, allow_negative_numbers = true)]
    max_batch: usize,
    /// Milliseconds the model waits for more frames before it runs a batch.
    #[arg(long, default_value_t = 5, allow_negative_numbers = true)]
    max_wait_ms: u64,
    /// Require `Authorization: Bearer TOKEN` on every request but /healthz (or set
    /// VITA_SERVE_TOKEN, which keeps it out of the process list).
    #[arg(long)]
    token: Option<String>,
}

/// Seconds as a duration (too many for one: more than the year the server allows).
fn secs(s: f64) -> Duration {
    Duration::try_from_secs_f64(s).unwrap_or(Duration::MAX)
}

/// Runs `vita serve` until Ctrl-C.
pub fn run(args: Args) -> Result<()> {
    let method = args.method.open(args.device, args.encoder.clone())?;
    let encoder = match &args.encoder {
        Some(dir) => Some(
            vita::Encoder::load(dir, args.device)
                .with_context(|| format!("--encoder {}", dir.display()))?,
        ),
        None => None,
    };
    if let Some(dir) = &args.encoder {
        // A checkpoint trained on another encoder's features would give meaningless values.
        method.check_encoder(&vita::encoder_dir_hash(dir)?)?;
    }
    let token = args
        .token
        .clone()
        .or_else(|| std::env::var("VITA_SERVE_TOKEN").ok());
    if !args.addr.ip().is_loopback() && token.is_none() {
        eprintln!(
            "warning: listening on {} without --token: anyone who can reach it can use it",
            args.addr
        );
    }
    let config = vita_serve::ServeConfig {
        addr: args.addr,
        max_episodes: args.max_episodes,
        max_frame_bytes: args.max_frame_bytes,
        max_pixels: args.max_pixels,
        max_request_frames: args.max_request_frames,
        max_request_bytes: args.max_request_bytes,
        idle_timeout: secs(args.idle_timeout),
        request_timeout: secs(args.request_timeout),
        queue_depth: args.queue_depth,
        max_batch: args.max_batch,
        max_wait: Duration::from_millis(args.max_wait_ms),
        token,
    };
    let server = vita_serve::start(method, encoder, args.method.score_options(), config)?;
    // The one line a script waits for before it sends requests.
    println!("vita serve: listening on http://{}", server.addr());
    eprintln!("Ctrl-C stops it (requests in flight finish first)");
    server.wait()?;
    Ok(())
}
