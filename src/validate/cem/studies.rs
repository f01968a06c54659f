//! The section's studies: one CEM run scored per state against the truth, the noisy
//! kinematics, the runs of the paper's figures, of displacement noise, of a wrong k_t / k_n and
//! of the k_n calibration, and the statistics the checks read from them.

use super::truth::{Scene, true_memory};
use super::{END_FRACTION, FIG2, KN_GUESS, KT_FACTORS, NOISE_PX, WINDOWS};
use crate::forces::calibrate::{CalibrationTarget, calibrate_kn, weber_pressure};
use crate::forces::cem::{CemParams, CemState, NormalLaw, cem_sequence};
use crate::frame::{ContactForce, Grain};
use crate::score::{ScoredContact, Side, pearson, score_state};
use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64;
use rayon::prelude::*;

/// Per state, Pearson's r of a run's f_n and f_t against the truth (NaN where CEM did not
/// run or r is undefined).
#[derive(Debug, Clone)]
pub(super) struct Run {
    pub(super) r_n: Vec<f64>,
    pub(super) r_t: Vec<f64>,
}

/// One CEM run with `p` on the scene's contacts and the given grain kinematics, scored.
pub(super) fn run(
    scene: &Scene,
    grains: &[Vec<Grain>],
    p: &CemParams,
    initial: Option<&[ContactForce]>,
) -> anyhow::Result<(Run, Vec<Option<Vec<ContactForce>>>)> {
    let states: Vec<CemState> = grains
        .iter()
        .zip(&scene.walls)
        .zip(&scene.contacts)
        .map(|((g, w), c)| CemState {
            grains: g,
            walls: *w,
            contacts: c,
        })
        .collect();
    let forces = cem_sequence(&states, p, initial)?;
    let scores: Vec<(f64, f64)> = forces
        .par_iter()
        .enumerate()
        .map(|(s, f)| {
            f.as_ref()
                .map_or((f64::NAN, f64::NAN), |f| score(scene, s, f))
        })
        .collect();
    let run = Run {
        r_n: scores.iter().map(|s| s.0).collect(),
        r_t: scores.iter().map(|s| s.1).collect(),
    };
    Ok((run, forces))
}

/// (r_n, r_t) of forces on the detected contacts of state `s`.
pub(super) fn score(scene: &Scene, s: usize, forces: &[ContactForce]) -> (f64, f64) {
    let result: Vec<ScoredContact> = scene.contacts[s]
        .iter()
        .zip(forces)
        .map(|(c, f)| ScoredContact::new(c, f))
        .collect();
    let side = |contacts| Side {
        contacts,
        grains: &scene.centres[s],
    };
    let sc = score_state(s, "cem", &side(&result), &side(&scene.truth[s]));
    (sc.r_fn.unwrap_or(f64::NAN), sc.r_ft.unwrap_or(f64::NAN))
}

/// The truth kinematics with Gaussian noise of standard deviation `sigma_m` on each grain's
/// displacement (x and y) between consecutive states; the first state is exact, and so is
/// every state when `sigma_m` is not positive.
pub(super) fn noisy_grains(grains: &[Vec<Grain>], sigma_m: f64, seed: u64) -> Vec<Vec<Grain>> {
    let noise = match rand_distr::Normal::new(0.0, sigma_m) {
        Ok(n) if sigma_m > 0.0 => n,
        _ => return grains.to_vec(),
    };
    let mut rng = Pcg64::seed_from_u64(seed);
    let mut out: Vec<Vec<Grain>> = Vec::with_capacity(grains.len());
    out.extend(grains.first().cloned());
    for pair in grains.windows(2) {
        let prev = out.last().expect("the first state is in");
        let next: Vec<Grain> = pair[1]
            .iter()
            .zip(&pair[0])
            .zip(prev)
            .map(|((b, a), p)| Grain {
                centre: [
                    p.centre[0] + b.centre[0] - a.centre[0] + rng.sample(noise),
                    p.centre[1] + b.centre[1] - a.centre[1] + rng.sample(noise),
                ],
                ..*b
            })
            .collect();
        out.push(next);
    }
    out
}

