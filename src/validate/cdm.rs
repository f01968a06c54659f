//! Report section `cdm`: the CDM half of the paper's Section 3.2 (Figs. 4-6 and 8) measured on
//! grainforce's MD ground truth, our warm starts and selection rule against the paper's zero
//! start, CDM's speed against its accuracy, and where CDM fails (contact-detection error,
//! a wrong friction coefficient).
//!
//! CDM is given what an experiment gives: the frozen geometry of a state, its contact network
//! (the true contacts' points and normals; overlaps are not used, except by the reference start
//! that says so) and the machine's wall stresses. The true forces only score the result:
//! Pearson r of fn and ft (paper eq. 2) and the normalised normal-force error
//! abs(fn - fn_true) / <fn_true> per contact. Every solve keeps its status: a state that did
//! not converge within the section's sweep cap is counted and shown as such, never dropped.
//!
//! States are independent, so the solves of each study run in parallel (rayon); the speed
//! study alone runs its solves one at a time, so that its times are comparable.

use super::{Check, Context, Limit, Section, number};
use crate::contacts::{Perturbed, add_contacts, remove_contacts, remove_loosest_contacts};
use crate::forces::cdm::compatible::{CompatibleOptions, compatible_forces};
use crate::forces::cdm::elastic::{ElasticOptions, elastic_network};
use crate::forces::cdm::ensemble::{Ensemble, sample};
use crate::forces::cdm::overlaps::{
    GeometryNoise, NOISE_DRAWS, OverlapOptions, overlap_forces, rebuild, redraw,
};
use crate::forces::cdm::start::{combine, history};
use crate::forces::cdm::{
    CdmOptions, CdmProblem, CdmResult, CdmStatus, Fixed, FlowRule, HOLD_AT_MOST, HOLD_BEYOND,
    Material, Residuals, Seed, StopCriteria, WallStress, solve,
};
use crate::frame::{Contact, ContactForce, Grain};
use crate::io::tables::{GrainRow, MachineRow, TruthContactRow, read_csv};
use crate::mechanics::{UNBALANCED_MARK, contact_distance_from_equilibrium, mean_normal_force};
use crate::report::plots::{LineChart, Series, empirical_cdf, line_chart};
use crate::score::pearson;
use crate::synth::config::SynthConfig;
use crate::synth::snapshot::StateRow;
use anyhow::Context as _;
use plotters::chart::SeriesLabelPosition;
use rayon::prelude::*;
use serde::de::DeserializeOwned;
use std::collections::{BTreeMap, BTreeSet};
use std::fmt::Write as _;
use std::path::Path;
use std::time::Instant;

/// The three MD cases: scene name and kappa.
const CASES: [(&str, f64); 3] = [
    ("kappa100", 100.0),
    ("kappa1000", 1000.0),
    ("kappa10000", 10000.0),
];

/// The paper (Section 3.2): mean and variance of the normalised normal-force error at a state
/// near isotropic compression, kappa = 100, 1000, 10000.
const PAPER_ERROR: [(f64, f64); 3] = [(0.427, 0.364), (0.264, 0.248), (0.211, 0.208)];

/// Issue 4: a standard NSCD solver (Siconos NSGS, zero start, converged) on the same kind of
/// states: r_n, r_t and mean normalised normal-force error.
const STANDARD: [(f64, f64, f64); 3] = [(0.78, 0.69, 0.30), (0.88, 0.79, 0.23), (0.95, 0.88, 0.17)];

/// Issue 4: a standard NSCD solver (Siconos NSGS) needs 15-40 s per 1852-grain state from
/// zero; the aim is at least 10x faster, so a converged state from zero within this (ms).
const SPEED_TARGET_MS: f64 = 15_000.0 / 10.0;

/// k_t / k_n of the compatible start (grainforce's default, also inside the overlap start).
const DEFAULT_RATIO: f64 = 0.5;

/// Issue 4's target for a start or selection rule that uses no truth: mean error.
const TARGET_ERROR: [f64; 3] = [0.22, 0.15, 0.12];

/// Issue 4: r_n may change by at most this much when +-5 % of the contacts are wrong; the
/// charts mark as breakdown the first perturbation that changes it more.
const RN_TOLERANCE: f64 = 0.02;

const KAPPA_COLOURS: [[u8; 3]; 3] = [[31, 119, 180], [214, 39, 40], [44, 160, 44]];
const BLACK: [u8; 3] = [0, 0, 0];

/// How much the section computes, by profile.
#[derive(Debug, Clone)]
struct Plan {
    /// States of the strain series (evenly spaced over the loading, the first included).
    strain_states: usize,
    /// History starts are measured on states 1..=history_states, each from the previous one.
    history_states: usize,
    /// Percentages of contacts added / removed (Fig. 6).
    percents: Vec<f64>,
    /// Random removals per percentage.
    removal_trials: u64,
    /// mu assumed by CDM over the true mu.
    friction: Vec<f64>,
    /// Random orders per ensemble (the selection rule pools twice as many).
    members: usize,
    /// Timing repeats per setting of the speed study (the median is kept).
    repeats: usize,
    /// CDM settings of the section: the defaults with a sweep cap that fits its budget, the
    /// paper's Coulomb flow rule and no held grains (the starts are compared under the paper's
    /// solver; the rows of [`Start::ZeroAssociated`] use grainforce's default associated flow,
    /// those of the default overlap start its associated flow and held grains).
    options: CdmOptions,
}

impl Plan {
    fn of(quick: bool) -> Plan {
        Plan {
            strain_states: if quick { 10 } else { 12 },
            history_states: 3,
            percents: vec![1.0, 2.0, 5.0, 10.0, 20.0, 30.0],
            removal_trials: 2,
            friction: vec![0.25, 0.5, 0.75, 1.0, 1.5, 2.0, 4.0],
            members: 8,
            repeats: if quick { 3 } else { 1 },
            options: CdmOptions {
                max_sweeps: 60_000,
                stall_sweeps: 10_000,
                flow: FlowRule::Coulomb,
                hold_unbalanced: None,
                ..CdmOptions::default()
            },
        }
    }

    /// The same settings with a shorter stall window, for solves that are expected to stall
    /// (forces fixed at MD values that do not balance the frozen geometry exactly).
    fn patient_less(&self) -> CdmOptions {
        CdmOptions {
            stall_sweeps: 2_000,
            ..self.options
        }
    }
}

// ---------------------------------------------------------------------------------------------
// Ground truth.

/// One state of a ground-truth scene: the frozen geometry and the true network (what CDM is
/// given), the true forces (what scores it) and the machine's walls and stresses.
#[derive(Debug, Clone)]
pub struct TruthState {
    /// Vertical strain since the isotropic state (compression positive).
    pub eps_yy: f64,
    /// Mean per-grain unbalance of the true forces (the MD state is not exactly static).
    pub unbalanced_ratio: f64,
    pub grains: Vec<Grain>,
    pub contacts: Vec<Contact>,
    pub truth: Vec<ContactForce>,
    pub machine: MachineRow,
}

impl TruthState {
    /// The CDM problem of this state on a given contact network (its own, or a perturbed one).
    fn problem<'a>(&'a self, contacts: &'a [Contact], material: Material) -> CdmProblem<'a> {
        CdmProblem {
            grains: &self.grains,
            contacts,
            walls: self.machine.walls(),
            stress: WallStress {
                sigma_xx_pa: self.machine.sigma_xx_pa,
                sigma_yy_pa: self.machine.sigma_yy_pa,
            },
            material,
        }
    }
}

/// One MD case as the section uses it.
struct Case {
    kappa: f64,
    material: Material,
    /// Normal contact stiffness of the MD (N/m per rod), for the overlap reference start.
    k_n: f64,
    states: BTreeMap<usize, TruthState>,
    /// The strain series, in order.
    series: Vec<usize>,
}

impl Case {
    fn state(&self, s: usize) -> &TruthState {
        &self.states[&s]
    }

    fn isotropic(&self) -> &TruthState {
        self.state(0)
    }
}

/// The CDM material of a scene, from the synth TOML it was made with.
fn scene_material(dir: &Path) -> anyhow::Result<(Material, f64)> {
    let cfg = SynthConfig::load(&dir.join("synth.toml"))?;
    let t = &cfg.toml;
    Ok((
        Material {
            density_kg_m3: t.packing.density_kg_m3,
            rod_length_m: t.packing.rod_length_m,
            mu: t.contact.mu,
            mu_wall: t.contact.mu_wall,
        },
        t.contact.k_n_n_per_m,
    ))
}

/// The rows of a per-state CSV (state in the first column, rows sorted by state) whose state
/// is wanted, grouped by state; reading stops after the last wanted state.
pub fn rows_of_states<T: DeserializeOwned>(
    path: &Path,
    wanted: &BTreeSet<usize>,
) -> anyhow::Result<BTreeMap<usize, Vec<T>>> {
    let unreadable = || format!("{}: unreadable; regenerate the scene", path.display());
    let mut rdr = csv::Reader::from_path(path).with_context(unreadable)?;
    let headers = rdr.byte_headers().with_context(unreadable)?.clone();
    let last = wanted.last().copied().unwrap_or(0);
    let mut out: BTreeMap<usize, Vec<T>> = BTreeMap::new();
    let mut record = csv::ByteRecord::new();
    while rdr.read_byte_record(&mut record).with_context(unreadable)? {
        let state: usize = std::str::from_utf8(&record[0])
            .ok()
            .and_then(|s| s.parse().ok())
            .with_context(unreadable)?;
        if state > last {
            break;
        }
        if wanted.contains(&state) {
            let row: T = record
                .deserialize(Some(&headers))
                .with_context(unreadable)?;
            out.entry(state).or_default().push(row);
        }
    }
    Ok(out)
}

/// States `wanted` of the ground-truth experiment in `dir` (machine.csv and truth/).
pub fn load_truth_states(
    dir: &Path,
    wanted: &BTreeSet<usize>,
) -> anyhow::Result<BTreeMap<usize, TruthState>> {
    let rows: Vec<StateRow> = read_csv(&dir.join("truth/states.csv"))?;
    let machine: Vec<MachineRow> = read_csv(&dir.join("machine.csv"))?;
    let mut grains = rows_of_states::<GrainRow>(&dir.join("truth/grains.csv"), wanted)?;
    let mut contacts = rows_of_states::<TruthContactRow>(&dir.join("truth/contacts.csv"), wanted)?;
    let mut out = BTreeMap::new();
    for &s in wanted {
        let (Some(row), Some(m)) = (rows.get(s), machine.get(s)) else {
            anyhow::bail!("{}: no state {s}; regenerate the scene", dir.display());
        };
        let g = grains.remove(&s).unwrap_or_default();
        let c = contacts.remove(&s).unwrap_or_default();
        out.insert(s, truth_state(row, m.clone(), g, c)?);
    }
    Ok(out)
}

fn truth_state(
    row: &StateRow,
    machine: MachineRow,
    mut grains: Vec<GrainRow>,
    contacts: Vec<TruthContactRow>,
) -> anyhow::Result<TruthState> {
    grains.sort_by_key(|g| g.grain);
    let contact = |r: &TruthContactRow| -> anyhow::Result<Contact> {
        Ok(Contact {
            i: r.i,
            j: r.j.parse().map_err(anyhow::Error::msg)?,
            point: [r.x_m, r.y_m],
            normal: [r.nx, r.ny],
            gap: r.gap_m,
        })
    };
    Ok(TruthState {
        eps_yy: row.eps_yy,
        unbalanced_ratio: row.unbalanced_ratio,
        grains: grains
            .iter()
            .map(|g| Grain {
                centre: [g.x_m, g.y_m],
                radius: g.radius_m,
                theta: g.theta_rad,
            })
            .collect(),
        contacts: contacts
            .iter()
            .map(contact)
            .collect::<anyhow::Result<_>>()?,
        truth: contacts
            .iter()
            .map(|r| ContactForce {
                fn_: r.fn_n,
                ft: r.ft_n,
            })
            .collect(),
        machine,
    })
}

