//! The hand-written meta-gradient ([`ValueHead::meta_gradient`]) against autograd through
//! [`ValueHead::meta_loss`] (the reference), and against finite differences.

use std::collections::BTreeMap;

use tch::{Device, Kind, Tensor};
use vita_ttt::{HeadConfig, SelfLossReduction, ValueHead};

fn head(kind: Kind, reduction: SelfLossReduction, seed: u64) -> ValueHead {
    let config = HeadConfig {
        embed_dim: 10,
        adapt_dim: 7,
        adapt_hidden: 9,
        head_hidden: 5,
        self_loss: reduction,
    };
    ValueHead::new(config, Device::Cpu, kind, seed).unwrap()
}

/// `n` draws of unit variance (uniform) from a seeded stream of their own: libtorch's global
/// generator is shared by the tests running beside this one, so seeding it and then drawing
/// gave each test inputs that depended on which ran first.
fn draws(shape: &[i64], kind: Kind, seed: i64) -> Tensor {
    (vita_ttt::LinearInit::new(seed as u64).draw(shape, 1) * 3f64.sqrt()).to_kind(kind)
}

/// Random windows with some padding (zeros) at the end of some rows, and progress labels.
/// Every frame has its own random text half, so the projections take the whole rows.
fn batch(b: i64, w: i64, kind: Kind, seed: i64) -> (Tensor, Tensor, Tensor) {
    // At this scale the inner steps of the tests (lr up to 0.4, two steps, the summed
    // self-loss) stay stable; at 0.8 some seeds' windows diverge.
    let z = draws(&[b, w, 20], kind, seed) * 0.5;
    let mut mask = vec![1.0; (b * w) as usize];
    for row in (1..b).step_by(3) {
        for t in (w - row.min(w - 1))..w {
            mask[(row * w + t) as usize] = 0.0;
        }
    }
    let mask = Tensor::from_slice(&mask).view([b, w]).to_kind(kind);
    // In [0, 1), as progress is.
    let labels = (draws(&[b, w], kind, seed + 1000) / (2.0 * 3f64.sqrt()) + 0.5) * &mask;
    (z * mask.unsqueeze(-1), mask, labels)
}

/// [`batch`] with one text per window, as the sampler's windows have it (`[img_t; txt]`,
/// padding all zeros): the projections take the text's share once per window.
fn shared_text_batch(b: i64, w: i64, kind: Kind, seed: i64) -> (Tensor, Tensor, Tensor) {
    let (z, mask, labels) = batch(b, w, kind, seed);
    let text = draws(&[b, 1, 10], kind, seed + 2000).expand([b, w, 10], false);
    let z = Tensor::cat(&[z.narrow(2, 0, 10), text * mask.unsqueeze(-1)], 2);
    (z, mask, labels)
}

/// The autograd reference: losses and every variable's gradient.
fn autograd(
    head: &ValueHead,
    (z, mask, labels): &(Tensor, Tensor, Tensor),
    lr: f64,
    steps: usize,
) -> (Vec<f64>, BTreeMap<String, Tensor>) {
    let vars = head.var_store().variables();
    for v in vars.values() {
        let mut g = v.grad();
        if g.defined() {
            let _ = g.zero_();
        }
    }
    let out = head.meta_loss(z, mask, labels, lr, steps, 0.5).unwrap();
    out.loss.backward();
    let losses = [&out.loss, &out.pred, &out.self_loss].map(|t| t.double_value(&[]));
    let grads = vars
        .iter()
        .map(|(name, v)| (name.clone(), v.grad().detach().copy()))
        .collect();
    (losses.to_vec(), grads)
}

fn fused(
    head: &ValueHead,
    (z, mask, labels): &(Tensor, Tensor, Tensor),
    lr: f64,
    steps: usize,
    threads: usize,
) -> (Vec<f64>, Tensor, BTreeMap<String, Tensor>) {
    let (out, grads) = head
        .meta_gradient(
            z,
            mask,
            labels,
            vita_ttt::InnerStep {
                lr,
                steps,
                self_weight: 0.5,
                threads,
            },
        )
        .unwrap();
    let losses = [&out.loss, &out.pred, &out.self_loss].map(|t| t.double_value(&[]));
    (losses.to_vec(), out.values, grads.into_iter().collect())
}

/// Largest |a − b| relative to max(1, |a|) over the elements.
fn rel_diff(a: &Tensor, b: &Tensor) -> f64 {
    let scale = a.abs().clamp_min(1.0);
    ((a - b).abs() / scale).max().double_value(&[])
}

