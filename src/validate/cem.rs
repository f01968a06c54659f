//! Report section 2: CEM, the contact elasticity method, against the MD ground truth (paper
//! Section 3.1, Figs. 2-3) and where it fails (issue 6, items 2 and 6).
//!
//! Contacts are detected from the truth geometry (gap < 0, `contacts::detect_contacts`), the
//! kinematics are the truth's, and every CEM run is scored per state against
//! `truth/contacts.csv` with Pearson's r (`score::score_state`). The studies:
//! - r_t against strain for strain windows 1x, 2x, 5x, 10x the snapshot increment (Fig. 2a),
//!   with and without the isotropic phase's tangential memory (Fig. 2b), and for the three
//!   kappa (Fig. 3), normal forces from the overlaps as the paper does;
//! - where CEM fails: Gaussian noise added to every measured grain displacement between
//!   consecutive pictures (what DIC measures, so the positions random-walk), with the normal
//!   forces incremental as in experiments; and a contact stiffness guessed wrong: a wrong k_n
//!   changes no r (CEM forces are homogeneous in k_n, and [`calibrate_kn`] recovers it from the
//!   machine), a wrong k_t / k_n does.
//!
//! Each scene's truth tables are read once; runs are independent and go in parallel (rayon),
//! and so do the states of a run's scoring.

use super::{Check, Context, Limit, Section, number};
use crate::contacts::detect_contacts;
use crate::forces::calibrate::{CalibrationTarget, calibrate_kn, weber_pressure};
use crate::forces::cem::{CemParams, CemState, NormalLaw, cem_sequence};
use crate::frame::{Contact, ContactForce, Grain, Vec2, Walls};
use crate::io::tables::{GrainRow, MachineRow, TruthContactRow, read_csv};
use crate::report::plots::{LineChart, Series, line_chart};
use crate::score::{ScoredContact, Side, pair_key, pearson, score_state};
use crate::synth::config::SynthConfig;
use crate::synth::snapshot::StateRow;
use plotters::chart::SeriesLabelPosition;
use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64;
use rayon::prelude::*;
use std::collections::{BTreeMap, HashMap};
use std::fmt::Write as _;
use std::path::Path;

/// The three MD cases: scene name and kappa.
const SCENES: [(&str, f64); 3] = [
    ("kappa100", 100.0),
    ("kappa1000", 1000.0),
    ("kappa10000", 10000.0),
];
/// The case of Fig. 2.
const FIG2: usize = 1;
/// Strain windows, in snapshots: Fig. 2a's 1x to 10x, then wider ones where the loss shows.
const WINDOWS: [usize; 6] = [1, 2, 5, 10, 20, 50];
/// How many of [`WINDOWS`] are the paper's.
const PAPER_WINDOWS: usize = 4;
/// Standard deviations of the displacement noise (px of the scene's camera).
const NOISE_PX: [f64; 10] = [
    0.0, 0.0002, 0.0005, 0.001, 0.002, 0.005, 0.01, 0.02, 0.05, 0.1,
];
/// The experiments' DIC displacement error, 0.01 +- 0.05 px (paper Section 4.1): the 0.01
/// mean is common to all grains, a rigid translation that loads no contact; 0.05 is the noise.
const EXPERIMENT_NOISE_PX: f64 = 0.05;
/// k_t / k_n used by CEM, relative to the MD's.
const KT_FACTORS: [f64; 7] = [0.1, 0.2, 0.5, 1.0, 2.0, 5.0, 10.0];
/// The breakdown: r_t below this, or r_n below [`BREAK_RN`].
const BREAK_RT: f64 = 0.5;
const BREAK_RN: f64 = 0.9;
/// "The end of loading": the last tenth of the states.
const END_FRACTION: f64 = 0.1;
/// CEM with overlaps: the r_n the issue asks of every state.
const RN_OVERLAPS: f64 = 0.999;
/// The paper's r_t "about 0.9" at large strain (Fig. 3 text), and the states (0.1 % of
/// strain at the paper's snapshot spacing) r_t is averaged over to say where it gets there.
const RT_LARGE_STRAIN: f64 = 0.9;
const SMOOTH_STATES: usize = 50;
/// The least Pearson r of log(1 - r_n) and log(MD unbalance) that says CEM-with-overlaps'
/// shortfall follows the MD's damping (measured 0.75 / 0.96 / 0.98 on the full scenes).
const DAMPING_LINK: f64 = 0.5;
/// The k_n guess of the calibration study, relative to the MD's.
const KN_GUESS: f64 = 0.2;

const COLOURS: [[u8; 3]; 6] = [
    [31, 119, 180],
    [255, 127, 14],
    [44, 160, 44],
    [148, 103, 189],
    [214, 39, 40],
    [140, 86, 75],
];
const BLACK: [u8; 3] = [0, 0, 0];
const GREY: [u8; 3] = [128, 128, 128];

/// One MD experiment as CEM sees it, read once.
struct Scene {
    kappa: f64,
    grains: Vec<Vec<Grain>>,
    walls: Vec<Walls>,
    /// Detected from the truth geometry (gap < 0).
    contacts: Vec<Vec<Contact>>,
    truth: Vec<Vec<ScoredContact>>,
    /// Per state, grain id -> (centre, radius), for the scoring.
    centres: Vec<BTreeMap<usize, (Vec2, f64)>>,
    /// Vertical strain eps_yy (compression positive).
    strain: Vec<f64>,
    /// The machine's mean stress (Pa).
    pressure: Vec<f64>,
    /// The MD's own unbalance per state, mean and largest |F_i| / <f_n> of the true forces:
    /// how far the state is from static, hence how much viscous damping its forces hold.
    unbalance: Vec<f64>,
    max_unbalance: Vec<f64>,
    pixel_m: f64,
    rod_length_m: f64,
    /// The MD's contact law as CEM parameters (overlap normal law, window 1).
    law: CemParams,
}

/// Grains per state, indexed by their stable id.
fn grains_by_state(rows: &[GrainRow], states: usize) -> anyhow::Result<Vec<Vec<Grain>>> {
    let mut grains: Vec<Vec<Grain>> = vec![Vec::new(); states];
    for g in rows {
        let s = grains.get_mut(g.state).ok_or_else(|| {
            anyhow::anyhow!("truth/grains.csv has state {} beyond machine.csv", g.state)
        })?;
        if s.len() <= g.grain {
            s.resize(
                g.grain + 1,
                Grain {
                    centre: [0.0; 2],
                    radius: 0.0,
                    theta: 0.0,
                },
            );
        }
        s[g.grain] = Grain {
            centre: [g.x_m, g.y_m],
            radius: g.radius_m,
            theta: g.theta_rad,
        };
    }
    Ok(grains)
}

