//! `fabric.csv` and its plots: per state, the fabric of the detected network and, for each
//! method, the anisotropies of the contacts it loads (`mechanics::fabric`) and its strong and
//! weak force networks (`mechanics::force_networks`); the anisotropies and the networks
//! against strain; the last state's anisotropies in the summary.

use super::outputs::{entry, report_err};
use super::{Forces, PipelineError, StateGeometry};
use crate::config::Experiment;
use crate::frame::ContactForce;
use crate::io::tables::FabricRow;
use crate::mechanics::fabric::{self, anisotropies, load_bearing, stress_q_over_p};
use crate::mechanics::force_networks::{ForceNetworks, force_networks};
use crate::mechanics::weber_stress;
use crate::report::index::{PlotEntry, Summary};
use crate::report::plots;
use crate::report::states::StateRow;
use plotters::chart::SeriesLabelPosition;
use std::path::Path;

/// The rows of `fabric.csv`: per state, the fabric of the detected network's grain-grain
/// contacts, then for each method that ran the anisotropies of the grain-grain contacts it
/// loads above 5 % of the mean (`fabric::LOAD_BEARING_SHARE`), beside the q / p of its Weber
/// stress. A set with no anisotropies (no loaded contact) has no row.
pub(super) fn fabric_rows(
    e: &Experiment,
    geometry: &[StateGeometry],
    forces: &Forces,
) -> Vec<FabricRow> {
    let mut rows = Vec::new();
    for (k, g) in geometry.iter().enumerate() {
        let unit = vec![ContactForce { fn_: 1.0, ft: 0.0 }; g.contacts.len()];
        if let Some(row) = fabric_row(k, "network", g, &unit, None) {
            rows.push(row);
        }
        for (method, f) in [
            ("cem", forces.cem[k].as_deref()),
            ("cdm", forces.cdm[k].as_ref().map(|s| s.forces.as_slice())),
        ] {
            let Some(f) = f else { continue };
            let weber = weber_stress(&g.grains, &g.contacts, f, &g.walls, e.rod_length_m);
            if let Some(mut row) = fabric_row(k, method, g, f, Some(weber)) {
                let info = forces.cdm[k].as_ref().filter(|_| method == "cdm");
                if let Some([c, n, t]) = info.and_then(|s| s.info.anisotropy_spread()) {
                    (row.a_c_spread, row.a_n_spread, row.a_t_spread) = (Some(c), Some(n), Some(t));
                }
                if let Some([c, p, q]) = info.and_then(|s| s.info.network_spread()) {
                    (
                        row.strong_contacts_spread,
                        row.strong_p_spread,
                        row.weak_q_spread,
                    ) = (Some(c), Some(p), Some(q));
                }
                rows.push(row);
            }
        }
    }
    rows
}

/// One row of `fabric.csv`: the anisotropies of the state's load-bearing grain-grain contacts
/// under `forces` (`fabric::load_bearing`; unit forces keep every contact), the force columns
/// only where a Weber stress is given (a method's forces).
fn fabric_row(
    state: usize,
    method: &str,
    g: &StateGeometry,
    forces: &[ContactForce],
    weber: Option<[[f64; 2]; 2]>,
) -> Option<FabricRow> {
    let loaded = load_bearing(&fabric::grain_grain(&g.grains, &g.contacts, forces));
    let a = anisotropies(&loaded)?;
    let of_forces = |v: f64| weber.is_some().then_some(v);
    let networks = weber.and_then(|_| force_networks(&loaded));
    let of_networks = |f: fn(&ForceNetworks) -> f64| networks.as_ref().map(f);
    Some(FabricRow {
        state,
        method: method.to_string(),
        contacts: a.contacts,
        a_c: a.fabric.amplitude,
        a_c_deg: a.fabric.angle_deg(),
        a_n: of_forces(a.normal.amplitude),
        a_n_deg: of_forces(a.normal.angle_deg()),
        a_t: of_forces(a.tangential.amplitude),
        a_t_deg: of_forces(a.tangential.angle_deg()),
        q_over_p_weber: weber.and_then(stress_q_over_p),
        q_over_p_fabric: of_forces(a.q_over_p()),
        a_c_spread: None,
        a_n_spread: None,
        a_t_spread: None,
        strong_contacts: of_networks(|n| n.strong_contacts),
        strong_p_share: of_networks(|n| n.strong_p),
        weak_q_over_p: networks.and_then(|n| n.weak_q_over_p),
        a_c_strong: of_networks(|n| n.strong_fabric.amplitude),
        a_c_strong_deg: of_networks(|n| n.strong_fabric.angle_deg()),
        a_c_weak: of_networks(|n| n.weak_fabric.amplitude),
        a_c_weak_deg: of_networks(|n| n.weak_fabric.angle_deg()),
        strong_contacts_spread: None,
        strong_p_spread: None,
        weak_q_spread: None,
    })
}

