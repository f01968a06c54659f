//! The oedometric test with its lateral walls held fixed in CDM (`cdm.fixed_walls`), as for an
//! oedometer whose lateral walls have no stress sensor: the vertical loads alone set the
//! forces, and the lateral stress is inferred (the CDM Weber sigma_xx) instead of given.
//! Scored against the same CDM with the lateral stress given, both on the test's own tracked
//! grains, so the table tells what losing the lateral measurement costs.

use super::Run;
use super::page::method;
use super::thresholds::cdm_variant;
use crate::config::{Campaign, WarmStart};
use crate::frame::WallSide;
use crate::io::tables::{MachineRow, read_csv};
use crate::report::states::StateRow;
use crate::score::ScoreSummary;
use crate::validate::{Check, Limit, number};
use std::fmt::Write as _;

/// One state's lateral stress: the CDM Weber sigma_xx, its spread over the uncertainty members
/// (where the variant has members), the estimate from the measured overlaps and its standard
/// deviation (where the lateral walls are fixed) and the machine's, Pa.
struct Lateral {
    inferred: f64,
    spread: Option<f64>,
    overlaps: Option<f64>,
    overlaps_sd: Option<f64>,
    given: f64,
}

impl Lateral {
    fn relative_error(&self) -> f64 {
        (self.inferred - self.given).abs() / self.given.abs()
    }
}

/// Mean and largest of `e` (0 for none).
fn mean_largest(e: &[f64]) -> (f64, f64) {
    let mean = e.iter().sum::<f64>() / e.len().max(1) as f64;
    (mean, e.iter().copied().fold(0.0, f64::max))
}

/// One variant's score and its states' inferred against measured sigma_xx.
pub(super) struct Variant {
    score: ScoreSummary,
    lateral: Vec<Lateral>,
    /// States whose CDM solve converged.
    converged: usize,
}

impl Variant {
    /// Mean and largest relative error of the inferred sigma_xx against the machine's.
    fn lateral_error(&self) -> (f64, f64) {
        let e: Vec<f64> = self.lateral.iter().map(Lateral::relative_error).collect();
        mean_largest(&e)
    }

    /// The overlaps' sigma_xx: mean and largest relative error against the machine's, and the
    /// median over the states of its error over its standard deviation; None where a state
    /// has no estimate (or no sd).
    fn overlaps_error(&self) -> Option<(f64, f64, f64)> {
        let relative: Option<Vec<f64>> = self
            .lateral
            .iter()
            .map(|l| Some((l.overlaps? - l.given).abs() / l.given.abs()))
            .collect();
        let over: Option<Vec<f64>> = self
            .lateral
            .iter()
            .map(|l| Some((l.overlaps? - l.given).abs() / l.overlaps_sd?))
            .collect();
        let (mean, largest) = mean_largest(&relative?);
        Some((mean, largest, median(over?)?))
    }

    /// Medians over the states of the inferred sigma_xx's spread over the machine's and of
    /// its error over its spread; None without members.
    fn lateral_spread(&self) -> Option<(f64, f64)> {
        let relative: Option<Vec<f64>> = self
            .lateral
            .iter()
            .map(|l| Some(l.spread? / l.given.abs()))
            .collect();
        let over: Option<Vec<f64>> = self
            .lateral
            .iter()
            .map(|l| Some((l.inferred - l.given).abs() / l.spread?))
            .collect();
        Some((median(relative?)?, median(over?)?))
    }
}

/// The median of `v` (the upper one of an even count); None if empty.
fn median(mut v: Vec<f64>) -> Option<f64> {
    v.sort_by(f64::total_cmp);
    v.get(v.len() / 2).copied()
}

/// Uncertainty members of the default fixed-walls run (`cdm.uncertainty_runs`): the spread
/// of its inferred sigma_xx, against that sigma_xx's actual error.
const MEMBERS: usize = 8;

/// The study's runs: (name, start, lateral walls fixed, uncertainty members).
const VARIANTS: [(&str, WarmStart, bool, usize); 4] = [
    (
        "loaded by the measured sigma_xx, overlap start (default)",
        WarmStart::Overlaps,
        false,
        0,
    ),
    (
        "fixed, sigma_xx inferred, overlap start (default)",
        WarmStart::Overlaps,
        true,
        MEMBERS,
    ),
    (
        "fixed, sigma_xx inferred, zero start",
        WarmStart::Zero,
        true,
        0,
    ),
    (
        "fixed, sigma_xx inferred, compatible start",
        WarmStart::Compatible,
        true,
        0,
    ),
];

/// The runs of [`VARIANTS`], in order.
pub(super) fn fixed_walls_study(
    campaign: &Campaign,
    oedometric: &Run,
) -> anyhow::Result<Vec<Variant>> {
    let grains = oedometric.results.join("grains.csv");
    // the machine's sigma_xx, which states.csv leaves empty where the lateral walls are fixed
    let machine: Vec<MachineRow> = read_csv(&oedometric.scene.join("machine.csv"))?;
    let run = |&(_, start, fixed, members): &(&str, WarmStart, bool, usize)| {
        let suffix = format!(
            "lateral_{}_{start:?}",
            if fixed { "fixed" } else { "given" }
        );
        let (score, results) = cdm_variant(campaign, oedometric, &suffix, grains.clone(), |e| {
            e.cdm.warm_start = start;
            e.cdm.uncertainty_runs = members;
            if fixed {
                e.cdm.fixed_walls = vec![WallSide::Left, WallSide::Right];
            }
        })?;
        let states: Vec<StateRow> = read_csv(&results.join("states.csv"))?;
        let lateral = states
            .iter()
            .map(|s| Lateral {
                inferred: s.sigma_xx_cdm_pa.unwrap_or(f64::NAN),
                spread: s.sigma_xx_cdm_spread_pa,
                overlaps: s.sigma_xx_overlaps_pa,
                overlaps_sd: s.sigma_xx_overlaps_sd_pa,
                given: machine.get(s.state).map_or(f64::NAN, |m| m.sigma_xx_pa),
            })
            .collect();
        let converged = states
            .iter()
            .filter(|s| s.cdm_converged == Some(true))
            .count();
        anyhow::Ok(Variant {
            score,
            lateral,
            converged,
        })
    };
    VARIANTS.iter().map(run).collect()
}

