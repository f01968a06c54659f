//! The sequence driver: carries every grain's identity through all pictures.
//!
//! For each picture k >= 1 every grain is tracked from its reference picture (picture k - 1,
//! or the first picture with [`Reference::First`]) in parallel over grains (rayon, one
//! [`Tracker`] with its FFT plans per worker); then the grains the normal search did not find
//! are rescued, knowing where the well-tracked ones are. A lost grain keeps its last good
//! picture as reference, so it can be found again after a dropped frame: only the pictures
//! some grain still refers to are kept in memory. The progress bar counts finished grains x
//! pictures and is hidden when stderr is not a terminal.

use super::search::Prediction;
use super::{GrainPx, PairTrack, Picture, Reference, Status, TrackError, TrackParams, Tracker};
use crate::frame::PixelFrame;
use crate::io::tables::GrainRow;
use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};
use rayon::prelude::*;
use std::collections::HashMap;
use std::sync::Arc;

/// One grain in one state, in pixels; NaN where a lost grain has no measurement.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GrainState {
    pub u: f64,
    pub v: f64,
    pub radius: f64,
    /// Rotation since the first state (rad, CCW physical).
    pub theta: f64,
    /// Increments from the previous state (px, px, rad); NaN if either state is lost.
    pub du: f64,
    pub dv: f64,
    pub dtheta: f64,
    /// ZNCC of the normal search (None in the first state).
    pub zncc: Option<f64>,
    /// ZNCC after a rescue, if one ran.
    pub zncc_rescue: Option<f64>,
    /// Estimated standard error of the position (px, per component) from this state's
    /// correlation; 0 in the first state, NaN when lost.
    pub sigma_px: f64,
    pub status: Status,
}

impl GrainState {
    /// The best ZNCC reached in this state.
    pub fn best_zncc(&self) -> Option<f64> {
        match (self.zncc, self.zncc_rescue) {
            (Some(a), Some(b)) => Some(a.max(b)),
            (a, b) => a.or(b),
        }
    }
}

/// Every grain in every state: `states[k][grain]`.
#[derive(Debug, Clone, PartialEq)]
pub struct Kinematics {
    pub states: Vec<Vec<GrainState>>,
}

impl Kinematics {
    /// The rows of `grains.csv` (DESIGN.md section 5): physical frame, y up, CCW positive.
    pub fn grain_rows(&self, frame: &PixelFrame, images: &[String]) -> Vec<GrainRow> {
        let s = frame.pixel_size_m;
        let mut rows = Vec::new();
        for (state, grains) in self.states.iter().enumerate() {
            for (grain, g) in grains.iter().enumerate() {
                let [x_m, y_m] = frame.to_metres(g.u, g.v);
                rows.push(GrainRow {
                    state,
                    image: images.get(state).cloned().unwrap_or_default(),
                    grain,
                    x_m,
                    y_m,
                    radius_m: g.radius * s,
                    theta_rad: g.theta,
                    dx_m: g.du * s,
                    dy_m: -g.dv * s,
                    dtheta_rad: g.dtheta,
                    x_px: g.u,
                    y_px: g.v,
                    radius_px: g.radius,
                    zncc: g.best_zncc(),
                    status: g.status.name().to_string(),
                });
            }
        }
        rows
    }
}

/// Where a grain's pattern is taken from.
#[derive(Debug, Clone, Copy)]
struct RefState {
    picture: usize,
    u: f64,
    v: f64,
    theta: f64,
}

/// Track `grains` (as found in picture 0) through pictures 0..count, loaded by `load`.
pub fn track_sequence<F>(
    count: usize,
    mut load: F,
    grains: &[GrainPx],
    params: &TrackParams,
) -> Result<Kinematics, TrackError>
where
    F: FnMut(usize) -> Result<Picture, TrackError>,
{
    params.validate()?;
    let mut pictures: HashMap<usize, Arc<Picture>> = HashMap::new();
    if count == 0 {
        return Ok(Kinematics { states: Vec::new() });
    }
    let first = Arc::new(load(0)?);
    pictures.insert(0, first.clone());
    let mut refs: Vec<RefState> = grains
        .iter()
        .map(|g| RefState {
            picture: 0,
            u: g.u,
            v: g.v,
            theta: 0.0,
        })
        .collect();
    let initial: Vec<GrainState> = grains
        .iter()
        .map(|g| GrainState {
            u: g.u,
            v: g.v,
            radius: g.radius,
            theta: 0.0,
            du: 0.0,
            dv: 0.0,
            dtheta: 0.0,
            zncc: None,
            zncc_rescue: None,
            sigma_px: 0.0,
            status: Status::Ok,
        })
        .collect();
    let mut last_found = initial.clone();
    let mut states = vec![initial];
    let bar = progress_bar(
        (grains.len() * count.saturating_sub(1)) as u64,
        params.progress,
    );
    for k in 1..count {
        let picture = Arc::new(load(k)?);
        if (picture.width, picture.height) != (first.width, first.height) {
            return Err(TrackError::SequenceSize {
                index: k,
                got_w: picture.width,
                got_h: picture.height,
                want_w: first.width,
                want_h: first.height,
            });
        }
        pictures.insert(k, picture.clone());
        let pairs = track_state(
            &pictures,
            &picture,
            grains,
            &refs,
            &last_found,
            params,
            &bar,
        );
        let previous = states.last().expect("state 0 exists");
        let mut now = Vec::with_capacity(grains.len());
        for (i, pair) in pairs.iter().enumerate() {
            let r = refs[i];
            let state = grain_state(grains[i].radius, r, pair, &previous[i]);
            if pair.status.is_found() {
                last_found[i] = state;
                if params.reference == Reference::Previous {
                    refs[i] = RefState {
                        picture: k,
                        u: state.u,
                        v: state.v,
                        theta: state.theta,
                    };
                }
            }
            now.push(state);
        }
        states.push(now);
        pictures.retain(|&p, _| p == k || refs.iter().any(|r| r.picture == p));
    }
    bar.finish_and_clear();
    Ok(Kinematics { states })
}

