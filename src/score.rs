//! Scoring inferred forces against ground truth (paper section 3): per state and method, the
//! inferred contacts are matched to the true ones, and the agreement is measured by Pearson's
//! r for f_n and f_t (paper eq. 2), the normalised normal-force error |f_n - f_n,true| /
//! <f_n,true> (mean and variance, paper Fig. 4b), found / missed / spurious contacts, the share
//! of the inferred normal force that spurious contacts carry (a spurious contact is harmless
//! when the method leaves it unloaded), the relative error of the Weber stress, and the errors
//! of the fabric and force anisotropies (`mechanics::fabric`), of the strong and weak force
//! networks (`mechanics::force_networks`) and of the per-grain stress
//! (`mechanics::grain_stress`).
//!
//! Grain ids of a result (from tracking) need not be the truth's: each result grain is mapped
//! to the truth grain nearest its centre, within half the truth grain's radius, per state.
//! Contacts are then keyed by their unordered pair of truth grains (or grain and wall); the
//! force components f_n, f_t do not change when i and j swap (n and t both flip, and so does
//! the force "of i on j"), so no sign needs fixing.
//!
//! The stress error is ||S - S_true||_F / ||S_true||_F with S = sum_c f (x) l over each side's
//! own contacts and geometry: the volume divides both, so it cancels.

use crate::contacts::NeighbourGrid;
use crate::frame::{Body, Contact, ContactForce, Vec2};
use crate::io::IoError;
use crate::io::tables::{ContactRow, GrainRow, TruthContactRow, read_csv, write_csv};
use crate::mechanics::fabric::{Oriented, anisotropies, load_bearing};
use crate::mechanics::force_networks::force_networks;
use crate::mechanics::grain_stress::{GrainStress, LoveSum};
use serde::Serialize;
use std::collections::{BTreeMap, HashMap};
use std::fmt;
use std::path::Path;

/// Errors of scoring; each names the file and what to do.
#[derive(Debug, thiserror::Error)]
pub enum ScoreError {
    #[error(transparent)]
    Io(#[from] IoError),
    #[error("{file}: contact row {row} has j = '{j}': {message}")]
    BadBody {
        file: String,
        row: usize,
        j: String,
        message: String,
    },
    #[error(
        "{file}: contact row {row} names grain {grain}, absent from grains.csv at state {state}; \
         regenerate the files together"
    )]
    UnknownGrain {
        file: String,
        row: usize,
        state: usize,
        grain: usize,
    },
    #[error(
        "no state of the result has both CEM or CDM forces and truth contacts; check that \
         RESULT_DIR and TRUTH_DIR belong to the same experiment"
    )]
    NothingToScore,
    #[error(
        "{dir}: not a {what} folder ({reason}); `grainforce score RESULT_DIR --truth TRUTH_DIR` \
         takes a `run` results folder and a `synth` experiment's truth/ folder"
    )]
    NotAFolder {
        dir: String,
        what: &'static str,
        reason: String,
    },
    #[error(
        "{file}: state {state} is picture {image}, which {truth} does not list; score against \
         the truth of the same experiment"
    )]
    NoTruthPicture {
        file: String,
        state: usize,
        image: String,
        truth: String,
    },
    #[error(
        "state {state} (picture {image}): only {matched} of the {found} grains found lie on a \
         truth grain; check that {truth} is the truth of this experiment, in the same frame"
    )]
    Unmatched {
        state: usize,
        image: String,
        matched: usize,
        found: usize,
        truth: String,
    },
}

/// A result state is scored only if at least this fraction of its grains with a place lie on
/// a truth grain: fewer means the truth is another experiment's (or another frame's).
pub const MIN_MATCHED: f64 = 0.5;

/// Pearson's correlation coefficient (paper eq. 2); None for fewer than 2 samples or a
/// constant series.
pub fn pearson(x: &[f64], y: &[f64]) -> Option<f64> {
    let n = x.len().min(y.len());
    if n < 2 {
        return None;
    }
    let mx = x[..n].iter().sum::<f64>() / n as f64;
    let my = y[..n].iter().sum::<f64>() / n as f64;
    let (mut sxy, mut sxx, mut syy) = (0.0, 0.0, 0.0);
    for (a, b) in x[..n].iter().zip(&y[..n]) {
        sxy += (a - mx) * (b - my);
        sxx += (a - mx) * (a - mx);
        syy += (b - my) * (b - my);
    }
    if sxx == 0.0 || syy == 0.0 {
        None
    } else {
        Some(sxy / (sxx.sqrt() * syy.sqrt()))
    }
}

/// One contact with its force, on either side of the comparison.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ScoredContact {
    pub i: usize,
    pub j: Body,
    pub point: Vec2,
    pub normal: Vec2,
    pub fn_: f64,
    pub ft: f64,
}

impl ScoredContact {
    /// The force vector fn n + ft t (of i on j).
    pub fn force(&self) -> Vec2 {
        let t = [-self.normal[1], self.normal[0]];
        [
            self.fn_ * self.normal[0] + self.ft * t[0],
            self.fn_ * self.normal[1] + self.ft * t[1],
        ]
    }

