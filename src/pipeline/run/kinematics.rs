//! The experiment's kinematics: grains tracked from its pictures (detection of the first, then
//! tracking, resumable through the ledger), or read from a grains.csv or TRACKER `dic_out`
//! table and checked row by row; and each state's geometry and contact network from them.

use super::placement::{self, MeasuredPerspective, MeasuredRoll, PERSPECTIVE, Placement, ROLL};
use super::{PipelineError, StateGeometry, lost, stage_error, walls};
use crate::config::Campaign;
use crate::config::{CameraRoll, Experiment, Input, WallPlacement};
use crate::contacts::detect_contacts_widened;
use crate::contacts::walls::median;
use crate::detect::{self, Region};
use crate::frame::{Body, Contact, Grain, PixelFrame, Walls};
use crate::io::IoError;
use crate::io::experiment::{ExperimentFolder, file_name, list_pictures, natural_cmp};
use crate::io::image::{check_size, is_lossy, read_picture};
use crate::io::tables::{DetectionRow, GrainRow, MachineRow, PLACED, read_csv, write_csv};
use crate::io::tracker::{read_dic_out as read_dic_file, states_from_dic};
use crate::pipeline::ledger::Ledger;
use crate::pipeline::progress::Progress;
use crate::pipeline::rims;
use crate::report::index::DetectionCounts;
use crate::track::rigid::{PointPair, Rigid};
use crate::track::sequence::{self, GrainState, track_sequence_from};
use crate::track::{GrainPx, Kinematics, Status};
use rayon::prelude::*;
use std::collections::{BTreeMap, BTreeSet, HashMap};
use std::path::{Path, PathBuf};
use std::time::Instant;

/// What the kinematics stage gives the others.
pub(super) struct KinematicRows {
    /// Every selected state's grain rows, as written to `grains.csv`.
    pub(super) rows: Vec<GrainRow>,
    /// Detection time (s, all of it: it runs on the first state, and again when averaging).
    pub(super) detect: f64,
    /// Tracking (or reading) time per state (s).
    pub(super) track: f64,
    /// What detection flagged; None where no detection ran.
    pub(super) detections: Option<DetectionCounts>,
    /// By grain id, whether detection flagged the grain (`flagged`); empty where no
    /// detection ran.
    pub(super) flagged: Vec<bool>,
    /// With `camera_roll_deg = "auto"`, the roll measured on the first picture, and with
    /// `perspective = "auto"` the perspective (every position is in their frame).
    pub(super) roll: Option<MeasuredRoll>,
    pub(super) perspective: Option<MeasuredPerspective>,
}

impl KinematicRows {
    /// `e` in the frame of the roll and perspective measured on its first picture; None where
    /// neither was measured.
    pub(super) fn resolved(&self, e: &Experiment) -> Option<Experiment> {
        resolved(e, self.roll, self.perspective)
    }
}

/// `e` in the frame of a measured roll and perspective; None where neither was measured.
fn resolved(
    e: &Experiment,
    roll: Option<MeasuredRoll>,
    perspective: Option<MeasuredPerspective>,
) -> Option<Experiment> {
    if roll.is_none() && perspective.is_none() {
        return None;
    }
    let roll_deg = roll.map_or(e.roll_deg(), |r| r.camera_roll_deg);
    let map = perspective.and_then(|p| p.map());
    Some(e.with_roll_deg(roll_deg).with_perspective(map))
}

/// What the kinematics stage reads: the experiment, its selected states and where it finishes
/// its parts.
pub(super) struct KinematicsStage<'a> {
    pub(super) campaign: &'a Campaign,
    pub(super) e: &'a Experiment,
    pub(super) folder: &'a ExperimentFolder,
    pub(super) states: &'a [usize],
    pub(super) ledger: &'a Ledger,
    pub(super) dir: &'a Path,
    pub(super) progress: &'a Progress,
}

