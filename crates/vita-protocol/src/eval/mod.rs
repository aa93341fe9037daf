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
mod probes;
mod report;
mod rows;
mod tables;

use std::collections::HashMap;

use vita_metrics::{mean_interval, BootstrapConfig, TrajectoryVoc};
use vita_ttt::{InnerConfig, Mode};

use load::{load_datasets, load_methods, Column, Dataset, Loaded};
pub use plan::{EvalPlan, MethodSpec, StoreSpec, Sweep};
pub use probes::{opposite_instruction, InstructionSwap, ProbeCells, Probes};
pub use report::{disclaimer, write_report, ReportFiles};
pub use tables::{
    Ablation, BinVocRow, Cell, DataRole, DatasetRecord, EvalReport, MethodRecord, StoreRecord,
    SweepPoint, SweepTable, TunedAblation, TunedMode, ValidationData, ABLATION_MODES,
};

use crate::selection::Selection;
use vita_core::{log, Event, OnEvent};
use vita_core::{Error, Result};
use vita_core::{Method, MethodKind};

/// The VOCs of one dataset's trajectories under one method and setting.
struct Scored {
    vocs: Vec<(String, TrajectoryVoc)>,
    diverged: usize,
    kept: Vec<Vec<f64>>,
    /// Sum and count of the finite values of every frame.
    values: (f64, usize),
}

impl Scored {
    /// The mean of the finite values over every frame (0 without any).
    fn mean_value(&self) -> f64 {
        self.values.0 / self.values.1.max(1) as f64
    }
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
        values: (0.0, 0),
    };
    for (i, t) in ds.trajectories.iter().enumerate() {
        let values = method
            .score_embeddings(&t.image, &t.text, how.mode, how.inner)
            .map_err(|e| e.context(format!("{} on {} trajectory {}", how.label, ds.name, t.id)))?;
        for v in values.iter().filter(|v| v.is_finite()) {
            scored.values.0 += v;
            scored.values.1 += 1;
        }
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
    let interval = mean_interval(&[spearman], boot)?;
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
    vita_core::require_device(plan.device)?;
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
    // The tuning's grid is used with validation data and the ablation.
    if plan.ablation && !plan.validation.is_empty() {
        plan.tuning_grid.validate()?;
    }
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
        log(on_event, &format!("note: no BinVOC table without `expert_dataset` NAME (the expert test set to compare {scripted} with)"));
    }
    Ok(plan.expert_dataset.clone())
}

/// The rows of a set of datasets: the expert ones, or all when none is expert.
fn expert_rows(datasets: &[Dataset]) -> Vec<usize> {
    let none_expert = datasets.iter().all(|d| !d.expert);
    (0..datasets.len())
        .filter(|&i| datasets[i].expert || none_expert)
        .collect()
}

