//! Scored solves: the error measures against the true forces (Pearson r, paper eq. 2, and the
//! normalised normal-force error), one solve with its status and score ([`Run`]), and the
//! starts the section compares ([`Start`]), the paper's zero start among them.

use super::truth::{Case, TruthState};
use super::{DEFAULT_RATIO, Plan};
use crate::contacts::Perturbed;
use crate::forces::cdm::compatible::{CompatibleOptions, compatible_forces};
use crate::forces::cdm::elastic::{ElasticOptions, elastic_network};
use crate::forces::cdm::ensemble::{Ensemble, sample};
use crate::forces::cdm::overlaps::{
    GeometryNoise, NOISE_DRAWS, OverlapOptions, overlap_forces, rebuild, redraw,
};
use crate::forces::cdm::start::combine;
use crate::forces::cdm::{
    CdmOptions, CdmProblem, CdmResult, CdmStatus, Fixed, FlowRule, Residuals, Seed, solve,
};
use crate::frame::{Contact, ContactForce, Grain};
use crate::mechanics::grain_stress::grain_stresses;
use crate::mechanics::{contact_distance_from_equilibrium, mean_normal_force};
use crate::score::pearson;
use crate::validate::number;
use std::time::Instant;

// ---------------------------------------------------------------------------------------------
// Scoring.

/// Agreement of a set of forces with the truth, contact by contact.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) struct ForceScore {
    pub(super) r_n: f64,
    pub(super) r_t: f64,
    /// Mean and variance of abs(fn - fn_true) / <fn_true>.
    pub(super) error_mean: f64,
    pub(super) error_var: f64,
}

/// abs(fn - fn_true) / <fn_true> per contact, <fn_true> over the truth's loaded contacts.
pub(super) fn normalised_errors(forces: &[ContactForce], truth: &[ContactForce]) -> Vec<f64> {
    let mean = mean_normal_force(truth);
    forces
        .iter()
        .zip(truth)
        .map(|(f, t)| (f.fn_ - t.fn_).abs() / mean)
        .collect()
}

