//! What `cargo xtask reproduce` trains: the paper's experiments as a list of run
//! specifications ([`RunSpec`]), each an ordinary [`RunConfig`] built from the one preset table
//! (`mts3_train::presets::TABLE` and, per kind, [`ModelSpec::for_preset`] with the paper's
//! appendix-E values), then changed only where the experiment says so.
//!
//! | experiment | paper | datasets | runs |
//! |---|---|---|---|
//! | `models` | Table 1, Figure 3(a, b) | every simulator, the Schunk arm | every kind |
//! | `ablations` | Figure 3(c), §6.3 | [`ABLATION_DATASETS`] | no memory, no action abstraction, no imputation |
//! | `h-sweep` | Figure 4(a), appendix D | [`H_SWEEP_DATASETS`] | MTS3 at every H of [`H_SWEEP`] |
//! | `levels` | §3.4 | [`LEVELS_DATASET`] (the longest horizon) | 3 levels against 2 |
//! | `long-horizon` | — (not in the paper) | every simulator | the `models` runs, scored on 100 windows |
//!
//! A run's folder is keyed by its configuration (a hash of its `config.toml`): a run already
//! finished is scored again from its checkpoint instead of trained, an interrupted one resumes,
//! and two experiments that ask for the same configuration (MTS3 of `models` and the full model
//! of `ablations`) share one run.

use std::path::{Path, PathBuf};

use mts3_run::config::RunConfig;
use mts3_run::error::{Error, Result};
use mts3_run::network::{KINDS, ModelSpec, display_name};

/// How much is trained.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Budget {
    /// A pipeline check: small models, [`QUICK_EPOCHS`] epochs, few trajectories.
    Quick,
    /// The presets' paper-size models, [`default_epochs`] per run: all of it in about two hours
    /// on two cores.
    Default,
    /// The presets' paper-size models and the paper's epoch counts (the preset table's
    /// `epochs`), for a bigger machine.
    Full,
    /// The presets' paper-size models, each trained until its validation NLL has not improved
    /// for [`CONVERGE_PATIENCE`] epochs and [`CONVERGE_PATIENCE_FRACTION`] of the epochs
    /// trained, at most the paper's epochs (the preset table's): the
    /// budget the paper's claims are about, for a cluster. Each run records which rule ended it
    /// (`eval.json`, `training.stopped_by`).
    Converge,
}

impl Budget {
    /// Every budget, by [`name`](Self::name).
    pub const ALL: [Budget; 4] = [
        Budget::Quick,
        Budget::Default,
        Budget::Full,
        Budget::Converge,
    ];

    /// The budget's name on the command line (`--budget NAME`) and in a plan's manifest.
    pub fn name(self) -> &'static str {
        match self {
            Budget::Quick => "quick",
            Budget::Default => "default",
            Budget::Full => "full",
            Budget::Converge => "converge",
        }
    }

    /// The budget called `name`.
    ///
    /// # Errors
    /// [`Error::Usage`] naming the budgets there are.
    pub fn parse(name: &str) -> Result<Self> {
        Self::ALL
            .into_iter()
            .find(|b| b.name() == name)
            .ok_or_else(|| {
                Error::Usage(format!(
                    "--budget {name}: not a budget ({})",
                    Self::ALL.map(Budget::name).join(", ")
                ))
            })
    }
}

/// Patience of the convergence budget: epochs without a better validation NLL that end a run.
/// Twice the curriculum's stage (`curriculum_every`, 10 epochs), so that a run is not ended by
/// the plateau before the next masking stage.
pub const CONVERGE_PATIENCE: usize = 20;

/// The convergence budget's patience grows to this share of the epochs trained
/// (`[train] patience_fraction`): a run ends once its best epoch lies in the first half of its
/// epochs. The fixed 20 alone stopped all 24 runs trained longer on the Schunk arm and the
/// simulators, 23 before the best epoch the run reached later; this rule stops 2 of them
/// (docs/RESULTS.md, "A patience that grows with training").
pub const CONVERGE_PATIENCE_FRACTION: f64 = 0.5;

/// Rows per micro-batch of every planned run (`[train] micro_batch_rows`), fixed so that a run
/// gives the same numbers on machines whose L2 caches differ (the default is sized from the
/// detected cache, and the micro-batch split decides the order of the gradient sums): 2048
/// rows, about 4 sequences of the Schunk arm's 450 steps, which is what a 2 MiB L2 picks there
/// and faster than the 1 sequence a 512 KiB L2 picks (docs/PERFORMANCE.md, "Micro-batch size").
pub const PLAN_MICRO_BATCH_ROWS: usize = 2048;

