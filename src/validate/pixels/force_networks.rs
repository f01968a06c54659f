//! The strong and weak force networks from pixels (beyond the paper): `fabric.csv`'s
//! strong-network columns for CDM against the same quantities of the truth's contacts
//! ([`crate::mechanics::force_networks`]), state by state, with the figure of their evolution
//! and the checks of their error.

use super::anisotropy::{Evolution, median};
use super::{Measured, Run};
use crate::io::tables::FabricRow;
use crate::mechanics::fabric::{Harmonic, load_bearing};
use crate::mechanics::force_networks::{ForceNetworks, force_networks as split};
use crate::report::plots::{self, LineChart, Series};
use crate::validate::{Check, Context, Limit};
use plotters::chart::SeriesLabelPosition;
use std::collections::BTreeMap;
use std::fmt::Write as _;

/// The truth's networks per state: over every loaded grain-grain contact, and over those above
/// the load-bearing cut CDM's rows use (to show what the cut alone moves).
struct Truth {
    all: BTreeMap<usize, ForceNetworks>,
    cut: BTreeMap<usize, ForceNetworks>,
}

impl Truth {
    fn of(ev: &Evolution) -> Truth {
        let of = |cut: bool| {
            ev.truth_contacts
                .iter()
                .filter_map(|(k, c)| {
                    let set = if cut { load_bearing(c) } else { c.clone() };
                    split(&set).map(|n| (*k, n))
                })
                .collect()
        };
        Truth {
            all: of(false),
            cut: of(true),
        }
    }
}

/// CDM's row of a state as the truth's type, where it has the columns.
fn cdm_networks(row: &FabricRow) -> Option<ForceNetworks> {
    let harmonic = |a: Option<f64>, deg: Option<f64>| {
        Some(Harmonic {
            amplitude: a?,
            angle: deg?.to_radians(),
        })
    };
    Some(ForceNetworks {
        strong_contacts: row.strong_contacts?,
        strong_p: row.strong_p_share?,
        weak_q_over_p: row.weak_q_over_p,
        strong_fabric: harmonic(row.a_c_strong, row.a_c_strong_deg)?,
        weak_fabric: harmonic(row.a_c_weak, row.a_c_weak_deg)?,
    })
}

/// The largest of each difference over the states both sides have (NaN where none has it).
fn worst(
    ours: &BTreeMap<usize, ForceNetworks>,
    truth: &BTreeMap<usize, ForceNetworks>,
) -> [f64; 5] {
    ours.iter()
        .filter_map(|(k, a)| Some(a.differences(truth.get(k)?).map(|d| d.unwrap_or(f64::NAN))))
        .fold([f64::NAN; 5], |w, d| {
            std::array::from_fn(|i| w[i].max(d[i]))
        })
}

/// CDM's spreads of the strong network's share of the contacts and of p and of the weak
/// network's q / p, per state where the run had them.
fn spreads(ev: &Evolution) -> BTreeMap<usize, [f64; 3]> {
    ev.fabric_rows("cdm")
        .filter_map(|r| {
            Some((
                r.state,
                [
                    r.strong_contacts_spread?,
                    r.strong_p_spread?,
                    r.weak_q_spread?,
                ],
            ))
        })
        .collect()
}

/// The median over the states of CDM's difference from the truth over its spread, for the
/// strong network's share of the contacts and of p and the weak network's q / p; None where
/// the run had no spread.
fn error_over_spread(
    ev: &Evolution,
    ours: &BTreeMap<usize, ForceNetworks>,
    truth: &BTreeMap<usize, ForceNetworks>,
) -> Option<[f64; 3]> {
    let spreads = spreads(ev);
    let ratios: Vec<[f64; 3]> = spreads
        .iter()
        .filter_map(|(k, s)| {
            let d = ours.get(k)?.differences(truth.get(k)?);
            Some([d[0]? / s[0], d[1]? / s[1], d[2]? / s[2]])
        })
        .collect();
    let of = |i: usize| median(ratios.iter().map(|r| r[i]));
    Some([of(0)?, of(1)?, of(2)?])
}

/// The median over the states of each of CDM's three spreads.
fn median_spread(ev: &Evolution) -> [f64; 3] {
    let spreads = spreads(ev);
    let of = |i: usize| median(spreads.values().map(|s| s[i])).unwrap_or(f64::NAN);
    [of(0), of(1), of(2)]
}

/// The largest differences each check allows: strong share of the contacts, of p, weak q / p,
/// a_c strong, a_c weak. A network of n contacts has an a_c whose components scatter by about
/// sqrt(2 / n) between samples of the same packing: 0.04 for the full scenes' 1100-1500
/// contacts per network, 0.12 for the quick scenes' 100-150, so the quick limits are wider
/// (their a_c measured up to 0.16 against the 0.1 first set).
fn limits(quick: bool) -> [f64; 5] {
    if quick {
        [0.04, 0.04, 0.05, 0.2, 0.2]
    } else {
        [0.02, 0.02, 0.03, 0.05, 0.05]
    }
}

