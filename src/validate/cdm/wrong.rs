//! The section's "wrong contacts" part: perturbed networks (Fig. 6), the strength of added
//! contacts (Fig. 8), held grains and what the per-contact marks of unbalanced forces say.

use super::figures::{
    WrongCurve, added_strength, perturbation_curve, perturbation_figure, strength_figure,
};
use super::runs::{MEASURED_DEFAULT, Start, normalised_errors, score_forces};
use super::studies::{Perturbation, Wrong};
use super::truth::Case;
use super::{DEFAULT_RATIO, RN_TOLERANCE, Results};
use crate::forces::cdm::{CdmOptions, HOLD_AT_MOST, HOLD_BEYOND};
use crate::frame::ContactForce;
use crate::mechanics::UNBALANCED_MARK;
use crate::report::plots::empirical_cdf;
use crate::validate::{Check, Context, Limit, number};
use std::fmt::Write as _;

/// Fig. 6, Fig. 8 and the contact-detection half of item 6.
pub(super) fn contacts_part(
    ctx: &Context,
    r: &Results,
    md: &mut String,
    checks: &mut Vec<Check>,
) -> anyhow::Result<()> {
    md.push_str("### Wrong contacts: added and removed (Fig. 6), where CDM breaks down\n\n");
    let curves = wrong_curves(r);
    md.push_str(&perturbation_figure(ctx, &r.cases, &curves)?);
    let xs = &curves[0][0].curve.0;
    let head: Vec<String> = xs
        .iter()
        .map(|x| {
            if *x == 0.0 {
                "0".into()
            } else {
                format!("{x:+} %")
            }
        })
        .collect();
    md.push_str(&contacts_intro(r, &head));
    for (k, case) in r.cases.iter().enumerate() {
        contacts_rows(case, xs, &curves[k], &r.perturbations[k], md, checks);
    }
    held_table(r, xs, &head, md);
    marked_table(r, md);
    md.push_str(
        "\nThe paper finds r_n unchanged up to 4-5 % of wrong contacts both ways and a sudden \
         drop beyond 10 %. Compare the rows at random with those by threshold (the breakdown \
         column): a random contact is as likely a strong one as a weak one, and the grain that \
         loses a strong contact can only be balanced by moving load through the network (or, \
         held, still changes its neighbours' forces), while the loosest contacts, the ones a \
         detection threshold misses, carry little.\n\n### Strength of the added contacts \
         (Fig. 8)\n\n",
    );
    strength_part(ctx, r, md, checks)
}

/// The curves of Fig. 6 per case: each start and kind of wrong network, with its r_n on the
/// true network.
fn wrong_curves(r: &Results) -> Vec<Vec<WrongCurve>> {
    r.cases
        .iter()
        .zip(&r.strain.runs)
        .zip(&r.perturbations)
        .zip(&r.starts)
        .map(|(((c, runs), p), starts)| {
            let truth = &c.isotropic().truth;
            let r_n0_of = |start: Start| {
                let at = Start::TABLE.iter().position(|s| *s == start);
                at.map_or(f64::NAN, |i| score_forces(&starts[i].forces, truth).r_n)
            };
            let r_n0 = score_forces(&runs[0].0.forces, truth).r_n;
            let curve = |label, start, random, r_n0, dashed, markers| WrongCurve {
                label,
                start,
                random,
                curve: perturbation_curve(p, r_n0, random, start),
                r_n0,
                dashed,
                markers,
            };
            let compatible = Start::Compatible(DEFAULT_RATIO);
            let associated = Start::ZeroAssociated;
            vec![
                curve("by threshold", Start::Zero, false, r_n0, false, true),
                curve("at random", Start::Zero, true, r_n0, true, true),
                curve(
                    "by threshold, compatible start",
                    compatible,
                    false,
                    r_n0_of(compatible),
                    false,
                    false,
                ),
                curve(
                    "by threshold, associated flow",
                    associated,
                    false,
                    r_n0_of(associated),
                    true,
                    false,
                ),
                curve(
                    "by threshold, overlap start (default)",
                    MEASURED_DEFAULT,
                    false,
                    r_n0_of(MEASURED_DEFAULT),
                    false,
                    false,
                ),
                curve(
                    "at random, overlap start (default)",
                    MEASURED_DEFAULT,
                    true,
                    r_n0_of(MEASURED_DEFAULT),
                    true,
                    false,
                ),
            ]
        })
        .collect()
}

