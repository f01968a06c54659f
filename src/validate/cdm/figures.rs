//! The section's figures: r_n against strain (Fig. 4), the error CDFs, fixed components
//! (Fig. 5b), perturbed networks and their breakdowns (Fig. 6), the strength of added contacts,
//! speed against accuracy and a wrong friction coefficient.

use super::runs::{ForceScore, Run, Start, normalised_errors, score_forces};
use super::studies::{Perturbation, SpeedPoint, StrainSeries, Wrong};
use super::truth::{Case, TruthState};
use super::{BLACK, KAPPA_COLOURS, RN_TOLERANCE};
use crate::mechanics::mean_normal_force;
use crate::report::plots::{LineChart, Series, empirical_cdf, line_chart};
use crate::validate::{Context, number};
use plotters::chart::SeriesLabelPosition;
use std::collections::BTreeMap;

pub(super) fn series<'a>(
    label: impl Into<String>,
    x: &'a [f64],
    y: &'a [f64],
    colour: [u8; 3],
    dashed: bool,
    markers: bool,
) -> Series<'a> {
    Series {
        label: label.into(),
        x,
        y,
        colour,
        width: 2,
        dashed,
        markers,
    }
}

/// A chart with the usual settings (linear axes, fitted range, legend lower left).
fn chart<'a>(title: &'a str, x_label: &'a str, y_label: &'a str) -> LineChart<'a> {
    LineChart {
        title,
        x_label,
        y_label,
        series: Vec::new(),
        y_range: None,
        log_x: false,
        log_y: false,
        legend: SeriesLabelPosition::LowerLeft,
    }
}

/// Draw a chart into the report's figures; the markdown that shows it.
pub(super) fn draw(
    ctx: &Context,
    file: &str,
    caption: &str,
    c: &LineChart,
) -> anyhow::Result<String> {
    let (path, md) = ctx.figure(file, caption)?;
    line_chart(&path, c)?;
    Ok(md)
}

/// Values of one kind per run.
pub(super) fn column(
    runs: &[&Run],
    truth: &[&TruthState],
    f: impl Fn(&ForceScore) -> f64,
) -> Vec<f64> {
    runs.iter()
        .zip(truth)
        .map(|(r, t)| f(&score_forces(&r.forces, &t.truth)))
        .collect()
}

/// Fig. 4a (r_n against strain, three kappa, zero and elastic starts) and 5a (r_t too).
pub(super) fn strain_figure(
    ctx: &Context,
    cases: &[Case],
    ss: &StrainSeries,
) -> anyhow::Result<String> {
    let mut data = Vec::new();
    for (c, runs) in cases.iter().zip(&ss.runs) {
        let truth: Vec<&TruthState> = c.series.iter().map(|&s| c.state(s)).collect();
        let eps: Vec<f64> = truth.iter().map(|t| 100.0 * t.eps_yy).collect();
        let zero: Vec<&Run> = runs.iter().map(|r| &r.0).collect();
        let elastic: Vec<&Run> = runs.iter().map(|r| &r.1).collect();
        data.push((
            eps,
            column(&zero, &truth, |s| s.r_n),
            column(&elastic, &truth, |s| s.r_n),
            column(&zero, &truth, |s| s.r_t),
        ));
    }
    let mut c = chart(
        "CDM: r_n against strain (paper Fig. 4a); r_t thin",
        "vertical strain (%)",
        "Pearson r",
    );
    for (k, (case, d)) in cases.iter().zip(&data).enumerate() {
        let col = KAPPA_COLOURS[k];
        let kappa = number(case.kappa);
        c.series.push(series(
            format!("r_n zero start, kappa {kappa}"),
            &d.0,
            &d.1,
            col,
            false,
            true,
        ));
        c.series.push(series(
            format!("r_n elastic start, kappa {kappa}"),
            &d.0,
            &d.2,
            col,
            true,
            false,
        ));
        c.series.push(Series {
            width: 1,
            ..series(
                format!("r_t zero start, kappa {kappa}"),
                &d.0,
                &d.3,
                col,
                true,
                true,
            )
        });
    }
    draw(
        ctx,
        "cdm_rn_strain.png",
        "CDM r_n against strain, three kappa",
        &c,
    )
}

/// A chart of two CDFs per case (solid and dashed, in the case's colour).
struct CdfFigure<'a> {
    file: &'a str,
    caption: &'a str,
    title: &'a str,
    x_label: &'a str,
    y_label: &'a str,
    /// Legend of the solid and the dashed curve, before ", kappa K".
    labels: [&'a str; 2],
}