    /// A detected contact with the force a method inferred on it.
    pub fn new(c: &Contact, f: &ContactForce) -> ScoredContact {
        ScoredContact {
            i: c.i,
            j: c.j,
            point: c.point,
            normal: c.normal,
            fn_: f.fn_,
            ft: f.ft,
        }
    }
}

/// The agreement of one method with the truth at one state (a row of score.csv).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct StateScore {
    pub state: usize,
    pub method: String,
    pub truth_contacts: usize,
    pub result_contacts: usize,
    pub found: usize,
    pub missed: usize,
    pub spurious: usize,
    /// Sum of f_n over the spurious contacts over the sum over all result contacts.
    pub spurious_fn_share: Option<f64>,
    pub r_fn: Option<f64>,
    pub r_ft: Option<f64>,
    /// Mean of |f_n - f_n,true| / <f_n,true> over the found contacts.
    pub fn_error_mean: Option<f64>,
    /// Variance of the same.
    pub fn_error_var: Option<f64>,
    /// ||S - S_true||_F / ||S_true||_F of the Weber stress sums.
    pub stress_error: Option<f64>,
    /// |A - A_true| of the fabric, normal-force and tangential-force anisotropies
    /// (`mechanics::fabric`): the result's load-bearing grain-grain contacts (as `fabric.csv`
    /// counts them) against every true grain-grain contact, as doubled-angle vectors
    /// ([`crate::mechanics::fabric::Harmonic::distance`]).
    pub a_c_error: Option<f64>,
    pub a_n_error: Option<f64>,
    pub a_t_error: Option<f64>,
    /// The same sets' strong and weak force networks (`mechanics::force_networks`): the
    /// absolute errors of the strong network's share of the contacts and of p and of the weak
    /// network's q / p, and the distances of the strong and weak networks' a_c.
    pub strong_contacts_error: Option<f64>,
    pub strong_p_error: Option<f64>,
    pub weak_q_error: Option<f64>,
    pub a_c_strong_error: Option<f64>,
    pub a_c_weak_error: Option<f64>,
    /// Per-grain stress (`mechanics::grain_stress`, each side's own contacts and geometry):
    /// Pearson r of the grains' mean stress p against the truth's over the result grains that
    /// lie on a truth grain, the mean of |p - p_true| / <p_true> over them, and Pearson r of
    /// their deviator q.
    pub grain_p_r: Option<f64>,
    pub grain_p_error: Option<f64>,
    pub grain_q_r: Option<f64>,
}

/// Unordered identity of a contact in truth-grain ids.
pub fn pair_key(i: usize, j: Body) -> (usize, Body) {
    match j {
        Body::Grain(j) if j < i => (j, Body::Grain(i)),
        _ => (i, j),
    }
}

/// Map each result grain id to the truth grain nearest its centre, if within half that
/// grain's radius.
pub fn match_grains(
    result: &BTreeMap<usize, (Vec2, f64)>,
    truth: &BTreeMap<usize, (Vec2, f64)>,
) -> HashMap<usize, usize> {
    let ids: Vec<usize> = truth.keys().copied().collect();
    let centres: Vec<Vec2> = truth.values().map(|v| v.0).collect();
    let r_max = truth.values().map(|v| v.1).fold(0.0, f64::max);
    let grid = NeighbourGrid::new(&centres, r_max.max(f64::MIN_POSITIVE));
    let mut out = HashMap::new();
    for (&id, &(c, _)) in result {
        let mut best: Option<(f64, usize)> = None;
        grid.for_each_near(c, |k| {
            let d = (centres[k][0] - c[0]).hypot(centres[k][1] - c[1]);
            if d <= 0.5 * truth[&ids[k]].1 && best.is_none_or(|b| d < b.0) {
                best = Some((d, k));
            }
        });
        if let Some((_, k)) = best {
            out.insert(id, ids[k]);
        }
    }
    out
}

/// Weber sum S = sum f (x) l of a side's contacts (no volume), l to the other centre or to the
/// contact point for a wall.
fn stress_sum(contacts: &[ScoredContact], centres: &BTreeMap<usize, (Vec2, f64)>) -> [f64; 4] {
    let mut s = [0.0; 4];
    for c in contacts {
        let xi = centres[&c.i].0;
        let xj = match c.j {
            Body::Grain(j) => centres[&j].0,
            Body::Wall(_) => c.point,
        };
        let l = [xj[0] - xi[0], xj[1] - xi[1]];
        let f = c.force();
        s[0] += f[0] * l[0];
        s[1] += f[0] * l[1];
        s[2] += f[1] * l[0];
        s[3] += f[1] * l[1];
    }
    s
}

/// A side's grain-grain contacts.
fn grain_grain(side: &Side) -> Vec<Oriented> {
    side.contacts
        .iter()
        .filter_map(|c| {
            let Body::Grain(j) = c.j else { return None };
            let (xi, xj) = (side.grains[&c.i].0, side.grains[&j].0);
            Some(Oriented {
                normal: c.normal,
                fn_: c.fn_,
                ft: c.ft,
                branch: (xj[0] - xi[0]).hypot(xj[1] - xi[1]),
            })
        })
        .collect()
}

