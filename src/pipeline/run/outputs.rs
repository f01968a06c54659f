//! The experiment's outputs: `contacts.csv` (with the per-contact marks of unbalanced forces),
//! the rows of `states.csv`, the plots (force chains, grain stress maps, stresses, force distribution, rose
//! diagrams; `fabric.csv` and its plots are in `fabric`) and their entries in the summary that `index.md` is written from, and the scores against a
//! synthetic experiment's truth when there is one.

use super::grain_stress::stress_map;
use super::kinematics::is_found;
use super::{Forces, PipelineError, StateGeometry, stage_error};
use crate::config::{self, Experiment, Input};
use crate::frame::{Body, Contact, ContactForce, Grain};
use crate::io::IoError;
use crate::io::experiment::ExperimentFolder;
use crate::io::tables::{ContactRow, GrainRow, MachineRow, PLACED, write_csv};
use crate::mechanics::fabric::{self, anisotropies, direction_bins, load_bearing};
use crate::mechanics::network::{NetworkStats, network_stats};
use crate::mechanics::overlap_stress::{OverlapStress, estimated_axis, overlap_stress};
use crate::mechanics::{
    UNBALANCED_MARK, contact_distance_from_equilibrium, distance_from_equilibrium,
    normalised_normal_forces, weber_stress,
};
use crate::report::index::{PlotEntry, Summary};
use crate::report::plots;
use crate::report::states::{StateRow, stress_plot};
use std::collections::BTreeSet;
use std::path::{Path, PathBuf};

pub(super) fn write_contacts(
    dir: &Path,
    geometry: &[StateGeometry],
    forces: &Forces,
) -> Result<(), PipelineError> {
    let mut rows = Vec::new();
    for (k, g) in geometry.iter().enumerate() {
        let cem = forces.cem[k].as_ref();
        let cdm = forces.cdm[k].as_ref();
        let cem_eq = cem.map(|f| contact_equilibrium(g, f));
        let cdm_eq = cdm.map(|s| contact_equilibrium(g, &s.forces));
        for (c_idx, c) in g.contacts.iter().enumerate() {
            let mut row =
                ContactRow::new(k, c, cem.map(|f| f[c_idx]), cdm.map(|s| s.forces[c_idx]));
            if let Some(spread) = cdm.and_then(|s| s.spread.as_ref()) {
                row.fn_spread_n = Some(spread[c_idx].fn_);
                row.ft_spread_n = Some(spread[c_idx].ft);
            }
            row.equilibrium_cem = cem_eq.as_ref().map(|e| e[c_idx]);
            row.equilibrium_cdm = cdm_eq.as_ref().map(|e| e[c_idx]);
            rows.push(row);
        }
    }
    Ok(write_csv(&dir.join("contacts.csv"), &rows)?)
}

/// Mean and max of the finite values (NaN when there are none).
fn mean_max(values: &[f64]) -> (f64, f64) {
    let v: Vec<f64> = values.iter().copied().filter(|x| x.is_finite()).collect();
    if v.is_empty() {
        return (f64::NAN, f64::NAN);
    }
    let mean = v.iter().sum::<f64>() / v.len() as f64;
    (mean, v.iter().copied().fold(f64::NEG_INFINITY, f64::max))
}

/// [`contact_distance_from_equilibrium`] of a state's contacts.
fn contact_equilibrium(g: &StateGeometry, f: &[ContactForce]) -> Vec<f64> {
    contact_distance_from_equilibrium(&g.grains, &g.contacts, f)
}

/// Distance from equilibrium of the grains a state's contacts touch (rattler-free grains
/// with no contact and lost grains are left out).
fn equilibrium(g: &StateGeometry, f: &[ContactForce]) -> Vec<f64> {
    let mut touched = vec![false; g.grains.len()];
    for c in &g.contacts {
        touched[c.i] = true;
        if let Body::Grain(j) = c.j {
            touched[j] = true;
        }
    }
    distance_from_equilibrium(&g.grains, &g.contacts, f)
        .into_iter()
        .zip(touched)
        .filter_map(|(d, t)| t.then_some(d))
        .collect()
}