fn cdf_figure(
    ctx: &Context,
    cases: &[Case],
    f: &CdfFigure,
    values: &[[Vec<f64>; 2]],
) -> anyhow::Result<String> {
    let cdfs: Vec<[(Vec<f64>, Vec<f64>); 2]> = values
        .iter()
        .map(|[a, b]| [empirical_cdf(a), empirical_cdf(b)])
        .collect();
    let mut c = chart(f.title, f.x_label, f.y_label);
    c.legend = SeriesLabelPosition::LowerRight;
    for (k, (case, d)) in cases.iter().zip(&cdfs).enumerate() {
        let kappa = number(case.kappa);
        for (dashed, (label, cdf)) in [false, true].into_iter().zip(f.labels.iter().zip(d)) {
            c.series.push(series(
                format!("{label}, kappa {kappa}"),
                &cdf.0,
                &cdf.1,
                KAPPA_COLOURS[k],
                dashed,
                false,
            ));
        }
    }
    draw(ctx, f.file, f.caption, &c)
}

/// Fig. 4b: the CDF of the normalised normal-force error at the isotropic state.
pub(super) fn error_cdf_figure(
    ctx: &Context,
    cases: &[Case],
    ss: &StrainSeries,
) -> anyhow::Result<String> {
    let values: Vec<[Vec<f64>; 2]> = cases
        .iter()
        .zip(&ss.runs)
        .map(|(c, runs)| {
            let t = &c.isotropic().truth;
            [
                normalised_errors(&runs[0].0.forces, t),
                normalised_errors(&runs[0].1.forces, t),
            ]
        })
        .collect();
    let f = CdfFigure {
        file: "cdm_error_cdf.png",
        caption: "CDF of the normalised normal-force error",
        title: "CDF of abs(fn - fn_true) / <fn_true>, isotropic state (paper Fig. 4b)",
        x_label: "normalised normal-force error",
        y_label: "P(error <= x)",
        labels: ["zero start", "elastic start"],
    };
    cdf_figure(ctx, cases, &f, &values)
}

/// Fig. 5: r_n, r_t from zero, r_t with fn fixed at the truth, r_n with ft fixed.
pub(super) fn fixed_figure(
    ctx: &Context,
    case: &Case,
    zero: &[(Run, Run)],
    fixed: &[(Run, Run)],
) -> anyhow::Result<String> {
    let truth: Vec<&TruthState> = case.series.iter().map(|&s| case.state(s)).collect();
    let eps: Vec<f64> = truth.iter().map(|t| 100.0 * t.eps_yy).collect();
    let z: Vec<&Run> = zero.iter().map(|r| &r.0).collect();
    let fn_fixed: Vec<&Run> = fixed.iter().map(|r| &r.0).collect();
    let ft_fixed: Vec<&Run> = fixed.iter().map(|r| &r.1).collect();
    let ys = [
        column(&z, &truth, |s| s.r_n),
        column(&z, &truth, |s| s.r_t),
        column(&fn_fixed, &truth, |s| s.r_t),
        column(&ft_fixed, &truth, |s| s.r_n),
    ];
    let title = format!(
        "CDM, kappa {}: zero start and truth-fixed parts (paper Fig. 5)",
        number(case.kappa)
    );
    let mut c = chart(&title, "vertical strain (%)", "Pearson r");
    let labels = [
        ("r_n, zero start", KAPPA_COLOURS[0], false),
        ("r_t, zero start", KAPPA_COLOURS[1], false),
        ("r_t, fn fixed at truth", KAPPA_COLOURS[1], true),
        ("r_n, ft fixed at truth", KAPPA_COLOURS[0], true),
    ];
    for ((label, col, dashed), y) in labels.into_iter().zip(&ys) {
        c.series.push(series(label, &eps, y, col, dashed, true));
    }
    draw(
        ctx,
        "cdm_fixed.png",
        "CDM r_n, r_t from zero and with one part fixed at the truth",
        &c,
    )
}

/// The r_n of each perturbation percentage (trials averaged) from one start, signed x, the
/// unperturbed network at 0: by threshold (added and loosest removed) or at random (removed).
pub(super) fn perturbation_curve(
    p: &[Perturbation],
    r_n0: f64,
    random: bool,
    start: Start,
) -> (Vec<f64>, Vec<f64>) {
    let mut by: BTreeMap<i64, Vec<f64>> = BTreeMap::new();
    for q in p
        .iter()
        .filter(|q| matches!(q.wrong, Wrong::Random(_)) == random && q.start == start)
    {
        by.entry((q.percent * 100.0).round() as i64)
            .or_default()
            .push(q.score.r_n);
    }
    by.entry(0).or_default().push(r_n0);
    by.into_iter()
        .map(|(k, v)| (k as f64 / 100.0, v.iter().sum::<f64>() / v.len() as f64))
        .unzip()
}

