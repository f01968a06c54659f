//! The experiment's forces: CEM with the k_n calibration, then CDM state by state (in
//! parallel, resumable through the ledger) from the configured warm start, with the optional
//! force spread.

use super::{
    CdmForces, CdmInfo, CdmPart, CdmState, CemForces, GrainSpreadPart, OverlapTrust, PipelineError,
    StateGeometry, stage_error,
};
use crate::config::{self, Experiment};
use crate::forces::calibrate::{calibrate_kn, measured_mean};
use crate::forces::cdm::{self, CdmProblem, CdmStatus, Material, Seed, WallStress};
use crate::forces::cem::{self, CemState};
use crate::frame::ContactForce;
use crate::io::tables::MachineRow;
use crate::mechanics::weber_stress;
use crate::pipeline::ledger::Ledger;
use crate::pipeline::progress::Progress;
use crate::pipeline::uncertainty;
use rayon::prelude::*;
use std::time::Instant;

pub(super) fn cem_with_calibration(
    e: &Experiment,
    geometry: &[StateGeometry],
    machine: &[MachineRow],
) -> Result<(CemForces, Option<f64>), PipelineError> {
    let params = e.cem_params(e.kn_guess_n_m);
    let states: Vec<CemState> = geometry
        .iter()
        .map(|g| CemState {
            grains: &g.grains,
            walls: g.walls,
            contacts: &g.contacts,
        })
        .collect();
    let forces = cem::cem_sequence(&states, &params, None)
        .map_err(|err| stage_error("cem")(err.to_string()))?;
    let Some(target) = e.calibration.target() else {
        return Ok((forces, Some(e.kn_guess_n_m)));
    };
    // the axes whose stress the machine measures (both unless CDM holds an axis's walls fixed)
    let axes = cdm::measured_axes(e.cdm.fixed());
    let cem_pressure: Vec<Option<f64>> = geometry
        .iter()
        .zip(&forces)
        .map(|(g, f)| {
            f.as_ref().map(|f| {
                let s = weber_stress(&g.grains, &g.contacts, f, &g.walls, e.rod_length_m);
                measured_mean([s[0][0], s[1][1]], axes)
            })
        })
        .collect();
    let machine_pressure: Vec<f64> = machine
        .iter()
        .map(|m| measured_mean([m.sigma_xx_pa, m.sigma_yy_pa], axes))
        .collect();
    let cal = calibrate_kn(
        e.kn_guess_n_m,
        e.kt_ratio,
        &cem_pressure,
        &machine_pressure,
        target,
    )
    .map_err(|err| stage_error("calibration")(err.to_string()))?;
    let scaled = forces
        .into_iter()
        .map(|f| f.map(|f| cal.apply(&f)))
        .collect();
    Ok((scaled, Some(cal.k_n)))
}

/// CDM on every state, in parallel over states, each finished through the ledger.
pub(super) fn cdm_states(
    e: &Experiment,
    geometry: &[StateGeometry],
    machine: &[MachineRow],
    cem_forces: &[Option<Vec<ContactForce>>],
    ledger: &Ledger,
    progress: &Progress,
) -> Result<CdmForces, PipelineError> {
    const STAGE: &str = "cdm";
    const INFO: &str = "cdm_info";
    // the grains' spread of p, with two or more uncertainty members: a ledger written
    // before it lacks it (or the Weber stress's spread in its info), and the state is solved
    // again
    const GRAINS: &str = "cdm_grains";
    let spread = e.cdm.uncertainty_runs >= 2;
    let bar = progress.stage(&e.name, "cdm", geometry.len() as u64);
    let out: Result<Vec<_>, PipelineError> = (0..geometry.len())
        .into_par_iter()
        .map(|k| {
            let done = |stage| ledger.is_done(stage, k);
            if done(STAGE) && done(INFO) && (!spread || done(GRAINS)) {
                let info: Vec<CdmInfo> = ledger.read_rows(INFO, k)?;
                if !spread || info.iter().all(|i| i.sigma_xx_spread_pa.is_some()) {
                    let parts: Vec<CdmPart> = ledger.read_rows(STAGE, k)?;
                    let grains: Option<Vec<GrainSpreadPart>> =
                        spread.then(|| ledger.read_rows(GRAINS, k)).transpose()?;
                    bar.finished(1);
                    return Ok(parts_to_result(parts, info, grains));
                }
            }
            let state = solve_state(e, &geometry[k], &machine[k], cem_forces[k].as_deref(), k)?;
            ledger.finish_rows(STAGE, k, &state.parts())?;
            if let Some(g) = &state.grain_p_spread {
                let rows: Vec<GrainSpreadPart> = g
                    .iter()
                    .map(|&p_spread_pa| GrainSpreadPart { p_spread_pa })
                    .collect();
                ledger.finish_rows(GRAINS, k, &rows)?;
            }
            ledger.finish_rows(INFO, k, std::slice::from_ref(&state.info))?;
            bar.finished(1);
            Ok(Some(state))
        })
        .collect();
    bar.done();
    out
}

