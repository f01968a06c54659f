//! `grain_stress.csv` and the per-grain stress maps (beyond the paper): each found grain's
//! Love-Weber stress under each method's forces ([`crate::mechanics::grain_stress`]), and for
//! the report's map states a map of the grains coloured by their mean stress, the picture a
//! photoelastic experiment gives. Lost grains have no row; a grain no loaded contact touches
//! (a rattler) has zero stress. With `cdm.uncertainty_runs`, each grain's CDM p also gets its
//! spread over the solves on re-drawn geometry ([`crate::pipeline::uncertainty`]).

use super::kinematics::is_found;
use super::outputs::{entry, report_err};
use super::{Forces, PipelineError, StateGeometry};
use crate::config::Experiment;
use crate::frame::ContactForce;
use crate::io::tables::GrainStressRow;
use crate::mechanics::grain_stress::{GrainStress, grain_stresses};
use crate::report::index::PlotEntry;
use crate::report::plots;
use std::path::Path;

/// One row per found grain and state.
pub(super) fn grain_stress_rows(
    e: &Experiment,
    geometry: &[StateGeometry],
    forces: &Forces,
) -> Vec<GrainStressRow> {
    let mut rows = Vec::new();
    for (k, g) in geometry.iter().enumerate() {
        let of = |f: Option<&[ContactForce]>| {
            f.map(|f| grain_stresses(&g.grains, &g.contacts, f, e.rod_length_m))
        };
        let cem = of(forces.cem[k].as_deref());
        let cdm = of(forces.cdm[k].as_ref().map(|s| s.forces.as_slice()));
        let spread = forces.cdm[k]
            .as_ref()
            .and_then(|s| s.grain_p_spread.as_ref());
        for (i, _) in g.grains.iter().enumerate().filter(|(_, g)| is_found(g)) {
            let [p_cem_pa, q_cem_pa, sxx_cem_pa, syy_cem_pa, sxy_cem_pa] = columns(&cem, i);
            let [p_cdm_pa, q_cdm_pa, sxx_cdm_pa, syy_cdm_pa, sxy_cdm_pa] = columns(&cdm, i);
            rows.push(GrainStressRow {
                state: k,
                grain: i,
                p_cem_pa,
                q_cem_pa,
                sxx_cem_pa,
                syy_cem_pa,
                sxy_cem_pa,
                p_cdm_pa,
                q_cdm_pa,
                sxx_cdm_pa,
                syy_cdm_pa,
                sxy_cdm_pa,
                p_cdm_spread_pa: spread.map(|s| s[i]),
            });
        }
    }
    rows
}

/// p, q, s_xx, s_yy, s_xy of grain i, where the method ran.
fn columns(stresses: &Option<Vec<GrainStress>>, i: usize) -> [Option<f64>; 5] {
    match stresses {
        Some(s) => {
            let s = s[i];
            [s.p(), s.q(), s.sxx, s.syy, s.sxy].map(Some)
        }
        None => [None; 5],
    }
}

/// The stress map of one method at state `k`: `plots/grain_stress_<method>_stateNNNN.png`.
pub(super) fn stress_map(
    e: &Experiment,
    plots_dir: &Path,
    k: usize,
    g: &StateGeometry,
    method: &str,
    forces: &[ContactForce],
) -> Result<PlotEntry, PipelineError> {
    let stresses = grain_stresses(&g.grains, &g.contacts, forces, e.rod_length_m);
    let grains: Vec<plots::StressGrain> = g
        .grains
        .iter()
        .zip(&stresses)
        .filter(|(g, _)| is_found(g))
        .map(|(g, s)| plots::StressGrain {
            centre: g.centre,
            radius: g.radius,
            p: s.p(),
        })
        .collect();
    let file = format!("grain_stress_{method}_state{k:04}.png");
    let title = format!(
        "{}, state {k}, {}: mean stress per grain",
        e.name,
        method.to_uppercase()
    );
    let map = plots::StressMap {
        title: &title,
        walls: g.walls,
        grains: &grains,
        width_px: 900,
    };
    plots::grain_stress_map(&plots_dir.join(&file), &map).map_err(report_err)?;
    Ok(entry(
        file,
        format!(
            "Mean stress p of each grain (Love-Weber, grain_stress.csv), {} state {k}: white unloaded, dark red {} x the grains' mean",
            method.to_uppercase(),
            plots::STRESS_MAP_TOP
        ),
    ))
}