/// Both passes of one state: normal search for all grains, then the rescue of the others.
fn track_state(
    pictures: &HashMap<usize, Arc<Picture>>,
    target: &Picture,
    grains: &[GrainPx],
    refs: &[RefState],
    last: &[GrainState],
    params: &TrackParams,
    bar: &ProgressBar,
) -> Vec<PairTrack> {
    let inputs: Vec<(GrainPx, Prediction)> = (0..grains.len())
        .map(|i| {
            let r = refs[i];
            let grain = GrainPx {
                u: r.u,
                v: r.v,
                radius: grains[i].radius,
            };
            let prediction = Prediction {
                du: last[i].u - r.u,
                dv: last[i].v - r.v,
                dtheta: last[i].theta - r.theta,
            };
            (grain, prediction)
        })
        .collect();
    let mut pairs: Vec<PairTrack> = (0..grains.len())
        .into_par_iter()
        .map_init(
            || Tracker::new(params.clone()),
            |tracker, i| {
                let (grain, prediction) = inputs[i];
                let out =
                    tracker.track_normal(&pictures[&refs[i].picture], target, grain, prediction);
                if out.status == Status::Ok {
                    bar.inc(1);
                }
                out
            },
        )
        .collect();
    let found: Vec<GrainPx> = pairs
        .iter()
        .zip(&inputs)
        .filter(|(p, _)| p.status == Status::Ok)
        .map(|(p, (g, _))| GrainPx {
            u: g.u + p.du,
            v: g.v + p.dv,
            radius: g.radius,
        })
        .collect();
    let pending: Vec<usize> = (0..pairs.len())
        .filter(|&i| pairs[i].status != Status::Ok)
        .collect();
    let rescued: Vec<(usize, PairTrack)> = pending
        .into_par_iter()
        .map_init(
            || Tracker::new(params.clone()),
            |tracker, i| {
                let (grain, prediction) = inputs[i];
                let reach = grain.radius * 3.0 + params.rescue_px as f64;
                let near: Vec<GrainPx> = found
                    .iter()
                    .filter(|n| (n.u - grain.u).hypot(n.v - grain.v) < reach + n.radius)
                    .copied()
                    .collect();
                let out = tracker.rescue(
                    &pictures[&refs[i].picture],
                    target,
                    grain,
                    prediction,
                    &near,
                    pairs[i],
                );
                bar.inc(1);
                (i, out)
            },
        )
        .collect();
    for (i, out) in rescued {
        pairs[i] = out;
    }
    pairs
}

/// The state of a grain from its pair result, its reference and its previous state.
fn grain_state(radius: f64, r: RefState, pair: &PairTrack, previous: &GrainState) -> GrainState {
    let found = pair.status.is_found();
    let (u, v, theta) = if found {
        (r.u + pair.du, r.v + pair.dv, r.theta + pair.dtheta)
    } else {
        (f64::NAN, f64::NAN, f64::NAN)
    };
    GrainState {
        u,
        v,
        radius,
        theta,
        du: u - previous.u,
        dv: v - previous.v,
        dtheta: theta - previous.theta,
        zncc: Some(pair.zncc),
        zncc_rescue: pair.zncc_rescue,
        sigma_px: pair.sigma_px,
        status: pair.status,
    }
}

fn progress_bar(len: u64, show: bool) -> ProgressBar {
    if !show {
        return ProgressBar::hidden();
    }
    let bar = ProgressBar::with_draw_target(Some(len), ProgressDrawTarget::stderr());
    if let Ok(style) =
        ProgressStyle::with_template("tracking {bar:40} {pos}/{len} grains x pictures, {eta} left")
    {
        bar.set_style(style);
    }
    bar
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn grain_rows_use_the_physical_frame() {
        let g = GrainState {
            u: 100.0,
            v: 30.0,
            radius: 40.0,
            theta: 0.2,
            du: 1.5,
            dv: 2.0,
            dtheta: 0.05,
            zncc: Some(0.97),
            zncc_rescue: Some(0.99),
            sigma_px: 0.001,
            status: Status::Rescued,
        };
        let kin = Kinematics {
            states: vec![vec![g]],
        };
        let frame = PixelFrame {
            pixel_size_m: 1e-4,
            height_px: 500.0,
        };
        let rows = kin.grain_rows(&frame, &["IMG_1.tif".to_string()]);
        let r = &rows[0];
        assert!((r.x_m - 0.01).abs() < 1e-12 && (r.y_m - 0.047).abs() < 1e-12);
        // v down on screen is y up in the physical frame: dv = +2 px is dy = -0.2 mm.
        assert!((r.dx_m - 1.5e-4).abs() < 1e-15 && (r.dy_m + 2e-4).abs() < 1e-15);
        assert_eq!((r.theta_rad, r.dtheta_rad), (0.2, 0.05));
        assert_eq!(
            (r.zncc, r.status.as_str(), r.image.as_str()),
            (Some(0.99), "rescued", "IMG_1.tif")
        );
        assert!((r.radius_m - 4e-3).abs() < 1e-15);
    }
}
