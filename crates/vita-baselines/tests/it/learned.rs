//! CLIP-FT and CLIP-GRU: the forward pass against independent computations (plain-Rust
//! arithmetic for CLIP-FT, libtorch's own `gru` kernel for CLIP-GRU), causality, training on
//! features where progress is learnable, reproducibility, and checkpoints.

use tch::{Device, Kind, Tensor};
use vita_baselines::learned::{
    load_learned, read_learned_meta, save_learned, LearnedConfig, LearnedMeta, LearnedMethod,
    LearnedModel,
};
use vita_metrics::voc_spearman;
use vita_sampling::SamplerConfig;
use vita_ttt::{train_with, AdamW, BatchTexts, Sequence, TrainConfig};

const D: usize = 8;

fn small() -> LearnedConfig {
    LearnedConfig {
        embed_dim: D,
        adapt_dim: 4,
        head_hidden: 8,
        gru_hidden: 6,
    }
}

fn model(method: LearnedMethod, seed: u64) -> LearnedModel {
    LearnedModel::new(method, small(), Device::Cpu, Kind::Double, seed).unwrap()
}

fn param(m: &LearnedModel, name: &str) -> Tensor {
    m.var_store().variables()[name].shallow_clone()
}

fn to_vec(t: &Tensor) -> Vec<f64> {
    Vec::<f64>::try_from(t.flatten(0, -1).to_kind(Kind::Double)).unwrap()
}

fn gelu(x: f64) -> f64 {
    0.5 * x * (1.0 + libm_erf(x / std::f64::consts::SQRT_2))
}

/// erf by its Taylor series (|x| small here) — independent of libtorch's.
fn libm_erf(x: f64) -> f64 {
    if x.abs() > 4.0 {
        return x.signum();
    }
    let mut sum = 0.0;
    let mut term = x;
    for n in 0..200 {
        sum += term / (2 * n + 1) as f64;
        term *= -x * x / (n + 1) as f64;
    }
    2.0 / std::f64::consts::PI.sqrt() * sum
}

fn input(seed: i64, b: i64, t: i64) -> Tensor {
    tch::manual_seed(seed);
    Tensor::randn([b, t, 2 * D as i64], (Kind::Double, Device::Cpu))
}

#[test]
fn clip_ft_is_the_spec_mlp() {
    let m = model(LearnedMethod::ClipFt, 3);
    let z = input(1, 2, 5);
    let got = to_vec(&m.forward(&z));
    let lin = |x: &[f64], name: &str| -> Vec<f64> {
        let w = param(&m, &format!("{name}.weight"));
        let (out, inp) = (w.size()[0] as usize, w.size()[1] as usize);
        let (w, b) = (to_vec(&w), to_vec(&param(&m, &format!("{name}.bias"))));
        (0..out)
            .map(|o| b[o] + (0..inp).map(|i| w[o * inp + i] * x[i]).sum::<f64>())
            .collect()
    };
    let zs = to_vec(&z);
    for (f, row) in zs.chunks(2 * D).enumerate() {
        let a: Vec<f64> = lin(row, "l1").into_iter().map(gelu).collect();
        assert_eq!(a.len(), 8 * 4, "first layer is 8·d wide");
        let b: Vec<f64> = lin(&a, "l2").into_iter().map(gelu).collect();
        let v = 1.0 / (1.0 + (-lin(&b, "l3")[0]).exp());
        assert!((got[f] - v).abs() < 1e-12, "frame {f}: {} vs {v}", got[f]);
    }
}

#[test]
fn clip_gru_matches_libtorchs_gru_kernel() {
    let m = model(LearnedMethod::ClipGru, 4);
    let z = input(2, 3, 7);
    let got = m.forward(&z);
    let x = z.matmul(&param(&m, "proj.weight").tr()) + param(&m, "proj.bias");
    let h0 = Tensor::zeros([1, 3, 6], (Kind::Double, Device::Cpu));
    let params = [
        param(&m, "gru.weight_ih"),
        param(&m, "gru.weight_hh"),
        param(&m, "gru.bias_ih"),
        param(&m, "gru.bias_hh"),
    ];
    let (hs, _) = x.gru(&h0, &params, true, 1, 0.0, false, false, true);
    let u = (hs.matmul(&param(&m, "head.w1").tr()) + param(&m, "head.b1")).gelu("none");
    let want = (u.matmul(&param(&m, "head.w2").tr()) + param(&m, "head.b2"))
        .squeeze_dim(-1)
        .sigmoid();
    let diff = (&got - &want).abs().max().double_value(&[]);
    assert!(diff < 1e-12, "max difference {diff}");
}