/// `n` states evenly spaced over `0..count`, the first and last included.
fn spaced(count: usize, n: usize) -> Vec<usize> {
    if count <= 1 || n <= 1 {
        return vec![0];
    }
    let mut v: Vec<usize> = (0..n).map(|k| k * (count - 1) / (n - 1)).collect();
    v.dedup();
    v
}

fn load_case(ctx: &Context, name: &str, kappa: f64, plan: &Plan) -> anyhow::Result<Case> {
    let dir = ctx.scene(name)?;
    let count = read_csv::<MachineRow>(&dir.join("machine.csv"))?.len();
    let series = spaced(count, plan.strain_states);
    let mut wanted: BTreeSet<usize> = series.iter().copied().collect();
    wanted.extend(0..=plan.history_states.min(count.saturating_sub(1)));
    let (material, k_n) = scene_material(&dir)?;
    Ok(Case {
        kappa,
        material,
        k_n,
        states: load_truth_states(&dir, &wanted)?,
        series,
    })
}

// ---------------------------------------------------------------------------------------------
// Scoring.

/// Agreement of a set of forces with the truth, contact by contact.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ForceScore {
    pub r_n: f64,
    pub r_t: f64,
    /// Mean and variance of abs(fn - fn_true) / <fn_true>.
    pub error_mean: f64,
    pub error_var: f64,
}

/// abs(fn - fn_true) / <fn_true> per contact, <fn_true> over the truth's loaded contacts.
pub fn normalised_errors(forces: &[ContactForce], truth: &[ContactForce]) -> Vec<f64> {
    let mean = mean_normal_force(truth);
    forces
        .iter()
        .zip(truth)
        .map(|(f, t)| (f.fn_ - t.fn_).abs() / mean)
        .collect()
}

/// Pearson r of fn and ft (NaN when undefined) and the normalised error's mean and variance.
pub fn score_forces(forces: &[ContactForce], truth: &[ContactForce]) -> ForceScore {
    let part = |v: &[ContactForce], n: bool| -> Vec<f64> {
        v.iter().map(|f| if n { f.fn_ } else { f.ft }).collect()
    };
    let r = |n: bool| pearson(&part(forces, n), &part(truth, n)).unwrap_or(f64::NAN);
    let e = normalised_errors(forces, truth);
    let count = e.len().max(1) as f64;
    let error_mean = e.iter().sum::<f64>() / count;
    let error_var = e.iter().map(|x| (x - error_mean).powi(2)).sum::<f64>() / count;
    ForceScore {
        r_n: r(true),
        r_t: r(false),
        error_mean,
        error_var,
    }
}

/// The score on the contacts a perturbed network shares with the true one.
fn score_common(forces: &[ContactForce], net: &Perturbed, truth: &[ContactForce]) -> ForceScore {
    let (f, t): (Vec<ContactForce>, Vec<ContactForce>) = forces
        .iter()
        .zip(&net.origin)
        .filter_map(|(f, o)| o.map(|k| (*f, truth[k])))
        .unzip();
    score_forces(&f, &t)
}

// ---------------------------------------------------------------------------------------------
// Solves.

/// One solution of a state (a single solve, or an ensemble's mean), what it cost and how far
/// it is from a static admissible solution.
#[derive(Debug, Clone)]
struct Run {
    forces: Vec<ContactForce>,
    /// Solves that converged, of those made.
    converged: usize,
    solves: usize,
    /// Gauss-Seidel sweeps over all solves.
    sweeps: usize,
    ms: f64,
    residuals: Residuals,
    /// Grains a single solve held in place (`CdmResult::held`), and whether every other grain
    /// then met the criteria; 0 and false for an ensemble.
    held: usize,
    held_converged: bool,
    /// Per contact of a single solve, the larger distance from equilibrium of its grains under
    /// the forces (`equilibrium_cdm` of contacts.csv); empty for an ensemble.
    unbalance: Vec<f64>,
}

impl Run {
    fn of(p: &CdmProblem, r: CdmResult, ms: f64) -> Run {
        Run {
            converged: usize::from(r.status == CdmStatus::Converged),
            solves: 1,
            sweeps: r.sweeps,
            ms,
            residuals: r.residuals,
            held: r.held.len(),
            held_converged: r.status == CdmStatus::Held,
            unbalance: contact_distance_from_equilibrium(p.grains, p.contacts, &r.forces),
            forces: r.forces,
        }
    }

    fn of_ensemble(e: Ensemble, ms: f64) -> Run {
        Run {
            converged: e.converged(),
            solves: e.members.len(),
            sweeps: e.members.iter().map(|m| m.sweeps).sum(),
            ms,
            residuals: e.mean_residuals,
            held: 0,
            held_converged: false,
            unbalance: Vec::new(),
            forces: e.mean,
        }
    }

    /// Whether there is a solution to report: the solve converged, or at least one member of
    /// an ensemble did (their mean is then admissible too).
    fn solved(&self) -> bool {
        self.converged > 0
    }

    /// Whether there are forces to score: a single solve always has them (converged or not,
    /// as its status says); an ensemble only if a member converged.
    fn has_forces(&self) -> bool {
        self.solves == 1 || self.solved()
    }

    fn all_converged(&self) -> bool {
        self.converged == self.solves
    }

    fn status(&self) -> String {
        if self.solves == 1 {
            match (self.all_converged(), self.held, self.held_converged) {
                (true, ..) => "converged".into(),
                (false, 0, _) => "NOT converged".into(),
                (false, n, true) => format!("NOT converged ({n} grains held, the rest converged)"),
                (false, n, false) => format!("NOT converged ({n} grains held)"),
            }
        } else {
            format!("{}/{} converged", self.converged, self.solves)
        }
    }
}

fn timed<T>(f: impl FnOnce() -> T) -> (T, f64) {
    let t = Instant::now();
    let out = f();
    (out, t.elapsed().as_secs_f64() * 1e3)
}

fn solve_run(p: &CdmProblem, seed: &Seed, o: &CdmOptions) -> anyhow::Result<Run> {
    let (r, ms) = timed(|| solve(p, seed, o));
    Ok(Run::of(p, r?, ms))
}

/// The starts compared against the paper's zero start.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Start {
    /// The paper: all forces zero, plain Gauss-Seidel, Coulomb flow rule.
    Zero,
    /// All forces zero, plain Gauss-Seidel, associated flow rule (grainforce's default).
    ZeroAssociated,
    /// Zero start, over-relaxed (omega 1.5).
    ZeroSor,
    /// The elastic network's forces (geometry and wall loads only).
    Elastic,
    /// The elastic network's normal forces, tangential forces zero.
    ElasticNormals,
    /// Elastic start, time steps of 20 sweeps (dynamic relaxation of the frozen packing).
    ElasticSteps,
    /// Mean of random-order solutions from zero.
    EnsembleZero,
    /// Mean of random-order solutions from the elastic network.
    EnsembleElastic,
    /// The admissible forces of least complementary energy (Olsen & Kamrin's selection, solved
    /// exactly) with this k_t / k_n, then CDM from them.
    Compatible(f64),
    /// Reference only: k_n x overlap, the CEM normals of a simulation (pictures cannot give
    /// exact overlaps).
    Overlap,
    /// The overlap start (grainforce's default) on the geometry as pictures measure it at
    /// this pixel (m): every centre and radius moved by its error ([`MeasuredOverlaps::noise`]),
    /// so each gap is off by [`GAP_SIGMA_PX`]; its overlaps shrunk by that noise, the pipeline
    /// told the same error model.
    MeasuredOverlaps(MeasuredOverlaps),
}

/// The measured geometry of [`Start::MeasuredOverlaps`].
#[derive(Debug, Clone, Copy, PartialEq)]
struct MeasuredOverlaps {
    pixel_m: f64,
    /// The gap error shared evenly by centres and radii (the model before detection's split
    /// was measured) instead of [`RADIUS_SIGMA_PX`].
    even: bool,
}

impl MeasuredOverlaps {
    fn noise(self) -> GeometryNoise {
        let gap = GAP_SIGMA_PX * self.pixel_m;
        if self.even {
            GeometryNoise::even(gap)
        } else {
            GeometryNoise::split(gap, RADIUS_SIGMA_PX * self.pixel_m)
                .expect("the radius error is below the gap error")
        }
    }
}

/// The gap uncertainty the pipeline assumes (`cdm.gap_sigma_px`; detection measured 0.061 px
/// on the rendered pictures, section 4).
const GAP_SIGMA_PX: f64 = 0.07;
/// The radius error the pipeline assumes (`cdm.radius_sigma_px`): detection's radius error on
/// the rendered pictures has a mean magnitude of 0.017 px (section 4), an RMS of 0.021 px if
/// it is normal; each centre coordinate takes the rest of the gap error, 0.045 px (0.037 px
/// measured).
const RADIUS_SIGMA_PX: f64 = 0.021;
/// Pixel of the rendered pictures of section 4 (config/validation/pixels_kappa1000.toml).
const RENDERED_PIXEL_M: f64 = 1.5e-4;
/// Pixel of the real set-up at 80 Mpixel (the MD scenes' camera).
const CAMPAIGN_PIXEL_M: f64 = 5.6e-5;
/// The overlap start at the rendered pictures' gap error: the row that competes, and the one
/// studied on wrong networks.
const MEASURED_DEFAULT: Start = Start::MeasuredOverlaps(MeasuredOverlaps {
    pixel_m: RENDERED_PIXEL_M,
    even: false,
});
/// Seed of the measured geometry of [`Start::MeasuredOverlaps`].
const MEASURED_SEED: u64 = 7;

impl Start {
    const TABLE: [Start; 15] = [
        Start::Zero,
        Start::ZeroAssociated,
        Start::ZeroSor,
        Start::Elastic,
        Start::ElasticNormals,
        Start::ElasticSteps,
        Start::EnsembleZero,
        Start::EnsembleElastic,
        Start::Compatible(DEFAULT_RATIO),
        Start::Compatible(0.25),
        Start::Compatible(1.0),
        Start::Overlap,
        MEASURED_DEFAULT,
        Start::MeasuredOverlaps(MeasuredOverlaps {
            pixel_m: RENDERED_PIXEL_M,
            even: true,
        }),
        Start::MeasuredOverlaps(MeasuredOverlaps {
            pixel_m: CAMPAIGN_PIXEL_M,
            even: false,
        }),
    ];

    fn label(self) -> String {
        match self {
            Start::Zero => "zero (paper), Gauss-Seidel".into(),
            Start::ZeroAssociated => "zero, associated flow (default flow)".into(),
            Start::ZeroSor => "zero, over-relaxed 1.5".into(),
            Start::Elastic => "elastic network".into(),
            Start::ElasticNormals => "elastic normals, ft = 0".into(),
            Start::ElasticSteps => "elastic network, 20-sweep steps".into(),
            Start::EnsembleZero => "mean of random orders from zero".into(),
            Start::EnsembleElastic => "mean of random orders from elastic".into(),
            Start::Compatible(r) if r == DEFAULT_RATIO => {
                "least complementary energy (compatible)".into()
            }
            Start::Compatible(r) => format!("compatible, k_t/k_n {}", number(r)),
            Start::Overlap => "reference: k_n x overlap (needs exact overlaps)".into(),
            Start::MeasuredOverlaps(m) => format!(
                "measured overlaps (default), gaps off by {} um ({} px at {} mm pixels){}",
                number(m.noise().gap_m() * 1e6),
                number(GAP_SIGMA_PX),
                number(m.pixel_m * 1e3),
                if m.even {
                    ", shared evenly by centres and radii"
                } else {
                    ""
                }
            ),
        }
    }