/// The study's paragraph, table and checks.
pub(super) fn fixed_walls_table(md: &mut String, checks: &mut Vec<Check>, study: &[Variant]) {
    let _ = write!(
        md,
        "### Lateral walls without a stress sensor\n\n\
         CDM alone on the oedometric test's tracked grains (its `grains.csv` as input), once \
         loaded by all four measured wall stresses and once with the lateral walls held fixed \
         (`cdm.fixed_walls = [\"left\", \"right\"]`), as for an oedometer whose lateral walls \
         carry no sensor: the vertical loads alone set the forces, and the lateral stress is \
         inferred (the Weber sigma_xx of the CDM forces) instead of given. The static admissible \
         set alone does not fix the lateral stress: which solution the solver returns does, \
         and so the start (rows 2-4). The default fixed-walls run also solves each state \
         {MEMBERS} more times on geometry re-drawn within its measurement error \
         (`cdm.uncertainty_runs`), whose spread of the inferred sigma_xx goes to states.csv \
         (`sigma_xx_cdm_spread_pa`): a user's error bar, set here against the actual error \
         (over 1 the error is larger than the spread says; the spread samples the geometry's \
         error, not the choice among admissible solutions). Where the lateral walls are \
         fixed, states.csv also gives sigma_xx from the measured overlaps \
         (`sigma_xx_overlaps_pa`, `mechanics::overlap_stress`: the overlaps' ratio of the two \
         axes' normal parts, scaled on the loaded axis, plus CDM's tangential part) with its \
         standard deviation from the gap noise (`sigma_xx_overlaps_sd_pa`).\n\n\
         | lateral walls | CDM r_n | CDM r_t | mean normalised fn error | sigma_xx inferred: mean / largest relative error over the states | its spread over the machine's / error over spread (medians over the states) | sigma_xx from the overlaps: mean / largest relative error / error over its sd (median) | states converged |\n|---|---|---|---|---|---|---|---|\n"
    );
    let show = |x: Option<f64>| x.map_or("-".into(), |v| format!("{v:.4}"));
    for (&(name, _, inferred, _), v) in VARIANTS.iter().zip(study) {
        let Some(m) = method(&v.score, "cdm") else {
            continue;
        };
        let lateral = if inferred {
            let (mean, largest) = v.lateral_error();
            format!("{} / {}", number(mean), number(largest))
        } else {
            "(given)".into()
        };
        let spread = v.lateral_spread().map_or("-".into(), |(s, over)| {
            format!("{} / {}", number(s), number(over))
        });
        let overlaps = v
            .overlaps_error()
            .map_or("-".into(), |(mean, largest, over)| {
                format!("{} / {} / {}", number(mean), number(largest), number(over))
            });
        let _ = writeln!(
            md,
            "| {name} | {} | {} | {} | {lateral} | {spread} | {overlaps} | {} of {} |",
            show(m.r_fn),
            show(m.r_ft),
            show(m.fn_error_mean),
            v.converged,
            v.lateral.len()
        );
    }
    md.push('\n');
    fixed_walls_checks(checks, study);
}

/// The study's checks: r_n lost and the inferred sigma_xx's error, against the lateral stress
/// given, and that error over its spread; the overlaps' sigma_xx's error and its error over
/// its sd.
fn fixed_walls_checks(checks: &mut Vec<Check>, study: &[Variant]) {
    let r_n = |v: &Variant| {
        method(&v.score, "cdm")
            .and_then(|m| m.r_fn)
            .unwrap_or(f64::NAN)
    };
    checks.push(Check::required(
        "oedometric, lateral walls fixed: CDM r_n lost against the lateral stress given",
        study.first().map_or(f64::NAN, r_n) - study.get(1).map_or(f64::NAN, r_n),
        Limit::AtMost(0.02),
    ));
    checks.push(Check::required(
        "oedometric, lateral walls fixed: inferred sigma_xx against the machine's, mean relative \
         error",
        study.get(1).map_or(f64::NAN, |v| v.lateral_error().0),
        Limit::AtMost(0.1),
    ));
    checks.push(Check::target(
        "oedometric, lateral walls fixed: inferred sigma_xx error over its spread (states.csv), \
         median over the states",
        study
            .get(1)
            .and_then(Variant::lateral_spread)
            .map_or(f64::NAN, |s| s.1),
        Limit::AtMost(2.0),
    ));
    let overlaps = study.get(1).and_then(Variant::overlaps_error);
    checks.push(Check::target(
        "oedometric, lateral walls fixed: sigma_xx from the measured overlaps (states.csv), mean \
         relative error",
        overlaps.map_or(f64::NAN, |o| o.0),
        Limit::AtMost(0.02),
    ));
    checks.push(Check::target(
        "oedometric, lateral walls fixed: sigma_xx from the measured overlaps, error over its sd, \
         median over the states",
        overlaps.map_or(f64::NAN, |o| o.2),
        Limit::AtMost(2.0),
    ));
}