/// The result's load-bearing grain-grain contacts (as `fabric.csv` counts them) and every
/// loaded true grain-grain contact, for the fabric errors.
fn fabric_sets(result: &Side, truth: &Side) -> (Vec<Oriented>, Vec<Oriented>) {
    let truth: Vec<Oriented> = grain_grain(truth)
        .into_iter()
        .filter(|c| c.fn_ > 0.0)
        .collect();
    (load_bearing(&grain_grain(result)), truth)
}

/// |A - A_true| of each anisotropy (fabric, normal, tangential), as doubled-angle vectors.
fn anisotropy_errors(result: &[Oriented], truth: &[Oriented]) -> [Option<f64>; 3] {
    let (Some(a), Some(b)) = (anisotropies(result), anisotropies(truth)) else {
        return [None; 3];
    };
    [
        Some(a.fabric.distance(b.fabric)),
        Some(a.normal.distance(b.normal)),
        Some(a.tangential.distance(b.tangential)),
    ]
}

/// The differences of the strong and weak force networks from the truth's
/// ([`crate::mechanics::force_networks::ForceNetworks::differences`]).
fn network_errors(result: &[Oriented], truth: &[Oriented]) -> [Option<f64>; 5] {
    match (force_networks(result), force_networks(truth)) {
        (Some(a), Some(b)) => a.differences(&b),
        _ => [None; 5],
    }
}

/// Each grain's stress from a side's own contacts, per unit rod length (the length cancels
/// in the scores; divide by it for Pa); a grain no contact touches has none. Every contact's
/// grains must be in the side's grains.
pub fn grain_stresses(side: &Side) -> BTreeMap<usize, GrainStress> {
    let mut sums: BTreeMap<usize, LoveSum> = BTreeMap::new();
    for c in side.contacts {
        let f = c.force();
        let mut add = |g: usize, sign: f64| {
            let x = side.grains[&g].0;
            let arm = [c.point[0] - x[0], c.point[1] - x[1]];
            sums.entry(g)
                .or_default()
                .add([sign * f[0], sign * f[1]], arm);
        };
        add(c.i, 1.0);
        if let Body::Grain(j) = c.j {
            add(j, -1.0);
        }
    }
    sums.into_iter()
        .map(|(g, s)| {
            (
                g,
                s.stress(std::f64::consts::PI * side.grains[&g].1.powi(2)),
            )
        })
        .collect()
}

/// Pearson r of the grains' p, their mean normalised p error and Pearson r of their q, over
/// the result grains mapped to a truth grain (an untouched grain counts 0 on its side).
fn grain_stress_scores(
    result: &Side,
    truth: &Side,
    map: &HashMap<usize, usize>,
) -> [Option<f64>; 3] {
    let (ours, theirs) = (grain_stresses(result), grain_stresses(truth));
    let of = |m: &BTreeMap<usize, GrainStress>, g: usize| m.get(&g).copied().unwrap_or_default();
    let pairs: Vec<(GrainStress, GrainStress)> = result
        .grains
        .keys()
        .filter_map(|g| map.get(g).map(|t| (of(&ours, *g), of(&theirs, *t))))
        .collect();
    let p: Vec<f64> = pairs.iter().map(|(a, _)| a.p()).collect();
    let p_true: Vec<f64> = pairs.iter().map(|(_, b)| b.p()).collect();
    let q: Vec<f64> = pairs.iter().map(|(a, _)| a.q()).collect();
    let q_true: Vec<f64> = pairs.iter().map(|(_, b)| b.q()).collect();
    let mean_true = mean_var(&p_true).0.filter(|m| *m > 0.0);
    let error = mean_true.and_then(|m| {
        let e: Vec<f64> = p
            .iter()
            .zip(&p_true)
            .map(|(a, b)| (a - b).abs() / m)
            .collect();
        mean_var(&e).0
    });
    [pearson(&p, &p_true), error, pearson(&q, &q_true)]
}

fn mean_var(x: &[f64]) -> (Option<f64>, Option<f64>) {
    if x.is_empty() {
        return (None, None);
    }
    let m = x.iter().sum::<f64>() / x.len() as f64;
    let v = x.iter().map(|a| (a - m) * (a - m)).sum::<f64>() / x.len() as f64;
    (Some(m), Some(v))
}

/// One side of a state: its contacts with forces and its grains (id -> centre, radius).
pub struct Side<'a> {
    pub contacts: &'a [ScoredContact],
    pub grains: &'a BTreeMap<usize, (Vec2, f64)>,
}

/// The forces of the result's contacts that match a truth contact (by the grains matched in
/// `map`), each truth contact matched once: (fn, fn_true) and (ft, ft_true) in the same order.
struct Matched {
    fn_: [Vec<f64>; 2],
    ft: [Vec<f64>; 2],
}