    /// Solve a problem on any network from this start: zero (either flow rule), compatible or
    /// measured overlaps only (the other starts are studied on the true network, [`Start::run`]).
    fn solve_network(self, p: &CdmProblem, o: &CdmOptions) -> anyhow::Result<Run> {
        match self {
            Start::ZeroAssociated => solve_run(
                p,
                &Seed::zero(p.contacts.len()),
                &CdmOptions {
                    flow: FlowRule::Associated,
                    ..*o
                },
            ),
            Start::Compatible(ratio) => timed_with(
                || {
                    let c = CompatibleOptions {
                        tangential_ratio: ratio,
                        ..CompatibleOptions::default()
                    };
                    Ok(compatible_forces(p, &c)?.forces)
                },
                |forces| {
                    let seed = Seed {
                        forces,
                        fixed: Fixed::Nothing,
                    };
                    solve_run(p, &seed, o)
                },
            ),
            Start::MeasuredOverlaps(m) => {
                let (grains, contacts) = measured(p, m.noise(), MEASURED_SEED);
                let p = CdmProblem {
                    grains: &grains,
                    contacts: &contacts,
                    ..*p
                };
                let options = OverlapOptions {
                    compatible: CompatibleOptions::default(),
                    noise: m.noise(),
                    noise_draws: NOISE_DRAWS,
                    seed: MEASURED_SEED + 1,
                    beta: None,
                };
                // the default start is finished as grainforce finishes it: under the
                // associated flow (on a network without a static admissible set the two laws
                // end apart), holding the grains a failed solve leaves unbalanced
                let o = CdmOptions {
                    flow: FlowRule::Associated,
                    hold_unbalanced: CdmOptions::default().hold_unbalanced,
                    ..*o
                };
                timed_with(
                    || Ok(overlap_forces(&p, &options)?.forces),
                    |forces| {
                        let seed = Seed {
                            forces,
                            fixed: Fixed::Nothing,
                        };
                        solve_run(&p, &seed, &o)
                    },
                )
            }
            _ => solve_run(p, &Seed::zero(p.contacts.len()), o),
        }
    }

    /// Whether the start needs something pictures cannot give.
    fn uses_truth(self) -> bool {
        self == Start::Overlap
    }

    /// Whether the row competes for the best start without truth: not the truth reference,
    /// nor the k_t / k_n sensitivity rows (picking their ratio by its score would tune on truth).
    fn competes(self) -> bool {
        match self {
            Start::Compatible(r) => r == DEFAULT_RATIO,
            // the finer camera's row is a sensitivity: its gap error in pixels is assumed, not
            // measured at that pixel
            Start::MeasuredOverlaps(_) => self == MEASURED_DEFAULT,
            s => !s.uses_truth(),
        }
    }

    fn run(self, case: &Case, s: &TruthState, plan: &Plan) -> anyhow::Result<Run> {
        let p = s.problem(&s.contacts, case.material);
        let o = &plan.options;
        let sor = CdmOptions {
            relaxation: 1.5,
            ..*o
        };
        let free = |forces| Seed {
            forces,
            fixed: Fixed::Nothing,
        };
        let elastic = || -> anyhow::Result<Vec<ContactForce>> {
            Ok(elastic_network(&p, &ElasticOptions::default())?.forces)
        };
        let zero = Seed::zero(s.contacts.len());
        match self {
            Start::Zero => solve_run(&p, &zero, o),
            Start::ZeroAssociated => self.solve_network(&p, o),
            Start::ZeroSor => solve_run(&p, &zero, &sor),
            Start::Elastic => timed_with(elastic, |f| solve_run(&p, &free(f), o)),
            Start::ElasticNormals => timed_with(elastic, |f| {
                solve_run(&p, &free(combine(&f, &zero.forces)), o)
            }),
            Start::ElasticSteps => timed_with(elastic, |f| {
                let steps = CdmOptions {
                    sweeps_per_step: 20,
                    ..*o
                };
                solve_run(&p, &free(f), &steps)
            }),
            Start::EnsembleZero => {
                let (e, ms) = timed(|| sample(&p, &zero, &sor, plan.members, 1));
                Ok(Run::of_ensemble(e?, ms))
            }
            Start::EnsembleElastic => timed_with(elastic, |f| {
                let (e, ms) = timed(|| sample(&p, &free(f), &sor, plan.members, 1));
                Ok(Run::of_ensemble(e?, ms))
            }),
            Start::Compatible(_) => self.solve_network(&p, o),
            Start::Overlap => {
                let f = s
                    .contacts
                    .iter()
                    .map(|c| ContactForce {
                        fn_: case.k_n * (-c.gap).max(0.0),
                        ft: 0.0,
                    })
                    .collect();
                solve_run(&p, &free(f), o)
            }
            Start::MeasuredOverlaps(_) => self.solve_network(&p, o),
        }
    }
}

/// A network on its geometry as pictures measure it: centres and radii moved by their errors,
/// every contact rebuilt from them (normals, points and gaps move).
fn measured(p: &CdmProblem, noise: GeometryNoise, seed: u64) -> (Vec<Grain>, Vec<Contact>) {
    let grains = redraw(p.grains, noise, seed);
    let contacts = rebuild(p.contacts, &grains, &p.walls);
    (grains, contacts)
}

/// A run whose start is computed first (its time counted in the run's).
fn timed_with<S>(
    start: impl FnOnce() -> anyhow::Result<S>,
    run: impl FnOnce(S) -> anyhow::Result<Run>,
) -> anyhow::Result<Run> {
    let (s, ms) = timed(start);
    let mut r = run(s?)?;
    r.ms += ms;
    Ok(r)
}

// ---------------------------------------------------------------------------------------------
// The studies.

/// Fig. 4 and 5a: per case and series state, the zero start and the elastic start.
struct StrainSeries {
    /// Per case, per series state: (zero, elastic).
    runs: Vec<Vec<(Run, Run)>>,
    /// Per case, per series state: zero start, associated flow.
    associated: Vec<Vec<Run>>,
}

fn strain_series(cases: &[Case], plan: &Plan) -> anyhow::Result<StrainSeries> {
    let runs = cases
        .par_iter()
        .map(|c| {
            c.series
                .par_iter()
                .map(|&s| {
                    let st = c.state(s);
                    Ok((
                        (
                            Start::Zero.run(c, st, plan)?,
                            Start::Elastic.run(c, st, plan)?,
                        ),
                        Start::ZeroAssociated.run(c, st, plan)?,
                    ))
                })
                .collect::<anyhow::Result<Vec<_>>>()
        })
        .collect::<anyhow::Result<Vec<Vec<_>>>>()?;
    let (runs, associated) = runs.into_iter().map(|c| c.into_iter().unzip()).unzip();
    Ok(StrainSeries { runs, associated })
}

/// Fig. 5b: per series state of one case, fn fixed at the truth (ft solved) and the reverse.
fn fixed_forces(case: &Case, plan: &Plan) -> anyhow::Result<Vec<(Run, Run)>> {
    let o = plan.patient_less();
    case.series
        .par_iter()
        .map(|&s| {
            let st = case.state(s);
            let p = st.problem(&st.contacts, case.material);
            let part = |keep_normal: bool| Seed {
                forces: st
                    .truth
                    .iter()
                    .map(|f| ContactForce {
                        fn_: if keep_normal { f.fn_ } else { 0.0 },
                        ft: if keep_normal { 0.0 } else { f.ft },
                    })
                    .collect(),
                fixed: if keep_normal {
                    Fixed::Normal
                } else {
                    Fixed::Tangential
                },
            };
            Ok((
                solve_run(&p, &part(true), &o)?,
                solve_run(&p, &part(false), &o)?,
            ))
        })
        .collect()
}

/// How a network was made wrong.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Wrong {
    /// The nearest non-contacts added (a larger detection threshold).
    Added,
    /// The loosest contacts removed (a smaller detection threshold): the paper's procedure.
    Loosest,
    /// Random contacts removed, this trial's seed.
    Random(u64),
}

/// One perturbed network of a case's isotropic state and CDM's solution on it.
struct Perturbation {
    /// Signed percentage: positive added, negative removed.
    percent: f64,
    wrong: Wrong,
    /// Zero (the paper's) or the compatible start.
    start: Start,
    net: Perturbed,
    run: Run,
    score: ForceScore,
}

/// Fig. 6: the isotropic state with contacts added or removed (by threshold, and at random
/// over several trials), solved from zero; by threshold also from the compatible start.
fn perturbations(case: &Case, plan: &Plan) -> anyhow::Result<Vec<Perturbation>> {
    let st = case.isotropic();
    let walls = st.machine.walls();
    let mut jobs: Vec<(f64, Wrong, Start)> = Vec::new();
    for &p in &plan.percents {
        for start in [
            Start::Zero,
            Start::ZeroAssociated,
            Start::Compatible(DEFAULT_RATIO),
            MEASURED_DEFAULT,
        ] {
            jobs.push((p, Wrong::Added, start));
            jobs.push((-p, Wrong::Loosest, start));
        }
        for start in [Start::Zero, MEASURED_DEFAULT] {
            jobs.extend((0..plan.removal_trials).map(|t| (-p, Wrong::Random(t), start)));
        }
    }
    jobs.par_iter()
        .map(|&(percent, wrong, start)| {
            let net = match wrong {
                Wrong::Added => add_contacts(&st.grains, &walls, &st.contacts, percent)?,
                Wrong::Loosest => remove_loosest_contacts(&st.contacts, -percent)?,
                Wrong::Random(seed) => remove_contacts(&st.contacts, -percent, seed)?,
            };
            let p = st.problem(&net.contacts, case.material);
            let run = start.solve_network(&p, &plan.options)?;
            let score = score_common(&run.forces, &net, &st.truth);
            Ok(Perturbation {
                percent,
                wrong,
                start,
                net,
                run,
                score,
            })
        })
        .collect()
}

/// Item 4: each start of [`Start::TABLE`] on a case's isotropic state.
fn start_table(case: &Case, plan: &Plan) -> anyhow::Result<Vec<Run>> {
    Start::TABLE
        .par_iter()
        .map(|s| s.run(case, case.isotropic(), plan))
        .collect()
}

/// History starts on states 1..=n, each from the previous state's zero-start solution,
/// against the zero start on the same states: (zero runs, history runs).
fn history_runs(case: &Case, plan: &Plan) -> anyhow::Result<(Vec<Run>, Vec<Run>)> {
    let n = plan.history_states.min(case.states.len().saturating_sub(1));
    let zero: Vec<Run> = (0..=n)
        .into_par_iter()
        .map(|s| Start::Zero.run(case, case.state(s), plan))
        .collect::<anyhow::Result<_>>()?;
    let hist: Vec<Run> = (1..=n)
        .into_par_iter()
        .map(|s| {
            let (prev, st) = (case.state(s - 1), case.state(s));
            let forces = history(&prev.contacts, &zero[s - 1].forces, &st.contacts);
            let seed = Seed {
                forces,
                fixed: Fixed::Nothing,
            };
            solve_run(
                &st.problem(&st.contacts, case.material),
                &seed,
                &plan.options,
            )
        })
        .collect::<anyhow::Result<_>>()?;
    Ok((zero[1..].to_vec(), hist))
}

