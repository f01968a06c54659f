//! `grainforce run`: one campaign, each experiment through the paper's stages in order.
//!
//! pictures -> grains ([`crate::detect`]) -> kinematics ([`crate::track`]) -> contacts
//! ([`crate::contacts`]) -> CEM ([`crate::forces::cem`]) -> k_n calibration
//! ([`crate::forces::calibrate`]) -> CDM ([`crate::forces::cdm`], states in parallel) ->
//! `grains.csv`, `contacts.csv`, `states.csv`, `plots/`, `index.md`.
//!
//! Resume: the kinematics and each state's CDM solution are finished through the
//! [`Ledger`]; a killed run redoes only what it had not finished (tracking, being sequential,
//! is finished as a whole sequence). CEM and calibration are cheap and deterministic, so they
//! are recomputed from the finished kinematics. Every table is written atomically.
//! [`super::campaign::run_campaign`] calls [`run_experiment`] once per experiment.

use super::ledger::{Ledger, LedgerError, experiment_fingerprint};
use super::progress::Progress;
use crate::config::{self, Campaign, Experiment, Input, Method};
use crate::contacts::detect_contacts;
use crate::detect::{self, DetectOptions, Region};
use crate::forces::calibrate::{CalibrationTarget, calibrate_kn, weber_pressure};
use crate::forces::cdm::{self, CdmOptions, CdmProblem, CdmStatus, Material, Seed, WallStress};
use crate::forces::cem::{self, CemParams, CemState, NormalLaw};
use crate::frame::{Body, Contact, ContactForce, Grain, PixelFrame, Walls};
use crate::io::IoError;
use crate::io::experiment::{
    ExperimentError, ExperimentFolder, file_name, list_pictures, natural_cmp,
};
use crate::io::image::{PictureError, check_size, read_picture};
use crate::io::tables::{ContactRow, GrainRow, MachineRow, read_csv, write_csv};
use crate::io::tracker::{read_dic_out as read_dic_file, states_from_dic};
use crate::mechanics::{distance_from_equilibrium, network::network_stats, weber_stress};
use crate::report::index::{MethodSummary, PlotEntry, Summary, write_index};
use crate::report::plots;
use crate::track::{GrainPx, Kinematics, Reference, TrackParams, sequence::track_sequence};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};
use std::time::Instant;