#[test]
fn fused_meta_gradient_equals_autograd_in_f64() {
    for reduction in [SelfLossReduction::Sum, SelfLossReduction::Mean] {
        for (steps, lr, seed) in [(1, 0.1, 1), (2, 0.4, 2), (3, 0.25, 3)] {
            let head = head(Kind::Double, reduction, seed);
            // 19 windows: more than two chunks of windows, the last one short.
            let shared = seed % 2 == 0;
            let data = if shared {
                shared_text_batch(19, 6, Kind::Double, seed as i64)
            } else {
                batch(19, 6, Kind::Double, seed as i64)
            };
            let (want, reference) = autograd(&head, &data, lr, steps);
            let (got, values, grads) = fused(&head, &data, lr, steps, 2);
            for (w, g) in want.iter().zip(&got) {
                assert!(
                    (w - g).abs() <= 1e-9 * w.abs().max(1.0),
                    "{reduction:?} {steps}: loss {w} vs {g}"
                );
            }
            let ref_values = head
                .meta_loss(&data.0, &data.1, &data.2, lr, steps, 0.5)
                .unwrap()
                .values;
            assert!(rel_diff(&ref_values.detach(), &values) < 1e-9);
            assert_eq!(grads.len(), reference.len());
            for (name, want) in &reference {
                let got = &grads[name];
                assert_eq!(got.size(), want.size(), "{name}");
                let diff = rel_diff(want, got);
                assert!(
                    diff < 1e-6,
                    "{reduction:?}, {steps} steps, shared text {shared}: {name} differs by {diff}"
                );
                assert!(
                    want.abs().max().double_value(&[]) > 0.0,
                    "{name} has a zero gradient"
                );
            }
        }
    }
}

#[test]
fn fused_meta_gradient_in_f32_is_close_to_autograd() {
    let head = head(Kind::Float, SelfLossReduction::Sum, 4);
    let data = shared_text_batch(12, 8, Kind::Float, 4);
    let (want, reference) = autograd(&head, &data, 0.1, 1);
    let (got, _, grads) = fused(&head, &data, 0.1, 1, 2);
    assert!((want[0] - got[0]).abs() < 1e-5 * want[0].abs().max(1.0));
    for (name, want) in &reference {
        let diff = rel_diff(want, &grads[name]);
        assert!(diff < 1e-4, "{name} differs by {diff}");
    }
}

#[test]
fn fused_meta_gradient_does_not_depend_on_the_thread_count() {
    let head = head(Kind::Float, SelfLossReduction::Sum, 5);
    let data = batch(30, 5, Kind::Float, 5);
    let (l1, v1, g1) = fused(&head, &data, 0.1, 1, 1);
    for threads in [2, 3, 8] {
        let (l, v, g) = fused(&head, &data, 0.1, 1, threads);
        assert_eq!(l1, l, "{threads} threads");
        assert!(v1.equal(&v));
        for (name, t) in &g1 {
            assert!(t.equal(&g[name]), "{name}, {threads} threads");
        }
    }
}

#[test]
fn fused_meta_gradient_matches_finite_differences() {
    let head = head(Kind::Double, SelfLossReduction::Sum, 6);
    let data = batch(4, 3, Kind::Double, 6);
    let (_, _, grads) = fused(&head, &data, 0.4, 2, 1);
    let loss = |head: &ValueHead| {
        let (out, _) = head
            .meta_gradient(
                &data.0,
                &data.1,
                &data.2,
                vita_ttt::InnerStep {
                    lr: 0.4,
                    steps: 2,
                    self_weight: 0.5,
                    threads: 1,
                },
            )
            .unwrap();
        out.loss.double_value(&[])
    };
    // A check that can fail only on a wrong gradient: where the inner steps diverge the
    // loss is ~1e5, its last bits move by ~1e-12 and a difference over 2e-6 by ~1e-6.
    let at = loss(&head);
    assert!(
        at.is_finite() && at < 100.0,
        "the inner loop diverged here (loss {at})"
    );
    let vars = head.var_store().variables();
    let eps = 1e-6;
    for (name, var) in &vars {
        let analytic = Vec::<f64>::try_from(grads[name].flatten(0, -1)).unwrap();
        let flat = var.view([-1]);
        // Every element of the small tensors, a spread of the projections'.
        let stride = if analytic.len() > 40 { 7 } else { 1 };
        for i in (0..analytic.len()).step_by(stride) {
            let bump = |delta: f64| {
                tch::no_grad(|| {
                    let mut cell = flat.narrow(0, i as i64, 1);
                    let _ = cell.f_add_scalar_(delta).unwrap();
                });
            };
            bump(eps);
            let up = loss(&head);
            bump(-2.0 * eps);
            let down = loss(&head);
            bump(eps);
            let numeric = (up - down) / (2.0 * eps);
            let a = analytic[i];
            assert!(
                (a - numeric).abs() <= 1e-6 * numeric.abs().max(1e-3),
                "{name}[{i}]: fused {a}, finite difference {numeric}"
            );
        }
    }
}

#[test]
fn fused_meta_gradient_refuses_other_kinds() {
    let head = head(Kind::Float, SelfLossReduction::Sum, 7);
    let data = batch(2, 3, Kind::Float, 7);
    let mut half = head;
    half.var_store_mut().half();
    let err = half
        .meta_gradient(
            &data.0,
            &data.1,
            &data.2,
            vita_ttt::InnerStep {
                lr: 0.1,
                steps: 1,
                self_weight: 0.5,
                threads: 1,
            },
        )
        .unwrap_err();
    assert!(err.to_string().contains("f32 or f64"), "{err}");
}
