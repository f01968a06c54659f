//! `states.csv`: one row per state (DESIGN.md section 5), and what the report derives from it:
//! the stress-evolution plot and the headline numbers of `index.md`.
//!
//! A method's columns are empty where it did not run; a CDM state that missed any of its
//! convergence criteria has `cdm_converged = false` and is counted as non-converged, never
//! averaged in silently. Wall times are per stage and state (s), so this is the one table of
//! a run that is not byte-for-byte reproducible.

use super::ReportError;
use super::index::{MethodSummary, PlotEntry, Summary};
use super::plots::{CDM, CEM, MethodStress, OVERLAPS, stress_evolution};
use crate::forces::calibrate::measured_mean;
use serde::{Deserialize, Serialize};
use std::path::Path;

/// A row of `states.csv`.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct StateRow {
    pub state: usize,
    pub image: String,
    pub time_s: f64,
    /// Vertical strain since the first state, from the walls, compression positive.
    pub strain_yy: f64,
    pub grains: usize,
    /// Grains not seen in the state (`lost` or `placed` in grains.csv).
    pub lost_grains: usize,
    /// Of those, the grains placed by their neighbours' motion (in the network).
    #[serde(default)]
    pub placed_grains: usize,
    pub contacts: usize,
    /// Coordination number, rattler fraction, degree of hyperstaticity (eq. 3), packing
    /// fraction.
    pub z: f64,
    pub rattler_fraction: f64,
    pub h: f64,
    pub phi: f64,
    /// The machine's stresses; empty on an axis it does not measure (both of its walls held
    /// fixed by CDM, `cdm.fixed_walls`).
    pub sigma_xx_machine_pa: Option<f64>,
    pub sigma_yy_machine_pa: Option<f64>,
    pub sigma_xx_cem_pa: Option<f64>,
    pub sigma_yy_cem_pa: Option<f64>,
    pub sigma_xx_cdm_pa: Option<f64>,
    pub sigma_yy_cdm_pa: Option<f64>,
    /// Standard deviation of the CDM Weber stresses over the `cdm.uncertainty_runs` solves on
    /// re-drawn geometry (two or more; empty otherwise).
    #[serde(default)]
    pub sigma_xx_cdm_spread_pa: Option<f64>,
    #[serde(default)]
    pub sigma_yy_cdm_spread_pa: Option<f64>,
    /// On an axis whose walls CDM holds fixed while the other is loaded, its stress from the
    /// measured overlaps and CDM's tangential part, and that estimate's standard deviation from
    /// the gap noise (`mechanics::overlap_stress`; empty on other axes, and the sd without
    /// `cdm.gap_sigma_px`).
    #[serde(default)]
    pub sigma_xx_overlaps_pa: Option<f64>,
    #[serde(default)]
    pub sigma_xx_overlaps_sd_pa: Option<f64>,
    #[serde(default)]
    pub sigma_yy_overlaps_pa: Option<f64>,
    #[serde(default)]
    pub sigma_yy_overlaps_sd_pa: Option<f64>,
    /// k_n CEM used (N/m).
    pub kn_n_m: Option<f64>,
    pub cdm_sweeps: Option<usize>,
    pub cdm_impulse_change: Option<f64>,
    pub cdm_load_error: Option<f64>,
    pub cdm_converged: Option<bool>,
    /// The overlap start's shrinkage: how far the measured overlaps were trusted (0 = not at
    /// all, the compatible forces; 1 = fully). Empty for the other starts.
    #[serde(default)]
    pub cdm_overlap_beta: Option<f64>,
    /// The k_n the overlap start calibrated from the measured overlaps on the machine's stress
    /// (N/m per rod): a contact stiffness measured from the pictures. Empty for other starts.
    #[serde(default)]
    pub cdm_overlap_kn_n_m: Option<f64>,
    /// Grains CDM held in place because no static force set balanced them on the detected
    /// network (their ids are in the run's log); 0 when the state converged.
    #[serde(default)]
    pub cdm_held_grains: Option<usize>,
    /// Mean and max over grains of |F_i| / <f_n>.
    pub equilibrium_mean_cem: Option<f64>,
    pub equilibrium_max_cem: Option<f64>,
    pub equilibrium_mean_cdm: Option<f64>,
    pub equilibrium_max_cdm: Option<f64>,
    pub seconds_detect: f64,
    pub seconds_track: f64,
    pub seconds_contacts: f64,
    pub seconds_cem: f64,
    pub seconds_cdm: f64,
}