impl KinematicsStage<'_> {
    /// Grain rows of every state (detected and tracked, or read), rims averaged when asked
    /// for, written to `grains.csv`.
    pub(super) fn run(
        &self,
        say: &impl Fn(String) -> Result<(), IoError>,
    ) -> Result<KinematicRows, PipelineError> {
        let t0 = Instant::now();
        let (rows, detect) = self.grain_rows()?;
        let (roll, perspective) = self.measured_frame(say)?;
        let resolved = resolved(self.e, roll, perspective);
        let e = resolved.as_ref().unwrap_or(self.e);
        let detected: Option<Vec<DetectionRow>> = self
            .ledger
            .is_done(DETECTION, self.states[0])
            .then(|| self.ledger.read_rows(DETECTION, self.states[0]))
            .transpose()?;
        let (rows, averaged, averaging) = self.averaged(e, rows, detected.as_deref(), say)?;
        let detect = detect + averaging;
        let (rows, placed) = self.registered_and_placed(e, rows, say)?;
        // The earlier results stay until this run has kinematics of its own (a bad picture
        // loses nothing); from here on they would sit beside results they do not belong with.
        if self.ledger.afresh() && remove_results(self.dir)? {
            say("results of a run with other inputs or settings removed".into())?;
        }
        write_csv(&self.dir.join("grains.csv"), &rows)?;
        let (detections, flags) = match detected {
            Some(found) => self.write_detections(found, &averaged, say)?,
            None => (None, Vec::new()),
        };
        let n = self.states.len() as f64;
        let track = (t0.elapsed().as_secs_f64() - detect) / n;
        let lost = rows.iter().filter(|r| !r.seen()).count();
        say(format!(
            "kinematics: {} grain rows, {lost} lost, detection {detect:.2} s, tracking {:.2} s",
            rows.len(),
            track * n
        ))?;
        for line in rescued_states(&rows).into_iter().chain(placed.line()) {
            say(line)?;
        }
        Ok(KinematicRows {
            rows,
            detect,
            track,
            detections,
            flagged: flags,
            roll,
            perspective,
        })
    }

    /// The camera's roll and perspective measured on the first picture (where `"auto"`),
    /// each said in the log.
    fn measured_frame(
        &self,
        say: &impl Fn(String) -> Result<(), IoError>,
    ) -> Result<(Option<MeasuredRoll>, Option<MeasuredPerspective>), PipelineError> {
        let (roll, perspective) = (self.measured_roll()?, self.measured_perspective()?);
        if let Some(roll) = &roll {
            say(roll.line())?;
        }
        if let Some(p) = &perspective {
            say(p.line())?;
        }
        Ok((roll, perspective))
    }

    /// `rows` with every grain's rim averaged over `detection.average_pictures` pictures (from
    /// pictures only; `detected`, the first picture's detections, weigh the fits), with what
    /// the averaging found per grain and the seconds it took.
    fn averaged(
        &self,
        e: &Experiment,
        rows: Vec<GrainRow>,
        detected: Option<&[DetectionRow]>,
        say: &impl Fn(String) -> Result<(), IoError>,
    ) -> Result<(Vec<GrainRow>, Vec<detect::average::Correction>, f64), PipelineError> {
        if e.input != Input::Pictures || e.detection.average_pictures <= 1 {
            return Ok((rows, Vec::new(), 0.0));
        }
        let t = Instant::now();
        let sigma = first_sigma_px(detected.unwrap_or_default());
        let (rows, c) = rims::average_rims(e, self.folder, self.states, self.ledger, rows, &sigma)?;
        say(rims::summary(&c, e.detection.average_pictures))?;
        Ok((rows, c, t.elapsed().as_secs_f64()))
    }

    /// `rows` registered to each state's walls (`walls = "grains_per_state"`) and with the
    /// lost grains placed by their neighbours' motion (`contacts.place_lost`).
    fn registered_and_placed(
        &self,
        e: &Experiment,
        rows: Vec<GrainRow>,
        say: &impl Fn(String) -> Result<(), IoError>,
    ) -> Result<(Vec<GrainRow>, lost::Placed), PipelineError> {
        let rows = if e.walls == WallPlacement::GrainsPerState {
            let machine: Vec<&MachineRow> = self
                .states
                .iter()
                .map(|&s| &self.folder.machine[s])
                .collect();
            let (rows, registration) = walls::registered(e, &machine, rows)?;
            say(walls::registration_line(e, &registration))?;
            rows
        } else {
            rows
        };
        Ok(if e.contacts.place_lost {
            lost::place_lost(rows)
        } else {
            (rows, lost::Placed::default())
        })
    }

    /// Detection on the first picture (at `path`), finished through the ledger (what `"auto"`
    /// settings measured, then the detection rows): the grains tracking starts from, the
    /// picture and the seconds detection took.
    fn detect_and_finish(
        &self,
        path: &Path,
    ) -> Result<(Vec<GrainPx>, crate::track::Picture, f64), PipelineError> {
        let (ledger, first_state) = (self.ledger, self.states[0]);
        let first = detect_first(self.e, self.folder, self.states, path, self.progress)?;
        finish_placed(ledger, first_state, first.roll, first.perspective)?;
        let rows: Vec<DetectionRow> = first
            .grains
            .iter()
            .enumerate()
            .map(|(i, g)| DetectionRow::of(i, g))
            .collect();
        ledger.finish_rows(DETECTION, first_state, &rows)?;
        let grains = first.grains.iter().map(GrainPx::from).collect();
        Ok((grains, first.picture, first.seconds))
    }

    /// Write `detection.csv` (the first picture's rows, with what averaging the rims over
    /// pictures gave) and say what detection flagged; returns the counts index.md shows and
    /// the flagged grains by id.
    fn write_detections(
        &self,
        mut found: Vec<DetectionRow>,
        averaged: &[detect::average::Correction],
        say: &impl Fn(String) -> Result<(), IoError>,
    ) -> Result<(Option<DetectionCounts>, Vec<bool>), PipelineError> {
        let (folder, states) = (self.folder, self.states);
        for row in found.iter_mut() {
            if let Some(c) = averaged.get(row.grain) {
                row.averaged_pictures = Some(c.pictures);
                row.rim_spread_px = c.spread_px.is_finite().then_some(c.spread_px);
            }
            row.flagged = flagged(row);
        }
        write_csv(&self.dir.join("detection.csv"), &found)?;
        say(detection_summary(&found))?;
        let lossy = states
            .iter()
            .filter(|&&s| is_lossy(&folder.pictures[s]))
            .count();
        if lossy > 0 {
            say(format!(
                "pictures: {lossy} of {} are JPEG (lossy): rims of small grains boxed in by \
                 their neighbours are less accurate, and flagged in detection.csv \
                 (docs/STAGES.md, Detection and tracking, JPEG, gives the cost per quality)",
                states.len()
            ))?;
        }
        let counts = DetectionCounts {
            untrusted: found.iter().filter(|r| !r.trusted).count(),
            uncertain: found.iter().filter(|r| uncertain_centre(r)).count(),
            sparse: found.iter().filter(|r| sparse_rim(r)).count(),
            flagged: found.iter().filter(|r| r.flagged).count(),
            lossy_pictures: (lossy, states.len()),
        };
        Ok((Some(counts), by_grain(&found, |r| r.flagged)))
    }

    /// The roll `camera_roll_deg = "auto"` measured on the first picture (finished before any
    /// state is tracked); None for a given roll.
    fn measured_roll(&self) -> Result<Option<MeasuredRoll>, PipelineError> {
        let auto = matches!(self.e.camera_roll_deg, CameraRoll::Measured(_));
        self.measured(ROLL, auto, "camera roll")
    }

    /// The perspective `perspective = "auto"` measured on the first picture.
    fn measured_perspective(&self) -> Result<Option<MeasuredPerspective>, PipelineError> {
        self.measured(PERSPECTIVE, self.e.perspective.is_some(), "perspective")
    }

    /// The first state's part of a stage that measures the camera (when `auto`), finished
    /// before any state is tracked.
    fn measured<T: serde::de::DeserializeOwned + Copy>(
        &self,
        stage: &str,
        auto: bool,
        what: &str,
    ) -> Result<Option<T>, PipelineError> {
        if !auto {
            return Ok(None);
        }
        let first = self.states[0];
        if !self.ledger.is_done(stage, first) {
            return Err(stage_error("tracking")(format!(
                "the resume ledger in {} holds tracked states but no {what} measured on the \
                 first picture; remove {} and run again",
                self.dir.display(),
                self.dir.join("resume").display()
            )));
        }
        let rows: Vec<T> = self.ledger.read_rows(stage, first)?;
        Ok(rows.first().copied())
    }

    /// The experiment in the frame of the roll and perspective measured on its first
    /// picture; None where neither is measured.
    fn resolved(&self) -> Result<Option<Experiment>, PipelineError> {
        let (roll, perspective) = (self.measured_roll()?, self.measured_perspective()?);
        Ok(resolved(self.e, roll, perspective))
    }

    /// Grain kinematics of the selected states: tracked from the pictures, or read from a
    /// table; with the seconds detection took (0 when it did not run).
    fn grain_rows(&self) -> Result<(Vec<GrainRow>, f64), PipelineError> {
        let (e, folder, states, ledger) = (self.e, self.folder, self.states, self.ledger);
        let detect = if states.iter().all(|&s| ledger.is_done(KINEMATICS, s)) {
            0.0
        } else if let Input::Pictures = e.input {
            self.track_pictures()?
        } else {
            let rows = match &e.input {
                Input::GrainsCsv(path) => read_grains_csv(path, states)?,
                Input::DicOut(dir) => {
                    let (rows, roll, perspective) = read_dic_out(e, folder, dir, states)?;
                    finish_placed(ledger, states[0], roll, perspective)?;
                    rows
                }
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

    /// Detection on the first selected picture, then tracking through the others, each state
    /// finished through the ledger as soon as it is tracked; a resumed run continues after the
    /// states already finished (state 0 finished means detection is not redone). Returns the
    /// seconds detection took (0 when it did not run).
    fn track_pictures(&self) -> Result<f64, PipelineError> {
        let (e, folder, states, ledger, progress) =
            (self.e, self.folder, self.states, self.ledger, self.progress);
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
                let (grains, picture, seconds) = self.detect_and_finish(paths[0])?;
                let size = (picture.width, picture.height);
                (grains, size, Some(picture), seconds)
            }
        };
        let frame = self.resolved()?.as_ref().unwrap_or(e).pixel_frame(size);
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
            self.campaign.max_pictures_in_flight,
            finish,
        )
        .map_err(|err| stage_error("tracking")(err.to_string()))?;
        Ok(detect_seconds)
    }
}