/// The first x on each side of `centre` (nearest first) whose y differs from `y0` by more
/// than [`RN_TOLERANCE`]: the breakdown points, as (x, y) pairs, above `centre` first.
pub(super) fn breakdowns(x: &[f64], y: &[f64], centre: f64, y0: f64) -> Vec<(f64, f64)> {
    let mut order: Vec<usize> = (0..x.len()).collect();
    order.sort_by(|&a, &b| (x[a] - centre).abs().total_cmp(&(x[b] - centre).abs()));
    let first = |above: bool| {
        order
            .iter()
            .copied()
            .filter(|&k| if above { x[k] > centre } else { x[k] < centre })
            .find(|&k| (y[k] - y0).abs() > RN_TOLERANCE)
            .map(|k| (x[k], y[k]))
    };
    [first(true), first(false)].into_iter().flatten().collect()
}

/// Points as one marker-only series: a gap (NaN) after each, so no line joins them.
pub(super) fn markers(points: impl Iterator<Item = (f64, f64)>) -> (Vec<f64>, Vec<f64>) {
    points.flat_map(|p| [p, (f64::NAN, f64::NAN)]).unzip()
}

/// The breakdown points of a chart, in black.
fn push_breakdowns<'a>(c: &mut LineChart<'a>, marks: &'a (Vec<f64>, Vec<f64>)) {
    c.series.push(series(
        format!("breakdown: r_n changed by > {RN_TOLERANCE}"),
        &marks.0,
        &marks.1,
        BLACK,
        false,
        true,
    ));
}

/// One curve: signed percentages and r_n.
type Curve = (Vec<f64>, Vec<f64>);

/// One Fig. 6 curve of a case: how the network was made wrong, from which start, and r_n on
/// the true network from that start.
pub(super) struct WrongCurve {
    pub(super) label: &'static str,
    pub(super) start: Start,
    pub(super) random: bool,
    pub(super) curve: Curve,
    pub(super) r_n0: f64,
    /// Drawn dashed and without markers, to tell the curves of one kappa apart.
    pub(super) dashed: bool,
    pub(super) markers: bool,
}

impl WrongCurve {
    pub(super) fn breakdowns(&self) -> Vec<(f64, f64)> {
        breakdowns(&self.curve.0, &self.curve.1, 0.0, self.r_n0)
    }
}

/// Fig. 6 with item 6's breakdown points: r_n against the signed percentage of wrong contacts.
pub(super) fn perturbation_figure(
    ctx: &Context,
    cases: &[Case],
    curves: &[Vec<WrongCurve>],
) -> anyhow::Result<String> {
    let marks = markers(curves.iter().flatten().flat_map(WrongCurve::breakdowns));
    let mut c = chart(
        "CDM r_n against wrong contacts (paper Fig. 6): removed < 0 < added",
        "contacts added (+) or removed (-), % of the true network",
        "Pearson r_n on the common contacts",
    );
    for (k, (case, rows)) in cases.iter().zip(curves).enumerate() {
        for w in rows {
            c.series.push(series(
                format!("{}, kappa {}", w.label, number(case.kappa)),
                &w.curve.0,
                &w.curve.1,
                KAPPA_COLOURS[k],
                w.dashed,
                w.markers,
            ));
        }
    }
    push_breakdowns(&mut c, &marks);
    draw(
        ctx,
        "cdm_contacts.png",
        "CDM r_n against the percentage of added and removed contacts, breakdown marked",
        &c,
    )
}

/// fn / `<fn>` of the added contacts of a perturbation (and of the original ones, for scale).
pub(super) fn added_strength(p: &Perturbation) -> (Vec<f64>, Vec<f64>) {
    let mean = mean_normal_force(&p.run.forces);
    let (mut added, mut kept) = (Vec::new(), Vec::new());
    for (f, o) in p.run.forces.iter().zip(&p.net.origin) {
        let v = f.fn_ / mean;
        if o.is_some() {
            kept.push(v);
        } else {
            added.push(v);
        }
    }
    (added, kept)
}

/// Fig. 8: CDF of the normal force carried by the added contacts at +10 %.
pub(super) fn strength_figure(
    ctx: &Context,
    cases: &[Case],
    strengths: &[(Vec<f64>, Vec<f64>)],
) -> anyhow::Result<String> {
    let values: Vec<[Vec<f64>; 2]> = strengths
        .iter()
        .map(|(a, k)| [a.clone(), k.clone()])
        .collect();
    let f = CdfFigure {
        file: "cdm_added_strength.png",
        caption: "CDF of the normal force carried by the added contacts",
        title: "CDF of fn / <fn> on the added contacts, +10 % contacts (paper Fig. 8)",
        x_label: "fn / <fn>",
        y_label: "P(fn / <fn> <= x)",
        labels: ["added contacts", "true contacts"],
    };
    cdf_figure(ctx, cases, &f, &values)
}