/// The experiments, by the names `--only` accepts.
pub const EXPERIMENTS: &[&str] = &["models", "ablations", "h-sweep", "levels", "long-horizon"];

/// Datasets of the ablations (at least three, the cheapest simulators with a hidden task).
pub const ABLATION_DATASETS: &[&str] = &["payload-arm", "switching-lds", "wheeled-terrain"];
/// Datasets of the H sweep: the hydraulic arm and the wheeled robot, as the paper's Figure 4(a)
/// and appendix D.
pub const H_SWEEP_DATASETS: &[&str] = &["hydraulic-arm", "wheeled-terrain"];
/// Window lengths `H` of the sweep (steps of 10 ms): the paper's 2, 3, 5, 10, the preset's 30
/// and the large 75 and 150. All divide the sweep's context ([`H_SWEEP_CONTEXT`]) and `T`.
pub const H_SWEEP: &[usize] = &[2, 3, 5, 10, 30, 75, 150];
/// The sweep's observed context in steps, the same for every `H` (1.5 s): so every point of a
/// curve is scored on the same steps.
pub const H_SWEEP_CONTEXT: usize = 150;
/// The H values of the quick sweep.
const H_SWEEP_QUICK: &[usize] = &[5, 30, 75];
/// The dataset of `levels`: the simulator with the longest horizon (1200 steps).
pub const LEVELS_DATASET: &str = "hydraulic-arm";
/// The three-level strides of `levels`: §3.4's rule `H_i = (T^(1/N))^i` gives 11 and 122 for
/// `T = 1350`, `N = 3`; 15 and 135 are the nearest pair that divide each other, `T` and the
/// context of 150 steps.
pub const THREE_LEVEL_STRIDES: [usize; 2] = [15, 135];
/// Epochs of a quick run.
pub const QUICK_EPOCHS: usize = 2;

/// The experiment a run belongs to.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Experiment {
    /// Every model kind.
    Models,
    /// An MTS3 variant of §6.3.
    Ablation,
    /// MTS3 at one window length.
    HSweep,
    /// MTS3 with three levels.
    Levels,
}

impl Experiment {
    /// Every experiment that trains runs (`long-horizon` scores the models').
    pub const ALL: [Experiment; 4] = [
        Experiment::Models,
        Experiment::Ablation,
        Experiment::HSweep,
        Experiment::Levels,
    ];

    /// Its name in [`EXPERIMENTS`] (`--only`) and in a plan's manifest.
    pub fn name(self) -> &'static str {
        match self {
            Experiment::Models => "models",
            Experiment::Ablation => "ablations",
            Experiment::HSweep => "h-sweep",
            Experiment::Levels => "levels",
        }
    }

    /// The experiment called `name`.
    pub fn parse(name: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|e| e.name() == name)
    }
}

/// One run: a dataset, a labelled variant, a seed, and the complete configuration.
#[derive(Debug, Clone)]
pub struct RunSpec {
    /// Dataset (a preset's name).
    pub dataset: String,
    /// Which experiment asked for it.
    pub experiment: Experiment,
    /// Label in tables and legends: the kind's display name, the ablation or the window.
    pub variant: String,
    /// The model kind (`[model] kind`).
    pub kind: String,
    /// Window length `H` of the first slow level (0 for a kind without one).
    pub window: usize,
    /// The configuration, seed included.
    pub cfg: RunConfig,
}

impl RunSpec {
    /// The folder of this run under `out`: `DATASET/KIND-seedS-KEY`, `KEY` a hash of the
    /// whole configuration: runs of two experiments with the same configuration share it.
    pub fn dir(&self, out: &Path) -> Result<PathBuf> {
        Ok(out.join(self.relative_dir()?))
    }

    /// [`dir`](Self::dir) relative to the folder of the run folders.
    pub fn relative_dir(&self) -> Result<PathBuf> {
        Ok(Path::new(&self.dataset).join(format!(
            "{}-seed{}-{}",
            self.kind,
            self.cfg.train.seed,
            self.key()?
        )))
    }

    /// The key of the configuration: 16 hex digits of a hash of its `config.toml` text.
    pub fn key(&self) -> Result<String> {
        Ok(config_key(&self.cfg.to_toml()?))
    }