/// A test's name, its median state's network errors over their spreads, and the median
/// spreads (strong contacts, strong p, weak q / p).
type SpreadNote = (String, [f64; 3], [f64; 3]);

const NAMES: [&str; 5] = [
    "strong network's share of the contacts",
    "strong network's share of p",
    "weak network's q / p",
    "strong network's a_c",
    "weak network's a_c",
];

/// The strong and weak force networks' part of the section, from each test's [`Evolution`]
/// (the anisotropy part's).
pub(super) fn force_networks(
    ctx: &Context,
    md: &mut String,
    checks: &mut Vec<Check>,
    runs: &[(Run, Measured)],
    evolutions: &[Evolution],
) -> anyhow::Result<()> {
    md.push_str(
        "**Strong and weak force networks** (beyond the paper; Radjai et al. 1998; \
         `fabric.csv`'s `strong_*` columns): the contacts above the mean normal force form the \
         strong network. Its share of the contacts and of the mean stress p, the weak network's \
         part of q over the whole p (each network's partial Weber stress over its grain-grain \
         contacts, the deviator projected on the whole's: Radjai et al. find it near nought, \
         negative where the weak network props the chains), and a_c of each network with its \
         direction (degrees from x), the truth's over its loaded contacts against CDM's from \
         pixels over its load-bearing ones.\n\n\
         | test | state | strain | strong contacts truth / CDM | strong share of p | weak q / p | a_c strong (deg) | a_c weak (deg) |\n\
         |---|---|---|---|---|---|---|---|\n",
    );
    let mut cut_moves = Vec::new();
    let mut spread_notes = Vec::new();
    let mut series = Vec::new();
    for ((run, _), ev) in runs.iter().zip(evolutions) {
        let truth = Truth::of(ev);
        let ours: BTreeMap<usize, ForceNetworks> = (0..ev.strain.len())
            .filter_map(|k| Some((k, cdm_networks(ev.row(k, "cdm")?)?)))
            .collect();
        table_rows(md, &run.experiment.name, ev, &truth, &ours);
        worst_checks(checks, &run.experiment.name, &ours, &truth, ctx.quick);
        cut_moves.push((run.experiment.name.clone(), worst(&truth.cut, &truth.all)));
        if let Some(ratios) = error_over_spread(ev, &ours, &truth.all) {
            spread_notes.push((run.experiment.name.clone(), ratios, median_spread(ev)));
        }
        series.push((truth, ours));
    }
    md.push('\n');
    spread_paragraphs(md, checks, &spread_notes);
    for (test, [c, p, q, s, w]) in &cut_moves {
        let _ = writeln!(
            md,
            "Leaving out the truth's contacts under 5 % of its mean normal force (the cut CDM's \
             rows make) moves its figures by at most {c:.3} / {p:.3} / {q:.3} (the strong \
             network's shares of the contacts and of p, the weak network's q / p) and {s:.3} / {w:.3} (a_c strong / weak) in the {test} test.\n"
        );
    }
    let (truth, ours) = &series[0];
    figure(
        ctx,
        md,
        &runs[0].0.experiment.name,
        &evolutions[0],
        truth,
        ours,
    )
}

/// The checks of one test: each figure's largest difference from the truth over the states.
fn worst_checks(
    checks: &mut Vec<Check>,
    test: &str,
    ours: &BTreeMap<usize, ForceNetworks>,
    truth: &Truth,
    quick: bool,
) {
    for ((name, w), limit) in NAMES.iter().zip(worst(ours, &truth.all)).zip(limits(quick)) {
        checks.push(Check::target(
            format!(
                "{test}: CDM {name} from pixels, largest difference from the truth's over the states"
            ),
            w,
            Limit::AtMost(limit),
        ));
    }
}

/// Per test with uncertainty members: the networks' spread (the median state's difference
/// from the truth over it, the median spread) and the strong share of p's check.
fn spread_paragraphs(md: &mut String, checks: &mut Vec<Check>, notes: &[SpreadNote]) {
    for (test, [c, p, q], [sc, sp, sq]) in notes {
        let _ = writeln!(
            md,
            "The {test} test's `fabric.csv` gives their spread over CDM's solves on re-drawn \
             geometry (`strong_contacts_spread`, `strong_p_spread`, `weak_q_spread`): median \
             {sc:.4} / {sp:.4} / {sq:.4}, and the median state's difference from the truth is \
             {c:.2} / {p:.2} / {q:.2} times it (about 0.8 for an error bar of one standard \
             deviation).\n"
        );
        checks.push(Check::target(
            format!(
                "{test}: CDM strong network's share of p, difference from the truth's over its spread (fabric.csv), median over the states"
            ),
            *p,
            Limit::AtMost(2.0),
        ));
    }
}