#[test]
fn clip_gru_is_causal_and_clip_ft_is_per_frame() {
    for method in [LearnedMethod::ClipGru, LearnedMethod::ClipFt] {
        let m = model(method, 5);
        let z = input(3, 1, 9);
        let base = to_vec(&m.forward(&z));
        let changed = z.copy();
        let _ = changed.narrow(1, 6, 3).fill_(0.7);
        let after = to_vec(&m.forward(&changed));
        assert_eq!(base[..6], after[..6], "{method:?}: the past changed");
        assert!(base.iter().all(|v| *v > 0.0 && *v < 1.0));
        // Scoring zeroes padded frames and leaves the valid ones as they are.
        let mask = Tensor::from_slice(&[1.0f64, 1., 1., 1., 1., 1., 0., 0., 0.]).view([1, 9]);
        let scored = to_vec(&m.score(&z, &mask).unwrap());
        assert_eq!(scored[..6], base[..6]);
        assert_eq!(scored[6..], [0.0; 3]);
    }
    // CLIP-FT's value of a frame does not depend on the other frames at all.
    let m = model(LearnedMethod::ClipFt, 5);
    let z = input(4, 1, 4);
    let one = to_vec(&m.forward(&z.narrow(1, 2, 1)));
    assert!((to_vec(&m.forward(&z))[2] - one[0]).abs() < 1e-15);
}

#[test]
fn bad_shapes_are_errors() {
    let m = model(LearnedMethod::ClipGru, 1);
    let z = Tensor::zeros([1, 4, 5], (Kind::Double, Device::Cpu));
    let mask = Tensor::ones([1, 4], (Kind::Double, Device::Cpu));
    assert!(m.score(&z, &mask).unwrap_err().to_string().contains("z"));
    let z = Tensor::zeros([1, 4, 2 * D as i64], (Kind::Double, Device::Cpu));
    let mask = Tensor::ones([1, 3], (Kind::Double, Device::Cpu));
    assert!(m.score(&z, &mask).unwrap_err().to_string().contains("mask"));
    let zero = LearnedConfig {
        gru_hidden: 0,
        ..small()
    };
    let err = LearnedModel::new(LearnedMethod::ClipGru, zero, Device::Cpu, Kind::Float, 0);
    assert!(err.unwrap_err().to_string().contains("gru_hidden"));
    // The parameter count is what the model allocates; a huge one is refused before that.
    for method in [LearnedMethod::ClipFt, LearnedMethod::ClipGru] {
        let m = model(method, 1);
        let numel: i64 = m
            .var_store()
            .variables()
            .values()
            .map(|t| t.numel() as i64)
            .sum();
        assert_eq!(small().parameters(method), numel as u128, "{method:?}");
        let huge = LearnedConfig {
            head_hidden: 1 << 16,
            gru_hidden: 1 << 16,
            adapt_dim: 1 << 16,
            ..small()
        };
        let err = LearnedModel::new(method, huge, Device::Cpu, Kind::Float, 0).unwrap_err();
        assert!(err.to_string().contains("parameters"), "{err}");
    }
}

/// The shared progress features at this file's width.
fn trajectory(seed: u64, frames: usize) -> Sequence {
    let (image, text) = vita_tests::progress_embeddings(seed, frames, D);
    Sequence::from_embeddings(&image, &text)
}

fn config(seed: u64, epochs: usize) -> TrainConfig {
    TrainConfig {
        seed,
        epochs,
        batch_trajectories: 8,
        lr: 3e-3,
        sampler: SamplerConfig {
            windows_per_trajectory: 4,
            ..Default::default()
        },
        frame_batch: 128,
        ..Default::default()
    }
}

fn mean_voc(m: &LearnedModel, val: &[Sequence]) -> f64 {
    let total: f64 = val
        .iter()
        .map(|s| {
            let z = Tensor::from_slice(&s.joint).view([1, s.frames as i64, 2 * D as i64]);
            let mask = Tensor::ones([1, s.frames as i64], (Kind::Float, Device::Cpu));
            voc_spearman("val", &to_vec(&m.score(&z, &mask).unwrap())).unwrap()
        })
        .sum();
    total / val.len() as f64
}

fn fit(method: LearnedMethod, seed: u64, epochs: usize) -> (LearnedModel, AdamW, Vec<f64>) {
    let data: Vec<Sequence> = (0..48)
        .map(|i| trajectory(i, 12 + (i as usize % 9)))
        .collect();
    let m = LearnedModel::new(method, small(), Device::Cpu, Kind::Float, 7).unwrap();
    let mut opt = AdamW::new(1e-4);
    let mut losses = Vec::new();
    train_with(
        &m,
        &mut opt,
        &data,
        &config(seed, epochs),
        method.batching(),
        0,
        |r| {
            assert_eq!(r.self_loss, 0.0);
            losses.push(r.loss)
        },
        |_, _, _| Ok(()),
    )
    .unwrap();
    (m, opt, losses)
}

