//! Scoring the pipeline's grains against the truth (position and rotation errors, outliers)
//! and pairing each CDM force's spread, and each grain's spread of p, with its actual error.

use crate::frame::{Body, Vec2};
use crate::io::tables::{ContactRow, GrainRow, GrainStressRow, TruthContactRow};
use crate::mechanics::fabric::LOAD_BEARING_SHARE;
use crate::report::plots::StressGrain;
use crate::score::{ScoredContact, Side, grain_stresses, match_grains, pair_key};
use std::collections::{BTreeMap, HashMap};

/// Detection and tracking against the truth. Grain ids are stable through a sequence on both
/// sides, so each detected grain is matched once, in the first picture, to the truth grain
/// nearest its centre.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) struct GrainScore {
    /// Truth grains, and those detected in the first picture (matched to a truth grain).
    pub truth_grains: usize,
    pub detected: usize,
    /// Grain-state rows `lost` by tracking.
    pub lost_rows: usize,
    /// Detections more than [`OUTLIER_PX`] from their truth grain (a grain placed between
    /// two, say), and the RMS centre error (px) of the others, first picture.
    pub detection_outliers: usize,
    pub detection_rms_px: f64,
    /// Mean |radius - true radius| (px), first picture.
    pub radius_mean_px: f64,
    /// RMS and largest error (px) of the displacement since the first picture, every found
    /// grain in every later state (what tracking measures).
    pub displacement_rms_px: f64,
    pub displacement_max_px: f64,
    /// RMS and largest error of the rotation since the first picture (rad).
    pub rotation_rms_rad: f64,
    pub rotation_max_rad: f64,
}

/// One CDM contact matched to the truth: its spread and its error, both normalised by the
/// state's mean true normal force.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) struct SpreadError {
    pub spread: f64,
    pub error: f64,
}

type Centres = BTreeMap<usize, (Vec2, f64)>;

/// Per state: grain id -> (centre, radius) of the found grains (lost ones have no centre).
fn centres(rows: &[GrainRow]) -> BTreeMap<usize, Centres> {
    let mut out: BTreeMap<usize, Centres> = BTreeMap::new();
    for r in rows
        .iter()
        .filter(|r| r.x_m.is_finite() && r.y_m.is_finite())
    {
        out.entry(r.state)
            .or_default()
            .insert(r.grain, ([r.x_m, r.y_m], r.radius_m));
    }
    out
}

/// A detection this far (px) from its truth grain is counted apart from the RMS.
const OUTLIER_PX: f64 = 1.0;

/// Score detected and tracked grains against the truth's (pixel size `s`, m/px).
pub(super) fn score_grains(result: &[GrainRow], truth: &[GrainRow], s: f64) -> GrainScore {
    let (res, tru) = (centres(result), centres(truth));
    let empty = Centres::new();
    let map = match_grains(res.get(&0).unwrap_or(&empty), tru.get(&0).unwrap_or(&empty));
    let row = |rows: &[GrainRow]| -> HashMap<(usize, usize), (Vec2, f64, f64)> {
        rows.iter()
            .map(|r| {
                (
                    (r.state, r.grain),
                    ([r.x_m, r.y_m], r.radius_m, r.theta_rad),
                )
            })
            .collect()
    };
    let (rr, tr) = (row(result), row(truth));
    let (mut detection, mut radius, mut displacement, mut rotation) =
        (Vec::new(), Vec::new(), Vec::new(), Vec::new());
    for (&g, &t) in &map {
        let (r0, t0) = (rr[&(0, g)], tr[&(0, t)]);
        detection.push((r0.0[0] - t0.0[0]).hypot(r0.0[1] - t0.0[1]) / s);
        radius.push((r0.1 - t0.1).abs() / s);
        for state in res.keys().filter(|&&k| k > 0) {
            let (Some(rk), Some(tk)) = (rr.get(&(*state, g)), tr.get(&(*state, t))) else {
                continue;
            };
            if !rk.0[0].is_finite() {
                continue;
            }
            let d = [
                (rk.0[0] - r0.0[0]) - (tk.0[0] - t0.0[0]),
                (rk.0[1] - r0.0[1]) - (tk.0[1] - t0.0[1]),
            ];
            displacement.push(d[0].hypot(d[1]) / s);
            rotation.push((rk.2 - tk.2).abs());
        }
    }
    let rms = |v: &[f64]| (v.iter().map(|x| x * x).sum::<f64>() / v.len().max(1) as f64).sqrt();
    let max = |v: &[f64]| v.iter().copied().fold(0.0, f64::max);
    GrainScore {
        truth_grains: tru.get(&0).map_or(0, BTreeMap::len),
        detected: map.len(),
        lost_rows: result.iter().filter(|r| !r.seen()).count(),
        detection_outliers: detection.iter().filter(|&&d| d > OUTLIER_PX).count(),
        detection_rms_px: rms(&detection
            .iter()
            .copied()
            .filter(|&d| d <= OUTLIER_PX)
            .collect::<Vec<_>>()),
        radius_mean_px: radius.iter().sum::<f64>() / radius.len().max(1) as f64,
        displacement_rms_px: rms(&displacement),
        displacement_max_px: max(&displacement),
        rotation_rms_rad: rms(&rotation),
        rotation_max_rad: max(&rotation),
    }
}

