//! `vita serve` under load: frames/s and latency percentiles for 1, 8 and 64 concurrent
//! episodes (one client thread each, one frame per request, JPEG bodies over loopback
//! HTTP), against the same frames scored one by one without a server (decode, preprocess,
//! encode a batch of one, step: what 64 sequential single-frame `vita score` calls do, less
//! their process start and model load). Also the value head's step time against the
//! encoder's time per frame.
//!
//! `cargo bench -p vita-serve --bench serve -- [--encoder DIR]... [--frames N]`; without
//! `--encoder` it uses the test suite's exported encoders (`<target>/tmp/encoders/tiny` and
//! `vit-b-32-random`) where they exist. The VITA head is untrained (random init, the
//! encoder's width): the timings do not depend on its weights, and no value here means
//! anything.

use std::io::{Read, Write};
use std::net::{SocketAddr, TcpStream};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use vita_core::crates::ttt::{
    save_checkpoint, AdamW, CheckpointMeta, HeadConfig, InnerConfig, TrainConfig, ValueHead,
};
use vita_core::{Device, Encoder, Method, MethodOptions, ScoreOptions};

/// An untrained VITA checkpoint of width `dim` in `dir`.
fn checkpoint(dir: &Path, dim: usize) -> PathBuf {
    let head = HeadConfig {
        embed_dim: dim,
        ..HeadConfig::default()
    };
    let model = ValueHead::new(head, Device::Cpu, tch::Kind::Float, 0).unwrap();
    let meta = CheckpointMeta {
        vita_version: env!("CARGO_PKG_VERSION").to_string(),
        method: "vita".to_string(),
        head,
        train: TrainConfig::default(),
        inner: InnerConfig::default(),
        init_seed: 0,
        epochs_done: 0,
        data: Vec::new(),
    };
    let out = dir.join(format!("untrained-{dim}"));
    std::fs::create_dir_all(&out).unwrap();
    save_checkpoint(&out, &model, &AdamW::new(0.0), &meta).unwrap();
    out
}

/// `n` distinct 256 × 256 JPEG frames.
fn frames(n: usize) -> Vec<Vec<u8>> {
    (0..n)
        .map(|i| {
            let image = image::RgbImage::from_fn(256, 256, |x, y| {
                image::Rgb([
                    (x + 3 * i as u32) as u8,
                    (y * 2) as u8,
                    ((x ^ y) + i as u32) as u8,
                ])
            });
            let mut out = std::io::Cursor::new(Vec::new());
            image.write_to(&mut out, image::ImageFormat::Jpeg).unwrap();
            out.into_inner()
        })
        .collect()
}

fn request(addr: SocketAddr, path: &str, kind: &str, body: &[u8]) -> String {
    let mut stream = TcpStream::connect(addr).unwrap();
    let head = format!(
        "POST {path} HTTP/1.1\r\nHost: {addr}\r\nContent-Type: {kind}\r\nContent-Length: {}\r\nConnection: close\r\n\r\n",
        body.len()
    );
    stream.write_all(head.as_bytes()).unwrap();
    stream.write_all(body).unwrap();
    let mut raw = String::new();
    stream.read_to_string(&mut raw).unwrap();
    assert!(raw.starts_with("HTTP/1.1 20"), "{raw}");
    raw
}

fn percentile(sorted: &[Duration], p: f64) -> Duration {
    sorted[((sorted.len() - 1) as f64 * p).round() as usize]
}

struct Row {
    what: String,
    frames: usize,
    secs: f64,
    p50: Duration,
    p99: Duration,
}

/// `episodes` clients, `per` frames each, against a live server.
fn served(addr: SocketAddr, images: &[Vec<u8>], episodes: usize, per: usize) -> Row {
    let start = Instant::now();
    let mut latencies: Vec<Duration> = std::thread::scope(|scope| {
        let handles: Vec<_> = (0..episodes)
            .map(|e| {
                scope.spawn(move || {
                    let body = format!("{{\"task\": \"put the block in the bowl {e}\"}}");
                    let raw = request(addr, "/v1/episodes", "application/json", body.as_bytes());
                    let body = raw.split_once("\r\n\r\n").expect("a body").1;
                    let id = serde_json::from_str::<serde_json::Value>(body).unwrap()["id"]
                        .as_u64()
                        .expect("an episode id");
                    let path = format!("/v1/episodes/{id}/frames");
                    (0..per)
                        .map(|t| {
                            let t0 = Instant::now();
                            request(addr, &path, "image/jpeg", &images[(e + t) % images.len()]);
                            t0.elapsed()
                        })
                        .collect::<Vec<_>>()
                })
            })
            .collect();
        handles
            .into_iter()
            .flat_map(|h| h.join().unwrap())
            .collect()
    });
    let secs = start.elapsed().as_secs_f64();
    latencies.sort();
    Row {
        what: format!("vita serve, {episodes} episodes"),
        frames: episodes * per,
        secs,
        p50: percentile(&latencies, 0.5),
        p99: percentile(&latencies, 0.99),
    }
}

