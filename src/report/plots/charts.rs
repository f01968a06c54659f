//! Charts: curves against strain or value (line charts, stress evolution of machine and Weber
//! stresses, Fig. 10; CDF of the distance from equilibrium, Fig. 11; Pearson r of fn and ft,
//! Figs. 2-5; the distribution of the normal forces, beyond the paper). A non-finite point is a gap in its curve.

use super::{CHART_SIZE, MACHINE, rgb};
use crate::mechanics::histogram_density;
use crate::report::{FAMILY, ReportError, render_png};
use plotters::chart::SeriesLabelPosition;
use plotters::prelude::*;
use std::path::Path;

/// One curve of a chart; points with a non-finite coordinate are gaps.
#[derive(Debug, Clone)]
pub struct Series<'a> {
    /// The legend's text; "" leaves the curve out of the legend.
    pub label: String,
    pub x: &'a [f64],
    pub y: &'a [f64],
    pub colour: [u8; 3],
    /// Line width (px).
    pub width: u32,
    pub dashed: bool,
    pub markers: bool,
}

/// A chart of curves in one frame.
#[derive(Debug, Clone)]
pub struct LineChart<'a> {
    pub title: &'a str,
    pub x_label: &'a str,
    pub y_label: &'a str,
    pub series: Vec<Series<'a>>,
    /// Fixed y range; `None` = fit the data.
    pub y_range: Option<(f64, f64)>,
    /// Logarithmic x axis (non-positive x are left out).
    pub log_x: bool,
    /// Logarithmic y axis (non-positive y are left out; `y_range` is then in log10 units).
    pub log_y: bool,
    pub legend: SeriesLabelPosition,
}

/// The runs of consecutive plottable points of a series, x already on the axis' scale.
fn runs(s: &Series, log_x: bool, log_y: bool) -> Vec<Vec<(f64, f64)>> {
    let mut out: Vec<Vec<(f64, f64)>> = vec![Vec::new()];
    for (&x, &y) in s.x.iter().zip(s.y) {
        let x = if log_x { x.log10() } else { x };
        let y = if log_y { y.log10() } else { y };
        if x.is_finite() && y.is_finite() {
            out.last_mut().expect("never empty").push((x, y));
        } else if !out.last().expect("never empty").is_empty() {
            out.push(Vec::new());
        }
    }
    out.retain(|r| !r.is_empty());
    out
}

/// A padded range over values; a degenerate or empty one is widened to something drawable.
fn span(values: impl Iterator<Item = f64>, pad: f64) -> (f64, f64) {
    let (lo, hi) = values.fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), v| {
        (a.min(v), b.max(v))
    });
    if !lo.is_finite() {
        return (0.0, 1.0);
    }
    let d = if hi > lo {
        (hi - lo) * pad
    } else {
        0.5 * lo.abs().max(1e-12)
    };
    (lo - d, hi + d)
}

/// Tick label of a log-scale axis at log10 value `v`.
fn log_label(v: f64) -> String {
    if (v - v.round()).abs() < 1e-9 {
        format!("1e{}", v.round())
    } else {
        format!("{:.1e}", 10f64.powf(v))
    }
}

/// Tick label of a linear axis spanning `range`: fixed point for ordinary magnitudes, exponent
/// otherwise; a tick within rounding of zero (1e-9 of the span, as in 0.2 * 3 - 0.6) is 0.
fn linear_label(v: f64, range: (f64, f64)) -> String {
    let a = v.abs();
    if a <= 1e-9 * (range.1 - range.0).abs() {
        return "0".into();
    }
    if !(1e-2..1e4).contains(&a) {
        format!("{v:.1e}")
    } else {
        let s = format!("{v:.3}");
        s.trim_end_matches('0').trim_end_matches('.').to_string()
    }
}