/// Each grain's centre error in the first picture by grain id (NaN where not known: a coarse
/// rim, or a ledger written before it was kept).
fn first_sigma_px(found: &[DetectionRow]) -> Vec<f64> {
    let mut sigma = vec![f64::NAN; found.iter().map(|r| r.grain + 1).max().unwrap_or(0)];
    for r in found {
        sigma[r.grain] = r.centre_sigma_px.unwrap_or(f64::NAN);
    }
    sigma
}

/// The ledger stage of the grain rows, one part per state.
pub(super) const KINEMATICS: &str = "kinematics";

/// The ledger stage of how the grains were found in the first picture (one part, the first
/// state's).
pub(super) const DETECTION: &str = "detection";

/// What run.log says of detection: the grains whose centre and radius rest on no refined,
/// fully visible rim, by id; those whose rim fit leaves the centre uncertain; the sparse rims;
/// and, when detection was averaged, those whose rim fits spread over the pictures.
fn detection_summary(found: &[DetectionRow]) -> String {
    let ids = |keep: &dyn Fn(&DetectionRow) -> bool| -> String {
        let ids: Vec<String> = found
            .iter()
            .filter(|r| keep(r))
            .map(|r| r.grain.to_string())
            .collect();
        if ids.is_empty() {
            "none".into()
        } else {
            ids.join(" ")
        }
    };
    let trusted = found.iter().filter(|r| r.trusted).count();
    format!(
        "detection: {} grains in the first picture, {trusted} on a refined, fully visible rim; \
         coarse estimate only (centre and radius off by up to a few px, see detection.csv): \
         {}; cut by a wall or the picture border: {}; rims whose fit leaves the centre \
         uncertain by over {UNSURE_CENTRE_PX} px (`centre_sigma_px`): {}; sparse rims, \
         fitted on under {:.0} % of their unblocked rays (a few points of a boxed grain can \
         agree on a wrong circle, `edge_points` / `rim_rays`): {}{}",
        found.len(),
        ids(&|r| r.rim == "coarse"),
        ids(&|r| r.cut_by_wall || r.cut_by_border),
        ids(&|r| r.centre_sigma_px.is_some_and(above)),
        100.0 * detect::SPARSE_RIM_SHARE,
        ids(&sparse_rim),
        if found.iter().any(|r| r.averaged_pictures.is_some()) {
            format!(
                "; rims whose fits spread over {UNSURE_CENTRE_PX} px over the pictures (centres \
                 less certain, `rim_spread_px`): {}",
                ids(&|r| r.rim_spread_px.is_some_and(above))
            )
        } else {
            String::new()
        },
    )
}

