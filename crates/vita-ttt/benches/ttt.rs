//! VITA head throughput at the paper's sizes (D = 512, d' = 64, h = 64):
//! (1) meta-training: one optimizer step on 32 trajectories × 8 windows × 8 frames, 2 threads,
//!     with the fused (hand-written) meta-gradient and with autograd (forward through every
//!     inner step with the graph kept, backward), then AdamW;
//! (2) scoring: `vita` mode on one 120-frame trajectory at a time, 1 thread, by the head's
//!     plain-Rust copy (`PlainHead`, made once, as `vita score` and `vita serve` use it).
//! Prints a table, or one JSON object with `--json` (read by scripts/bench_ttt.py, which
//! runs the PyTorch reference beside it).
//!
//!     cargo bench -p vita-ttt --bench ttt [-- --json]

use std::time::Instant;

use tch::{Device, Kind, Tensor};
use vita_ttt::{AdamW, HeadConfig, InnerConfig, Mode, PlainHead, ValueHead};

/// The inner loop the benchmark's meta-gradients run (lr 0.1, one step, self weight 0.5, two
/// threads), as the autograd step beside them.
const INNER: vita_ttt::InnerStep = vita_ttt::InnerStep {
    lr: 0.1,
    steps: 1,
    self_weight: 0.5,
    threads: 2,
};

fn best<F: FnMut()>(reps: usize, mut f: F) -> f64 {
    (0..reps)
        .map(|_| {
            let start = Instant::now();
            f();
            start.elapsed().as_secs_f64()
        })
        .fold(f64::INFINITY, f64::min)
}

/// One 120-frame trajectory: image embeddings `[120, 512]` and the task's text `[512]`.
fn trajectory() -> (Vec<f32>, Vec<f32>) {
    let draw = |n: i64| {
        Vec::<f32>::try_from(Tensor::randn([n], (Kind::Float, Device::Cpu)) * 0.03).unwrap()
    };
    (draw(120 * 512), draw(512))
}

/// Multiply-adds of one `vita`-mode frame at these sizes (one inner step): the three
/// projections of the image share (`3d' × D`), then eight `d' × h`-sized products (the inner
/// MLP's forward, its backward `W2ᵀ g`, the two rank-one updates, the query's forward and the
/// head's first layer).
const FRAME_MULTIPLY_ADDS: f64 = (3 * 64 * 512 + 8 * 64 * 64) as f64;

/// This core's rate of 8-wide fused multiply-adds (f32 lanes per second), from twelve
/// independent chains (more than the FMA latency times the units): the ceiling of any scorer
/// built on them. `None` without AVX2 and FMA.
fn fma_lanes_per_s() -> Option<f64> {
    #[cfg(target_arch = "x86_64")]
    if std::is_x86_feature_detected!("avx2") && std::is_x86_feature_detected!("fma") {
        #[target_feature(enable = "avx2,fma")]
        unsafe fn chains(n: usize) -> f32 {
            use std::arch::x86_64::*;
            let mut acc = [_mm256_set1_ps(0.5); 12];
            let (a, b) = (_mm256_set1_ps(0.999_999), _mm256_set1_ps(1e-7));
            for _ in 0..n {
                for x in acc.iter_mut() {
                    *x = _mm256_fmadd_ps(*x, a, b);
                }
            }
            let mut s = [0f32; 8];
            _mm256_storeu_ps(
                s.as_mut_ptr(),
                acc.iter()
                    .fold(_mm256_setzero_ps(), |s, &x| _mm256_add_ps(s, x)),
            );
            s.iter().sum()
        }
        let n = 20_000_000;
        let s = best(3, || {
            // SAFETY: the features are present (checked above).
            std::hint::black_box(unsafe { chains(std::hint::black_box(n)) });
        });
        return Some((n * 12 * 8) as f64 / s);
    }
    None
}