/// Each method's anisotropies and strong network at the last state `fabric.csv` has them
/// for, in the summary.
pub(super) fn summarise_fabric(summary: &mut Summary, fabric: &[FabricRow]) {
    for m in &mut summary.methods {
        let method = m.method.to_lowercase();
        let last = fabric.iter().rev().find(|r| r.method == method);
        m.anisotropies = last.and_then(|r| Some((r.state, [r.a_c, r.a_n?, r.a_t?])));
        m.strong_network =
            last.and_then(|r| Some((r.state, [r.strong_contacts?, r.strong_p_share?])));
    }
}

/// A curve of a `fabric.csv` chart: a value per state.
struct Curve {
    label: String,
    colour: [u8; 3],
    width: u32,
    dashed: bool,
    y: Vec<f64>,
}

/// The frame of a `fabric.csv` chart.
struct Frame<'a> {
    file: &'a str,
    title: &'a str,
    y_label: &'a str,
    y_range: Option<(f64, f64)>,
    legend: SeriesLabelPosition,
    caption: &'a str,
}

/// Draw `curves` against the vertical strain of `states` into `plots/<frame.file>`.
fn draw(
    plots_dir: &Path,
    states: &[StateRow],
    curves: &[Curve],
    frame: Frame,
) -> Result<PlotEntry, PipelineError> {
    let strain: Vec<f64> = states.iter().map(|r| r.strain_yy).collect();
    let series = curves
        .iter()
        .map(|c| plots::Series {
            label: c.label.clone(),
            x: &strain,
            y: &c.y,
            colour: c.colour,
            width: c.width,
            dashed: c.dashed,
            markers: true,
        })
        .collect();
    let chart = plots::LineChart {
        title: frame.title,
        x_label: "vertical strain ε_yy",
        y_label: frame.y_label,
        series,
        y_range: frame.y_range,
        log_x: false,
        log_y: false,
        legend: frame.legend,
    };
    plots::line_chart(&plots_dir.join(frame.file), &chart).map_err(report_err)?;
    Ok(entry(frame.file.into(), frame.caption.into()))
}

/// A column of `fabric.csv`'s rows of `method`, per state (NaN where there is none).
fn column(states: usize, fabric: &[FabricRow], method: &str, f: Quantity) -> Vec<f64> {
    let mut v = vec![f64::NAN; states];
    for r in fabric.iter().filter(|r| r.method == method) {
        if let Some(slot) = v.get_mut(r.state) {
            *slot = f(r).unwrap_or(f64::NAN);
        }
    }
    v
}

/// One column of a `fabric.csv` row.
type Quantity = fn(&FabricRow) -> Option<f64>;

/// A curve of one method (its rows of `fabric.csv`, in its colour) per (label, line width,
/// dashed, quantity).
fn method_curves<const K: usize>(
    states: usize,
    fabric: &[FabricRow],
    method: &str,
    colour: [u8; 3],
    quantities: [(String, u32, bool, Quantity); K],
) -> [Curve; K] {
    quantities.map(|(label, width, dashed, f)| Curve {
        label,
        colour,
        width,
        dashed,
        y: column(states, fabric, method, f),
    })
}