/// The uncertainty of a centre above which run.log names the grain, from its first picture's
/// rim fit (`centre_sigma_px`) or the spread of its fits over the pictures (`rim_spread_px`):
/// detection's. On the report's 1852-grain biaxial pictures the 39 averaged centres whose
/// spread was above it erred 0.107 px, against 0.039 px (docs/STAGES.md).
const UNSURE_CENTRE_PX: f64 = detect::UNSURE_CENTRE_PX;

fn above(sigma: f64) -> bool {
    sigma > UNSURE_CENTRE_PX
}

/// A centre run.log names as uncertain, by its fit or by its fits' spread.
fn uncertain_centre(r: &DetectionRow) -> bool {
    r.centre_sigma_px.is_some_and(above) || r.rim_spread_px.is_some_and(above)
}

/// A grain whose detected disk may be off by more than the contact threshold: its rim is
/// coarse or cut (not trusted), its centre uncertain by over 0.1 px, or its rim sparse.
fn flagged(r: &DetectionRow) -> bool {
    !r.trusted || uncertain_centre(r) || sparse_rim(r)
}

/// `test` of each detection row, by grain id (false for ids with no row).
fn by_grain(found: &[DetectionRow], test: fn(&DetectionRow) -> bool) -> Vec<bool> {
    let mut out = vec![false; found.iter().map(|r| r.grain + 1).max().unwrap_or(0)];
    for r in found {
        out[r.grain] = test(r);
    }
    out
}