/// Runs the evaluation of `plan`, reporting notes and progress (trajectories scored)
/// through `on_event`.
pub fn evaluate(plan: &EvalPlan, on_event: &mut dyn FnMut(Event<'_>)) -> Result<EvalReport> {
    check_plan(plan)?;
    let Loaded {
        datasets,
        validation,
        hash,
        stores,
    } = load_datasets(plan, on_event)?;
    check_encoder(plan, &hash)?;
    let columns = load_methods(plan, &hash)?;
    precision_notes(&stores, &columns, on_event);
    let expert_dataset = expert_reference(plan, &datasets, on_event)?;
    // The rows of the VOC table, the ablation and the sweep: the expert datasets, or every
    // dataset when none is expert.
    let rows = expert_rows(&datasets);
    let val_rows = expert_rows(&validation);
    let vita: Vec<usize> = (0..columns.len())
        .filter(|&i| columns[i].method.kind() == MethodKind::Vita)
        .collect();
    vita_notes(plan, !vita.is_empty(), !validation.is_empty(), on_event);
    let run = Run {
        plan,
        datasets: &datasets,
        rows: &rows,
        validation: &validation,
        val_rows: &val_rows,
    };
    on_event(Event::Begin {
        total: run.total(columns.len(), vita.len()),
        unit: "trajectories",
    });
    let (voc, values) = run.main(&columns, on_event)?;
    let curves = curves_of(&values, plan.plot_trajectories);
    let mut probes = Vec::new();
    if plan.probes {
        let opposites = opposite_table(plan, &datasets, &validation, &rows, on_event)?;
        for c in &columns {
            probes.push(run.probes(c, &opposites, on_event)?);
        }
    }
    let (ablations, tuned, sweeps) = run.vita_tables(&columns, &vita, &voc, on_event)?;
    on_event(Event::End);
    let methods = columns.iter().map(Column::record).collect();
    let records = |ds: &[Dataset]| -> Vec<DatasetRecord> {
        ds.iter()
            .map(|d| d.record(plan.plot_trajectories))
            .collect()
    };
    let validation_record = (!validation.is_empty()).then(|| ValidationData {
        selection: plan.validation.clone(),
        datasets: validation.iter().map(|d| d.record(0)).collect(),
        rows: val_rows.clone(),
    });
    Ok(EvalReport {
        bootstrap: plan.bootstrap,
        stores,
        methods,
        datasets: records(&datasets),
        test: Selection {
            split: plan.split.clone(),
            datasets: plan.datasets.clone(),
        },
        validation: validation_record,
        expert_dataset,
        rows,
        voc,
        ablations,
        tuned,
        sweeps,
        probes,
        curves,
        values,
    })
}

/// Says when the sweep has no VITA column, or the TTT variants no validation data.
fn vita_notes(plan: &EvalPlan, any_vita: bool, validation: bool, on_event: OnEvent<'_>) {
    if plan.sweep.is_some() && !any_vita {
        log(on_event, "note: `sweep` sweeps VITA checkpoints' inner lr x steps; no `method` is one, so there is no sweep table");
    }
    if any_vita && !validation && (plan.ablation || plan.sweep.is_some()) {
        log(on_event, "note: no validation data (`val_split` or `val_dataset`): the TTT variants are reported at each checkpoint's own inner lr only, and the sweep runs on the test data");
    }
}

/// The first `k` value curves of every method's datasets (the plotted ones).
fn curves_of<T: Clone>(values: &[Vec<Vec<T>>], k: usize) -> Vec<Vec<Vec<T>>> {
    values
        .iter()
        .map(|m| {
            m.iter()
                .map(|d| d.iter().take(k).cloned().collect())
                .collect()
        })
        .collect()
}

/// Refuses `--encoder` when it is not the encoder the stores were made with.
fn check_encoder(plan: &EvalPlan, hash: &str) -> Result<()> {
    if let Some(enc) = &plan.encoder {
        let h = vita_artifacts::encoder_dir_hash(enc)?;
        if h != hash {
            return Err(Error::setting("encoder", enc.display(), format!("not the encoder the stores were made with (encoder_hash {h}, the stores' {hash})")));
        }
    }
    Ok(())
}

/// Each method's note on the stores' precisions, each said once.
fn precision_notes(stores: &[StoreRecord], columns: &[Column], on_event: OnEvent<'_>) {
    let mut told = Vec::new();
    for p in stores.iter().map(|s| s.precision) {
        for column in columns {
            if let Some(note) = column
                .method
                .precision_note(p)
                .filter(|n| !told.contains(n))
            {
                log(on_event, &note);
                told.push(note);
            }
        }
    }
}

impl Column {
    /// What the report records of this method.
    fn record(&self) -> MethodRecord {
        MethodRecord {
            label: self.label.clone(),
            spec: self.spec.clone(),
            method: self.method.kind(),
            config: self.method.describe(),
        }
    }
}

/// The VITA columns' tables: the TTT ablation, its tuning on validation data, the sweep.
type VitaTables = (Vec<Ablation>, Vec<TunedAblation>, Vec<SweepTable>);

impl Run<'_> {
    /// [`VitaTables`] of the VITA columns `vita` (their main cells in `voc`).
    fn vita_tables(
        &self,
        columns: &[Column],
        vita: &[usize],
        voc: &[Vec<Cell>],
        on_event: OnEvent<'_>,
    ) -> Result<VitaTables> {
        let (plan, run, validation) = (self.plan, self, self.validation);
        let (mut ablations, mut tuned, mut sweeps) = (Vec::new(), Vec::new(), Vec::new());
        for &mi in vita {
            let c = &columns[mi];
            let fixed = match plan.ablation {
                true => Some(run.ablation(c, &voc[mi], on_event)?),
                false => None,
            };
            let mut vita_grid = None;
            if let (Some(fixed), false) = (&fixed, validation.is_empty()) {
                let t = run.tuned(c, fixed, on_event)?;
                vita_grid = Some(t.modes[0].grid.clone());
                tuned.push(t);
            }
            if let Some(sweep) = &plan.sweep {
                // When the tuning's grid is the sweep's, its vita points are the sweep table.
                let (data, points) = match (vita_grid, validation.is_empty()) {
                    (Some(grid), _) if *sweep == plan.tuning_grid => (DataRole::Validation, grid),
                    (_, false) => (
                        DataRole::Validation,
                        run.grid_points(c, Mode::Vita, sweep, Data::Validation, on_event)?,
                    ),
                    (_, true) => (
                        DataRole::Test,
                        run.grid_points(c, Mode::Vita, sweep, Data::Test, on_event)?,
                    ),
                };
                sweeps.push(SweepTable {
                    label: c.label.clone(),
                    data,
                    points,
                });
            }
            ablations.extend(fixed);
        }
        Ok((ablations, tuned, sweeps))
    }
}

