//! CDM alone on the biaxial test's detected geometry: with the MD's own geometry (the
//! reference row) and with other contact-gap thresholds (missed against spurious contacts).

use super::Run;
use super::page::method;
use crate::config::{Campaign, DEFAULT_GAP_THRESHOLD, Experiment, Input, Method};
use crate::contacts::GapThreshold;
use crate::pipeline::campaign::write_resolved_config;
use crate::pipeline::progress::{Progress, Verbosity};
use crate::pipeline::run::run_experiment;
use crate::score::ScoreSummary;
use crate::validate::number;
use std::fmt::Write as _;
use std::path::PathBuf;

/// The reference of the biaxial test: the same CDM settings on the MD truth's own geometry
/// (`truth/grains.csv` as input, no detection or tracking), so the table can tell what the
/// pictures cost from what the solver costs.
pub(super) fn md_geometry(campaign: &Campaign, biaxial: &Run) -> anyhow::Result<ScoreSummary> {
    let truth = biaxial.scene.join("truth/grains.csv");
    Ok(cdm_variant(campaign, biaxial, "md_geometry", truth, |_| {})?.0)
}

/// Where [`md_geometry`] puts its results: beside the biaxial test's.
pub(super) fn md_geometry_results(biaxial: &Run) -> PathBuf {
    biaxial
        .results
        .with_file_name(format!("{}_md_geometry", biaxial.experiment.name))
}

/// Contact gap thresholds of the threshold study, fractions of the mean radius.
const THRESHOLDS: [f64; 5] = [0.0025, 0.005, 0.01, 0.02, 0.04];

/// CDM alone on the biaxial test's detected and tracked grains (its own `grains.csv` as
/// input) with each gap threshold of [`THRESHOLDS`]: how contact detection trades missed
/// contacts for spurious ones, and what CDM makes of either.
pub(super) fn threshold_study(
    campaign: &Campaign,
    biaxial: &Run,
) -> anyhow::Result<Vec<ScoreSummary>> {
    let grains = biaxial.results.join("grains.csv");
    THRESHOLDS
        .iter()
        .map(|&f| {
            cdm_variant(
                campaign,
                biaxial,
                &format!("threshold_{f}"),
                grains.clone(),
                |e| {
                    e.contacts.gap_threshold = GapThreshold::RadiusFraction(f);
                },
            )
            .map(|(score, _)| score)
        })
        .collect()
}

/// CDM alone on a test from a grains.csv, with a setting changed, scored against the truth
/// (results next to the test's, resumed like any run); with the results' folder.
pub(super) fn cdm_variant(
    campaign: &Campaign,
    test: &Run,
    suffix: &str,
    grains: PathBuf,
    change: impl FnOnce(&mut Experiment),
) -> anyhow::Result<(ScoreSummary, PathBuf)> {
    let mut e = test.experiment.clone();
    e.name = format!("{}_{suffix}", e.name);
    e.input = Input::GrainsCsv(grains);
    e.methods = vec![Method::Cdm];
    e.cdm.uncertainty_runs = 0;
    e.report.map_states = Some(Vec::new());
    change(&mut e);
    let mut c = campaign.clone();
    c.experiments = vec![e.clone()];
    write_resolved_config(&c, &e)?;
    let results = c.experiment_dir(&e);
    run_experiment(&c, &e, &results, &Progress::new(Verbosity::Quiet))?;
    let score = crate::score::score(&results, &test.scene.join("truth"))?;
    Ok((score, results))
}

/// A gap threshold as the report states it.
pub(super) fn threshold_text(t: GapThreshold) -> String {
    match t {
        GapThreshold::RadiusFraction(f) => format!("{} % of the mean radius", number(100.0 * f)),
        GapThreshold::Px(px) => format!("{} px", number(px)),
        GapThreshold::M(m) => format!("{} m", number(m)),
    }
}

/// The threshold study's table: per threshold, the contacts found and spurious (fractions of
/// the true ones, summed over states) and CDM's accuracy.
pub(super) fn threshold_table(md: &mut String, biaxial: &Run, study: &[ScoreSummary]) {
    let campaign = threshold_text(biaxial.experiment.contacts.gap_threshold);
    let default = if biaxial.experiment.contacts.gap_threshold == DEFAULT_GAP_THRESHOLD {
        ", grainforce's default (the full campaign used 1 % until this study found 2 % better \
         on its pictures)"
    } else {
        ""
    };
    let _ = write!(
        md,
        "### Contact gap threshold: missed against spurious contacts\n\n\
         CDM alone on the biaxial test's detected and tracked grains (its `grains.csv` as \
         input, which carries no detection flags: no threshold is widened about flagged \
         grains), each row with another gap threshold. The measured gap of a true contact \
         scatters by about 0.07 px (the detection's centre and radius errors), so a threshold \
         near that misses a few true contacts while a larger one adds near neighbours as \
         spurious contacts. The campaign's own threshold is {campaign}{default}; the table is \
         how a lab can pick its own, on a synthetic test of its camera.\n\n\
         | gap threshold (% of mean radius) | contacts found | spurious | CDM r_n | CDM r_t | mean normalised fn error |\n|---|---|---|---|---|---|\n"
    );
    let show = |x: Option<f64>| x.map_or("-".into(), |v| format!("{v:.3}"));
    for (f, s) in THRESHOLDS.iter().zip(study) {
        let Some(m) = method(s, "cdm") else { continue };
        let truth = (m.found + m.missed).max(1) as f64;
        let _ = writeln!(
            md,
            "| {} | {:.1} % | {:.1} % | {} | {} | {} |",
            number(100.0 * f),
            100.0 * m.found as f64 / truth,
            100.0 * m.spurious as f64 / truth,
            show(m.r_fn),
            show(m.r_ft),
            show(m.fn_error_mean)
        );
    }
    md.push('\n');
}