/// A rim fitted on under `detect::SPARSE_RIM_SHARE` of its unblocked rays (a row written
/// before `rim_rays` was kept has 0 rays and is not one).
fn sparse_rim(r: &DetectionRow) -> bool {
    detect::sparse_rim(r.edge_points, r.rim_rays)
}

/// What run.log says of the contacts found, and how far the threshold was widened.
pub(super) fn contacts_line(
    e: &Experiment,
    found: usize,
    states: usize,
    flagged: &[bool],
) -> String {
    let widened = flagged.iter().filter(|&&f| f).count();
    let margin = e.contacts.flagged_margin_px;
    if widened > 0 && margin > 0.0 {
        format!(
            "contacts: {found} over {states} states; threshold widened by {margin} px about the \
             {widened} grains detection flagged (`contacts.flagged_margin_px`)"
        )
    } else {
        format!("contacts: {found} over {states} states")
    }
}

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
const RESULTS: [&str; 8] = [
    "grains.csv",
    "detection.csv",
    "contacts.csv",
    "fabric.csv",
    "states.csv",
    "score.csv",
    "index.md",
    "plots",
];

/// Remove the results of an earlier run from `dir` once a run starting afresh writes its first
/// (they must not stay beside its own if it then fails or is killed); whether there were any.
pub(super) fn remove_results(dir: &Path) -> Result<bool, IoError> {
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
        if let Some(sigma) = r.placed_sigma_px.filter(|s| !(s.is_finite() && *s >= 0.0)) {
            return Err(format!(
                "{file}: line {line}: grain {} of state {} has placed_sigma_px = {sigma}; give \
                 a finite error of 0 or more, or leave the cell empty",
                r.grain, r.state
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
pub(super) fn kinematics_files(input: &Input) -> Result<Vec<PathBuf>, PipelineError> {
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
/// picture of the experiment's `images/`; with `camera_roll_deg = "auto"` (or `perspective =
/// "auto"`), the roll (or perspective) is measured on the first state's grains (returned with
/// the rows).
fn read_dic_out(
    e: &Experiment,
    folder: &ExperimentFolder,
    dir: &Path,
    states: &[usize],
) -> Result<DicRows, PipelineError> {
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
    let mut kin = Kinematics { states: Vec::new() };
    for &s in states {
        let dic = read_dic_file(&files[s])?;
        kin.states
            .push(states_from_dic(&dic, e.tracking.lost_below));
    }
    let found: Vec<[f64; 3]> = kin.states[0]
        .iter()
        .filter(|g| g.status != Status::Lost)
        .map(|g| [g.u, g.v, g.radius])
        .collect();
    let in_frame = |at: &Placement| {
        let frame = checked_frame(&at.experiment(e), &pictures[0], &first, "tracking")?;
        let grains = in_metres(found.iter().copied(), &frame);
        Ok((frame, grains))
    };
    let machine = folder.machine[states[0]].walls();
    let loaded = walls::loaded(e, states.iter().map(|&s| &folder.machine[s]))[0];
    let placed = placement::place(e, machine, loaded, false, in_frame)?;
    let frame = placed.found;
    let images: Vec<String> = states
        .iter()
        .map(|&s| folder.machine[s].image.clone())
        .collect();
    Ok((
        kin.grain_rows(&frame, &images),
        placed.roll,
        placed.perspective,
    ))
}

/// run.log's lines on the states where tracking found most grains only by a wider search
/// (`rescued`; after a camera knocked between two pictures, the whole picture's turn and
/// shift and the rigid motion of the grains found moved their predictions,
/// [`crate::track::sequence`]):
/// how many, the median step of the grains from the state before (px), and the rigid motion
/// that fits their steps best ([`Rigid::fit`]): its turn, and the RMS of what it leaves.
fn rescued_states(rows: &[GrainRow]) -> Vec<String> {
    let states = rows.iter().map(|r| r.state + 1).max().unwrap_or(0);
    let mut by_state: Vec<Vec<&GrainRow>> = vec![Vec::new(); states];
    for r in rows {
        by_state[r.state].push(r);
    }
    (1..states)
        .filter_map(|k| {
            let found: Vec<&&GrainRow> = by_state[k].iter().filter(|r| r.seen()).collect();
            let rescued = found.iter().filter(|r| r.status == "rescued").count();
            if 2 * rescued <= found.len() {
                return None;
            }
            let before: HashMap<usize, &GrainRow> = by_state[k - 1]
                .iter()
                .filter(|r| r.seen())
                .map(|r| (r.grain, *r))
                .collect();
            let steps: Vec<PointPair> = found
                .iter()
                .filter_map(|r| {
                    let b = before.get(&r.grain)?;
                    Some(([b.x_px, b.y_px], [r.x_px, r.y_px]))
                })
                .collect();
            let (mut du, mut dv): (Vec<f64>, Vec<f64>) = steps
                .iter()
                .map(|(b, r)| (r[0] - b[0], r[1] - b[1]))
                .unzip();
            Some(format!(
                "tracking: in state {k} ({}) {rescued} of {} grains were found only by a wider \
                 search (`rescued`), their median step from the state before ({:+.2}, {:+.2}) px \
                 (u, v){}: where that leaves little of the step, the pictures moved as a whole \
                 (a camera knocked?); the walls' check says whether they moved against \
                 machine.csv's walls",
                by_state[k][0].image,
                found.len(),
                median(&mut du).unwrap_or(f64::NAN),
                median(&mut dv).unwrap_or(f64::NAN),
                rigid_clause(&steps)
            ))
        })
        .collect()
}

/// ", and the rigid motion that fits their steps best turns by .. deg (...) and leaves .. px
/// RMS"; empty where no motion fits.
fn rigid_clause(steps: &[PointPair]) -> String {
    let Some(motion) = Rigid::fit(steps) else {
        return String::new();
    };
    // a turn counter-clockwise in (u right, v down) is clockwise in the physical frame
    format!(
        ", and the rigid motion that fits their steps best turns by {:+.3} deg \
         (counter-clockwise in the physical frame) and leaves {:.2} px RMS",
        -motion.angle.to_degrees(),
        motion.rms_left(steps)
    )
}

/// The pixel frame of `picture` (read from `path`), its lens checked to map the whole picture
/// one to one; the error names the stage, the file and the coefficient.
fn checked_frame(
    e: &Experiment,
    path: &Path,
    picture: &crate::track::Picture,
    stage: &'static str,
) -> Result<PixelFrame, PipelineError> {
    if let Some(lens) = &e.lens {
        lens.check_picture((picture.width as f64, picture.height as f64))
            .map_err(|err| stage_error(stage)(format!("{}: {err}", path.display())))?;
    }
    Ok(e.pixel_frame((picture.width, picture.height)))
}

/// A picture's (width, height) from its header, the error naming the stage and the file.
pub(in crate::pipeline) fn picture_size(
    path: &Path,
    stage: &'static str,
) -> Result<(usize, usize), PipelineError> {
    image::image_dimensions(path)
        .map(|(w, h)| (w as usize, h as usize))
        .map_err(|err| stage_error(stage)(format!("{}: {err}", path.display())))
}

/// What detection on the first picture gave: the grains, the picture (tracking starts from
/// it), the seconds it took and what `"auto"` settings measured.
struct FirstDetection {
    grains: Vec<detect::DetectedGrain>,
    picture: crate::track::Picture,
    seconds: f64,
    roll: Option<MeasuredRoll>,
    perspective: Option<MeasuredPerspective>,
}

/// Grain detection on the first picture, inside the walls of its machine row; with `walls =
/// "grains"` (or `"grains_per_state"`) inside the walls its grains show, and with
/// `camera_roll_deg = "auto"` or `perspective = "auto"` in the frame they show
/// ([`placement::place`]).
fn detect_first(
    e: &Experiment,
    folder: &ExperimentFolder,
    states: &[usize],
    path: &Path,
    progress: &Progress,
) -> Result<FirstDetection, PipelineError> {
    let picture = read_picture(path)?;
    let options = e.detect_options();
    let detect_in = |at: &Placement| {
        let frame = checked_frame(&at.experiment(e), path, &picture, "detection")?;
        let found = detect::detect(
            &picture,
            Some(&Region::from_walls(&at.walls, &frame)),
            &options,
        )
        .map(|found| found.grains)
        .map_err(|err| stage_error("detection")(format!("{}: {err}", path.display())))?;
        let grains = grains_in_metres(&found, &frame);
        Ok((found, grains))
    };
    let bar = progress.stage(&e.name, "detection", 1);
    let machine = folder.machine[states[0]].walls();
    let loaded = walls::loaded(e, states.iter().map(|&s| &folder.machine[s]))[0];
    let move_walls = e.walls != WallPlacement::Machine;
    let placed = placement::place(e, machine, loaded, move_walls, detect_in)?;
    bar.finished(1);
    let seconds = bar.done().as_secs_f64();
    Ok(FirstDetection {
        grains: placed.found,
        picture,
        seconds,
        roll: placed.roll,
        perspective: placed.perspective,
    })
}

/// TRACKER's rows, with the roll and the perspective measured on the first state.
type DicRows = (
    Vec<GrainRow>,
    Option<MeasuredRoll>,
    Option<MeasuredPerspective>,
);

/// Finish what `"auto"` settings measured on the first state through the ledger.
fn finish_placed(
    ledger: &Ledger,
    first_state: usize,
    roll: Option<MeasuredRoll>,
    perspective: Option<MeasuredPerspective>,
) -> Result<(), PipelineError> {
    if let Some(roll) = roll {
        ledger.finish_rows(ROLL, first_state, &[roll])?;
    }
    if let Some(p) = perspective {
        ledger.finish_rows(PERSPECTIVE, first_state, &[p])?;
    }
    Ok(())
}

/// Disks found on a picture (u, v, radius in px) in the physical frame.
fn in_metres(found: impl Iterator<Item = [f64; 3]>, frame: &PixelFrame) -> Vec<Grain> {
    found
        .map(|[u, v, r]| Grain {
            centre: frame.to_metres(u, v),
            radius: frame.length_to_metres(u, v, r),
            theta: 0.0,
        })
        .collect()
}

/// Detected disks in the physical frame.
fn grains_in_metres(found: &[detect::DetectedGrain], frame: &PixelFrame) -> Vec<Grain> {
    in_metres(found.iter().map(|g| [g.u, g.v, g.radius]), frame)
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

/// Per state: the grains found (or placed, [`lost`]), the machine's walls and the contact
/// network, the threshold widened by `contacts.flagged_margin_px` about the `flagged` grains
/// (by id) and the state's placed ones.
pub(super) fn geometry(
    e: &Experiment,
    rows: &[GrainRow],
    machine: &[MachineRow],
    flagged: &[bool],
) -> Result<Vec<StateGeometry>, PipelineError> {
    let widen = e.contacts.flagged_margin_px * e.pixel_size_m;
    let margin_m: std::sync::Arc<[f64]> = flagged
        .iter()
        .map(|&f| if f { widen } else { 0.0 })
        .collect();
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
            let mut placed = Vec::new();
            for r in rows.iter().filter(|r| r.state == k) {
                grains[r.grain] = Grain {
                    centre: [r.x_m, r.y_m],
                    radius: r.radius_m,
                    theta: r.theta_rad,
                };
                if r.status == PLACED {
                    let sigma_px = r.placed_sigma_px.unwrap_or(0.0);
                    placed.push((r.grain, sigma_px * e.pixel_size_m));
                }
            }
            let margin_m = widened_about(&margin_m, &placed, widen, n_grains);
            let walls = machine[k].walls();
            let contacts = contacts_of_found(&grains, &walls, e, &margin_m)?;
            Ok(StateGeometry {
                grains,
                walls,
                contacts,
                margin_m,
                placed,
            })
        })
        .collect()
}

/// The threshold's widening for each of the `n` grain ids: `flagged`'s, and `widen` about the
/// `placed` grains (by id, with their errors; the same table when none is placed).
fn widened_about(
    flagged: &std::sync::Arc<[f64]>,
    placed: &[(usize, f64)],
    widen: f64,
    n: usize,
) -> std::sync::Arc<[f64]> {
    if placed.is_empty() {
        return std::sync::Arc::clone(flagged);
    }
    let mut margin = vec![0.0; n];
    for (m, f) in margin.iter_mut().zip(flagged.iter()) {
        *m = *f;
    }
    for &(g, _) in placed {
        margin[g] = widen;
    }
    margin.into()
}

/// Whether a grain has a position in its state (lost grains have none).
pub(super) fn is_found(g: &Grain) -> bool {
    g.centre[0].is_finite() && g.centre[1].is_finite() && g.radius.is_finite()
}

/// The contact gap threshold (m) of these grains (the mean radius over those with a position).
pub(super) fn contact_threshold(e: &Experiment, grains: &[Grain]) -> Result<f64, PipelineError> {
    let found: Vec<Grain> = grains.iter().copied().filter(is_found).collect();
    e.contacts
        .gap_threshold
        .metres(Some(e.pixel_size_m), crate::contacts::mean_radius(&found))
        .map_err(|err| stage_error("contacts")(err.to_string()))
}

/// Contacts among the grains with a position (lost grains are left out), in stable ids; the
/// threshold widened by `margin_m` (by id, [`detect_contacts_widened`]).
pub(in crate::pipeline) fn contacts_of_found(
    grains: &[Grain],
    walls: &Walls,
    e: &Experiment,
    margin_m: &[f64],
) -> Result<Vec<Contact>, PipelineError> {
    let ids: Vec<usize> = (0..grains.len())
        .filter(|&g| is_found(&grains[g]))
        .collect();
    let found: Vec<Grain> = ids.iter().map(|&g| grains[g]).collect();
    let threshold = contact_threshold(e, &found)?;
    let margin: Vec<f64> = ids
        .iter()
        .map(|&g| margin_m.get(g).copied().unwrap_or(0.0))
        .collect();
    Ok(detect_contacts_widened(&found, walls, threshold, &margin)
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

#[cfg(test)]
mod tests {
    use super::*;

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
            placed_sigma_px: None,
        }
    }

    fn detected(grain: usize, rim: &str, points: usize, rays: usize) -> DetectionRow {
        DetectionRow {
            grain,
            x_px: 100.0,
            y_px: 100.0,
            radius_px: 25.0,
            rim: rim.into(),
            edge_points: points,
            edge_rms_px: Some(0.1),
            cut_by_wall: false,
            cut_by_border: false,
            snapped: false,
            trusted: rim == "refined",
            averaged_pictures: None,
            rim_spread_px: None,
            centre_sigma_px: Some(0.02),
            rim_rays: rays,
            flagged: false,
        }
    }

    #[test]
    fn run_log_gives_the_turn_of_a_knocked_cameras_steps_in_the_physical_frame() {
        // 9 grains rescued in state 1, all turned by 2 deg clockwise on the screen (positive
        // in u right, v down) about (50, 50) px and moved 30 px right; one grain lost
        let (sin, cos) = 2f64.to_radians().sin_cos();
        let mut rows = Vec::new();
        for g in 0..10 {
            let (u, v) = (20.0 * (g % 3) as f64, 20.0 * (g / 3) as f64);
            let (du, dv) = (u - 50.0, v - 50.0);
            let status = if g == 9 { "lost" } else { "rescued" };
            rows.push(GrainRow {
                x_px: u,
                y_px: v,
                ..row(0, g, 0.0, "ok")
            });
            rows.push(GrainRow {
                x_px: 50.0 + cos * du - sin * dv + 30.0,
                y_px: 50.0 + sin * du + cos * dv,
                ..row(1, g, 0.0, status)
            });
        }
        let lines = rescued_states(&rows);
        assert_eq!(lines.len(), 1, "{lines:?}");
        assert!(
            lines[0].contains("in state 1 (1.png) 9 of 9 grains"),
            "{}",
            lines[0]
        );
        assert!(lines[0].contains("turns by -2.000 deg"), "{}", lines[0]);
        assert!(lines[0].contains("leaves 0.00 px RMS"), "{}", lines[0]);
    }

    #[test]
    fn run_log_names_the_rims_fitted_on_under_a_quarter_of_their_unblocked_rays() {
        let found = [
            detected(0, "refined", 40, 80),
            // 20 of 82 rays: the 2.4 px wrong circle of the 1852-grain JPEG 90 pictures
            detected(1, "refined", 20, 82),
            detected(2, "refined", 25, 100),
            detected(3, "coarse", 0, 0),
            // a row of a ledger written before rim_rays was kept
            detected(4, "refined", 20, 0),
        ];
        let sparse: Vec<usize> = found
            .iter()
            .filter(|r| sparse_rim(r))
            .map(|r| r.grain)
            .collect();
        assert_eq!(sparse, [1]);
        let log = detection_summary(&found);
        assert!(log.ends_with("`edge_points` / `rim_rays`): 1"), "{log}");
        assert!(log.contains("under 25 % of their unblocked rays"), "{log}");
    }

    #[test]
    fn the_grains_whose_disk_may_be_off_are_flagged_by_id_for_a_wider_threshold() {
        let mut cut = detected(2, "refined", 40, 80);
        cut.trusted = false;
        let mut unsure = detected(4, "refined", 40, 80);
        unsure.centre_sigma_px = Some(0.15);
        let mut spread = detected(5, "refined", 40, 80);
        spread.rim_spread_px = Some(0.12);
        let found = [
            detected(0, "refined", 40, 80),
            detected(1, "refined", 20, 82),
            cut,
            detected(3, "coarse", 0, 0),
            unsure,
            spread,
            // ids need not be dense nor in order
            detected(8, "refined", 40, 80),
        ];
        let flags = by_grain(&found, flagged);
        assert_eq!(
            flags,
            [false, true, true, true, true, true, false, false, false]
        );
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
        let mut unsure = good.clone();
        unsure[2].placed_sigma_px = Some(f64::NAN);
        fails(
            &unsure,
            &[0, 1],
            &["line 4", "placed_sigma_px = NaN", "empty"],
        );
        unsure[2].placed_sigma_px = Some(0.1);
        assert_eq!(check_grain_rows(path, &unsure, &[0, 1]), Ok(()));
        fails(&good[..5], &[0, 1], &["grain 2", "none in state 1"]);
        let mut twice = good.clone();
        twice[5].grain = 1;
        fails(&twice, &[0, 1], &["line 7", "second row"]);
        fails(&good, &[0, 1, 2], &["no row of state 2"]);
        fails(&good, &[3], &["no row of state 3"]);
    }
}