/// The embeddings of the opposite instructions of the row datasets' tasks: the stores' own
/// embedding where the opposite is a task of theirs, else from the plan's encoder; without
/// one, the tasks whose opposite is not in the stores are left out (with a note).
fn opposite_table(
    plan: &EvalPlan,
    datasets: &[Dataset],
    validation: &[Dataset],
    rows: &[usize],
    on_event: OnEvent<'_>,
) -> Result<HashMap<String, Vec<f32>>> {
    let known: HashMap<String, Vec<f32>> = datasets
        .iter()
        .chain(validation)
        .flat_map(|d| &d.trajectories)
        .map(|t| (t.task.clone(), t.text.clone()))
        .collect();
    let tasks: Vec<&str> = rows
        .iter()
        .flat_map(|&di| &datasets[di].trajectories)
        .map(|t| t.task.as_str())
        .collect();
    let mut encoder: Option<vita_encoder::Encoder> = None;
    let mut embed = |text: &str| -> Result<Vec<f32>> {
        let dir = plan.encoder.as_ref().expect("only called with an encoder");
        if encoder.is_none() {
            vita_core::require_device(plan.device)?;
            encoder = Some(vita_encoder::Encoder::load(dir, plan.device)?);
        }
        Ok(encoder.as_ref().expect("loaded").encode_text(text)?)
    };
    let embed: Option<&mut probes::Embed<'_>> = match &plan.encoder {
        Some(_) => Some(&mut embed),
        None => None,
    };
    let table = probes::opposite_embeddings(tasks.iter().copied(), &known, embed)?;
    let wanted: std::collections::HashSet<&str> = tasks
        .iter()
        .copied()
        .filter(|t| probes::opposite_instruction(t).is_some())
        .collect();
    let missing = wanted.iter().filter(|t| !table.contains_key(**t)).count();
    if missing > 0 {
        log(on_event, &format!("note: the opposite-instruction probe leaves out {missing} task(s) whose opposite is not a task of the stores; give `encoder` (the stores' encoder) to embed them"));
    }
    Ok(table)
}

/// Which of the loaded data a pass scores.
#[derive(Clone, Copy)]
enum Data {
    Test,
    Validation,
}

