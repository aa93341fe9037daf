//! Meta-training on small synthetic features where progress is learnable: the validation
//! VOC must rise well above the untrained head's, and a seed must reproduce the run exactly.

use tch::{Device, Kind, Tensor};
use vita_metrics::voc_spearman;
use vita_sampling::SamplerConfig;
use vita_ttt::{train, AdamW, HeadConfig, InnerConfig, Mode, Sequence, TrainConfig, ValueHead};

const D: usize = 8;

/// The shared progress features at this file's width.
fn trajectory(seed: u64, frames: usize) -> Sequence {
    let (image, text) = vita_tests::progress_embeddings(seed, frames, D);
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
    // Equal because of the seed, not because training left the init as it was: every
    // parameter moved, and another seed (another order of the windows) ends elsewhere.
    let init = head().var_store().variables();
    for (name, t) in &va {
        assert!(!t.equal(&init[name]), "training left {name} at its init");
    }
    let (c, _) = run(10);
    let vc = c.var_store().variables();
    assert!(
        va.iter().any(|(name, t)| !t.equal(&vc[name])),
        "seeds 9 and 10 end with the same parameters"
    );
}

fn meta(epochs_done: usize) -> vita_ttt::CheckpointMeta {
    let h = head();
    vita_ttt::CheckpointMeta {
        vita_version: env!("CARGO_PKG_VERSION").into(),
        method: "vita".into(),
        head: *h.config(),
        train: config(9),
        inner: InnerConfig::default(),
        init_seed: 11,
        epochs_done,
        data: vec![vita_artifacts::TrainingData {
            datasets: Vec::new(),
            encoder_hash: "synthetic".into(),
            encoder_model: "none".into(),
            precision: vita_artifacts::Precision::Fp32,
            split: Some("train".into()),
            store: "generated".into(),
            trajectories: 48,
        }],
    }
}

#[test]
fn a_resumed_run_equals_an_uninterrupted_one_and_checkpoints_round_trip() {
    let train_set: Vec<Sequence> = (0..48)
        .map(|i| trajectory(i, 12 + (i as usize % 9)))
        .collect();
    let dir = tempfile::tempdir().unwrap();
    let ckpt = dir.path().join("ckpt");
    // A run that "crashes" after saving epoch 2 ...
    let h = head();
    let mut opt = AdamW::new(1e-4);
    let crashed = train(
        &h,
        &mut opt,
        &train_set,
        &config(9),
        0,
        |_| (),
        |epoch, head, opt| {
            vita_ttt::save_checkpoint(&ckpt, head, opt, &meta(epoch + 1))?;
            if epoch == 2 {
                return Err(vita_ttt::Error::InvalidConfig {
                    field: "test",
                    reason: "crash".into(),
                });
            }
            Ok(())
        },
    );
    assert!(crashed.is_err());
    // ... resumed from its checkpoint ...
    let (resumed, m) = vita_ttt::load_checkpoint(&ckpt, Device::Cpu, Kind::Float).unwrap();
    assert_eq!(m.epochs_done, 3);
    // Copies: the variables share their storage with the head that trains on.
    let at_crash: std::collections::HashMap<String, Tensor> = resumed
        .var_store()
        .variables()
        .into_iter()
        .map(|(name, t)| (name, t.copy()))
        .collect();
    let mut opt = AdamW::new(1e-4);
    vita_ttt::load_optimizer(&ckpt, &mut opt, Device::Cpu).unwrap();
    train(
        &resumed,
        &mut opt,
        &train_set,
        &config(9),
        m.epochs_done,
        |_| (),
        |_, _, _| Ok(()),
    )
    .unwrap();
    // ... ends where the uninterrupted run does.
    let (whole, _) = run(9);
    let (a, b) = (
        resumed.var_store().variables(),
        whole.var_store().variables(),
    );
    for (name, t) in &a {
        assert!(t.equal(&b[name]), "{name} differs after resuming");
        // The epochs after the resume trained: equal ends are not an untouched checkpoint.
        assert!(
            !t.equal(&at_crash[name]),
            "{name} did not change after the resume"
        );
    }

    // A checkpoint whose tensors do not fit its config.json.
    let cfg = ckpt.join("config.json");
    let text = std::fs::read_to_string(&cfg).unwrap();
    std::fs::write(&cfg, text.replace("\"adapt_dim\": 16", "\"adapt_dim\": 12")).unwrap();
    let err = vita_ttt::load_checkpoint(&ckpt, Device::Cpu, Kind::Float)
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("model.safetensors") && err.contains("needs"),
        "{err}"
    );

    // A hand-edited field of the wrong type: the error names the file, the line and column.
    std::fs::write(
        &cfg,
        text.replace("\"adapt_dim\": 16", "\"adapt_dim\": \"16\""),
    )
    .unwrap();
    let err = vita_ttt::load_checkpoint(&ckpt, Device::Cpu, Kind::Float).unwrap_err();
    let source = std::error::Error::source(&err).map(|e| e.to_string());
    let err = format!("{err}: {}", source.unwrap_or_default());
    let line = 1 + text[..text.find("\"adapt_dim\"").unwrap()]
        .matches('\n')
        .count();
    assert!(
        err.contains("config.json") && err.contains(&format!("line {line} column")),
        "{err}"
    );
}
