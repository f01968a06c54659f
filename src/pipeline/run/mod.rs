//! `grainforce run`: one campaign, each experiment through the paper's stages in order.
//!
//! pictures -> grains ([`crate::detect`]) -> kinematics ([`crate::track`]) -> contacts
//! ([`crate::contacts`]) -> CEM ([`crate::forces::cem`]) -> k_n calibration
//! ([`crate::forces::calibrate`]) -> CDM ([`crate::forces::cdm`], states in parallel) ->
//! `grains.csv`, `contacts.csv`, `fabric.csv`, `grain_stress.csv`, `states.csv`, `plots/`,
//! `index.md`.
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
//!
//! This file runs the stages in order ([`run_experiment`]) and holds the types they pass on.
//! The stages' bodies live beside it: `kinematics` (pictures or tables to grains, geometry and
//! contacts), `lost` (lost grains placed by their neighbours' motion), `placement` (the first picture's walls, camera roll and perspective, before
//! tracking), `walls` (machine.csv's walls against the grains nearest them), `forces` (CEM,
//! calibration, CDM), `outputs` (tables, plots, scores), `fabric` (`fabric.csv`, its plots)
//! and `grain_stress` (`grain_stress.csv`, the stress maps).

mod fabric;
mod forces;
mod grain_stress;
mod kinematics;
mod lost;
mod outputs;
mod placement;
pub(super) mod walls;

use crate::config::{Campaign, Experiment, Input, Method};
use crate::contacts::walls::WallCheck;
use crate::frame::{Contact, ContactForce, Grain, Walls};
use crate::io::IoError;
use crate::io::experiment::{ExperimentError, ExperimentFolder};
use crate::io::image::PictureError;
use crate::io::tables::{MachineRow, write_csv};
use crate::pipeline::ledger::{Ledger, LedgerError, Upstream, experiment_fingerprint};
use crate::pipeline::log::RunLog;
use crate::pipeline::progress::Progress;
use crate::pipeline::rims;
use crate::report::index::{Summary, write_index};
use crate::report::states::summary;
use fabric::{anisotropy_plot, fabric_rows, force_networks_plot, summarise_fabric};
pub(super) use forces::warm_start;
use forces::{cdm_states, cem_with_calibration};
use grain_stress::grain_stress_rows;
use kinematics::{
    DETECTION, KINEMATICS, KinematicRows, KinematicsStage, contacts_line, geometry,
    kinematics_files,
};
pub(super) use kinematics::{contacts_of_found, picture_size};
use outputs::{
    MapStates, Timing, lost_grains, score_against_truth, state_rows, write_contacts, write_plots,
};
use serde::{Deserialize, Serialize};
use std::path::Path;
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

/// The geometry of one state as the force stages see it: the grains found or placed in it
/// (lost grains left out have no position and take part in no contact), the walls and the
/// detected contacts.
struct StateGeometry {
    grains: Vec<Grain>,
    walls: Walls,
    contacts: Vec<Contact>,
    /// Each grain's widening of the contact threshold (m, by id; empty for none): the
    /// flagged grains' and the state's placed grains' `contacts.flagged_margin_px`, kept for
    /// the re-drawn networks of the force spread (one table shared by the states that place
    /// none).
    margin_m: std::sync::Arc<[f64]>,
    /// The grains placed in this state ([`lost`]: not seen, placed by their neighbours'
    /// motion): their ids and position errors (m per axis, 0 where grains.csv gives none).
    placed: Vec<(usize, f64)>,
}

/// What the CDM stage finished for one state (one part row per contact, then the info).
#[derive(Debug, Clone, Serialize, Deserialize)]
struct CdmPart {
    fn_n: f64,
    ft_n: f64,
    fn_spread_n: Option<f64>,
    ft_spread_n: Option<f64>,
}

/// A grain's row of the CDM stage's grain part: its spread of p (`grain_stress.csv`).
#[derive(Debug, Clone, Serialize, Deserialize)]
struct GrainSpreadPart {
    p_spread_pa: f64,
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
    /// RMS deviation of a_c, a_n, a_t over the uncertainty members (`fabric.csv`'s spreads;
    /// None without members, or in a ledger written before them). Three fields, as the
    /// ledger's rows are plain CSV.
    #[serde(default)]
    a_c_spread: Option<f64>,
    #[serde(default)]
    a_n_spread: Option<f64>,
    #[serde(default)]
    a_t_spread: Option<f64>,
    /// Standard deviation over the members of the strong network's share of the contacts and
    /// of p and of the weak network's q / p (`fabric.csv`'s; None as the anisotropies').
    #[serde(default)]
    strong_contacts_spread: Option<f64>,
    #[serde(default)]
    strong_p_spread: Option<f64>,
    #[serde(default)]
    weak_q_spread: Option<f64>,
    /// Standard deviation of the Weber sigma_xx and sigma_yy over the members (Pa;
    /// `states.csv`'s; None as the anisotropies').
    #[serde(default)]
    sigma_xx_spread_pa: Option<f64>,
    #[serde(default)]
    sigma_yy_spread_pa: Option<f64>,
}

