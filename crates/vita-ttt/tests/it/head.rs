//! The value head's behaviour: modes, padding, batching, and the meta-gradient checked by
//! finite differences.

use tch::{Device, Kind, Tensor};
use vita_ttt::{HeadConfig, InnerConfig, Mode, SelfLossReduction, ValueHead};

const MODES: [Mode; 5] = [
    Mode::Vita,
    Mode::Reset,
    Mode::Window,
    Mode::Trajectory,
    Mode::Frozen,
];

fn small_head(kind: Kind) -> ValueHead {
    let config = HeadConfig {
        embed_dim: 6,
        adapt_dim: 5,
        adapt_hidden: 4,
        head_hidden: 3,
        self_loss: SelfLossReduction::Sum,
    };
    ValueHead::new(config, Device::Cpu, kind, 7).unwrap()
}

/// Joint inputs `[b, t, 12]` of unit variance from a seeded stream of their own (libtorch's
/// global generator is shared with the tests beside this one, so drawing from it gave each
/// test different inputs depending on which ran first).
fn joint(b: i64, t: i64, kind: Kind, seed: u64) -> Tensor {
    (vita_ttt::LinearInit::new(seed).draw(&[b, t, 12], 1) * 3f64.sqrt()).to_kind(kind)
}

fn max_diff(a: &Tensor, b: &Tensor) -> f64 {
    (a - b).abs().max().double_value(&[])
}

fn inner() -> InnerConfig {
    InnerConfig {
        lr: 0.3,
        steps: 2,
        window: 3,
    }
}

#[test]
fn padding_frames_change_nothing() {
    let head = small_head(Kind::Float);
    let z = joint(1, 7, Kind::Float, 1);
    let padded = Tensor::cat(&[z.shallow_clone(), joint(1, 5, Kind::Float, 2) * 100.0], 1);
    let mask = Tensor::ones([1, 7], (Kind::Float, Device::Cpu));
    let padded_mask = Tensor::cat(
        &[
            mask.shallow_clone(),
            Tensor::zeros([1, 5], (Kind::Float, Device::Cpu)),
        ],
        1,
    );
    for mode in MODES {
        let alone = head.score(&z, &mask, mode, &inner()).unwrap();
        let with_pad = head.score(&padded, &padded_mask, mode, &inner()).unwrap();
        assert!(
            max_diff(&alone, &with_pad.narrow(1, 0, 7)) < 1e-6,
            "{mode:?}"
        );
        assert_eq!(
            with_pad
                .narrow(1, 7, 5)
                .abs()
                .sum(Kind::Float)
                .double_value(&[]),
            0.0
        );
        let v = Vec::<f32>::try_from(alone.flatten(0, -1)).unwrap();
        assert!(v.iter().all(|&x| x > 0.0 && x < 1.0), "{mode:?}: {v:?}");
    }
}

#[test]
fn a_trajectory_alone_equals_it_inside_a_padded_batch() {
    let head = small_head(Kind::Float);
    let lens = [9i64, 4, 6];
    // Inputs from a seeded stream of their own (libtorch's global generator is shared with
    // the tests beside this one): unit variance like `joint`'s, the same in every run.
    let mut draws = vita_ttt::LinearInit::new(0);
    let trajs: Vec<Tensor> = lens
        .iter()
        .map(|&t| draws.draw(&[1, t, 12], 1) * 3f64.sqrt())
        .collect();
    let t_max = 9;
    let batch = Tensor::cat(
        &trajs
            .iter()
            .map(|z| {
                let pad = Tensor::zeros([1, t_max - z.size()[1], 12], (Kind::Float, Device::Cpu));
                Tensor::cat(&[z.shallow_clone(), pad], 1)
            })
            .collect::<Vec<_>>(),
        0,
    );
    let mask = Tensor::cat(
        &lens
            .iter()
            .map(|&t| {
                Tensor::arange(t_max, (Kind::Int64, Device::Cpu))
                    .lt(t)
                    .to_kind(Kind::Float)
                    .unsqueeze(0)
            })
            .collect::<Vec<_>>(),
        0,
    );
    for mode in MODES {
        let batched = head.score(&batch, &mask, mode, &inner()).unwrap();
        for (i, (z, &t)) in trajs.iter().zip(&lens).enumerate() {
            let alone = head
                .score(
                    z,
                    &Tensor::ones([1, t], (Kind::Float, Device::Cpu)),
                    mode,
                    &inner(),
                )
                .unwrap();
            let row = batched.narrow(0, i as i64, 1).narrow(1, 0, t);
            assert!(max_diff(&alone, &row) < 1e-5, "{mode:?} trajectory {i}");
        }
    }
}

