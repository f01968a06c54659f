//! The sequence driver: carries every grain's identity through all pictures.
//!
//! For each picture k >= 1 every grain is tracked from its reference picture (picture k - 1,
//! or the first picture with [`Reference::First`]) in parallel over grains (rayon, one
//! [`Tracker`] with its FFT plans per worker); then the grains the normal search did not find
//! are searched again where a knocked camera put them (the whole picture's turn and shift,
//! then the rigid motion of the grains found), and the rest are rescued, knowing where the
//! well-tracked ones are. A lost grain keeps its last good
//! picture as reference, so it can be found again after a dropped frame: only the pictures
//! some grain still refers to are kept in memory. The progress bar counts finished grains x
//! pictures and is hidden when stderr is not a terminal.
//!
//! [`track_sequence_from`] is the same driver for a resumable, memory-bounded run: it continues
//! after the states a killed run had finished (their references and last positions are
//! replayed from the states themselves, so the continuation is the uninterrupted run's), hands
//! each new state to a callback as soon as it is finished, and never holds more than
//! `max_pictures` decoded pictures: when lost grains refer to more old pictures than that, the
//! oldest references are dropped and those grains stay `lost` (no rescue against a picture
//! that is no longer in memory).

use super::rigid::{PointPair, Rigid};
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
        let mut rows = Vec::new();
        for (state, grains) in self.states.iter().enumerate() {
            let image = images.get(state).cloned().unwrap_or_default();
            rows.extend(state_rows(state, grains, frame, &image));
        }
        rows
    }
}

/// The rows of `grains.csv` of one state.
pub fn state_rows(
    state: usize,
    grains: &[GrainState],
    frame: &PixelFrame,
    image: &str,
) -> Vec<GrainRow> {
    grains
        .iter()
        .enumerate()
        .map(|(grain, g)| {
            let [x_m, y_m] = frame.to_metres(g.u, g.v);
            let [dx_m, dy_m] = frame.displacement_to_metres(g.u, g.v, g.du, g.dv);
            GrainRow {
                state,
                image: image.to_string(),
                grain,
                x_m,
                y_m,
                radius_m: frame.length_to_metres(g.u, g.v, g.radius),
                theta_rad: g.theta,
                dx_m,
                dy_m,
                dtheta_rad: g.dtheta,
                x_px: g.u,
                y_px: g.v,
                radius_px: g.radius,
                zncc: g.best_zncc(),
                status: g.status.name().to_string(),
                placed_sigma_px: None,
            }
        })
        .collect()
}

/// Where a grain's pattern is taken from.
#[derive(Debug, Clone, Copy)]
struct RefState {
    picture: usize,
    u: f64,
    v: f64,
    theta: f64,
}

/// A reference given up to stay within the picture budget: the grain stays lost.
const DROPPED: usize = usize::MAX;

/// Track `grains` (as found in picture 0) through pictures 0..count, loaded by `load`.
pub fn track_sequence<F>(
    count: usize,
    load: F,
    grains: &[GrainPx],
    params: &TrackParams,
) -> Result<Kinematics, TrackError>
where
    F: FnMut(usize) -> Result<Picture, TrackError>,
{
    track_sequence_from(
        count,
        load,
        grains,
        params,
        Vec::new(),
        usize::MAX,
        |_, _| Ok(()),
    )
}

/// [`track_sequence`] continuing after `done`, the states 0..done.len() a previous run
/// finished (empty: from the start), holding at most `max_pictures` (>= 2) decoded pictures,
/// and calling `finished(k, state)` as soon as each new state k is tracked (state 0 too when
/// starting from scratch).
pub fn track_sequence_from<F, G>(
    count: usize,
    mut load: F,
    grains: &[GrainPx],
    params: &TrackParams,
    done: Vec<Vec<GrainState>>,
    max_pictures: usize,
    mut finished: G,
) -> Result<Kinematics, TrackError>
where
    F: FnMut(usize) -> Result<Picture, TrackError>,
    G: FnMut(usize, &[GrainState]) -> Result<(), TrackError>,
{
    params.validate()?;
    if count == 0 {
        return Ok(Kinematics { states: Vec::new() });
    }
    let mut states = done;
    let mut pictures: HashMap<usize, Arc<Picture>> = HashMap::new();
    if states.is_empty() {
        pictures.insert(0, Arc::new(load(0)?));
        let initial = initial_states(grains);
        finished(0, &initial)?;
        states.push(initial);
    }
    let (mut refs, mut last_found) = replayed(grains, &states, params.reference, max_pictures);
    for p in kept_pictures(&refs) {
        if let std::collections::hash_map::Entry::Vacant(slot) = pictures.entry(p) {
            slot.insert(Arc::new(load(p)?));
        }
    }
    let mut size = pictures.values().next().map(|p| (p.width, p.height));
    let bar = progress_bar(
        (grains.len() * count.saturating_sub(states.len())) as u64,
        params.progress,
    );
    for k in states.len()..count {
        let picture = Arc::new(load(k)?);
        same_size(
            k,
            &picture,
            *size.get_or_insert((picture.width, picture.height)),
        )?;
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
        let now: Vec<GrainState> = pairs
            .iter()
            .enumerate()
            .map(|(i, pair)| grain_state(grains[i].radius, refs[i], pair, &previous[i]))
            .collect();
        advance_refs(k, &now, &mut refs, &mut last_found, params.reference);
        drop_old_references(&mut refs, max_pictures);
        finished(k, &now)?;
        states.push(now);
        let keep = kept_pictures(&refs);
        pictures.retain(|p, _| keep.contains(p));
    }
    bar.finish_and_clear();
    Ok(Kinematics { states })
}