/// CDM on one state from the experiment's start, with its force spread when asked for.
fn solve_state(
    e: &Experiment,
    g: &StateGeometry,
    machine: &MachineRow,
    cem: Option<&[ContactForce]>,
    k: usize,
) -> Result<CdmState, PipelineError> {
    let problem = problem_of(e, g, machine);
    let options = e.cdm.options();
    let t0 = Instant::now();
    let failed = |err: cdm::CdmError| stage_error("cdm")(format!("state {k}: {err}"));
    let (seed, trust) = warm_start(e, &problem, cem, None).map_err(failed)?;
    let result = cdm::solve(&problem, &seed, &options).map_err(failed)?;
    let uncertainty = match e.cdm.uncertainty_runs {
        0 => None,
        runs => Some(uncertainty::force_spread(
            e,
            &problem,
            uncertainty::GrainErrors {
                margin_m: &g.margin_m,
                placed_m: &g.placed,
            },
            &options,
            runs,
            k,
            trust.map(|t| t.beta),
        )?),
    };
    let info = info_of(
        &result,
        trust,
        uncertainty.as_ref(),
        t0.elapsed().as_secs_f64(),
    );
    let (spread, grain_p_spread) = uncertainty.map(|u| (u.forces, u.grain_p)).unzip();
    Ok(CdmState {
        forces: result.forces,
        spread,
        grain_p_spread: grain_p_spread.flatten(),
        info,
    })
}

/// The CDM problem of one state: its geometry, loaded by the machine's wall stresses (but on
/// the walls `cdm.fixed_walls` holds).
fn problem_of<'a>(e: &Experiment, g: &'a StateGeometry, machine: &MachineRow) -> CdmProblem<'a> {
    CdmProblem {
        grains: &g.grains,
        contacts: &g.contacts,
        walls: g.walls,
        stress: WallStress {
            sigma_xx_pa: machine.sigma_xx_pa,
            sigma_yy_pa: machine.sigma_yy_pa,
        },
        material: Material {
            density_kg_m3: e.density_kg_m3,
            rod_length_m: e.rod_length_m,
            mu: e.friction,
            mu_wall: e.wall_friction,
        },
        fixed_walls: e.cdm.fixed(),
    }
}