/// Mean of the finite values (NaN if there are none).
pub(super) fn mean_finite(r: &[f64]) -> f64 {
    let (s, n) = r
        .iter()
        .filter(|x| x.is_finite())
        .fold((0.0, 0usize), |(s, n), x| (s + x, n + 1));
    if n == 0 { f64::NAN } else { s / n as f64 }
}

/// r "at the end of loading": the mean over the last [`END_FRACTION`] of the states.
pub(super) fn end_mean(r: &[f64]) -> f64 {
    let from = ((1.0 - END_FRACTION) * r.len() as f64).floor() as usize;
    mean_finite(&r[from..])
}

pub(super) fn finite_min(r: &[f64]) -> f64 {
    r.iter()
        .copied()
        .filter(|x| x.is_finite())
        .fold(f64::NAN, f64::min)
}

/// Index of the finite minimum of `r`.
pub(super) fn argmin_finite(r: &[f64]) -> Option<usize> {
    r.iter()
        .enumerate()
        .filter(|(_, x)| x.is_finite())
        .min_by(|a, b| a.1.total_cmp(b.1))
        .map(|(k, _)| k)
}

/// Whether CEM-with-overlaps' shortfall is the MD's damping: Pearson r, over the states, of
/// log(1 - r_n) against log of the MD state's unbalance. The MD's normal force is
/// k_n delta - c_n v_n and CEM's k_n delta, so the two differ by the viscous term, which is
/// large exactly where the grains move, i.e. where the true forces are out of balance.
pub(super) fn damping_link(r_n: &[f64], unbalance: &[f64]) -> f64 {
    let (x, y): (Vec<f64>, Vec<f64>) = r_n
        .iter()
        .zip(unbalance)
        .filter(|(r, u)| r.is_finite() && **u > 0.0)
        .map(|(r, u)| ((1.0 - r).max(1e-16).log10(), u.log10()))
        .unzip();
    pearson(&x, &y).unwrap_or(f64::NAN)
}

/// A k_n guessed [`KN_GUESS`] times the MD's, then calibrated against the machine.
pub(super) struct CalibrationStudy {
    /// Relative error of the calibrated k_n, first-cycle peak and least squares.
    pub(super) first_peak: f64,
    pub(super) least_squares: f64,
    /// Largest change of r_t at any state from the run with the MD's k_n.
    pub(super) r_t_change: f64,
}

/// Everything the section measured.
pub(super) struct Studies {
    pub(super) figures: FigureRuns,
    /// Per scene and [`NOISE_PX`] level: (r_n, r_t) at the end of loading.
    pub(super) noise: Vec<Vec<(f64, f64)>>,
    /// Per scene and [`KT_FACTORS`]: r_t at the end of loading.
    pub(super) kt: Vec<Vec<f64>>,
    pub(super) calibration: CalibrationStudy,
}

/// The runs of the paper's figures.
pub(super) struct FigureRuns {
    /// Fig. 2a: the [`FIG2`] scene, one run per [`WINDOWS`].
    pub(super) windows: Vec<Run>,
    /// Fig. 2b: window 1 with the true tangential memory.
    pub(super) memory: Run,
    /// Fig. 3: window 1 per scene.
    pub(super) kappa: Vec<Run>,
}

/// A run of the figures: scene, window, with the true memory.
type FigureJob = (usize, usize, bool);

fn figure_runs(scenes: &[Scene], memory: &[Vec<ContactForce>]) -> anyhow::Result<FigureRuns> {
    let mut jobs: Vec<FigureJob> = WINDOWS.iter().map(|&w| (FIG2, w, false)).collect();
    jobs.push((FIG2, 1, true));
    jobs.extend(
        (0..scenes.len())
            .filter(|&k| k != FIG2)
            .map(|k| (k, 1, false)),
    );
    let runs: Vec<Run> = jobs
        .par_iter()
        .map(|&(k, window, with_memory)| {
            let p = CemParams {
                window,
                ..scenes[k].law
            };
            let initial = with_memory.then(|| memory[k].as_slice());
            Ok(run(&scenes[k], &scenes[k].grains, &p, initial)?.0)
        })
        .collect::<anyhow::Result<_>>()?;
    let of = |job: FigureJob| runs[jobs.iter().position(|j| *j == job).expect("a job")].clone();
    Ok(FigureRuns {
        windows: WINDOWS.iter().map(|&w| of((FIG2, w, false))).collect(),
        memory: of((FIG2, 1, true)),
        kappa: (0..scenes.len()).map(|k| of((k, 1, false))).collect(),
    })
}

