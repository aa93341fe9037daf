//! The outer loop's parts against their references: the learning-rate schedule against
//! transformers' `get_cosine_schedule_with_warmup`, AdamW against `torch.optim.AdamW`
//! (golden files from `scripts/make_ttt_fixtures.py`), and the batches the loop builds:
//! windows keep the progress labels of their place in the whole trajectory, padding never
//! enters, and frame batches cover every frame once per pass.

use std::cell::RefCell;
use std::collections::BTreeMap;

use serde_json::Value;
use tch::{nn, Device, Kind, Tensor};
use vita_sampling::{SamplerConfig, SamplerKind};
use vita_ttt::{
    scheduled_lr, train, train_with, warmup_steps, AdamW, Batching, MetaLoss, Objective, Sequence,
    TrainConfig, WindowBatch,
};

fn fixture(name: &str) -> Value {
    // cargo sets CARGO_MANIFEST_DIR for the test process: a test binary reused from a checkout
    // at another path (cargo's hashes of workspace members ignore where it is) would
    // otherwise read that checkout's fixtures.
    let dir = std::env::var("CARGO_MANIFEST_DIR")
        .unwrap_or_else(|_| env!("CARGO_MANIFEST_DIR").to_string());
    let path = format!("{dir}/tests/fixtures/{name}");
    serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap()
}

fn floats(v: &Value) -> Vec<f64> {
    v.as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_f64().unwrap())
        .collect()
}

#[test]
fn the_schedule_is_transformers_cosine_with_warmup_step_by_step() {
    let doc = fixture("schedule.json");
    for case in doc["cases"].as_array().unwrap() {
        let total = case["total"].as_u64().unwrap() as usize;
        let ratio = case["warmup_ratio"].as_f64().unwrap();
        assert_eq!(
            warmup_steps(total, ratio) as u64,
            case["warmup_steps"].as_u64().unwrap(),
            "warm-up of {total} x {ratio}"
        );
        let want = floats(&case["lr_factors"]);
        assert_eq!(want.len(), total);
        for (k, w) in want.iter().enumerate() {
            let got = scheduled_lr(1.0, k, total, ratio);
            assert!(
                (got - w).abs() <= 1e-15,
                "step {k} of {total} (ratio {ratio}): {got} vs transformers' {w}"
            );
            // The base rate scales it.
            assert!((scheduled_lr(3e-4, k, total, ratio) - 3e-4 * w).abs() < 1e-18);
        }
        // The last step is not wasted at 0 (unless the run is all warm-up).
        if total > warmup_steps(total, ratio) {
            assert!(scheduled_lr(1.0, total - 1, total, ratio) > 0.0);
        }
    }
}

#[test]
fn adamw_follows_torch_optim_adamw_for_ten_steps() {
    let doc = fixture("adamw.json");
    // f64 throughout: new variables take the store's kind.
    let mut vs = nn::VarStore::new(Device::Cpu);
    vs.set_kind(Kind::Double);
    let tensor = |v: &Value, shape: &[i64]| {
        Tensor::from_slice(&floats(v))
            .view(shape)
            .to_kind(Kind::Double)
    };
    let root = vs.root();
    let _ = root.var_copy("w", &tensor(&doc["w0"], &[3, 4]));
    let _ = root.var_copy("b", &tensor(&doc["b0"], &[4]));
    let vars = vs.variables();
    let (w, b) = (&vars["w"], &vars["b"]);
    assert_eq!(w.kind(), Kind::Double);
    // The fixture's starting point survives the conversion exactly.
    assert_eq!(
        floats(&doc["w0"]),
        Vec::<f64>::try_from(w.flatten(0, -1)).unwrap()
    );
    let (a, c) = (tensor(&doc["a"], &[3, 4]), tensor(&doc["c"], &[4]));
    let mut opt = AdamW::new(doc["weight_decay"].as_f64().unwrap());
    assert_eq!(opt.betas, (0.9, 0.999));
    assert_eq!(opt.eps, 1e-8);
    for (k, (lr, want)) in floats(&doc["lrs"])
        .into_iter()
        .zip(doc["steps"].as_array().unwrap())
        .enumerate()
    {
        let loss = (w.pow_tensor_scalar(3) * &a).sum(Kind::Double)
            + (b * b * &c).sum(Kind::Double)
            + (w.sum_dim_intlist([0].as_slice(), false, Kind::Double) * b).sum(Kind::Double);
        opt.step(&vs, &loss, lr).unwrap();
        for (name, t) in [("w", w), ("b", b)] {
            let got = Vec::<f64>::try_from(t.flatten(0, -1)).unwrap();
            for (i, (g, e)) in got.iter().zip(floats(&want[name])).enumerate() {
                assert!(
                    (g - e).abs() <= 1e-12 * e.abs().max(1.0),
                    "step {} {name}[{i}]: {g} vs torch's {e}",
                    k + 1
                );
            }
        }
    }
    assert_eq!(opt.steps(), 10);
}