/// What states.csv and fabric.csv say of one state's solve (`seconds` long): its convergence
/// and residuals, what the overlap start trusted, the grains it held, and the spreads of its
/// anisotropies, force networks and Weber stress over the uncertainty members.
fn info_of(
    result: &cdm::CdmResult,
    trust: Option<OverlapTrust>,
    uncertainty: Option<&uncertainty::Spread>,
    seconds: f64,
) -> CdmInfo {
    let spread_of = |k: usize| uncertainty.and_then(|u| u.anisotropies).map(|a| a[k]);
    let network_spread_of = |k: usize| uncertainty.and_then(|u| u.networks).map(|a| a[k]);
    let weber_spread_of = |k: usize| uncertainty.and_then(|u| u.weber).map(|a| a[k]);
    let held: Vec<String> = result.held.iter().map(|g| g.to_string()).collect();
    CdmInfo {
        converged: result.status == CdmStatus::Converged,
        sweeps: result.sweeps,
        impulse_change: result.residuals.impulse_change,
        equilibrium_mean: result.residuals.equilibrium_mean,
        wall_load_error: result.residuals.wall_load_error,
        seconds,
        overlap_beta: trust.map(|t| t.beta),
        overlap_kn_n_m: trust.map(|t| t.kn_n_m),
        held_grains: held.join(" "),
        a_c_spread: spread_of(0),
        a_n_spread: spread_of(1),
        a_t_spread: spread_of(2),
        strong_contacts_spread: network_spread_of(0),
        strong_p_spread: network_spread_of(1),
        weak_q_spread: network_spread_of(2),
        sigma_xx_spread_pa: weber_spread_of(0),
        sigma_yy_spread_pa: weber_spread_of(1),
    }
}

/// The CDM start of one state, and what the overlap start trusted (that start only; `beta`
/// imposes a shrinkage instead of measuring it).
pub(in crate::pipeline) fn warm_start(
    e: &Experiment,
    problem: &CdmProblem,
    cem: Option<&[ContactForce]>,
    beta: Option<f64>,
) -> Result<(Seed, Option<OverlapTrust>), cdm::CdmError> {
    use config::WarmStart;
    let gap_sigma_m = e.cdm.gap_sigma_px.map(|px| px * e.pixel_size_m);
    if e.cdm.warm_start == WarmStart::Overlaps {
        let o = cdm::overlaps::OverlapOptions {
            compatible: Default::default(),
            noise: e.cdm.geometry_noise(e.pixel_size_m),
            noise_draws: cdm::overlaps::NOISE_DRAWS,
            seed: e.cdm.seed,
            beta,
        };
        let est = cdm::overlaps::overlap_forces(problem, &o)?;
        let seed = Seed {
            forces: est.forces,
            fixed: cdm::Fixed::Nothing,
        };
        let trust = OverlapTrust {
            beta: est.beta,
            kn_n_m: est.kn_n_m,
        };
        return Ok((seed, Some(trust)));
    }
    let forces = match (e.cdm.warm_start, cem) {
        (WarmStart::Cem, Some(f)) => f.to_vec(),
        (WarmStart::Elastic, _) => {
            cdm::elastic::elastic_network(problem, &Default::default())?.forces
        }
        (WarmStart::Compatible, _) => {
            let o = cdm::compatible::CompatibleOptions {
                gap_sigma_m,
                ..Default::default()
            };
            cdm::compatible::compatible_forces(problem, &o)?.forces
        }
        (WarmStart::Zero | WarmStart::Cem | WarmStart::Overlaps, _) => {
            return Ok((Seed::zero(problem.contacts.len()), None));
        }
    };
    let seed = Seed {
        forces,
        fixed: cdm::Fixed::Nothing,
    };
    Ok((seed, None))
}

pub(super) fn parts_to_result(
    parts: Vec<CdmPart>,
    mut info: Vec<CdmInfo>,
    grains: Option<Vec<GrainSpreadPart>>,
) -> Option<CdmState> {
    let spread = parts
        .iter()
        .map(|p| {
            Some(ContactForce {
                fn_: p.fn_spread_n?,
                ft: p.ft_spread_n?,
            })
        })
        .collect::<Option<Vec<_>>>()
        .filter(|s| !s.is_empty());
    let forces = parts
        .into_iter()
        .map(|p| ContactForce {
            fn_: p.fn_n,
            ft: p.ft_n,
        })
        .collect();
    info.pop().map(|info| CdmState {
        forces,
        spread,
        grain_p_spread: grains.map(|g| g.into_iter().map(|g| g.p_spread_pa).collect()),
        info,
    })
}