/// Each grain's reference and last found state after the finished `states` (state 0 at
/// least), as the run that tracked them left them.
fn replayed(
    grains: &[GrainPx],
    states: &[Vec<GrainState>],
    reference: Reference,
    max_pictures: usize,
) -> (Vec<RefState>, Vec<GrainState>) {
    let mut refs: Vec<RefState> = grains
        .iter()
        .map(|g| RefState {
            picture: 0,
            u: g.u,
            v: g.v,
            theta: 0.0,
        })
        .collect();
    let mut last_found = states[0].clone();
    for (k, state) in states.iter().enumerate().skip(1) {
        advance_refs(k, state, &mut refs, &mut last_found, reference);
        drop_old_references(&mut refs, max_pictures);
    }
    (refs, last_found)
}

/// Picture `index` checked to be `want` (width, height) px, the sequence's size.
fn same_size(index: usize, picture: &Picture, want: (usize, usize)) -> Result<(), TrackError> {
    if (picture.width, picture.height) == want {
        return Ok(());
    }
    Err(TrackError::SequenceSize {
        index,
        got_w: picture.width,
        got_h: picture.height,
        want_w: want.0,
        want_h: want.1,
    })
}

/// State 0: the grains as detected.
fn initial_states(grains: &[GrainPx]) -> Vec<GrainState> {
    grains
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
        .collect()
}

/// After state k: a found grain is its own last found state and, with
/// [`Reference::Previous`], refers to picture k from now on.
fn advance_refs(
    k: usize,
    now: &[GrainState],
    refs: &mut [RefState],
    last_found: &mut [GrainState],
    reference: Reference,
) {
    for (i, state) in now.iter().enumerate() {
        if !state.status.is_found() {
            continue;
        }
        last_found[i] = *state;
        if reference == Reference::Previous {
            refs[i] = RefState {
                picture: k,
                u: state.u,
                v: state.v,
                theta: state.theta,
            };
        }
    }
}

/// The pictures some grain still refers to, oldest first.
fn kept_pictures(refs: &[RefState]) -> Vec<usize> {
    let mut p: Vec<usize> = refs
        .iter()
        .map(|r| r.picture)
        .filter(|&p| p != DROPPED)
        .collect();
    p.sort_unstable();
    p.dedup();
    p
}

/// Give up the oldest references until the kept pictures and the next target fit in
/// `max_pictures` (at least 2: the target and the newest reference).
fn drop_old_references(refs: &mut [RefState], max_pictures: usize) {
    let kept = kept_pictures(refs);
    let excess = (kept.len() + 1).saturating_sub(max_pictures.max(2));
    for &p in &kept[..excess.min(kept.len())] {
        for r in refs.iter_mut().filter(|r| r.picture == p) {
            r.picture = DROPPED;
        }
    }
}

/// What every pass over one state searches with: the decoded pictures (by index), the target,
/// each grain's reference and the settings.
struct StateSearch<'a> {
    pictures: &'a HashMap<usize, Arc<Picture>>,
    target: &'a Picture,
    refs: &'a [RefState],
    params: &'a TrackParams,
    bar: &'a ProgressBar,
}