/// One recorded batch: `z`, `mask`, `labels` flattened, and `z`'s shape.
type Recorded = (Vec<f32>, Vec<f32>, Vec<f32>, Vec<i64>);

/// An objective that records every batch it is given; its loss moves one dummy weight.
struct Recorder {
    vs: nn::VarStore,
    weight: Tensor,
    d: usize,
    batches: RefCell<Vec<Recorded>>,
}

impl Recorder {
    fn new(d: usize) -> Recorder {
        let vs = nn::VarStore::new(Device::Cpu);
        let weight = vs.root().zeros("w", &[1]);
        Recorder {
            vs,
            weight,
            d,
            batches: RefCell::new(Vec::new()),
        }
    }
}

impl Objective for Recorder {
    fn var_store(&self) -> &nn::VarStore {
        &self.vs
    }
    fn device_kind(&self) -> (Device, Kind) {
        (Device::Cpu, Kind::Float)
    }
    fn embed_dim(&self) -> usize {
        self.d
    }
    fn window_loss(&self, batch: &WindowBatch, _: &TrainConfig) -> vita_ttt::Result<MetaLoss> {
        let v = |t: &Tensor| Vec::<f32>::try_from(t.flatten(0, -1)).unwrap();
        self.batches.borrow_mut().push((
            v(&batch.z),
            v(&batch.mask),
            v(&batch.labels),
            batch.z.size(),
        ));
        let loss = (&self.weight * &self.weight).sum(Kind::Float);
        Ok(MetaLoss {
            loss: loss.shallow_clone(),
            pred: loss.shallow_clone(),
            self_loss: loss.shallow_clone(),
            values: loss,
        })
    }
}

/// A trajectory whose frame t has image embedding `[seed, t, 0, …]`, so a row of the
/// batch names its trajectory and frame.
fn tagged(seed: usize, frames: usize, d: usize) -> Sequence {
    let mut image = vec![0f32; frames * d];
    for t in 0..frames {
        image[t * d] = seed as f32;
        image[t * d + 1] = t as f32;
    }
    Sequence::from_embeddings(&image, &vec![0.5f32; d])
}

#[test]
fn windows_keep_the_labels_of_their_place_in_the_trajectory_and_padding_stays_out() {
    let d = 4;
    // 5 frames (shorter than w_tr = 8: one padded window) and 20 frames (every window).
    let data = vec![tagged(1, 5, d), tagged(2, 20, d)];
    let config = TrainConfig {
        epochs: 1,
        batch_trajectories: 2,
        sampler: SamplerConfig {
            kind: SamplerKind::Full,
            ..SamplerConfig::default()
        },
        ..TrainConfig::default()
    };
    let model = Recorder::new(d);
    let mut opt = AdamW::new(0.0);
    train(
        &model,
        &mut opt,
        &data,
        &config,
        0,
        |_| {},
        |_, _, _| Ok(()),
    )
    .unwrap();
    let batches = model.batches.borrow();
    assert_eq!(batches.len(), 1);
    let (z, mask, labels, shape) = &batches[0];
    // 1 window of the short trajectory + 13 of the long one, 8 frames each, 2D wide.
    assert_eq!(shape, &vec![14, 8, 2 * d as i64]);
    let mut starts: BTreeMap<usize, Vec<usize>> = BTreeMap::new();
    for n in 0..14 {
        let mut first = None;
        for j in 0..8 {
            let row = &z[(n * 8 + j) * 2 * d..(n * 8 + j + 1) * 2 * d];
            let (m, y) = (mask[n * 8 + j], labels[n * 8 + j]);
            if row[0] == 0.0 {
                // Padding: zeros, masked out, no label.
                assert!(row.iter().all(|x| *x == 0.0) && m == 0.0 && y == 0.0);
                continue;
            }
            let (traj, t) = (row[0] as usize, row[1] as usize);
            let frames = if traj == 1 { 5 } else { 20 };
            assert_eq!(m, 1.0);
            // y_t = t / T of the whole trajectory (1-based t), never of the window.
            assert_eq!(y, (t + 1) as f32 / frames as f32, "window {n} frame {j}");
            let start = *first.get_or_insert(t - j);
            assert_eq!(t, start + j, "consecutive frames");
            // The text half is the task embedding.
            assert!(row[d..].iter().all(|x| *x == 0.5));
        }
        let f = first.unwrap();
        starts.entry(z[n * 8 * 2 * d] as usize).or_default().push(f);
    }
    assert_eq!(starts[&1], vec![0]);
    let mut long = starts[&2].clone();
    long.sort();
    assert_eq!(long, (0..13).collect::<Vec<_>>());
    // The short trajectory's window has 5 valid frames.
    let short = (0..14)
        .find(|&n| z[n * 8 * 2 * d] == 1.0)
        .map(|n| mask[n * 8..n * 8 + 8].iter().sum::<f32>())
        .unwrap();
    assert_eq!(short, 5.0);
}