/// The text above the wrong-contacts table and the table's head, one column per size of
/// perturbation (`head`).
fn contacts_intro(r: &Results, head: &[String]) -> String {
    let limit = CdmOptions::default().hold_unbalanced.unwrap_or(f64::NAN);
    let beyond = number(HOLD_BEYOND * limit);
    let limit = number(limit);
    let mut md = String::new();
    let _ = write!(
        md,
        "\nIsotropic state, zero start unless said. By threshold: the nearest non-contacts added \
         (a larger detection threshold) or the loosest contacts removed (a smaller one), as in \
         the paper; at random: random contacts removed (mean of {} trials). The compatible start \
         (least complementary energy, then CDM), the zero start with the associated flow rule and \
         the default overlap start (on the geometry re-drawn with the rendered pictures' gap \
         error, every contact of the wrong network rebuilt on it, then CDM as grainforce runs \
         it: associated flow, and a solve that fails with a grain further than {limit} <fn> \
         from balance holds the grains beyond {beyond} <fn> and solves again, `forces::cdm`) \
         are shown by threshold too, and the default start at random as well. r_n is on the \
         contacts common to both networks, against the truth; non-converged solves (a solve \
         with held grains among them) are counted, not dropped.\n\n\
         | kappa | wrong contacts | {} | not converged | breakdown (first change > {RN_TOLERANCE}) |\n|---|---|{}---|---|\n",
        r.perturbations[0]
            .iter()
            .filter_map(|q| match q.wrong {
                Wrong::Random(seed) => Some(seed + 1),
                _ => None,
            })
            .max()
            .unwrap_or(0),
        head.join(" | "),
        "---|".repeat(head.len())
    );
    md
}

/// The default start's solves on one kind and size of wrong network (random trials pooled):
/// solves converged, the share of the common contacts marked unbalanced, and the mean
/// normalised fn error of the marked and of the other contacts (NaN where there are none).
fn marked_errors(runs: &[&Perturbation], truth: &[ContactForce]) -> (usize, f64, f64, f64) {
    let (mut marked, mut clean) = (Vec::new(), Vec::new());
    for q in runs {
        let (pairs, unbalance): (Vec<_>, Vec<f64>) = q
            .run
            .forces
            .iter()
            .zip(&q.net.origin)
            .zip(&q.run.unbalance)
            .filter_map(|((f, o), u)| o.map(|k| ((*f, truth[k]), *u)))
            .unzip();
        let (f, t): (Vec<ContactForce>, Vec<ContactForce>) = pairs.into_iter().unzip();
        for (e, u) in normalised_errors(&f, &t).into_iter().zip(unbalance) {
            if u > UNBALANCED_MARK {
                marked.push(e);
            } else {
                clean.push(e);
            }
        }
    }
    let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len() as f64;
    let share = marked.len() as f64 / (marked.len() + clean.len()).max(1) as f64;
    let converged = runs.iter().map(|q| q.run.converged).sum();
    (converged, share, mean(&marked), mean(&clean))
}

/// What the per-contact marks of contacts.csv (`equilibrium_cdm`) say about the default
/// start's forces on wrong networks.
fn marked_table(r: &Results, md: &mut String) {
    let _ = write!(
        md,
        "\nContacts the default overlap start's forces leave unbalanced, as `contacts.csv` marks \
         them (`equilibrium_cdm`, the larger distance from equilibrium of the contact's grains, \
         above {}; the force-chain maps draw them grey), on the contacts common to the true \
         network, with the mean normalised fn error of the marked contacts and of the others:\n\n\
         | kappa | wrong contacts | solves converged | marked | error, marked | error, others |\n\
         |---|---|---|---|---|---|\n",
        number(UNBALANCED_MARK)
    );
    // (label, at random, signed percentage): by threshold, removed is the loosest first
    let kinds = [
        ("by threshold, -5 %", false, -5.0),
        ("by threshold, -10 %", false, -10.0),
        ("by threshold, +10 %", false, 10.0),
        ("at random, -1 %", true, -1.0),
        ("at random, -2 %", true, -2.0),
        ("at random, -5 %", true, -5.0),
    ];
    for (case, perturbations) in r.cases.iter().zip(&r.perturbations) {
        for (label, random, percent) in kinds {
            let runs: Vec<&Perturbation> = perturbations
                .iter()
                .filter(|q| {
                    q.start == MEASURED_DEFAULT
                        && q.percent == percent
                        && matches!(q.wrong, Wrong::Random(_)) == random
                })
                .collect();
            if runs.is_empty() {
                continue;
            }
            let (converged, share, marked, clean) = marked_errors(&runs, &case.isotropic().truth);
            let cell = |v: f64| if v.is_nan() { "-".into() } else { number(v) };
            let _ = writeln!(
                md,
                "| {} | {label} | {converged}/{} | {:.1} % | {} | {} |",
                case.kappa,
                runs.len(),
                100.0 * share,
                cell(marked),
                cell(clean)
            );
        }
    }
    md.push_str(
        "\nA converged solve marks next to nothing (its stop is on the mean distance from \
         equilibrium, so a grain can still be above the mark). Where grains were held (the table \
         above), the marks are the held grains' contacts, and their forces are the worse ones; \
         where the solve stalled, the unbalance has spread over nearly every contact and the \
         state's `cdm_converged = false` is the verdict. So the marks say where a failed solve \
         failed, not which forces of the rest to trust.\n",
    );
}