impl StateSearch<'_> {
    /// Whether grain `i`'s reference picture is still in memory.
    fn has_reference(&self, i: usize) -> bool {
        self.pictures.contains_key(&self.refs[i].picture)
    }

    /// The normal search of grain `i` from its reference picture.
    fn normal(&self, tracker: &mut Tracker, grain: GrainPx, i: usize, p: Prediction) -> PairTrack {
        let reference = &self.pictures[&self.refs[i].picture];
        tracker.track_normal(reference, self.target, grain, p)
    }

    /// Grain `i`'s prediction moved by `motion` from `from` (px, with the rotation `dtheta`
    /// since its reference there), if that puts it more than half the search window from its
    /// prediction `p`.
    fn moved(
        &self,
        i: usize,
        motion: &Rigid,
        from: [f64; 2],
        dtheta: f64,
        p: Prediction,
    ) -> Option<(usize, Prediction)> {
        let r = self.refs[i];
        let [u, v] = motion.apply(from);
        let (du, dv) = (u - r.u, v - r.v);
        let far = (du - p.du).hypot(dv - p.dv) > 0.5 * self.params.search_px as f64;
        // a turn in (u, v) is clockwise in the physical frame: theta turns by -angle
        let dtheta = dtheta - motion.angle;
        far.then_some((i, Prediction { du, dv, dtheta }))
    }

    /// The grains `moved` searched again from their new predictions (kept in `inputs` for the
    /// rescue pass); those found are `rescued` (they were not found where they were first
    /// looked for). Whether any was found.
    fn again(
        &self,
        moved: Vec<(usize, Prediction)>,
        inputs: &mut [(GrainPx, Prediction)],
        pairs: &mut [PairTrack],
    ) -> bool {
        let again: Vec<(usize, Prediction, PairTrack)> = moved
            .into_par_iter()
            .map_init(
                || Tracker::new(self.params.clone()),
                |tracker, (i, p)| (i, p, self.normal(tracker, inputs[i].0, i, p)),
            )
            .collect();
        let mut found = false;
        for (i, prediction, out) in again {
            inputs[i].1 = prediction;
            if out.status == Status::Ok {
                found = true;
                self.bar.inc(1);
                pairs[i] = PairTrack {
                    status: Status::Rescued,
                    zncc: pairs[i].zncc,
                    zncc_rescue: Some(out.zncc),
                    ..out
                };
            }
        }
        found
    }
}

/// Every pass of one state: the normal search for all grains, then the knock search and the
/// motion of the found grains for the others ([`after_a_knock`], [`follow_the_found`]), then
/// the rescue of those still missed.
fn track_state(
    pictures: &HashMap<usize, Arc<Picture>>,
    target: &Picture,
    grains: &[GrainPx],
    refs: &[RefState],
    last: &[GrainState],
    params: &TrackParams,
    bar: &ProgressBar,
) -> Vec<PairTrack> {
    let search = StateSearch {
        pictures,
        target,
        refs,
        params,
        bar,
    };
    let mut inputs: Vec<(GrainPx, Prediction)> = (0..grains.len())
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
                if !search.has_reference(i) {
                    bar.inc(1);
                    return PairTrack::dropped();
                }
                let (grain, prediction) = inputs[i];
                let out = search.normal(tracker, grain, i, prediction);
                if out.status == Status::Ok {
                    bar.inc(1);
                }
                out
            },
        )
        .collect();
    after_a_knock(&search, &mut inputs, &mut pairs);
    follow_the_found(&search, last, &mut inputs, &mut pairs);
    rescue_pass(&search, &inputs, pairs)
}

/// Where the normal search found under half the grains it searched, the target is checked
/// for a camera knocked since the reference picture most of the others refer to: the whole
/// picture's rigid motion (turn and shift, [`Tracker::picture_motion`]) moves the predictions
/// of those grains, and those it moves by more than half the search window are searched
/// again from there ([`StateSearch::again`]).
fn after_a_knock(s: &StateSearch, inputs: &mut [(GrainPx, Prediction)], pairs: &mut [PairTrack]) {
    let searched = (0..pairs.len()).filter(|&i| s.has_reference(i));
    let missed: Vec<usize> = searched
        .clone()
        .filter(|&i| pairs[i].status != Status::Ok)
        .collect();
    if 2 * missed.len() <= searched.count() {
        return;
    }
    let Some(reference) = most_common(missed.iter().map(|&i| s.refs[i].picture)) else {
        return;
    };
    let mut tracker = Tracker::new(s.params.clone());
    let Some(knock) = tracker.picture_motion(&s.pictures[&reference], s.target) else {
        return;
    };
    let moved: Vec<(usize, Prediction)> = missed
        .into_iter()
        .filter(|&i| s.refs[i].picture == reference)
        .filter_map(|i| {
            let (r, p) = (s.refs[i], inputs[i].1);
            s.moved(i, &knock.motion, [r.u + p.du, r.v + p.dv], p.dtheta, p)
        })
        .collect();
    s.again(moved, inputs, pairs);
}

/// At most this many rounds of [`follow_the_found`].
const FOLLOW_ROUNDS: usize = 3;