fn matched_forces(result: &Side, truth: &Side, map: &HashMap<usize, usize>) -> Matched {
    let truth_index: HashMap<(usize, Body), usize> = truth
        .contacts
        .iter()
        .enumerate()
        .map(|(k, c)| (pair_key(c.i, c.j), k))
        .collect();
    let mut matched = vec![false; truth.contacts.len()];
    let mut out = Matched {
        fn_: [vec![], vec![]],
        ft: [vec![], vec![]],
    };
    for c in result.contacts {
        let i = map.get(&c.i).copied();
        let j = match c.j {
            Body::Grain(j) => map.get(&j).map(|&j| Body::Grain(j)),
            wall => Some(wall),
        };
        let Some(k) = i.zip(j).and_then(|(i, j)| truth_index.get(&pair_key(i, j))) else {
            continue;
        };
        if std::mem::replace(&mut matched[*k], true) {
            continue;
        }
        let t = &truth.contacts[*k];
        out.fn_[0].push(c.fn_);
        out.fn_[1].push(t.fn_);
        out.ft[0].push(c.ft);
        out.ft[1].push(t.ft);
    }
    out
}

/// The relative error of the result's Weber stress (the norm of the difference of the two
/// stress sums over the truth's norm); None where the truth carries none.
fn stress_error(result: &Side, truth: &Side) -> Option<f64> {
    let s = stress_sum(result.contacts, result.grains);
    let s_true = stress_sum(truth.contacts, truth.grains);
    let norm = |v: [f64; 4]| v.iter().map(|a| a * a).sum::<f64>().sqrt();
    let diff = norm(std::array::from_fn(|k| s[k] - s_true[k]));
    (norm(s_true) > 0.0).then(|| diff / norm(s_true))
}

/// Score one method's forces at one state against the truth.
pub fn score_state(state: usize, method: &str, result: &Side, truth: &Side) -> StateScore {
    let map = match_grains(result.grains, truth.grains);
    let Matched {
        fn_: [x_n, y_n],
        ft: [x_t, y_t],
    } = matched_forces(result, truth, &map);
    let found = x_n.len();
    let fn_all: f64 = result.contacts.iter().map(|c| c.fn_).sum();
    let fn_found: f64 = x_n.iter().sum();
    let mean_true =
        truth.contacts.iter().map(|c| c.fn_).sum::<f64>() / truth.contacts.len().max(1) as f64;
    let errors: Vec<f64> = if mean_true > 0.0 {
        x_n.iter()
            .zip(&y_n)
            .map(|(a, b)| (a - b).abs() / mean_true)
            .collect()
    } else {
        Vec::new()
    };
    let (fn_error_mean, fn_error_var) = mean_var(&errors);
    let (ours, theirs) = fabric_sets(result, truth);
    let [a_c_error, a_n_error, a_t_error] = anisotropy_errors(&ours, &theirs);
    let [
        strong_contacts_error,
        strong_p_error,
        weak_q_error,
        a_c_strong_error,
        a_c_weak_error,
    ] = network_errors(&ours, &theirs);
    let [grain_p_r, grain_p_error, grain_q_r] = grain_stress_scores(result, truth, &map);
    StateScore {
        state,
        method: method.to_string(),
        truth_contacts: truth.contacts.len(),
        result_contacts: result.contacts.len(),
        found,
        missed: truth.contacts.len() - found,
        spurious: result.contacts.len() - found,
        spurious_fn_share: (fn_all > 0.0).then(|| (fn_all - fn_found) / fn_all),
        r_fn: pearson(&x_n, &y_n),
        r_ft: pearson(&x_t, &y_t),
        fn_error_mean,
        fn_error_var,
        stress_error: stress_error(result, truth),
        a_c_error,
        a_n_error,
        a_t_error,
        strong_contacts_error,
        strong_p_error,
        weak_q_error,
        a_c_strong_error,
        a_c_weak_error,
        grain_p_r,
        grain_p_error,
        grain_q_r,
    }
}

/// Per method, the averages over the scored states (what `grainforce score` prints).
#[derive(Debug, Clone, PartialEq)]
pub struct MethodSummary {
    pub method: String,
    pub states: usize,
    pub r_fn: Option<f64>,
    pub r_ft: Option<f64>,
    pub fn_error_mean: Option<f64>,
    pub stress_error: Option<f64>,
    pub found: usize,
    pub missed: usize,
    pub spurious: usize,
    /// Mean over states of [`StateScore::spurious_fn_share`].
    pub spurious_fn_share: Option<f64>,
    /// Mean over states of [`StateScore::a_n_error`].
    pub a_n_error: Option<f64>,
    /// Mean over states of [`StateScore::strong_p_error`].
    pub strong_p_error: Option<f64>,
    /// Means over states of [`StateScore::grain_p_r`] and [`StateScore::grain_p_error`].
    pub grain_p_r: Option<f64>,
    pub grain_p_error: Option<f64>,
}

/// The result of [`score`]: one summary per method that ran, and the per-state rows.
#[derive(Debug, Clone, PartialEq)]
pub struct ScoreSummary {
    pub methods: Vec<MethodSummary>,
    pub rows: Vec<StateScore>,
}

fn mean_of(rows: &[&StateScore], f: impl Fn(&StateScore) -> Option<f64>) -> Option<f64> {
    let v: Vec<f64> = rows.iter().filter_map(|r| f(r)).collect();
    mean_var(&v).0
}