/// Grains the default start's solves held on each wrong network (of the case's grains).
fn held_table(r: &Results, xs: &[f64], head: &[String], md: &mut String) {
    let _ = write!(
        md,
        "\nGrains the default overlap start held in place (no static force set balanced them on \
         the wrong network; by threshold), of all grains; `*` where the other grains then met every \
         criterion; a failed solve holds nothing when it would hold more than {} % of the \
         grains (`forces::cdm::HOLD_AT_MOST`):\n\n| kappa | grains | {} |\n|---|---|{}\n",
        number(HOLD_AT_MOST * 100.0),
        head.join(" | "),
        "---|".repeat(head.len())
    );
    for (case, p) in r.cases.iter().zip(&r.perturbations) {
        let cells: Vec<String> = xs
            .iter()
            .map(|&x| {
                p.iter()
                    .find(|q| {
                        q.start == MEASURED_DEFAULT
                            && q.percent == x
                            && !matches!(q.wrong, Wrong::Random(_))
                    })
                    .map_or(String::new(), |q| {
                        format!(
                            "{}{}",
                            q.run.held,
                            if q.run.held_converged { "*" } else { "" }
                        )
                    })
            })
            .collect();
        let _ = writeln!(
            md,
            "| {} | {} | {} |",
            number(case.kappa),
            case.isotropic().grains.len(),
            cells.join(" | ")
        );
    }
}

/// The table rows of one case (one per curve) and its +-5 % checks.
fn contacts_rows(
    case: &Case,
    xs: &[f64],
    curves: &[WrongCurve],
    p: &[Perturbation],
    md: &mut String,
    checks: &mut Vec<Check>,
) {
    let kappa = number(case.kappa);
    for w in curves {
        let cells: Vec<String> = xs
            .iter()
            .map(|x| match w.curve.0.iter().position(|v| v == x) {
                Some(i) => format!("{:.3}", w.curve.1[i]),
                None => String::new(),
            })
            .collect();
        let mine: Vec<&Perturbation> = p
            .iter()
            .filter(|q| matches!(q.wrong, Wrong::Random(_)) == w.random && q.start == w.start)
            .collect();
        let failed = mine.iter().filter(|q| !q.run.all_converged()).count();
        let text: Vec<String> = w
            .breakdowns()
            .iter()
            .map(|m| format!("{:+} %", m.0))
            .collect();
        let _ = writeln!(
            md,
            "| {kappa} | {} | {} | {failed}/{} | {} |",
            w.label,
            cells.join(" | "),
            mine.len(),
            if text.is_empty() {
                "none".into()
            } else {
                text.join(", ")
            }
        );
        let at5 = w
            .curve
            .0
            .iter()
            .zip(&w.curve.1)
            .filter(|(x, _)| x.abs() <= 5.0)
            .map(|(_, y)| (y - w.r_n0).abs())
            .fold(0.0, f64::max);
        checks.push(
            Check::target(
                format!(
                    "kappa {kappa}: largest r_n change, up to 5 % contacts wrong {}",
                    w.label
                ),
                at5,
                Limit::AtMost(RN_TOLERANCE),
            )
            .paper("unchanged up to 4-5 %"),
        );
    }
}

fn strength_part(
    ctx: &Context,
    r: &Results,
    md: &mut String,
    checks: &mut Vec<Check>,
) -> anyhow::Result<()> {
    let strengths: Vec<(Vec<f64>, Vec<f64>)> = r
        .perturbations
        .iter()
        .map(|p| {
            p.iter()
                .find(|q| q.percent == 10.0 && q.start == Start::Zero)
                .map(added_strength)
                .unwrap_or_default()
        })
        .collect();
    md.push_str(&strength_figure(ctx, &r.cases, &strengths)?);
    md.push_str(
        "\nWith 10 % of contacts added, the normal force the added contacts carry over the mean \
         normal force:\n\n| kappa | added | median fn / <fn> | weak (fn < <fn>) | true contacts weak |\n|---|---|---|---|---|\n",
    );
    for (case, (added, kept)) in r.cases.iter().zip(&strengths) {
        let weak =
            |v: &[f64]| v.iter().filter(|x| **x < 1.0).count() as f64 / v.len().max(1) as f64;
        let (x, _) = empirical_cdf(added);
        let median = x.get(x.len() / 2).copied().unwrap_or(f64::NAN);
        let _ = writeln!(
            md,
            "| {} | {} | {:.3} | {:.0} % | {:.0} % |",
            number(case.kappa),
            added.len(),
            median,
            100.0 * weak(added),
            100.0 * weak(kept)
        );
        checks.push(
            Check::target(
                format!(
                    "kappa {}: +10 % contacts, fraction of added contacts carrying fn < <fn>",
                    number(case.kappa)
                ),
                weak(added),
                Limit::AtLeast(0.5),
            )
            .paper("most are weak"),
        );
    }
    md.push('\n');
    Ok(())
}