/// Truth contacts per state.
fn truth_by_state(path: &Path, states: usize) -> anyhow::Result<Vec<Vec<ScoredContact>>> {
    let mut truth: Vec<Vec<ScoredContact>> = vec![Vec::new(); states];
    for r in read_csv::<TruthContactRow>(path)? {
        let j = r.j.parse().map_err(anyhow::Error::msg)?;
        let s = truth.get_mut(r.state).ok_or_else(|| {
            anyhow::anyhow!("{}: state {} beyond machine.csv", path.display(), r.state)
        })?;
        s.push(ScoredContact {
            i: r.i,
            j,
            point: [r.x_m, r.y_m],
            normal: [r.nx, r.ny],
            fn_: r.fn_n,
            ft: r.ft_n,
        });
    }
    Ok(truth)
}

fn load(dir: &Path, kappa: f64) -> anyhow::Result<Scene> {
    let cfg = SynthConfig::load(&dir.join("synth.toml"))?;
    let machine: Vec<MachineRow> = read_csv(&dir.join("machine.csv"))?;
    let states: Vec<StateRow> = read_csv(&dir.join("truth/states.csv"))?;
    anyhow::ensure!(
        states.len() == machine.len() && !states.is_empty(),
        "{}: truth/states.csv and machine.csv differ in length",
        dir.display()
    );
    let rows: Vec<GrainRow> = read_csv(&dir.join("truth/grains.csv"))?;
    let first = rows
        .first()
        .ok_or_else(|| anyhow::anyhow!("{}: truth/grains.csv is empty", dir.display()))?;
    let pixel_m = first.radius_m / first.radius_px;
    let grains = grains_by_state(&rows, machine.len())?;
    drop(rows);
    let truth = truth_by_state(&dir.join("truth/contacts.csv"), machine.len())?;
    let walls: Vec<Walls> = machine.iter().map(MachineRow::walls).collect();
    let contacts: Vec<Vec<Contact>> = grains
        .par_iter()
        .zip(&walls)
        .map(|(g, w)| detect_contacts(g, w, 0.0))
        .collect();
    let centres = grains
        .iter()
        .map(|g| {
            g.iter()
                .enumerate()
                .map(|(k, g)| (k, (g.centre, g.radius)))
                .collect()
        })
        .collect();
    let c = &cfg.toml.contact;
    Ok(Scene {
        kappa,
        grains,
        walls,
        contacts,
        truth,
        centres,
        strain: states.iter().map(|s| s.eps_yy).collect(),
        pressure: machine
            .iter()
            .map(|m| 0.5 * (m.sigma_xx_pa + m.sigma_yy_pa))
            .collect(),
        unbalance: states.iter().map(|s| s.unbalanced_ratio).collect(),
        max_unbalance: states.iter().map(|s| s.max_unbalanced_ratio).collect(),
        pixel_m,
        rod_length_m: cfg.toml.packing.rod_length_m,
        law: CemParams {
            k_n: c.k_n_n_per_m,
            k_t: c.k_t_ratio * c.k_n_n_per_m,
            mu: c.mu,
            mu_wall: c.mu_wall,
            normal: NormalLaw::Overlap,
            window: 1,
        },
    })
}

/// The true forces on the detected contacts of state 0: the memory built before the loading
/// (zero on a detected contact the MD does not list).
fn true_memory(scene: &Scene) -> Vec<ContactForce> {
    let map: HashMap<_, _> = scene.truth[0]
        .iter()
        .map(|t| {
            let f = ContactForce {
                fn_: t.fn_,
                ft: t.ft,
            };
            (pair_key(t.i, t.j), f)
        })
        .collect();
    scene.contacts[0]
        .iter()
        .map(|c| map.get(&pair_key(c.i, c.j)).copied().unwrap_or_default())
        .collect()
}

/// Per state, Pearson's r of a run's f_n and f_t against the truth (NaN where CEM did not
/// run or r is undefined).
#[derive(Debug, Clone)]
struct Run {
    r_n: Vec<f64>,
    r_t: Vec<f64>,
}