/// The same frames one at a time without a server.
fn sequential(method: &Method, encoder: &Encoder, images: &[Vec<u8>], n: usize) -> (Row, f64, f64) {
    let text = encoder.encode_text("put the block in the bowl").unwrap();
    let mut episode = method
        .start_episode(&text, &ScoreOptions::default())
        .unwrap();
    let (mut latencies, mut encode_s, mut step_s) = (Vec::new(), 0.0, 0.0);
    // TorchScript's first calls optimize the graph: not part of a steady state.
    for image in &images[..4] {
        let pixels = encoder.preprocess(&vita_core::crates::encoder::decode_image(image).unwrap());
        encoder.encode_preprocessed(&pixels, 1).unwrap();
    }
    let start = Instant::now();
    for t in 0..n {
        let t0 = Instant::now();
        let image = vita_core::crates::encoder::decode_image(&images[t % images.len()]).unwrap();
        let pixels = encoder.preprocess(&image);
        let t1 = Instant::now();
        let embedding = encoder.encode_preprocessed(&pixels, 1).unwrap();
        let t2 = Instant::now();
        method.step_episode(&mut episode, &embedding).unwrap();
        let t3 = Instant::now();
        encode_s += (t2 - t1).as_secs_f64();
        step_s += (t3 - t2).as_secs_f64();
        latencies.push(t3 - t0);
    }
    let secs = start.elapsed().as_secs_f64();
    latencies.sort();
    let row = Row {
        what: "sequential single frames, no server".to_string(),
        frames: n,
        secs,
        p50: percentile(&latencies, 0.5),
        p99: percentile(&latencies, 0.99),
    };
    (row, encode_s / n as f64, step_s / n as f64)
}

/// `vita score` on a one-frame folder, a few times: the cost of scoring a frame by starting
/// the command per frame (process start, model load, one frame). Needs `target/release/vita`.
fn process_per_frame(ckpt: &Path, encoder: &Path, image: &[u8], work: &Path) -> Option<Row> {
    let exe = std::env::current_exe()
        .ok()?
        .parent()?
        .parent()?
        .join("vita");
    if !exe.is_file() {
        eprintln!(
            "no {} (cargo build --release -p vita-cli): skipping the per-frame command row",
            exe.display()
        );
        return None;
    }
    let folder = work.join("one-frame");
    std::fs::create_dir_all(&folder).unwrap();
    std::fs::write(folder.join("f0.jpg"), image).unwrap();
    let calls = 4;
    let mut latencies = Vec::new();
    let start = Instant::now();
    for _ in 0..calls {
        let t0 = Instant::now();
        let out = std::process::Command::new(&exe)
            .args(["score", "--checkpoint"])
            .arg(ckpt)
            .arg("--frames")
            .arg(&folder)
            .args(["--task", "put the block in the bowl", "--encoder"])
            .arg(encoder)
            .args(["--format", "json"])
            .output()
            .unwrap();
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        latencies.push(t0.elapsed());
    }
    latencies.sort();
    Some(Row {
        what: "`vita score` per frame (a process each)".to_string(),
        frames: calls,
        secs: start.elapsed().as_secs_f64(),
        p50: percentile(&latencies, 0.5),
        p99: percentile(&latencies, 0.99),
    })
}