/// Item 6: the isotropic state solved from zero with mu scaled by each factor.
fn friction_runs(case: &Case, plan: &Plan) -> anyhow::Result<Vec<(Run, ForceScore)>> {
    let st = case.isotropic();
    plan.friction
        .par_iter()
        .map(|&k| {
            let m = Material {
                mu: k * case.material.mu,
                ..case.material
            };
            let p = st.problem(&st.contacts, m);
            let run = solve_run(&p, &Seed::zero(st.contacts.len()), &plan.options)?;
            let score = score_forces(&run.forces, &st.truth);
            Ok((run, score))
        })
        .collect()
}

/// A setting of the speed study.
struct Setting {
    family: &'static str,
    label: String,
    start: Start,
    options: CdmOptions,
    default: bool,
}

/// Item 5: tolerance, sweep cap and start, each varied about the default.
fn speed_settings(base: &CdmOptions) -> Vec<Setting> {
    let d = StopCriteria::default();
    let mut out = Vec::new();
    for f in [100.0, 10.0, 1.0, 0.1] {
        out.push(Setting {
            family: "tolerance",
            label: format!("tolerances x {}", number(f)),
            start: Start::ZeroAssociated,
            options: CdmOptions {
                stop: StopCriteria {
                    impulse: d.impulse * f,
                    equilibrium: d.equilibrium * f,
                    load: (d.load * f).min(0.5),
                },
                ..*base
            },
            default: f == 1.0,
        });
    }
    for cap in [30, 100, 300, 1000, 3000] {
        out.push(Setting {
            family: "sweep cap",
            label: format!("at most {cap} sweeps"),
            start: Start::ZeroAssociated,
            options: CdmOptions {
                max_sweeps: cap,
                ..*base
            },
            default: false,
        });
    }
    for start in [
        Start::Zero,
        Start::ZeroSor,
        Start::Elastic,
        Start::ElasticSteps,
        Start::Compatible(DEFAULT_RATIO),
    ] {
        out.push(Setting {
            family: "start",
            label: start.label(),
            start,
            options: *base,
            default: false,
        });
    }
    out
}

/// One point of the speed study: median wall time over the repeats, and the run.
struct SpeedPoint {
    setting: Setting,
    ms: f64,
    run: Run,
    score: ForceScore,
}

/// The speed study on one state, solves one at a time.
fn speed_study(case: &Case, plan: &Plan) -> anyhow::Result<Vec<SpeedPoint>> {
    let st = case.isotropic();
    speed_settings(&plan.options)
        .into_iter()
        .map(|setting| {
            let p = Plan {
                options: setting.options,
                ..plan.clone()
            };
            let runs = (0..plan.repeats.max(1))
                .map(|_| setting.start.run(case, st, &p))
                .collect::<anyhow::Result<Vec<Run>>>()?;
            let mut times: Vec<f64> = runs.iter().map(|r| r.ms).collect();
            times.sort_by(f64::total_cmp);
            let run = runs.into_iter().next().expect("at least one repeat");
            Ok(SpeedPoint {
                ms: times[times.len() / 2],
                score: score_forces(&run.forces, &st.truth),
                setting,
                run,
            })
        })
        .collect()
}

// ---------------------------------------------------------------------------------------------
// Figures.

fn series<'a>(
    label: impl Into<String>,
    x: &'a [f64],
    y: &'a [f64],
    colour: [u8; 3],
    dashed: bool,
    markers: bool,
) -> Series<'a> {
    Series {
        label: label.into(),
        x,
        y,
        colour,
        width: 2,
        dashed,
        markers,
    }
}

/// A chart with the usual settings (linear axes, fitted range, legend lower left).
fn chart<'a>(title: &'a str, x_label: &'a str, y_label: &'a str) -> LineChart<'a> {
    LineChart {
        title,
        x_label,
        y_label,
        series: Vec::new(),
        y_range: None,
        log_x: false,
        log_y: false,
        legend: SeriesLabelPosition::LowerLeft,
    }
}

/// Draw a chart into the report's figures; the markdown that shows it.
fn draw(ctx: &Context, file: &str, caption: &str, c: &LineChart) -> anyhow::Result<String> {
    let (path, md) = ctx.figure(file, caption)?;
    line_chart(&path, c)?;
    Ok(md)
}

/// Values of one kind per run.
fn column(runs: &[&Run], truth: &[&TruthState], f: impl Fn(&ForceScore) -> f64) -> Vec<f64> {
    runs.iter()
        .zip(truth)
        .map(|(r, t)| f(&score_forces(&r.forces, &t.truth)))
        .collect()
}

/// Fig. 4a (r_n against strain, three kappa, zero and elastic starts) and 5a (r_t too).
fn strain_figure(ctx: &Context, cases: &[Case], ss: &StrainSeries) -> anyhow::Result<String> {
    let mut data = Vec::new();
    for (c, runs) in cases.iter().zip(&ss.runs) {
        let truth: Vec<&TruthState> = c.series.iter().map(|&s| c.state(s)).collect();
        let eps: Vec<f64> = truth.iter().map(|t| 100.0 * t.eps_yy).collect();
        let zero: Vec<&Run> = runs.iter().map(|r| &r.0).collect();
        let elastic: Vec<&Run> = runs.iter().map(|r| &r.1).collect();
        data.push((
            eps,
            column(&zero, &truth, |s| s.r_n),
            column(&elastic, &truth, |s| s.r_n),
            column(&zero, &truth, |s| s.r_t),
        ));
    }
    let mut c = chart(
        "CDM: r_n against strain (paper Fig. 4a); r_t thin",
        "vertical strain (%)",
        "Pearson r",
    );
    for (k, (case, d)) in cases.iter().zip(&data).enumerate() {
        let col = KAPPA_COLOURS[k];
        let kappa = number(case.kappa);
        c.series.push(series(
            format!("r_n zero start, kappa {kappa}"),
            &d.0,
            &d.1,
            col,
            false,
            true,
        ));
        c.series.push(series(
            format!("r_n elastic start, kappa {kappa}"),
            &d.0,
            &d.2,
            col,
            true,
            false,
        ));
        c.series.push(Series {
            width: 1,
            ..series(
                format!("r_t zero start, kappa {kappa}"),
                &d.0,
                &d.3,
                col,
                true,
                true,
            )
        });
    }
    draw(
        ctx,
        "cdm_rn_strain.png",
        "CDM r_n against strain, three kappa",
        &c,
    )
}

/// A chart of two CDFs per case (solid and dashed, in the case's colour).
struct CdfFigure<'a> {
    file: &'a str,
    caption: &'a str,
    title: &'a str,
    x_label: &'a str,
    y_label: &'a str,
    /// Legend of the solid and the dashed curve, before ", kappa K".
    labels: [&'a str; 2],
}

fn cdf_figure(
    ctx: &Context,
    cases: &[Case],
    f: &CdfFigure,
    values: &[[Vec<f64>; 2]],
) -> anyhow::Result<String> {
    let cdfs: Vec<[(Vec<f64>, Vec<f64>); 2]> = values
        .iter()
        .map(|[a, b]| [empirical_cdf(a), empirical_cdf(b)])
        .collect();
    let mut c = chart(f.title, f.x_label, f.y_label);
    c.legend = SeriesLabelPosition::LowerRight;
    for (k, (case, d)) in cases.iter().zip(&cdfs).enumerate() {
        let kappa = number(case.kappa);
        for (dashed, (label, cdf)) in [false, true].into_iter().zip(f.labels.iter().zip(d)) {
            c.series.push(series(
                format!("{label}, kappa {kappa}"),
                &cdf.0,
                &cdf.1,
                KAPPA_COLOURS[k],
                dashed,
                false,
            ));
        }
    }
    draw(ctx, f.file, f.caption, &c)
}

/// Fig. 4b: the CDF of the normalised normal-force error at the isotropic state.
fn error_cdf_figure(ctx: &Context, cases: &[Case], ss: &StrainSeries) -> anyhow::Result<String> {
    let values: Vec<[Vec<f64>; 2]> = cases
        .iter()
        .zip(&ss.runs)
        .map(|(c, runs)| {
            let t = &c.isotropic().truth;
            [
                normalised_errors(&runs[0].0.forces, t),
                normalised_errors(&runs[0].1.forces, t),
            ]
        })
        .collect();
    let f = CdfFigure {
        file: "cdm_error_cdf.png",
        caption: "CDF of the normalised normal-force error",
        title: "CDF of abs(fn - fn_true) / <fn_true>, isotropic state (paper Fig. 4b)",
        x_label: "normalised normal-force error",
        y_label: "P(error <= x)",
        labels: ["zero start", "elastic start"],
    };
    cdf_figure(ctx, cases, &f, &values)
}

/// Fig. 5: r_n, r_t from zero, r_t with fn fixed at the truth, r_n with ft fixed.
fn fixed_figure(
    ctx: &Context,
    case: &Case,
    zero: &[(Run, Run)],
    fixed: &[(Run, Run)],
) -> anyhow::Result<String> {
    let truth: Vec<&TruthState> = case.series.iter().map(|&s| case.state(s)).collect();
    let eps: Vec<f64> = truth.iter().map(|t| 100.0 * t.eps_yy).collect();
    let z: Vec<&Run> = zero.iter().map(|r| &r.0).collect();
    let fn_fixed: Vec<&Run> = fixed.iter().map(|r| &r.0).collect();
    let ft_fixed: Vec<&Run> = fixed.iter().map(|r| &r.1).collect();
    let ys = [
        column(&z, &truth, |s| s.r_n),
        column(&z, &truth, |s| s.r_t),
        column(&fn_fixed, &truth, |s| s.r_t),
        column(&ft_fixed, &truth, |s| s.r_n),
    ];
    let title = format!(
        "CDM, kappa {}: zero start and truth-fixed parts (paper Fig. 5)",
        number(case.kappa)
    );
    let mut c = chart(&title, "vertical strain (%)", "Pearson r");
    let labels = [
        ("r_n, zero start", KAPPA_COLOURS[0], false),
        ("r_t, zero start", KAPPA_COLOURS[1], false),
        ("r_t, fn fixed at truth", KAPPA_COLOURS[1], true),
        ("r_n, ft fixed at truth", KAPPA_COLOURS[0], true),
    ];
    for ((label, col, dashed), y) in labels.into_iter().zip(&ys) {
        c.series.push(series(label, &eps, y, col, dashed, true));
    }
    draw(
        ctx,
        "cdm_fixed.png",
        "CDM r_n, r_t from zero and with one part fixed at the truth",
        &c,
    )
}

/// The r_n of each perturbation percentage (trials averaged) from one start, signed x, the
/// unperturbed network at 0: by threshold (added and loosest removed) or at random (removed).
fn perturbation_curve(
    p: &[Perturbation],
    r_n0: f64,
    random: bool,
    start: Start,
) -> (Vec<f64>, Vec<f64>) {
    let mut by: BTreeMap<i64, Vec<f64>> = BTreeMap::new();
    for q in p
        .iter()
        .filter(|q| matches!(q.wrong, Wrong::Random(_)) == random && q.start == start)
    {
        by.entry((q.percent * 100.0).round() as i64)
            .or_default()
            .push(q.score.r_n);
    }
    by.entry(0).or_default().push(r_n0);
    by.into_iter()
        .map(|(k, v)| (k as f64 / 100.0, v.iter().sum::<f64>() / v.len() as f64))
        .unzip()
}