/// The scoring passes of one evaluation.
struct Run<'a> {
    plan: &'a EvalPlan,
    datasets: &'a [Dataset],
    rows: &'a [usize],
    validation: &'a [Dataset],
    val_rows: &'a [usize],
}

impl Run<'_> {
    /// The grid the TTT variants are tuned on.
    fn grid(&self) -> Sweep {
        self.plan.tuning_grid.clone()
    }

    /// The datasets and rows of `data`.
    fn of(&self, data: Data) -> (&[Dataset], &[usize]) {
        match data {
            Data::Test => (self.datasets, self.rows),
            Data::Validation => (self.validation, self.val_rows),
        }
    }

    /// Trajectories to score for `methods` columns, `vita` of them VITA checkpoints (an
    /// upper bound: a tuned mode whose best setting is the checkpoint's reuses its cells).
    fn total(&self, methods: usize, vita: usize) -> u64 {
        let count = |data| {
            let (ds, rows) = self.of(data);
            rows.iter()
                .map(|&i| ds[i].trajectories.len())
                .sum::<usize>()
        };
        let (test, val) = (count(Data::Test), count(Data::Validation));
        let all: usize = self.datasets.iter().map(|d| d.trajectories.len()).sum();
        let points = |s: &Sweep| s.inner_lrs.len() * s.inner_steps.len();
        let mut per_vita = 0;
        if self.plan.ablation {
            per_vita += (ABLATION_MODES.len() - 1) * test;
            if val > 0 {
                // Every mode but frozen over the grid, then at its best on the test rows;
                // frozen once on the validation rows.
                per_vita += (ABLATION_MODES.len() - 1) * (points(&self.grid()) * val + test) + val;
            }
        }
        if let Some(sweep) = &self.plan.sweep {
            let tuned_has_it = self.plan.ablation && val > 0 && *sweep == self.plan.tuning_grid;
            if !tuned_has_it {
                per_vita += points(sweep) * if val > 0 { val } else { test };
            }
        }
        // The probes score the rows up to six times: reversed, shuffled, another task's
        // instruction and the opposite one, and their own beside each (upper bound: the
        // swaps only where there is another or an opposite instruction).
        let probes = if self.plan.probes {
            6 * methods * test
        } else {
            0
        };
        (methods * all + vita * per_vita + probes) as u64
    }

    /// The shortcut probes of one method on the rows.
    fn probes(
        &self,
        c: &Column,
        opposites: &HashMap<String, Vec<f32>>,
        on_event: OnEvent<'_>,
    ) -> Result<Probes> {
        let inner = c.method.default_inner().unwrap_or_default();
        let label = format!("{} probes", c.label);
        let how = Scoring {
            mode: Mode::Vita,
            inner: &inner,
            keep: 0,
            label: &label,
        };
        let mut rows = Vec::new();
        for &di in self.rows {
            rows.push(probes::probe_dataset(
                &c.method,
                &self.datasets[di],
                &how,
                &self.plan.bootstrap,
                self.plan.bootstrap.seed,
                opposites,
                on_event,
            )?);
        }
        Ok(Probes {
            label: c.label.clone(),
            rows,
        })
    }

    /// Scores `mode` at `inner` on the rows of `data`.
    fn cells(
        &self,
        c: &Column,
        mode: Mode,
        inner: &InnerConfig,
        data: Data,
        on_event: OnEvent<'_>,
    ) -> Result<Vec<Cell>> {
        let (datasets, rows) = self.of(data);
        let label = format!("{} {mode} lr {} x {}", c.label, inner.lr, inner.steps);
        let how = Scoring {
            mode,
            inner,
            keep: 0,
            label: &label,
        };
        rows.iter()
            .map(|&di| {
                let scored = score_dataset(&c.method, &datasets[di], &how, on_event)?;
                cell(&scored, &self.plan.bootstrap, &datasets[di].name)
            })
            .collect()
    }

    /// Every method on every dataset: the cells and every trajectory's values,
    /// `[method][dataset]`.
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
                keep: usize::MAX,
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

    /// The TTT variants of one VITA checkpoint on the rows at its own settings (`vita` mode
    /// reuses `main`).
    fn ablation(&self, c: &Column, main: &[Cell], on_event: OnEvent<'_>) -> Result<Ablation> {
        let inner = c.method.default_inner().unwrap_or_default();
        let mut cells = Vec::new();
        for mode in ABLATION_MODES {
            cells.push(match mode {
                Mode::Vita => self.rows.iter().map(|&di| main[di].clone()).collect(),
                _ => self.cells(c, mode, &inner, Data::Test, on_event)?,
            });
        }
        Ok(Ablation {
            label: c.label.clone(),
            inner,
            cells,
        })
    }

    /// Every TTT variant of one VITA checkpoint swept over the grid on the validation rows,
    /// then scored on the test rows at its best setting (`fixed` holds the cells at the
    /// checkpoint's own setting, reused where that setting wins).
    fn tuned(&self, c: &Column, fixed: &Ablation, on_event: OnEvent<'_>) -> Result<TunedAblation> {
        let base = fixed.inner;
        let grid = self.grid();
        let mut modes = Vec::new();
        for (k, mode) in ABLATION_MODES.into_iter().enumerate() {
            if mode == Mode::Frozen {
                let val = self.cells(c, mode, &base, Data::Validation, on_event)?;
                modes.push(TunedMode {
                    mode,
                    inner: base,
                    val_voc: mean_voc(&val),
                    grid: Vec::new(),
                    cells: fixed.cells[k].clone(),
                });
                continue;
            }
            let points = self.grid_points(c, mode, &grid, Data::Validation, on_event)?;
            let best = best_point(&points, &base);
            let inner = InnerConfig {
                lr: points[best].inner_lr,
                steps: points[best].inner_steps,
                ..base
            };
            let cells = match inner == base {
                true => fixed.cells[k].clone(),
                false => self.cells(c, mode, &inner, Data::Test, on_event)?,
            };
            modes.push(TunedMode {
                mode,
                inner,
                val_voc: points[best].mean_voc(),
                grid: points,
                cells,
            });
        }
        Ok(TunedAblation {
            label: c.label.clone(),
            modes,
        })
    }

    /// The inner lr × steps grid of one VITA checkpoint in `mode` on the rows of `data`.
    fn grid_points(
        &self,
        c: &Column,
        mode: Mode,
        sweep: &Sweep,
        data: Data,
        on_event: OnEvent<'_>,
    ) -> Result<Vec<SweepPoint>> {
        let base = c.method.default_inner().unwrap_or_default();
        let mut points = Vec::new();
        for &lr in &sweep.inner_lrs {
            for &steps in &sweep.inner_steps {
                let inner = InnerConfig { lr, steps, ..base };
                points.push(SweepPoint {
                    inner_lr: lr,
                    inner_steps: steps,
                    cells: self.cells(c, mode, &inner, data, on_event)?,
                });
            }
        }
        Ok(points)
    }
}

/// The mean VOC of some cells.
fn mean_voc(cells: &[Cell]) -> f64 {
    cells.iter().map(|c| c.voc).sum::<f64>() / cells.len().max(1) as f64
}

/// The index of the best point: the highest mean VOC; ties go to the checkpoint's own
/// setting, then to fewer steps, then to the earlier point.
fn best_point(points: &[SweepPoint], base: &InnerConfig) -> usize {
    let key = |p: &SweepPoint| {
        let own = p.inner_lr == base.lr && p.inner_steps == base.steps;
        (p.mean_voc(), own, std::cmp::Reverse(p.inner_steps))
    };
    let mut best = 0;
    for (i, p) in points.iter().enumerate().skip(1) {
        let (v, own, steps) = key(p);
        let (bv, bown, bsteps) = key(&points[best]);
        let better = v > bv || (v == bv && (own, steps) > (bown, bsteps));
        if better {
            best = i;
        }
    }
    best
}
