//! `grainforce run`: one campaign, each experiment through the paper's stages in order.
//!
//! pictures -> grains ([`crate::detect`]) -> kinematics ([`crate::track`]) -> contacts
//! ([`crate::contacts`]) -> CEM ([`crate::forces::cem`]) -> k_n calibration
//! ([`crate::forces::calibrate`]) -> CDM ([`crate::forces::cdm`], states in parallel) ->
//! `grains.csv`, `contacts.csv`, `states.csv`, `plots/`, `index.md`.
//!
//! Resume: each tracked state and each state's CDM solution are finished through the
//! [`Ledger`]; a killed run redoes only what it had not finished (tracking, being sequential,
//! continues after the last state it finished, from that state's positions and references).
//! CEM and calibration are cheap and deterministic, so they are recomputed from the finished
//! kinematics. Every table is written atomically. A change of settings or inputs removes the
//! old results once the new kinematics are in hand (a bad picture loses nothing), so old and
//! new never sit side by side; detection and tracking are kept when what they read is
//! unchanged.
//!
//! Memory: detection holds one picture, tracking at most the campaign's
//! `max_pictures_in_flight` ([`crate::track::sequence::track_sequence_from`]).
//!
//! Force uncertainty (beyond the paper): with `cdm.uncertainty_runs = K > 0`, each state is
//! also solved K times on geometries re-drawn within the measurement error (`gap_sigma_px`),
//! contacts detected again, each member in its own random sweep order
//! ([`super::uncertainty::force_spread`]); the standard deviation of fn and ft per contact
//! over those K solutions (converged or not: a state's `cdm_converged` says whether its main
//! solution is clean) goes to the `fn_spread_n`, `ft_spread_n` columns of `contacts.csv`. A
//! large spread marks a force that the measured geometry does not determine.
//! [`super::campaign::run_campaign`] calls [`run_experiment`] once per experiment.

use super::ledger::{Ledger, LedgerError, Upstream, experiment_fingerprint};
use super::log::RunLog;
use super::progress::Progress;
use super::rims;
use super::uncertainty;
use crate::config::{self, Campaign, Experiment, Input, Method};
use crate::contacts::detect_contacts;
use crate::detect::{self, Region};
use crate::forces::calibrate::{calibrate_kn, weber_pressure};
use crate::forces::cdm::{self, CdmProblem, CdmStatus, Material, Seed, WallStress};
use crate::forces::cem::{self, CemState};
use crate::frame::{Body, Contact, ContactForce, Grain, PixelFrame, Walls};
use crate::io::IoError;
use crate::io::experiment::{
    ExperimentError, ExperimentFolder, file_name, list_pictures, natural_cmp,
};
use crate::io::image::{PictureError, check_size, read_picture};
use crate::io::tables::{ContactRow, GrainRow, MachineRow, read_csv, write_csv};
use crate::io::tracker::{read_dic_out as read_dic_file, states_from_dic};
use crate::mechanics::network::{NetworkStats, network_stats};
use crate::mechanics::{
    UNBALANCED_MARK, contact_distance_from_equilibrium, distance_from_equilibrium, weber_stress,
};
use crate::report::index::{PlotEntry, Summary, write_index};
use crate::report::plots;
use crate::report::states::{StateRow, stress_plot, summary};
use crate::track::sequence::{self, GrainState, track_sequence_from};
use crate::track::{GrainPx, Kinematics, Status};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use std::collections::{BTreeMap, BTreeSet};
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

pub(super) fn stage_error(stage: &'static str) -> impl Fn(String) -> PipelineError {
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
    fn_spread_n: Option<f64>,
    ft_spread_n: Option<f64>,
}

#[derive(Debug, Clone, Serialize, Deserialize)]
struct CdmInfo {
    converged: bool,
    sweeps: usize,
    impulse_change: f64,
    equilibrium_mean: f64,
    wall_load_error: f64,
    seconds: f64,
    /// The overlap start's shrinkage and k_n (None for the other starts).
    #[serde(default)]
    overlap_beta: Option<f64>,
    #[serde(default)]
    overlap_kn_n_m: Option<f64>,
    /// Grains CDM held in place because no static force set balanced them (ids separated by
    /// spaces; empty when none).
    #[serde(default)]
    held_grains: String,
}

impl CdmInfo {
    fn held_count(&self) -> usize {
        self.held_grains.split_whitespace().count()
    }
}

/// What the overlap start found in a state's measured overlaps.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) struct OverlapTrust {
    /// Shrinkage toward the compatible forces (0) or the overlaps (1).
    pub beta: f64,
    /// k_n calibrated from the overlaps on the machine's stress (N/m per rod).
    pub kn_n_m: f64,
}

