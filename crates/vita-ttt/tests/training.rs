//! Meta-training on small synthetic features where progress is learnable: the validation
//! VOC must rise well above the untrained head's, and a seed must reproduce the run exactly.

use tch::{Device, Kind, Tensor};
use vita_metrics::voc_spearman;
use vita_sampling::SamplerConfig;
use vita_ttt::{train, AdamW, HeadConfig, InnerConfig, Mode, Sequence, TrainConfig, ValueHead};

const D: usize = 8;

/// A trajectory whose frames rotate from one direction to another as the task progresses,
/// with noise, and a task text of its own: progress is in the frames, not in their index.
fn trajectory(seed: u64, frames: usize) -> Sequence {
    let mut state = seed
        .wrapping_mul(2862933555777941757)
        .wrapping_add(3037000493);
    let mut noise = move || {
        state = state
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        ((state >> 11) as f64 / (1u64 << 53) as f64 - 0.5) as f32
    };
    let text: Vec<f32> = (0..D).map(|_| noise()).collect();
    let mut image = Vec::with_capacity(frames * D);
    for t in 0..frames {
        let angle = std::f32::consts::FRAC_PI_2 * t as f32 / (frames - 1) as f32;
        let mut row: Vec<f32> = (0..D).map(|_| 0.15 * noise()).collect();
        row[0] += angle.cos();
        row[1] += angle.sin();
        let norm = row.iter().map(|v| v * v).sum::<f32>().sqrt();
        image.extend(row.iter().map(|v| v / norm));
    }
    Sequence::from_embeddings(&image, &text)
}

fn config(seed: u64) -> TrainConfig {
    TrainConfig {
        seed,
        epochs: 6,
        batch_trajectories: 8,
        lr: 3e-3,
        sampler: SamplerConfig {
            windows_per_trajectory: 4,
            ..Default::default()
        },
        ..Default::default()
    }
}

fn head() -> ValueHead {
    let c = HeadConfig {
        embed_dim: D,
        adapt_dim: 16,
        adapt_hidden: 16,
        head_hidden: 16,
        ..Default::default()
    };
    ValueHead::new(c, Device::Cpu, Kind::Float, 11).unwrap()
}

fn mean_voc(head: &ValueHead, val: &[Sequence]) -> f64 {
    let vocs: Vec<f64> = val
        .iter()
        .map(|s| {
            let z = Tensor::from_slice(&s.joint).view([1, s.frames as i64, 2 * D as i64]);
            let mask = Tensor::ones([1, s.frames as i64], (Kind::Float, Device::Cpu));
            let v = head
                .score(&z, &mask, Mode::Vita, &InnerConfig::default())
                .unwrap();
            let v = Vec::<f64>::try_from(v.flatten(0, -1).to_kind(Kind::Double)).unwrap();
            voc_spearman("val", &v).unwrap()
        })
        .collect();
    vocs.iter().sum::<f64>() / vocs.len() as f64
}

fn run(seed: u64) -> (ValueHead, Vec<f64>) {
    let train_set: Vec<Sequence> = (0..48)
        .map(|i| trajectory(i, 12 + (i as usize % 9)))
        .collect();
    let head = head();
    let mut opt = AdamW::new(1e-4);
    let mut losses = Vec::new();
    train(
        &head,
        &mut opt,
        &train_set,
        &config(seed),
        0,
        |r| losses.push(r.loss),
        |_, _, _| Ok(()),
    )
    .unwrap();
    (head, losses)
}

#[test]
fn validation_voc_rises_well_above_the_untrained_head() {
    let val: Vec<Sequence> = (1000..1016).map(|i| trajectory(i, 15)).collect();
    let before = mean_voc(&head(), &val);
    let (trained, losses) = run(5);
    let after = mean_voc(&trained, &val);
    assert!(losses.iter().all(|l| l.is_finite()));
    assert!(
        after > 0.8 && after > before + 0.3,
        "VOC before {before:.3}, after {after:.3}"
    );
}

#[test]
fn same_seed_same_data_gives_the_same_parameters() {
    let (a, la) = run(9);
    let (b, lb) = run(9);
    assert_eq!(la, lb);
    let (va, vb) = (a.var_store().variables(), b.var_store().variables());
    for (name, t) in &va {
        assert!(t.equal(&vb[name]), "{name} differs");
    }
}