fn table_rows(
    md: &mut String,
    test: &str,
    ev: &Evolution,
    truth: &Truth,
    ours: &BTreeMap<usize, ForceNetworks>,
) {
    let n = ev.strain.len();
    let mut shown: Vec<usize> = (0..5).map(|q| q * (n - 1) / 4).collect();
    shown.dedup();
    let share = |v: Option<f64>| v.map_or("-".into(), |v| format!("{v:.3}"));
    let fabric = |h: Harmonic| format!("{:.3} ({:.0})", h.amplitude, h.angle_deg());
    for k in shown {
        let (Some(t), Some(c)) = (truth.all.get(&k), ours.get(&k)) else {
            continue;
        };
        let _ = writeln!(
            md,
            "| {test} | {k} | {:.2} % | {:.3} / {:.3} | {:.3} / {:.3} | {} / {} | {} / {} | {} / {} |",
            100.0 * ev.strain[k],
            t.strong_contacts,
            c.strong_contacts,
            t.strong_p,
            c.strong_p,
            share(t.weak_q_over_p),
            share(c.weak_q_over_p),
            fabric(t.strong_fabric),
            fabric(c.strong_fabric),
            fabric(t.weak_fabric),
            fabric(c.weak_fabric),
        );
    }
    let medians = |m: &BTreeMap<usize, ForceNetworks>| {
        [
            median(m.values().map(|n| n.strong_contacts)),
            median(m.values().map(|n| n.strong_p)),
            median(m.values().filter_map(|n| n.weak_q_over_p)),
        ]
    };
    let (t, c) = (medians(&truth.all), medians(ours));
    let _ = writeln!(
        md,
        "| {test} | median | | {} / {} | {} / {} | {} / {} | | |",
        share(t[0]),
        share(c[0]),
        share(t[1]),
        share(c[1]),
        share(t[2]),
        share(c[2]),
    );
}

/// One quantity of the figure, read off a state's networks.
type Quantity = fn(&ForceNetworks) -> Option<f64>;

/// a_c of a network along the vertical, `a cos 2 (theta - 90 deg)`: positive where its
/// contacts lean toward the vertical (the biaxial test's major direction), negative across it.
fn vertical(h: Harmonic) -> f64 {
    -h.vector()[0]
}

/// The biaxial test's strong-network shares and the networks' vertical fabric against strain:
/// the truth's solid, CDM's from pixels dashed.
fn figure(
    ctx: &Context,
    md: &mut String,
    test: &str,
    ev: &Evolution,
    truth: &Truth,
    ours: &BTreeMap<usize, ForceNetworks>,
) -> anyhow::Result<()> {
    let x: Vec<f64> = ev.strain.iter().map(|e| 100.0 * e).collect();
    let column = |m: &BTreeMap<usize, ForceNetworks>, f: Quantity| {
        (0..x.len())
            .map(|k| m.get(&k).and_then(f).unwrap_or(f64::NAN))
            .collect::<Vec<f64>>()
    };
    let quantities: [(&str, [u8; 3], Quantity); 5] = [
        ("share of contacts", plots::MACHINE, |n| {
            Some(n.strong_contacts)
        }),
        ("share of p", plots::TRUTH, |n| Some(n.strong_p)),
        ("weak q / p", plots::CDM, |n| n.weak_q_over_p),
        ("a_c strong, vertical", plots::CEM, |n| {
            Some(vertical(n.strong_fabric))
        }),
        ("a_c weak, vertical", plots::MARKED, |n| {
            Some(vertical(n.weak_fabric))
        }),
    ];
    let curves: Vec<(String, [u8; 3], bool, Vec<f64>)> = quantities
        .iter()
        .flat_map(|&(label, colour, f)| {
            [
                (
                    format!("{label}, truth"),
                    colour,
                    false,
                    column(&truth.all, f),
                ),
                (format!("{label}, CDM"), colour, true, column(ours, f)),
            ]
        })
        .collect();
    let series = curves
        .iter()
        .map(|(label, colour, dashed, y)| Series {
            label: label.clone(),
            x: &x,
            y,
            colour: *colour,
            width: 2,
            dashed: *dashed,
            markers: false,
        })
        .collect();
    let (path, figure) = ctx.figure(
        &format!("pixels_{test}_force_networks.png"),
        &format!(
            "{test} test: the strong network's shares and both networks' vertical a_c against strain, truth (solid) and CDM from pixels (dashed)"
        ),
    )?;
    plots::line_chart(
        &path,
        &LineChart {
            title: "Strong and weak force networks: truth against CDM from pixels",
            x_label: "vertical strain ε_yy (%)",
            y_label: "share / anisotropy",
            series,
            y_range: None,
            log_x: false,
            log_y: false,
            legend: SeriesLabelPosition::MiddleRight,
        },
    )?;
    md.push_str(&figure);
    md.push('\n');
    Ok(())
}
