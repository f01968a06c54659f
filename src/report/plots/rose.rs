//! Rose diagrams of one state's contacts (the classic picture of a granular fabric,
//! Rothenburg & Bathurst 1989): how many contacts point in each direction, and how much mean
//! normal force they carry, each bin drawn at theta and theta + pi, beside the second-harmonic
//! fit that `fabric.csv` reports (1 + a cos 2(theta - theta_0)).

use super::rgb;
use crate::mechanics::fabric::{DirectionBin, Harmonic};
use crate::report::{DrawResult, FAMILY, ReportError, render_png};
use plotters::coord::Shift;
use plotters::prelude::*;
use std::f64::consts::PI;
use std::path::Path;

/// One state's rose: the contacts binned over [0, pi) and their fitted harmonics.
#[derive(Debug, Clone)]
pub struct Rose<'a> {
    pub title: &'a str,
    pub bins: &'a [DirectionBin],
    pub fabric: Harmonic,
    pub normal: Harmonic,
    pub colour: [u8; 3],
}

/// Direction bins of a rose diagram over [0, pi) (10 degrees each).
pub const ROSE_BINS: usize = 18;

/// Size of a rose diagram: two square panels side by side (px).
const SIZE: (u32, u32) = (1300, 700);

/// Arc points per bin edge-to-edge.
const ARC: usize = 8;

/// Draw the two panels: contacts per direction over the isotropic density (bins x share), and
/// each bin's mean normal force over the mean of all.
pub fn rose_diagram(path: &Path, r: &Rose) -> Result<(), ReportError> {
    let total: usize = r.bins.iter().map(|b| b.contacts).sum();
    let fn_total: f64 = r.bins.iter().map(|b| b.fn_sum).sum();
    let n = r.bins.len() as f64;
    let density: Vec<f64> = r
        .bins
        .iter()
        .map(|b| n * b.contacts as f64 / total.max(1) as f64)
        .collect();
    let mean_fn = fn_total / total.max(1) as f64;
    let force: Vec<f64> = r
        .bins
        .iter()
        .map(|b| {
            if b.contacts == 0 || mean_fn <= 0.0 {
                0.0
            } else {
                b.fn_sum / b.contacts as f64 / mean_fn
            }
        })
        .collect();
    render_png(path, SIZE, None, |root| {
        let root = root.titled(r.title, (FAMILY, 24))?;
        let (left, right) = root.split_horizontally(SIZE.0 / 2);
        panel(
            &left,
            &format!("contacts per direction ({total}; 1 = isotropic), a_c fit"),
            &density,
            (r.fabric, 1.0),
            r.colour,
        )?;
        // the fit is of the directional mean <f>, which is <f_n> / (1 + A_c . A_n / 2)
        let (c, a) = (r.fabric.vector(), r.normal.vector());
        let directional = 1.0 / (1.0 + 0.5 * (c[0] * a[0] + c[1] * a[1]));
        panel(
            &right,
            "mean normal force per direction / <f_n>, a_n fit",
            &force,
            (r.normal, directional),
            r.colour,
        )
    })
}

/// One polar panel: the bins as wedges at theta and theta + pi, reference circles, and the fit
/// `scale` (1 + a cos 2(theta - theta_0)).
fn panel(
    area: &DrawingArea<BitMapBackend<'_>, Shift>,
    caption: &str,
    values: &[f64],
    (fit, scale): (Harmonic, f64),
    colour: [u8; 3],
) -> DrawResult {
    let fitted = |theta: f64| scale * (1.0 + fit.amplitude * (2.0 * (theta - fit.angle)).cos());
    let reach = values
        .iter()
        .copied()
        .chain([scale * (1.0 + fit.amplitude)])
        .fold(1.0, f64::max)
        * 1.1;
    let mut chart = ChartBuilder::on(area)
        .caption(caption, (FAMILY, 17))
        .margin(20)
        .build_cartesian_2d(-reach..reach, -reach..reach)?;
    let point = |rho: f64, theta: f64| (rho * theta.cos(), rho * theta.sin());
    let width = PI / values.len().max(1) as f64;
    for (b, &v) in values.iter().enumerate() {
        for half in [0.0, PI] {
            let start = b as f64 * width + half;
            let mut wedge = vec![(0.0, 0.0)];
            wedge.extend((0..=ARC).map(|k| point(v, start + width * k as f64 / ARC as f64)));
            chart.draw_series(std::iter::once(Polygon::new(
                wedge.clone(),
                rgb(colour).mix(0.45).filled(),
            )))?;
            wedge.push((0.0, 0.0));
            chart.draw_series(std::iter::once(PathElement::new(wedge, rgb(colour))))?;
        }
    }
    let grey = RGBColor(150, 150, 150);
    let mut ring = 0.5;
    while ring < reach {
        let circle: Vec<(f64, f64)> = (0..=180)
            .map(|k| point(ring, 2.0 * PI * k as f64 / 180.0))
            .collect();
        chart.draw_series(std::iter::once(PathElement::new(circle, grey)))?;
        chart.draw_series(std::iter::once(Text::new(
            format!("{ring}"),
            point(ring, 0.25),
            (FAMILY, 14).into_font().color(&grey),
        )))?;
        ring += 0.5;
    }
    for (a, b) in [((-reach, 0.0), (reach, 0.0)), ((0.0, -reach), (0.0, reach))] {
        chart.draw_series(std::iter::once(PathElement::new(vec![a, b], grey)))?;
    }
    let curve: Vec<(f64, f64)> = (0..=360)
        .map(|k| {
            let theta = 2.0 * PI * k as f64 / 360.0;
            point(fitted(theta), theta)
        })
        .collect();
    chart.draw_series(std::iter::once(PathElement::new(
        curve,
        BLACK.stroke_width(2),
    )))?;
    Ok(())
}