fn bench(encoder_dir: &Path, total: usize, work: &Path) {
    let encoder = Encoder::load(encoder_dir, Device::Cpu).unwrap();
    let dim = encoder.embed_dim();
    let ckpt = checkpoint(work, dim);
    let method = Method::open(ckpt.to_str().unwrap(), &MethodOptions::default()).unwrap();
    let images = frames(16);
    let name = encoder.config().model.clone();
    let (baseline, encode_per, step_per) = sequential(&method, &encoder, &images, total.min(64));
    // Episodes of a batch, encoded together: the encoder's time per frame at batch 64.
    let pixels: Vec<f32> = (0..64)
        .flat_map(|i| {
            encoder.preprocess(&vita_core::crates::encoder::decode_image(&images[i % 16]).unwrap())
        })
        .collect();
    let per_frame = |batch: usize| {
        let part = &pixels[..pixels.len() / 64 * batch];
        encoder.encode_preprocessed(part, batch).unwrap(); // warm this shape
        let t0 = Instant::now();
        for _ in 0..(64 / batch).clamp(1, 4) {
            encoder.encode_preprocessed(part, batch).unwrap();
        }
        t0.elapsed().as_secs_f64() / (batch * (64 / batch).clamp(1, 4)) as f64
    };
    let curve: Vec<(usize, f64)> = [1, 4, 8, 16, 32, 64]
        .into_iter()
        .map(|b| (b, per_frame(b)))
        .collect();
    let batched_per = curve.last().expect("64").1;
    let server = vita_serve::start(
        method,
        Some(Encoder::load(encoder_dir, Device::Cpu).unwrap()),
        ScoreOptions::default(),
        vita_serve::ServeConfig {
            addr: SocketAddr::from(([127, 0, 0, 1], 0)),
            ..Default::default()
        },
    )
    .unwrap();
    let mut rows = vec![baseline];
    if let Some(row) = process_per_frame(&ckpt, encoder_dir, &images[0], work) {
        rows.push(row);
    }
    served(server.addr(), &images, 8, 2); // warm-up (batch shapes the encoder has not seen)
    for episodes in [1usize, 8, 64] {
        let per = (total / episodes).max(2);
        rows.push(served(server.addr(), &images, episodes, per));
    }
    let base_fps = rows[0].frames as f64 / rows[0].secs;
    println!("\n{name} (D = {dim}), untrained VITA head, CPU");
    println!("| how | frames | frames/s | × sequential | p50 ms | p99 ms |");
    println!("|---|---:|---:|---:|---:|---:|");
    for r in &rows {
        let fps = r.frames as f64 / r.secs;
        println!(
            "| {} | {} | {:.1} | {:.2} | {:.1} | {:.1} |",
            r.what,
            r.frames,
            fps,
            fps / base_fps,
            r.p50.as_secs_f64() * 1e3,
            r.p99.as_secs_f64() * 1e3
        );
    }
    println!(
        "value-head step {:.3} ms/frame; encoder {:.2} ms/frame alone, {:.2} ms/frame in a batch of 64: \
         the step is {:.2} % / {:.2} % of the encoder's time",
        step_per * 1e3,
        encode_per * 1e3,
        batched_per * 1e3,
        100.0 * step_per / encode_per,
        100.0 * step_per / batched_per
    );
    let curve: Vec<String> = curve
        .iter()
        .map(|(b, t)| format!("{b}: {:.2}", t * 1e3))
        .collect();
    println!("encoder ms/frame by batch size: {}", curve.join(", "));
    server.shutdown().unwrap();
}

fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let mut encoders: Vec<PathBuf> = Vec::new();
    let mut total = 256;
    let mut it = args.iter();
    while let Some(a) = it.next() {
        match a.as_str() {
            "--encoder" => encoders.push(it.next().expect("--encoder DIR").into()),
            "--frames" => total = it.next().expect("--frames N").parse().expect("a count"),
            _ => {} // cargo bench passes --bench
        }
    }
    if encoders.is_empty() {
        let target = std::env::var_os("CARGO_TARGET_DIR")
            .map(PathBuf::from)
            .unwrap_or_else(|| Path::new(env!("CARGO_MANIFEST_DIR")).join("../../target"));
        for name in ["tiny", "vit-b-32-random"] {
            let dir = target.join("tmp/encoders").join(name);
            if dir.join("encoder.json").is_file() {
                encoders.push(dir);
            } else {
                eprintln!(
                    "skipping {}: not exported (the test suite makes it)",
                    dir.display()
                );
            }
        }
    }
    let cpuinfo = std::fs::read_to_string("/proc/cpuinfo").unwrap_or_default();
    let line = |key: &str| {
        cpuinfo
            .lines()
            .find(|l| l.starts_with(key))
            .unwrap_or_default()
            .to_string()
    };
    let (flags, model) = (line("flags"), line("model name"));
    println!(
        "{model}; {} threads",
        std::thread::available_parallelism().map_or(0, |n| n.get())
    );
    let wanted = ["avx2", "avx512f", "avx512_bf16", "amx_tile", "amx_bf16"];
    let have: Vec<&str> = wanted
        .iter()
        .copied()
        .filter(|f| flags.split_whitespace().any(|x| x == *f))
        .collect();
    println!("cpu flags of note: {}", have.join(" "));
    let work = tempfile::tempdir().unwrap();
    for dir in &encoders {
        bench(dir, total, work.path());
    }
}
