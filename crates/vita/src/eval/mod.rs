//! The paper's evaluation protocol (sec. 4.3–4.5, appendix F–G) on feature stores: the VOC
//! table (datasets × methods, bootstrap CI over trajectories), BinVOC of scripted against
//! expert data, the TTT-variant ablation and the inner lr × steps sweep. [`evaluate`] scores
//! everything through [`Method::score_embeddings`], where `vita score` ends too, and returns
//! the tables as data ([`EvalReport`]); [`write_report`] writes them as markdown, CSV and
//! JSON (and, with the `plot` feature, PNG plots).

mod load;
mod plan;
#[cfg(feature = "plot")]
pub mod plot;
mod report;
mod tables;

use vita_metrics::{stratified_bootstrap, BootstrapConfig, TrajectoryVoc};
use vita_ttt::{InnerConfig, Mode};

use load::{load_datasets, load_methods, Column, Dataset, Loaded};
pub use plan::{EvalPlan, MethodSpec, StoreSpec, Sweep};
pub use report::{write_report, ReportFiles};
pub use tables::{
    Ablation, BinVocRow, Cell, DatasetRecord, EvalReport, MethodRecord, StoreRecord, SweepPoint,
    ABLATION_MODES,
};

use crate::error::{Error, Result};
use crate::event::{log, Event, OnEvent};
use crate::method::{Method, MethodKind};

/// The VOCs of one dataset's trajectories under one method and setting.
struct Scored {
    vocs: Vec<(String, TrajectoryVoc)>,
    diverged: usize,
    kept: Vec<Vec<f64>>,
}

/// What scoring one dataset needs besides the method.
struct Scoring<'a> {
    mode: Mode,
    inner: &'a InnerConfig,
    keep: usize,
    label: &'a str,
}

/// Scores every trajectory of `ds` and returns the VOCs (trajectories under 2 frames are
/// skipped; non-finite values count as diverged, VOC 0) and the values of the first `keep`
/// trajectories.
fn score_dataset(
    method: &Method,
    ds: &Dataset,
    how: &Scoring<'_>,
    on_event: OnEvent<'_>,
) -> Result<Scored> {
    let mut scored = Scored {
        vocs: Vec::with_capacity(ds.trajectories.len()),
        diverged: 0,
        kept: Vec::new(),
    };
    for (i, t) in ds.trajectories.iter().enumerate() {
        let values = method
            .score_embeddings(&t.image, &t.text, how.mode, how.inner)
            .map_err(|e| e.context(format!("{} on {} trajectory {}", how.label, ds.name, t.id)))?;
        if values.len() >= 2 {
            let v = if values.iter().all(|v| v.is_finite()) {
                vita_metrics::voc(&t.id, &values)?
            } else {
                scored.diverged += 1;
                TrajectoryVoc {
                    frames: values.len(),
                    spearman: 0.0,
                    pearson: 0.0,
                    kendall: 0.0,
                    constant: true,
                }
            };
            scored.vocs.push((t.id.clone(), v));
        }
        if i < how.keep {
            scored.kept.push(values);
        }
        on_event(Event::Advance {
            n: 1,
            message: how.label,
        });
    }
    if scored.vocs.is_empty() {
        return Err(Error::invalid(
            format!("dataset {}", ds.name),
            "no trajectory has 2 or more frames; VOC is undefined",
        ));
    }
    Ok(scored)
}

/// The mean VOC of `scored` with its bootstrap interval over trajectories.
fn cell(scored: &Scored, boot: &BootstrapConfig, what: &str) -> Result<Cell> {
    let stats: Vec<TrajectoryVoc> = scored.vocs.iter().map(|(_, v)| *v).collect();
    let mean = vita_metrics::dataset_voc(what, &stats)?;
    let spearman: Vec<f64> = stats.iter().map(|v| v.spearman).collect();
    let interval = stratified_bootstrap(
        &[spearman],
        |x| x.iter().sum::<f64>() / x.len() as f64,
        boot,
    )?;
    Ok(Cell {
        trajectories: mean.trajectories,
        voc: mean.spearman,
        ci_lower: interval.lower,
        ci_upper: interval.upper,
        pearson: mean.pearson,
        kendall: mean.kendall,
        constant: mean.constant - scored.diverged,
        diverged: scored.diverged,
        per_trajectory: scored
            .vocs
            .iter()
            .map(|(id, v)| (id.clone(), v.spearman))
            .collect(),
    })
}