/// The first x on each side of `centre` (nearest first) whose y differs from `y0` by more
/// than [`RN_TOLERANCE`]: the breakdown points, as (x, y) pairs, above `centre` first.
fn breakdowns(x: &[f64], y: &[f64], centre: f64, y0: f64) -> Vec<(f64, f64)> {
    let mut order: Vec<usize> = (0..x.len()).collect();
    order.sort_by(|&a, &b| (x[a] - centre).abs().total_cmp(&(x[b] - centre).abs()));
    let first = |above: bool| {
        order
            .iter()
            .copied()
            .filter(|&k| if above { x[k] > centre } else { x[k] < centre })
            .find(|&k| (y[k] - y0).abs() > RN_TOLERANCE)
            .map(|k| (x[k], y[k]))
    };
    [first(true), first(false)].into_iter().flatten().collect()
}

/// Points as one marker-only series: a gap (NaN) after each, so no line joins them.
fn markers(points: impl Iterator<Item = (f64, f64)>) -> (Vec<f64>, Vec<f64>) {
    points.flat_map(|p| [p, (f64::NAN, f64::NAN)]).unzip()
}

/// The breakdown points of a chart, in black.
fn push_breakdowns<'a>(c: &mut LineChart<'a>, marks: &'a (Vec<f64>, Vec<f64>)) {
    c.series.push(series(
        format!("breakdown: r_n changed by > {RN_TOLERANCE}"),
        &marks.0,
        &marks.1,
        BLACK,
        false,
        true,
    ));
}

/// One curve: signed percentages and r_n.
type Curve = (Vec<f64>, Vec<f64>);

/// One Fig. 6 curve of a case: how the network was made wrong, from which start, and r_n on
/// the true network from that start.
struct WrongCurve {
    label: &'static str,
    start: Start,
    random: bool,
    curve: Curve,
    r_n0: f64,
    /// Drawn dashed and without markers, to tell the curves of one kappa apart.
    dashed: bool,
    markers: bool,
}

impl WrongCurve {
    fn breakdowns(&self) -> Vec<(f64, f64)> {
        breakdowns(&self.curve.0, &self.curve.1, 0.0, self.r_n0)
    }
}

/// Fig. 6 with item 6's breakdown points: r_n against the signed percentage of wrong contacts.
fn perturbation_figure(
    ctx: &Context,
    cases: &[Case],
    curves: &[Vec<WrongCurve>],
) -> anyhow::Result<String> {
    let marks = markers(curves.iter().flatten().flat_map(WrongCurve::breakdowns));
    let mut c = chart(
        "CDM r_n against wrong contacts (paper Fig. 6): removed < 0 < added",
        "contacts added (+) or removed (-), % of the true network",
        "Pearson r_n on the common contacts",
    );
    for (k, (case, rows)) in cases.iter().zip(curves).enumerate() {
        for w in rows {
            c.series.push(series(
                format!("{}, kappa {}", w.label, number(case.kappa)),
                &w.curve.0,
                &w.curve.1,
                KAPPA_COLOURS[k],
                w.dashed,
                w.markers,
            ));
        }
    }
    push_breakdowns(&mut c, &marks);
    draw(
        ctx,
        "cdm_contacts.png",
        "CDM r_n against the percentage of added and removed contacts, breakdown marked",
        &c,
    )
}

/// fn / <fn> of the added contacts of a perturbation (and of the original ones, for scale).
fn added_strength(p: &Perturbation) -> (Vec<f64>, Vec<f64>) {
    let mean = mean_normal_force(&p.run.forces);
    let (mut added, mut kept) = (Vec::new(), Vec::new());
    for (f, o) in p.run.forces.iter().zip(&p.net.origin) {
        let v = f.fn_ / mean;
        if o.is_some() {
            kept.push(v);
        } else {
            added.push(v);
        }
    }
    (added, kept)
}

/// Fig. 8: CDF of the normal force carried by the added contacts at +10 %.
fn strength_figure(
    ctx: &Context,
    cases: &[Case],
    strengths: &[(Vec<f64>, Vec<f64>)],
) -> anyhow::Result<String> {
    let values: Vec<[Vec<f64>; 2]> = strengths
        .iter()
        .map(|(a, k)| [a.clone(), k.clone()])
        .collect();
    let f = CdfFigure {
        file: "cdm_added_strength.png",
        caption: "CDF of the normal force carried by the added contacts",
        title: "CDF of fn / <fn> on the added contacts, +10 % contacts (paper Fig. 8)",
        x_label: "fn / <fn>",
        y_label: "P(fn / <fn> <= x)",
        labels: ["added contacts", "true contacts"],
    };
    cdf_figure(ctx, cases, &f, &values)
}

/// Item 5: wall time against error, one curve per family, the default marked.
fn speed_figure(ctx: &Context, case: &Case, points: &[SpeedPoint]) -> anyhow::Result<String> {
    let fams = ["tolerance", "sweep cap", "start"];
    let data: Vec<(Vec<f64>, Vec<f64>)> = fams
        .iter()
        .map(|f| {
            let pts = points
                .iter()
                .filter(|p| p.setting.family == *f)
                .map(|p| (p.ms, p.score.error_mean));
            // The starts are separate settings, not a curve: points only.
            if *f == "start" {
                markers(pts)
            } else {
                pts.unzip()
            }
        })
        .collect();
    let (dx, dy): (Vec<f64>, Vec<f64>) = points
        .iter()
        .filter(|p| p.setting.default)
        .map(|p| (p.ms, p.score.error_mean))
        .unzip();
    let title = format!(
        "CDM speed against accuracy, kappa {}, isotropic state",
        number(case.kappa)
    );
    let mut c = chart(
        &title,
        "wall time per state (ms)",
        "mean abs(fn - fn_true) / <fn_true>",
    );
    c.log_x = true;
    c.legend = SeriesLabelPosition::UpperRight;
    let looks = [
        ("tolerances x 100 ... x 0.1", KAPPA_COLOURS[0], false, 2),
        ("sweep cap 30 ... 3000", KAPPA_COLOURS[1], true, 2),
        (
            "starts (SOR, elastic, steps, selection)",
            KAPPA_COLOURS[2],
            false,
            0,
        ),
    ];
    for ((label, col, dashed, width), d) in looks.into_iter().zip(&data) {
        c.series.push(Series {
            width,
            ..series(label, &d.0, &d.1, col, dashed, true)
        });
    }
    c.series.push(Series {
        width: 0,
        ..series("default (zero start)", &dx, &dy, BLACK, false, true)
    });
    draw(
        ctx,
        "cdm_speed.png",
        "CDM wall time against error, default marked",
        &c,
    )
}

/// Item 6: r_n and r_t against mu assumed / mu true, breakdown marked.
fn friction_figure(
    ctx: &Context,
    cases: &[Case],
    factors: &[f64],
    runs: &[Vec<(Run, ForceScore)>],
) -> anyhow::Result<String> {
    let at_truth = factors.iter().position(|&f| f == 1.0).unwrap_or(0);
    let data: Vec<[Vec<f64>; 2]> = runs
        .iter()
        .map(|r| {
            [
                r.iter().map(|x| x.1.r_n).collect(),
                r.iter().map(|x| x.1.r_t).collect(),
            ]
        })
        .collect();
    let marks = markers(
        data.iter()
            .flat_map(|d| breakdowns(factors, &d[0], 1.0, d[0][at_truth])),
    );
    let mut c = chart(
        "CDM with a wrong friction coefficient, isotropic state",
        "mu assumed by CDM / true mu",
        "Pearson r",
    );
    c.log_x = true;
    for (k, (case, d)) in cases.iter().zip(&data).enumerate() {
        let kappa = number(case.kappa);
        let col = KAPPA_COLOURS[k];
        c.series.push(series(
            format!("r_n, kappa {kappa}"),
            factors,
            &d[0],
            col,
            false,
            true,
        ));
        c.series.push(series(
            format!("r_t, kappa {kappa}"),
            factors,
            &d[1],
            col,
            true,
            true,
        ));
    }
    push_breakdowns(&mut c, &marks);
    draw(
        ctx,
        "cdm_friction.png",
        "CDM r_n, r_t against the friction coefficient assumed",
        &c,
    )
}

// ---------------------------------------------------------------------------------------------
// The section.

/// Every study's results, for the markdown and the checks.
struct Results {
    cases: Vec<Case>,
    strain: StrainSeries,
    /// Fig. 5b, on the kappa = 1000 case.
    fixed: Vec<(Run, Run)>,
    perturbations: Vec<Vec<Perturbation>>,
    starts: Vec<Vec<Run>>,
    history: Vec<(Vec<Run>, Vec<Run>)>,
    friction: Vec<Vec<(Run, ForceScore)>>,
    speed: Vec<SpeedPoint>,
}

/// The index of the kappa = 1000 case, where the single-case studies run.
const MIDDLE: usize = 1;

fn compute(ctx: &Context, plan: &Plan) -> anyhow::Result<Results> {
    let cases: Vec<Case> = CASES
        .iter()
        .map(|&(n, k)| load_case(ctx, n, k, plan))
        .collect::<anyhow::Result<_>>()?;
    let speed = speed_study(&cases[MIDDLE], plan)?;
    let strain = strain_series(&cases, plan)?;
    let fixed = fixed_forces(&cases[MIDDLE], plan)?;
    let perturbations = cases
        .par_iter()
        .map(|c| perturbations(c, plan))
        .collect::<anyhow::Result<Vec<_>>>()?;
    let starts = cases
        .par_iter()
        .map(|c| start_table(c, plan))
        .collect::<anyhow::Result<Vec<_>>>()?;
    let history = cases
        .par_iter()
        .map(|c| history_runs(c, plan))
        .collect::<anyhow::Result<Vec<_>>>()?;
    let friction = cases
        .par_iter()
        .map(|c| friction_runs(c, plan))
        .collect::<anyhow::Result<Vec<_>>>()?;
    Ok(Results {
        cases,
        strain,
        fixed,
        perturbations,
        starts,
        history,
        friction,
        speed,
    })
}

pub fn section(ctx: &Context) -> anyhow::Result<Section> {
    let plan = Plan::of(ctx.quick);
    let r = compute(ctx, &plan)?;
    let mut md = intro(&plan);
    let mut checks = Vec::new();
    isotropic_part(ctx, &r, &mut md, &mut checks)?;
    fixed_part(ctx, &r, &mut md, &mut checks)?;
    contacts_part(ctx, &r, &mut md, &mut checks)?;
    starts_part(&r, &mut md, &mut checks);
    speed_part(ctx, &r, &mut md, &mut checks)?;
    friction_part(ctx, &r, &plan, &mut md)?;
    Ok(Section {
        title: "3. CDM: contact dynamics on the MD cases (paper Figs. 4-8)".into(),
        markdown: md,
        checks,
        seconds: 0.0,
    })
}

fn intro(plan: &Plan) -> String {
    format!(
        "CDM is given what an experiment gives: the frozen geometry of each state, its contact \
         network (the MD's contacts: points and normals) and the wall stresses; the walls are \
         bodies loaded by them. The true forces only score it: Pearson r of fn and ft (eq. 2) \
         and the normalised normal-force error abs(fn - fn_true) / <fn_true>. Settings are \
         grainforce's defaults (ordered Gauss-Seidel, omega 1, stop when the impulse change is \
         <= 1e-6, the mean equilibrium residual <= 1e-5 <fn> and every wall load within 0.1 %), \
         with a cap of {} sweeps and a stall window of {} sweeps to fit the section's budget; \
         a solve that does not meet every criterion is counted as NOT converged in the tables. \
         \"Elastic start\" is the linear elastic network on the detected contacts (geometry and \
         wall loads only, no truth). Single-case studies use kappa = 1000.\n\n",
        plan.options.max_sweeps, plan.options.stall_sweeps
    )
}