impl ScoreSummary {
    fn from_rows(rows: Vec<StateScore>) -> ScoreSummary {
        let mut methods = Vec::new();
        for m in ["cem", "cdm"] {
            let of: Vec<&StateScore> = rows.iter().filter(|r| r.method == m).collect();
            if of.is_empty() {
                continue;
            }
            methods.push(MethodSummary {
                method: m.to_string(),
                states: of.len(),
                r_fn: mean_of(&of, |r| r.r_fn),
                r_ft: mean_of(&of, |r| r.r_ft),
                fn_error_mean: mean_of(&of, |r| r.fn_error_mean),
                stress_error: mean_of(&of, |r| r.stress_error),
                found: of.iter().map(|r| r.found).sum(),
                missed: of.iter().map(|r| r.missed).sum(),
                spurious: of.iter().map(|r| r.spurious).sum(),
                spurious_fn_share: mean_of(&of, |r| r.spurious_fn_share),
                a_n_error: mean_of(&of, |r| r.a_n_error),
                strong_p_error: mean_of(&of, |r| r.strong_p_error),
                grain_p_r: mean_of(&of, |r| r.grain_p_r),
                grain_p_error: mean_of(&of, |r| r.grain_p_error),
            });
        }
        ScoreSummary { methods, rows }
    }
}

impl fmt::Display for ScoreSummary {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let show = |x: Option<f64>| x.map_or("-".to_string(), |v| format!("{v:.4}"));
        writeln!(
            f,
            "method  states  r_fn    r_ft    fn_err  stress_err  found  missed  spurious  spurious_fn  a_n_err  strong_p_err  grain_p_r"
        )?;
        for m in &self.methods {
            writeln!(
                f,
                "{:<7} {:>6}  {:<7} {:<7} {:<7} {:<11} {:>5}  {:>6}  {:>8}  {:<11}  {:<7}  {:<12}  {}",
                m.method,
                m.states,
                show(m.r_fn),
                show(m.r_ft),
                show(m.fn_error_mean),
                show(m.stress_error),
                m.found,
                m.missed,
                m.spurious,
                show(m.spurious_fn_share),
                show(m.a_n_error),
                show(m.strong_p_error),
                show(m.grain_p_r)
            )?;
        }
        Ok(())
    }
}

type Grains = BTreeMap<usize, BTreeMap<usize, (Vec2, f64)>>;

/// Per state, its grains and its picture's name.
fn read_grains(path: &Path) -> Result<(Grains, BTreeMap<usize, String>), ScoreError> {
    let mut out: Grains = BTreeMap::new();
    let mut images = BTreeMap::new();
    for g in read_csv::<GrainRow>(path)? {
        out.entry(g.state)
            .or_default()
            .insert(g.grain, ([g.x_m, g.y_m], g.radius_m));
        images.entry(g.state).or_insert(g.image);
    }
    Ok((out, images))
}

fn parse_body(file: &Path, row: usize, j: &str) -> Result<Body, ScoreError> {
    j.parse::<Body>().map_err(|message| ScoreError::BadBody {
        file: file.display().to_string(),
        row,
        j: j.to_string(),
        message,
    })
}

/// Per state, the contacts of the file, checked against the grains of that state.
type ByState = BTreeMap<usize, Vec<ScoredContact>>;

fn check_grains(
    file: &Path,
    row: usize,
    state: usize,
    c: &ScoredContact,
    grains: &Grains,
) -> Result<(), ScoreError> {
    let ids = [
        Some(c.i),
        match c.j {
            Body::Grain(j) => Some(j),
            Body::Wall(_) => None,
        },
    ];
    for g in ids.into_iter().flatten() {
        if !grains.get(&state).is_some_and(|m| m.contains_key(&g)) {
            return Err(ScoreError::UnknownGrain {
                file: file.display().to_string(),
                row: row + 2,
                state,
                grain: g,
            });
        }
    }
    Ok(())
}

fn read_truth(path: &Path, grains: &Grains) -> Result<ByState, ScoreError> {
    let mut out = ByState::new();
    for (k, r) in read_csv::<TruthContactRow>(path)?.into_iter().enumerate() {
        let c = ScoredContact {
            i: r.i,
            j: parse_body(path, k + 2, &r.j)?,
            point: [r.x_m, r.y_m],
            normal: [r.nx, r.ny],
            fn_: r.fn_n,
            ft: r.ft_n,
        };
        check_grains(path, k, r.state, &c, grains)?;
        out.entry(r.state).or_default().push(c);
    }
    Ok(out)
}

/// Per method ("cem", "cdm"), per state, the result contacts that carry that method's forces.
fn read_result(
    path: &Path,
    grains: &Grains,
) -> Result<BTreeMap<&'static str, ByState>, ScoreError> {
    let mut out: BTreeMap<&'static str, ByState> = BTreeMap::new();
    for (k, r) in read_csv::<ContactRow>(path)?.into_iter().enumerate() {
        let j = parse_body(path, k + 2, &r.j)?;
        for (m, fn_, ft) in [
            ("cem", r.fn_cem_n, r.ft_cem_n),
            ("cdm", r.fn_cdm_n, r.ft_cdm_n),
        ] {
            let (Some(fn_), Some(ft)) = (fn_, ft) else {
                continue;
            };
            let c = ScoredContact {
                i: r.i,
                j,
                point: [r.x_m, r.y_m],
                normal: [r.nx, r.ny],
                fn_,
                ft,
            };
            check_grains(path, k, r.state, &c, grains)?;
            out.entry(m)
                .or_default()
                .entry(r.state)
                .or_default()
                .push(c);
        }
    }
    Ok(out)
}