/// Checks the settings that do not need the stores: the bootstrap and the sweep's grid
/// (every point, before any scoring).
fn check_plan(plan: &EvalPlan) -> Result<()> {
    crate::cuda::require(plan.device)?;
    let boot = &plan.bootstrap;
    boot.validate().map_err(|e| {
        let (setting, value) = match &e {
            vita_metrics::Error::InvalidConfig {
                field: "confidence",
                ..
            } => ("confidence", boot.confidence.to_string()),
            vita_metrics::Error::InvalidConfig { field: "seed", .. } => {
                ("seed", boot.seed.to_string())
            }
            _ => ("bootstrap_reps", boot.reps.to_string()),
        };
        Error::setting(setting, value, e.to_string())
    })?;
    plan.sweep.as_ref().map_or(Ok(()), Sweep::validate)
}

/// The expert dataset of the plan for BinVOC, checked against the stores' expert datasets.
fn expert_reference(
    plan: &EvalPlan,
    datasets: &[Dataset],
    on_event: OnEvent<'_>,
) -> Result<Option<String>> {
    let experts: Vec<&str> = datasets
        .iter()
        .filter(|d| d.expert)
        .map(|d| d.name.as_str())
        .collect();
    let scripted: Vec<&str> = datasets
        .iter()
        .filter(|d| !d.expert)
        .map(|d| d.name.as_str())
        .collect();
    if let Some(name) = &plan.expert_dataset {
        if !experts.contains(&name.as_str()) {
            let have = experts.join(", ");
            return Err(Error::setting(
                "expert_dataset",
                name,
                format!("not an expert dataset of the stores (they have: {have})"),
            ));
        }
    } else if !scripted.is_empty() {
        let scripted = scripted.join(", ");
        log(on_event, &format!("note: no BinVOC table without --expert-dataset NAME (the expert test set to compare {scripted} with)"));
    }
    Ok(plan.expert_dataset.clone())
}

/// Runs the evaluation of `plan`, reporting notes and progress (trajectories scored)
/// through `on_event`.
pub fn evaluate(plan: &EvalPlan, on_event: &mut dyn FnMut(Event<'_>)) -> Result<EvalReport> {
    check_plan(plan)?;
    let Loaded {
        datasets,
        hash,
        stores,
    } = load_datasets(plan, on_event)?;
    if let Some(enc) = &plan.encoder {
        let h = vita_artifacts::encoder_dir_hash(enc)?;
        if h != hash {
            return Err(Error::setting("encoder", enc.display(), format!("not the encoder the stores were made with (encoder_hash {h}, the stores' {hash})")));
        }
    }
    let columns = load_methods(plan, &hash)?;
    let expert_dataset = expert_reference(plan, &datasets, on_event)?;
    // The rows of the VOC table, the ablation and the sweep: the expert datasets, or every
    // dataset when none is expert.
    let none_expert = datasets.iter().all(|d| !d.expert);
    let rows: Vec<usize> = (0..datasets.len())
        .filter(|&i| datasets[i].expert || none_expert)
        .collect();
    let vita: Vec<usize> = (0..columns.len())
        .filter(|&i| columns[i].method.kind() == MethodKind::Vita)
        .collect();
    if plan.sweep.is_some() && vita.is_empty() {
        log(on_event, "note: --sweep sweeps VITA checkpoints' inner lr x steps; no --method is one, so there is no sweep table");
    }
    let run = Run {
        plan,
        datasets: &datasets,
        rows: &rows,
    };
    on_event(Event::Begin {
        total: run.total(columns.len(), vita.len()),
        unit: "trajectories",
    });
    let (voc, curves) = run.main(&columns, on_event)?;
    let mut ablations = Vec::new();
    for &mi in vita.iter().filter(|_| plan.ablation) {
        ablations.push(run.ablation(&columns[mi], &voc[mi], on_event)?);
    }
    let mut sweeps = Vec::new();
    for (&mi, sweep) in vita
        .iter()
        .filter_map(|mi| Some((mi, plan.sweep.as_ref()?)))
    {
        sweeps.push(run.sweep(&columns[mi], sweep, on_event)?);
    }
    on_event(Event::End);
    let methods = columns
        .iter()
        .map(|c| MethodRecord {
            label: c.label.clone(),
            spec: c.spec.clone(),
            method: c.method.kind(),
            config: c.method.describe(),
        })
        .collect();
    let datasets = datasets
        .iter()
        .map(|d| d.record(plan.plot_trajectories))
        .collect();
    Ok(EvalReport {
        bootstrap: plan.bootstrap,
        stores,
        methods,
        datasets,
        expert_dataset,
        rows,
        voc,
        ablations,
        sweeps,
        curves,
    })
}

/// The scoring passes of one evaluation.
struct Run<'a> {
    plan: &'a EvalPlan,
    datasets: &'a [Dataset],
    rows: &'a [usize],
}