/// Network statistics over the found grains of a state; a contact is active where CDM gives
/// it a load, or, without CDM, wherever it was detected.
pub(super) fn network(g: &StateGeometry, cdm: Option<&[ContactForce]>) -> NetworkStats {
    let found: Vec<usize> = (0..g.grains.len())
        .filter(|&i| is_found(&g.grains[i]))
        .collect();
    let mut local = vec![usize::MAX; g.grains.len()];
    for (n, &i) in found.iter().enumerate() {
        local[i] = n;
    }
    let grains: Vec<Grain> = found.iter().map(|&i| g.grains[i]).collect();
    let contacts: Vec<Contact> = g
        .contacts
        .iter()
        .map(|c| Contact {
            i: local[c.i],
            j: match c.j {
                Body::Grain(j) => Body::Grain(local[j]),
                w => w,
            },
            ..*c
        })
        .collect();
    let active: Vec<bool> = match cdm {
        Some(f) => f.iter().map(|f| f.fn_ > 0.0).collect(),
        None => vec![true; contacts.len()],
    };
    network_stats(&grains, &contacts, &active, &g.walls)
}

/// Wall time per state and stage (s).
#[derive(Debug, Clone, Copy)]
pub(super) struct Timing {
    /// Detection runs once, on the first state.
    pub(super) detect: f64,
    pub(super) track: f64,
    pub(super) contacts: f64,
    pub(super) cem: f64,
}

pub(super) fn state_rows(
    e: &Experiment,
    rows: &[GrainRow],
    machine: &[MachineRow],
    geometry: &[StateGeometry],
    forces: &Forces,
    timing: Timing,
) -> Vec<StateRow> {
    let weber = |g: &StateGeometry, f: &[ContactForce]| {
        weber_stress(&g.grains, &g.contacts, f, &g.walls, e.rod_length_m)
    };
    let h0 = machine[0].y_top_m - machine[0].y_bottom_m;
    let measured = crate::forces::cdm::measured_axes(e.cdm.fixed());
    let gap_sigma_m = e.cdm.gap_sigma_px.map(|px| px * e.pixel_size_m);
    geometry
        .iter()
        .enumerate()
        .map(|(k, g)| {
            let cem = forces.cem[k].as_deref();
            let cdm = forces.cdm[k].as_ref();
            let net = network(g, cdm.map(|s| s.forces.as_slice()));
            let cem_s = cem.map(|f| weber(g, f));
            let cdm_s = cdm.map(|s| weber(g, &s.forces));
            let cem_eq = cem.map(|f| mean_max(&equilibrium(g, f)));
            let cdm_eq = cdm.map(|s| mean_max(&equilibrium(g, &s.forces)));
            let overlaps = cdm.map_or([None; 2], |s| {
                on_fixed_axis(g, &s.forces, measured, e.rod_length_m, gap_sigma_m)
            });
            let m = &machine[k];
            StateRow {
                state: k,
                image: m.image.clone(),
                time_s: m.time_s,
                strain_yy: (h0 - (m.y_top_m - m.y_bottom_m)) / h0,
                grains: net.grains,
                lost_grains: rows.iter().filter(|r| r.state == k && !r.seen()).count(),
                placed_grains: rows
                    .iter()
                    .filter(|r| r.state == k && r.status == PLACED)
                    .count(),
                contacts: g.contacts.len(),
                z: net.z,
                rattler_fraction: net.rattler_fraction(),
                h: net.h_eq3 as f64,
                phi: net.phi,
                sigma_xx_machine_pa: measured[0].then_some(m.sigma_xx_pa),
                sigma_yy_machine_pa: measured[1].then_some(m.sigma_yy_pa),
                sigma_xx_cem_pa: cem_s.map(|s| s[0][0]),
                sigma_yy_cem_pa: cem_s.map(|s| s[1][1]),
                sigma_xx_cdm_pa: cdm_s.map(|s| s[0][0]),
                sigma_yy_cdm_pa: cdm_s.map(|s| s[1][1]),
                sigma_xx_cdm_spread_pa: cdm.and_then(|s| s.info.sigma_xx_spread_pa),
                sigma_yy_cdm_spread_pa: cdm.and_then(|s| s.info.sigma_yy_spread_pa),
                sigma_xx_overlaps_pa: overlaps[0].map(|o| o.sigma_pa),
                sigma_xx_overlaps_sd_pa: overlaps[0].and_then(|o| o.sd_pa),
                sigma_yy_overlaps_pa: overlaps[1].map(|o| o.sigma_pa),
                sigma_yy_overlaps_sd_pa: overlaps[1].and_then(|o| o.sd_pa),
                kn_n_m: cem.and(forces.kn),
                cdm_sweeps: cdm.map(|s| s.info.sweeps),
                cdm_impulse_change: cdm.map(|s| s.info.impulse_change),
                cdm_load_error: cdm.map(|s| s.info.wall_load_error),
                cdm_converged: cdm.map(|s| s.info.converged),
                cdm_overlap_beta: cdm.and_then(|s| s.info.overlap_beta),
                cdm_overlap_kn_n_m: cdm.and_then(|s| s.info.overlap_kn_n_m),
                cdm_held_grains: cdm.map(|s| s.info.held_count()),
                equilibrium_mean_cem: cem_eq.map(|m| m.0),
                equilibrium_max_cem: cem_eq.map(|m| m.1),
                equilibrium_mean_cdm: cdm_eq.map(|m| m.0),
                equilibrium_max_cdm: cdm_eq.map(|m| m.1),
                seconds_detect: if k == 0 { timing.detect } else { 0.0 },
                seconds_track: timing.track,
                seconds_contacts: timing.contacts,
                seconds_cem: timing.cem,
                seconds_cdm: cdm.map_or(0.0, |s| s.info.seconds),
            }
        })
        .collect()
}