/// CEM forces per state (None where the strain window skips it).
type CemForces = Vec<Option<Vec<ContactForce>>>;
/// What CDM gave one state: forces, their spread over re-drawn geometry (when asked for) and the
/// solver's report.
#[derive(Debug, Clone)]
struct CdmState {
    forces: Vec<ContactForce>,
    spread: Option<Vec<ContactForce>>,
    info: CdmInfo,
}

impl CdmState {
    /// The ledger's part rows of this state, one per contact (read back by
    /// [`parts_to_result`]).
    fn parts(&self) -> Vec<CdmPart> {
        self.forces
            .iter()
            .enumerate()
            .map(|(c, f)| CdmPart {
                fn_n: f.fn_,
                ft_n: f.ft,
                fn_spread_n: self.spread.as_ref().map(|s| s[c].fn_),
                ft_spread_n: self.spread.as_ref().map(|s| s[c].ft),
            })
            .collect()
    }
}

/// CDM per state.
type CdmForces = Vec<Option<CdmState>>;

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
        return Err(no_states_selected(e, &folder));
    }
    let log = RunLog::open(dir)?;
    let say = |m: String| log.line(&m, Some(progress));
    say(format!(
        "{}: {} states from {}",
        e.name,
        states.len(),
        folder.folder.display()
    ))?;
    let ledger = open_ledger(campaign, e, &folder, dir)?;
    if ledger.resumed() > 0 {
        say(format!(
            "resuming: {} finished parts kept",
            ledger.resumed()
        ))?;
    }
    let machine: Vec<MachineRow> = states.iter().map(|&s| folder.machine[s].clone()).collect();

    let n = states.len() as f64;
    let t0 = Instant::now();
    let (rows, mut detect) = kinematics(
        e,
        &folder,
        &states,
        &ledger,
        campaign.max_pictures_in_flight,
        progress,
    )?;
    let rows = match e.input {
        Input::Pictures if e.detection.average_pictures > 1 => {
            let t = Instant::now();
            let (rows, c) = rims::average_rims(e, &folder, &states, &ledger, rows)?;
            detect += t.elapsed().as_secs_f64();
            say(rims::summary(&c, e.detection.average_pictures))?;
            rows
        }
        _ => rows,
    };
    // The earlier results stay until this run has kinematics of its own (a bad picture
    // loses nothing); from here on they would sit beside results they do not belong with.
    if ledger.afresh() && remove_results(dir)? {
        say("results of a run with other inputs or settings removed".into())?;
    }
    write_csv(&dir.join("grains.csv"), &rows)?;
    let track = (t0.elapsed().as_secs_f64() - detect) / n;
    let lost = rows.iter().filter(|r| r.status == "lost").count();
    say(format!(
        "kinematics: {} grain rows, {lost} lost, detection {detect:.2} s, tracking {:.2} s",
        rows.len(),
        track * n
    ))?;

    let t0 = Instant::now();
    let geometry = geometry(e, &rows, &machine)?;
    let contacts = t0.elapsed().as_secs_f64() / n;
    let found: usize = geometry.iter().map(|g| g.contacts.len()).sum();
    say(format!("contacts: {found} over {} states", states.len()))?;

    let t0 = Instant::now();
    let (cem_forces, kn) = if e.runs(Method::Cem) {
        cem_with_calibration(e, &geometry, &machine)?
    } else {
        (vec![None; states.len()], None)
    };
    let cem = t0.elapsed().as_secs_f64() / n;
    if let Some(k) = kn {
        say(format!("cem: k_n = {k:.4e} N/m"))?;
    }

    let cdm_forces = if e.runs(Method::Cdm) {
        cdm_states(e, &geometry, &machine, &cem_forces, &ledger, progress)?
    } else {
        vec![None; states.len()]
    };
    if e.runs(Method::Cdm) {
        for line in cdm_log_lines(&cdm_forces) {
            say(line)?;
        }
    }
    let forces = Forces {
        cem: cem_forces,
        kn,
        cdm: cdm_forces,
    };

    write_contacts(dir, &geometry, &forces)?;
    let timing = Timing {
        detect,
        track,
        contacts,
        cem,
    };
    let state_rows = state_rows(e, &rows, &machine, &geometry, &forces, timing);
    write_csv(&dir.join("states.csv"), &state_rows)?;
    let maps = MapStates::of(e, &folder, range);
    let plots = write_plots(e, dir, &maps, &rows, &state_rows, &geometry, &forces)?;
    let n_grains = geometry.first().map_or(0, |g| g.grains.len());
    let mut summary = summary(&e.name, &state_rows, n_grains, lost_grains(&rows), plots);
    if folder.folder.join("truth/contacts.csv").is_file() {
        score_against_truth(&folder.folder.join("truth"), dir, &state_rows, &mut summary)?;
    }
    write_index(dir, &summary)?;
    say(summary.line())?;
    Ok(summary)
}

