//! The section's charts ([`Curve`], [`Axes`], [`draw`]) and where a curve crosses a threshold
//! (the breakdowns under noise and a wrong k_t / k_n).

use super::checks::true_kt_index;
use super::truth::Scene;
use super::{BREAK_RN, BREAK_RT, KT_FACTORS, NOISE_PX};
use crate::report::plots::{LineChart, Series, line_chart};
use crate::validate::Context;
use plotters::chart::SeriesLabelPosition;

/// One curve of a chart, owning its points.
pub(super) struct Curve {
    label: String,
    x: Vec<f64>,
    y: Vec<f64>,
    colour: [u8; 3],
    dashed: bool,
    markers: bool,
}

impl Curve {
    pub(super) fn line(
        label: impl Into<String>,
        x: Vec<f64>,
        y: Vec<f64>,
        colour: [u8; 3],
    ) -> Curve {
        Curve {
            label: label.into(),
            x,
            y,
            colour,
            dashed: false,
            markers: false,
        }
    }

    pub(super) fn dashed(mut self) -> Curve {
        self.dashed = true;
        self
    }

    pub(super) fn markers(mut self) -> Curve {
        self.markers = true;
        self
    }

    /// r against the vertical strain (%) at the states where CEM ran.
    pub(super) fn against_strain(
        label: impl Into<String>,
        s: &Scene,
        r: &[f64],
        colour: [u8; 3],
    ) -> Curve {
        let (x, y) = s
            .strain
            .iter()
            .zip(r)
            .filter(|(_, r)| r.is_finite())
            .map(|(e, r)| (100.0 * e, *r))
            .unzip();
        Curve::line(label, x, y, colour)
    }

    /// Separate points (no line between them) at `(x, y)`.
    pub(super) fn points(label: impl Into<String>, at: &[(f64, f64)], colour: [u8; 3]) -> Curve {
        let mut x = Vec::new();
        let mut y = Vec::new();
        for &(a, b) in at {
            x.extend([a, f64::NAN]);
            y.extend([b, f64::NAN]);
        }
        Curve::line(label, x, y, colour).markers()
    }
}

/// The axes of a chart.
pub(super) struct Axes<'a> {
    pub(super) title: &'a str,
    pub(super) x_label: &'a str,
    pub(super) y_label: &'a str,
    pub(super) log_x: bool,
    pub(super) legend: SeriesLabelPosition,
}

/// Draw `curves` into figure `file` of the report; the markdown that shows it.
pub(super) fn draw(
    ctx: &Context,
    file: &str,
    caption: &str,
    axes: &Axes,
    curves: &[Curve],
) -> anyhow::Result<String> {
    let (path, link) = ctx.figure(file, caption)?;
    let series = curves
        .iter()
        .map(|c| Series {
            label: c.label.clone(),
            x: &c.x,
            y: &c.y,
            colour: c.colour,
            width: 2,
            dashed: c.dashed,
            markers: c.markers,
        })
        .collect();
    line_chart(
        &path,
        &LineChart {
            title: axes.title,
            x_label: axes.x_label,
            y_label: axes.y_label,
            series,
            y_range: None,
            log_x: axes.log_x,
            log_y: false,
            legend: axes.legend.clone(),
        },
    )?;
    Ok(link)
}

/// Where `r` (one value per level, levels increasing away from the first) first falls below
/// `threshold`, interpolated between the two levels around it (in log level, linearly from
/// a level 0); the first level if r is already below there; None if it never falls.
pub(super) fn crossing(levels: &[f64], r: &[f64], threshold: f64) -> Option<f64> {
    let l = r.iter().position(|&v| below(v, threshold))?;
    if l == 0 {
        return Some(levels[0]);
    }
    let (a, b) = (levels[l - 1], levels[l]);
    let t = if r[l].is_nan() {
        1.0
    } else {
        ((r[l - 1] - threshold) / (r[l - 1] - r[l])).clamp(0.0, 1.0)
    };
    Some(if a > 0.0 {
        (a.ln() + t * (b.ln() - a.ln())).exp()
    } else {
        t * b
    })
}

/// Where r_t of a wrong k_t / k_n (one value per [`KT_FACTORS`]) falls below [`BREAK_RT`]:
/// the factor below the MD's and the one above (None where it stays above).
pub(super) fn kt_breakdown(r_t: &[f64]) -> (Option<f64>, Option<f64>) {
    let i = true_kt_index();
    let rev = |v: &[f64]| v.iter().rev().copied().collect::<Vec<f64>>();
    let low = crossing(&rev(&KT_FACTORS[..=i]), &rev(&r_t[..=i]), BREAK_RT);
    let high = crossing(&KT_FACTORS[i..], &r_t[i..], BREAK_RT);
    (low, high)
}

/// Whether r is below a threshold (an undefined r is).
pub(super) fn below(r: f64, threshold: f64) -> bool {
    r < threshold || r.is_nan()
}

/// The breakdown noise of a scene: where r_t falls below [`BREAK_RT`], where r_n falls below
/// [`BREAK_RN`].
pub(super) fn breakdown(noise: &[(f64, f64)]) -> (Option<f64>, Option<f64>) {
    let r_n: Vec<f64> = noise.iter().map(|r| r.0).collect();
    let r_t: Vec<f64> = noise.iter().map(|r| r.1).collect();
    (
        crossing(&NOISE_PX, &r_t, BREAK_RT),
        crossing(&NOISE_PX, &r_n, BREAK_RN),
    )
}
