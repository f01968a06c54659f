//! The distribution of the normal forces from pixels (the force-chain literature's `P(f / <f>)`,
//! beyond the paper): CDM's loaded contacts against the truth's, pooled over the states of the
//! biaxial test, with the shares of strong contacts (above the mean) and of the tail.

use super::Run;
use super::thresholds::md_geometry_results;
use crate::frame::ContactForce;
use crate::io::tables::{ContactRow, TruthContactRow, read_csv};
use crate::mechanics::normalised_normal_forces;
use crate::report::plots;
use crate::validate::{Check, Context, Limit};
use std::collections::BTreeMap;
use std::fmt::Write as _;

/// f_n / <f_n> of each state's contacts, pooled; `forces` gives (state, f_n). An inferred
/// network's are its load-bearing ones, as the pipeline's plot counts them
/// ([`normalised_normal_forces`]); the truth's are every loaded one.
fn pooled(forces: impl Iterator<Item = (usize, f64)>, inferred: bool) -> Vec<f64> {
    let mut by_state: BTreeMap<usize, Vec<ContactForce>> = BTreeMap::new();
    for (k, f) in forces.filter(|(_, f)| *f > 0.0) {
        by_state
            .entry(k)
            .or_default()
            .push(ContactForce { fn_: f, ft: 0.0 });
    }
    by_state
        .values()
        .flat_map(|f| {
            if inferred {
                return normalised_normal_forces(f);
            }
            let mean = f.iter().map(|c| c.fn_).sum::<f64>() / f.len() as f64;
            f.iter().map(|c| c.fn_ / mean).collect()
        })
        .collect()
}

/// The share of the values above `x`.
fn share_above(values: &[f64], x: f64) -> f64 {
    values.iter().filter(|v| **v > x).count() as f64 / values.len().max(1) as f64
}

pub(super) fn distribution(
    ctx: &Context,
    md: &mut String,
    checks: &mut Vec<Check>,
    run: &Run,
) -> anyhow::Result<()> {
    let truth: Vec<TruthContactRow> = read_csv(&run.scene.join("truth/contacts.csv"))?;
    let result: Vec<ContactRow> = read_csv(&run.results.join("contacts.csv"))?;
    let truth = pooled(truth.iter().map(|r| (r.state, r.fn_n)), false);
    let cdm = pooled(
        result.iter().filter_map(|r| Some((r.state, r.fn_cdm_n?))),
        true,
    );
    let test = &run.experiment.name;
    let (strong, strong_true) = (share_above(&cdm, 1.0), share_above(&truth, 1.0));
    let (tail, tail_true) = (share_above(&cdm, 3.0), share_above(&truth, 3.0));
    let every = pooled(
        result.iter().filter_map(|r| Some((r.state, r.fn_cdm_n?))),
        false,
    );
    let tail_every = share_above(&every, 3.0);
    let reference = md_geometry_results(run).join("contacts.csv");
    let on_md = if reference.is_file() {
        let rows: Vec<ContactRow> = read_csv(&reference)?;
        let f = pooled(
            rows.iter().filter_map(|r| Some((r.state, r.fn_cdm_n?))),
            true,
        );
        format!(
            " On the MD's own geometry (the reference row above) CDM puts {:.2} % there.",
            100.0 * share_above(&f, 3.0)
        )
    } else {
        String::new()
    };
    let _ = write!(
        md,
        "**Distribution of the normal forces** (beyond the paper; `plots/force_distribution.png` \
         of each run): f_n / <f_n>, every state pooled, each normalised by its own mean: the \
         truth's over its contacts, CDM's over its load-bearing ones (above 5 % of its mean, as \
         in `fabric.csv`). On the {test} test {:.1} % of CDM's contacts from pixels carry \
         more than the mean (the strong network), against {:.1} % of the truth's, and {:.2} % \
         more than three times the mean, against {:.2} %.{on_md} Counted over every contact \
         CDM loads, the weakly loaded spurious ones lower <f_n>, and {:.2} % lie above three \
         times it ({:.1} times the truth's share).\n\n",
        100.0 * strong,
        100.0 * strong_true,
        100.0 * tail,
        100.0 * tail_true,
        100.0 * tail_every,
        tail_every / tail_true
    );
    checks.push(Check::target(
        format!("{test}: share of CDM's contacts above <f_n>, difference from the truth's"),
        (strong - strong_true).abs(),
        Limit::AtMost(0.03),
    ));
    // the tail holds about 1 % of the contacts: some 700 of the full biaxial test's 55,000
    // contact-states, but only about 14 of the quick scenes' 1800, hence the quick limit
    checks.push(Check::target(
        format!("{test}: share of CDM's contacts above 3 <f_n>, difference from the truth's"),
        (tail - tail_true).abs(),
        Limit::AtMost(if ctx.quick { 0.01 } else { 0.004 }),
    ));
    figure(ctx, md, test, &truth, &cdm)
}

/// The two distributions on the pipeline's chart.
fn figure(
    ctx: &Context,
    md: &mut String,
    test: &str,
    truth: &[f64],
    cdm: &[f64],
) -> anyhow::Result<()> {
    let (path, figure) = ctx.figure(
        &format!("pixels_{test}_force_distribution.png"),
        &format!(
            "{test} test: distribution of f_n / <f_n>, truth against CDM from pixels, all states"
        ),
    )?;
    let sources = [
        plots::MethodValues {
            method: "truth",
            colour: plots::TRUTH,
            values: truth,
        },
        plots::MethodValues {
            method: "CDM from pixels",
            colour: plots::CDM,
            values: cdm,
        },
    ];
    plots::force_distribution(
        &path,
        "Normal forces: truth against CDM from pixels",
        &sources,
    )?;
    md.push_str(&figure);
    md.push('\n');
    Ok(())
}