/// The methods with rows in `fabric.csv`, with their names and colours.
fn methods(fabric: &[FabricRow]) -> impl Iterator<Item = (&'static str, &'static str, [u8; 3])> {
    [("cem", "CEM", plots::CEM), ("cdm", "CDM", plots::CDM)]
        .into_iter()
        .filter(|(method, _, _)| fabric.iter().any(|r| r.method == *method))
}

/// The anisotropies of `fabric.csv` against the vertical strain: the detected network's a_c,
/// and each method's a_c, a_n, a_t over the contacts it loads.
pub(super) fn anisotropy_plot(
    plots_dir: &Path,
    states: &[StateRow],
    fabric: &[FabricRow],
) -> Result<PlotEntry, PipelineError> {
    let n = states.len();
    let mut curves = vec![Curve {
        label: "a_c, detected network".into(),
        colour: plots::MACHINE,
        width: 2,
        dashed: false,
        y: column(n, fabric, "network", |r| Some(r.a_c)),
    }];
    for (method, name, colour) in methods(fabric) {
        let quantities: [(String, u32, bool, Quantity); 3] = [
            (format!("a_c, {name}'s loaded contacts"), 1, true, |r| {
                Some(r.a_c)
            }),
            (format!("a_n, {name}"), 3, false, |r| r.a_n),
            (format!("a_t, {name}"), 1, false, |r| r.a_t),
        ];
        curves.extend(method_curves(n, fabric, method, colour, quantities));
    }
    let frame = Frame {
        file: "anisotropy.png",
        title: "Fabric and force anisotropies (grain-grain contacts)",
        y_label: "anisotropy (second harmonic)",
        y_range: None,
        legend: SeriesLabelPosition::UpperLeft,
        caption: "Fabric a_c and force anisotropies a_n, a_t against strain (fabric.csv)",
    };
    draw(plots_dir, states, &curves, frame)
}

/// The weak network's a_c along the strong network's direction, `a_w cos 2 (theta_w -
/// theta_s)`: negative where the weak contacts lean across the chains.
fn weak_along_strong(r: &FabricRow) -> Option<f64> {
    let turn = 2.0 * (r.a_c_weak_deg? - r.a_c_strong_deg?).to_radians();
    Some(r.a_c_weak? * turn.cos())
}

/// The strong and weak force networks of `fabric.csv` against the vertical strain, per method:
/// the strong network's share of the contacts and of p, the weak network's q / p, and both
/// networks' a_c (the weak one's along the strong one's direction).
pub(super) fn force_networks_plot(
    plots_dir: &Path,
    states: &[StateRow],
    fabric: &[FabricRow],
) -> Result<PlotEntry, PipelineError> {
    let n = states.len();
    let mut curves = Vec::new();
    for (method, name, colour) in methods(fabric) {
        let quantities: [(String, u32, bool, Quantity); 5] = [
            (format!("strong share of contacts, {name}"), 1, false, |r| {
                r.strong_contacts
            }),
            (format!("strong share of p, {name}"), 3, false, |r| {
                r.strong_p_share
            }),
            (format!("weak q / p, {name}"), 2, true, |r| r.weak_q_over_p),
            (format!("a_c strong, {name}"), 2, false, |r| r.a_c_strong),
            (
                format!("a_c weak along the strong, {name}"),
                1,
                true,
                weak_along_strong,
            ),
        ];
        curves.extend(method_curves(n, fabric, method, colour, quantities));
    }
    let frame = Frame {
        file: "force_networks.png",
        title: "Strong and weak force networks (grain-grain contacts)",
        y_label: "share / anisotropy",
        // room above the shares (at most 1) for the legend
        y_range: Some((-0.5, 1.6)),
        legend: SeriesLabelPosition::UpperRight,
        caption: "Strong and weak force networks against strain (fabric.csv)",
    };
    draw(plots_dir, states, &curves, frame)
}
