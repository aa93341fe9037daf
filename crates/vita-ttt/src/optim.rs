//! AdamW (Loshchilov & Hutter), written out so that its moments can be saved with a
//! checkpoint and a resumed run continues exactly where it stopped.

use std::collections::BTreeMap;

use tch::{nn::VarStore, Tensor};

use crate::error::Result;

/// AdamW state: first and second moments per variable, and the step count.
#[derive(Debug)]
pub struct AdamW {
    /// β₁, β₂.
    pub betas: (f64, f64),
    /// ε.
    pub eps: f64,
    /// Decoupled weight decay.
    pub weight_decay: f64,
    step: i64,
    moments: BTreeMap<String, (Tensor, Tensor)>,
}

impl AdamW {
    /// AdamW with torch's defaults for betas and eps.
    pub fn new(weight_decay: f64) -> Self {
        AdamW {
            betas: (0.9, 0.999),
            eps: 1e-8,
            weight_decay,
            step: 0,
            moments: BTreeMap::new(),
        }
    }

    /// Steps taken.
    pub fn steps(&self) -> i64 {
        self.step
    }

    /// Back-propagates `loss` and updates every variable of `vs` with rate `lr`.
    pub fn step(&mut self, vs: &VarStore, loss: &Tensor, lr: f64) -> Result<()> {
        let vars = vs.variables();
        for v in vars.values() {
            let mut g = v.grad();
            if g.defined() {
                let _ = g.zero_();
            }
        }
        loss.backward();
        self.update(vs, lr, |_, p| {
            let g = p.grad();
            g.defined().then_some(g)
        });
        Ok(())
    }

    /// Updates the variables of `vs` named in `grads` with those gradients (computed
    /// elsewhere, e.g. by [`crate::ValueHead::meta_gradient`]) and rate `lr`: the same
    /// update as [`AdamW::step`]. A name that is not a variable of `vs` is an error.
    pub fn step_with(&mut self, vs: &VarStore, grads: &[(String, Tensor)], lr: f64) -> Result<()> {
        let vars = vs.variables();
        if let Some((name, _)) = grads.iter().find(|(n, _)| !vars.contains_key(n)) {
            return Err(crate::Error::InvalidConfig {
                field: "gradients",
                reason: format!("'{name}' is not a variable of the model"),
            });
        }
        let grads: BTreeMap<&str, &Tensor> = grads.iter().map(|(n, g)| (n.as_str(), g)).collect();
        self.update(vs, lr, |name, _| grads.get(name).map(|g| g.shallow_clone()));
        Ok(())
    }

    /// One AdamW update of every variable `grad_of` gives a gradient for, in name order.
    fn update(
        &mut self,
        vs: &VarStore,
        lr: f64,
        grad_of: impl Fn(&str, &Tensor) -> Option<Tensor>,
    ) {
        let vars = vs.variables();
        self.step += 1;
        let (b1, b2) = self.betas;
        let bc1 = 1.0 - b1.powi(self.step as i32);
        let bc2 = 1.0 - b2.powi(self.step as i32);
        tch::no_grad(|| {
            let mut names: Vec<&String> = vars.keys().collect();
            names.sort();
            for name in names {
                let mut p = vars[name].shallow_clone();
                let Some(g) = grad_of(name, &p) else {
                    continue;
                };
                let (m, v) = self
                    .moments
                    .entry(name.clone())
                    .or_insert_with(|| (p.zeros_like(), p.zeros_like()));
                *m = &*m * b1 + &g * (1.0 - b1);
                *v = &*v * b2 + (&g * &g) * (1.0 - b2);
                let update = (&*m / bc1) / ((&*v / bc2).sqrt() + self.eps);
                let _ = p.f_mul_scalar_(1.0 - lr * self.weight_decay);
                let _ = p.f_sub_(&(update * lr));
            }
        });
    }

    /// The state as named tensors (`<var>.m`, `<var>.v`, `step`), for a checkpoint.
    pub fn state(&self) -> Vec<(String, Tensor)> {
        let mut out = vec![("step".to_string(), Tensor::from(self.step))];
        for (name, (m, v)) in &self.moments {
            out.push((format!("{name}.m"), m.shallow_clone()));
            out.push((format!("{name}.v"), v.shallow_clone()));
        }
        out
    }

    /// Restores [`AdamW::state`].
    pub fn load_state(&mut self, named: Vec<(String, Tensor)>) {
        let mut ms = BTreeMap::new();
        let mut vs = BTreeMap::new();
        for (name, t) in named {
            if name == "step" {
                self.step = t.int64_value(&[]);
            } else if let Some(base) = name.strip_suffix(".m") {
                ms.insert(base.to_string(), t);
            } else if let Some(base) = name.strip_suffix(".v") {
                vs.insert(base.to_string(), t);
            }
        }
        self.moments = ms
            .into_iter()
            .filter_map(|(k, m)| vs.remove(&k).map(|v| (k, (m, v))))
            .collect();
    }
}