/// Per axis, the stress from the measured overlaps ([`overlap_stress`]) on the axis
/// [`estimated_axis`] picks from `measured`; None elsewhere.
fn on_fixed_axis(
    g: &StateGeometry,
    cdm: &[ContactForce],
    measured: [bool; 2],
    rod_length_m: f64,
    gap_sigma_m: Option<f64>,
) -> [Option<OverlapStress>; 2] {
    let (grains, contacts, walls) = (&g.grains, &g.contacts, &g.walls);
    let axis = estimated_axis(measured);
    [0, 1].map(|a| {
        (axis == Some(a))
            .then(|| overlap_stress(grains, contacts, cdm, walls, rod_length_m, a, gap_sigma_m))
            .flatten()
    })
}

/// Mark the segments whose contact is further than [`UNBALANCED_MARK`] from equilibrium under
/// `forces` (one segment per contact, in order); how many.
fn mark_unbalanced(
    g: &StateGeometry,
    forces: &[ContactForce],
    segments: &mut [plots::Segment],
) -> usize {
    let eq = contact_equilibrium(g, forces);
    for (s, e) in segments.iter_mut().zip(&eq) {
        s.marked = *e > UNBALANCED_MARK;
    }
    segments.iter().filter(|s| s.marked).count()
}

/// Title and caption of a state's force-chain map for method `name`. Given the CDM forces
/// of the map and whether the state converged, it greys the contacts they leave unbalanced
/// and says when the state is not a static solution.
fn chain_labels(
    experiment: &str,
    name: &str,
    k: usize,
    g: &StateGeometry,
    cdm: Option<(&[ContactForce], bool)>,
    segments: &mut [plots::Segment],
) -> (String, String) {
    let mut title = format!("{experiment} {name} normal forces, state {k}");
    let mut caption = format!("Force chains ({name}), state {k}: line width proportional to fn");
    let Some((forces, converged)) = cdm else {
        return (title, caption);
    };
    let marked = mark_unbalanced(g, forces, segments);
    if !converged {
        title += ": NOT a static solution";
    }
    if marked > 0 {
        caption += &format!(
            "; grey: the {marked} of {} contacts whose grains the forces leave more than \
             {UNBALANCED_MARK:e} <fn> out of balance",
            segments.len()
        );
    }
    (title, caption)
}

/// The forces of each method that ran at state k, with its name and map colour.
fn method_forces(forces: &Forces, k: usize) -> Vec<(&'static str, [u8; 3], &[ContactForce])> {
    let mut out = Vec::new();
    if let Some(f) = &forces.cem[k] {
        out.push(("cem", plots::CEM, f.as_slice()));
    }
    if let Some(s) = &forces.cdm[k] {
        out.push(("cdm", plots::CDM, s.forces.as_slice()));
    }
    out
}

/// The states that get a force-chain map and a displacement field, and the picture of each
/// state when the maps are drawn over the pictures (empty: on white).
pub(super) struct MapStates {
    states: Vec<usize>,
    pictures: Vec<PathBuf>,
}