impl Run<'_> {
    /// Trajectories to score for `methods` columns, `vita` of them VITA checkpoints.
    fn total(&self, methods: usize, vita: usize) -> u64 {
        let rows: usize = self
            .rows
            .iter()
            .map(|&i| self.datasets[i].trajectories.len())
            .sum();
        let all: usize = self.datasets.iter().map(|d| d.trajectories.len()).sum();
        let ablation = if self.plan.ablation {
            ABLATION_MODES.len() - 1
        } else {
            0
        };
        let grid = self
            .plan
            .sweep
            .as_ref()
            .map_or(0, |s| s.inner_lrs.len() * s.inner_steps.len());
        (methods * all + vita * (ablation + grid) * rows) as u64
    }

    /// Every method on every dataset: the cells and the kept curves, `[method][dataset]`.
    #[allow(clippy::type_complexity)]
    fn main(
        &self,
        columns: &[Column],
        on_event: OnEvent<'_>,
    ) -> Result<(Vec<Vec<Cell>>, Vec<Vec<Vec<Vec<f64>>>>)> {
        let (mut cells, mut curves) = (Vec::new(), Vec::new());
        for c in columns {
            let inner = c.method.default_inner().unwrap_or_default();
            let how = Scoring {
                mode: Mode::Vita,
                inner: &inner,
                keep: self.plan.plot_trajectories,
                label: &c.label,
            };
            let (mut row, mut kept) = (Vec::new(), Vec::new());
            for ds in self.datasets {
                let scored = score_dataset(&c.method, ds, &how, on_event)?;
                row.push(cell(&scored, &self.plan.bootstrap, &ds.name)?);
                kept.push(scored.kept);
            }
            cells.push(row);
            curves.push(kept);
        }
        Ok((cells, curves))
    }

    /// The TTT variants of one VITA checkpoint on the rows (`vita` mode reuses `main`).
    fn ablation(&self, c: &Column, main: &[Cell], on_event: OnEvent<'_>) -> Result<Ablation> {
        let inner = c.method.default_inner().unwrap_or_default();
        let mut cells = Vec::new();
        for mode in ABLATION_MODES {
            let mut per = Vec::new();
            for &di in self.rows {
                per.push(match mode {
                    Mode::Vita => main[di].clone(),
                    _ => {
                        let label = format!("{} {mode}", c.label);
                        let how = Scoring {
                            mode,
                            inner: &inner,
                            keep: 0,
                            label: &label,
                        };
                        let scored = score_dataset(&c.method, &self.datasets[di], &how, on_event)?;
                        cell(&scored, &self.plan.bootstrap, &self.datasets[di].name)?
                    }
                });
            }
            cells.push(per);
        }
        Ok(Ablation {
            label: c.label.clone(),
            cells,
        })
    }

    /// The inner lr × steps sweep of one VITA checkpoint on the rows.
    fn sweep(
        &self,
        c: &Column,
        sweep: &Sweep,
        on_event: OnEvent<'_>,
    ) -> Result<(String, Vec<SweepPoint>)> {
        let base = c.method.default_inner().unwrap_or_default();
        let mut points = Vec::new();
        for &lr in &sweep.inner_lrs {
            for &steps in &sweep.inner_steps {
                let inner = InnerConfig { lr, steps, ..base };
                let label = format!("{} lr {lr} x {steps}", c.label);
                let how = Scoring {
                    mode: Mode::Vita,
                    inner: &inner,
                    keep: 0,
                    label: &label,
                };
                let mut cells = Vec::new();
                for &di in self.rows {
                    let scored = score_dataset(&c.method, &self.datasets[di], &how, on_event)?;
                    cells.push(cell(
                        &scored,
                        &self.plan.bootstrap,
                        &self.datasets[di].name,
                    )?);
                }
                points.push(SweepPoint {
                    inner_lr: lr,
                    inner_steps: steps,
                    cells,
                });
            }
        }
        Ok((c.label.clone(), points))
    }
}