impl CdmInfo {
    fn held_count(&self) -> usize {
        self.held_grains.split_whitespace().count()
    }

    /// The anisotropies' spread, where the members gave one.
    fn anisotropy_spread(&self) -> Option<[f64; 3]> {
        Some([self.a_c_spread?, self.a_n_spread?, self.a_t_spread?])
    }

    /// The force networks' spread, where the members gave one.
    fn network_spread(&self) -> Option<[f64; 3]> {
        Some([
            self.strong_contacts_spread?,
            self.strong_p_spread?,
            self.weak_q_spread?,
        ])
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
/// What CDM gave one state: forces, their spread and the grains' spread of p over re-drawn
/// geometry (when asked for) and the solver's report.
#[derive(Debug, Clone)]
struct CdmState {
    forces: Vec<ContactForce>,
    spread: Option<Vec<ContactForce>>,
    /// Each grain's spread of p over the members (Pa), when asked for.
    grain_p_spread: Option<Vec<f64>>,
    info: CdmInfo,
}

impl CdmState {
    /// The ledger's part rows of this state, one per contact (read back by
    /// [`forces::parts_to_result`]).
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
/// there, see [`super::campaign::run_campaign`]): kinematics, contacts, forces, then the
/// tables, plots and index.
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

    let kin = KinematicsStage {
        campaign,
        e,
        folder: &folder,
        states: &states,
        ledger: &ledger,
        dir,
        progress,
    };
    let kin = kin.run(&say)?;
    // every position is in the frame of the roll and perspective measured on the first
    // picture, if any
    let resolved = kin.resolved(e);
    let e = resolved.as_ref().unwrap_or(e);
    let (geometry, wall_check, contacts) = contacts_stage(e, &kin, &machine, &say)?;
    let (forces, cem) = forces_stage(e, &geometry, &machine, &ledger, progress, &say)?;
    let results = Results {
        e,
        dir,
        folder: &folder,
        range,
        kin: &kin,
        machine: &machine,
        geometry: &geometry,
        forces: &forces,
        wall_check: &wall_check,
    };
    let timing = Timing {
        detect: kin.detect,
        track: kin.track,
        contacts,
        cem,
    };
    let summary = results.write(timing)?;
    say(summary.line())?;
    Ok(summary)
}

/// Each state's geometry and contact network, machine.csv's walls checked against the grains
/// (and placed with `walls = "grains"`); with the contact stage's time per state (s).
fn contacts_stage(
    e: &Experiment,
    kin: &KinematicRows,
    machine: &[MachineRow],
    say: &impl Fn(String) -> Result<(), IoError>,
) -> Result<(Vec<StateGeometry>, WallCheck, f64), PipelineError> {
    let t0 = Instant::now();
    let mut geometry = geometry(e, &kin.rows, machine, &kin.flagged)?;
    let wall_check = walls::place_walls(e, &mut geometry, machine)?;
    let seconds = t0.elapsed().as_secs_f64() / machine.len() as f64;
    say(walls::walls_line(e, &wall_check))?;
    for line in [
        walls::fixed_line(e),
        walls::unloaded_line(&geometry, machine, e.cdm.fixed()),
    ]
    .into_iter()
    .flatten()
    {
        say(line)?;
    }
    let found: usize = geometry.iter().map(|g| g.contacts.len()).sum();
    say(contacts_line(e, found, machine.len(), &kin.flagged))?;
    Ok((geometry, wall_check, seconds))
}

/// What an experiment's tables, plots and index are made of.
struct Results<'a> {
    e: &'a Experiment,
    dir: &'a Path,
    folder: &'a ExperimentFolder,
    /// The states selected, as indices of machine.csv.
    range: std::ops::Range<usize>,
    kin: &'a KinematicRows,
    machine: &'a [MachineRow],
    geometry: &'a [StateGeometry],
    forces: &'a Forces,
    wall_check: &'a WallCheck,
}

impl Results<'_> {
    /// Write `contacts.csv`, `fabric.csv`, `grain_stress.csv`, `states.csv`, the plots and
    /// `index.md` (scored against the truth where the experiment folder has one).
    fn write(&self, timing: Timing) -> Result<Summary, PipelineError> {
        let (e, dir, geometry, forces) = (self.e, self.dir, self.geometry, self.forces);
        let rows = &self.kin.rows;
        write_contacts(dir, geometry, forces)?;
        let fabric = fabric_rows(e, geometry, forces);
        write_csv(&dir.join("fabric.csv"), &fabric)?;
        write_csv(
            &dir.join("grain_stress.csv"),
            &grain_stress_rows(e, geometry, forces),
        )?;
        let state_rows = state_rows(e, rows, self.machine, geometry, forces, timing);
        write_csv(&dir.join("states.csv"), &state_rows)?;
        let maps = MapStates::of(e, self.folder, self.range.clone());
        let mut plots = write_plots(e, dir, &maps, rows, &state_rows, geometry, forces)?;
        let plots_dir = dir.join("plots");
        plots.push(anisotropy_plot(&plots_dir, &state_rows, &fabric)?);
        plots.push(force_networks_plot(&plots_dir, &state_rows, &fabric)?);
        let n_grains = geometry.first().map_or(0, |g| g.grains.len());
        let mut summary = summary(&e.name, &state_rows, n_grains, lost_grains(rows), plots);
        summary.detections = self.kin.detections;
        let roll = self.kin.roll.map_or(String::new(), |r| r.cell());
        let tilt = self.kin.perspective.map_or(String::new(), |p| p.cell());
        let fixed = walls::fixed_cell(e);
        summary.walls =
            walls::offsets_cell(e, self.wall_check).map(|cell| cell + &roll + &tilt + &fixed);
        summarise_fabric(&mut summary, &fabric);
        let truth = self.folder.folder.join("truth");
        if truth.join("contacts.csv").is_file() {
            score_against_truth(&truth, dir, &state_rows, &mut summary)?;
        }
        write_index(dir, &summary)?;
        Ok(summary)
    }
}

