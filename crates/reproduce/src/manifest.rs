//! The plan as data: `mts3 reproduce --plan-only DIR` (`cargo xtask reproduce --plan-only DIR`)
//! writes every distinct run of a plan without training it, so that any executor — the local
//! loop of [`crate::run`], the Ray executor of the Python package (`mts3.ray`), a Slurm array —
//! trains its runs wherever it likes, and `reproduce --report --plan DIR` tabulates them.
//!
//! ```text
//! DIR/plan.json                                  the options that made the plan (PlanHeader)
//! DIR/manifest.jsonl                             one PlannedRun a line, in plan order
//! DIR/DATASET/KIND-seedS-KEY/config.toml         one config per distinct run, under its key
//! ```
//!
//! A run of it is `mts3 train --config DIR/D/R/config.toml --out STORAGE/D/R` (or
//! [`execute_planned`](crate::execute_planned), which also records a divergence and scores the
//! long open loop, as the local loop does): `STORAGE` then holds run folders under the same
//! relative paths as `mts3 reproduce --out STORAGE` would have trained them.

use std::path::{Path, PathBuf};

use mts3_run::atomic::write_atomic;
use mts3_run::config::RunConfig;
use mts3_run::error::{Error, Result};
use mts3_run::run_folder::METRICS_FILE;
use serde::{Deserialize, Serialize};

use crate::plan::{Budget, Experiment, RunSpec, config_key};

/// The file of the options that made a plan.
pub const PLAN_FILE: &str = "plan.json";
/// The file of a plan's runs, one JSON object a line.
pub const MANIFEST_FILE: &str = "manifest.jsonl";
/// The config of a planned run, in its folder under the plan.
pub const CONFIG_FILE: &str = "config.toml";

/// What made a plan: enough to tabulate its runs as `reproduce` would have.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PlanHeader {
    /// [`Budget::name`].
    pub budget: String,
    /// Seeds per configuration.
    pub seeds: usize,
    /// `--only` words.
    pub only: Vec<String>,
    /// Whether the long open loops are scored.
    pub long_horizon: bool,
    /// Distinct runs.
    pub runs: usize,
    /// The sum of the runs' [`PlannedRun::expected_cost_s`].
    pub expected_cost_s: f64,
}

/// One experiment's use of a planned run: a run two experiments share has two.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RunUse {
    /// Position in the plan's order (the tables list runs in it).
    pub index: usize,
    /// [`Experiment::name`].
    pub experiment: String,
    /// Label in tables and legends.
    pub variant: String,
}

/// One distinct run of a plan: a line of [`MANIFEST_FILE`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PlannedRun {
    /// The key of its configuration ([`RunSpec::key`]).
    pub key: String,
    /// Its run folder relative to the storage (and its config's folder relative to the plan):
    /// `DATASET/KIND-seedS-KEY`.
    pub dir: String,
    /// Dataset (a preset's name).
    pub dataset: String,
    /// Model kind.
    pub kind: String,
    /// Seed of the run.
    pub seed: u64,
    /// Window length `H` of its first slow level (0 for a kind without one).
    pub window: usize,
    /// The experiments that use it.
    pub uses: Vec<RunUse>,
    /// [`Budget::name`].
    pub budget: String,
    /// Epoch limit (the cap under the convergence budget).
    pub epochs: usize,
    /// Patience in epochs (0: none).
    pub patience: usize,
    /// Worker threads: the CPUs an executor gives it.
    pub threads: usize,
    /// Whether its long open loop is scored (the models of a simulator, seed 0).
    pub long_horizon: bool,
    /// Seconds per epoch: measured by an earlier run of the same key where one exists, else
    /// estimated ([`estimated_epoch_seconds`]).
    pub epoch_seconds: f64,
    /// `measured` or `estimated`.
    pub cost: String,
    /// Expected training cost in seconds of `threads` cores: `epochs × epoch_seconds` (an upper
    /// bound under the convergence budget, which may stop sooner).
    pub expected_cost_s: f64,
}

