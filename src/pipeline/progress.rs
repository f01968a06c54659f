//! Progress displays: one indicatif bar per stage, counting finished work (a state tracked,
//! a state solved), never started work; safe to tick from rayon threads.
//!
//! Bars are drawn on stderr only when it is a terminal and `--quiet` was not given, so logs
//! and CI output stay clean. With `--verbose`, each finished stage also prints one line
//! (count and wall time), terminal or not.

use indicatif::{MultiProgress, ProgressBar, ProgressDrawTarget, ProgressStyle};
use std::io::IsTerminal;
use std::time::{Duration, Instant};

/// How much the run says on stderr.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Verbosity {
    /// Nothing but errors and the final summary.
    Quiet,
    /// Progress bars on a terminal.
    Normal,
    /// Progress bars on a terminal and one line per finished stage.
    Verbose,
}

/// Whether bars are drawn: on a terminal, unless quiet.
fn shows(verbosity: Verbosity, stderr_is_terminal: bool) -> bool {
    verbosity != Verbosity::Quiet && stderr_is_terminal
}

/// The progress display of a run.
pub struct Progress {
    multi: MultiProgress,
    verbosity: Verbosity,
}

impl Progress {
    /// Bars on stderr if it is a terminal and the run is not quiet.
    pub fn new(verbosity: Verbosity) -> Progress {
        Progress::with_target(verbosity, shows(verbosity, std::io::stderr().is_terminal()))
    }

    fn with_target(verbosity: Verbosity, shown: bool) -> Progress {
        let target = if shown {
            ProgressDrawTarget::stderr()
        } else {
            ProgressDrawTarget::hidden()
        };
        Progress {
            multi: MultiProgress::with_draw_target(target),
            verbosity,
        }
    }

    /// Whether bars are drawn (stages with their own bars follow this).
    pub fn shows_bars(&self) -> bool {
        !self.multi.is_hidden()
    }

    /// A message for the person at the terminal: printed above the bars when they are
    /// shown, on stderr when verbose, dropped otherwise.
    pub fn message(&self, message: &str) {
        if !self.multi.is_hidden() {
            self.multi.suspend(|| eprintln!("{message}"));
        } else if self.verbosity == Verbosity::Verbose {
            eprintln!("{message}");
        }
    }

    /// A bar for a stage of `experiment` that has `total` items to finish.
    pub fn stage(&self, experiment: &str, stage: &str, total: u64) -> StageBar {
        let style =
            ProgressStyle::with_template("{prefix:>24} [{bar:40}] {pos}/{len} {per_sec} eta {eta}")
                .expect("the template is valid")
                .progress_chars("=> ");
        let bar = self
            .multi
            .add(ProgressBar::new(total).with_style(style))
            .with_prefix(format!("{experiment} {stage}"));
        StageBar {
            bar,
            label: format!("{experiment} {stage}"),
            start: Instant::now(),
            verbose: self.verbosity == Verbosity::Verbose,
        }
    }
}

/// The bar of one stage.
pub struct StageBar {
    bar: ProgressBar,
    label: String,
    start: Instant,
    verbose: bool,
}

impl StageBar {
    /// Count `n` more finished items.
    pub fn finished(&self, n: u64) {
        self.bar.inc(n);
    }

    /// Items finished so far.
    pub fn count(&self) -> u64 {
        self.bar.position()
    }

    pub fn is_hidden(&self) -> bool {
        self.bar.is_hidden()
    }

    /// Close the bar; returns the stage's wall time (and prints it when verbose).
    pub fn done(self) -> Duration {
        let elapsed = self.start.elapsed();
        self.bar.finish_and_clear();
        if self.verbose {
            eprintln!(
                "{}: {} finished in {:.2} s",
                self.label,
                self.bar.position(),
                elapsed.as_secs_f64()
            );
        }
        elapsed
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rayon::prelude::*;

    #[test]
    fn counts_finished_work_from_many_threads() {
        let p = Progress::with_target(Verbosity::Normal, false);
        let bar = p.stage("sample", "track", 1000);
        (0..1000).into_par_iter().for_each(|_| bar.finished(1));
        assert_eq!(bar.count(), 1000);
        assert!(bar.done() > Duration::ZERO);
    }

    #[test]
    fn hidden_when_quiet_or_not_a_terminal() {
        let quiet = Progress::new(Verbosity::Quiet);
        assert!(quiet.stage("e", "cdm", 3).is_hidden());
        // Under `cargo test` stderr is captured, not a terminal.
        if !std::io::stderr().is_terminal() {
            assert!(
                Progress::new(Verbosity::Verbose)
                    .stage("e", "cdm", 3)
                    .is_hidden()
            );
        }
        assert!(shows(Verbosity::Normal, true) && shows(Verbosity::Verbose, true));
        assert!(!shows(Verbosity::Quiet, true) && !shows(Verbosity::Normal, false));
    }
}