/// CEM with the k_n calibration, then CDM, for the methods the experiment runs; returns the
/// forces with CEM's time per state (s).
fn forces_stage(
    e: &Experiment,
    geometry: &[StateGeometry],
    machine: &[MachineRow],
    ledger: &Ledger,
    progress: &Progress,
    say: &impl Fn(String) -> Result<(), IoError>,
) -> Result<(Forces, f64), PipelineError> {
    let t0 = Instant::now();
    let (cem_forces, kn) = if e.runs(Method::Cem) {
        cem_with_calibration(e, geometry, machine)?
    } else {
        (vec![None; geometry.len()], None)
    };
    let cem = t0.elapsed().as_secs_f64() / geometry.len() as f64;
    if let Some(k) = kn {
        say(format!("cem: k_n = {k:.4e} N/m"))?;
    }
    let cdm_forces = if e.runs(Method::Cdm) {
        let cdm = cdm_states(e, geometry, machine, &cem_forces, ledger, progress)?;
        for line in cdm_log_lines(&cdm) {
            say(line)?;
        }
        cdm
    } else {
        vec![None; geometry.len()]
    };
    let forces = Forces {
        cem: cem_forces,
        kn,
        cdm: cdm_forces,
    };
    Ok((forces, cem))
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
        stages: &[
            rims::RIMS,
            KINEMATICS,
            DETECTION,
            placement::ROLL,
            placement::PERSPECTIVE,
        ],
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

#[cfg(test)]
mod tests {
    use super::CdmInfo;

    /// A ledger's `cdm_info` row, headerless and positional, as grainforce wrote it before the
    /// force networks' spreads (2026-12-23): it still reads, without them.
    #[test]
    fn an_older_cdm_info_row_reads_without_the_newer_fields() {
        let row =
            "true,756,9.98e-7,4.57e-6,4.27e-6,3.31,0.957,52028689.9,,0.00378,0.00900,0.00232\n";
        let mut rdr = csv::ReaderBuilder::new()
            .has_headers(false)
            .from_reader(row.as_bytes());
        let info: CdmInfo = rdr.deserialize().next().expect("a row").expect("reads");
        assert!(info.converged && info.sweeps == 756);
        assert_eq!(info.anisotropy_spread(), Some([0.00378, 0.00900, 0.00232]));
        assert_eq!(info.network_spread(), None);
        assert_eq!(info.held_count(), 0);
    }
}