impl PlannedRun {
    /// The spec of this run's use `u`, with its configuration `cfg`.
    ///
    /// # Errors
    /// [`Error::Usage`] for an experiment reproduce does not know.
    pub fn spec(&self, u: &RunUse, cfg: RunConfig) -> Result<RunSpec> {
        let experiment = Experiment::parse(&u.experiment).ok_or_else(|| {
            Error::Usage(format!(
                "{}: experiment {:?} is not one of reproduce's",
                self.dir, u.experiment
            ))
        })?;
        Ok(RunSpec {
            dataset: self.dataset.clone(),
            experiment,
            variant: u.variant.clone(),
            kind: self.kind.clone(),
            window: self.window,
            cfg,
        })
    }
}

/// Seconds per epoch of `kind` on `dataset` at the presets' sizes on 2 threads of this
/// project's 2-core machine, from the measurement in docs/reproduce.md ("Budget of the default
/// run"); datasets and kinds it has no number for take the nearest measured dataset's (the
/// payload arm the switching system's, the Schunk arm and the hydraulic arm the maze's). `quick`
/// models are about 20× cheaper.
pub fn estimated_epoch_seconds(dataset: &str, kind: &str, budget: Budget) -> f64 {
    // MTS3, Multi-Transformer, AR-Transformer, LSTM, GRU, RKN, HiP-RSSM.
    let row: [f64; 7] = match dataset {
        "switching-lds" | "payload-arm" => [3.0, 65.0, 120.0, 0.7, 0.4, 1.5, 1.7],
        "wheeled-terrain" => [3.8, 26.0, 68.0, 3.5, 2.9, 11.0, 8.4],
        "hydraulic-arm" => [1.1, 28.0, 47.0, 1.8, 1.2, 3.8, 4.3],
        _ => [1.9, 17.0, 47.0, 1.8, 1.2, 3.8, 4.3],
    };
    let column = match kind {
        "mts3" => 0,
        "multi-transformer" => 1,
        "ar-transformer" => 2,
        "lstm" => 3,
        "gru" => 4,
        "rkn" => 5,
        _ => 6,
    };
    let s = row[column];
    if budget == Budget::Quick { s / 20.0 } else { s }
}

/// Seconds per epoch of an earlier run in `dir`, from its `metrics.csv` (the last epoch's
/// elapsed time over the epochs), if it trained at least one.
fn measured_epoch_seconds(dir: &Path) -> Option<f64> {
    let text = std::fs::read_to_string(dir.join(METRICS_FILE)).ok()?;
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next()?.split(',').collect();
    let col = header.iter().position(|h| h.trim() == "elapsed_s")?;
    let rows: Vec<&str> = lines.filter(|l| !l.trim().is_empty()).collect();
    let last: f64 = rows.last()?.split(',').nth(col)?.trim().parse().ok()?;
    (last > 0.0).then(|| last / rows.len() as f64)
}

/// The distinct runs of `specs`, in plan order, each with every experiment that uses it;
/// `measured` is the folder of earlier run folders whose epoch times are taken as measured.
///
/// # Errors
/// A configuration that cannot be written as TOML.
pub fn planned_runs(
    specs: &[RunSpec],
    budget: Budget,
    long: bool,
    measured: Option<&Path>,
) -> Result<Vec<PlannedRun>> {
    let mut runs: Vec<PlannedRun> = Vec::new();
    for (index, spec) in specs.iter().enumerate() {
        let dir = path_text(&spec.relative_dir()?)?;
        let u = RunUse {
            index,
            experiment: spec.experiment.name().to_string(),
            variant: spec.variant.clone(),
        };
        if let Some(r) = runs.iter_mut().find(|r| r.dir == dir) {
            r.long_horizon |= spec.scores_long_horizon(long);
            r.uses.push(u);
            continue;
        }
        let (epoch_seconds, cost) =
            match measured.and_then(|m| measured_epoch_seconds(&m.join(&dir))) {
                Some(s) => (s, "measured"),
                None => (
                    estimated_epoch_seconds(&spec.dataset, &spec.kind, budget),
                    "estimated",
                ),
            };
        let t = &spec.cfg.train;
        runs.push(PlannedRun {
            key: spec.key()?,
            dir,
            dataset: spec.dataset.clone(),
            kind: spec.kind.clone(),
            seed: t.seed,
            window: spec.window,
            uses: vec![u],
            budget: budget.name().to_string(),
            epochs: t.epochs,
            patience: t.patience,
            threads: t.threads,
            long_horizon: spec.scores_long_horizon(long),
            epoch_seconds,
            cost: cost.to_string(),
            expected_cost_s: t.epochs as f64 * epoch_seconds,
        });
    }
    Ok(runs)
}

