//! The section's studies: the strain series, fixed components (Fig. 5b), perturbed networks
//! (Fig. 6), the starts, history starts, a wrong friction coefficient and the speed study.
//! Each returns its runs; the page parts turn them into tables and checks.

use super::runs::{
    ForceScore, MEASURED_DEFAULT, Run, Start, score_common, score_forces, solve_run,
};
use super::truth::Case;
use super::{DEFAULT_RATIO, Plan};
use crate::contacts::{Perturbed, add_contacts, remove_contacts, remove_loosest_contacts};
use crate::forces::cdm::start::history;
use crate::forces::cdm::{CdmOptions, Fixed, Material, Seed, StopCriteria};
use crate::frame::ContactForce;
use crate::validate::number;
use rayon::prelude::*;

/// Fig. 4 and 5a: per case and series state, the zero start and the elastic start.
pub(super) struct StrainSeries {
    /// Per case, per series state: (zero, elastic).
    pub(super) runs: Vec<Vec<(Run, Run)>>,
    /// Per case, per series state: zero start, associated flow.
    pub(super) associated: Vec<Vec<Run>>,
}

pub(super) fn strain_series(cases: &[Case], plan: &Plan) -> anyhow::Result<StrainSeries> {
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
pub(super) fn fixed_forces(case: &Case, plan: &Plan) -> anyhow::Result<Vec<(Run, Run)>> {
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
pub(super) enum Wrong {
    /// The nearest non-contacts added (a larger detection threshold).
    Added,
    /// The loosest contacts removed (a smaller detection threshold): the paper's procedure.
    Loosest,
    /// Random contacts removed, this trial's seed.
    Random(u64),
}

/// One perturbed network of a case's isotropic state and CDM's solution on it.
pub(super) struct Perturbation {
    /// Signed percentage: positive added, negative removed.
    pub(super) percent: f64,
    pub(super) wrong: Wrong,
    /// Zero (the paper's) or the compatible start.
    pub(super) start: Start,
    pub(super) net: Perturbed,
    pub(super) run: Run,
    pub(super) score: ForceScore,
}

/// Fig. 6: the isotropic state with contacts added or removed (by threshold, and at random
/// over several trials), solved from zero; by threshold also from the compatible start.
pub(super) fn perturbations(case: &Case, plan: &Plan) -> anyhow::Result<Vec<Perturbation>> {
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
pub(super) fn start_table(case: &Case, plan: &Plan) -> anyhow::Result<Vec<Run>> {
    Start::TABLE
        .par_iter()
        .map(|s| s.run(case, case.isotropic(), plan))
        .collect()
}

/// History starts on states 1..=n, each from the previous state's zero-start solution,
/// against the zero start on the same states: (zero runs, history runs).
pub(super) fn history_runs(case: &Case, plan: &Plan) -> anyhow::Result<(Vec<Run>, Vec<Run>)> {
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
pub(super) fn friction_runs(case: &Case, plan: &Plan) -> anyhow::Result<Vec<(Run, ForceScore)>> {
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
pub(super) struct Setting {
    pub(super) family: &'static str,
    pub(super) label: String,
    start: Start,
    options: CdmOptions,
    pub(super) default: bool,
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
pub(super) struct SpeedPoint {
    pub(super) setting: Setting,
    pub(super) ms: f64,
    pub(super) run: Run,
    pub(super) score: ForceScore,
}

/// The speed study on one state, solves one at a time.
pub(super) fn speed_study(case: &Case, plan: &Plan) -> anyhow::Result<Vec<SpeedPoint>> {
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