/// Draw a line chart.
pub fn line_chart(path: &Path, c: &LineChart) -> Result<(), ReportError> {
    let all: Vec<Vec<Vec<(f64, f64)>>> =
        c.series.iter().map(|s| runs(s, c.log_x, c.log_y)).collect();
    let points = || all.iter().flatten().flatten();
    let xr = span(points().map(|p| p.0), 0.02);
    let yr = c
        .y_range
        .unwrap_or_else(|| span(points().map(|p| p.1), 0.05));
    render_png(path, CHART_SIZE, None, |root| {
        let mut chart = ChartBuilder::on(root)
            .caption(c.title, (FAMILY, 24))
            .margin(15)
            .x_label_area_size(50)
            .y_label_area_size(80)
            .build_cartesian_2d(xr.0..xr.1, yr.0..yr.1)?;
        let x_fmt = |v: &f64| {
            if c.log_x {
                log_label(*v)
            } else {
                linear_label(*v, xr)
            }
        };
        let y_fmt = |v: &f64| {
            if c.log_y {
                log_label(*v)
            } else {
                linear_label(*v, yr)
            }
        };
        chart
            .configure_mesh()
            .x_desc(c.x_label)
            .y_desc(c.y_label)
            .label_style((FAMILY, 15))
            .axis_desc_style((FAMILY, 17))
            .x_label_formatter(&x_fmt)
            .y_label_formatter(&y_fmt)
            .draw()?;
        for (s, runs) in c.series.iter().zip(&all) {
            let style = rgb(s.colour).stroke_width(s.width);
            for (k, run) in runs.iter().enumerate() {
                let drawn = if s.dashed {
                    chart.draw_series(DashedLineSeries::new(run.iter().copied(), 10, 6, style))?
                } else {
                    chart.draw_series(LineSeries::new(run.iter().copied(), style))?
                };
                if k == 0 && !s.label.is_empty() {
                    let dashed = s.dashed;
                    drawn.label(s.label.clone()).legend(move |(x, y)| {
                        let end = if dashed { x + 10 } else { x + 24 };
                        PathElement::new(vec![(x, y), (end, y)], style)
                    });
                }
                if s.markers {
                    chart.draw_series(
                        run.iter()
                            .map(|&p| Circle::new(p, 3, rgb(s.colour).filled())),
                    )?;
                }
            }
        }
        chart
            .configure_series_labels()
            .position(c.legend.clone())
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK)
            .label_font((FAMILY, 15))
            .draw()?;
        Ok(())
    })
}

/// The Weber stresses of one method over the states (Pa; NaN where it did not run).
#[derive(Debug, Clone, Copy)]
pub struct MethodStress<'a> {
    pub method: &'a str,
    pub colour: [u8; 3],
    pub sigma_xx_pa: &'a [f64],
    pub sigma_yy_pa: &'a [f64],
    /// The standard deviations of sigma_xx and sigma_yy over the uncertainty members (Pa;
    /// NaN where there are none).
    pub spread_pa: [&'a [f64]; 2],
}

/// Stress evolution (paper Fig. 10): machine sigma_xx (dashed) and sigma_yy (solid), wide,
/// against each method's Weber stresses (thin, with markers) and, where a method has a
/// spread, its band of two spreads either side (thin, no markers), in kPa, over `x` (strain,
/// time or state); a machine component that is NaN throughout (not measured) is left out.
pub fn stress_evolution(
    path: &Path,
    x_label: &str,
    x: &[f64],
    machine_xx_pa: &[f64],
    machine_yy_pa: &[f64],
    methods: &[MethodStress],
) -> Result<(), ReportError> {
    let machine = [kpa(machine_xx_pa), kpa(machine_yy_pa)];
    let weber: Vec<[Vec<f64>; 2]> = methods
        .iter()
        .map(|m| [kpa(m.sigma_xx_pa), kpa(m.sigma_yy_pa)])
        .collect();
    let bands: Vec<[[Vec<f64>; 2]; 2]> = weber
        .iter()
        .zip(methods)
        .map(|(w, m)| [0, 1].map(|k| band(&w[k], m.spread_pa[k])))
        .collect();
    let mut series = Vec::new();
    for (k, comp) in ["xx", "yy"].into_iter().enumerate() {
        // an axis the machine does not measure (its walls fixed) has no machine curve
        if machine[k].iter().any(|v| v.is_finite()) {
            series.push(Series {
                label: format!("machine σ{comp}"),
                x,
                y: &machine[k],
                colour: MACHINE,
                width: 4,
                dashed: k == 0,
                markers: false,
            });
        }
        for (m, (w, band)) in methods.iter().zip(weber.iter().zip(&bands)) {
            let curve = |label: String, y, markers| Series {
                label,
                x,
                y,
                colour: m.colour,
                width: 1,
                dashed: k == 0,
                markers,
            };
            series.push(curve(format!("{} σ{comp}", m.method), &w[k], true));
            if band[k][0].iter().any(|v| v.is_finite()) {
                let label = format!("{} σ{comp} ± 2 sd", m.method);
                series.push(curve(label, &band[k][0], false));
                series.push(curve(String::new(), &band[k][1], false));
            }
        }
    }
    line_chart(
        path,
        &LineChart {
            title: "Stress: machine against Weber stress of the inferred forces",
            x_label,
            y_label: "stress (kPa, compression positive)",
            series,
            y_range: None,
            log_x: false,
            log_y: false,
            legend: SeriesLabelPosition::UpperLeft,
        },
    )
}