/// A folder to score holds grains.csv and a contacts.csv with the force column `column` (a
/// truth's `fn_n`, a result's `fn_cdm_n`): the message says which folder is which when the
/// arguments are swapped or point elsewhere.
fn check_folder(dir: &Path, what: &'static str, column: &str) -> Result<(), ScoreError> {
    let fail = |reason: String| ScoreError::NotAFolder {
        dir: dir.display().to_string(),
        what,
        reason,
    };
    for file in ["grains.csv", "contacts.csv"] {
        if !dir.join(file).is_file() {
            return Err(fail(format!("it has no {file}")));
        }
    }
    let contacts = dir.join("contacts.csv");
    let header = csv::Reader::from_path(&contacts)
        .and_then(|mut r| r.headers().cloned())
        .map_err(|e| fail(format!("contacts.csv is unreadable: {e}")))?;
    if !header.iter().any(|h| h == column) {
        return Err(fail(format!("its contacts.csv has no `{column}` column")));
    }
    Ok(())
}

/// The truth state of each result state: the one of the same picture (a run on part of a
/// sequence, or with a picture left out, numbers its states from its own first one), checked
/// to hold the result's grains.
fn truth_states(
    r_grains: &Grains,
    r_images: &BTreeMap<usize, String>,
    t_grains: &Grains,
    t_images: &BTreeMap<usize, String>,
    result_dir: &Path,
    truth_dir: &Path,
) -> Result<BTreeMap<usize, usize>, ScoreError> {
    let truth_file = truth_dir.join("grains.csv").display().to_string();
    let by_image: HashMap<&str, usize> = t_images.iter().map(|(&s, i)| (i.as_str(), s)).collect();
    let mut out = BTreeMap::new();
    for (&state, image) in r_images {
        let Some(&t) = by_image.get(image.as_str()) else {
            return Err(ScoreError::NoTruthPicture {
                file: result_dir.join("grains.csv").display().to_string(),
                state,
                image: image.clone(),
                truth: truth_file,
            });
        };
        let placed: BTreeMap<usize, (Vec2, f64)> = r_grains[&state]
            .iter()
            .filter(|(_, g)| g.0[0].is_finite() && g.0[1].is_finite())
            .map(|(&k, &g)| (k, g))
            .collect();
        let matched = match_grains(&placed, &t_grains[&t]).len();
        if (matched as f64) < MIN_MATCHED * placed.len() as f64 {
            return Err(ScoreError::Unmatched {
                state,
                image: image.clone(),
                matched,
                found: placed.len(),
                truth: truth_file,
            });
        }
        out.insert(state, t);
    }
    Ok(out)
}

