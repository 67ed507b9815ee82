//! The named inputs and outputs of the two filter ops: the model ↔ filter contract.
//!
//! Each op's inputs and outputs are listed once, as an enum whose order is their position on
//! the tape ([`FastIn`], [`FastOut`], [`SlowIn`], [`SlowOut`]). The model builds the op from a
//! struct of named [`Var`]s ([`FastFilterInputs`], [`SlowFilterInputs`]) and reads its outputs
//! back as named pairs ([`FastFilterOutputs`], [`SlowFilterOutputs`]); `check`, `forward` and
//! `backward` address tensors through the enums. Adding an input means adding a variant: every
//! `match` over it (its name, its shape, the struct field it comes from) then fails to compile
//! until it is handled, and no position is counted by hand anywhere.

use mts3_nn::{OutVars, Var};

/// An optional trailing group of three inputs: a task belief per window (mean `K·B × 2m`,
/// covariance `K·B × 3m`) and the coupling transition `C` (`2m × 2m`) that brings it in.
#[derive(Debug, Clone, Copy)]
pub struct TaskInputs {
    /// Task belief means.
    pub mean: Var,
    /// Task belief covariances `[σu | σl | σs]`.
    pub cov: Var,
    /// The coupling transition `C`.
    pub c: Var,
}

/// Inputs of the fast filter op ([`crate::FastFilter`], docs/math.md §7).
#[derive(Debug, Clone, Copy)]
pub struct FastFilterInputs {
    /// Latent observations `w` (`T·B × m`).
    pub w: Var,
    /// Their variances `r` (`T·B × m`).
    pub r: Var,
    /// Control terms `b(a_t)` (`T·B × 2m`).
    pub control: Var,
    /// Transition `A` (`2m × 2m`).
    pub a: Var,
    /// Process noise `Q` after its positivity transform (`1 × 2m`).
    pub q: Var,
    /// Task beliefs of the level above, per window, and `C` (absent in the one-level model).
    pub task: Option<TaskInputs>,
}

/// Positions of the fast op's inputs; the optional task group comes last.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FastIn {
    /// `w`.
    W,
    /// `r`.
    R,
    /// `b(a)`.
    Control,
    /// `A`.
    A,
    /// `Q`.
    Q,
    /// Task means.
    TaskMean,
    /// Task covariances.
    TaskCov,
    /// `C`.
    C,
}

impl FastIn {
    /// Every input, in tape order.
    pub const ALL: [Self; 8] = [
        Self::W,
        Self::R,
        Self::Control,
        Self::A,
        Self::Q,
        Self::TaskMean,
        Self::TaskCov,
        Self::C,
    ];
    /// Tape position.
    pub fn at(self) -> usize {
        self as usize
    }
    /// Name in error messages.
    pub fn name(self) -> &'static str {
        match self {
            Self::W => "w",
            Self::R => "r",
            Self::Control => "control",
            Self::A => "A",
            Self::Q => "Q",
            Self::TaskMean => "task mean",
            Self::TaskCov => "task cov",
            Self::C => "C",
        }
    }
    /// Part of the optional task group.
    pub fn is_task(self) -> bool {
        matches!(self, Self::TaskMean | Self::TaskCov | Self::C)
    }
    /// How many inputs an op with or without a task takes.
    pub fn count(has_task: bool) -> usize {
        Self::ALL
            .iter()
            .filter(|i| has_task || !i.is_task())
            .count()
    }
}

impl FastFilterInputs {
    /// The inputs in tape order, for [`mts3_nn::Tape::custom`].
    pub fn to_vec(&self) -> Vec<Var> {
        FastIn::ALL
            .iter()
            .filter_map(|&i| match i {
                FastIn::W => Some(self.w),
                FastIn::R => Some(self.r),
                FastIn::Control => Some(self.control),
                FastIn::A => Some(self.a),
                FastIn::Q => Some(self.q),
                FastIn::TaskMean => self.task.map(|t| t.mean),
                FastIn::TaskCov => self.task.map(|t| t.cov),
                FastIn::C => self.task.map(|t| t.c),
            })
            .collect()
    }
}

