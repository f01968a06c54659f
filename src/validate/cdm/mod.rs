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
//!
//! This file holds the section's plan and runs its studies in order. Where the rest lives:
//! the ground-truth states in `truth`, scored solves and the starts in `runs`, the studies in
//! `studies`, the figures in `figures`, and the page's text and checks in `page` and (the
//! wrong-contacts part) `wrong`.

mod figures;
mod page;
mod runs;
mod studies;
mod truth;
mod wrong;

use super::{Context, Section};
use crate::forces::cdm::{CdmOptions, FlowRule};
use page::{fixed_part, friction_part, isotropic_part, speed_part, starts_part};
use rayon::prelude::*;
use runs::{ForceScore, Run};
use studies::{
    Perturbation, SpeedPoint, StrainSeries, fixed_forces, friction_runs, history_runs,
    perturbations, speed_study, start_table, strain_series,
};
use truth::{Case, load_case};
use wrong::contacts_part;

pub(super) use truth::rows_of_states;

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
    /// solver; the rows of [`runs::Start::ZeroAssociated`] use grainforce's default associated
    /// flow, those of the default overlap start its associated flow and held grains).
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