#[test]
fn both_learn_progress_clip_ft_from_frames_clip_gru_from_the_windows() {
    let val: Vec<Sequence> = (1000..1016).map(|i| trajectory(i, 15)).collect();
    for method in [LearnedMethod::ClipFt, LearnedMethod::ClipGru] {
        let before = mean_voc(
            &LearnedModel::new(method, small(), Device::Cpu, Kind::Float, 7).unwrap(),
            &val,
        );
        // CLIP-FT gets its budget (docs/METHOD.md): 10x the steps, in frame batches.
        let (m, _, losses) = fit(method, 1, 30);
        assert_eq!(
            losses.len(),
            30 * 6 * method.step_factor(),
            "48 trajectories / 8 per batch"
        );
        let after = mean_voc(&m, &val);
        assert!(losses.iter().all(|l| l.is_finite()));
        let mean = |l: &[f64]| l.iter().sum::<f64>() / l.len() as f64;
        let (first, last) = (mean(&losses[..6]), mean(&losses[losses.len() - 6..]));
        assert!(last < first * 0.7, "{method:?}: loss {first} -> {last}");
        assert!(
            after > 0.8,
            "{method:?}: VOC before {before:.3}, after {after:.3}"
        );
    }
}

#[test]
fn a_seed_reproduces_the_run_and_checkpoints_round_trip() {
    let (a, opt, la) = fit(LearnedMethod::ClipGru, 3, 2);
    let (b, _, lb) = fit(LearnedMethod::ClipGru, 3, 2);
    assert_eq!(la, lb);
    for (name, t) in a.var_store().variables() {
        assert!(t.equal(&b.var_store().variables()[&name]), "{name}");
    }
    let dir = tempfile::tempdir().unwrap();
    let meta = LearnedMeta {
        vita_version: "test".into(),
        method: LearnedMethod::ClipGru,
        model: small(),
        train: config(3, 2),
        batching: LearnedMethod::ClipGru.batching(),
        init_seed: 7,
        epochs_done: 2,
        data: Vec::new(),
    };
    save_learned(dir.path(), &a, &opt, &meta).unwrap();
    let text = std::fs::read_to_string(dir.path().join("config.json")).unwrap();
    assert!(text.contains("\"method\": \"clip-gru\""), "{text}");
    let (back, found) = load_learned(dir.path(), Device::Cpu, Kind::Float).unwrap();
    assert_eq!(found, meta);
    let z = Tensor::from_slice(&trajectory(99, 10).joint).view([1, 10, 2 * D as i64]);
    assert!(a.forward(&z).equal(&back.forward(&z)));
    // The VITA loader refuses it by name, and this loader refuses a VITA checkpoint.
    let err = vita_ttt::read_checkpoint_meta(dir.path()).unwrap_err();
    assert!(err.to_string().contains("'clip-gru'"), "{err}");
    std::fs::write(dir.path().join("config.json"), r#"{"method": "vita"}"#).unwrap();
    let err = read_learned_meta(dir.path()).unwrap_err();
    assert!(err.to_string().contains("not a learned baseline"), "{err}");
}

/// A first layer applied to each distinct text once (`forward_with`, what training runs)
/// gives the values of the whole joint rows (`forward`, what scoring runs) to rounding.
#[test]
fn text_applied_once_per_row_gives_the_same_values() {
    // Five windows of four frames over three texts.
    let of_window = Tensor::from_slice(&[2i64, 0, 0, 1, 2]);
    tch::manual_seed(11);
    let rows = Tensor::randn([3, D as i64], (Kind::Double, Device::Cpu));
    let image = Tensor::randn([5, 4, D as i64], (Kind::Double, Device::Cpu));
    let text = rows
        .index_select(0, &of_window)
        .unsqueeze(1)
        .expand([5, 4, D as i64], false);
    let z = Tensor::cat(&[image, text], 2);
    let texts = BatchTexts { rows, of_window };
    for method in [LearnedMethod::ClipFt, LearnedMethod::ClipGru] {
        let m = model(method, 4);
        let whole = to_vec(&m.forward(&z));
        let shared = to_vec(&m.forward_with(&z, Some(&texts)));
        assert_eq!(whole.len(), 20);
        for (a, b) in whole.iter().zip(&shared) {
            assert!((a - b).abs() < 1e-12, "{method}: {a} vs {b}");
        }
    }
}