/// Score `RESULT_DIR/contacts.csv` (with `RESULT_DIR/grains.csv`) against
/// `TRUTH_DIR/contacts.csv` and `TRUTH_DIR/grains.csv`; write `RESULT_DIR/score.csv`
/// atomically, one row per state and method; return the summary to print.
pub fn score(result_dir: &Path, truth_dir: &Path) -> Result<ScoreSummary, ScoreError> {
    check_folder(result_dir, "results", "fn_cdm_n")?;
    check_folder(truth_dir, "truth", "fn_n")?;
    let (r_grains, r_images) = read_grains(&result_dir.join("grains.csv"))?;
    let (t_grains, t_images) = read_grains(&truth_dir.join("grains.csv"))?;
    let result = read_result(&result_dir.join("contacts.csv"), &r_grains)?;
    let truth = read_truth(&truth_dir.join("contacts.csv"), &t_grains)?;
    let pairs = truth_states(
        &r_grains, &r_images, &t_grains, &t_images, result_dir, truth_dir,
    )?;
    let mut rows = Vec::new();
    for (method, states) in &result {
        for (state, contacts) in states {
            let (Some(t), Some(tg)) = (truth.get(&pairs[state]), t_grains.get(&pairs[state]))
            else {
                continue;
            };
            let r_side = Side {
                contacts,
                grains: &r_grains[state],
            };
            let t_side = Side {
                contacts: t,
                grains: tg,
            };
            rows.push(score_state(*state, method, &r_side, &t_side));
        }
    }
    if rows.is_empty() {
        return Err(ScoreError::NothingToScore);
    }
    rows.sort_by(|a, b| (a.state, &a.method).cmp(&(b.state, &b.method)));
    write_csv(&result_dir.join("score.csv"), &rows)?;
    Ok(ScoreSummary::from_rows(rows))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::frame::WallSide;

    #[test]
    fn pearson_is_one_for_affine_and_minus_one_for_reversed() {
        let x = [1.0, 2.0, 4.0, 7.0];
        let y: Vec<f64> = x.iter().map(|v| 3.0 * v - 1.0).collect();
        assert!((pearson(&x, &y).unwrap() - 1.0).abs() < 1e-12);
        let z: Vec<f64> = x.iter().map(|v| -v).collect();
        assert!((pearson(&x, &z).unwrap() + 1.0).abs() < 1e-12);
        assert_eq!(pearson(&x, &[1.0; 4]), None);
        assert_eq!(pearson(&[1.0], &[2.0]), None);
    }

    /// Truth: a row of 4 disks (ids 10..13) between the left and right walls, contact k
    /// carrying fn = k + 1; the result uses other ids (0..3 reversed), lists one pair as
    /// (j, i), misses the last wall contact and adds a spurious pair.
    fn scene(perturb: f64) -> (ScoreSummary, tempfile::TempDir) {
        let dir = tempfile::tempdir().unwrap();
        let (rd, td) = (dir.path().join("out"), dir.path().join("truth"));
        let grain_row = |id: usize, x: f64| GrainRow {
            state: 0,
            image: "a.png".into(),
            grain: id,
            x_m: x,
            y_m: 0.0,
            radius_m: 1.0,
            theta_rad: 0.0,
            dx_m: 0.0,
            dy_m: 0.0,
            dtheta_rad: 0.0,
            x_px: 0.0,
            y_px: 0.0,
            radius_px: 0.0,
            zncc: None,
            status: "ok".into(),
            placed_sigma_px: None,
        };
        let xs = [1.0, 3.0, 5.0, 7.0];
        let tg: Vec<GrainRow> = (0..4).map(|k| grain_row(10 + k, xs[k])).collect();
        let rg: Vec<GrainRow> = (0..4).map(|k| grain_row(3 - k, xs[k] + 0.01)).collect();
        write_csv(&td.join("grains.csv"), &tg).unwrap();
        write_csv(&rd.join("grains.csv"), &rg).unwrap();
        let pairs: Vec<(usize, String, f64, f64)> = vec![
            (10, WallSide::Left.name().into(), 0.0, -1.0),
            (10, "11".into(), 2.0, 1.0),
            (11, "12".into(), 4.0, 1.0),
            (12, "13".into(), 6.0, 1.0),
            (13, WallSide::Right.name().into(), 8.0, 1.0),
        ];
        let truth: Vec<TruthContactRow> = pairs
            .iter()
            .enumerate()
            .map(|(k, (i, j, x, nx))| TruthContactRow {
                state: 0,
                i: *i,
                j: j.clone(),
                x_m: *x,
                y_m: 0.0,
                nx: *nx,
                ny: 0.0,
                gap_m: -1e-3,
                fn_n: k as f64 + 1.0,
                ft_n: 0.1 * k as f64,
            })
            .collect();
        write_csv(&td.join("contacts.csv"), &truth).unwrap();
        let to_result = |id: usize| 13 - id;
        let mut result: Vec<ContactRow> = truth[..4]
            .iter()
            .enumerate()
            .map(|(k, t)| {
                let j =
                    t.j.parse::<usize>()
                        .map_or(t.j.clone(), |j| to_result(j).to_string());
                ContactRow {
                    state: 0,
                    i: to_result(t.i),
                    j,
                    x_m: t.x_m,
                    y_m: 0.0,
                    nx: t.nx,
                    ny: 0.0,
                    gap_m: 0.0,
                    fn_cem_n: Some(t.fn_n * 2.0 + perturb * k as f64 * k as f64),
                    ft_cem_n: Some(t.ft_n),
                    fn_cdm_n: None,
                    ft_cdm_n: None,
                    fn_spread_n: None,
                    ft_spread_n: None,
                    equilibrium_cem: None,
                    equilibrium_cdm: None,
                }
            })
            .collect();
        // list pair (11, 12) as (12, 11): same force components
        result[2].i = to_result(12);
        result[2].j = to_result(11).to_string();
        result[2].nx = -1.0;
        let mut spurious = result[1].clone();
        spurious.j = to_result(13).to_string();
        result.push(spurious);
        write_csv(&rd.join("contacts.csv"), &result).unwrap();
        (score(&rd, &td).unwrap(), dir)
    }

    #[test]
    fn contacts_are_matched_across_ids_and_orientation() {
        let (s, dir) = scene(0.0);
        assert_eq!(s.rows.len(), 1);
        let r = &s.rows[0];
        assert_eq!((r.found, r.missed, r.spurious), (4, 1, 1));
        assert!((r.r_fn.unwrap() - 1.0).abs() < 1e-12);
        assert!((r.r_ft.unwrap() - 1.0).abs() < 1e-12);
        // fn doubled: |2f - f| / <f> with <f> = 3 over the truth: mean of (1,2,3,4)/3
        assert!((r.fn_error_mean.unwrap() - 2.5 / 3.0).abs() < 1e-12);
        assert!(r.stress_error.unwrap() > 0.1);
        // the spurious pair copies pair (11, 12)'s fn = 4 of the doubled 2 + 4 + 6 + 8
        assert!((r.spurious_fn_share.unwrap() - 4.0 / 24.0).abs() < 1e-12);
        assert_eq!(s.methods[0].spurious_fn_share, r.spurious_fn_share);
        let text = std::fs::read_to_string(dir.path().join("out/score.csv")).unwrap();
        assert!(text.starts_with("state,method,truth_contacts"));
        assert!(s.to_string().contains("cem"));
        let (bent, _) = scene(1.0);
        assert!(bent.rows[0].r_fn.unwrap() < 0.999);
    }

    /// Rewrite one column of a CSV file written by `scene`.
    fn rewrite(path: &Path, column: &str, f: impl Fn(&str) -> String) {
        let mut rdr = csv::Reader::from_path(path).unwrap();
        let header = rdr.headers().unwrap().clone();
        let k = header.iter().position(|h| h == column).unwrap();
        let rows: Vec<csv::StringRecord> = rdr.records().map(Result::unwrap).collect();
        let mut w = csv::Writer::from_path(path).unwrap();
        w.write_record(&header).unwrap();
        for r in rows {
            let cells: Vec<String> = r
                .iter()
                .enumerate()
                .map(|(i, c)| if i == k { f(c) } else { c.to_string() })
                .collect();
            w.write_record(&cells).unwrap();
        }
        w.flush().unwrap();
    }

    #[test]
    fn states_are_paired_by_picture_and_a_foreign_truth_is_refused() {
        let (_, dir) = scene(0.0);
        let (rd, td) = (dir.path().join("out"), dir.path().join("truth"));
        // a run on part of the sequence numbers its states from its own first one
        for file in ["grains.csv", "contacts.csv"] {
            rewrite(&rd.join(file), "state", |_| "5".into());
        }
        let s = score(&rd, &td).unwrap();
        assert_eq!((s.rows[0].state, s.rows[0].found), (5, 4));
        // the truth of another packing: no result grain lies on a truth grain
        rewrite(&td.join("grains.csv"), "x_m", |x| {
            (x.parse::<f64>().unwrap() + 3.0).to_string()
        });
        let err = score(&rd, &td).unwrap_err().to_string();
        assert!(err.contains("only 0 of the 4 grains"), "{err}");
        // a picture the truth does not have
        rewrite(&td.join("grains.csv"), "image", |_| "b.png".into());
        let err = score(&rd, &td).unwrap_err().to_string();
        assert!(
            err.contains("a.png") && err.contains("same experiment"),
            "{err}"
        );
    }

    #[test]
    fn exact_forces_score_perfectly_and_bad_files_are_named() {
        // a square of four grains: three grain-grain contacts of unequal forces (a strong
        // one and two weak ones) and a wall contact
        let centres: BTreeMap<usize, (Vec2, f64)> = [
            (0, ([0.0, 0.0], 1.0)),
            (1, ([2.0, 0.0], 1.0)),
            (2, ([0.0, 2.0], 1.0)),
            (3, ([2.0, 2.0], 1.0)),
        ]
        .into();
        let contact = |i: usize, j: Body, normal: Vec2, fn_: f64, ft: f64| {
            let x = centres[&i].0;
            ScoredContact {
                i,
                j,
                point: [x[0] + normal[0], x[1] + normal[1]],
                normal,
                fn_,
                ft,
            }
        };
        let c = vec![
            contact(0, Body::Grain(1), [1.0, 0.0], 1.0, 0.0),
            contact(0, Body::Grain(2), [0.0, 1.0], 2.0, 0.5),
            contact(1, Body::Grain(3), [0.0, 1.0], 6.0, -1.0),
            contact(2, Body::Wall(WallSide::Top), [0.0, 1.0], 3.0, 0.0),
        ];
        let side = Side {
            contacts: &c,
            grains: &centres,
        };
        let s = score_state(0, "cdm", &side, &side);
        assert!((s.r_fn.unwrap() - 1.0).abs() < 1e-12);
        assert_eq!(s.fn_error_mean, Some(0.0));
        assert_eq!(s.stress_error, Some(0.0));
        assert_eq!(s.spurious_fn_share, Some(0.0));
        assert_eq!(
            [s.a_c_error, s.a_n_error, s.a_t_error],
            [Some(0.0), Some(0.0), Some(0.0)]
        );
        assert_eq!(
            [
                s.strong_contacts_error,
                s.strong_p_error,
                s.weak_q_error,
                s.a_c_strong_error,
                s.a_c_weak_error
            ],
            [Some(0.0); 5]
        );
        assert!((s.grain_p_r.unwrap() - 1.0).abs() < 1e-12);
        assert!((s.grain_q_r.unwrap() - 1.0).abs() < 1e-12);
        assert_eq!(s.grain_p_error, Some(0.0));
        // every force doubled: the grains' p too, so r stays 1 and |2p - p| / <p> is 1
        let doubled: Vec<ScoredContact> = c
            .iter()
            .map(|c| ScoredContact {
                fn_: 2.0 * c.fn_,
                ft: 2.0 * c.ft,
                ..*c
            })
            .collect();
        let twice = Side {
            contacts: &doubled,
            grains: &centres,
        };
        let s = score_state(0, "cdm", &twice, &side);
        assert!((s.grain_p_r.unwrap() - 1.0).abs() < 1e-12);
        assert!((s.grain_p_error.unwrap() - 1.0).abs() < 1e-12);
        let dir = tempfile::tempdir().unwrap();
        let err = score(dir.path(), dir.path()).unwrap_err().to_string();
        assert!(err.contains("grains.csv"), "{err}");
    }
}
