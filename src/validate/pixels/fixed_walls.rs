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

/// One variant's score and its states' inferred (CDM) against measured sigma_xx.
pub(super) struct Variant {
    score: ScoreSummary,
    /// Per state: (CDM Weber sigma_xx, machine sigma_xx), Pa.
    lateral: Vec<(f64, f64)>,
    /// States whose CDM solve converged.
    converged: usize,
}

impl Variant {
    /// Mean and largest relative error of the inferred sigma_xx against the machine's.
    fn lateral_error(&self) -> (f64, f64) {
        let e: Vec<f64> = self
            .lateral
            .iter()
            .map(|(got, want)| (got - want).abs() / want.abs())
            .collect();
        let mean = e.iter().sum::<f64>() / e.len().max(1) as f64;
        (mean, e.iter().copied().fold(0.0, f64::max))
    }
}

/// The study's runs: (name, start, lateral walls fixed).
const VARIANTS: [(&str, WarmStart, bool); 4] = [
    (
        "loaded by the measured sigma_xx, overlap start (default)",
        WarmStart::Overlaps,
        false,
    ),
    (
        "fixed, sigma_xx inferred, overlap start (default)",
        WarmStart::Overlaps,
        true,
    ),
    (
        "fixed, sigma_xx inferred, zero start",
        WarmStart::Zero,
        true,
    ),
    (
        "fixed, sigma_xx inferred, compatible start",
        WarmStart::Compatible,
        true,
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
    let run = |&(_, start, fixed): &(&str, WarmStart, bool)| -> anyhow::Result<Variant> {
        let suffix = format!(
            "lateral_{}_{start:?}",
            if fixed { "fixed" } else { "given" }
        );
        let (score, results) = cdm_variant(campaign, oedometric, &suffix, grains.clone(), |e| {
            e.cdm.warm_start = start;
            if fixed {
                e.cdm.fixed_walls = vec![WallSide::Left, WallSide::Right];
            }
        })?;
        let states: Vec<StateRow> = read_csv(&results.join("states.csv"))?;
        let lateral = states
            .iter()
            .map(|s| {
                let given = machine.get(s.state).map_or(f64::NAN, |m| m.sigma_xx_pa);
                (s.sigma_xx_cdm_pa.unwrap_or(f64::NAN), given)
            })
            .collect();
        let converged = states
            .iter()
            .filter(|s| s.cdm_converged == Some(true))
            .count();
        Ok(Variant {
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
         and so the start (rows 2-4).\n\n\
         | lateral walls | CDM r_n | CDM r_t | mean normalised fn error | sigma_xx inferred: mean / largest relative error over the states | states converged |\n|---|---|---|---|---|---|\n"
    );
    let show = |x: Option<f64>| x.map_or("-".into(), |v| format!("{v:.4}"));
    for (&(name, _, inferred), v) in VARIANTS.iter().zip(study) {
        let Some(m) = method(&v.score, "cdm") else {
            continue;
        };
        let lateral = if inferred {
            let (mean, largest) = v.lateral_error();
            format!("{} / {}", number(mean), number(largest))
        } else {
            "(given)".into()
        };
        let _ = writeln!(
            md,
            "| {name} | {} | {} | {} | {lateral} | {} of {} |",
            show(m.r_fn),
            show(m.r_ft),
            show(m.fn_error_mean),
            v.converged,
            v.lateral.len()
        );
    }
    md.push('\n');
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
}