#[test]
fn reset_equals_vita_on_one_frame_and_eta_zero_is_frozen() {
    let head = small_head(Kind::Double);
    let one = joint(2, 1, Kind::Double, 3);
    let m1 = Tensor::ones([2, 1], (Kind::Double, Device::Cpu));
    let vita = head.score(&one, &m1, Mode::Vita, &inner()).unwrap();
    let reset = head.score(&one, &m1, Mode::Reset, &inner()).unwrap();
    assert!(max_diff(&vita, &reset) < 1e-12);

    let z = joint(2, 10, Kind::Double, 4);
    let mask = Tensor::ones([2, 10], (Kind::Double, Device::Cpu));
    let still = InnerConfig { lr: 0.0, ..inner() };
    let frozen = head.score(&z, &mask, Mode::Frozen, &inner()).unwrap();
    for mode in MODES {
        assert!(
            max_diff(&head.score(&z, &mask, mode, &still).unwrap(), &frozen) < 1e-12,
            "{mode:?}"
        );
    }
    // With η > 0 the sequential mode really adapts.
    assert!(
        max_diff(
            &head.score(&z, &mask, Mode::Vita, &inner()).unwrap(),
            &frozen
        ) > 1e-6
    );
}

#[test]
fn shapes_are_checked() {
    let head = small_head(Kind::Float);
    let err = head.score(
        &Tensor::zeros([1, 3, 10], (Kind::Float, Device::Cpu)),
        &Tensor::ones([1, 3], (Kind::Float, Device::Cpu)),
        Mode::Vita,
        &inner(),
    );
    assert!(err.unwrap_err().to_string().contains("[B, T, 12]"));
}

#[test]
fn configs_count_their_parameters_and_refuse_huge_ones() {
    let head = small_head(Kind::Float);
    let numel: i64 = head
        .var_store()
        .variables()
        .values()
        .map(|t| t.numel() as i64)
        .sum();
    assert_eq!(head.config().parameters(), numel as u128);
    assert_eq!(
        HeadConfig::default().parameters(),
        3 * 64 * 1024 + 8320 + 4225
    );
    // Each width under its own cap, together far above the parameter cap: refused up front.
    let huge = HeadConfig {
        embed_dim: 1 << 16,
        adapt_dim: 1 << 16,
        ..HeadConfig::default()
    };
    let err = ValueHead::new(huge, Device::Cpu, Kind::Float, 0).unwrap_err();
    assert!(err.to_string().contains("parameters"), "{err}");
    let steps0 = InnerConfig {
        steps: 0,
        ..InnerConfig::default()
    };
    assert!(steps0
        .validate()
        .unwrap_err()
        .to_string()
        .contains("inner_steps"));
}

/// The loss of `meta_loss` on fixed data, as a function of the parameters.
fn loss(head: &ValueHead, z: &Tensor, mask: &Tensor, labels: &Tensor) -> Tensor {
    head.meta_loss(z, mask, labels, 0.4, 2, 0.5).unwrap().loss
}

#[test]
fn meta_gradient_matches_finite_differences_through_two_inner_steps() {
    let head = small_head(Kind::Double);
    let z = joint(2, 3, Kind::Double, 5);
    let mask = Tensor::from_slice(&[1.0, 1.0, 1.0, 1.0, 1.0, 0.0]).view([2, 3]);
    let labels = Tensor::from_slice(&[1.0 / 3.0, 2.0 / 3.0, 1.0, 0.5, 1.0, 0.0]).view([2, 3]);
    let l = loss(&head, &z, &mask, &labels);
    l.backward();
    let vars = head.var_store().variables();
    let mut names: Vec<&String> = vars.keys().collect();
    names.sort();
    assert_eq!(names.len(), 11, "{names:?}");
    let eps = 1e-6;
    for name in names {
        let var = &vars[name];
        let analytic = var.grad();
        assert!(analytic.defined(), "{name} gets no gradient");
        let analytic = Vec::<f64>::try_from(analytic.flatten(0, -1)).unwrap();
        let flat = var.view([-1]);
        for (i, &a) in analytic.iter().enumerate() {
            let bump = |delta: f64| {
                tch::no_grad(|| {
                    let mut cell = flat.narrow(0, i as i64, 1);
                    let _ = cell.f_add_scalar_(delta).unwrap();
                });
            };
            bump(eps);
            let up = tch::no_grad(|| loss(&head, &z, &mask, &labels).double_value(&[]));
            bump(-2.0 * eps);
            let down = tch::no_grad(|| loss(&head, &z, &mask, &labels).double_value(&[]));
            bump(eps);
            let numeric = (up - down) / (2.0 * eps);
            assert!(
                (a - numeric).abs() <= 1e-6 * numeric.abs().max(1e-3),
                "{name}[{i}]: autograd {a}, finite difference {numeric}"
            );
        }
    }
}