/// Positions of the fast op's outputs (`T·B` rows each).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FastOut {
    /// Prior means (`2m`): the prediction of step `t + 1`.
    PriorMean,
    /// Prior covariances (`3m`).
    PriorCov,
    /// Posterior means (`2m`).
    PostMean,
    /// Posterior covariances (`3m`).
    PostCov,
}

impl FastOut {
    /// Every output, in tape order.
    pub const ALL: [Self; 4] = [
        Self::PriorMean,
        Self::PriorCov,
        Self::PostMean,
        Self::PostCov,
    ];
    /// Tape position.
    pub fn at(self) -> usize {
        self as usize
    }
    /// Columns for latent size `m`.
    pub fn cols(self, m: usize) -> usize {
        match self {
            Self::PriorMean | Self::PostMean => 2 * m,
            Self::PriorCov | Self::PostCov => 3 * m,
        }
    }
}

/// Outputs of the fast filter op, by name.
#[derive(Debug, Clone, Copy)]
pub struct FastFilterOutputs {
    /// Priors of every step (mean, covariance).
    pub prior: (Var, Var),
    /// Posteriors of every step (mean, covariance).
    pub post: (Var, Var),
}

impl From<OutVars> for FastFilterOutputs {
    fn from(o: OutVars) -> Self {
        let get = |j: FastOut| o.get(j.at());
        Self {
            prior: (get(FastOut::PriorMean), get(FastOut::PriorCov)),
            post: (get(FastOut::PostMean), get(FastOut::PostCov)),
        }
    }
}

/// The abstract-action group of the slow op's inputs: the elements `(α, ρ)` and `Y`. Absent
/// in the "no action abstraction" ablation (`ModelConfig::action_abstraction = false`).
#[derive(Debug, Clone, Copy)]
pub struct ActionInputs {
    /// Abstract-action elements `α` (`T·B × 2m`).
    pub alpha: Var,
    /// Their variances `ρ` (`T·B × 2m`).
    pub rho: Var,
    /// Action transition `Y` (`2m × 2m`).
    pub y: Var,
}

/// Inputs of the slow filter op of one level ([`crate::SlowFilter`], docs/math.md §8–§9).
#[derive(Debug, Clone, Copy)]
pub struct SlowFilterInputs {
    /// Abstract observations `β` (`T·B × m`, `2m` without memory).
    pub beta: Var,
    /// Their variances `ν` (like `β`).
    pub nu: Var,
    /// Task transition `X` (`2m × 2m`).
    pub x: Var,
    /// Task process noise `S` after its positivity transform (`1 × 2m`).
    pub s: Var,
    /// The abstract actions and `Y` (absent without action abstraction).
    pub action: Option<ActionInputs>,
    /// The upper level's task beliefs per upper window and the coupling `C` (below the top).
    pub upper: Option<TaskInputs>,
}

/// The slow op's inputs; the two optional groups (action, upper) come last, in that order.
/// Tape positions depend on which groups are present: [`SlowIn::at`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SlowIn {
    /// `β`.
    Beta,
    /// `ν`.
    Nu,
    /// `X`.
    X,
    /// `S`.
    S,
    /// `α`.
    Alpha,
    /// `ρ`.
    Rho,
    /// `Y`.
    Y,
    /// Upper task means.
    UpperMean,
    /// Upper task covariances.
    UpperCov,
    /// `C`.
    C,
}