/// One CEM run with `p` on the scene's contacts and the given grain kinematics, scored.
fn run(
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
fn score(scene: &Scene, s: usize, forces: &[ContactForce]) -> (f64, f64) {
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
fn noisy_grains(grains: &[Vec<Grain>], sigma_m: f64, seed: u64) -> Vec<Vec<Grain>> {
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
fn mean_finite(r: &[f64]) -> f64 {
    let (s, n) = r
        .iter()
        .filter(|x| x.is_finite())
        .fold((0.0, 0usize), |(s, n), x| (s + x, n + 1));
    if n == 0 { f64::NAN } else { s / n as f64 }
}

/// r "at the end of loading": the mean over the last [`END_FRACTION`] of the states.
fn end_mean(r: &[f64]) -> f64 {
    let from = ((1.0 - END_FRACTION) * r.len() as f64).floor() as usize;
    mean_finite(&r[from..])
}

fn finite_min(r: &[f64]) -> f64 {
    r.iter()
        .copied()
        .filter(|x| x.is_finite())
        .fold(f64::NAN, f64::min)
}

/// Index of the finite minimum of `r`.
fn argmin_finite(r: &[f64]) -> Option<usize> {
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
fn damping_link(r_n: &[f64], unbalance: &[f64]) -> f64 {
    let (x, y): (Vec<f64>, Vec<f64>) = r_n
        .iter()
        .zip(unbalance)
        .filter(|(r, u)| r.is_finite() && **u > 0.0)
        .map(|(r, u)| ((1.0 - r).max(1e-16).log10(), u.log10()))
        .unzip();
    pearson(&x, &y).unwrap_or(f64::NAN)
}

/// A k_n guessed [`KN_GUESS`] times the MD's, then calibrated against the machine.
struct CalibrationStudy {
    /// Relative error of the calibrated k_n, first-cycle peak and least squares.
    first_peak: f64,
    least_squares: f64,
    /// Largest change of r_t at any state from the run with the MD's k_n.
    r_t_change: f64,
}

/// Everything the section measured.
struct Studies {
    figures: FigureRuns,
    /// Per scene and [`NOISE_PX`] level: (r_n, r_t) at the end of loading.
    noise: Vec<Vec<(f64, f64)>>,
    /// Per scene and [`KT_FACTORS`]: r_t at the end of loading.
    kt: Vec<Vec<f64>>,
    calibration: CalibrationStudy,
}

/// The runs of the paper's figures.
struct FigureRuns {
    /// Fig. 2a: the [`FIG2`] scene, one run per [`WINDOWS`].
    windows: Vec<Run>,
    /// Fig. 2b: window 1 with the true tangential memory.
    memory: Run,
    /// Fig. 3: window 1 per scene.
    kappa: Vec<Run>,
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
    fn measure(scenes: &[Scene]) -> anyhow::Result<Studies> {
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

/// One curve of a chart, owning its points.
struct Curve {
    label: String,
    x: Vec<f64>,
    y: Vec<f64>,
    colour: [u8; 3],
    dashed: bool,
    markers: bool,
}

impl Curve {
    fn line(label: impl Into<String>, x: Vec<f64>, y: Vec<f64>, colour: [u8; 3]) -> Curve {
        Curve {
            label: label.into(),
            x,
            y,
            colour,
            dashed: false,
            markers: false,
        }
    }

    fn dashed(mut self) -> Curve {
        self.dashed = true;
        self
    }

    fn markers(mut self) -> Curve {
        self.markers = true;
        self
    }

    /// r against the vertical strain (%) at the states where CEM ran.
    fn against_strain(label: impl Into<String>, s: &Scene, r: &[f64], colour: [u8; 3]) -> Curve {
        let (x, y) = s
            .strain
            .iter()
            .zip(r)
            .filter(|(_, r)| r.is_finite())
            .map(|(e, r)| (100.0 * e, *r))
            .unzip();
        Curve::line(label, x, y, colour)
    }

    /// Separate points (no line between them) at `(x, y)`.
    fn points(label: impl Into<String>, at: &[(f64, f64)], colour: [u8; 3]) -> Curve {
        let mut x = Vec::new();
        let mut y = Vec::new();
        for &(a, b) in at {
            x.extend([a, f64::NAN]);
            y.extend([b, f64::NAN]);
        }
        Curve::line(label, x, y, colour).markers()
    }
}

/// The axes of a chart.
struct Axes<'a> {
    title: &'a str,
    x_label: &'a str,
    y_label: &'a str,
    log_x: bool,
    legend: SeriesLabelPosition,
}

/// Draw `curves` into figure `file` of the report; the markdown that shows it.
fn draw(
    ctx: &Context,
    file: &str,
    caption: &str,
    axes: &Axes,
    curves: &[Curve],
) -> anyhow::Result<String> {
    let (path, link) = ctx.figure(file, caption)?;
    let series = curves
        .iter()
        .map(|c| Series {
            label: c.label.clone(),
            x: &c.x,
            y: &c.y,
            colour: c.colour,
            width: 2,
            dashed: c.dashed,
            markers: c.markers,
        })
        .collect();
    line_chart(
        &path,
        &LineChart {
            title: axes.title,
            x_label: axes.x_label,
            y_label: axes.y_label,
            series,
            y_range: None,
            log_x: axes.log_x,
            log_y: false,
            legend: axes.legend.clone(),
        },
    )?;
    Ok(link)
}

/// Where `r` (one value per level, levels increasing away from the first) first falls below
/// `threshold`, interpolated between the two levels around it (in log level, linearly from
/// a level 0); the first level if r is already below there; None if it never falls.
fn crossing(levels: &[f64], r: &[f64], threshold: f64) -> Option<f64> {
    let l = r.iter().position(|&v| below(v, threshold))?;
    if l == 0 {
        return Some(levels[0]);
    }
    let (a, b) = (levels[l - 1], levels[l]);
    let t = if r[l].is_nan() {
        1.0
    } else {
        ((r[l - 1] - threshold) / (r[l - 1] - r[l])).clamp(0.0, 1.0)
    };
    Some(if a > 0.0 {
        (a.ln() + t * (b.ln() - a.ln())).exp()
    } else {
        t * b
    })
}

/// Where r_t of a wrong k_t / k_n (one value per [`KT_FACTORS`]) falls below [`BREAK_RT`]:
/// the factor below the MD's and the one above (None where it stays above).
fn kt_breakdown(r_t: &[f64]) -> (Option<f64>, Option<f64>) {
    let i = true_kt_index();
    let rev = |v: &[f64]| v.iter().rev().copied().collect::<Vec<f64>>();
    let low = crossing(&rev(&KT_FACTORS[..=i]), &rev(&r_t[..=i]), BREAK_RT);
    let high = crossing(&KT_FACTORS[i..], &r_t[i..], BREAK_RT);
    (low, high)
}

/// Whether r is below a threshold (an undefined r is).
fn below(r: f64, threshold: f64) -> bool {
    r < threshold || r.is_nan()
}

/// The breakdown noise of a scene: where r_t falls below [`BREAK_RT`], where r_n falls below
/// [`BREAK_RN`].
fn breakdown(noise: &[(f64, f64)]) -> (Option<f64>, Option<f64>) {
    let r_n: Vec<f64> = noise.iter().map(|r| r.0).collect();
    let r_t: Vec<f64> = noise.iter().map(|r| r.1).collect();
    (
        crossing(&NOISE_PX, &r_t, BREAK_RT),
        crossing(&NOISE_PX, &r_n, BREAK_RN),
    )
}

fn kappa_label(kappa: f64) -> String {
    format!("kappa {kappa}")
}

/// A value for a table cell ("-" when undefined).
fn cell(v: f64) -> String {
    if v.is_finite() {
        format!("{v:.3}")
    } else {
        "-".into()
    }
}

/// An r close to 1, with the digits that tell it from 1.
fn fine(v: f64) -> String {
    format!("{v:.5}")
}

fn sigma_cell(v: Option<f64>) -> String {
    match v {
        None => format!("> {} px", NOISE_PX[NOISE_PX.len() - 1]),
        Some(v) => format!("{} px", number(v)),
    }
}

/// Mean overlap of the detected contacts of state 0, in px.
fn mean_overlap_px(s: &Scene) -> f64 {
    let o: Vec<f64> = s.contacts[0].iter().map(|c| -c.gap).collect();
    mean_finite(&o) / s.pixel_m
}

/// States of the Fig. 2 table: 1/5, 2/5 ... of the loading.
fn table_states(states: usize) -> Vec<usize> {
    (1..=5).map(|k| k * (states - 1) / 5).collect()
}

/// The finite r of the state nearest `state` (the earlier one on a tie): a wide window's
/// value near a state it skipped.
fn near(r: &[f64], state: usize) -> f64 {
    (0..r.len())
        .filter(|&s| r[s].is_finite())
        .min_by_key(|&s| s.abs_diff(state))
        .map_or(f64::NAN, |s| r[s])
}

/// Figs. 2a, 2b and 3: three charts and the table of r at a few strains.
fn paper_figures(ctx: &Context, scenes: &[Scene], f: &FigureRuns) -> anyhow::Result<String> {
    let s = &scenes[FIG2];
    let strain_axes = |title, legend| Axes {
        title,
        x_label: "vertical strain eps_yy (%)",
        y_label: "Pearson r of f_t",
        log_x: false,
        legend,
    };
    let windows: Vec<Curve> = WINDOWS
        .iter()
        .zip(&f.windows)
        .zip(COLOURS)
        .enumerate()
        .map(|(k, ((w, r), c))| {
            let curve = Curve::against_strain(format!("{w}x"), s, &r.r_t, c);
            if k < PAPER_WINDOWS {
                curve
            } else {
                curve.dashed()
            }
        })
        .collect();
    let mut md = draw(
        ctx,
        "cem_windows.png",
        "CEM r_t against strain per strain window (paper Fig. 2a)",
        &strain_axes(
            "CEM r_t, kappa 1000, strain windows (Fig. 2a)",
            SeriesLabelPosition::LowerRight,
        ),
        &windows,
    )?;
    let difference: Vec<f64> = f
        .memory
        .r_t
        .iter()
        .zip(&f.windows[0].r_t)
        .map(|(a, b)| a - b)
        .collect();
    let memory = [
        Curve::against_strain("1x, no memory", s, &f.windows[0].r_t, COLOURS[0]),
        Curve::against_strain("1x, true isotropic memory", s, &f.memory.r_t, COLOURS[1]),
        Curve::against_strain("difference", s, &difference, BLACK).dashed(),
    ];
    md += &draw(
        ctx,
        "cem_memory.png",
        "CEM r_t with and without the isotropic phase's tangential memory (paper Fig. 2b)",
        &strain_axes(
            "CEM r_t, kappa 1000, tangential memory (Fig. 2b)",
            SeriesLabelPosition::MiddleRight,
        ),
        &memory,
    )?;
    let kappa: Vec<Curve> = scenes
        .iter()
        .zip(&f.kappa)
        .zip(COLOURS)
        .map(|((sc, r), c)| Curve::against_strain(kappa_label(sc.kappa), sc, &r.r_t, c))
        .collect();
    md += &draw(
        ctx,
        "cem_kappa.png",
        "CEM r_t against strain for the three kappa (paper Fig. 3)",
        &strain_axes(
            "CEM r_t, window 1x, three kappa (Fig. 3)",
            SeriesLabelPosition::LowerRight,
        ),
        &kappa,
    )?;
    md += &strain_table(scenes, f);
    Ok(md)
}

/// r_t at a few strains, r at the end and r_n over the run, per run, beside the paper's.
fn strain_table(scenes: &[Scene], f: &FigureRuns) -> String {
    let s = &scenes[FIG2];
    let at = table_states(s.strain.len());
    let mut t = String::from("\n| run |");
    for &k in &at {
        let _ = write!(t, " r_t at {:.2} % |", 100.0 * s.strain[k]);
    }
    t += " r_t end | r_n mean (min) | paper |\n|---|";
    t += &"---|".repeat(at.len() + 3);
    t.push('\n');
    let mut rows: Vec<(String, &Run, &str)> = WINDOWS
        .iter()
        .zip(&f.windows)
        .enumerate()
        .map(|(k, (w, r))| {
            let paper = match (w, k < PAPER_WINDOWS) {
                (1, _) => "about 0.9 at large strain (Fig. 3 text)",
                (_, true) => "lower as the window widens (Fig. 2a)",
                _ => "wider than the paper's windows",
            };
            (format!("kappa 1000, {w}x"), r, paper)
        })
        .collect();
    rows.push((
        "kappa 1000, 1x, true memory".into(),
        &f.memory,
        "above 1x until eps_yy about 10 % (Fig. 2b)",
    ));
    for (k, (sc, r)) in scenes.iter().zip(&f.kappa).enumerate() {
        if k != FIG2 {
            let paper = "about 0.9 at large strain; higher kappa better at first (Fig. 3)";
            rows.push((format!("{}, 1x", kappa_label(sc.kappa)), r, paper));
        }
    }
    for (name, r, paper) in rows {
        let _ = write!(t, "| {name} |");
        for &k in &at {
            let _ = write!(t, " {} |", cell(near(&r.r_t, k)));
        }
        let _ = writeln!(
            t,
            " {} | {} ({}) | r_t: {paper}; r_n: 1 |",
            cell(end_mean(&r.r_t)),
            fine(mean_finite(&r.r_n)),
            fine(finite_min(&r.r_n)),
        );
    }
    t += "\nA window wider than the columns' spacing shows r_t at the nearest state it computed.\n";
    t
}

/// Index of a noise level.
fn noise_level(px: f64) -> usize {
    NOISE_PX
        .iter()
        .position(|&v| v == px)
        .expect("a level of NOISE_PX")
}

/// CEM against displacement noise: the chart with the breakdown points and the table.
fn noise_part(
    ctx: &Context,
    scenes: &[Scene],
    noise: &[Vec<(f64, f64)>],
) -> anyhow::Result<String> {
    let x: Vec<f64> = NOISE_PX[1..].to_vec();
    let mut curves = Vec::new();
    let (mut at_t, mut at_n) = (Vec::new(), Vec::new());
    for ((s, r), c) in scenes.iter().zip(noise).zip(COLOURS) {
        let label = kappa_label(s.kappa);
        let y_t = r[1..].iter().map(|v| v.1).collect();
        let y_n = r[1..].iter().map(|v| v.0).collect();
        curves.push(Curve::line(format!("r_t, {label}"), x.clone(), y_t, c));
        curves.push(Curve::line(format!("r_n, {label}"), x.clone(), y_n, c).dashed());
        let (t, n) = breakdown(r);
        at_t.extend(t.filter(|&v| v > 0.0).map(|v| (v, BREAK_RT)));
        at_n.extend(n.filter(|&v| v > 0.0).map(|v| (v, BREAK_RN)));
    }
    let low = noise
        .iter()
        .flatten()
        .flat_map(|v| [v.0, v.1])
        .filter(|v| v.is_finite())
        .fold(0.0, f64::min);
    curves.push(Curve::points(
        format!("breakdown: r_t = {BREAK_RT}"),
        &at_t,
        BLACK,
    ));
    curves.push(Curve::points(
        format!("breakdown: r_n = {BREAK_RN}"),
        &at_n,
        GREY,
    ));
    let e = EXPERIMENT_NOISE_PX;
    curves.push(
        Curve::line(
            format!("experiments' DIC noise {e} px"),
            vec![e, e],
            vec![low, 1.0],
            GREY,
        )
        .dashed(),
    );
    let mut md = draw(
        ctx,
        "cem_noise.png",
        "CEM r_n and r_t at the end of loading against displacement noise, breakdown marked",
        &Axes {
            title: "CEM (incremental f_n) against displacement noise",
            x_label: "noise on each grain displacement, std (px)",
            y_label: "Pearson r at the end of loading",
            log_x: true,
            legend: SeriesLabelPosition::LowerLeft,
        },
        &curves,
    )?;
    md += &noise_table(scenes, noise);
    Ok(md)
}

fn noise_table(scenes: &[Scene], noise: &[Vec<(f64, f64)>]) -> String {
    let shown = [0.0, 0.01, EXPERIMENT_NOISE_PX];
    let mut t = String::from("\n| kappa | mean overlap, state 0 |");
    for v in shown {
        let _ = write!(t, " r_n, r_t at {v} px |");
    }
    t += &format!(
        " r_t < {BREAK_RT} from | r_n < {BREAK_RN} from | breakdown / mean overlap |\n|---|---|"
    );
    t += &"---|".repeat(shown.len() + 3);
    t.push('\n');
    for (s, r) in scenes.iter().zip(noise) {
        let overlap = mean_overlap_px(s);
        let _ = write!(t, "| {} | {} px |", s.kappa, number(overlap));
        for v in shown {
            let (n, tt) = r[noise_level(v)];
            let _ = write!(t, " {}, {} |", cell(n), cell(tt));
        }
        let (bt, bn) = breakdown(r);
        let first = [bt, bn].into_iter().flatten().fold(f64::NAN, f64::min);
        let _ = writeln!(
            t,
            " {} | {} | {} |",
            sigma_cell(bt),
            sigma_cell(bn),
            cell(first / overlap)
        );
    }
    t
}

/// CEM against a wrong tangential stiffness: the chart (a wrong k_n changes no r).
fn stiffness_part(ctx: &Context, scenes: &[Scene], kt: &[Vec<f64>]) -> anyhow::Result<String> {
    let x = KT_FACTORS.to_vec();
    let mut curves: Vec<Curve> = scenes
        .iter()
        .zip(kt)
        .zip(COLOURS)
        .map(|((s, r), c)| Curve::line(kappa_label(s.kappa), x.clone(), r.clone(), c).markers())
        .collect();
    let true_at = true_kt_index();
    let md_kt: Vec<(f64, f64)> = kt.iter().map(|r| (1.0, r[true_at])).collect();
    curves.push(Curve::points("the MD's k_t / k_n", &md_kt, BLACK));
    let at: Vec<(f64, f64)> = kt
        .iter()
        .flat_map(|r| {
            let (low, high) = kt_breakdown(r);
            [low, high].into_iter().flatten().map(|f| (f, BREAK_RT))
        })
        .collect();
    curves.push(Curve::points(
        format!("breakdown: r_t = {BREAK_RT}"),
        &at,
        GREY,
    ));
    draw(
        ctx,
        "cem_kt.png",
        "CEM r_t at the end of loading against a wrong k_t / k_n, breakdown marked",
        &Axes {
            title: "CEM (overlaps, true memory) against a wrong k_t",
            x_label: "k_t / k_n used, relative to the MD's",
            y_label: "Pearson r of f_t at the end of loading",
            log_x: true,
            legend: SeriesLabelPosition::LowerLeft,
        },
        &curves,
    )
}

/// Index of the MD's own k_t in [`KT_FACTORS`].
fn true_kt_index() -> usize {
    KT_FACTORS
        .iter()
        .position(|&f| f == 1.0)
        .expect("KT_FACTORS holds 1")
}

/// The floor of r_t at the smallest window at the end of loading (kappa 1000): the measured
/// value minus a margin, per profile (the quick scene reaches 0.5 % strain, the full 1 %).
fn rt_floor(quick: bool) -> f64 {
    if quick { 0.68 } else { 0.8 }
}

/// The floor of the r_t loss from window 1x to the widest (kappa 1000, end of loading):
/// measured minus a margin, per profile.
fn wide_drop_floor(quick: bool) -> f64 {
    if quick { 0.05 } else { 0.02 }
}

fn checks(ctx: &Context, scenes: &[Scene], st: &Studies) -> Vec<Check> {
    let f = &st.figures;
    let mut c = Vec::new();
    for (s, r) in scenes.iter().zip(&f.kappa) {
        let k = s.kappa;
        c.push(
            Check::required(
                format!("kappa {k}: CEM with overlaps, r_n mean over the states"),
                mean_finite(&r.r_n),
                Limit::AtLeast(RN_OVERLAPS),
            )
            .paper("1 (perfectly retrieved)"),
        );
        c.push(Check::target(
            format!("kappa {k}: CEM with overlaps, r_n at the worst state"),
            finite_min(&r.r_n),
            Limit::AtLeast(RN_OVERLAPS),
        ));
        c.push(Check::target(
            format!(
                "kappa {k}: CEM with overlaps, Pearson r over the states of log(1 - r_n) and \
                 log(MD unbalance) (the shortfall is the MD's damping)"
            ),
            damping_link(&r.r_n, &s.unbalance),
            Limit::AtLeast(DAMPING_LINK),
        ));
        c.push(
            Check::target(
                format!("kappa {k}: CEM r_t, window 1x, end of loading"),
                end_mean(&r.r_t),
                Limit::AtLeast(RT_LARGE_STRAIN),
            )
            .paper("about 0.9 at large strain"),
        );
    }
    let one = end_mean(&f.windows[0].r_t);
    c.push(Check::required(
        "kappa 1000: CEM r_t, window 1x, end of loading (measured minus a margin)",
        one,
        Limit::AtLeast(rt_floor(ctx.quick)),
    ));
    let ends: Vec<f64> = f.windows.iter().map(|r| end_mean(&r.r_t)).collect();
    let least_drop = ends[..PAPER_WINDOWS]
        .windows(2)
        .map(|w| w[0] - w[1])
        .fold(f64::INFINITY, f64::min);
    c.push(
        Check::required(
            "kappa 1000: r_t end of loading, smallest drop from a window to the next (1x to 10x)",
            least_drop,
            Limit::AtLeast(0.0),
        )
        .paper("positive: r_t falls as the window widens (Fig. 2a)"),
    );
    c.push(Check::required(
        format!(
            "kappa 1000: r_t end of loading, window 1x minus {}x",
            WINDOWS[WINDOWS.len() - 1]
        ),
        ends[0] - ends[ends.len() - 1],
        Limit::AtLeast(wide_drop_floor(ctx.quick)),
    ));
    c.push(
        Check::required(
            "kappa 1000: r_t end of loading, true memory minus none",
            end_mean(&f.memory.r_t) - one,
            Limit::AtLeast(0.05),
        )
        .paper("positive until eps_yy about 10 % (Fig. 2b)"),
    );
    for (s, r) in scenes.iter().zip(&st.noise) {
        let k = s.kappa;
        c.push(Check::required(
            format!("kappa {k}: CEM incremental f_n, no noise, r_n end of loading"),
            r[0].0,
            Limit::AtLeast(0.99),
        ));
        c.push(
            Check::target(
                format!("kappa {k}: CEM incremental f_n, experiments' 0.05 px noise, r_n end"),
                r[noise_level(EXPERIMENT_NOISE_PX)].0,
                Limit::AtLeast(BREAK_RN),
            )
            .paper("fails: the error is of the order of the mean force (Section 4.2)"),
        );
    }
    let kt = &st.kt[FIG2];
    let i = true_kt_index();
    let best_wrong = kt
        .iter()
        .enumerate()
        .filter(|&(k, _)| k != i)
        .map(|(_, v)| *v)
        .fold(f64::NEG_INFINITY, f64::max);
    c.push(Check::required(
        "kappa 1000: r_t end, the MD's k_t / k_n minus the best wrong one",
        kt[i] - best_wrong,
        Limit::AtLeast(0.0),
    ));
    let cal = &st.calibration;
    c.push(Check::required(
        "kappa 1000: k_n calibrated from a guess 5x too small (first-cycle peak), relative error",
        cal.first_peak.abs(),
        Limit::AtMost(0.01),
    ));
    c.push(Check::required(
        "kappa 1000: largest change of r_t with k_n guessed 5x too small",
        cal.r_t_change,
        Limit::AtMost(1e-9),
    ));
    c
}

pub fn section(ctx: &Context) -> anyhow::Result<Section> {
    let dirs: Vec<_> = SCENES
        .iter()
        .map(|(name, _)| ctx.scene(name))
        .collect::<anyhow::Result<_>>()?;
    let scenes: Vec<Scene> = dirs
        .par_iter()
        .zip(SCENES.par_iter())
        .map(|(d, (_, kappa))| load(d, *kappa))
        .collect::<anyhow::Result<_>>()?;
    let st = Studies::measure(&scenes)?;
    let mut md = intro(&scenes);
    md += &paper_figures(ctx, &scenes, &st.figures)?;
    md += &figures_text(&scenes, &st.figures);
    md += &damping_text(&scenes, &st.figures);
    md += "\n### Where CEM fails\n\n";
    md += &noise_intro(&scenes[FIG2]);
    md += &noise_part(ctx, &scenes, &st.noise)?;
    md += &noise_text(&scenes, &st.noise);
    md += &stiffness_part(ctx, &scenes, &st.kt)?;
    md += &stiffness_text(&scenes, &st);
    Ok(Section {
        title:
            "2. CEM against MD: strain window, memory, kappa (paper Figs. 2-3), and where it fails"
                .into(),
        markdown: md,
        checks: checks(ctx, &scenes, &st),
        seconds: 0.0,
    })
}

fn intro(scenes: &[Scene]) -> String {
    let s = &scenes[FIG2];
    let states = s.strain.len();
    format!(
        "CEM (`forces::cem`) on the MD ground truth of each case ({} grains, {states} states to \
         eps_yy = {:.2} %, a snapshot every 2e-5 of strain): contacts detected from the truth \
         geometry of each state (gap < 0), the truth's kinematics, the MD's k_n, k_t and mu; \
         normal forces from the overlaps as the paper does on MD, tangential forces \
         incremental with the Coulomb cap. Every state where CEM ran is scored against \
         `truth/contacts.csv` with Pearson's r (eq. 2). \"End of loading\" is the mean over \
         the last {:.0} % of the states. Our copy of the paper is its text without the \
         figures' curves, so the paper's column quotes what the text says of them.\n\n",
        s.grains[0].len(),
        100.0 * s.strain[states - 1],
        100.0 * END_FRACTION
    )
}

fn figures_text(scenes: &[Scene], f: &FigureRuns) -> String {
    let s = &scenes[FIG2];
    let ends: Vec<String> = WINDOWS
        .iter()
        .zip(&f.windows)
        .map(|(w, r)| format!("{} ({w}x)", cell(end_mean(&r.r_t))))
        .collect();
    let kappa: Vec<String> = SCENES
        .iter()
        .zip(&f.kappa)
        .map(|((_, k), r)| format!("{} (kappa {k})", cell(end_mean(&r.r_t))))
        .collect();
    let one = end_mean(&f.windows[0].r_t);
    let reaching: Vec<String> = scenes
        .iter()
        .zip(&f.kappa)
        .map(|(sc, r)| {
            let at = strain_reaching(&sc.strain, &r.r_t, RT_LARGE_STRAIN).map_or_else(
                || format!("not within {:.2} %", 100.0 * sc.strain[sc.strain.len() - 1]),
                |e| format!("eps_yy = {:.2} %", 100.0 * e),
            );
            format!("{at} (kappa {})", sc.kappa)
        })
        .collect();
    format!(
        "\nMeasured: with overlaps r_n is at least {} at every state of every case (the MD's \
         viscous damping, absent from CEM, is the difference: see below). r_t at the end of loading falls \
         as the window widens: {}; the paper's 1x to 10x differ by {} here (the paper \
         reports \"a clear decrease\" without numbers in its text); the loss grows with wider \
         windows. With the true isotropic memory r_t is {} at the end, {} \
         above the run without it: at our strain the memory still matters, as the paper finds \
         up to eps_yy about 10 %. For the three kappa r_t ends at {}. Against the paper's r_t of \
         about 0.9 at large strain: the 1x window's r_t, averaged over {:.2} % of strain, first \
         reaches {RT_LARGE_STRAIN} at {}.\n",
        number(
            f.kappa
                .iter()
                .map(|r| finite_min(&r.r_n))
                .fold(f64::NAN, f64::min)
        ),
        ends.join(", "),
        cell(one - end_mean(&f.windows[PAPER_WINDOWS - 1].r_t)),
        cell(end_mean(&f.memory.r_t)),
        cell(end_mean(&f.memory.r_t) - one),
        kappa.join(", "),
        100.0 * SMOOTH_STATES as f64 * strain_step(s),
        reaching.join(", ")
    )
}

/// Strain between two snapshots of a scene.
fn strain_step(s: &Scene) -> f64 {
    let n = s.strain.len();
    (s.strain[n - 1] - s.strain[0]) / (n - 1).max(1) as f64
}

/// The first strain at which the mean of `r` over the last [`SMOOTH_STATES`] states reaches
/// `level` (states where r is undefined skipped), if any.
fn strain_reaching(strain: &[f64], r: &[f64], level: f64) -> Option<f64> {
    (SMOOTH_STATES..=r.len())
        .find(|&end| mean_finite(&r[end - SMOOTH_STATES..end]) >= level)
        .map(|end| strain[end - 1])
}

/// Where CEM with overlaps falls short, and the evidence that the MD's damping is why.
fn damping_text(scenes: &[Scene], f: &FigureRuns) -> String {
    let mut t = format!(
        "\nCEM with overlaps computes k_n delta; the MD's normal force is k_n delta - c_n v_n, so \
         the two differ by the viscous term, which matters where grains move, i.e. where the \
         MD state is not static. Per case, how many states fall short, the worst state, how far the MD was from static \
         there (mean and largest |F_i| / <fn> of the true forces), and the Pearson r over all \
         states of log(1 - r_n) against log(MD unbalance):\n\n\
         | kappa | states with r_n < {RN_OVERLAPS} | worst state | r_n there | MD unbalance there, \
         mean (max) | states with MD unbalance > 1e-2 | r of log(1 - r_n), log(unbalance) \
         |\n|---|---|---|---|---|---|---|\n",
    );
    for (s, r) in scenes.iter().zip(&f.kappa) {
        let Some(w) = argmin_finite(&r.r_n) else {
            continue;
        };
        let dynamic = s.unbalance.iter().filter(|&&u| u > 1e-2).count();
        let short = r.r_n.iter().filter(|&&v| v < RN_OVERLAPS).count();
        let _ = writeln!(
            t,
            "| {} | {short} | {w} | {} | {} ({}) | {dynamic} of {} | {} |",
            s.kappa,
            number(r.r_n[w]),
            number(s.unbalance[w]),
            number(s.max_unbalance[w]),
            s.unbalance.len(),
            cell(damping_link(&r.r_n, &s.unbalance))
        );
    }
    t.push_str(
        "\nThe MD's dynamic states are the packing's own rearrangements (stick-slip), not a \
         loading too fast: a slower biaxial loading leaves fewer of them but more violent \
         ones (measured at kappa 10000 in docs/STAGES.md, Forces).\n",
    );
    t
}

fn noise_intro(s: &Scene) -> String {
    format!(
        "Displacement noise: Gaussian, of standard deviation sigma in px of the scene's camera \
         ({} m per px), added to each grain's x and y displacement between consecutive \
         pictures (what DIC measures, so the positions random-walk); rotations and the contact \
         network are exact. Normal forces are incremental (delta f_n = -k_n delta u_n, as in \
         experiments, where a measured overlap is noise), and both components start from the \
         true forces of the first state, so without noise CEM is near exact and every loss is \
         the noise's. The experiments' DIC error is 0.01 +- 0.05 px (paper Section 4.1): the \
         0.01 mean is common to all grains, a rigid translation that loads no contact, so the \
         experiments' noise is sigma = {EXPERIMENT_NOISE_PX} px (marked). One seed per level; \
         r at the end of loading. Breakdown: r_t below {BREAK_RT} or r_n below {BREAK_RN}, \
         interpolated between levels.\n\n",
        number(s.pixel_m)
    )
}

fn noise_text(scenes: &[Scene], noise: &[Vec<(f64, f64)>]) -> String {
    let per: Vec<String> = scenes
        .iter()
        .zip(noise)
        .map(|(s, r)| {
            let (t, n) = breakdown(r);
            format!(
                "kappa {}: r_t < {BREAK_RT} from {}, r_n < {BREAK_RN} from {}",
                s.kappa,
                sigma_cell(t),
                sigma_cell(n)
            )
        })
        .collect();
    let (n, t) = noise[FIG2][noise_level(EXPERIMENT_NOISE_PX)];
    format!(
        "\nBreakdown points: {}. At the experiments' {EXPERIMENT_NOISE_PX} px, kappa 1000 \
         ends at r_n = {}, r_t = {}: with today's DIC accuracy CEM forces cannot be trusted, as \
         the paper found on its experiments (Section 4.2). Each increment's error k_n sigma \
         accumulates over the states, so the tolerable noise is a small fraction of the mean \
         overlap: stiffer contacts (higher kappa, smaller overlaps at the same k_n) break down \
         at smaller noise, which is CEM's dependence on contact stiffness.\n\n",
        per.join("; "),
        cell(n),
        cell(t)
    )
}

fn stiffness_text(scenes: &[Scene], st: &Studies) -> String {
    let cal = &st.calibration;
    let i = true_kt_index();
    let per: Vec<String> = scenes
        .iter()
        .zip(&st.kt)
        .map(|(s, r)| {
            let (low, high) = kt_breakdown(r);
            let last = KT_FACTORS[KT_FACTORS.len() - 1];
            let low = low.map_or(format!("not down to {}x", KT_FACTORS[0]), |f| {
                format!("below {}x", number(f))
            });
            let high = high.map_or(format!("not up to {last}x"), |f| {
                format!("above {}x", number(f))
            });
            format!(
                "kappa {}: {} with the MD's, {} at {}x, {} at {last}x; r_t < {BREAK_RT} {low} \
                 and {high}",
                s.kappa,
                cell(r[i]),
                cell(r[0]),
                KT_FACTORS[0],
                cell(r[r.len() - 1]),
            )
        })
        .collect();
    format!(
        "\nContact stiffness guessed wrong. A wrong k_n (with k_t / k_n kept) changes no r: CEM \
         forces are homogeneous of degree 1 in the stiffness (largest change of r_t at any \
         state with k_n guessed 5x too small: {}), and `forces::calibrate` recovers k_n from \
         the machine's pressure: from that guess the first-cycle peak gives k_n with an error \
         of {} %, least squares {} %. A wrong k_t / k_n does change r_t (overlaps, true \
         initial forces, end of loading; the factor is k_t / k_n over the MD's): {}. The ratio \
         is not calibrated by the machine's pressure, so it must come from a contact test.\n",
        number(cal.r_t_change),
        number(100.0 * cal.first_peak),
        number(100.0 * cal.least_squares),
        per.join("; ")
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_strain_reaching_a_level_is_where_the_smoothed_r_gets_there() {
        // r rises by 0.01 per state from 0.5, one state unscored; strain 1e-4 per state
        let n = 200;
        let strain: Vec<f64> = (0..n).map(|k| 1e-4 * k as f64).collect();
        let mut r: Vec<f64> = (0..n).map(|k| 0.5 + 0.01 * k as f64).collect();
        r[60] = f64::NAN;
        // the window of states 16..=65 (state 60 skipped) has mean index 40.1, r 0.901: the
        // first at or above 0.9 (states 15..=64: 39.08, r 0.891)
        let at = strain_reaching(&strain, &r, 0.9).expect("reached");
        assert!((at - strain[65]).abs() < 1e-12, "{at}");
        assert_eq!(strain_reaching(&strain, &r, 3.0), None);
        // too few states for one window
        assert_eq!(strain_reaching(&strain[..10], &r[..10], 0.0), None);
    }

    #[test]
    fn the_damping_link_is_one_when_the_shortfall_is_a_power_of_the_unbalance() {
        // 1 - r_n = 0.01 u^2 at every state, one state unscored (NaN) and one static (u = 0)
        let u = [1e-4, 3e-3, 2e-2, 0.06, 0.5, 0.01, 0.0];
        let mut r: Vec<f64> = u.iter().map(|u| 1.0 - 0.01 * u * u).collect();
        r[5] = f64::NAN;
        assert!((damping_link(&r, &u) - 1.0).abs() < 1e-9);
        // a shortfall that falls as the unbalance grows is the opposite of damping
        let back: Vec<f64> = u.iter().map(|u| 1.0 - 1e-6 / u.max(1e-9)).collect();
        assert!((damping_link(&back, &u) + 1.0).abs() < 1e-9);
        assert_eq!(argmin_finite(&r), Some(4));
    }

    #[test]
    fn crossings_interpolate_in_log_level_and_say_when_there_is_none() {
        // r falls from 1 at 0.001 px to 0 at 0.01 px: 0.5 is crossed at sqrt(1e-5) in log
        let mut r = vec![1.0; NOISE_PX.len()];
        let at = |px: f64| noise_level(px);
        for v in &mut r[at(0.01)..] {
            *v = 0.0;
        }
        let c = crossing(&NOISE_PX, &r, 0.5).unwrap();
        assert!((c / (0.005f64 * 0.01).sqrt() - 1.0).abs() < 1e-9, "{c}");
        assert_eq!(crossing(&NOISE_PX, &[1.0; 10], 0.5), None);
        assert_eq!(crossing(&NOISE_PX, &[0.1; 10], 0.5), Some(0.0));
        // an undefined r counts as broken down
        r[at(0.0005)] = f64::NAN;
        let c = crossing(&NOISE_PX, &r, 0.5).unwrap();
        assert!((c / 0.0005 - 1.0).abs() < 1e-12, "{c}");
    }

    #[test]
    fn the_kt_breakdown_looks_on_both_sides_of_the_true_ratio() {
        // r_t per KT_FACTORS [0.1, 0.2, 0.5, 1, 2, 5, 10]: below 0.5 at 0.1 and from 5 on
        let r = [0.4, 0.6, 0.9, 1.0, 0.8, 0.2, 0.1];
        let (low, high) = kt_breakdown(&r);
        let low = low.unwrap();
        let high = high.unwrap();
        assert!(low > 0.1 && low < 0.2, "{low}");
        assert!(high > 2.0 && high < 5.0, "{high}");
        assert_eq!(kt_breakdown(&[1.0; 7]), (None, None));
    }

    fn grain(x: f64) -> Grain {
        Grain {
            centre: [x, 0.0],
            radius: 1.0,
            theta: 0.1 * x,
        }
    }

    #[test]
    fn noise_goes_on_each_increment_and_leaves_the_first_state_exact() {
        let states: Vec<Vec<Grain>> = (0..201)
            .map(|s| (0..50).map(|g| grain(g as f64 + 1e-3 * s as f64)).collect())
            .collect();
        let sigma = 1e-4;
        let noisy = noisy_grains(&states, sigma, 7);
        assert_eq!(noisy[0], states[0]);
        let mut errors = Vec::new();
        for s in 1..states.len() {
            for g in 0..50 {
                let d = noisy[s][g].centre[0] - noisy[s - 1][g].centre[0];
                errors.push(d - 1e-3);
                assert_eq!(noisy[s][g].theta, states[s][g].theta);
                assert_eq!(noisy[s][g].radius, 1.0);
            }
        }
        let sd = (errors.iter().map(|e| e * e).sum::<f64>() / errors.len() as f64).sqrt();
        assert!((sd / sigma - 1.0).abs() < 0.05, "{sd}");
        assert_eq!(noisy_grains(&states, 0.0, 7), states);
    }

    #[test]
    fn the_end_of_loading_is_the_last_tenth_and_table_states_suit_every_window() {
        let mut r: Vec<f64> = (0..100).map(|k| k as f64).collect();
        r[95] = f64::NAN;
        assert!(
            (end_mean(&r) - (90..100).filter(|&k| k != 95).sum::<usize>() as f64 / 9.0).abs()
                < 1e-12
        );
        assert_eq!(table_states(501), [100, 200, 300, 400, 500]);
        assert_eq!(table_states(251), [50, 100, 150, 200, 250]);
        let wide = [1.0, f64::NAN, f64::NAN, 4.0, f64::NAN];
        assert_eq!(near(&wide, 1), 1.0);
        assert_eq!(near(&wide, 2), 4.0);
        assert_eq!(near(&wide, 4), 4.0);
        assert!(near(&[f64::NAN], 0).is_nan());
    }
}