/// Fig. 4: r_n against strain, the isotropic state's numbers and the error CDF.
fn isotropic_part(
    ctx: &Context,
    r: &Results,
    md: &mut String,
    checks: &mut Vec<Check>,
) -> anyhow::Result<()> {
    md.push_str("### r_n against strain and the error near the isotropic state (Fig. 4)\n\n");
    md.push_str(&strain_figure(ctx, &r.cases, &r.strain)?);
    md.push_str(&error_cdf_figure(ctx, &r.cases, &r.strain)?);
    md.push_str(
        "\nIsotropic state (state 0), zero start against the paper and a standard solver \
         (Siconos NSGS, issue 4), and the elastic start, both with the paper's Coulomb flow \
         rule; then the zero start with the associated flow rule (grainforce's default: the \
         local solve projects onto the Coulomb cone, which converges to a static solution \
         whenever one exists):\n\n\
         | kappa | contacts | start | r_n | r_t | error mean | error var | sweeps | status | equilibrium mean / max | paper error mean (var) | standard r_n / r_t / error |\n\
         |---|---|---|---|---|---|---|---|---|---|---|---|\n",
    );
    for (k, (case, runs)) in r.cases.iter().zip(&r.strain.runs).enumerate() {
        let st = case.isotropic();
        let (zero, elastic) = &runs[0];
        let associated = &r.strain.associated[k][0];
        for (label, run) in [
            ("zero", zero),
            ("elastic", elastic),
            ("zero, associated", associated),
        ] {
            let s = score_forces(&run.forces, &st.truth);
            let _ = writeln!(
                md,
                "| {} | {} | {label} | {:.3} | {:.3} | {:.3} | {:.3} | {} | {} | {:.1e} / {:.1e} | {} ({}) | {} / {} / {} |",
                number(case.kappa),
                st.contacts.len(),
                s.r_n,
                s.r_t,
                s.error_mean,
                s.error_var,
                run.sweeps,
                run.status(),
                run.residuals.equilibrium_mean,
                run.residuals.equilibrium_max,
                PAPER_ERROR[k].0,
                PAPER_ERROR[k].1,
                STANDARD[k].0,
                STANDARD[k].1,
                STANDARD[k].2
            );
        }
        isotropic_checks(case, k, zero, elastic, checks);
        converged_checks(case, k, "zero start, associated flow", associated, checks);
    }
    md.push_str("\nConvergence over the strain series (zero start):\n\n");
    md.push_str("| kappa | states | MD unbalance, mean over states | converged | mean r_n | mean r_t | mean sweeps | elastic start: converged | elastic start: mean r_n | associated flow: converged | associated flow: mean r_n | associated flow: mean sweeps |\n|---|---|---|---|---|---|---|---|---|---|---|---|\n");
    for ((case, runs), associated) in r.cases.iter().zip(&r.strain.runs).zip(&r.strain.associated) {
        series_row(case, runs, associated, md, checks);
    }
    md.push_str(
        "\nA zero start that does not converge ends with the mean residual small but a few \
         grains far from balance (the max column above): Gauss-Seidel from zero slides into a \
         local mechanism of the frozen packing and stalls there; the elastic start, nearer a \
         static solution, converges on more states. After state 0 the MD states are themselves \
         not static (their unbalance, mean |F_i| / <fn> of the true forces, is in the table), \
         and some admit no static solution on their network: those stall from any start.\n\n",
    );
    Ok(())
}

fn isotropic_checks(case: &Case, k: usize, zero: &Run, elastic: &Run, checks: &mut Vec<Check>) {
    let truth = &case.isotropic().truth;
    let z = score_forces(&zero.forces, truth);
    let e = score_forces(&elastic.forces, truth);
    let kappa = number(case.kappa);
    static_checks(case, k, "zero start", zero, checks);
    checks.push(Check::required(
        format!("kappa {kappa}: zero start, isotropic state, r_n"),
        z.r_n,
        Limit::AtLeast(0.7),
    ));
    checks.push(Check::required(
        format!("kappa {kappa}: elastic start converges on the isotropic state (1 = yes)"),
        f64::from(u8::from(elastic.all_converged())),
        Limit::AtLeast(1.0),
    ));
    checks.push(Check::required(
        format!("kappa {kappa}: elastic start error below zero start error (difference)"),
        e.error_mean - z.error_mean,
        Limit::AtMost(0.0),
    ));
}

/// One solve of the isotropic state against the standard solver (error, r_n) and the issue's
/// static criteria (distance from equilibrium, Weber stress).
fn static_checks(case: &Case, k: usize, start: &str, run: &Run, checks: &mut Vec<Check>) {
    let sc = score_forces(&run.forces, &case.isotropic().truth);
    let kappa = number(case.kappa);
    let what = |s: &str| format!("kappa {kappa}: {start}, isotropic state, {s}");
    checks.push(
        Check::target(
            what("mean normalised fn error (standard solver's)"),
            sc.error_mean,
            Limit::AtMost(STANDARD[k].2),
        )
        .paper(number(PAPER_ERROR[k].0)),
    );
    checks.push(Check::target(
        what("r_n (standard solver's)"),
        sc.r_n,
        Limit::AtLeast(STANDARD[k].0),
    ));
    checks.push(
        Check::target(
            what("mean distance from equilibrium"),
            run.residuals.equilibrium_mean,
            Limit::AtMost(1e-4),
        )
        .paper("0.003"),
    );
    checks.push(Check::target(
        what("Weber stress error against the machine's"),
        run.residuals.weber_error[0].max(run.residuals.weber_error[1]),
        Limit::AtMost(1e-3),
    ));
}

fn series_row(
    case: &Case,
    runs: &[(Run, Run)],
    associated: &[Run],
    md: &mut String,
    checks: &mut Vec<Check>,
) {
    let n = runs.len() as f64;
    let truth: Vec<&TruthState> = case.series.iter().map(|&s| case.state(s)).collect();
    let zero: Vec<&Run> = runs.iter().map(|r| &r.0).collect();
    let elastic: Vec<&Run> = runs.iter().map(|r| &r.1).collect();
    let assoc: Vec<&Run> = associated.iter().collect();
    let mean = |v: Vec<f64>| v.iter().sum::<f64>() / n;
    let converged = |v: &[&Run]| v.iter().filter(|r| r.all_converged()).count();
    let sweeps = |v: &[&Run]| mean(v.iter().map(|r| r.sweeps as f64).collect());
    let _ = writeln!(
        md,
        "| {} | {} | {:.1e} | {} | {:.3} | {:.3} | {:.0} | {} | {:.3} | {} | {:.3} | {:.0} |",
        number(case.kappa),
        runs.len(),
        mean(truth.iter().map(|s| s.unbalanced_ratio).collect()),
        converged(&zero),
        mean(column(&zero, &truth, |s| s.r_n)),
        mean(column(&zero, &truth, |s| s.r_t)),
        sweeps(&zero),
        converged(&elastic),
        mean(column(&elastic, &truth, |s| s.r_n)),
        converged(&assoc),
        mean(column(&assoc, &truth, |s| s.r_n)),
        sweeps(&assoc),
    );
    for (what, v) in [("", &zero), (", associated flow", &assoc)] {
        checks.push(Check::target(
            format!(
                "kappa {}: strain series, fraction of states converged from zero{what}",
                number(case.kappa)
            ),
            converged(v) as f64 / n,
            Limit::AtLeast(1.0),
        ));
    }
}

/// Fig. 5: zero start and truth-fixed parts on kappa = 1000.
fn fixed_part(
    ctx: &Context,
    r: &Results,
    md: &mut String,
    checks: &mut Vec<Check>,
) -> anyhow::Result<()> {
    let case = &r.cases[MIDDLE];
    md.push_str("### Normal or tangential forces fixed at the truth (Fig. 5)\n\n");
    md.push_str(&fixed_figure(ctx, case, &r.strain.runs[MIDDLE], &r.fixed)?);
    let truth: Vec<&TruthState> = case.series.iter().map(|&s| case.state(s)).collect();
    let fn_fixed: Vec<&Run> = r.fixed.iter().map(|x| &x.0).collect();
    let ft_fixed: Vec<&Run> = r.fixed.iter().map(|x| &x.1).collect();
    let rt = column(&fn_fixed, &truth, |s| s.r_t);
    let rn = column(&ft_fixed, &truth, |s| s.r_n);
    let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len().max(1) as f64;
    let conv = |v: &[&Run]| v.iter().filter(|x| x.all_converged()).count();
    let eq = |v: &[&Run]| {
        mean(
            &v.iter()
                .map(|x| x.residuals.equilibrium_mean)
                .collect::<Vec<_>>(),
        )
    };
    let unbalance = mean(&truth.iter().map(|t| t.unbalanced_ratio).collect::<Vec<_>>());
    let _ = write!(
        md,
        "\n| fixed at the truth | solved | mean r | min r | converged | mean equilibrium residual |\n|---|---|---|---|---|---|\n\
         | fn | ft | {:.4} | {:.4} | {}/{} | {:.1e} |\n| ft | fn | {:.4} | {:.4} | {}/{} | {:.1e} |\n\n\
         The paper finds r close to 1 for the solved part (Fig. 5b). A fixed part taken from the MD \
         does not balance the frozen geometry exactly (the MD states' own mean unbalance is {:.1e} \
         <fn>), so these solves stop on the stall rule rather than on the tolerances; their \
         residual is what is left of that unbalance.\n\n",
        mean(&rt),
        rt.iter().copied().fold(f64::INFINITY, f64::min),
        conv(&fn_fixed),
        fn_fixed.len(),
        eq(&fn_fixed),
        mean(&rn),
        rn.iter().copied().fold(f64::INFINITY, f64::min),
        conv(&ft_fixed),
        ft_fixed.len(),
        eq(&ft_fixed),
        unbalance
    );
    checks.push(
        Check::target(
            "kappa 1000: fn fixed at the truth, mean r_t",
            mean(&rt),
            Limit::AtLeast(0.99),
        )
        .paper("about 1"),
    );
    checks.push(
        Check::target(
            "kappa 1000: ft fixed at the truth, mean r_n",
            mean(&rn),
            Limit::AtLeast(0.99),
        )
        .paper("about 1"),
    );
    Ok(())
}