/// Pa to kPa.
fn kpa(v: &[f64]) -> Vec<f64> {
    v.iter().map(|s| s / 1e3).collect()
}

/// The upper and lower edges (kPa) of a band of two spreads (Pa) about `centre_kpa`.
fn band(centre_kpa: &[f64], spread_pa: &[f64]) -> [Vec<f64>; 2] {
    [2.0, -2.0].map(|k| {
        centre_kpa
            .iter()
            .zip(spread_pa)
            .map(|(c, d)| c + k * d / 1e3)
            .collect()
    })
}

/// One method's values of a per-grain or per-state quantity.
#[derive(Debug, Clone, Copy)]
pub struct MethodValues<'a> {
    pub method: &'a str,
    pub colour: [u8; 3],
    pub values: &'a [f64],
}

/// The empirical CDF of the finite values: sorted x and P(X <= x).
pub fn empirical_cdf(values: &[f64]) -> (Vec<f64>, Vec<f64>) {
    let mut x: Vec<f64> = values.iter().copied().filter(|v| v.is_finite()).collect();
    x.sort_by(f64::total_cmp);
    let n = x.len() as f64;
    let p = (1..=x.len()).map(|k| k as f64 / n).collect();
    (x, p)
}

/// CDF of the distance from equilibrium |F_i| / <f_n> per method (paper Fig. 11), log x.
/// Zero distances (exact balance) sit at the left edge, a decade below the smallest positive.
pub fn equilibrium_cdf(path: &Path, methods: &[MethodValues]) -> Result<(), ReportError> {
    let floor = methods
        .iter()
        .flat_map(|m| m.values.iter().copied())
        .filter(|v| v.is_finite() && *v > 0.0)
        .fold(f64::INFINITY, f64::min)
        / 10.0;
    let cdfs: Vec<(Vec<f64>, Vec<f64>)> = methods
        .iter()
        .map(|m| {
            let (x, p) = empirical_cdf(m.values);
            (
                x.into_iter()
                    .map(|v| if v > 0.0 { v } else { floor })
                    .collect(),
                p,
            )
        })
        .collect();
    let series = methods
        .iter()
        .zip(&cdfs)
        .map(|(m, (x, p))| Series {
            label: format!("{} ({} grains)", m.method, x.len()),
            x,
            y: p,
            colour: m.colour,
            width: 2,
            dashed: false,
            markers: false,
        })
        .collect();
    line_chart(
        path,
        &LineChart {
            title: "Distance from equilibrium per grain",
            x_label: "|F_i| / <f_n>",
            y_label: "cumulative fraction of grains",
            series,
            y_range: Some((0.0, 1.02)),
            log_x: true,
            log_y: false,
            legend: SeriesLabelPosition::UpperLeft,
        },
    )
}

/// Bins of the force distribution over [0, [`FORCE_RANGE`]) <f_n>.
const FORCE_BINS: usize = 40;
const FORCE_RANGE: f64 = 5.0;