/// Item 5: wall time against error, one curve per family, the default marked.
pub(super) fn speed_figure(
    ctx: &Context,
    case: &Case,
    points: &[SpeedPoint],
) -> anyhow::Result<String> {
    let fams = ["tolerance", "sweep cap", "start"];
    let data: Vec<(Vec<f64>, Vec<f64>)> = fams
        .iter()
        .map(|f| {
            let pts = points
                .iter()
                .filter(|p| p.setting.family == *f)
                .map(|p| (p.ms, p.score.error_mean));
            // The starts are separate settings, not a curve: points only.
            if *f == "start" {
                markers(pts)
            } else {
                pts.unzip()
            }
        })
        .collect();
    let (dx, dy): (Vec<f64>, Vec<f64>) = points
        .iter()
        .filter(|p| p.setting.default)
        .map(|p| (p.ms, p.score.error_mean))
        .unzip();
    let title = format!(
        "CDM speed against accuracy, kappa {}, isotropic state",
        number(case.kappa)
    );
    let mut c = chart(
        &title,
        "wall time per state (ms)",
        "mean abs(fn - fn_true) / <fn_true>",
    );
    c.log_x = true;
    c.legend = SeriesLabelPosition::UpperRight;
    let looks = [
        ("tolerances x 100 ... x 0.1", KAPPA_COLOURS[0], false, 2),
        ("sweep cap 30 ... 3000", KAPPA_COLOURS[1], true, 2),
        (
            "starts (SOR, elastic, steps, selection)",
            KAPPA_COLOURS[2],
            false,
            0,
        ),
    ];
    for ((label, col, dashed, width), d) in looks.into_iter().zip(&data) {
        c.series.push(Series {
            width,
            ..series(label, &d.0, &d.1, col, dashed, true)
        });
    }
    c.series.push(Series {
        width: 0,
        ..series("default (zero start)", &dx, &dy, BLACK, false, true)
    });
    draw(
        ctx,
        "cdm_speed.png",
        "CDM wall time against error, default marked",
        &c,
    )
}

/// Item 6: r_n and r_t against mu assumed / mu true, breakdown marked.
pub(super) fn friction_figure(
    ctx: &Context,
    cases: &[Case],
    factors: &[f64],
    runs: &[Vec<(Run, ForceScore)>],
) -> anyhow::Result<String> {
    let at_truth = factors.iter().position(|&f| f == 1.0).unwrap_or(0);
    let data: Vec<[Vec<f64>; 2]> = runs
        .iter()
        .map(|r| {
            [
                r.iter().map(|x| x.1.r_n).collect(),
                r.iter().map(|x| x.1.r_t).collect(),
            ]
        })
        .collect();
    let marks = markers(
        data.iter()
            .flat_map(|d| breakdowns(factors, &d[0], 1.0, d[0][at_truth])),
    );
    let mut c = chart(
        "CDM with a wrong friction coefficient, isotropic state",
        "mu assumed by CDM / true mu",
        "Pearson r",
    );
    c.log_x = true;
    for (k, (case, d)) in cases.iter().zip(&data).enumerate() {
        let kappa = number(case.kappa);
        let col = KAPPA_COLOURS[k];
        c.series.push(series(
            format!("r_n, kappa {kappa}"),
            factors,
            &d[0],
            col,
            false,
            true,
        ));
        c.series.push(series(
            format!("r_t, kappa {kappa}"),
            factors,
            &d[1],
            col,
            true,
            true,
        ));
    }
    push_breakdowns(&mut c, &marks);
    draw(
        ctx,
        "cdm_friction.png",
        "CDM r_n, r_t against the friction coefficient assumed",
        &c,
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn breakdown_is_the_first_change_beyond_the_tolerance_each_way() {
        let x = [-10.0, -5.0, 0.0, 5.0, 10.0];
        let y = [0.80, 0.89, 0.90, 0.895, 0.85];
        assert_eq!(
            breakdowns(&x, &y, 0.0, 0.90),
            vec![(10.0, 0.85), (-10.0, 0.80)]
        );
        assert!(breakdowns(&x, &[0.9; 5], 0.0, 0.9).is_empty());
        let f = [0.5, 1.0, 2.0, 4.0];
        assert_eq!(
            breakdowns(&f, &[0.85, 0.9, 0.89, 0.8], 1.0, 0.9),
            vec![(4.0, 0.8), (0.5, 0.85)]
        );
    }
}