/// `f(scene, level)` for every scene and level, in parallel, as rows per scene.
fn per_scene_and_level<T: Send + Clone>(
    scenes: usize,
    levels: usize,
    f: impl Fn(usize, usize) -> anyhow::Result<T> + Sync,
) -> anyhow::Result<Vec<Vec<T>>> {
    let jobs: Vec<(usize, usize)> = (0..scenes)
        .flat_map(|k| (0..levels).map(move |l| (k, l)))
        .collect();
    let out: Vec<T> = jobs
        .par_iter()
        .map(|&(k, l)| f(k, l))
        .collect::<anyhow::Result<_>>()?;
    Ok(out.chunks(levels).map(<[T]>::to_vec).collect())
}

/// Incremental normal law, true initial forces, noisy displacements: (r_n, r_t) at the end.
fn noise_run(
    s: &Scene,
    memory: &[ContactForce],
    level: usize,
    seed: u64,
) -> anyhow::Result<(f64, f64)> {
    let grains = noisy_grains(&s.grains, NOISE_PX[level] * s.pixel_m, seed);
    let p = CemParams {
        normal: NormalLaw::Incremental,
        ..s.law
    };
    let (r, _) = run(s, &grains, &p, Some(memory))?;
    Ok((end_mean(&r.r_n), end_mean(&r.r_t)))
}

/// Overlaps, true initial forces, k_t scaled by `factor`: r_t at the end.
fn kt_run(s: &Scene, memory: &[ContactForce], factor: f64) -> anyhow::Result<f64> {
    let p = CemParams {
        k_t: factor * s.law.k_t,
        ..s.law
    };
    Ok(end_mean(&run(s, &s.grains, &p, Some(memory))?.0.r_t))
}

fn calibration_study(s: &Scene, reference: &Run) -> anyhow::Result<CalibrationStudy> {
    let p = CemParams {
        k_n: KN_GUESS * s.law.k_n,
        k_t: KN_GUESS * s.law.k_t,
        ..s.law
    };
    let (r, forces) = run(s, &s.grains, &p, None)?;
    let cem_p: Vec<Option<f64>> = forces
        .iter()
        .enumerate()
        .map(|(k, f)| {
            let w = &s.walls[k];
            f.as_ref()
                .map(|f| weber_pressure(&s.grains[k], &s.contacts[k], f, w, s.rod_length_m))
        })
        .collect();
    let error = |target| -> anyhow::Result<f64> {
        let c = calibrate_kn(p.k_n, s.law.k_t / s.law.k_n, &cem_p, &s.pressure, target)?;
        Ok(c.k_n / s.law.k_n - 1.0)
    };
    let r_t_change = r
        .r_t
        .iter()
        .zip(&reference.r_t)
        .map(|(a, b)| (a - b).abs())
        .filter(|d| d.is_finite())
        .fold(0.0, f64::max);
    Ok(CalibrationStudy {
        first_peak: error(CalibrationTarget::FirstCyclePeak)?,
        least_squares: error(CalibrationTarget::LeastSquares)?,
        r_t_change,
    })
}

impl Studies {
    pub(super) fn measure(scenes: &[Scene]) -> anyhow::Result<Studies> {
        let memory: Vec<Vec<ContactForce>> = scenes.iter().map(true_memory).collect();
        let figures = figure_runs(scenes, &memory)?;
        let noise = per_scene_and_level(scenes.len(), NOISE_PX.len(), |k, l| {
            noise_run(&scenes[k], &memory[k], l, (100 * k + l) as u64)
        })?;
        let kt = per_scene_and_level(scenes.len(), KT_FACTORS.len(), |k, l| {
            kt_run(&scenes[k], &memory[k], KT_FACTORS[l])
        })?;
        let calibration = calibration_study(&scenes[FIG2], &figures.windows[0])?;
        Ok(Studies {
            figures,
            noise,
            kt,
            calibration,
        })
    }
}