impl MapStates {
    /// The report's map states within the selected `range` (as indices into it), with their
    /// pictures when the maps are drawn over them.
    pub(super) fn of(
        e: &Experiment,
        folder: &ExperimentFolder,
        range: std::ops::Range<usize>,
    ) -> Self {
        let pictures = match (e.report.background, &e.input) {
            (config::Background::Picture, Input::Pictures) => {
                folder.pictures[range.clone()].to_vec()
            }
            _ => Vec::new(),
        };
        let states = e.report.map_states_in(range.clone());
        MapStates {
            states: states.into_iter().map(|s| s - range.start).collect(),
            pictures,
        }
    }
}

/// How many grains were lost in at least one state (placed there or not).
pub(super) fn lost_grains(rows: &[GrainRow]) -> usize {
    let lost: BTreeSet<usize> = rows.iter().filter(|r| !r.seen()).map(|r| r.grain).collect();
    lost.len()
}

/// The picture of state k, lightened under the chains, when the maps are drawn over it.
fn backdrop_picture(maps: &MapStates, k: usize) -> Result<Option<image::GrayImage>, PipelineError> {
    let Some(path) = maps.pictures.get(k) else {
        return Ok(None);
    };
    let picture = image::ImageReader::open(path)
        .and_then(|r| r.with_guessed_format())
        .map_err(|err| IoError::io(path, err))?
        .decode()
        .map_err(|err| stage_error("plots")(format!("{}: {err}", path.display())))?;
    Ok(Some(picture.to_luma8()))
}

/// Force-chain maps and displacement fields of the map states, the stress evolution and the
/// equilibrium CDF of the last state.
pub(super) fn write_plots(
    e: &Experiment,
    dir: &Path,
    maps: &MapStates,
    rows: &[GrainRow],
    states: &[StateRow],
    geometry: &[StateGeometry],
    forces: &Forces,
) -> Result<Vec<PlotEntry>, PipelineError> {
    let plots_dir = dir.join("plots");
    let mut entries = Vec::new();
    for &k in &maps.states {
        let picture = backdrop_picture(maps, k)?;
        let backdrop = picture.as_ref().map(|p| plots::Backdrop {
            picture: p,
            frame: e.pixel_frame((p.width() as usize, p.height() as usize)),
        });
        entries.extend(chain_maps(
            e,
            &plots_dir,
            k,
            &geometry[k],
            forces,
            backdrop,
        )?);
        entries.push(displacement_map(e, &plots_dir, k, &geometry[k], rows)?);
    }
    stress_plot(&plots_dir.join("stress_evolution.png"), states).map_err(report_err)?;
    entries.push(entry(
        "stress_evolution.png".into(),
        "Machine stresses against the Weber stresses of the inferred forces".into(),
    ));
    entries.push(equilibrium_plot(&plots_dir, geometry, forces)?);
    entries.push(force_distribution_plot(&plots_dir, forces)?);
    Ok(entries)
}

/// The distribution of f_n / <f_n> per method over its load-bearing contacts, pooled over the
/// states (each state normalised by its own mean).
fn force_distribution_plot(plots_dir: &Path, forces: &Forces) -> Result<PlotEntry, PipelineError> {
    let mut pooled: Vec<(String, [u8; 3], Vec<f64>)> = Vec::new();
    for k in 0..forces.cem.len() {
        for (name, colour, f) in method_forces(forces, k) {
            let name = name.to_uppercase();
            let ratios = normalised_normal_forces(f);
            match pooled.iter_mut().find(|p| p.0 == name) {
                Some(p) => p.2.extend(ratios),
                None => pooled.push((name, colour, ratios)),
            }
        }
    }
    let sources = method_values(&pooled);
    plots::force_distribution(
        &plots_dir.join("force_distribution.png"),
        "Distribution of the normal forces (all states)",
        &sources,
    )
    .map_err(report_err)?;
    Ok(entry(
        "force_distribution.png".into(),
        "Distribution of f_n / <f_n> over the load-bearing contacts, all states pooled".into(),
    ))
}

pub(super) fn report_err(err: crate::report::ReportError) -> PipelineError {
    stage_error("plots")(err.to_string())
}

/// The index entry of a plot written to `plots/file`.
pub(super) fn entry(file: String, caption: String) -> PlotEntry {
    PlotEntry {
        file: format!("plots/{file}"),
        caption,
    }
}