/// The stress-evolution plot of a run (paper Fig. 10) over the vertical strain, CDM's band of
/// two spreads where states.csv has its stress's spread, and the stress on fixed walls from
/// the measured overlaps with its band of two sds where states.csv has it.
pub fn stress_plot(path: &Path, rows: &[StateRow]) -> Result<(), ReportError> {
    let col = |f: fn(&StateRow) -> Option<f64>| -> Vec<f64> {
        rows.iter().map(|r| f(r).unwrap_or(f64::NAN)).collect()
    };
    let strain = col(|r| Some(r.strain_yy));
    let (mxx, myy) = (
        col(|r| r.sigma_xx_machine_pa),
        col(|r| r.sigma_yy_machine_pa),
    );
    let cem = [col(|r| r.sigma_xx_cem_pa), col(|r| r.sigma_yy_cem_pa)];
    let cdm = [col(|r| r.sigma_xx_cdm_pa), col(|r| r.sigma_yy_cdm_pa)];
    let cdm_spread = [
        col(|r| r.sigma_xx_cdm_spread_pa),
        col(|r| r.sigma_yy_cdm_spread_pa),
    ];
    let overlaps = [
        col(|r| r.sigma_xx_overlaps_pa),
        col(|r| r.sigma_yy_overlaps_pa),
    ];
    let overlaps_sd = [
        col(|r| r.sigma_xx_overlaps_sd_pa),
        col(|r| r.sigma_yy_overlaps_sd_pa),
    ];
    let none = [vec![f64::NAN; rows.len()], vec![f64::NAN; rows.len()]];
    let ran = |c: &[Vec<f64>; 2]| c.iter().flatten().any(|v| v.is_finite());
    let mut methods = Vec::new();
    for (name, colour, c, spread) in [
        ("CEM", CEM, &cem, &none),
        ("CDM", CDM, &cdm, &cdm_spread),
        ("overlaps", OVERLAPS, &overlaps, &overlaps_sd),
    ] {
        if ran(c) {
            methods.push(MethodStress {
                method: name,
                colour,
                sigma_xx_pa: &c[0],
                sigma_yy_pa: &c[1],
                spread_pa: [&spread[0], &spread[1]],
            });
        }
    }
    stress_evolution(path, "vertical strain ε_yy", &strain, &mxx, &myy, &methods)
}

/// A method's headline numbers from the rows where it ran.
fn method_summary(
    name: &str,
    rows: &[StateRow],
    stress: fn(&StateRow) -> Option<[f64; 2]>,
    equilibrium: fn(&StateRow) -> Option<f64>,
    converged: fn(&StateRow) -> Option<bool>,
    held: fn(&StateRow) -> Option<usize>,
) -> Option<MethodSummary> {
    let errors: Vec<f64> = rows
        .iter()
        .filter_map(|r| {
            let [sxx, syy] = stress(r)?;
            let given = [r.sigma_xx_machine_pa, r.sigma_yy_machine_pa];
            let axes = given.map(|m| m.is_some());
            let machine = measured_mean(given.map(|m| m.unwrap_or(0.0)), axes);
            Some((measured_mean([sxx, syy], axes) - machine).abs() / machine.abs())
        })
        .collect();
    if errors.is_empty() {
        return None;
    }
    let eq: Vec<f64> = rows.iter().filter_map(equilibrium).collect();
    Some(MethodSummary {
        method: name.into(),
        stress_error: mean(&errors),
        mean_equilibrium_distance: mean(&eq),
        non_converged_states: rows
            .iter()
            .filter(|r| converged(r) == Some(false))
            .map(|r| r.state)
            .collect(),
        held_grains: rows
            .iter()
            .filter_map(|r| held(r).filter(|&n| n > 0).map(|n| (r.state, n)))
            .collect(),
        pearson_fn: None,
        pearson_ft: None,
        pearson_grain_p: None,
        anisotropies: None,
        strong_network: None,
    })
}

fn mean(v: &[f64]) -> f64 {
    if v.is_empty() {
        f64::NAN
    } else {
        v.iter().sum::<f64>() / v.len() as f64
    }
}

/// The summary of a run from its states (Pearson r left empty: they come from scoring against
/// truth, where it exists). `grains` is the number of tracked grains; `lost_grains` those
/// lost in some state.
pub fn summary(
    experiment: &str,
    rows: &[StateRow],
    grains: usize,
    lost_grains: usize,
    plots: Vec<PlotEntry>,
) -> Summary {
    let methods = [
        method_summary(
            "CEM",
            rows,
            |r| Some([r.sigma_xx_cem_pa?, r.sigma_yy_cem_pa?]),
            |r| r.equilibrium_mean_cem,
            |_| None,
            |_| None,
        ),
        method_summary(
            "CDM",
            rows,
            |r| Some([r.sigma_xx_cdm_pa?, r.sigma_yy_cdm_pa?]),
            |r| r.equilibrium_mean_cdm,
            |r| r.cdm_converged,
            |r| r.cdm_held_grains,
        ),
    ];
    let total = |f: fn(&StateRow) -> f64| rows.iter().map(f).sum::<f64>();
    let contacts: Vec<f64> = rows.iter().map(|r| r.contacts as f64).collect();
    Summary {
        experiment: experiment.into(),
        states: rows.len(),
        grains,
        lost_grains,
        placed_rows: rows.iter().map(|r| r.placed_grains).sum(),
        detections: None,
        walls: None,
        mean_contacts: mean(&contacts),
        kn_n_m: rows.iter().rev().find_map(|r| r.kn_n_m),
        methods: methods.into_iter().flatten().collect(),
        stage_seconds: vec![
            ("detect".into(), total(|r| r.seconds_detect)),
            ("track".into(), total(|r| r.seconds_track)),
            ("contacts".into(), total(|r| r.seconds_contacts)),
            ("cem".into(), total(|r| r.seconds_cem)),
            ("cdm".into(), total(|r| r.seconds_cdm)),
        ],
        plots,
    }
}