/// The distribution of f_n / <f_n> of each source (its values are the normalised forces, e.g.
/// [`crate::mechanics::normalised_normal_forces`] pooled over states): the probability density
/// over 40 bins of [0, 5) on a log axis, beside `exp(-f_n / <f_n>)`,
/// the guide the force-chain literature compares with. An empty bin is a gap.
pub fn force_distribution(
    path: &Path,
    title: &str,
    sources: &[MethodValues],
) -> Result<(), ReportError> {
    let densities: Vec<(Vec<f64>, Vec<f64>)> = sources
        .iter()
        .map(|s| {
            histogram_density(s.values, FORCE_BINS, FORCE_RANGE)
                .into_iter()
                .unzip()
        })
        .collect();
    let guide_x: Vec<f64> = (0..=50).map(|k| FORCE_RANGE * k as f64 / 50.0).collect();
    let guide_y: Vec<f64> = guide_x.iter().map(|v| (-v).exp()).collect();
    let mut series: Vec<Series> = sources
        .iter()
        .zip(&densities)
        .map(|(s, (x, y))| Series {
            label: format!("{} ({} contact-states)", s.method, s.values.len()),
            x,
            y,
            colour: s.colour,
            width: 2,
            dashed: false,
            markers: true,
        })
        .collect();
    series.push(Series {
        label: "exp(-f_n / <f_n>)".into(),
        x: &guide_x,
        y: &guide_y,
        colour: MACHINE,
        width: 1,
        dashed: true,
        markers: false,
    });
    line_chart(
        path,
        &LineChart {
            title,
            x_label: "f_n / <f_n>",
            y_label: "probability density",
            series,
            y_range: None,
            log_x: false,
            log_y: true,
            legend: SeriesLabelPosition::UpperRight,
        },
    )
}

/// Pearson r of one method's fn and ft against truth over the states (NaN where unknown).
#[derive(Debug, Clone, Copy)]
pub struct MethodPearson<'a> {
    pub method: &'a str,
    pub colour: [u8; 3],
    pub r_fn: &'a [f64],
    pub r_ft: &'a [f64],
}

/// Pearson r of fn (solid) and ft (dashed) per method against strain (paper Figs. 2-5).
pub fn pearson_evolution(
    path: &Path,
    strain: &[f64],
    methods: &[MethodPearson],
) -> Result<(), ReportError> {
    let mut series = Vec::new();
    for m in methods {
        for (name, r, dashed) in [("fn", m.r_fn, false), ("ft", m.r_ft, true)] {
            series.push(Series {
                label: format!("{} {name}", m.method),
                x: strain,
                y: r,
                colour: m.colour,
                width: 2,
                dashed,
                markers: true,
            });
        }
    }
    let lowest = methods
        .iter()
        .flat_map(|m| m.r_fn.iter().chain(m.r_ft))
        .copied()
        .filter(|r| r.is_finite())
        .fold(0.0, f64::min);
    line_chart(
        path,
        &LineChart {
            title: "Pearson r of inferred against true forces",
            x_label: "strain ε_yy",
            y_label: "Pearson r",
            series,
            y_range: Some((lowest - 0.02, 1.02)),
            log_x: false,
            log_y: false,
            legend: SeriesLabelPosition::LowerRight,
        },
    )
}

#[cfg(test)]
mod tests {
    use super::super::{CDM, CEM};
    use super::*;
    use crate::report::testing::*;

    #[test]
    fn charts_draw_each_series_and_break_at_missing_values() {
        let dir = tempfile::tempdir().unwrap();
        let x = [0.0, 0.01, 0.02, 0.03];
        let p = dir.path().join("stress.png");
        let nan = f64::NAN;
        stress_evolution(
            &p,
            "strain",
            &x,
            &[1e5, 1.1e5, 1.2e5, 1.3e5],
            &[1e5, 2e5, 3e5, 4e5],
            &[
                MethodStress {
                    method: "CEM",
                    colour: CEM,
                    sigma_xx_pa: &[1e5, 1e5, 1e5, 1e5],
                    sigma_yy_pa: &[1e5, 2e5, 3e5, 4e5],
                    spread_pa: [&[nan; 4]; 2],
                },
                MethodStress {
                    method: "CDM",
                    colour: CDM,
                    sigma_xx_pa: &[nan; 4],
                    sigma_yy_pa: &[nan; 4],
                    spread_pa: [&[nan; 4]; 2],
                },
            ],
        )
        .unwrap();
        let img = read_png(&p);
        assert_eq!(img.dimensions(), CHART_SIZE);
        assert!(count_colour(&img, CEM) > 300, "CEM drawn");
        // CDM has no finite value: only its legend swatches are red.
        assert!(count_colour(&img, CDM) < 150, "{}", count_colour(&img, CDM));
        let p = dir.path().join("pearson.png");
        pearson_evolution(
            &p,
            &x,
            &[MethodPearson {
                method: "CEM",
                colour: CEM,
                r_fn: &[0.9, 0.95, nan, 0.99],
                r_ft: &[0.5, 0.6, 0.7, 0.8],
            }],
        )
        .unwrap();
        assert!(count_colour(&read_png(&p), CEM) > 300);
    }

