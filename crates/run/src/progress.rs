//! What a training run tells its user while it runs, through a [`Progress`] the caller chooses:
//! the program draws a progress bar, a library user logs or calls back (the Python package
//! passes each epoch to a callable), a test stays quiet.
//!
//! The run says at its start what it trains on and what will end it (notes), then reports
//! every epoch. Nothing here prints unless the chosen [`Progress`] does.

use std::fmt;
use std::sync::Arc;

use mts3_train::EpochLog;
use mts3_train::duration_words;

/// One finished epoch, with what is known of the rest of the run.
#[derive(Debug, Clone, Copy)]
pub struct EpochProgress<'a> {
    /// The epoch's losses and its training time so far (all parts of a resumed run together).
    pub log: &'a EpochLog,
    /// Epochs finished in all, this one included.
    pub epochs_done: usize,
    /// `[train] epochs`, `None` when training runs until the time budget or early stopping.
    pub epoch_limit: Option<usize>,
    /// `[train] time_budget_s`, `None` without a budget.
    pub time_budget_s: Option<f64>,
    /// Seconds of this session (since this process started or resumed the run).
    pub session_s: f64,
    /// Epochs of this session.
    pub session_epochs: usize,
    /// Whether this epoch has the best validation NLL so far (its model is now the run's
    /// checkpoint).
    pub is_best: bool,
    /// Whether training ends after this epoch.
    pub is_last: bool,
    /// Whether the run lowers its learning rate on plateaus (`[train] lr_decay`): then the
    /// line shows the epoch's rate.
    pub lr_decays: bool,
}

impl EpochProgress<'_> {
    /// Estimated epochs in all when training ends: the epoch limit, or where the time budget
    /// will stop it at this session's pace (whichever comes first); `None` with neither.
    pub fn expected_epochs(&self) -> Option<usize> {
        let by_time = self.time_budget_s.map(|budget| {
            let per_epoch = self.session_s / self.session_epochs.max(1) as f64;
            let left = (budget - self.log.elapsed_s).max(0.0);
            self.epochs_done + (left / per_epoch.max(1e-9)).ceil() as usize
        });
        match (self.epoch_limit, by_time) {
            (Some(e), Some(t)) => Some(e.min(t)),
            (e, t) => e.or(t),
        }
    }

    /// Seconds of the budget left, `None` without one.
    pub fn budget_left_s(&self) -> Option<f64> {
        self.time_budget_s
            .map(|budget| (budget - self.log.elapsed_s).max(0.0))
    }

    /// One line: `epoch 12/100  loss … val NLL …  35.2 s`, with the budget left under a time
    /// budget (`epoch 12  … 4 min left of 10 min`) and the learning rate under a decay
    /// (`… lr 7.5e-4  35.2 s`).
    pub fn line(&self) -> String {
        let of = match self.epoch_limit {
            Some(e) => format!("/{e}"),
            None => String::new(),
        };
        let budget = match (self.time_budget_s, self.budget_left_s()) {
            (Some(b), Some(left)) => {
                format!("  {} left of {}", duration_words(left), duration_words(b))
            }
            _ => String::new(),
        };
        let lr = if self.lr_decays {
            format!("  lr {:.2e}", self.log.lr)
        } else {
            String::new()
        };
        format!(
            "epoch {}{of}  loss {:.4}  val NLL {:.4}{lr}  {:.1} s{budget}{}",
            self.log.epoch + 1,
            self.log.train_nll,
            self.log.val_nll,
            self.log.elapsed_s,
            if self.is_best { "  (best)" } else { "" }
        )
    }
}

/// Receives what a run reports. Every method has a default; [`Progress::note`]'s prints the
/// line to standard error, the others do nothing.
pub trait Progress: Send + Sync {
    /// A line about the run for its user: the data and its split, the protocol, what ends
    /// training, a warning (then starting with `warning: `).
    fn note(&self, line: &str) {
        eprintln!("{line}");
    }

    /// Training starts after `epochs_done` epochs (0, or those of the run resumed).
    fn start(&self, epochs_done: usize, epoch_limit: Option<usize>) {
        let _ = (epochs_done, epoch_limit);
    }

    /// An epoch has finished (its state and metrics are on disk).
    fn epoch(&self, epoch: &EpochProgress<'_>) {
        let _ = epoch;
    }

    /// Training has ended; scoring and plots follow.
    fn finish(&self) {}

    /// Whether the run should stop before its next epoch, leaving a resumable run (as
    /// [`crate::run::RunOptions::stop_after`] does): the Python package answers `true` after a
    /// Ctrl-C, or after its callback raised, seen at the end of an epoch.
    fn stop_requested(&self) -> bool {
        false
    }
}

/// Reports nothing, not even notes (tests, benchmarks, a caller that prints its own summary).
#[derive(Debug, Clone, Copy, Default)]
pub struct Silent;

impl Progress for Silent {
    fn note(&self, _line: &str) {}
}

/// Notes and warnings on standard error, and no epoch lines: what a run does without a
/// [`Progress`] of its caller's.
#[derive(Debug, Clone, Copy, Default)]
pub struct NotesOnly;

impl Progress for NotesOnly {}

/// Notes, and a line on standard error every `every` epochs and at the last (for logs and
/// pipes, where a progress bar would be noise).
#[derive(Debug, Clone, Copy)]
pub struct EpochLines {
    /// Epochs between lines.
    pub every: usize,
}

impl Default for EpochLines {
    fn default() -> Self {
        Self { every: 10 }
    }
}

impl Progress for EpochLines {
    fn epoch(&self, e: &EpochProgress<'_>) {
        if e.log.epoch % self.every.max(1) == 0 || e.is_last {
            eprintln!("{}", e.line());
        }
    }
}

/// A shared [`Progress`], as [`crate::run::RunOptions`] holds it.
#[derive(Clone)]
pub struct ProgressHandle(pub Arc<dyn Progress>);

impl ProgressHandle {
    /// A handle of `p`.
    pub fn new(p: impl Progress + 'static) -> Self {
        Self(Arc::new(p))
    }
}

impl Default for ProgressHandle {
    fn default() -> Self {
        Self::new(NotesOnly)
    }
}

impl fmt::Debug for ProgressHandle {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str("ProgressHandle(..)")
    }
}

impl std::ops::Deref for ProgressHandle {
    type Target = dyn Progress;

    fn deref(&self) -> &Self::Target {
        &*self.0
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The line shows the epoch's learning rate under a decay only.
    #[test]
    fn the_line_shows_the_learning_rate_under_a_decay_only() {
        let log = EpochLog {
            epoch: 11,
            train_nll: -1.5,
            val_nll: -2.25,
            val_coverage_90: 0.9,
            elapsed_s: 35.2,
            grad_norm_mean: 1.0,
            grad_norm_max: 2.0,
            clipped: 0.0,
            lr: 7.5e-4,
        };
        let mut p = EpochProgress {
            log: &log,
            epochs_done: 12,
            epoch_limit: Some(100),
            time_budget_s: None,
            session_s: 35.2,
            session_epochs: 12,
            is_best: true,
            is_last: false,
            lr_decays: false,
        };
        assert_eq!(
            p.line(),
            "epoch 12/100  loss -1.5000  val NLL -2.2500  35.2 s  (best)"
        );
        p.lr_decays = true;
        assert_eq!(
            p.line(),
            "epoch 12/100  loss -1.5000  val NLL -2.2500  lr 7.50e-4  35.2 s  (best)"
        );
    }
}