#[cfg(test)]
mod tests {
    use super::super::testing::*;
    use super::*;
    use crate::io::tables::{read_csv, write_csv};

    fn rows() -> Vec<StateRow> {
        (0..4)
            .map(|k| StateRow {
                state: k,
                image: format!("IMG_{k}.png"),
                time_s: k as f64,
                strain_yy: 1e-3 * k as f64,
                grains: 100,
                contacts: 200 + k,
                sigma_xx_machine_pa: Some(1e5),
                sigma_yy_machine_pa: Some(1e5 * (1.0 + k as f64)),
                sigma_xx_cem_pa: Some(1.1e5),
                sigma_yy_cem_pa: Some(1.1e5 * (1.0 + k as f64)),
                sigma_xx_cdm_pa: (k != 2).then_some(1e5),
                sigma_yy_cdm_pa: (k != 2).then_some(1e5 * (1.0 + k as f64)),
                kn_n_m: Some(5e7),
                cdm_converged: Some(k != 3),
                cdm_held_grains: Some(if k == 3 { 7 } else { 0 }),
                equilibrium_mean_cem: Some(0.1),
                equilibrium_mean_cdm: (k != 2).then_some(1e-5),
                seconds_track: 0.5,
                ..Default::default()
            })
            .collect()
    }

    #[test]
    fn states_table_round_trips_with_empty_method_cells() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("states.csv");
        write_csv(&p, &rows()).unwrap();
        let text = std::fs::read_to_string(&p).unwrap();
        assert!(text.starts_with(
            "state,image,time_s,strain_yy,grains,lost_grains,placed_grains,contacts,z,"
        ));
        assert_eq!(read_csv::<StateRow>(&p).unwrap(), rows());
    }

    #[test]
    fn summary_averages_where_a_method_ran_and_flags_non_converged_states() {
        let s = summary("e", &rows(), 100, 2, vec![]);
        assert_eq!((s.states, s.grains, s.lost_grains), (4, 100, 2));
        assert!((s.mean_contacts - 201.5).abs() < 1e-12);
        let [cem, cdm] = &s.methods[..] else {
            panic!("two methods")
        };
        assert!(
            (cem.stress_error - 0.1).abs() < 1e-12,
            "{}",
            cem.stress_error
        );
        assert!(cdm.stress_error < 1e-12);
        assert!((cdm.mean_equilibrium_distance - 1e-5).abs() < 1e-18);
        assert_eq!(cdm.non_converged_states, vec![3]);
        assert_eq!(cdm.held_grains, vec![(3, 7)]);
        assert!(cem.non_converged_states.is_empty() && cem.held_grains.is_empty());
        assert_eq!(s.stage_seconds[1], ("track".to_string(), 2.0));
        let cem_only: Vec<StateRow> = rows()
            .into_iter()
            .map(|r| StateRow {
                sigma_xx_cdm_pa: None,
                sigma_yy_cdm_pa: None,
                ..r
            })
            .collect();
        assert_eq!(summary("e", &cem_only, 1, 0, vec![]).methods.len(), 1);
        // an unmeasured sigma_xx (lateral walls fixed): the error is sigma_yy's alone, so
        // CDM's sigma_xx, 10x the file's, counts for nothing
        let lateral_fixed: Vec<StateRow> = rows()
            .into_iter()
            .map(|r| StateRow {
                sigma_xx_machine_pa: None,
                sigma_xx_cdm_pa: r.sigma_xx_cdm_pa.map(|s| 10.0 * s),
                ..r
            })
            .collect();
        let s = summary("e", &lateral_fixed, 1, 0, vec![]);
        assert!(
            s.methods[1].stress_error < 1e-12,
            "{}",
            s.methods[1].stress_error
        );
        assert!((s.methods[0].stress_error - 0.1).abs() < 1e-12);
    }

    #[test]
    fn stress_plot_draws_the_methods_that_ran() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("stress.png");
        stress_plot(&p, &rows()).unwrap();
        let img = read_png(&p);
        assert!(count_colour(&img, CEM) > 300 && count_colour(&img, CDM) > 300);
        assert_eq!(count_colour(&img, OVERLAPS), 0);
        // lateral walls fixed: the overlaps' sigma_xx and its band
        let fixed: Vec<StateRow> = rows()
            .into_iter()
            .map(|r| StateRow {
                sigma_xx_overlaps_pa: r.sigma_xx_cdm_pa.map(|s| 1.1 * s),
                sigma_xx_overlaps_sd_pa: r.sigma_xx_cdm_pa.map(|s| 0.05 * s),
                ..r
            })
            .collect();
        stress_plot(&p, &fixed).unwrap();
        assert!(count_colour(&read_png(&p), OVERLAPS) > 300);
    }
}