/// Where grains are still missed after the normal search and the knock search, the grains
/// found show how the picture moved: the rigid motion (turn and shift, [`Rigid::fit`]) that
/// best maps the found grains' last positions onto where they were found puts each missed
/// grain somewhere too. Those it puts more than half the search window from their prediction
/// are searched again there ([`StateSearch::again`]), and the motion is fitted again on what
/// that found, for at most [`FOLLOW_ROUNDS`] rounds. A camera knocked and turned moves the far
/// grains by the turn times their distance from the middle (0.5 deg: 44 px at 5000 px from
/// it), which one shift of the whole picture does not follow; grains that take their own
/// steps (a shear band) are left to the rescue pass, as the motion does not move them far.
fn follow_the_found(
    s: &StateSearch,
    last: &[GrainState],
    inputs: &mut [(GrainPx, Prediction)],
    pairs: &mut [PairTrack],
) {
    for _ in 0..FOLLOW_ROUNDS {
        let found: Vec<PointPair> = (0..pairs.len())
            .filter(|&i| pairs[i].status.is_found())
            .map(|i| {
                let now = [s.refs[i].u + pairs[i].du, s.refs[i].v + pairs[i].dv];
                ([last[i].u, last[i].v], now)
            })
            .collect();
        let Some(motion) = Rigid::fit(&found) else {
            return;
        };
        let moved: Vec<(usize, Prediction)> = (0..pairs.len())
            .filter(|&i| !pairs[i].status.is_found() && s.has_reference(i))
            .filter_map(|i| {
                let l = last[i];
                s.moved(
                    i,
                    &motion,
                    [l.u, l.v],
                    l.theta - s.refs[i].theta,
                    inputs[i].1,
                )
            })
            .collect();
        if moved.is_empty() || !s.again(moved, inputs, pairs) {
            return;
        }
    }
}

/// The value that occurs most often (the smallest of those as frequent); None if none.
fn most_common(values: impl Iterator<Item = usize>) -> Option<usize> {
    let mut counts: HashMap<usize, usize> = HashMap::new();
    for v in values {
        *counts.entry(v).or_default() += 1;
    }
    counts
        .into_iter()
        .max_by_key(|&(v, n)| (n, std::cmp::Reverse(v)))
        .map(|(v, _)| v)
}

/// The rescue pass: every grain the normal search did not find (and that still has a
/// reference) is searched again in a wider window, where no candidate may overlap a grain
/// found around it.
fn rescue_pass(
    s: &StateSearch,
    inputs: &[(GrainPx, Prediction)],
    mut pairs: Vec<PairTrack>,
) -> Vec<PairTrack> {
    let found: Vec<GrainPx> = pairs
        .iter()
        .zip(inputs)
        .filter(|(p, _)| p.status.is_found())
        .map(|(p, (g, _))| GrainPx {
            u: g.u + p.du,
            v: g.v + p.dv,
            radius: g.radius,
        })
        .collect();
    let pending: Vec<usize> = (0..pairs.len())
        .filter(|&i| !pairs[i].status.is_found() && s.refs[i].picture != DROPPED)
        .collect();
    let rescued: Vec<(usize, PairTrack)> = pending
        .into_par_iter()
        .map_init(
            || Tracker::new(s.params.clone()),
            |tracker, i| {
                let (grain, prediction) = inputs[i];
                let reach = grain.radius * 3.0 + s.params.rescue_px as f64;
                let near: Vec<GrainPx> = found
                    .iter()
                    .filter(|n| (n.u - grain.u).hypot(n.v - grain.v) < reach + n.radius)
                    .copied()
                    .collect();
                let out = tracker.rescue(
                    &s.pictures[&s.refs[i].picture],
                    s.target,
                    grain,
                    prediction,
                    &near,
                    pairs[i],
                );
                s.bar.inc(1);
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

impl PairTrack {
    /// A grain whose reference picture was given up: lost, without a search.
    fn dropped() -> PairTrack {
        PairTrack {
            du: f64::NAN,
            dv: f64::NAN,
            dtheta: f64::NAN,
            zncc: f64::NAN,
            zncc_rescue: None,
            sigma_px: f64::NAN,
            status: Status::Lost,
        }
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
    fn the_oldest_references_are_dropped_to_fit_the_picture_budget() {
        let at = |picture| RefState {
            picture,
            u: 0.0,
            v: 0.0,
            theta: 0.0,
        };
        let mut refs = vec![at(5), at(5), at(3), at(1), at(3)];
        drop_old_references(&mut refs, 4);
        assert_eq!(kept_pictures(&refs), vec![1, 3, 5], "within budget: kept");
        drop_old_references(&mut refs, 3);
        assert_eq!(kept_pictures(&refs), vec![3, 5]);
        assert_eq!(refs[3].picture, DROPPED);
        drop_old_references(&mut refs, 1);
        assert_eq!(
            kept_pictures(&refs),
            vec![5],
            "never below target + one reference"
        );
        assert!(refs[2].picture == DROPPED && refs[4].picture == DROPPED);
    }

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
            lens: None,
            roll: None,
            perspective: None,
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