    /// Whether this run's long open loop is scored: the models of a simulator, seed 0 (a
    /// Transformer's costs about an epoch of its training; the seeds' spread is in the test
    /// split's tables), when the long-horizon experiment is selected (`long`).
    pub fn scores_long_horizon(&self, long: bool) -> bool {
        long && self.experiment == Experiment::Models
            && mts3_sim::SIMULATORS.contains(&self.dataset.as_str())
            && self.cfg.train.seed == 0
    }
}

/// The key of a configuration's TOML text ([`RunSpec::key`]).
pub fn config_key(toml: &str) -> String {
    format!("{:016x}", fnv1a(toml.as_bytes()))
}

/// `--only`, sorted into what it names: datasets, kinds (or ablation variants), experiments.
#[derive(Debug, Clone, Default)]
pub struct Selection {
    /// Dataset names (empty: all).
    pub datasets: Vec<String>,
    /// Model kinds (empty: all).
    pub kinds: Vec<String>,
    /// Experiments (empty: all).
    pub experiments: Vec<String>,
}

impl Selection {
    /// Sorts `words` (each a dataset, a kind or an experiment; commas split too).
    ///
    /// # Errors
    /// [`Error::Usage`] for a word that is none of them, listing what is known.
    pub fn parse(words: &[String], datasets: &[String]) -> Result<Self> {
        let mut s = Self::default();
        for w in words.iter().flat_map(|w| w.split(',')).map(str::trim) {
            if w.is_empty() {
                continue;
            }
            if datasets.iter().any(|d| d == w) {
                s.datasets.push(w.into());
            } else if KINDS.contains(&w) {
                s.kinds.push(w.into());
            } else if EXPERIMENTS.contains(&w) {
                s.experiments.push(w.into());
            } else {
                let schunk = if datasets.iter().any(|d| d == "schunk") {
                    ""
                } else {
                    " (the Schunk arm needs MTS3_SCHUNK_DIR)"
                };
                return Err(Error::Usage(format!(
                    "--only {w}: not a dataset ({}), a model kind ({}) or an experiment ({}){schunk}",
                    datasets.join(", "),
                    KINDS.join(", "),
                    EXPERIMENTS.join(", ")
                )));
            }
        }
        Ok(s)
    }

    /// Whether the selection includes this dataset, kind and experiment.
    pub fn includes(&self, dataset: &str, kind: &str, experiment: &str) -> bool {
        let has = |list: &[String], x: &str| list.is_empty() || list.iter().any(|l| l == x);
        has(&self.datasets, dataset) && has(&self.kinds, kind) && has(&self.experiments, experiment)
    }
}

/// Epochs of one run of the default budget for `kind`: 10 for MTS3 and the recurrent and Kalman
/// baselines, 1 for the two Transformers, whose epoch costs 10–60× MTS3's at the presets' sizes
/// (and which, at the presets' learning rate, were selected at epoch 0–2 of longer runs: see
/// docs/RESULTS.md, "All models at a fixed wall-clock budget"). Chosen from one measured epoch of
/// every kind on every dataset so that the whole default run takes about two hours on two cores
/// (docs/reproduce.md).
pub fn default_epochs(kind: &str) -> usize {
    if kind.ends_with("transformer") { 1 } else { 10 }
}