/// Fig. 6, Fig. 8 and the contact-detection half of item 6.
fn contacts_part(
    ctx: &Context,
    r: &Results,
    md: &mut String,
    checks: &mut Vec<Check>,
) -> anyhow::Result<()> {
    md.push_str("### Wrong contacts: added and removed (Fig. 6), where CDM breaks down\n\n");
    let curves: Vec<Vec<WrongCurve>> = r
        .cases
        .iter()
        .zip(&r.strain.runs)
        .zip(&r.perturbations)
        .zip(&r.starts)
        .map(|(((c, runs), p), starts)| {
            let truth = &c.isotropic().truth;
            let r_n0_of = |start: Start| {
                let at = Start::TABLE.iter().position(|s| *s == start);
                at.map_or(f64::NAN, |i| score_forces(&starts[i].forces, truth).r_n)
            };
            let r_n0 = score_forces(&runs[0].0.forces, truth).r_n;
            let curve = |label, start, random, r_n0, dashed, markers| WrongCurve {
                label,
                start,
                random,
                curve: perturbation_curve(p, r_n0, random, start),
                r_n0,
                dashed,
                markers,
            };
            let compatible = Start::Compatible(DEFAULT_RATIO);
            let associated = Start::ZeroAssociated;
            vec![
                curve("by threshold", Start::Zero, false, r_n0, false, true),
                curve("at random", Start::Zero, true, r_n0, true, true),
                curve(
                    "by threshold, compatible start",
                    compatible,
                    false,
                    r_n0_of(compatible),
                    false,
                    false,
                ),
                curve(
                    "by threshold, associated flow",
                    associated,
                    false,
                    r_n0_of(associated),
                    true,
                    false,
                ),
                curve(
                    "by threshold, overlap start (default)",
                    MEASURED_DEFAULT,
                    false,
                    r_n0_of(MEASURED_DEFAULT),
                    false,
                    false,
                ),
                curve(
                    "at random, overlap start (default)",
                    MEASURED_DEFAULT,
                    true,
                    r_n0_of(MEASURED_DEFAULT),
                    true,
                    false,
                ),
            ]
        })
        .collect();
    md.push_str(&perturbation_figure(ctx, &r.cases, &curves)?);
    let xs = &curves[0][0].curve.0;
    let head: Vec<String> = xs
        .iter()
        .map(|x| {
            if *x == 0.0 {
                "0".into()
            } else {
                format!("{x:+} %")
            }
        })
        .collect();
    let limit = CdmOptions::default().hold_unbalanced.unwrap_or(f64::NAN);
    let beyond = number(HOLD_BEYOND * limit);
    let limit = number(limit);
    let _ = write!(
        md,
        "\nIsotropic state, zero start unless said. By threshold: the nearest non-contacts added \
         (a larger detection threshold) or the loosest contacts removed (a smaller one), as in \
         the paper; at random: random contacts removed (mean of {} trials). The compatible start \
         (least complementary energy, then CDM), the zero start with the associated flow rule and \
         the default overlap start (on the geometry re-drawn with the rendered pictures' gap \
         error, every contact of the wrong network rebuilt on it, then CDM as grainforce runs \
         it: associated flow, and a solve that fails with a grain further than {limit} <fn> \
         from balance holds the grains beyond {beyond} <fn> and solves again, `forces::cdm`) \
         are shown by threshold too, and the default start at random as well. r_n is on the \
         contacts common to both networks, against the truth; non-converged solves (a solve \
         with held grains among them) are counted, not dropped.\n\n\
         | kappa | wrong contacts | {} | not converged | breakdown (first change > {RN_TOLERANCE}) |\n|---|---|{}---|---|\n",
        r.perturbations[0]
            .iter()
            .filter_map(|q| match q.wrong {
                Wrong::Random(seed) => Some(seed + 1),
                _ => None,
            })
            .max()
            .unwrap_or(0),
        head.join(" | "),
        "---|".repeat(head.len())
    );
    for (k, case) in r.cases.iter().enumerate() {
        contacts_rows(case, xs, &curves[k], &r.perturbations[k], md, checks);
    }
    held_table(r, xs, &head, md);
    marked_table(r, md);
    md.push_str(
        "\nThe paper finds r_n unchanged up to 4-5 % of wrong contacts both ways and a sudden \
         drop beyond 10 %. Compare the rows at random with those by threshold (the breakdown \
         column): a random contact is as likely a strong one as a weak one, and the grain that \
         loses a strong contact can only be balanced by moving load through the network (or, \
         held, still changes its neighbours' forces), while the loosest contacts, the ones a \
         detection threshold misses, carry little.\n\n### Strength of the added contacts \
         (Fig. 8)\n\n",
    );
    strength_part(ctx, r, md, checks)
}

/// The default start's solves on one kind and size of wrong network (random trials pooled):
/// solves converged, the share of the common contacts marked unbalanced, and the mean
/// normalised fn error of the marked and of the other contacts (NaN where there are none).
fn marked_errors(runs: &[&Perturbation], truth: &[ContactForce]) -> (usize, f64, f64, f64) {
    let (mut marked, mut clean) = (Vec::new(), Vec::new());
    for q in runs {
        let (pairs, unbalance): (Vec<_>, Vec<f64>) = q
            .run
            .forces
            .iter()
            .zip(&q.net.origin)
            .zip(&q.run.unbalance)
            .filter_map(|((f, o), u)| o.map(|k| ((*f, truth[k]), *u)))
            .unzip();
        let (f, t): (Vec<ContactForce>, Vec<ContactForce>) = pairs.into_iter().unzip();
        for (e, u) in normalised_errors(&f, &t).into_iter().zip(unbalance) {
            if u > UNBALANCED_MARK {
                marked.push(e);
            } else {
                clean.push(e);
            }
        }
    }
    let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len() as f64;
    let share = marked.len() as f64 / (marked.len() + clean.len()).max(1) as f64;
    let converged = runs.iter().map(|q| q.run.converged).sum();
    (converged, share, mean(&marked), mean(&clean))
}

/// What the per-contact marks of contacts.csv (`equilibrium_cdm`) say about the default
/// start's forces on wrong networks.
fn marked_table(r: &Results, md: &mut String) {
    let _ = write!(
        md,
        "\nContacts the default overlap start's forces leave unbalanced, as `contacts.csv` marks \
         them (`equilibrium_cdm`, the larger distance from equilibrium of the contact's grains, \
         above {}; the force-chain maps draw them grey), on the contacts common to the true \
         network, with the mean normalised fn error of the marked contacts and of the others:\n\n\
         | kappa | wrong contacts | solves converged | marked | error, marked | error, others |\n\
         |---|---|---|---|---|---|\n",
        number(UNBALANCED_MARK)
    );
    // (label, at random, signed percentage): by threshold, removed is the loosest first
    let kinds = [
        ("by threshold, -5 %", false, -5.0),
        ("by threshold, -10 %", false, -10.0),
        ("by threshold, +10 %", false, 10.0),
        ("at random, -1 %", true, -1.0),
        ("at random, -2 %", true, -2.0),
        ("at random, -5 %", true, -5.0),
    ];
    for (case, perturbations) in r.cases.iter().zip(&r.perturbations) {
        for (label, random, percent) in kinds {
            let runs: Vec<&Perturbation> = perturbations
                .iter()
                .filter(|q| {
                    q.start == MEASURED_DEFAULT
                        && q.percent == percent
                        && matches!(q.wrong, Wrong::Random(_)) == random
                })
                .collect();
            if runs.is_empty() {
                continue;
            }
            let (converged, share, marked, clean) = marked_errors(&runs, &case.isotropic().truth);
            let cell = |v: f64| if v.is_nan() { "-".into() } else { number(v) };
            let _ = writeln!(
                md,
                "| {} | {label} | {converged}/{} | {:.1} % | {} | {} |",
                case.kappa,
                runs.len(),
                100.0 * share,
                cell(marked),
                cell(clean)
            );
        }
    }
    md.push_str(
        "\nA converged solve marks next to nothing (its stop is on the mean distance from \
         equilibrium, so a grain can still be above the mark). Where grains were held (the table \
         above), the marks are the held grains' contacts, and their forces are the worse ones; \
         where the solve stalled, the unbalance has spread over nearly every contact and the \
         state's `cdm_converged = false` is the verdict. So the marks say where a failed solve \
         failed, not which forces of the rest to trust.\n",
    );
}

/// Grains the default start's solves held on each wrong network (of the case's grains).
fn held_table(r: &Results, xs: &[f64], head: &[String], md: &mut String) {
    let _ = write!(
        md,
        "\nGrains the default overlap start held in place (no static force set balanced them on \
         the wrong network; by threshold), of all grains; `*` where the other grains then met every \
         criterion; a failed solve holds nothing when it would hold more than {} % of the \
         grains (`forces::cdm::HOLD_AT_MOST`):\n\n| kappa | grains | {} |\n|---|---|{}\n",
        number(HOLD_AT_MOST * 100.0),
        head.join(" | "),
        "---|".repeat(head.len())
    );
    for (case, p) in r.cases.iter().zip(&r.perturbations) {
        let cells: Vec<String> = xs
            .iter()
            .map(|&x| {
                p.iter()
                    .find(|q| {
                        q.start == MEASURED_DEFAULT
                            && q.percent == x
                            && !matches!(q.wrong, Wrong::Random(_))
                    })
                    .map_or(String::new(), |q| {
                        format!(
                            "{}{}",
                            q.run.held,
                            if q.run.held_converged { "*" } else { "" }
                        )
                    })
            })
            .collect();
        let _ = writeln!(
            md,
            "| {} | {} | {} |",
            number(case.kappa),
            case.isotropic().grains.len(),
            cells.join(" | ")
        );
    }
}

/// The table rows of one case (one per curve) and its +-5 % checks.
fn contacts_rows(
    case: &Case,
    xs: &[f64],
    curves: &[WrongCurve],
    p: &[Perturbation],
    md: &mut String,
    checks: &mut Vec<Check>,
) {
    let kappa = number(case.kappa);
    for w in curves {
        let cells: Vec<String> = xs
            .iter()
            .map(|x| match w.curve.0.iter().position(|v| v == x) {
                Some(i) => format!("{:.3}", w.curve.1[i]),
                None => String::new(),
            })
            .collect();
        let mine: Vec<&Perturbation> = p
            .iter()
            .filter(|q| matches!(q.wrong, Wrong::Random(_)) == w.random && q.start == w.start)
            .collect();
        let failed = mine.iter().filter(|q| !q.run.all_converged()).count();
        let text: Vec<String> = w
            .breakdowns()
            .iter()
            .map(|m| format!("{:+} %", m.0))
            .collect();
        let _ = writeln!(
            md,
            "| {kappa} | {} | {} | {failed}/{} | {} |",
            w.label,
            cells.join(" | "),
            mine.len(),
            if text.is_empty() {
                "none".into()
            } else {
                text.join(", ")
            }
        );
        let at5 = w
            .curve
            .0
            .iter()
            .zip(&w.curve.1)
            .filter(|(x, _)| x.abs() <= 5.0)
            .map(|(_, y)| (y - w.r_n0).abs())
            .fold(0.0, f64::max);
        checks.push(
            Check::target(
                format!(
                    "kappa {kappa}: largest r_n change, up to 5 % contacts wrong {}",
                    w.label
                ),
                at5,
                Limit::AtMost(RN_TOLERANCE),
            )
            .paper("unchanged up to 4-5 %"),
        );
    }
}

fn strength_part(
    ctx: &Context,
    r: &Results,
    md: &mut String,
    checks: &mut Vec<Check>,
) -> anyhow::Result<()> {
    let strengths: Vec<(Vec<f64>, Vec<f64>)> = r
        .perturbations
        .iter()
        .map(|p| {
            p.iter()
                .find(|q| q.percent == 10.0 && q.start == Start::Zero)
                .map(added_strength)
                .unwrap_or_default()
        })
        .collect();
    md.push_str(&strength_figure(ctx, &r.cases, &strengths)?);
    md.push_str(
        "\nWith 10 % of contacts added, the normal force the added contacts carry over the mean \
         normal force:\n\n| kappa | added | median fn / <fn> | weak (fn < <fn>) | true contacts weak |\n|---|---|---|---|---|\n",
    );
    for (case, (added, kept)) in r.cases.iter().zip(&strengths) {
        let weak =
            |v: &[f64]| v.iter().filter(|x| **x < 1.0).count() as f64 / v.len().max(1) as f64;
        let (x, _) = empirical_cdf(added);
        let median = x.get(x.len() / 2).copied().unwrap_or(f64::NAN);
        let _ = writeln!(
            md,
            "| {} | {} | {:.3} | {:.0} % | {:.0} % |",
            number(case.kappa),
            added.len(),
            median,
            100.0 * weak(added),
            100.0 * weak(kept)
        );
        checks.push(
            Check::target(
                format!(
                    "kappa {}: +10 % contacts, fraction of added contacts carrying fn < <fn>",
                    number(case.kappa)
                ),
                weak(added),
                Limit::AtLeast(0.5),
            )
            .paper("most are weak"),
        );
    }
    md.push('\n');
    Ok(())
}