    #[test]
    fn a_methods_spread_draws_its_band() {
        let dir = tempfile::tempdir().unwrap();
        let x = [0.0, 0.01, 0.02, 0.03];
        let sigma = [1e5, 2e5, 3e5, 4e5];
        let red = |spread: &[f64; 4]| {
            let p = dir.path().join("stress.png");
            let cdm = MethodStress {
                method: "CDM",
                colour: CDM,
                sigma_xx_pa: &sigma,
                sigma_yy_pa: &sigma,
                spread_pa: [spread, spread],
            };
            stress_evolution(&p, "strain", &x, &sigma, &sigma, &[cdm]).unwrap();
            count_colour(&read_png(&p), CDM)
        };
        let (without, with) = (red(&[f64::NAN; 4]), red(&[2e4; 4]));
        // two more curves per axis, and one legend entry each
        assert!(with > 2 * without, "{without} -> {with}");
    }

    #[test]
    fn linear_labels_round_a_tick_at_zero_and_keep_small_scales() {
        let range = (-0.5, 1.6);
        assert_eq!(linear_label(-5.6e-17, range), "0");
        assert_eq!(linear_label(0.25, range), "0.25");
        assert_eq!(linear_label(1.0, range), "1");
        // a chart of tiny values keeps them
        assert_eq!(linear_label(2e-14, (0.0, 1e-13)), "2.0e-14");
    }

    #[test]
    fn cdf_is_the_empirical_one_on_a_log_axis() {
        let (x, p) = empirical_cdf(&[3.0, f64::NAN, 1.0, 2.0, 2.0]);
        assert_eq!(x, [1.0, 2.0, 2.0, 3.0]);
        assert_eq!(p, [0.25, 0.5, 0.75, 1.0]);
        assert_eq!(log_label(-3.0), "1e-3");
        assert_eq!(log_label(0.5), "3.2e0");
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("cdf.png");
        let cem: Vec<f64> = (1..200).map(|k| 1e-3 * k as f64).collect();
        let cdm: Vec<f64> = (0..200).map(|k| 1e-7 * k as f64).collect();
        equilibrium_cdf(
            &p,
            &[
                MethodValues {
                    method: "CEM",
                    colour: CEM,
                    values: &cem,
                },
                MethodValues {
                    method: "CDM",
                    colour: CDM,
                    values: &cdm,
                },
            ],
        )
        .unwrap();
        let img = read_png(&p);
        assert!(count_colour(&img, CEM) > 200 && count_colour(&img, CDM) > 200);
        // CDM is the left curve: its pixels lie left of CEM's on average.
        let mean_u = |c: [u8; 3]| {
            let (mut s, mut n) = (0.0, 0.0);
            for (u, _, px) in img.enumerate_pixels() {
                if (0..3).all(|k| (px.0[k] as i32 - c[k] as i32).abs() <= 40) {
                    s += u as f64;
                    n += 1.0;
                }
            }
            s / n
        };
        assert!(mean_u(CDM) < mean_u(CEM));
    }

    #[test]
    fn ranges_survive_empty_and_flat_data() {
        assert_eq!(span(std::iter::empty(), 0.1), (0.0, 1.0));
        let (lo, hi) = span([2.0, 2.0].into_iter(), 0.1);
        assert!(lo < 2.0 && hi > 2.0);
        let s = Series {
            label: String::new(),
            x: &[1.0, 2.0, 3.0, 4.0],
            y: &[1.0, f64::NAN, 3.0, 4.0],
            colour: CEM,
            width: 1,
            dashed: false,
            markers: false,
        };
        assert_eq!(
            runs(&s, false, false),
            vec![vec![(1.0, 1.0)], vec![(3.0, 3.0), (4.0, 4.0)]]
        );
        assert_eq!(runs(&s, true, false)[1][1], (4f64.log10(), 4.0));
    }
}