/// The configuration of `kind` on `dataset` for `seed` under `budget`, before any experiment
/// changes it. The Schunk arm reads `schunk_dir` with its fixed split.
pub fn base_config(
    dataset: &str,
    kind: &str,
    seed: u64,
    budget: Budget,
    schunk_dir: Option<&Path>,
) -> Result<RunConfig> {
    let data = if dataset == "schunk" {
        Some(
            schunk_dir
                .ok_or_else(|| Error::Usage("the Schunk arm needs MTS3_SCHUNK_DIR".into()))?
                .to_path_buf(),
        )
    } else {
        None
    };
    let mut cfg = RunConfig::from_preset_kind(dataset, data, kind)?;
    if dataset == "schunk" && cfg.data.schunk_split.is_none() {
        return Err(Error::Usage(format!(
            "the Schunk arm's split file {} is missing",
            mts3_data::schunk_split_file(schunk_dir.unwrap_or(Path::new(""))).display()
        )));
    }
    let preset_epochs = cfg.train.epochs;
    cfg.train.epochs = match budget {
        Budget::Quick => QUICK_EPOCHS,
        Budget::Default => default_epochs(kind),
        Budget::Full | Budget::Converge => preset_epochs,
    };
    if budget == Budget::Quick {
        shrink(&mut cfg);
    }
    // About five bins over the horizon, each a whole number of windows.
    let h = cfg.model.window().max(1);
    let horizon = cfg
        .data
        .seq_len
        .saturating_sub(cfg.train.context_windows * h);
    cfg.eval.bin_width = (horizon.div_ceil(5)).div_ceil(h).max(1) * h;
    cfg.train.seed = seed;
    cfg.train.time_budget_s = 0.0;
    // The paper's models are what the experiments reproduce (a run's default keeps MTS3's, the
    // RKN's and HiP-RSSM's transitions stable); the `models` experiment trains stable MTS3
    // beside the paper's, and the H sweep and the levels run on stable MTS3 ([`STABLE`]).
    if let Some(stable) = cfg.model.stable_transitions_mut() {
        *stable = false;
    }
    (cfg.train.patience, cfg.train.patience_fraction) = if budget == Budget::Converge {
        (CONVERGE_PATIENCE, CONVERGE_PATIENCE_FRACTION)
    } else {
        (0, 0.0)
    };
    cfg.train.micro_batch_rows = PLAN_MICRO_BATCH_ROWS;
    cfg.name = dataset.to_string();
    Ok(cfg)
}

/// Small models and data for `--quick`: every hidden width and latent size cut, 24
/// trajectories of a simulator, batches of 16.
fn shrink(cfg: &mut RunConfig) {
    match &mut cfg.model {
        ModelSpec::Mts3(m) => {
            m.latent = m.latent.min(8);
            m.encoder_hidden = 32;
            m.control_hidden = 32;
            m.abstract_hidden = 32;
            m.decoder_hidden = 32;
        }
        ModelSpec::Lstm(m) | ModelSpec::Gru(m) => {
            m.encoder_hidden = 32;
            m.latent_obs = 8;
            m.latent_state = 16;
            m.decoder_hidden = 32;
        }
        ModelSpec::Rkn(m) => {
            m.latent = 8;
            m.bases = 4;
            m.encoder_hidden = 32;
            m.control_hidden = 32;
            m.decoder_hidden = 32;
        }
        ModelSpec::HipRssm(m) => {
            m.latent = 8;
            m.bases = 4;
            m.encoder_hidden = 32;
        }
        ModelSpec::ArTransformer(m) => {
            m.embed = 16;
            m.layers = 1;
            m.heads = 2;
            m.ff_hidden = 32;
        }
        ModelSpec::MultiTransformer(m) => {
            m.embed = 16;
            m.encoder_layers = 1;
            m.decoder_layers = 1;
            m.heads = 2;
            m.ff_hidden = 32;
            m.head_hidden = 32;
        }
    }
    if cfg.data.simulator.is_some() {
        cfg.data.trajectories = cfg.data.trajectories.min(24);
    }
    cfg.train.batch_size = cfg.train.batch_size.min(16);
}

/// A config key and its value: `(section, key, value)`.
pub type Key = (&'static str, &'static str, Value);

/// The ablations of §6.3: label and the config keys that make the variant, as a user would
/// write them (`section.key = value`).
pub const ABLATIONS: &[(&str, &[Key])] = &[
    ("no memory", &[("model", "memory", Value::Bool(false))]),
    (
        "no action abstraction",
        &[("model", "action_abstraction", Value::Bool(false))],
    ),
    (
        "no imputation",
        &[
            ("train", "step_observed", Value::Float(1.0)),
            ("train", "curriculum_start", Value::Float(0.0)),
            ("train", "curriculum_increment", Value::Float(0.0)),
            ("train", "curriculum_max", Value::Float(0.0)),
        ],
    ),
];

/// The keys of MTS3 with stable transitions (a run's default): a row of the `models`
/// experiment, and the model of the H sweep and of the levels.
pub const STABLE: &[Key] = &[("model", "stable_transitions", Value::Bool(true))];
/// Its label.
pub const STABLE_LABEL: &str = "MTS3 (stable)";
/// The label of the paper's MTS3 (`stable_transitions = false`) in the `models` experiment.
pub const PAPER_LABEL: &str = "MTS3 (paper)";

/// A config value of [`ABLATIONS`].
#[derive(Debug, Clone, Copy)]
pub enum Value {
    /// A boolean.
    Bool(bool),
    /// A float.
    Float(f64),
}