/// Item 4: the starts against the paper's zero start, and history starts.
fn starts_part(r: &Results, md: &mut String, checks: &mut Vec<Check>) {
    md.push_str(
        "### Our starts and combinations against the paper's zero start\n\n\
         Isotropic state. Times are wall-clock with the section's other solves running on the \
         second core; the ensembles run their members on both cores. Sweeps are summed over an \
         ensemble's members. The compatible start is the static admissible force set of least \
         complementary energy sum fn^2 + ft^2 / (k_t/k_n) (Olsen & Kamrin's selection, solved \
         exactly as a no-tension elastic network with Coulomb sliding; default k_t/k_n 0.5, two \
         other ratios shown for sensitivity, not counted as our best); CDM then starts from it.\n\n\
         | kappa | start | r_n | r_t | error mean | sweeps | time (ms) | status |\n|---|---|---|---|---|---|---|---|\n",
    );
    for (k, case) in r.cases.iter().enumerate() {
        let truth = &case.isotropic().truth;
        let mut best: Option<(f64, Start)> = None;
        for (s, run) in Start::TABLE.iter().zip(&r.starts[k]) {
            let sc = score_forces(&run.forces, truth);
            let cells = if run.has_forces() {
                format!("{:.3} | {:.3} | {:.3}", sc.r_n, sc.r_t, sc.error_mean)
            } else {
                "- | - | -".into()
            };
            let _ = writeln!(
                md,
                "| {} | {} | {cells} | {} | {:.0} | {} |",
                number(case.kappa),
                s.label(),
                run.sweeps,
                run.ms,
                run.status()
            );
            let better = best.is_none_or(|b| sc.error_mean < b.0);
            if s.competes() && run.solved() && better {
                best = Some((sc.error_mean, *s));
            }
        }
        history_row(case, &r.history[k], md);
        let at = Start::TABLE
            .iter()
            .position(|s| *s == Start::Compatible(DEFAULT_RATIO));
        if let Some(run) = at.map(|i| &r.starts[k][i]) {
            converged_checks(case, k, "compatible start", run, checks);
        }
        let at = Start::TABLE
            .iter()
            .position(|s| *s == Start::ZeroAssociated);
        if let Some(run) = at.map(|i| &r.starts[k][i]) {
            checks.push(speed_check(case, "zero start, associated flow", run));
        }
        if let Some(run) = Start::TABLE
            .iter()
            .position(|s| *s == MEASURED_DEFAULT)
            .map(|i| &r.starts[k][i])
        {
            let e = score_forces(&run.forces, truth).error_mean;
            checks.push(
                Check::target(
                    format!(
                        "kappa {}: overlap start (the default), gaps off by the rendered pictures' error, mean normalised fn error",
                        number(case.kappa)
                    ),
                    if run.solved() { e } else { f64::INFINITY },
                    Limit::AtMost(TARGET_ERROR[k]),
                )
                .paper(number(PAPER_ERROR[k].0)),
            );
            checks.push(speed_check(case, "overlap start (the default)", run));
        }
        if let Some((e, s)) = best {
            checks.push(
                Check::target(
                    format!(
                        "kappa {}: best converged start without truth ({}), mean normalised fn error",
                        number(case.kappa),
                        s.label()
                    ),
                    e,
                    Limit::AtMost(TARGET_ERROR[k]),
                )
                .paper(number(PAPER_ERROR[k].0)),
            );
        }
    }
    md.push_str(
        "\nThe issue's targets (mean error 0.22 / 0.15 / 0.12 without truth) are in the checks \
         table. The reference start k_n x overlap uses the exact MD overlaps. The measured-overlap \
         rows (grainforce's default start) see the geometry as pictures do: every radius moved by \
         N(0, 0.021 px) and every centre coordinate by the rest of the gap error (both by \
         N(0, sigma / 2) in the row shared evenly), so each gap is off by sigma; k_n is \
         calibrated from \
         the overlaps on the machine's stress, and the overlaps' self-stress is shrunk toward \
         the compatible forces by the share of it that re-drawn gap noise explains \
         (docs/STAGES.md, Forces); CDM then finishes them with the default associated flow \
         (the other rows use the paper's Coulomb law unless said). At the rendered pictures' \
         pixel (the row that competes) the \
         gap error is what detection measures in section 4; at the 80-Mpixel camera's pixel the \
         same error in pixels is assumed, not measured.\n\n",
    );
}

/// The issue's speed target for a start's run on the isotropic state: wall time to a converged
/// state 10x under the standard solver's.
fn speed_check(case: &Case, start: &str, run: &Run) -> Check {
    Check::target(
        format!(
            "kappa {}: {start}, wall time to a converged state (ms; 10x under the standard solver's 15-40 s)",
            number(case.kappa)
        ),
        if run.all_converged() {
            run.ms
        } else {
            f64::INFINITY
        },
        Limit::AtMost(SPEED_TARGET_MS),
    )
}

/// A solve that must converge on the isotropic state (required), then [`static_checks`].
fn converged_checks(case: &Case, k: usize, start: &str, run: &Run, checks: &mut Vec<Check>) {
    checks.push(Check::required(
        format!(
            "kappa {}: {start}, isotropic state, converges (1 = yes)",
            number(case.kappa)
        ),
        f64::from(u8::from(run.all_converged())),
        Limit::AtLeast(1.0),
    ));
    static_checks(case, k, start, run, checks);
}

fn history_row(case: &Case, (zero, hist): &(Vec<Run>, Vec<Run>), md: &mut String) {
    let n = zero.len();
    if n == 0 {
        return;
    }
    let states: Vec<&TruthState> = (1..=n).map(|s| case.state(s)).collect();
    for (label, runs) in [
        ("zero, states 1-", zero),
        ("history (previous state), states 1-", hist),
    ] {
        let refs: Vec<&Run> = runs.iter().collect();
        let avg = |v: Vec<f64>| v.iter().sum::<f64>() / n as f64;
        let conv = runs.iter().filter(|r| r.all_converged()).count();
        let _ = writeln!(
            md,
            "| {} | {label}{n} (mean) | {:.3} | {:.3} | {:.3} | {:.0} | {:.0} | {conv}/{n} converged |",
            number(case.kappa),
            avg(column(&refs, &states, |s| s.r_n)),
            avg(column(&refs, &states, |s| s.r_t)),
            avg(column(&refs, &states, |s| s.error_mean)),
            avg(runs.iter().map(|r| r.sweeps as f64).collect()),
            avg(runs.iter().map(|r| r.ms).collect()),
        );
    }
}

/// Item 5: speed against accuracy.
fn speed_part(
    ctx: &Context,
    r: &Results,
    md: &mut String,
    checks: &mut Vec<Check>,
) -> anyhow::Result<()> {
    let case = &r.cases[MIDDLE];
    md.push_str("### Speed against accuracy\n\n");
    md.push_str(&speed_figure(ctx, case, &r.speed)?);
    md.push_str(
        "\nkappa = 1000, isotropic state, each setting solved alone (median of the repeats). \
         The tolerance and sweep-cap rows start from zero with the default (associated) flow \
         rule. Tolerances scale all three stop criteria together; a sweep cap stops the solve \
         whatever its residuals.\n\n\
         | setting | time (ms) | sweeps | error mean | r_n | equilibrium residual | status |\n|---|---|---|---|---|---|---|\n",
    );
    for p in &r.speed {
        let _ = writeln!(
            md,
            "| {}{} | {:.1} | {} | {:.3} | {:.3} | {:.1e} | {} |",
            p.setting.label,
            if p.setting.default { " (default)" } else { "" },
            p.ms,
            p.run.sweeps,
            p.score.error_mean,
            p.score.r_n,
            p.run.residuals.equilibrium_mean,
            p.run.status()
        );
    }
    if let Some(d) = r.speed.iter().find(|p| p.setting.default) {
        checks.push(Check::target(
            "kappa 1000: zero start, default settings (associated flow), converges on the isotropic state (1 = yes)",
            f64::from(u8::from(d.run.all_converged())),
            Limit::AtLeast(1.0),
        ));
    }
    md.push('\n');
    Ok(())
}

/// Item 6: a wrong friction coefficient.
fn friction_part(ctx: &Context, r: &Results, plan: &Plan, md: &mut String) -> anyhow::Result<()> {
    md.push_str("### Where CDM fails: a wrong friction coefficient\n\n");
    md.push_str(&friction_figure(
        ctx,
        &r.cases,
        &plan.friction,
        &r.friction,
    )?);
    let head: Vec<String> = plan
        .friction
        .iter()
        .map(|f| format!("x {}", number(*f)))
        .collect();
    let _ = write!(
        md,
        "\nIsotropic state, zero start, mu assumed by CDM = factor x the MD's mu (0.5). r_n / r_t \
         per factor:\n\n| kappa | {} | not converged |\n|---|{}---|\n",
        head.join(" | "),
        "---|".repeat(head.len())
    );
    for (case, runs) in r.cases.iter().zip(&r.friction) {
        let cells: Vec<String> = runs
            .iter()
            .map(|(_, s)| format!("{:.3} / {:.3}", s.r_n, s.r_t))
            .collect();
        let failed = runs.iter().filter(|x| !x.0.all_converged()).count();
        let _ = writeln!(
            md,
            "| {} | {} | {failed}/{} |",
            number(case.kappa),
            cells.join(" | "),
            runs.len()
        );
    }
    md.push('\n');
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn spaced_states_cover_the_loading() {
        assert_eq!(spaced(251, 6), vec![0, 50, 100, 150, 200, 250]);
        assert_eq!(spaced(3, 10), vec![0, 1, 2]);
        assert_eq!(spaced(1, 10), vec![0]);
    }

    #[test]
    fn scores_are_exact_for_the_truth_and_scale_with_the_error() {
        let t = [
            ContactForce { fn_: 1.0, ft: 0.2 },
            ContactForce { fn_: 3.0, ft: -0.4 },
        ];
        let s = score_forces(&t, &t);
        assert!((s.r_n - 1.0).abs() < 1e-12 && (s.r_t - 1.0).abs() < 1e-12);
        assert_eq!(s.error_mean, 0.0);
        let off = [t[0], ContactForce { fn_: 5.0, ft: -0.4 }];
        // <fn_true> = 2, errors 0 and 1: mean 0.5, variance 0.25.
        let s = score_forces(&off, &t);
        assert!((s.error_mean - 0.5).abs() < 1e-12 && (s.error_var - 0.25).abs() < 1e-12);
    }

    #[test]
    fn breakdown_is_the_first_change_beyond_the_tolerance_each_way() {
        let x = [-10.0, -5.0, 0.0, 5.0, 10.0];
        let y = [0.80, 0.89, 0.90, 0.895, 0.85];
        assert_eq!(
            breakdowns(&x, &y, 0.0, 0.90),
            vec![(10.0, 0.85), (-10.0, 0.80)]
        );
        assert!(breakdowns(&x, &[0.9; 5], 0.0, 0.9).is_empty());
        let f = [0.5, 1.0, 2.0, 4.0];
        assert_eq!(
            breakdowns(&f, &[0.85, 0.9, 0.89, 0.8], 1.0, 0.9),
            vec![(4.0, 0.8), (0.5, 0.85)]
        );
    }
}