/// Pearson r of fn and ft (NaN when undefined) and the normalised error's mean and variance.
pub(super) fn score_forces(forces: &[ContactForce], truth: &[ContactForce]) -> ForceScore {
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

/// Agreement of the grains' mean stress p (Love-Weber, [`grain_stresses`]) under `forces`
/// with the truth's on the state's own network: (Pearson r, mean abs(p - p_true) / <p_true>),
/// over every grain (an unloaded one counts 0 on its side), as `grainforce score` gives it.
pub(super) fn score_grains(state: &TruthState, forces: &[ContactForce]) -> (f64, f64) {
    let p = |f: &[ContactForce]| -> Vec<f64> {
        grain_stresses(&state.grains, &state.contacts, f, 1.0)
            .iter()
            .map(|g| g.p())
            .collect()
    };
    let (found, truth) = (p(forces), p(&state.truth));
    let mean = truth.iter().sum::<f64>() / truth.len().max(1) as f64;
    let error = found
        .iter()
        .zip(&truth)
        .map(|(a, b)| (a - b).abs())
        .sum::<f64>()
        / truth.len().max(1) as f64
        / mean;
    (pearson(&found, &truth).unwrap_or(f64::NAN), error)
}

/// The score on the contacts a perturbed network shares with the true one.
pub(super) fn score_common(
    forces: &[ContactForce],
    net: &Perturbed,
    truth: &[ContactForce],
) -> ForceScore {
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
pub(super) struct Run {
    pub(super) forces: Vec<ContactForce>,
    /// Solves that converged, of those made.
    pub(super) converged: usize,
    solves: usize,
    /// Gauss-Seidel sweeps over all solves.
    pub(super) sweeps: usize,
    pub(super) ms: f64,
    pub(super) residuals: Residuals,
    /// Grains a single solve held in place (`CdmResult::held`), and whether every other grain
    /// then met the criteria; 0 and false for an ensemble.
    pub(super) held: usize,
    pub(super) held_converged: bool,
    /// Per contact of a single solve, the larger distance from equilibrium of its grains under
    /// the forces (`equilibrium_cdm` of contacts.csv); empty for an ensemble.
    pub(super) unbalance: Vec<f64>,
}

impl Run {
    pub(super) fn of(p: &CdmProblem, r: CdmResult, ms: f64) -> Run {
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
    pub(super) fn solved(&self) -> bool {
        self.converged > 0
    }

    /// Whether there are forces to score: a single solve always has them (converged or not,
    /// as its status says); an ensemble only if a member converged.
    pub(super) fn has_forces(&self) -> bool {
        self.solves == 1 || self.solved()
    }

    pub(super) fn all_converged(&self) -> bool {
        self.converged == self.solves
    }

    pub(super) fn status(&self) -> String {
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

pub(super) fn solve_run(p: &CdmProblem, seed: &Seed, o: &CdmOptions) -> anyhow::Result<Run> {
    let (r, ms) = timed(|| solve(p, seed, o));
    Ok(Run::of(p, r?, ms))
}

/// The starts compared against the paper's zero start.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) enum Start {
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
pub(super) struct MeasuredOverlaps {
    pixel_m: f64,
    /// The gap error shared evenly by centres and radii (the model before detection's split
    /// was measured) instead of [`RADIUS_SIGMA_PX`].
    even: bool,
}

impl MeasuredOverlaps {
    pub(super) fn noise(self) -> GeometryNoise {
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
pub(super) const MEASURED_DEFAULT: Start = Start::MeasuredOverlaps(MeasuredOverlaps {
    pixel_m: RENDERED_PIXEL_M,
    even: false,
});
/// Seed of the measured geometry of [`Start::MeasuredOverlaps`].
const MEASURED_SEED: u64 = 7;

impl Start {
    pub(super) const TABLE: [Start; 15] = [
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

    pub(super) fn label(self) -> String {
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
    pub(super) fn solve_network(self, p: &CdmProblem, o: &CdmOptions) -> anyhow::Result<Run> {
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
    pub(super) fn competes(self) -> bool {
        match self {
            Start::Compatible(r) => r == DEFAULT_RATIO,
            // the finer camera's row is a sensitivity: its gap error in pixels is assumed, not
            // measured at that pixel
            Start::MeasuredOverlaps(_) => self == MEASURED_DEFAULT,
            s => !s.uses_truth(),
        }
    }

    pub(super) fn run(self, case: &Case, s: &TruthState, plan: &Plan) -> anyhow::Result<Run> {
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
pub(super) fn measured(
    p: &CdmProblem,
    noise: GeometryNoise,
    seed: u64,
) -> (Vec<Grain>, Vec<Contact>) {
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

#[cfg(test)]
mod tests {
    use super::*;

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
    fn the_grains_score_is_exact_for_the_truth_and_scales_with_the_error() {
        use crate::frame::{Body, Grain};
        use crate::io::tables::MachineRow;
        // a row of three disks pressed together, and a fourth on the first one's top
        let grain = |x: f64, y: f64| Grain {
            centre: [x, y],
            radius: 1.0,
            theta: 0.0,
        };
        let contact = |i: usize, j: usize, point: [f64; 2], normal: [f64; 2]| Contact {
            i,
            j: Body::Grain(j),
            point,
            normal,
            gap: 0.0,
        };
        let state = TruthState {
            eps_yy: 0.0,
            unbalanced_ratio: 0.0,
            grains: vec![
                grain(0.0, 0.0),
                grain(2.0, 0.0),
                grain(4.0, 0.0),
                grain(0.0, 2.0),
            ],
            contacts: vec![
                contact(0, 1, [1.0, 0.0], [1.0, 0.0]),
                contact(1, 2, [3.0, 0.0], [1.0, 0.0]),
                contact(0, 3, [0.0, 1.0], [0.0, 1.0]),
            ],
            truth: vec![
                ContactForce { fn_: 2.0, ft: 0.1 },
                ContactForce { fn_: 1.0, ft: 0.0 },
                ContactForce { fn_: 3.0, ft: -0.2 },
            ],
            machine: MachineRow {
                image: "x".into(),
                time_s: 0.0,
                sigma_xx_pa: 0.0,
                sigma_yy_pa: 0.0,
                x_left_m: -1.0,
                x_right_m: 5.0,
                y_bottom_m: -1.0,
                y_top_m: 3.0,
            },
        };
        let (r, error) = score_grains(&state, &state.truth);
        assert!((r - 1.0).abs() < 1e-12 && error == 0.0, "{r} {error}");
        // every force doubled: the same ranking, every grain's p off by its own
        let doubled: Vec<ContactForce> = state
            .truth
            .iter()
            .map(|f| ContactForce {
                fn_: 2.0 * f.fn_,
                ft: 2.0 * f.ft,
            })
            .collect();
        let (r, error) = score_grains(&state, &doubled);
        assert!(
            (r - 1.0).abs() < 1e-12 && (error - 1.0).abs() < 1e-12,
            "{r} {error}"
        );
        // one contact unloaded moves only its grains' p
        let mut off = state.truth.clone();
        off[1].fn_ = 0.0;
        let (r, error) = score_grains(&state, &off);
        assert!(r < 1.0 && error > 0.0 && error < 1.0, "{r} {error}");
    }
}