#[test]
fn frame_batches_cover_every_frame_once_per_pass_with_whole_trajectory_labels() {
    let d = 4;
    let data = vec![tagged(1, 5, d), tagged(2, 7, d), tagged(3, 3, d)];
    let config = TrainConfig {
        epochs: 2,
        batch_trajectories: 2,
        frame_batch: 5,
        ..TrainConfig::default()
    };
    let model = Recorder::new(d);
    let mut opt = AdamW::new(0.0);
    let batching = Batching::Frames { step_factor: 3 };
    assert_eq!(batching.steps_per_epoch(3, &config), 6);
    let mut reports = Vec::new();
    train_with(
        &model,
        &mut opt,
        &data,
        &config,
        batching,
        0,
        |r| reports.push((r.step, r.total_steps)),
        |_, _, _| Ok(()),
    )
    .unwrap();
    assert_eq!(reports.len(), 12);
    assert_eq!(reports.last(), Some(&(12, 12)));
    let batches = model.batches.borrow();
    let mut stream = Vec::new();
    for (z, mask, labels, shape) in batches.iter() {
        assert_eq!(shape, &vec![5, 1, 2 * d as i64]);
        assert!(mask.iter().all(|m| *m == 1.0));
        for i in 0..5 {
            let (traj, t) = (z[i * 2 * d] as usize, z[i * 2 * d + 1] as usize);
            let frames = [0, 5, 7, 3][traj];
            assert_eq!(labels[i], (t + 1) as f32 / frames as f32);
            stream.push((traj, t));
        }
    }
    // 12 steps x 5 = 60 frames = 4 passes over the 15 frames: each a permutation.
    let all: Vec<(usize, usize)> = [(1, 5), (2, 7), (3, 3)]
        .iter()
        .flat_map(|&(s, n)| (0..n).map(move |t| (s, t)))
        .collect();
    let passes: Vec<Vec<(usize, usize)>> = stream.chunks(15).map(|c| c.to_vec()).collect();
    for pass in &passes {
        let mut sorted = pass.clone();
        sorted.sort();
        assert_eq!(sorted, all);
    }
    assert_ne!(passes[0], passes[1], "each pass is a new shuffle");
    assert_ne!(passes[0], all, "shuffled, not in order");
}

#[test]
fn frame_batches_after_a_resume_are_those_of_an_uninterrupted_run() {
    let d = 4;
    let data = vec![tagged(1, 5, d), tagged(2, 7, d), tagged(3, 3, d)];
    let config = TrainConfig {
        epochs: 3,
        batch_trajectories: 2,
        frame_batch: 4,
        ..TrainConfig::default()
    };
    let batching = Batching::Frames { step_factor: 2 };
    let run = |start: usize| {
        let model = Recorder::new(d);
        let mut opt = AdamW::new(0.0);
        let mut lrs = Vec::new();
        train_with(
            &model,
            &mut opt,
            &data,
            &config,
            batching,
            start,
            |r| lrs.push(r.lr),
            |_, _, _| Ok(()),
        )
        .unwrap();
        (model.batches.into_inner(), lrs)
    };
    let (whole, whole_lrs) = run(0);
    let (resumed, resumed_lrs) = run(1);
    // 4 steps per epoch: the resumed run is the last 8 steps of the whole one.
    assert_eq!(whole.len(), 12);
    assert_eq!(resumed, whole[4..].to_vec());
    assert_eq!(resumed_lrs, whole_lrs[4..].to_vec());
}