/// Why an experiment failed; each names the file or the stage and what to do.
#[derive(Debug, thiserror::Error)]
pub enum PipelineError {
    #[error(transparent)]
    Experiment(#[from] ExperimentError),
    #[error(transparent)]
    Picture(#[from] PictureError),
    #[error(transparent)]
    Ledger(#[from] LedgerError),
    #[error(transparent)]
    Io(#[from] IoError),
    #[error("{stage}: {message}")]
    Stage {
        stage: &'static str,
        message: String,
    },
}

fn stage_error(stage: &'static str) -> impl Fn(String) -> PipelineError {
    move |message| PipelineError::Stage { stage, message }
}

/// The geometry of one state as the force stages see it: the grains found in it (lost grains
/// have no position and take part in no contact), the walls and the detected contacts.
struct StateGeometry {
    grains: Vec<Grain>,
    walls: Walls,
    contacts: Vec<Contact>,
}

/// What the CDM stage finished for one state (one part row per contact, then the info).
#[derive(Debug, Clone, Serialize, Deserialize)]
struct CdmPart {
    fn_n: f64,
    ft_n: f64,
}

#[derive(Debug, Clone, Serialize, Deserialize)]
struct CdmInfo {
    converged: bool,
    sweeps: usize,
    impulse_change: f64,
    equilibrium_mean: f64,
    wall_load_error: f64,
    seconds: f64,
}

/// A row of `states.csv`.
#[derive(Debug, Clone, Serialize)]
struct StateRow {
    state: usize,
    image: String,
    time_s: f64,
    grains: usize,
    lost_grains: usize,
    contacts: usize,
    wall_contacts: usize,
    z: f64,
    rattler_fraction: f64,
    h_eq3: i64,
    phi: f64,
    sigma_xx_pa: f64,
    sigma_yy_pa: f64,
    weber_xx_cem_pa: Option<f64>,
    weber_yy_cem_pa: Option<f64>,
    weber_xx_cdm_pa: Option<f64>,
    weber_yy_cdm_pa: Option<f64>,
    kn_n_m: Option<f64>,
    cdm_status: Option<&'static str>,
    cdm_sweeps: Option<usize>,
    cdm_impulse_change: Option<f64>,
    cdm_wall_load_error: Option<f64>,
    equilibrium_mean_cem: Option<f64>,
    equilibrium_median_cem: Option<f64>,
    equilibrium_mean_cdm: Option<f64>,
    equilibrium_median_cdm: Option<f64>,
    t_kinematics_s: f64,
    t_contacts_s: f64,
    t_cem_s: f64,
    t_cdm_s: Option<f64>,
}

/// CEM forces per state (None where the strain window skips it).
type CemForces = Vec<Option<Vec<ContactForce>>>;
/// CDM forces and solver report per state.
type CdmForces = Vec<Option<(Vec<ContactForce>, CdmInfo)>>;

/// Forces of both methods, per state, aligned with that state's contacts.
struct Forces {
    cem: CemForces,
    kn: Option<f64>,
    cdm: CdmForces,
}

/// Run one experiment into its results folder `dir` (the resolved configuration is already
/// there, see [`super::campaign::run_campaign`]).
pub fn run_experiment(
    campaign: &Campaign,
    e: &Experiment,
    dir: &Path,
    progress: &Progress,
) -> Result<Summary, PipelineError> {
    let folder = match e.input {
        Input::Pictures => ExperimentFolder::open(&e.folder)?,
        _ => ExperimentFolder::open_without_pictures(&e.folder)?,
    };
    let range = e.states.select(folder.machine.len());
    let states: Vec<usize> = range.clone().collect();
    if states.is_empty() {
        return Err(stage_error("states")(format!(
            "the states selected ({:?}) hold none of the {} states of {}; widen [states]",
            e.states,
            folder.machine.len(),
            folder.folder.display()
        )));
    }
    let resolved = campaign.resolved_toml(e);
    let ledger = Ledger::open(dir, &experiment_fingerprint(&resolved, &folder)?)?;
    let machine: Vec<MachineRow> = states.iter().map(|&s| folder.machine[s].clone()).collect();

    let t0 = Instant::now();
    let rows = kinematics(e, &folder, &states, &ledger, progress)?;
    write_csv(&dir.join("grains.csv"), &rows)?;
    let t_kinematics = t0.elapsed().as_secs_f64() / states.len() as f64;

    let t0 = Instant::now();
    let geometry = geometry(e, &rows, &machine, states.len());
    let t_contacts = t0.elapsed().as_secs_f64() / states.len() as f64;

    let t0 = Instant::now();
    let (cem_forces, kn) = if e.runs(Method::Cem) {
        cem_with_calibration(e, &geometry, &machine)?
    } else {
        (vec![None; states.len()], None)
    };
    let t_cem = t0.elapsed().as_secs_f64() / states.len() as f64;

    let cdm_forces = if e.runs(Method::Cdm) {
        cdm_states(e, &geometry, &machine, &cem_forces, &ledger, progress)?
    } else {
        vec![None; states.len()]
    };
    let forces = Forces {
        cem: cem_forces,
        kn,
        cdm: cdm_forces,
    };

    write_contacts(dir, &geometry, &forces)?;
    let timing = [t_kinematics, t_contacts, t_cem];
    let state_rows = state_rows(e, &rows, &machine, &geometry, &forces, timing);
    write_csv(&dir.join("states.csv"), &state_rows)?;
    let maps: Vec<usize> = e
        .report
        .map_states_in(range.clone())
        .into_iter()
        .map(|s| s - range.start)
        .collect();
    let plots = write_plots(e, dir, &maps, &rows, &state_rows, &geometry, &forces)?;
    let summary = summary(e, &rows, &geometry, &forces, &state_rows, plots);
    write_index(dir, &summary)?;
    Ok(summary)
}

/// Grain kinematics of the selected states: tracked from the pictures, or read from a table.
fn kinematics(
    e: &Experiment,
    folder: &ExperimentFolder,
    states: &[usize],
    ledger: &Ledger,
    progress: &Progress,
) -> Result<Vec<GrainRow>, PipelineError> {
    const STAGE: &str = "kinematics";
    if states.iter().all(|&s| ledger.is_done(STAGE, s)) {
        let mut rows = Vec::new();
        for &s in states {
            rows.extend(ledger.read_rows::<GrainRow>(STAGE, s)?);
        }
        return Ok(rows);
    }
    let rows = match &e.input {
        Input::Pictures => track_pictures(e, folder, states, progress)?,
        Input::GrainsCsv(path) => read_grains_csv(path, states)?,
        Input::DicOut(dir) => read_dic_out(e, folder, dir, states)?,
    };
    for (k, &s) in states.iter().enumerate() {
        let of_state: Vec<&GrainRow> = rows.iter().filter(|r| r.state == k).collect();
        ledger.finish_rows(STAGE, s, &of_state)?;
    }
    Ok(rows)
}

fn read_grains_csv(path: &Path, states: &[usize]) -> Result<Vec<GrainRow>, PipelineError> {
    let rows: Vec<GrainRow> = read_csv(path)?;
    Ok(states
        .iter()
        .enumerate()
        .flat_map(|(k, &s)| {
            rows.iter()
                .filter(move |r| r.state == s)
                .map(move |r| GrainRow {
                    state: k,
                    ..r.clone()
                })
        })
        .collect())
}

/// Kinematics measured by TRACKER: `dic_out_N.txt` files of `dir` in natural order, one per
/// state of machine.csv. The picture height (for the physical frame) is read from the first
/// picture of the experiment's `images/`.
fn read_dic_out(
    e: &Experiment,
    folder: &ExperimentFolder,
    dir: &Path,
    states: &[usize],
) -> Result<Vec<GrainRow>, PipelineError> {
    let fail = stage_error("kinematics");
    let mut files: Vec<PathBuf> = std::fs::read_dir(dir)
        .map_err(|err| IoError::io(dir, err))?
        .filter_map(|d| d.ok().map(|d| d.path()))
        .filter(|p| {
            let name = file_name(p);
            name.starts_with("dic_out") && name.ends_with(".txt")
        })
        .collect();
    files.sort_by(|a, b| natural_cmp(&file_name(a), &file_name(b)));
    if files.len() < folder.machine.len() {
        return Err(fail(format!(
            "{}: {} dic_out files for {} machine.csv rows; give one per state",
            dir.display(),
            files.len(),
            folder.machine.len()
        )));
    }
    let pictures = list_pictures(&folder.folder.join("images"))?;
    let first = read_picture(&pictures[0])?;
    let frame = PixelFrame {
        pixel_size_m: e.pixel_size_m,
        height_px: first.height as f64,
    };
    let mut kin = Kinematics { states: Vec::new() };
    for &s in states {
        let dic = read_dic_file(&files[s])?;
        kin.states
            .push(states_from_dic(&dic, e.tracking.lost_below));
    }
    let images: Vec<String> = states
        .iter()
        .map(|&s| folder.machine[s].image.clone())
        .collect();
    Ok(kin.grain_rows(&frame, &images))
}

/// Detection on the first selected picture, then tracking through the others.
fn track_pictures(
    e: &Experiment,
    folder: &ExperimentFolder,
    states: &[usize],
    progress: &Progress,
) -> Result<Vec<GrainRow>, PipelineError> {
    let paths: Vec<&PathBuf> = states.iter().map(|&s| &folder.pictures[s]).collect();
    let first = read_picture(paths[0])?;
    let size = (first.width, first.height);
    let frame = PixelFrame {
        pixel_size_m: e.pixel_size_m,
        height_px: first.height as f64,
    };
    let region = Region::from_walls(&folder.machine[states[0]].walls(), &frame);
    let options = detect_options(&e.detection, e.pixel_size_m);
    let bar = progress.stage(&e.name, "detection", 1);
    let found = detect::detect(&first, Some(&region), &options)
        .map_err(|err| stage_error("detection")(format!("{}: {err}", paths[0].display())))?;
    bar.finished(1);
    bar.done();
    let grains: Vec<GrainPx> = found
        .grains
        .iter()
        .map(|g| GrainPx {
            u: g.u,
            v: g.v,
            radius: g.radius,
        })
        .collect();
    let params = track_params(&e.tracking, progress);
    let load = |k: usize| {
        let pic = if k == 0 {
            first.clone()
        } else {
            read_picture(paths[k]).map_err(|err| crate::track::TrackError::Load {
                index: k,
                message: err.to_string(),
            })?
        };
        check_size(paths[k], &pic, size).map_err(|err| crate::track::TrackError::Load {
            index: k,
            message: err.to_string(),
        })?;
        Ok(pic)
    };
    let kin = track_sequence(paths.len(), load, &grains, &params)
        .map_err(|err| stage_error("tracking")(err.to_string()))?;
    let images: Vec<String> = paths.iter().map(|p| file_name(p)).collect();
    Ok(kin.grain_rows(&frame, &images))
}

fn detect_options(d: &config::Detection, pixel_size_m: f64) -> DetectOptions {
    DetectOptions {
        threshold: d.fixed_threshold,
        min_radius_px: d.min_radius_px,
        diameter_classes_px: d
            .diameter_classes_m
            .iter()
            .map(|m| m / pixel_size_m)
            .collect(),
        ..DetectOptions::default()
    }
}

fn track_params(t: &config::Tracking, progress: &Progress) -> TrackParams {
    TrackParams {
        pattern_ratio: t.pattern_ratio,
        taper: t.taper,
        search_px: t.search_px,
        rescue_px: t.rescue_px,
        rescue_below: t.rescue_below,
        lost_below: t.lost_below,
        min_visible: t.min_visible,
        tolerance_px: t.tolerance_px,
        max_iterations: t.max_iterations,
        reference: match t.reference {
            config::PatternReference::Previous => Reference::Previous,
            config::PatternReference::First => Reference::First,
        },
        progress: progress.shows_bars(),
        ..TrackParams::default()
    }
}

/// Per state: the grains found, the machine's walls and the contact network.
fn geometry(
    e: &Experiment,
    rows: &[GrainRow],
    machine: &[MachineRow],
    n_states: usize,
) -> Vec<StateGeometry> {
    let n_grains = rows.iter().map(|r| r.grain + 1).max().unwrap_or(0);
    (0..n_states)
        .into_par_iter()
        .map(|k| {
            let mut grains = vec![
                Grain {
                    centre: [f64::NAN, f64::NAN],
                    radius: f64::NAN,
                    theta: f64::NAN,
                };
                n_grains
            ];
            for r in rows.iter().filter(|r| r.state == k) {
                grains[r.grain] = Grain {
                    centre: [r.x_m, r.y_m],
                    radius: r.radius_m,
                    theta: r.theta_rad,
                };
            }
            let walls = machine[k].walls();
            let contacts = contacts_of_found(&grains, &walls, e);
            StateGeometry {
                grains,
                walls,
                contacts,
            }
        })
        .collect()
}

/// Contacts among the grains with a position (lost grains are left out), in stable ids.
fn contacts_of_found(grains: &[Grain], walls: &Walls, e: &Experiment) -> Vec<Contact> {
    let ids: Vec<usize> = (0..grains.len())
        .filter(|&g| grains[g].centre[0].is_finite() && grains[g].radius.is_finite())
        .collect();
    let found: Vec<Grain> = ids.iter().map(|&g| grains[g]).collect();
    let threshold = e
        .contacts
        .gap_threshold
        .metres(crate::contacts::mean_radius(&found));
    detect_contacts(&found, walls, threshold)
        .into_iter()
        .map(|mut c| {
            c.i = ids[c.i];
            if let Body::Grain(j) = c.j {
                c.j = Body::Grain(ids[j]);
            }
            c
        })
        .collect()
}

fn cem_with_calibration(
    e: &Experiment,
    geometry: &[StateGeometry],
    machine: &[MachineRow],
) -> Result<(CemForces, Option<f64>), PipelineError> {
    let params = CemParams {
        k_n: e.kn_guess_n_m,
        k_t: e.kt_ratio * e.kn_guess_n_m,
        mu: e.friction,
        mu_wall: e.wall_friction,
        normal: match e.cem.normal {
            config::CemNormal::Overlap => NormalLaw::Overlap,
            config::CemNormal::Incremental => NormalLaw::Incremental,
        },
        window: e.cem.strain_window,
    };
    let states: Vec<CemState> = geometry
        .iter()
        .map(|g| CemState {
            grains: &g.grains,
            walls: g.walls,
            contacts: &g.contacts,
        })
        .collect();
    let forces = cem::cem_sequence(&states, &params, None)
        .map_err(|err| stage_error("cem")(err.to_string()))?;
    let target = match e.calibration {
        config::Calibration::None => return Ok((forces, Some(e.kn_guess_n_m))),
        config::Calibration::FirstCyclePeak => CalibrationTarget::FirstCyclePeak,
        config::Calibration::LeastSquares => CalibrationTarget::LeastSquares,
        config::Calibration::State(s) => CalibrationTarget::State(s),
    };
    let cem_pressure: Vec<Option<f64>> = geometry
        .iter()
        .zip(&forces)
        .map(|(g, f)| {
            f.as_ref()
                .map(|f| weber_pressure(&g.grains, &g.contacts, f, &g.walls, e.rod_length_m))
        })
        .collect();
    let machine_pressure: Vec<f64> = machine
        .iter()
        .map(|m| 0.5 * (m.sigma_xx_pa + m.sigma_yy_pa))
        .collect();
    let cal = calibrate_kn(
        e.kn_guess_n_m,
        e.kt_ratio,
        &cem_pressure,
        &machine_pressure,
        target,
    )
    .map_err(|err| stage_error("calibration")(err.to_string()))?;
    let scaled = forces
        .into_iter()
        .map(|f| f.map(|f| cal.apply(&f)))
        .collect();
    Ok((scaled, Some(cal.k_n)))
}

fn cdm_options(c: &config::Cdm) -> CdmOptions {
    CdmOptions {
        order: match c.order {
            config::SweepOrder::Random => cdm::SweepOrder::Random { seed: c.seed },
            config::SweepOrder::Ordered => cdm::SweepOrder::Ordered { threads: c.threads },
        },
        relaxation: c.relaxation,
        theta: c.theta,
        sweeps_per_step: c.sweeps_per_step.unwrap_or(usize::MAX),
        max_sweeps: c.max_sweeps,
        check_every: c.check_every,
        wall_mass: match c.wall_mass {
            config::WallMass::TouchingGrains(f) => cdm::WallMass::TouchingGrains(f),
            config::WallMass::Kg(kg) => cdm::WallMass::Kilograms(kg),
        },
        stop: cdm::StopCriteria {
            impulse: c.impulse_tolerance,
            equilibrium: c.equilibrium_tolerance,
            load: c.load_tolerance,
        },
    }
}

/// CDM on every state, in parallel over states, each finished through the ledger.
fn cdm_states(
    e: &Experiment,
    geometry: &[StateGeometry],
    machine: &[MachineRow],
    cem_forces: &[Option<Vec<ContactForce>>],
    ledger: &Ledger,
    progress: &Progress,
) -> Result<CdmForces, PipelineError> {
    const STAGE: &str = "cdm";
    const INFO: &str = "cdm_info";
    let options = cdm_options(&e.cdm);
    let material = Material {
        density_kg_m3: e.density_kg_m3,
        rod_length_m: e.rod_length_m,
        mu: e.friction,
        mu_wall: e.wall_friction,
    };
    let bar = progress.stage(&e.name, "cdm", geometry.len() as u64);
    let out: Result<Vec<_>, PipelineError> = (0..geometry.len())
        .into_par_iter()
        .map(|k| {
            if ledger.is_done(STAGE, k) && ledger.is_done(INFO, k) {
                let parts: Vec<CdmPart> = ledger.read_rows(STAGE, k)?;
                let info: Vec<CdmInfo> = ledger.read_rows(INFO, k)?;
                bar.finished(1);
                return Ok(parts_to_result(parts, info));
            }
            let g = &geometry[k];
            let seed = match (e.cdm.warm_start, &cem_forces[k]) {
                (config::WarmStart::Cem, Some(f)) => Seed {
                    forces: f.clone(),
                    fixed: cdm::Fixed::Nothing,
                },
                _ => Seed::zero(g.contacts.len()),
            };
            let problem = CdmProblem {
                grains: &g.grains,
                contacts: &g.contacts,
                walls: g.walls,
                stress: WallStress {
                    sigma_xx_pa: machine[k].sigma_xx_pa,
                    sigma_yy_pa: machine[k].sigma_yy_pa,
                },
                material,
            };
            let t0 = Instant::now();
            let result = cdm::solve(&problem, &seed, &options)
                .map_err(|err| stage_error("cdm")(format!("state {k}: {err}")))?;
            let info = CdmInfo {
                converged: result.status == CdmStatus::Converged,
                sweeps: result.sweeps,
                impulse_change: result.residuals.impulse_change,
                equilibrium_mean: result.residuals.equilibrium_mean,
                wall_load_error: result.residuals.wall_load_error,
                seconds: t0.elapsed().as_secs_f64(),
            };
            let parts: Vec<CdmPart> = result
                .forces
                .iter()
                .map(|f| CdmPart {
                    fn_n: f.fn_,
                    ft_n: f.ft,
                })
                .collect();
            ledger.finish_rows(STAGE, k, &parts)?;
            ledger.finish_rows(INFO, k, std::slice::from_ref(&info))?;
            bar.finished(1);
            Ok(Some((result.forces, info)))
        })
        .collect();
    bar.done();
    out
}

fn parts_to_result(
    parts: Vec<CdmPart>,
    mut info: Vec<CdmInfo>,
) -> Option<(Vec<ContactForce>, CdmInfo)> {
    let forces = parts
        .into_iter()
        .map(|p| ContactForce {
            fn_: p.fn_n,
            ft: p.ft_n,
        })
        .collect();
    info.pop().map(|i| (forces, i))
}

fn write_contacts(
    dir: &Path,
    geometry: &[StateGeometry],
    forces: &Forces,
) -> Result<(), PipelineError> {
    let mut rows = Vec::new();
    for (k, g) in geometry.iter().enumerate() {
        let cem = forces.cem[k].as_ref();
        let cdm = forces.cdm[k].as_ref().map(|(f, _)| f);
        for (c_idx, c) in g.contacts.iter().enumerate() {
            rows.push(ContactRow {
                state: k,
                i: c.i,
                j: c.j.to_string(),
                x_m: c.point[0],
                y_m: c.point[1],
                nx: c.normal[0],
                ny: c.normal[1],
                gap_m: c.gap,
                fn_cem_n: cem.map(|f| f[c_idx].fn_),
                ft_cem_n: cem.map(|f| f[c_idx].ft),
                fn_cdm_n: cdm.map(|f| f[c_idx].fn_),
                ft_cdm_n: cdm.map(|f| f[c_idx].ft),
            });
        }
    }
    Ok(write_csv(&dir.join("contacts.csv"), &rows)?)
}

/// Mean and median of the finite values.
fn mean_median(values: &[f64]) -> (f64, f64) {
    let mut v: Vec<f64> = values.iter().copied().filter(|x| x.is_finite()).collect();
    if v.is_empty() {
        return (f64::NAN, f64::NAN);
    }
    v.sort_by(f64::total_cmp);
    let mean = v.iter().sum::<f64>() / v.len() as f64;
    (mean, v[v.len() / 2])
}

/// Distance from equilibrium of the grains a state's forces act on (lost grains left out).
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

fn state_rows(
    e: &Experiment,
    rows: &[GrainRow],
    machine: &[MachineRow],
    geometry: &[StateGeometry],
    forces: &Forces,
    [t_kinematics, t_contacts, t_cem]: [f64; 3],
) -> Vec<StateRow> {
    let weber = |g: &StateGeometry, f: &[ContactForce]| {
        weber_stress(&g.grains, &g.contacts, f, &g.walls, e.rod_length_m)
    };
    geometry
        .iter()
        .enumerate()
        .map(|(k, g)| {
            let found: Vec<usize> = (0..g.grains.len())
                .filter(|&i| g.grains[i].centre[0].is_finite())
                .collect();
            let found_grains: Vec<Grain> = found.iter().map(|&i| g.grains[i]).collect();
            let mut local = vec![usize::MAX; g.grains.len()];
            for (n, &i) in found.iter().enumerate() {
                local[i] = n;
            }
            let local_contacts: Vec<Contact> = g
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
            let active = match &forces.cdm[k] {
                Some((f, _)) => f.iter().map(|f| f.fn_ > 0.0).collect(),
                None => vec![true; g.contacts.len()],
            };
            let net = network_stats(&found_grains, &local_contacts, &active, &g.walls);
            let cem = forces.cem[k].as_ref();
            let cdm = forces.cdm[k].as_ref();
            let cem_s = cem.map(|f| weber(g, f));
            let cdm_s = cdm.map(|(f, _)| weber(g, f));
            let cem_eq = cem.map(|f| mean_median(&equilibrium(g, f)));
            let cdm_eq = cdm.map(|(f, _)| mean_median(&equilibrium(g, f)));
            StateRow {
                state: k,
                image: machine[k].image.clone(),
                time_s: machine[k].time_s,
                grains: found.len(),
                lost_grains: rows
                    .iter()
                    .filter(|r| r.state == k && r.status == "lost")
                    .count(),
                contacts: g.contacts.len(),
                wall_contacts: g
                    .contacts
                    .iter()
                    .filter(|c| matches!(c.j, Body::Wall(_)))
                    .count(),
                z: net.z,
                rattler_fraction: net.rattler_fraction(),
                h_eq3: net.h_eq3,
                phi: net.phi,
                sigma_xx_pa: machine[k].sigma_xx_pa,
                sigma_yy_pa: machine[k].sigma_yy_pa,
                weber_xx_cem_pa: cem_s.map(|s| s[0][0]),
                weber_yy_cem_pa: cem_s.map(|s| s[1][1]),
                weber_xx_cdm_pa: cdm_s.map(|s| s[0][0]),
                weber_yy_cdm_pa: cdm_s.map(|s| s[1][1]),
                kn_n_m: cem.and(forces.kn),
                cdm_status: cdm.map(|(_, i)| {
                    if i.converged {
                        "converged"
                    } else {
                        "not_converged"
                    }
                }),
                cdm_sweeps: cdm.map(|(_, i)| i.sweeps),
                cdm_impulse_change: cdm.map(|(_, i)| i.impulse_change),
                cdm_wall_load_error: cdm.map(|(_, i)| i.wall_load_error),
                equilibrium_mean_cem: cem_eq.map(|m| m.0),
                equilibrium_median_cem: cem_eq.map(|m| m.1),
                equilibrium_mean_cdm: cdm_eq.map(|m| m.0),
                equilibrium_median_cdm: cdm_eq.map(|m| m.1),
                t_kinematics_s: t_kinematics,
                t_contacts_s: t_contacts,
                t_cem_s: t_cem,
                t_cdm_s: cdm.map(|(_, i)| i.seconds),
            }
        })
        .collect()
}

const CEM_COLOUR: [u8; 3] = [200, 80, 20];
const CDM_COLOUR: [u8; 3] = [20, 90, 200];

fn method_forces(forces: &Forces, k: usize) -> Vec<(&'static str, [u8; 3], &[ContactForce])> {
    let mut out = Vec::new();
    if let Some(f) = &forces.cem[k] {
        out.push(("cem", CEM_COLOUR, f.as_slice()));
    }
    if let Some((f, _)) = &forces.cdm[k] {
        out.push(("cdm", CDM_COLOUR, f.as_slice()));
    }
    out
}

fn write_plots(
    e: &Experiment,
    dir: &Path,
    map_states: &[usize],
    rows: &[GrainRow],
    states: &[StateRow],
    geometry: &[StateGeometry],
    forces: &Forces,
) -> Result<Vec<PlotEntry>, PipelineError> {
    let plots_dir = dir.join("plots");
    let report_err = |err: crate::report::ReportError| stage_error("plots")(err.to_string());
    let mut entries = Vec::new();
    let last = geometry.len() - 1;
    for &k in map_states {
        let g = &geometry[k];
        for (name, colour, f) in method_forces(forces, k) {
            let segments = plots::branch_segments(&g.grains, &g.contacts, f);
            let file = format!("force_chains_{name}_state{k:04}.png");
            let title = format!("{} {name} normal forces, state {k}", e.name);
            plots::force_chain_map(
                &plots_dir.join(&file),
                &plots::ChainMap {
                    title: &title,
                    walls: g.walls,
                    grains: &g.grains,
                    segments: &segments,
                    backdrop: None,
                    width_px: 900,
                    colour,
                },
            )
            .map_err(report_err)?;
            entries.push(PlotEntry {
                file: format!("plots/{file}"),
                caption: format!("Force chains ({name}), state {k}: line width proportional to fn"),
            });
        }
        let field: Vec<plots::FieldGrain> = rows
            .iter()
            .filter(|r| r.state == k)
            .map(|r| plots::FieldGrain {
                centre: [r.x_m, r.y_m],
                radius: r.radius_m,
                displacement: [r.dx_m, r.dy_m],
                rotation: r.dtheta_rad,
            })
            .collect();
        let file = format!("displacements_state{k:04}.png");
        let title = format!("{} grain increments, state {k}", e.name);
        plots::displacement_field(
            &plots_dir.join(&file),
            &plots::Field {
                title: &title,
                walls: g.walls,
                grains: &field,
                width_px: 900,
            },
        )
        .map_err(report_err)?;
        entries.push(PlotEntry {
            file: format!("plots/{file}"),
            caption: format!("Displacement (arrows) and rotation (colour) increments, state {k}"),
        });
    }
    let x: Vec<f64> = (0..geometry.len()).map(|k| k as f64).collect();
    let series = |f: fn(&StateRow) -> Option<f64>| -> Vec<f64> {
        states.iter().map(|s| f(s).unwrap_or(f64::NAN)).collect()
    };
    let cem = [series(|s| s.weber_xx_cem_pa), series(|s| s.weber_yy_cem_pa)];
    let cdm = [series(|s| s.weber_xx_cdm_pa), series(|s| s.weber_yy_cdm_pa)];
    let method_stress: Vec<plots::MethodStress> =
        [("cem", CEM_COLOUR, &cem), ("cdm", CDM_COLOUR, &cdm)]
            .into_iter()
            .filter(|(_, _, s)| s[0].iter().any(|v| v.is_finite()))
            .map(|(method, colour, [xx, yy])| plots::MethodStress {
                method,
                colour,
                sigma_xx_pa: xx,
                sigma_yy_pa: yy,
            })
            .collect();
    let sxx = series(|s| Some(s.sigma_xx_pa));
    let syy = series(|s| Some(s.sigma_yy_pa));
    plots::stress_evolution(
        &plots_dir.join("stress_evolution.png"),
        "state",
        &x,
        &sxx,
        &syy,
        &method_stress,
    )
    .map_err(report_err)?;
    entries.push(PlotEntry {
        file: "plots/stress_evolution.png".into(),
        caption: "Machine stresses against the Weber stresses of the inferred forces".into(),
    });
    let eq: Vec<(&str, [u8; 3], Vec<f64>)> = method_forces(forces, last)
        .into_iter()
        .map(|(m, c, f)| (m, c, equilibrium(&geometry[last], f)))
        .collect();
    let eq_values: Vec<plots::MethodValues> = eq
        .iter()
        .map(|(m, c, v)| plots::MethodValues {
            method: m,
            colour: *c,
            values: v,
        })
        .collect();
    plots::equilibrium_cdf(&plots_dir.join("equilibrium_cdf.png"), &eq_values)
        .map_err(report_err)?;
    entries.push(PlotEntry {
        file: "plots/equilibrium_cdf.png".into(),
        caption: format!("CDF of the distance from equilibrium |F_i|/<f_n>, state {last}"),
    });
    Ok(entries)
}

fn summary(
    e: &Experiment,
    rows: &[GrainRow],
    geometry: &[StateGeometry],
    forces: &Forces,
    states: &[StateRow],
    plots: Vec<PlotEntry>,
) -> Summary {
    let mut lost: Vec<usize> = rows
        .iter()
        .filter(|r| r.status == "lost")
        .map(|r| r.grain)
        .collect();
    lost.sort_unstable();
    lost.dedup();
    let mut methods = Vec::new();
    for (name, weber, eq, ran) in [
        (
            "cem",
            states
                .iter()
                .map(|s| (s.weber_xx_cem_pa, s.weber_yy_cem_pa))
                .collect::<Vec<_>>(),
            states
                .iter()
                .map(|s| s.equilibrium_mean_cem)
                .collect::<Vec<_>>(),
            e.runs(Method::Cem),
        ),
        (
            "cdm",
            states
                .iter()
                .map(|s| (s.weber_xx_cdm_pa, s.weber_yy_cdm_pa))
                .collect(),
            states.iter().map(|s| s.equilibrium_mean_cdm).collect(),
            e.runs(Method::Cdm),
        ),
    ] {
        if !ran {
            continue;
        }
        let errors: Vec<f64> = weber
            .iter()
            .zip(states)
            .filter_map(|(&(xx, yy), s)| {
                let p = 0.5 * (s.sigma_xx_pa + s.sigma_yy_pa);
                Some((0.5 * (xx? + yy?) - p).abs() / p)
            })
            .collect();
        let eq: Vec<f64> = eq.into_iter().flatten().collect();
        methods.push(MethodSummary {
            method: name.into(),
            stress_error: mean_median(&errors).0,
            mean_equilibrium_distance: mean_median(&eq).0,
            non_converged_states: if name == "cdm" {
                (0..geometry.len())
                    .filter(|&k| forces.cdm[k].as_ref().is_some_and(|(_, i)| !i.converged))
                    .collect()
            } else {
                Vec::new()
            },
            pearson_fn: None,
            pearson_ft: None,
        });
    }
    let stage_seconds = vec![
        (
            "kinematics".into(),
            states.iter().map(|s| s.t_kinematics_s).sum(),
        ),
        (
            "contacts".into(),
            states.iter().map(|s| s.t_contacts_s).sum(),
        ),
        ("cem".into(), states.iter().map(|s| s.t_cem_s).sum()),
        ("cdm".into(), states.iter().filter_map(|s| s.t_cdm_s).sum()),
    ];
    Summary {
        experiment: e.name.clone(),
        states: geometry.len(),
        grains: geometry.first().map_or(0, |g| g.grains.len()),
        lost_grains: lost.len(),
        mean_contacts: geometry.iter().map(|g| g.contacts.len()).sum::<usize>() as f64
            / geometry.len() as f64,
        kn_n_m: forces.kn,
        methods,
        stage_seconds,
        plots,
    }
}