/// The error for a `states` selection that holds none of the experiment's states.
fn no_states_selected(e: &Experiment, folder: &ExperimentFolder) -> PipelineError {
    stage_error("states")(format!(
        "the states selected (first = {}, last = {}) hold none of the {} states (0 to {}) \
         of {}; widen `states`",
        e.states.first,
        e.states.last.map_or("the end".into(), |l| l.to_string()),
        folder.machine.len(),
        folder.machine.len().saturating_sub(1),
        folder.folder.display()
    ))
}

/// The experiment's resume ledger: keyed by all its settings and inputs, keeping detection and
/// tracking when only what they do not read changed.
fn open_ledger(
    campaign: &Campaign,
    e: &Experiment,
    folder: &ExperimentFolder,
    dir: &Path,
) -> Result<Ledger, PipelineError> {
    let inputs = kinematics_files(&e.input)?;
    let upstream = experiment_fingerprint(&Campaign::kinematics_toml(e), folder, &inputs)?;
    let all = experiment_fingerprint(&campaign.resolved_toml(e), folder, &inputs)?;
    let upstream = Upstream {
        fingerprint: &upstream,
        stages: &[rims::RIMS, KINEMATICS],
    };
    Ok(Ledger::open_keeping(dir, &all, Some(upstream))?)
}

/// What run.log says of CDM: how many states did not converge, and each state's held grains.
fn cdm_log_lines(cdm: &[Option<CdmState>]) -> Vec<String> {
    let unconverged = cdm.iter().flatten().filter(|c| !c.info.converged).count();
    let mut lines = vec![format!(
        "cdm: {unconverged} states not converged (see states.csv)"
    )];
    for (k, c) in cdm.iter().enumerate() {
        if let Some(c) = c.as_ref().filter(|c| !c.info.held_grains.is_empty()) {
            lines.push(format!(
                "cdm: state {k}: grains {} held in place: no static force set balanced them on \
                 the detected network (a missed contact or a mechanism there); the other grains \
                 are balanced around them",
                c.info.held_grains
            ));
        }
    }
    lines
}

/// Grain kinematics of the selected states: tracked from the pictures, or read from a table;
/// with the seconds detection took (0 when it did not run).
fn kinematics(
    e: &Experiment,
    folder: &ExperimentFolder,
    states: &[usize],
    ledger: &Ledger,
    max_pictures: usize,
    progress: &Progress,
) -> Result<(Vec<GrainRow>, f64), PipelineError> {
    let detect = if states.iter().all(|&s| ledger.is_done(KINEMATICS, s)) {
        0.0
    } else if let Input::Pictures = e.input {
        track_pictures(e, folder, states, ledger, max_pictures, progress)?
    } else {
        let rows = match &e.input {
            Input::GrainsCsv(path) => read_grains_csv(path, states)?,
            Input::DicOut(dir) => read_dic_out(e, folder, dir, states)?,
            Input::Pictures => unreachable!("handled above"),
        };
        for (k, &s) in states.iter().enumerate() {
            let of_state: Vec<&GrainRow> = rows.iter().filter(|r| r.state == k).collect();
            ledger.finish_rows(KINEMATICS, s, &of_state)?;
        }
        0.0
    };
    let mut rows = Vec::new();
    for &s in states {
        rows.extend(ledger.read_rows::<GrainRow>(KINEMATICS, s)?);
    }
    Ok((rows, detect))
}

/// The ledger stage of the grain rows, one part per state.
const KINEMATICS: &str = "kinematics";