/// The CDM contacts that carry a spread, matched to the truth's (grains mapped per state as
/// [`crate::score`] does), with their normalised spread and error.
pub(super) fn spread_errors(
    contacts: &[ContactRow],
    truth_contacts: &[TruthContactRow],
    grains: &[GrainRow],
    truth_grains: &[GrainRow],
) -> Vec<SpreadError> {
    let (res, tru) = (centres(grains), centres(truth_grains));
    let mut truth_by_state: BTreeMap<usize, HashMap<(usize, Body), f64>> = BTreeMap::new();
    let mut mean_true: BTreeMap<usize, (f64, usize)> = BTreeMap::new();
    for t in truth_contacts {
        let Ok(j) = t.j.parse::<Body>() else { continue };
        truth_by_state
            .entry(t.state)
            .or_default()
            .insert(pair_key(t.i, j), t.fn_n);
        let m = mean_true.entry(t.state).or_default();
        m.0 += t.fn_n;
        m.1 += 1;
    }
    let maps: BTreeMap<usize, HashMap<usize, usize>> = res
        .iter()
        .filter_map(|(s, g)| tru.get(s).map(|t| (*s, match_grains(g, t))))
        .collect();
    let mut out = Vec::new();
    for c in contacts {
        let (Some(f), Some(spread)) = (c.fn_cdm_n, c.fn_spread_n) else {
            continue;
        };
        let (Some(map), Some(truth), Some(&(sum, n))) = (
            maps.get(&c.state),
            truth_by_state.get(&c.state),
            mean_true.get(&c.state),
        ) else {
            continue;
        };
        let Ok(j) = c.j.parse::<Body>() else { continue };
        let j = match j {
            Body::Grain(j) => map.get(&j).map(|&j| Body::Grain(j)),
            wall => Some(wall),
        };
        let Some(i) = map.get(&c.i) else { continue };
        let Some(&f_true) = j.and_then(|j| truth.get(&pair_key(*i, j))) else {
            continue;
        };
        let mean = sum / n as f64;
        out.push(SpreadError {
            spread: spread / mean,
            error: (f - f_true).abs() / mean,
        });
    }
    out
}

/// The truth's grain stresses per state (p by truth grain, per unit rod length as the
/// truth's forces are per rod: divide by the rod length for Pa), from its contacts
/// ([`crate::score::grain_stresses`]); a grain no contact touches has 0.
fn truth_grain_p(
    truth_contacts: &[TruthContactRow],
    truth: &BTreeMap<usize, Centres>,
) -> BTreeMap<usize, BTreeMap<usize, f64>> {
    let mut contacts: BTreeMap<usize, Vec<ScoredContact>> = BTreeMap::new();
    for t in truth_contacts {
        let (Ok(j), Some(grains)) = (t.j.parse::<Body>(), truth.get(&t.state)) else {
            continue;
        };
        let known = |b: Body| !matches!(b, Body::Grain(g) if !grains.contains_key(&g));
        if grains.contains_key(&t.i) && known(j) {
            contacts.entry(t.state).or_default().push(ScoredContact {
                i: t.i,
                j,
                point: [t.x_m, t.y_m],
                normal: [t.nx, t.ny],
                fn_: t.fn_n,
                ft: t.ft_n,
            });
        }
    }
    truth
        .iter()
        .map(|(state, grains)| {
            let side = Side {
                contacts: contacts.get(state).map_or(&[], Vec::as_slice),
                grains,
            };
            let stresses = grain_stresses(&side);
            let p = grains
                .keys()
                .map(|g| (*g, stresses.get(g).map_or(0.0, |s| s.p())))
                .collect();
            (*state, p)
        })
        .collect()
}