fn main() {
    let json = std::env::args().any(|a| a == "--json");
    let head = ValueHead::new(HeadConfig::default(), Device::Cpu, Kind::Float, 0).unwrap();
    tch::manual_seed(0);

    tch::set_num_threads(2);
    let windows = 32 * 8;
    // As the sampler builds them: `[img_t; txt]` with one text per window.
    let image = Tensor::randn([windows, 8, 512], (Kind::Float, Device::Cpu)) * 0.03;
    let text = (Tensor::randn([windows, 1, 512], (Kind::Float, Device::Cpu)) * 0.03)
        .expand([windows, 8, 512], false);
    let z = Tensor::cat(&[image, text], 2);
    let mask = Tensor::ones([windows, 8], (Kind::Float, Device::Cpu));
    let labels = Tensor::rand([windows, 8], (Kind::Float, Device::Cpu));
    let mut opt = AdamW::new(1e-4);
    if std::env::args().any(|a| a == "--score-only") {
        // For profilers, and for comparing builds on a noisy host (run each several times,
        // in turn): vita-mode scoring alone, its mean time per frame.
        tch::set_num_threads(1);
        let plain = PlainHead::new(&head).unwrap();
        let (image, text) = trajectory();
        let start = std::time::Instant::now();
        for _ in 0..2000 {
            let _ = plain
                .score(&image, &text, Mode::Vita, &InnerConfig::default())
                .unwrap();
        }
        let us = start.elapsed().as_secs_f64() / (2000.0 * 120.0) * 1e6;
        println!("vita-mode scoring (1 thread), mean of 2000 trajectories: {us:.2} us per frame");
        if let Some(rate) = fma_lanes_per_s() {
            let floor = FRAME_MULTIPLY_ADDS / rate * 1e6;
            println!(
                "this core's FMA ceiling: {:.1} G multiply-adds/s, so a frame's {} k take >= {floor:.2} us ({:.0} % of it reached)",
                rate / 1e9,
                FRAME_MULTIPLY_ADDS / 1e3,
                100.0 * floor / us
            );
        }
        return;
    }
    if std::env::args().any(|a| a == "--fused-only") {
        // For profilers: the fused meta-gradient alone.
        for _ in 0..20 {
            let _ = head.meta_gradient(&z, &mask, &labels, INNER).unwrap();
        }
        return;
    }
    let autograd_step_s = best(5, || {
        let out = head.meta_loss(&z, &mask, &labels, 0.1, 1, 0.5).unwrap();
        opt.step(head.var_store(), &out.loss, 1e-4).unwrap();
    });
    let train_step_s = best(5, || {
        let (_, grads) = head.meta_gradient(&z, &mask, &labels, INNER).unwrap();
        opt.step_with(head.var_store(), &grads, 1e-4).unwrap();
    });

    tch::set_num_threads(1);
    // As `vita score` and `vita serve` run it: the head copied to plain Rust once.
    let plain = PlainHead::new(&head).unwrap();
    let (image, text) = trajectory();
    let inner = InnerConfig::default();
    let score_s = best(10, || {
        let _ = plain.score(&image, &text, Mode::Vita, &inner).unwrap();
    });
    let per_frame_us = score_s / 120.0 * 1e6;
    let floor_us = fma_lanes_per_s().map(|rate| FRAME_MULTIPLY_ADDS / rate * 1e6);
    let windows_per_s = windows as f64 / train_step_s;
    let autograd_windows_per_s = windows as f64 / autograd_step_s;
    if json {
        println!(
            "{{\"train_windows_per_s\": {windows_per_s}, \"train_autograd_windows_per_s\": {autograd_windows_per_s}, \"score_us_per_frame\": {per_frame_us}, \"score_fma_floor_us_per_frame\": {}}}",
            floor_us.map_or("null".to_string(), |f| f.to_string())
        );
    } else {
        println!("vita-ttt, D = 512, d' = 64, h = 64");
        println!("meta-training, fused (2 threads): {windows_per_s:.1} windows/s ({:.1} ms per step of {windows} windows)", train_step_s * 1e3);
        println!("meta-training, autograd (2 threads): {autograd_windows_per_s:.1} windows/s ({:.1} ms per step)", autograd_step_s * 1e3);
        println!(
            "vita-mode scoring (1 thread): {per_frame_us:.1} us per frame (120-frame trajectory)"
        );
        if let Some(floor) = floor_us {
            println!("  this core's FMA ceiling allows >= {floor:.2} us per frame ({:.0} % of it reached)", 100.0 * floor / per_frame_us);
        }
    }
}