fn read_grains_csv(path: &Path, states: &[usize]) -> Result<Vec<GrainRow>, PipelineError> {
    let rows: Vec<GrainRow> = read_csv(path)?;
    check_grain_rows(path, &rows, states).map_err(stage_error("kinematics"))?;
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

/// The tables, plots and index a run writes at its end, beside `config.toml`, `run.log` and
/// `resume/`.
const RESULTS: [&str; 6] = [
    "grains.csv",
    "contacts.csv",
    "states.csv",
    "score.csv",
    "index.md",
    "plots",
];

/// Remove the results of an earlier run from `dir` once a run starting afresh writes its first
/// (they must not stay beside its own if it then fails or is killed); whether there were any.
fn remove_results(dir: &Path) -> Result<bool, IoError> {
    let mut any = false;
    for name in RESULTS {
        let path = dir.join(name);
        let removed = if path.is_dir() {
            std::fs::remove_dir_all(&path)
        } else if path.exists() {
            std::fs::remove_file(&path)
        } else {
            continue;
        };
        removed.map_err(|e| IoError::io(&path, e))?;
        any = true;
    }
    Ok(any)
}

/// A kinematics table must give every grain a finite place in every selected state: a found
/// grain (status other than `lost`) finite numbers and a positive radius, and every state the
/// same grains, each once. The message names the file, the line and the fix.
fn check_grain_rows(path: &Path, rows: &[GrainRow], states: &[usize]) -> Result<(), String> {
    let file = path.display();
    let mut ids: BTreeMap<usize, BTreeSet<usize>> =
        states.iter().map(|&s| (s, BTreeSet::new())).collect();
    for (k, r) in rows.iter().enumerate() {
        let Some(of_state) = ids.get_mut(&r.state) else {
            continue;
        };
        let line = k + 2;
        if !of_state.insert(r.grain) {
            return Err(format!(
                "{file}: line {line}: grain {} has a second row in state {}; keep one row per \
                 grain and state",
                r.grain, r.state
            ));
        }
        if r.status == "lost" {
            continue;
        }
        let numbers = [
            ("x_m", r.x_m),
            ("y_m", r.y_m),
            ("radius_m", r.radius_m),
            ("theta_rad", r.theta_rad),
            ("dx_m", r.dx_m),
            ("dy_m", r.dy_m),
            ("dtheta_rad", r.dtheta_rad),
        ];
        if let Some((name, v)) = numbers.iter().find(|(_, v)| !v.is_finite()) {
            return Err(format!(
                "{file}: line {line}: grain {} of state {} has {name} = {v}; a found grain needs \
                 finite numbers (give status `lost` to a grain that was not found)",
                r.grain, r.state
            ));
        }
        if r.radius_m <= 0.0 {
            return Err(format!(
                "{file}: line {line}: grain {} of state {} has radius_m = {}; radii must be \
                 positive",
                r.grain, r.state, r.radius_m
            ));
        }
    }
    if let Some(s) = ids.iter().find_map(|(&s, g)| g.is_empty().then_some(s)) {
        return Err(format!(
            "{file}: no row of state {s}; give one row per grain for every state of machine.csv"
        ));
    }
    let mut by_state = ids.iter();
    let Some((&first, reference)) = by_state.next() else {
        return Ok(());
    };
    for (&s, of_state) in by_state {
        let missing = reference.symmetric_difference(of_state).next();
        if let Some(g) = missing {
            let (has, lacks) = if reference.contains(g) {
                (first, s)
            } else {
                (s, first)
            };
            return Err(format!(
                "{file}: grain {g} has a row in state {has} but none in state {lacks}; list \
                 every grain in every state (status `lost` where it was not found)"
            ));
        }
    }
    Ok(())
}

/// The files an experiment reads its kinematics from instead of pictures (none for pictures):
/// the grains_csv, or the dic_out files of a TRACKER folder.
fn kinematics_files(input: &Input) -> Result<Vec<PathBuf>, PipelineError> {
    Ok(match input {
        Input::Pictures => Vec::new(),
        Input::GrainsCsv(path) => vec![path.clone()],
        Input::DicOut(dir) => dic_out_files(dir)?,
    })
}

/// The `dic_out*.txt` files of a folder, in natural order.
fn dic_out_files(dir: &Path) -> Result<Vec<PathBuf>, PipelineError> {
    let mut files: Vec<PathBuf> = std::fs::read_dir(dir)
        .map_err(|err| IoError::io(dir, err))?
        .filter_map(|d| d.ok().map(|d| d.path()))
        .filter(|p| {
            let name = file_name(p);
            name.starts_with("dic_out") && name.ends_with(".txt")
        })
        .collect();
    files.sort_by(|a, b| natural_cmp(&file_name(a), &file_name(b)));
    Ok(files)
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
    let files = dic_out_files(dir)?;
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

/// Detection on the first selected picture, then tracking through the others, each state
/// finished through the ledger as soon as it is tracked; a resumed run continues after the
/// states already finished (state 0 finished means detection is not redone). Returns the
/// seconds detection took (0 when it did not run).
fn track_pictures(
    e: &Experiment,
    folder: &ExperimentFolder,
    states: &[usize],
    ledger: &Ledger,
    max_pictures: usize,
    progress: &Progress,
) -> Result<f64, PipelineError> {
    let paths: Vec<&PathBuf> = states.iter().map(|&s| &folder.pictures[s]).collect();
    let finished = states
        .iter()
        .take_while(|&&s| ledger.is_done(KINEMATICS, s))
        .count();
    let mut done = Vec::with_capacity(finished);
    for &s in &states[..finished] {
        let rows: Vec<GrainRow> = ledger.read_rows(KINEMATICS, s)?;
        done.push(rows.iter().map(grain_state_of_row).collect::<Vec<_>>());
    }
    let (grains, size, first, detect_seconds) = match done.first() {
        Some(state0) => {
            let size = picture_size(paths[0], "tracking")?;
            let grains = state0
                .iter()
                .map(|g| GrainPx {
                    u: g.u,
                    v: g.v,
                    radius: g.radius,
                })
                .collect();
            (grains, size, None, 0.0)
        }
        None => {
            let (grains, first, seconds) = detect_first(e, folder, states, paths[0], progress)?;
            (grains, (first.width, first.height), Some(first), seconds)
        }
    };
    let frame = PixelFrame {
        pixel_size_m: e.pixel_size_m,
        height_px: size.1 as f64,
    };
    let params = e.tracking.params(progress.shows_bars());
    let mut first = first;
    let load = |k: usize| {
        let pic = match (k, first.take()) {
            (0, Some(p)) => p,
            _ => read_picture(paths[k]).map_err(|err| crate::track::TrackError::Load {
                index: k,
                message: err.to_string(),
            })?,
        };
        check_size(paths[k], &pic, size).map_err(|err| crate::track::TrackError::Load {
            index: k,
            message: err.to_string(),
        })?;
        Ok(pic)
    };
    let finish = |k: usize, state: &[GrainState]| {
        let rows = sequence::state_rows(k, state, &frame, &file_name(paths[k]));
        ledger
            .finish_rows(KINEMATICS, states[k], &rows)
            .map_err(|err| crate::track::TrackError::Load {
                index: k,
                message: err.to_string(),
            })
    };
    track_sequence_from(
        paths.len(),
        load,
        &grains,
        &params,
        done,
        max_pictures,
        finish,
    )
    .map_err(|err| stage_error("tracking")(err.to_string()))?;
    Ok(detect_seconds)
}

/// A picture's (width, height) from its header, the error naming the stage and the file.
pub(super) fn picture_size(
    path: &Path,
    stage: &'static str,
) -> Result<(usize, usize), PipelineError> {
    image::image_dimensions(path)
        .map(|(w, h)| (w as usize, h as usize))
        .map_err(|err| stage_error(stage)(format!("{}: {err}", path.display())))
}

/// Grain detection on the first picture (inside the walls of its machine row): the grains,
/// the picture (tracking starts from it) and the seconds it took.
fn detect_first(
    e: &Experiment,
    folder: &ExperimentFolder,
    states: &[usize],
    path: &Path,
    progress: &Progress,
) -> Result<(Vec<GrainPx>, crate::track::Picture, f64), PipelineError> {
    let first = read_picture(path)?;
    let frame = PixelFrame {
        pixel_size_m: e.pixel_size_m,
        height_px: first.height as f64,
    };
    let region = Region::from_walls(&folder.machine[states[0]].walls(), &frame);
    let options = e.detection.options(e.pixel_size_m);
    let bar = progress.stage(&e.name, "detection", 1);
    let found = detect::detect(&first, Some(&region), &options)
        .map_err(|err| stage_error("detection")(format!("{}: {err}", path.display())))?;
    bar.finished(1);
    let seconds = bar.done().as_secs_f64();
    let grains = found.grains.iter().map(GrainPx::from).collect();
    Ok((grains, first, seconds))
}

/// A finished state's grain, read back from its row (what the tracker needs to continue:
/// position, rotation and status; the row's numbers round-trip exactly).
fn grain_state_of_row(r: &GrainRow) -> GrainState {
    let status = match r.status.as_str() {
        "ok" => Status::Ok,
        "rescued" => Status::Rescued,
        _ => Status::Lost,
    };
    let s = r.radius_m / r.radius_px;
    GrainState {
        u: r.x_px,
        v: r.y_px,
        radius: r.radius_px,
        theta: r.theta_rad,
        du: r.dx_m / s,
        dv: -r.dy_m / s,
        dtheta: r.dtheta_rad,
        zncc: r.zncc,
        zncc_rescue: None,
        sigma_px: f64::NAN,
        status,
    }
}

/// Per state: the grains found, the machine's walls and the contact network.
fn geometry(
    e: &Experiment,
    rows: &[GrainRow],
    machine: &[MachineRow],
) -> Result<Vec<StateGeometry>, PipelineError> {
    let n_grains = rows.iter().map(|r| r.grain + 1).max().unwrap_or(0);
    let lost = Grain {
        centre: [f64::NAN, f64::NAN],
        radius: f64::NAN,
        theta: f64::NAN,
    };
    (0..machine.len())
        .into_par_iter()
        .map(|k| {
            let mut grains = vec![lost; n_grains];
            for r in rows.iter().filter(|r| r.state == k) {
                grains[r.grain] = Grain {
                    centre: [r.x_m, r.y_m],
                    radius: r.radius_m,
                    theta: r.theta_rad,
                };
            }
            let walls = machine[k].walls();
            let contacts = contacts_of_found(&grains, &walls, e)?;
            Ok(StateGeometry {
                grains,
                walls,
                contacts,
            })
        })
        .collect()
}

/// Whether a grain has a position in its state (lost grains have none).
fn is_found(g: &Grain) -> bool {
    g.centre[0].is_finite() && g.centre[1].is_finite() && g.radius.is_finite()
}

/// Contacts among the grains with a position (lost grains are left out), in stable ids.
pub(super) fn contacts_of_found(
    grains: &[Grain],
    walls: &Walls,
    e: &Experiment,
) -> Result<Vec<Contact>, PipelineError> {
    let ids: Vec<usize> = (0..grains.len())
        .filter(|&g| is_found(&grains[g]))
        .collect();
    let found: Vec<Grain> = ids.iter().map(|&g| grains[g]).collect();
    let threshold = e
        .contacts
        .gap_threshold
        .metres(Some(e.pixel_size_m), crate::contacts::mean_radius(&found))
        .map_err(|err| stage_error("contacts")(err.to_string()))?;
    Ok(detect_contacts(&found, walls, threshold)
        .into_iter()
        .map(|mut c| {
            c.i = ids[c.i];
            if let Body::Grain(j) = c.j {
                c.j = Body::Grain(ids[j]);
            }
            c
        })
        .collect())
}

fn cem_with_calibration(
    e: &Experiment,
    geometry: &[StateGeometry],
    machine: &[MachineRow],
) -> Result<(CemForces, Option<f64>), PipelineError> {
    let params = e.cem_params(e.kn_guess_n_m);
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
    let Some(target) = e.calibration.target() else {
        return Ok((forces, Some(e.kn_guess_n_m)));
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
            let state = solve_state(e, &geometry[k], &machine[k], cem_forces[k].as_deref(), k)?;
            ledger.finish_rows(STAGE, k, &state.parts())?;
            ledger.finish_rows(INFO, k, std::slice::from_ref(&state.info))?;
            bar.finished(1);
            Ok(Some(state))
        })
        .collect();
    bar.done();
    out
}

/// CDM on one state from the experiment's start, with its force spread when asked for.
fn solve_state(
    e: &Experiment,
    g: &StateGeometry,
    machine: &MachineRow,
    cem: Option<&[ContactForce]>,
    k: usize,
) -> Result<CdmState, PipelineError> {
    let problem = CdmProblem {
        grains: &g.grains,
        contacts: &g.contacts,
        walls: g.walls,
        stress: WallStress {
            sigma_xx_pa: machine.sigma_xx_pa,
            sigma_yy_pa: machine.sigma_yy_pa,
        },
        material: Material {
            density_kg_m3: e.density_kg_m3,
            rod_length_m: e.rod_length_m,
            mu: e.friction,
            mu_wall: e.wall_friction,
        },
    };
    let options = e.cdm.options();
    let t0 = Instant::now();
    let failed = |err: cdm::CdmError| stage_error("cdm")(format!("state {k}: {err}"));
    let (seed, trust) = warm_start(e, &problem, cem, None).map_err(failed)?;
    let result = cdm::solve(&problem, &seed, &options).map_err(failed)?;
    let spread = match e.cdm.uncertainty_runs {
        0 => None,
        runs => Some(uncertainty::force_spread(
            e,
            &problem,
            &options,
            runs,
            k,
            trust.map(|t| t.beta),
        )?),
    };
    let info = CdmInfo {
        converged: result.status == CdmStatus::Converged,
        sweeps: result.sweeps,
        impulse_change: result.residuals.impulse_change,
        equilibrium_mean: result.residuals.equilibrium_mean,
        wall_load_error: result.residuals.wall_load_error,
        seconds: t0.elapsed().as_secs_f64(),
        overlap_beta: trust.map(|t| t.beta),
        overlap_kn_n_m: trust.map(|t| t.kn_n_m),
        held_grains: result
            .held
            .iter()
            .map(|g| g.to_string())
            .collect::<Vec<_>>()
            .join(" "),
    };
    Ok(CdmState {
        forces: result.forces,
        spread,
        info,
    })
}

/// The CDM start of one state, and what the overlap start trusted (that start only; `beta`
/// imposes a shrinkage instead of measuring it).
pub(super) fn warm_start(
    e: &Experiment,
    problem: &CdmProblem,
    cem: Option<&[ContactForce]>,
    beta: Option<f64>,
) -> Result<(Seed, Option<OverlapTrust>), cdm::CdmError> {
    use config::WarmStart;
    let gap_sigma_m = e.cdm.gap_sigma_px.map(|px| px * e.pixel_size_m);
    if e.cdm.warm_start == WarmStart::Overlaps {
        let o = cdm::overlaps::OverlapOptions {
            compatible: Default::default(),
            noise: e.cdm.geometry_noise(e.pixel_size_m),
            noise_draws: cdm::overlaps::NOISE_DRAWS,
            seed: e.cdm.seed,
            beta,
        };
        let est = cdm::overlaps::overlap_forces(problem, &o)?;
        let seed = Seed {
            forces: est.forces,
            fixed: cdm::Fixed::Nothing,
        };
        let trust = OverlapTrust {
            beta: est.beta,
            kn_n_m: est.kn_n_m,
        };
        return Ok((seed, Some(trust)));
    }
    let forces = match (e.cdm.warm_start, cem) {
        (WarmStart::Cem, Some(f)) => f.to_vec(),
        (WarmStart::Elastic, _) => {
            cdm::elastic::elastic_network(problem, &Default::default())?.forces
        }
        (WarmStart::Compatible, _) => {
            let o = cdm::compatible::CompatibleOptions {
                gap_sigma_m,
                ..Default::default()
            };
            cdm::compatible::compatible_forces(problem, &o)?.forces
        }
        (WarmStart::Zero | WarmStart::Cem | WarmStart::Overlaps, _) => {
            return Ok((Seed::zero(problem.contacts.len()), None));
        }
    };
    let seed = Seed {
        forces,
        fixed: cdm::Fixed::Nothing,
    };
    Ok((seed, None))
}

fn parts_to_result(parts: Vec<CdmPart>, mut info: Vec<CdmInfo>) -> Option<CdmState> {
    let spread = parts
        .iter()
        .map(|p| {
            Some(ContactForce {
                fn_: p.fn_spread_n?,
                ft: p.ft_spread_n?,
            })
        })
        .collect::<Option<Vec<_>>>()
        .filter(|s| !s.is_empty());
    let forces = parts
        .into_iter()
        .map(|p| ContactForce {
            fn_: p.fn_n,
            ft: p.ft_n,
        })
        .collect();
    info.pop().map(|info| CdmState {
        forces,
        spread,
        info,
    })
}

fn write_contacts(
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
fn network(g: &StateGeometry, cdm: Option<&[ContactForce]>) -> NetworkStats {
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
struct Timing {
    /// Detection runs once, on the first state.
    detect: f64,
    track: f64,
    contacts: f64,
    cem: f64,
}

fn state_rows(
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
            let m = &machine[k];
            StateRow {
                state: k,
                image: m.image.clone(),
                time_s: m.time_s,
                strain_yy: (h0 - (m.y_top_m - m.y_bottom_m)) / h0,
                grains: net.grains,
                lost_grains: rows
                    .iter()
                    .filter(|r| r.state == k && r.status == "lost")
                    .count(),
                contacts: g.contacts.len(),
                z: net.z,
                rattler_fraction: net.rattler_fraction(),
                h: net.h_eq3 as f64,
                phi: net.phi,
                sigma_xx_machine_pa: m.sigma_xx_pa,
                sigma_yy_machine_pa: m.sigma_yy_pa,
                sigma_xx_cem_pa: cem_s.map(|s| s[0][0]),
                sigma_yy_cem_pa: cem_s.map(|s| s[1][1]),
                sigma_xx_cdm_pa: cdm_s.map(|s| s[0][0]),
                sigma_yy_cdm_pa: cdm_s.map(|s| s[1][1]),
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
struct MapStates {
    states: Vec<usize>,
    pictures: Vec<PathBuf>,
}

impl MapStates {
    /// The report's map states within the selected `range` (as indices into it), with their
    /// pictures when the maps are drawn over them.
    fn of(e: &Experiment, folder: &ExperimentFolder, range: std::ops::Range<usize>) -> Self {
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

/// How many grains were lost in at least one state.
fn lost_grains(rows: &[GrainRow]) -> usize {
    let lost: BTreeSet<usize> = rows
        .iter()
        .filter(|r| r.status == "lost")
        .map(|r| r.grain)
        .collect();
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
fn write_plots(
    e: &Experiment,
    dir: &Path,
    maps: &MapStates,
    rows: &[GrainRow],
    states: &[StateRow],
    geometry: &[StateGeometry],
    forces: &Forces,
) -> Result<Vec<PlotEntry>, PipelineError> {
    let plots_dir = dir.join("plots");
    let report_err = |err: crate::report::ReportError| stage_error("plots")(err.to_string());
    let mut entries = Vec::new();
    let mut add = |file: String, caption: String| {
        entries.push(PlotEntry {
            file: format!("plots/{file}"),
            caption,
        })
    };
    for &k in &maps.states {
        let g = &geometry[k];
        let picture = backdrop_picture(maps, k)?;
        let backdrop = picture.as_ref().map(|p| plots::Backdrop {
            picture: p,
            frame: PixelFrame {
                pixel_size_m: e.pixel_size_m,
                height_px: p.height() as f64,
            },
        });
        for (name, colour, f) in method_forces(forces, k) {
            let mut segments = plots::branch_segments(&g.grains, &g.contacts, f);
            let file = format!("force_chains_{name}_state{k:04}.png");
            let cdm = forces.cdm[k]
                .as_ref()
                .filter(|_| name == "cdm")
                .map(|s| (s.forces.as_slice(), s.info.converged));
            let (title, caption) = chain_labels(&e.name, name, k, g, cdm, &mut segments);
            let map = plots::ChainMap {
                title: &title,
                walls: g.walls,
                grains: &g.grains,
                segments: &segments,
                backdrop,
                width_px: 900,
                colour,
            };
            plots::force_chain_map(&plots_dir.join(&file), &map).map_err(report_err)?;
            add(file, caption);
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
        let f = plots::Field {
            title: &title,
            walls: g.walls,
            grains: &field,
            width_px: 900,
        };
        plots::displacement_field(&plots_dir.join(&file), &f).map_err(report_err)?;
        add(
            file,
            format!("Displacement (arrows) and rotation (colour) increments, state {k}"),
        );
    }
    stress_plot(&plots_dir.join("stress_evolution.png"), states).map_err(report_err)?;
    add(
        "stress_evolution.png".into(),
        "Machine stresses against the Weber stresses of the inferred forces".into(),
    );
    let last = geometry.len() - 1;
    let eq: Vec<(&str, [u8; 3], Vec<f64>)> = method_forces(forces, last)
        .into_iter()
        .map(|(m, c, f)| (m, c, equilibrium(&geometry[last], f)))
        .collect();
    let values: Vec<plots::MethodValues> = eq
        .iter()
        .map(|(method, colour, values)| plots::MethodValues {
            method,
            colour: *colour,
            values,
        })
        .collect();
    plots::equilibrium_cdf(&plots_dir.join("equilibrium_cdf.png"), &values).map_err(report_err)?;
    add(
        "equilibrium_cdf.png".into(),
        format!("CDF of the distance from equilibrium |F_i|/<f_n>, state {last}"),
    );
    Ok(entries)
}

/// A synthetic experiment (its `truth/` beside `images/`) is scored against its truth:
/// `score.csv`, the Pearson r plot (paper Figs. 2-5) and the r columns of the summary. The
/// truth's states are the pictures', so this runs when the states selected start at 0.
fn score_against_truth(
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
        .map_err(|err| stage_error("plots")(err.to_string()))?;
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
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::frame::WallSide;

    fn row(state: usize, grain: usize, x: f64, status: &str) -> GrainRow {
        GrainRow {
            state,
            image: format!("{state}.png"),
            grain,
            x_m: x,
            y_m: 0.0,
            radius_m: 0.01,
            theta_rad: 0.0,
            dx_m: 0.0,
            dy_m: 0.0,
            dtheta_rad: 0.0,
            x_px: 0.0,
            y_px: 0.0,
            radius_px: 10.0,
            zncc: None,
            status: status.into(),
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
        let g = StateGeometry {
            grains,
            walls,
            contacts,
        };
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
    fn a_kinematics_table_is_checked_row_by_row() {
        let path = Path::new("in/grains.csv");
        let good: Vec<GrainRow> = (0..2)
            .flat_map(|s| (0..3).map(move |g| row(s, g, g as f64, "ok")))
            .collect();
        assert_eq!(check_grain_rows(path, &good, &[0, 1]), Ok(()));
        // a lost grain may have no place; a state not selected is not read
        let mut lost = good.clone();
        lost[4].x_m = f64::NAN;
        lost[4].status = "lost".into();
        lost.push(row(7, 0, f64::NAN, "ok"));
        assert_eq!(check_grain_rows(path, &lost, &[0, 1]), Ok(()));
        let fails = |rows: &[GrainRow], states: &[usize], words: &[&str]| {
            let err = check_grain_rows(path, rows, states).unwrap_err();
            for w in words {
                assert!(err.contains(w), "{err} lacks {w}");
            }
        };
        let mut nan = good.clone();
        nan[4].x_m = f64::NAN;
        fails(
            &nan,
            &[0, 1],
            &["in/grains.csv", "line 6", "x_m = NaN", "lost"],
        );
        let mut flat = good.clone();
        flat[1].radius_m = 0.0;
        fails(&flat, &[0, 1], &["line 3", "radius_m = 0"]);
        fails(&good[..5], &[0, 1], &["grain 2", "none in state 1"]);
        let mut twice = good.clone();
        twice[5].grain = 1;
        fails(&twice, &[0, 1], &["line 7", "second row"]);
        fails(&good, &[0, 1, 2], &["no row of state 2"]);
        fails(&good, &[3], &["no row of state 3"]);
    }
}