/// The truth's grains of one state as a stress map draws them (p in Pa).
pub(super) fn truth_stress_grains(
    truth_contacts: &[TruthContactRow],
    truth_grains: &[GrainRow],
    state: usize,
    rod_length_m: f64,
) -> Vec<StressGrain> {
    let tru = centres(truth_grains);
    let p = truth_grain_p(truth_contacts, &tru);
    let (Some(grains), Some(p)) = (tru.get(&state), p.get(&state)) else {
        return Vec::new();
    };
    grains
        .iter()
        .map(|(g, &(centre, radius))| StressGrain {
            centre,
            radius,
            p: p[g] / rod_length_m,
        })
        .collect()
}

/// The grains CDM loads (p above [`LOAD_BEARING_SHARE`] of the state's mean CDM p) whose p
/// carries a spread (`grain_stress.csv`), matched to the truth's grains, with their spread and
/// error normalised by the state's mean true p. The unloaded ones are left out: a rattler's
/// zero spread and zero error would make any ranking look good.
pub(super) fn grain_spread_errors(
    stresses: &[GrainStressRow],
    truth_contacts: &[TruthContactRow],
    grains: &[GrainRow],
    truth_grains: &[GrainRow],
    rod_length_m: f64,
) -> Vec<SpreadError> {
    let (res, tru) = (centres(grains), centres(truth_grains));
    let truth_p = truth_grain_p(truth_contacts, &tru);
    let mut out = Vec::new();
    for (state, g) in &res {
        let (Some(t), Some(p_true)) = (tru.get(state), truth_p.get(state)) else {
            continue;
        };
        let map = match_grains(g, t);
        let mean = p_true.values().sum::<f64>() / (p_true.len().max(1) as f64 * rod_length_m);
        let rows: Vec<&GrainStressRow> = stresses.iter().filter(|r| r.state == *state).collect();
        let cdm: Vec<f64> = rows.iter().filter_map(|r| r.p_cdm_pa).collect();
        let floor = LOAD_BEARING_SHARE * cdm.iter().sum::<f64>() / cdm.len().max(1) as f64;
        for r in rows
            .into_iter()
            .filter(|r| r.p_cdm_pa.is_some_and(|p| p > floor))
        {
            let (Some(p), Some(spread), Some(t)) =
                (r.p_cdm_pa, r.p_cdm_spread_pa, map.get(&r.grain))
            else {
                continue;
            };
            out.push(SpreadError {
                spread: spread / mean,
                error: (p - p_true[t] / rod_length_m).abs() / mean,
            });
        }
    }
    out
}

/// Mean spread and mean error of the contacts (or grains) in each of `bins` equal-count spread
/// classes, lowest spread first.
pub(super) fn error_by_spread(v: &[SpreadError], bins: usize) -> Vec<(f64, f64)> {
    let mut sorted = v.to_vec();
    sorted.sort_by(|a, b| a.spread.total_cmp(&b.spread));
    let bins = bins.min(sorted.len()).max(1);
    (0..bins)
        .filter_map(|b| {
            let part = &sorted[b * sorted.len() / bins..(b + 1) * sorted.len() / bins];
            (!part.is_empty()).then(|| {
                let n = part.len() as f64;
                (
                    part.iter().map(|p| p.spread).sum::<f64>() / n,
                    part.iter().map(|p| p.error).sum::<f64>() / n,
                )
            })
        })
        .collect()
}