/// `cfg` with `keys` set, through its TOML text: the same path as a user's config file, so a
/// key the model does not know is refused by name.
pub fn with_keys(cfg: &RunConfig, keys: &[Key]) -> Result<RunConfig> {
    let text = cfg.to_toml()?;
    let mut table: toml::Table = text
        .parse()
        .map_err(|e: toml::de::Error| Error::Usage(e.to_string()))?;
    for (section, key, value) in keys {
        let sec = table
            .entry(section.to_string())
            .or_insert_with(|| toml::Value::Table(toml::Table::new()))
            .as_table_mut()
            .ok_or_else(|| Error::Usage(format!("[{section}] is not a table")))?;
        let v = match value {
            Value::Bool(b) => toml::Value::Boolean(*b),
            Value::Float(f) => toml::Value::Float(*f),
        };
        sec.insert(key.to_string(), v);
    }
    let text = toml::to_string(&table).map_err(|e| Error::Usage(e.to_string()))?;
    RunConfig::from_toml(&text, Path::new("<reproduce>"))
}

/// Every run of the selected experiments, in the order they are trained: the models of each
/// dataset (the long-horizon experiment scores those), the ablations, the H sweep, the levels.
pub fn plan(
    datasets: &[String],
    sel: &Selection,
    seeds: usize,
    budget: Budget,
    schunk_dir: Option<&Path>,
) -> Result<Vec<RunSpec>> {
    let mut runs = Vec::new();
    let seeds = 0..seeds as u64;
    for dataset in datasets {
        // The long-horizon experiment scores the models' runs on the simulators.
        let long = mts3_sim::SIMULATORS.contains(&dataset.as_str());
        for kind in KINDS {
            let wanted = sel.includes(dataset, kind, "models")
                || (long && sel.includes(dataset, kind, "long-horizon"));
            if !wanted {
                continue;
            }
            for seed in seeds.clone() {
                let cfg = base_config(dataset, kind, seed, budget, schunk_dir)?;
                let label = if *kind == "mts3" {
                    PAPER_LABEL
                } else {
                    display_name(kind)
                };
                runs.push(spec(dataset, Experiment::Models, label, kind, cfg));
            }
            // MTS3 with its transitions kept stable (`[model] stable_transitions = true`, a run's
            // default, not the paper's): the measured fix of the long open loops
            // (docs/RESULTS.md), next to the paper's MTS3.
            if *kind == "mts3" {
                for seed in seeds.clone() {
                    let base = base_config(dataset, kind, seed, budget, schunk_dir)?;
                    let cfg = with_keys(&base, STABLE)?;
                    runs.push(spec(dataset, Experiment::Models, STABLE_LABEL, kind, cfg));
                }
            }
        }
    }
    let full: &[(&str, &[Key])] = &[("MTS3", &[])];
    for dataset in datasets
        .iter()
        .filter(|d| ABLATION_DATASETS.contains(&d.as_str()))
    {
        if !sel.includes(dataset, "mts3", "ablations") {
            continue;
        }
        // The full model first: the same configuration, so the same run, as the models' MTS3.
        for (label, keys) in full.iter().chain(ABLATIONS) {
            for seed in seeds.clone() {
                let base = base_config(dataset, "mts3", seed, budget, schunk_dir)?;
                let cfg = with_keys(&base, keys)?;
                runs.push(spec(dataset, Experiment::Ablation, label, "mts3", cfg));
            }
        }
    }
    let sweep = if budget == Budget::Quick {
        H_SWEEP_QUICK
    } else {
        H_SWEEP
    };
    for dataset in datasets
        .iter()
        .filter(|d| H_SWEEP_DATASETS.contains(&d.as_str()))
    {
        if !sel.includes(dataset, "mts3", "h-sweep") {
            continue;
        }
        for &h in sweep {
            for seed in seeds.clone() {
                let base = base_config(dataset, "mts3", seed, budget, schunk_dir)?;
                let mut cfg = with_keys(&base, STABLE)?;
                set_strides(&mut cfg, &[h], H_SWEEP_CONTEXT)?;
                runs.push(spec(
                    dataset,
                    Experiment::HSweep,
                    &format!("H = {h}"),
                    "mts3",
                    cfg,
                ));
            }
        }
    }
    if datasets.iter().any(|d| d == LEVELS_DATASET)
        && sel.includes(LEVELS_DATASET, "mts3", "levels")
    {
        for seed in seeds.clone() {
            let base = base_config(LEVELS_DATASET, "mts3", seed, budget, schunk_dir)?;
            let two = with_keys(&base, STABLE)?;
            let mut three = two.clone();
            let context = two.train.context_windows * two.model.window();
            set_strides(&mut three, &THREE_LEVEL_STRIDES, context)?;
            runs.push(spec(
                LEVELS_DATASET,
                Experiment::Levels,
                "2 levels",
                "mts3",
                two,
            ));
            runs.push(spec(
                LEVELS_DATASET,
                Experiment::Levels,
                "3 levels",
                "mts3",
                three,
            ));
        }
    }
    for r in &runs {
        r.cfg.validate(Path::new(""))?;
    }
    Ok(runs)
}

