//! VITA head throughput at the paper's sizes (D = 512, d' = 64, h = 64):
//! (1) meta-training: one optimizer step on 32 trajectories × 8 windows × 8 frames (forward
//!     through every inner step with the graph kept, backward, AdamW), 2 threads;
//! (2) scoring: `vita` mode on one 120-frame trajectory at a time, 1 thread.
//! Prints a table, or one JSON object with `--json` (read by scripts/bench_ttt.py, which
//! runs the PyTorch reference beside it).
//!
//!     cargo bench -p vita-ttt --bench ttt [-- --json]

use std::time::Instant;

use tch::{Device, Kind, Tensor};
use vita_ttt::{AdamW, HeadConfig, InnerConfig, Mode, ValueHead};

fn best<F: FnMut()>(reps: usize, mut f: F) -> f64 {
    (0..reps)
        .map(|_| {
            let start = Instant::now();
            f();
            start.elapsed().as_secs_f64()
        })
        .fold(f64::INFINITY, f64::min)
}

fn main() {
    let json = std::env::args().any(|a| a == "--json");
    let head = ValueHead::new(HeadConfig::default(), Device::Cpu, Kind::Float, 0).unwrap();
    tch::manual_seed(0);

    tch::set_num_threads(2);
    let windows = 32 * 8;
    let z = Tensor::randn([windows, 8, 1024], (Kind::Float, Device::Cpu)) * 0.03;
    let mask = Tensor::ones([windows, 8], (Kind::Float, Device::Cpu));
    let labels = Tensor::rand([windows, 8], (Kind::Float, Device::Cpu));
    let mut opt = AdamW::new(1e-4);
    let train_step_s = best(5, || {
        let out = head.meta_loss(&z, &mask, &labels, 0.1, 1, 0.5).unwrap();
        opt.step(head.var_store(), &out.loss, 1e-4).unwrap();
    });

    tch::set_num_threads(1);
    let traj = Tensor::randn([1, 120, 1024], (Kind::Float, Device::Cpu)) * 0.03;
    let ones = Tensor::ones([1, 120], (Kind::Float, Device::Cpu));
    let inner = InnerConfig::default();
    let score_s = best(10, || {
        let _ = head.score(&traj, &ones, Mode::Vita, &inner).unwrap();
    });
    let per_frame_us = score_s / 120.0 * 1e6;
    let windows_per_s = windows as f64 / train_step_s;
    if json {
        println!(
            "{{\"train_windows_per_s\": {windows_per_s}, \"score_us_per_frame\": {per_frame_us}}}"
        );
    } else {
        println!("vita-ttt, D = 512, d' = 64, h = 64");
        println!("meta-training (2 threads): {windows_per_s:.1} windows/s ({:.1} ms per step of {windows} windows)", train_step_s * 1e3);
        println!(
            "vita-mode scoring (1 thread): {per_frame_us:.1} us per frame (120-frame trajectory)"
        );
    }
}