/// State `k`'s force-chain map for each method that has forces there.
fn chain_maps(
    e: &Experiment,
    plots_dir: &Path,
    k: usize,
    g: &StateGeometry,
    forces: &Forces,
    backdrop: Option<plots::Backdrop>,
) -> Result<Vec<PlotEntry>, PipelineError> {
    let mut entries = Vec::new();
    for (name, colour, f) in method_forces(forces, k) {
        let mut segments = plots::branch_segments(&g.grains, &g.contacts, f);
        let file = format!("force_chains_{name}_state{k:04}.png");
        let cdm = forces.cdm[k]
            .as_ref()
            .filter(|_| name == "cdm")
            .map(|s| (s.forces.as_slice(), s.info.converged));
        let (title, mut caption) = chain_labels(&e.name, name, k, g, cdm, &mut segments);
        let placed: Vec<Grain> = g.placed.iter().map(|&(i, _)| g.grains[i]).collect();
        if !placed.is_empty() {
            caption += &format!(
                "; orange outlines: the {} grains not seen in this picture, placed where their \
                 neighbours' motion takes them",
                placed.len()
            );
        }
        let map = plots::ChainMap {
            title: &title,
            walls: g.walls,
            grains: &g.grains,
            placed: &placed,
            segments: &segments,
            backdrop,
            width_px: 900,
            colour,
        };
        plots::force_chain_map(&plots_dir.join(&file), &map).map_err(report_err)?;
        entries.push(entry(file, caption));
        entries.push(stress_map(e, plots_dir, k, g, name, f)?);
        entries.extend(rose(&e.name, plots_dir, k, g, name, colour, f)?);
    }
    Ok(entries)
}

/// The rose diagram of a method's load-bearing grain-grain contacts at state `k` (the set of
/// its `fabric.csv` row); none where they have no anisotropies.
fn rose(
    experiment: &str,
    plots_dir: &Path,
    k: usize,
    g: &StateGeometry,
    method: &str,
    colour: [u8; 3],
    forces: &[ContactForce],
) -> Result<Option<PlotEntry>, PipelineError> {
    let loaded = load_bearing(&fabric::grain_grain(&g.grains, &g.contacts, forces));
    let Some(a) = anisotropies(&loaded) else {
        return Ok(None);
    };
    let title = format!(
        "{experiment}, state {k}, {}: a_c {:.3} at {:.0}°, a_n {:.3} at {:.0}°",
        method.to_uppercase(),
        a.fabric.amplitude,
        a.fabric.angle_deg(),
        a.normal.amplitude,
        a.normal.angle_deg()
    );
    let file = format!("rose_{method}_state{k:04}.png");
    let rose = plots::Rose {
        title: &title,
        bins: &direction_bins(&loaded, plots::ROSE_BINS),
        fabric: a.fabric,
        normal: a.normal,
        colour,
    };
    plots::rose_diagram(&plots_dir.join(&file), &rose).map_err(report_err)?;
    Ok(Some(entry(
        file,
        format!(
            "Rose diagram, {} state {k}: directions and mean normal force of the load-bearing grain-grain contacts, with the fabric.csv fits",
            method.to_uppercase()
        ),
    )))
}

/// State `k`'s displacement and rotation increments.
fn displacement_map(
    e: &Experiment,
    plots_dir: &Path,
    k: usize,
    g: &StateGeometry,
    rows: &[GrainRow],
) -> Result<PlotEntry, PipelineError> {
    let field: Vec<plots::FieldGrain> = rows
        .iter()
        .filter(|r| r.state == k)
        .map(|r| {
            // a placed grain's step is its neighbours': drawn as not measured
            let (displacement, rotation) = if r.seen() {
                ([r.dx_m, r.dy_m], r.dtheta_rad)
            } else {
                ([f64::NAN; 2], f64::NAN)
            };
            plots::FieldGrain {
                centre: [r.x_m, r.y_m],
                radius: r.radius_m,
                displacement,
                rotation,
            }
        })
        .collect();
    let file = format!("displacements_state{k:04}.png");
    let title = format!("{} grain increments, state {k}", e.name);
    let f = plots::Field {
        title: &title,
        walls: g.walls,
        grains: &field,
        width_px: 900,
    };
    plots::displacement_field(&plots_dir.join(&file), &f).map_err(report_err)?;
    Ok(entry(
        file,
        format!("Displacement (arrows) and rotation (colour) increments, state {k}"),
    ))
}