fn path_text(p: &Path) -> Result<String> {
    p.to_str()
        .map(|s| s.replace('\\', "/"))
        .ok_or_else(|| Error::Usage(format!("{}: not UTF-8", p.display())))
}

/// Writes the plan of `specs` into `dir`: [`PLAN_FILE`], [`MANIFEST_FILE`] and a
/// [`CONFIG_FILE`] per distinct run. A plan already there is replaced (its configs are rewritten
/// with the same text where the key is the same); other files in `dir` are left alone.
///
/// # Errors
/// I/O errors, naming the file.
pub fn write_plan(
    dir: &Path,
    header: &PlanHeader,
    runs: &[PlannedRun],
    specs: &[RunSpec],
) -> Result<()> {
    // Each distinct run's config text, by its folder (each spec written as TOML once).
    let mut configs = std::collections::HashMap::new();
    for spec in specs {
        let text = spec.cfg.to_toml()?;
        configs
            .entry(path_text(&spec.relative_dir()?)?)
            .or_insert(text);
    }
    for r in runs {
        let text = configs.get(&r.dir).ok_or_else(|| {
            Error::Usage(format!("{}: no run of the plan has this folder", r.dir))
        })?;
        let folder = dir.join(&r.dir);
        std::fs::create_dir_all(&folder).map_err(|e| Error::io(&folder, e))?;
        write_atomic(&folder.join(CONFIG_FILE), text.as_bytes())?;
    }
    let mut lines = String::new();
    for r in runs {
        lines.push_str(&serde_json::to_string(r).map_err(|e| Error::Usage(e.to_string()))?);
        lines.push('\n');
    }
    write_atomic(&dir.join(MANIFEST_FILE), lines.as_bytes())?;
    let header = serde_json::to_string_pretty(header).map_err(|e| Error::Usage(e.to_string()))?;
    write_atomic(&dir.join(PLAN_FILE), header.as_bytes())
}

/// A plan read back: its header, its runs, and the specs of every use in plan order.
#[derive(Debug, Clone)]
pub struct Plan {
    /// The options that made it.
    pub header: PlanHeader,
    /// Its distinct runs.
    pub runs: Vec<PlannedRun>,
    /// Every experiment's use of a run, in plan order (what the tables take).
    pub specs: Vec<RunSpec>,
}

/// Reads the plan in `dir` (written by [`write_plan`]).
///
/// # Errors
/// [`Error::Usage`] naming the file and line of a missing or corrupt part, or a config whose
/// text no longer has its key (edited after planning: plan again).
pub fn read_plan(dir: &Path) -> Result<Plan> {
    let header_file = dir.join(PLAN_FILE);
    let text = std::fs::read_to_string(&header_file).map_err(|e| Error::io(&header_file, e))?;
    let header: PlanHeader = serde_json::from_str(&text)
        .map_err(|e| Error::Usage(format!("{}: {e}", header_file.display())))?;
    let manifest = dir.join(MANIFEST_FILE);
    let text = std::fs::read_to_string(&manifest).map_err(|e| Error::io(&manifest, e))?;
    let mut runs = Vec::new();
    let mut specs: Vec<(usize, RunSpec)> = Vec::new();
    for (i, line) in text
        .lines()
        .enumerate()
        .filter(|(_, l)| !l.trim().is_empty())
    {
        let r: PlannedRun = serde_json::from_str(line)
            .map_err(|e| Error::Usage(format!("{} line {}: {e}", manifest.display(), i + 1)))?;
        let cfg = planned_config(dir, &r)?;
        for u in &r.uses {
            let spec = r
                .spec(u, cfg.clone())
                .map_err(|e| Error::Usage(format!("{} line {}: {e}", manifest.display(), i + 1)))?;
            specs.push((u.index, spec));
        }
        runs.push(r);
    }
    specs.sort_by_key(|(i, _)| *i);
    Ok(Plan {
        header,
        runs,
        specs: specs.into_iter().map(|(_, s)| s).collect(),
    })
}