fn spec(
    dataset: &str,
    experiment: Experiment,
    variant: &str,
    kind: &str,
    cfg: RunConfig,
) -> RunSpec {
    RunSpec {
        dataset: dataset.to_string(),
        experiment,
        variant: variant.to_string(),
        kind: kind.to_string(),
        window: cfg.model.window(),
        cfg,
    }
}

/// MTS3 with slow levels of `strides`, observing `context` steps in validation and test (a
/// multiple of the first stride, so every window length is scored on the same steps).
fn set_strides(cfg: &mut RunConfig, strides: &[usize], context: usize) -> Result<()> {
    let h = strides[0];
    if context % h != 0 {
        return Err(Error::Usage(format!(
            "a context of {context} steps is not a multiple of H = {h}"
        )));
    }
    let m = cfg.mts3_mut()?;
    m.strides = strides.to_vec();
    m.tbptt = h;
    cfg.train.context_windows = context / h;
    Ok(())
}

/// FNV-1a, 64 bits: a stable key of a configuration's text (not for security).
fn fnv1a(bytes: &[u8]) -> u64 {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for b in bytes {
        h ^= u64::from(*b);
        h = h.wrapping_mul(0x0000_0100_0000_01b3);
    }
    h
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sims() -> Vec<String> {
        mts3_sim::SIMULATORS.iter().map(|s| s.to_string()).collect()
    }

    #[test]
    fn only_sorts_words_and_refuses_unknown_ones() {
        let s = Selection::parse(&["maze2d,gru".into(), "ablations".into()], &sims()).unwrap();
        assert_eq!(s.datasets, ["maze2d"]);
        assert_eq!(s.kinds, ["gru"]);
        assert_eq!(s.experiments, ["ablations"]);
        let e = Selection::parse(&["maze".into()], &sims())
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("--only maze") && e.contains("MTS3_SCHUNK_DIR"),
            "{e}"
        );
    }

    #[test]
    fn the_plan_has_every_experiment_and_keys_differ() {
        let runs = plan(&sims(), &Selection::default(), 3, Budget::Default, None).unwrap();
        let count = |e: Experiment| runs.iter().filter(|r| r.experiment == e).count();
        assert_eq!(count(Experiment::Models), 5 * (KINDS.len() + 1) * 3);
        assert_eq!(count(Experiment::Ablation), 3 * (1 + ABLATIONS.len()) * 3);
        assert_eq!(count(Experiment::HSweep), 2 * H_SWEEP.len() * 3);
        assert_eq!(count(Experiment::Levels), 2 * 3);
        let out = Path::new("o");
        let mut dirs: Vec<PathBuf> = runs.iter().map(|r| r.dir(out).unwrap()).collect();
        let n = dirs.len();
        dirs.sort();
        dirs.dedup();
        // Shared with the models' MTS3 runs: the ablations' full model (3 datasets), the two
        // levels and the H sweep's H = 30 on the hydraulic arm (same context), 3 seeds each.
        assert_eq!(dirs.len(), n - 5 * 3, "only the shared runs share a folder");
        // Every point of the sweep observes the same 150 steps.
        for r in runs.iter().filter(|r| r.experiment == Experiment::HSweep) {
            assert_eq!(r.cfg.train.context_windows * r.window, H_SWEEP_CONTEXT);
        }
    }

    #[test]
    fn ablation_keys_reach_the_config() {
        let base = base_config("payload-arm", "mts3", 0, Budget::Quick, None).unwrap();
        let c = with_keys(&base, ABLATIONS[2].1).unwrap();
        assert_eq!(c.train.step_observed, 1.0);
        assert_eq!(c.train.curriculum_max, 0.0);
        assert_eq!(c.model, base.model);
    }
}