impl SlowIn {
    /// Every input, in tape order.
    pub const ALL: [Self; 10] = [
        Self::Beta,
        Self::Nu,
        Self::X,
        Self::S,
        Self::Alpha,
        Self::Rho,
        Self::Y,
        Self::UpperMean,
        Self::UpperCov,
        Self::C,
    ];
    /// Whether the input is present in an op with or without the action and upper groups.
    pub fn present(self, has_action: bool, has_upper: bool) -> bool {
        (has_action || !self.is_action()) && (has_upper || !self.is_upper())
    }
    /// Tape position in an op with or without the action and upper groups (meaningful for a
    /// present input).
    pub fn at(self, has_action: bool, has_upper: bool) -> usize {
        Self::ALL
            .iter()
            .take_while(|&&i| i != self)
            .filter(|i| i.present(has_action, has_upper))
            .count()
    }
    /// Name in error messages.
    pub fn name(self) -> &'static str {
        match self {
            Self::Beta => "beta",
            Self::Nu => "nu",
            Self::Alpha => "alpha",
            Self::Rho => "rho",
            Self::X => "X",
            Self::Y => "Y",
            Self::S => "S",
            Self::UpperMean => "upper task mean",
            Self::UpperCov => "upper task cov",
            Self::C => "C",
        }
    }
    /// Part of the optional action group.
    pub fn is_action(self) -> bool {
        matches!(self, Self::Alpha | Self::Rho | Self::Y)
    }
    /// Part of the optional upper group.
    pub fn is_upper(self) -> bool {
        matches!(self, Self::UpperMean | Self::UpperCov | Self::C)
    }
    /// How many inputs an op with or without the action and upper groups takes.
    pub fn count(has_action: bool, has_upper: bool) -> usize {
        Self::ALL
            .iter()
            .filter(|i| i.present(has_action, has_upper))
            .count()
    }
}

impl SlowFilterInputs {
    /// The inputs in tape order, for [`mts3_nn::Tape::custom`].
    pub fn to_vec(&self) -> Vec<Var> {
        SlowIn::ALL
            .iter()
            .filter_map(|&i| match i {
                SlowIn::Beta => Some(self.beta),
                SlowIn::Nu => Some(self.nu),
                SlowIn::X => Some(self.x),
                SlowIn::S => Some(self.s),
                SlowIn::Alpha => self.action.map(|a| a.alpha),
                SlowIn::Rho => self.action.map(|a| a.rho),
                SlowIn::Y => self.action.map(|a| a.y),
                SlowIn::UpperMean => self.upper.map(|t| t.mean),
                SlowIn::UpperCov => self.upper.map(|t| t.cov),
                SlowIn::C => self.upper.map(|t| t.c),
            })
            .collect()
    }
}

/// Positions of the slow op's outputs (`K·B` rows each, `K = T/H`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SlowOut {
    /// Task prior means (`2m`).
    PriorMean,
    /// Task prior covariances (`3m`).
    PriorCov,
    /// Task posterior means (`2m`).
    PostMean,
    /// Task posterior covariances (`3m`).
    PostCov,
    /// Abstract action means (`2m`; row `k` drives the transition into window `k`; all zero
    /// without action abstraction).
    ActionMean,
    /// Abstract action variances (`2m`).
    ActionVar,
}

impl SlowOut {
    /// Every output, in tape order.
    pub const ALL: [Self; 6] = [
        Self::PriorMean,
        Self::PriorCov,
        Self::PostMean,
        Self::PostCov,
        Self::ActionMean,
        Self::ActionVar,
    ];
    /// Tape position.
    pub fn at(self) -> usize {
        self as usize
    }
    /// Columns for latent size `m`.
    pub fn cols(self, m: usize) -> usize {
        match self {
            Self::PriorCov | Self::PostCov => 3 * m,
            Self::PriorMean | Self::PostMean | Self::ActionMean | Self::ActionVar => 2 * m,
        }
    }
}

/// Outputs of the slow filter op, by name.
#[derive(Debug, Clone, Copy)]
pub struct SlowFilterOutputs {
    /// Task priors per window (mean, covariance).
    pub prior: (Var, Var),
    /// Task posteriors per window (mean, covariance).
    pub post: (Var, Var),
    /// Abstract actions per window (mean, variance).
    pub action: (Var, Var),
}

impl From<OutVars> for SlowFilterOutputs {
    fn from(o: OutVars) -> Self {
        let get = |j: SlowOut| o.get(j.at());
        Self {
            prior: (get(SlowOut::PriorMean), get(SlowOut::PriorCov)),
            post: (get(SlowOut::PostMean), get(SlowOut::PostCov)),
            action: (get(SlowOut::ActionMean), get(SlowOut::ActionVar)),
        }
    }
}