/// Each method's values as a chart takes them.
fn method_values<S: AsRef<str>>(v: &[(S, [u8; 3], Vec<f64>)]) -> Vec<plots::MethodValues<'_>> {
    v.iter()
        .map(|(method, colour, values)| plots::MethodValues {
            method: method.as_ref(),
            colour: *colour,
            values,
        })
        .collect()
}

/// The CDF of every method's per-grain distance from equilibrium in the last state.
fn equilibrium_plot(
    plots_dir: &Path,
    geometry: &[StateGeometry],
    forces: &Forces,
) -> Result<PlotEntry, PipelineError> {
    let last = geometry.len() - 1;
    let eq: Vec<(&str, [u8; 3], Vec<f64>)> = method_forces(forces, last)
        .into_iter()
        .map(|(m, c, f)| (m, c, equilibrium(&geometry[last], f)))
        .collect();
    let values = method_values(&eq);
    plots::equilibrium_cdf(&plots_dir.join("equilibrium_cdf.png"), &values).map_err(report_err)?;
    Ok(entry(
        "equilibrium_cdf.png".into(),
        format!("CDF of the distance from equilibrium |F_i|/<f_n>, state {last}"),
    ))
}

/// A synthetic experiment (its `truth/` beside `images/`) is scored against its truth:
/// `score.csv`, the Pearson r plot (paper Figs. 2-5) and the r columns of the summary. The
/// truth's states are the pictures', so this runs when the states selected start at 0.
pub(super) fn score_against_truth(
    truth: &Path,
    dir: &Path,
    states: &[StateRow],
    summary: &mut Summary,
) -> Result<(), PipelineError> {
    let scored =
        crate::score::score(dir, truth).map_err(|err| stage_error("score")(err.to_string()))?;
    let strain: Vec<f64> = states.iter().map(|s| s.strain_yy).collect();
    let per_state = |method: &str, f: fn(&crate::score::StateScore) -> Option<f64>| -> Vec<f64> {
        let mut v = vec![f64::NAN; states.len()];
        let n = v.len();
        for r in scored
            .rows
            .iter()
            .filter(|r| r.method == method && r.state < n)
        {
            v[r.state] = f(r).unwrap_or(f64::NAN);
        }
        v
    };
    let series: Vec<_> = [("cem", plots::CEM), ("cdm", plots::CDM)]
        .into_iter()
        .filter(|(m, _)| scored.methods.iter().any(|s| s.method == *m))
        .map(|(m, c)| (m, c, [per_state(m, |r| r.r_fn), per_state(m, |r| r.r_ft)]))
        .collect();
    let methods: Vec<plots::MethodPearson> = series
        .iter()
        .map(|(method, colour, [r_fn, r_ft])| plots::MethodPearson {
            method,
            colour: *colour,
            r_fn,
            r_ft,
        })
        .collect();
    plots::pearson_evolution(&dir.join("plots/pearson.png"), &strain, &methods)
        .map_err(report_err)?;
    summary.plots.push(PlotEntry {
        file: "plots/pearson.png".into(),
        caption: "Pearson r of the inferred fn (solid) and ft (dashed) against the truth".into(),
    });
    for m in &mut summary.methods {
        if let Some(s) = scored
            .methods
            .iter()
            .find(|s| s.method.eq_ignore_ascii_case(&m.method))
        {
            m.pearson_fn = s.r_fn;
            m.pearson_ft = s.r_ft;
            m.pearson_grain_p = s.grain_p_r;
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::frame::{WallSide, Walls};

    /// A state of these grains, walls and contacts, no grain widened or placed.
    fn geometry(grains: Vec<Grain>, walls: Walls, contacts: Vec<Contact>) -> StateGeometry {
        StateGeometry {
            grains,
            walls,
            contacts,
            margin_m: Vec::new().into(),
            placed: Vec::new(),
        }
    }

    #[test]
    fn a_contact_is_marked_by_the_unbalance_of_its_grains() {
        // three disks in a row squeezed between the left and right walls
        let grains: Vec<Grain> = [1.0, 3.0, 5.0]
            .iter()
            .map(|&x| Grain {
                centre: [x, 2.0],
                radius: 1.0,
                theta: 0.0,
            })
            .collect();
        let walls = Walls {
            x_left: 0.0,
            x_right: 6.0,
            y_bottom: 0.0,
            y_top: 4.0,
        };
        let contacts = vec![
            Contact::with_wall(0, &grains[0], WallSide::Left, &walls),
            Contact::between_grains(0, &grains[0], 1, &grains[1]),
            Contact::between_grains(1, &grains[1], 2, &grains[2]),
            Contact::with_wall(2, &grains[2], WallSide::Right, &walls),
        ];
        let g = geometry(grains, walls, contacts);
        let mut f = vec![ContactForce { fn_: 5.0, ft: 0.0 }; 4];
        assert!(contact_equilibrium(&g, &f).iter().all(|&e| e < 1e-12));
        // the middle contact carries nothing: grains 1 and 2 are out of balance, grain 0 is not
        f[2].fn_ = 0.0;
        let eq = contact_equilibrium(&g, &f);
        assert!(eq[0] < 1e-12, "{eq:?}");
        // |F| = 5 on each, <f_n> = 5 over the contacts that carry load
        for e in &eq[1..] {
            assert!((e - 1.0).abs() < 1e-9, "{eq:?}");
        }
        // a CDM force-chain map greys them and says the state is not a static solution
        let mut segments = plots::branch_segments(&g.grains, &g.contacts, &f);
        let (title, caption) = chain_labels("t", "cdm", 3, &g, Some((&f, false)), &mut segments);
        assert_eq!(title, "t cdm normal forces, state 3: NOT a static solution");
        assert!(caption.contains("grey: the 3 of 4 contacts"), "{caption}");
        let marked: Vec<bool> = segments.iter().map(|s| s.marked).collect();
        assert_eq!(marked, [false, true, true, true]);
        // balanced forces of a converged state: nothing to say
        let balanced = [ContactForce { fn_: 5.0, ft: 0.0 }; 4];
        let mut segments = plots::branch_segments(&g.grains, &g.contacts, &balanced);
        let (title, caption) =
            chain_labels("t", "cdm", 3, &g, Some((&balanced, true)), &mut segments);
        assert!(
            !title.contains("NOT") && !caption.contains("grey"),
            "{title} {caption}"
        );
        assert!(segments.iter().all(|s| !s.marked));
    }

    #[test]
    fn the_overlaps_estimate_only_an_axis_fixed_against_a_loaded_one() {
        // a 2 x 2 square of unit disks pressed 0.02 together along x, 0.05 along y
        let disk = |x: f64, y: f64| Grain {
            centre: [x, y],
            radius: 1.0,
            theta: 0.0,
        };
        let grains = vec![
            disk(1.0, 1.0),
            disk(2.98, 1.0),
            disk(1.0, 2.95),
            disk(2.98, 2.95),
        ];
        let walls = Walls {
            x_left: 0.01,
            x_right: 3.97,
            y_bottom: 0.025,
            y_top: 3.925,
        };
        let mut contacts = vec![
            Contact::between_grains(0, &grains[0], 1, &grains[1]),
            Contact::between_grains(2, &grains[2], 3, &grains[3]),
            Contact::between_grains(0, &grains[0], 2, &grains[2]),
            Contact::between_grains(1, &grains[1], 3, &grains[3]),
        ];
        for (k, side) in [
            (0, WallSide::Left),
            (1, WallSide::Right),
            (0, WallSide::Bottom),
        ] {
            contacts.push(Contact::with_wall(k, &grains[k], side, &walls));
        }
        let f: Vec<ContactForce> = contacts
            .iter()
            .map(|c| ContactForce {
                fn_: 1e3 * -c.gap,
                ft: 0.0,
            })
            .collect();
        let g = geometry(grains, walls, contacts);
        let s = weber_stress(&g.grains, &g.contacts, &f, &g.walls, 1.0);
        let [xx, yy] = on_fixed_axis(&g, &f, [false, true], 1.0, Some(0.01));
        let xx = xx.unwrap();
        assert!((xx.sigma_pa / s[0][0] - 1.0).abs() < 1e-9, "{xx:?} {s:?}");
        assert!(xx.sd_pa.is_some_and(|sd| sd > 0.0) && yy.is_none());
        let [xx, yy] = on_fixed_axis(&g, &f, [true, false], 1.0, None);
        assert!(xx.is_none() && yy.unwrap().sd_pa.is_none());
        for measured in [[true, true], [false, false]] {
            assert_eq!(
                on_fixed_axis(&g, &f, measured, 1.0, Some(0.01)),
                [None, None]
            );
        }
    }
}