/// The config of planned run `r` in the plan `dir`, checked against its key.
///
/// # Errors
/// As [`read_plan`].
pub fn planned_config(dir: &Path, r: &PlannedRun) -> Result<RunConfig> {
    let file: PathBuf = dir.join(&r.dir).join(CONFIG_FILE);
    let text = std::fs::read_to_string(&file).map_err(|e| Error::io(&file, e))?;
    config_of(&text, &file, &r.key)
}

/// A planned run's config from its TOML `text` (read from `file`), checked against `key`.
///
/// # Errors
/// [`Error::Usage`] when the text is not a config or does not have this key.
pub fn config_of(text: &str, file: &Path, key: &str) -> Result<RunConfig> {
    let cfg = RunConfig::from_toml(text, file)?;
    let actual = config_key(&cfg.to_toml()?);
    if actual != key {
        return Err(Error::Usage(format!(
            "{}: its configuration's key is {actual}, the plan's is {key}: the config was \
             changed after planning; plan again (`reproduce --plan-only`)",
            file.display()
        )));
    }
    Ok(cfg)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::plan::{CONVERGE_PATIENCE, Selection, plan};

    struct Folder(PathBuf);
    impl Drop for Folder {
        fn drop(&mut self) {
            let _ = std::fs::remove_dir_all(&self.0);
        }
    }
    fn folder(name: &str) -> Folder {
        let p = std::env::temp_dir().join(format!("mts3-plan-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&p);
        Folder(p)
    }

    fn specs(budget: Budget) -> Vec<RunSpec> {
        let datasets = vec!["hydraulic-arm".to_string(), "payload-arm".to_string()];
        plan(&datasets, &Selection::default(), 2, budget, None).unwrap()
    }

    fn header(runs: &[PlannedRun]) -> PlanHeader {
        PlanHeader {
            budget: "quick".into(),
            seeds: 2,
            only: vec![],
            long_horizon: true,
            runs: runs.len(),
            expected_cost_s: runs.iter().map(|r| r.expected_cost_s).sum(),
        }
    }

    #[test]
    fn a_written_plan_reads_back_as_the_same_runs_in_the_same_order() {
        let dir = folder("roundtrip");
        let specs = specs(Budget::Quick);
        let runs = planned_runs(&specs, Budget::Quick, true, None).unwrap();
        // The runs two experiments share are one line with two uses.
        assert!(runs.len() < specs.len());
        assert!(runs.iter().any(|r| r.uses.len() > 1));
        write_plan(&dir.0, &header(&runs), &runs, &specs).unwrap();
        let back = read_plan(&dir.0).unwrap();
        assert_eq!(back.runs, runs);
        assert_eq!(back.specs.len(), specs.len());
        for (a, b) in specs.iter().zip(&back.specs) {
            assert_eq!(
                (a.relative_dir().unwrap(), &a.variant, a.experiment),
                (b.relative_dir().unwrap(), &b.variant, b.experiment)
            );
            assert_eq!(a.cfg, b.cfg);
        }
        // Every run folder's config is there, and is what `mts3 train --config` reads.
        for r in &runs {
            let cfg = planned_config(&dir.0, r).unwrap();
            assert_eq!(
                cfg.train.micro_batch_rows,
                crate::plan::PLAN_MICRO_BATCH_ROWS
            );
            assert_eq!(
                r.long_horizon,
                r.seed == 0 && r.uses.iter().any(|u| u.experiment == "models")
            );
        }
    }

    #[test]
    fn a_config_changed_after_planning_is_refused_with_its_key() {
        let dir = folder("edited");
        let specs = specs(Budget::Quick);
        let runs = planned_runs(&specs, Budget::Quick, true, None).unwrap();
        write_plan(&dir.0, &header(&runs), &runs, &specs).unwrap();
        let file = dir.0.join(&runs[0].dir).join(CONFIG_FILE);
        let text = std::fs::read_to_string(&file).unwrap();
        std::fs::write(&file, text.replace("lr = ", "lr = 1e-4\n# was ")).unwrap();
        let e = read_plan(&dir.0).unwrap_err().to_string();
        assert!(e.contains(&runs[0].key) && e.contains("plan again"), "{e}");
    }

    #[test]
    fn a_corrupt_manifest_line_is_named_by_file_and_line_and_nothing_is_written() {
        let dir = folder("corrupt");
        let specs = specs(Budget::Quick);
        let runs = planned_runs(&specs, Budget::Quick, true, None).unwrap();
        write_plan(&dir.0, &header(&runs), &runs, &specs).unwrap();
        let manifest = dir.0.join(MANIFEST_FILE);
        let text = std::fs::read_to_string(&manifest).unwrap();
        let mut lines: Vec<String> = text.lines().map(str::to_string).collect();
        lines[2] = lines[2].replace("\"uses\"", "\"usage\"");
        let bad = lines.join("\n") + "\n";
        std::fs::write(&manifest, &bad).unwrap();
        let e = read_plan(&dir.0).unwrap_err().to_string();
        assert!(e.contains("manifest.jsonl line 3"), "{e}");
        let experiment = text.replacen("\"experiment\":\"models\"", "\"experiment\":\"tables\"", 1);
        std::fs::write(&manifest, &experiment).unwrap();
        let e = read_plan(&dir.0).unwrap_err().to_string();
        assert!(
            e.contains("line 1") && e.contains("\"tables\" is not one of reproduce's"),
            "{e}"
        );
        // Reading refuses; it writes nothing.
        assert_eq!(std::fs::read_to_string(&manifest).unwrap(), experiment);
    }

    #[test]
    fn the_convergence_budget_caps_at_the_papers_epochs_with_patience() {
        for s in specs(Budget::Converge) {
            let full =
                crate::plan::base_config(&s.dataset, &s.kind, 0, Budget::Full, None).unwrap();
            assert_eq!(s.cfg.train.patience, CONVERGE_PATIENCE);
            assert_eq!(
                s.cfg.train.patience_fraction,
                crate::plan::CONVERGE_PATIENCE_FRACTION
            );
            assert_eq!(s.cfg.train.epochs, full.train.epochs);
        }
        for s in specs(Budget::Default) {
            assert_eq!(s.cfg.train.patience, 0);
            assert_eq!(s.cfg.train.patience_fraction, 0.0);
        }
        assert_eq!(Budget::parse("converge").unwrap(), Budget::Converge);
        let e = Budget::parse("forever").unwrap_err().to_string();
        assert!(e.contains("quick, default, full, converge"), "{e}");
    }

    #[test]
    fn the_cost_is_measured_where_an_earlier_run_trained() {
        let dir = folder("measured");
        let specs = specs(Budget::Quick);
        let first = planned_runs(&specs, Budget::Quick, true, None).unwrap();
        let run = dir.0.join(&first[0].dir);
        std::fs::create_dir_all(&run).unwrap();
        std::fs::write(
            run.join(METRICS_FILE),
            "epoch,train_nll,val_nll,elapsed_s\n0,1,1,2.000\n1,1,1,5.000\n",
        )
        .unwrap();
        let runs = planned_runs(&specs, Budget::Quick, true, Some(&dir.0)).unwrap();
        assert_eq!(runs[0].cost, "measured");
        assert_eq!(runs[0].epoch_seconds, 2.5);
        assert_eq!(runs[0].expected_cost_s, 2.5 * runs[0].epochs as f64);
        assert_eq!(runs[1].cost, "estimated");
    }
}
