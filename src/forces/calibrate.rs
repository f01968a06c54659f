//! k_n calibration against the machine (paper section 4.1): CEM forces are computed with a
//! guessed k_n, their Weber pressure p = (sigma_xx + sigma_yy) / 2 is compared with the
//! pressure the machine measured, and the guess is scaled by the ratio; k_t = ratio x k_n.
//!
//! CEM forces are homogeneous of degree 1 in k_n when k_t / k_n is fixed (the clamp at zero
//! and the Coulomb cap both scale), so the forces for the calibrated k_n are the guessed ones
//! times the same scale: no second CEM run is needed ([`Calibration::apply`]).
//!
//! Targets: one chosen state, the peak of the first loading cycle (the paper's choice and the
//! default), or all states at once by least squares, scale = sum p_m p_c / sum p_c^2.

use crate::frame::{Contact, ContactForce, Grain, Walls};
use crate::mechanics::weber_stress;
use serde::{Deserialize, Serialize};

/// Which machine pressure the CEM pressure must match.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case", deny_unknown_fields)]
pub enum CalibrationTarget {
    /// The peak of the first loading cycle (see [`first_cycle_peak`]).
    #[default]
    FirstCyclePeak,
    /// A given state index.
    State(usize),
    /// Least squares over every state where CEM ran.
    LeastSquares,
}

/// Errors of the calibration; each says what to change.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum CalibrateError {
    #[error("{cem} CEM pressures for {machine} machine rows; give one (or none) per state")]
    Lengths { cem: usize, machine: usize },
    #[error(
        "CEM did not run at state {0} (outside the sequence or between strain-window states); \
         choose a state where it ran"
    )]
    NoCemAt(usize),
    #[error(
        "the CEM pressure is zero at the calibration state(s): no contact is loaded, so no \
         stiffness can make the forces match; choose a loaded state (or, if no contact was \
         detected there, check `contacts.gap_threshold` and the grains found)"
    )]
    Unloaded,
    #[error("the guessed k_n {0} must be finite and positive")]
    BadGuess(f64),
    #[error(
        "the pressure at calibration state {state} is not a finite number (CEM {cem} Pa, \
         machine {machine} Pa); check that state's picture (grains lost?) and machine.csv row, \
         or calibrate on another state"
    )]
    NotFinite {
        state: usize,
        cem: f64,
        machine: f64,
    },
}

/// The calibrated stiffnesses and how they were obtained.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Calibration {
    pub k_n: f64,
    pub k_t: f64,
    /// k_n / guessed k_n: the factor applied to forces computed with the guess.
    pub scale: f64,
    /// The state matched (None for least squares).
    pub state: Option<usize>,
}

impl Calibration {
    /// Forces computed with the guessed stiffness, rescaled to the calibrated one.
    pub fn apply(&self, forces: &[ContactForce]) -> Vec<ContactForce> {
        forces
            .iter()
            .map(|f| ContactForce {
                fn_: f.fn_ * self.scale,
                ft: f.ft * self.scale,
            })
            .collect()
    }
}

/// Mean normal stress p = (sigma_xx + sigma_yy) / 2 (Pa) of the Weber stress of `forces`.
pub fn weber_pressure(
    grains: &[Grain],
    contacts: &[Contact],
    forces: &[ContactForce],
    walls: &Walls,
    rod_length_m: f64,
) -> f64 {
    let s = weber_stress(grains, contacts, forces, walls, rod_length_m);
    0.5 * (s[0][0] + s[1][1])
}

/// The mean of a stress's diagonal (sigma_xx, sigma_yy) over the axes the machine measures
/// (both: the pressure p; one, with the other's walls fixed in CDM: that axis's stress).
pub fn measured_mean(diagonal: [f64; 2], axes: [bool; 2]) -> f64 {
    match axes {
        [true, false] => diagonal[0],
        [false, true] => diagonal[1],
        _ => 0.5 * (diagonal[0] + diagonal[1]),
    }
}

/// The state at the peak of the first loading cycle: the maximum of `pressure` before it
/// first falls below 90 % of its running maximum (the unloading), or the global maximum when
/// it never does. The rule runs on a running median of 5 states, so a transient spike of one
/// or two states (a wall starting to move, a collapse) is neither the peak nor the unloading.
/// None for an empty series.
pub fn first_cycle_peak(pressure: &[f64]) -> Option<usize> {
    let smooth = running_median(pressure, 2);
    let mut running_max = f64::NEG_INFINITY;
    let end = smooth
        .iter()
        .position(|&p| {
            running_max = running_max.max(p);
            p < 0.9 * running_max
        })
        .unwrap_or(smooth.len());
    // the highest smoothed state of the cycle; among equals, the highest measured one
    (0..end).reduce(|b, k| {
        let key = |i: usize| (smooth[i], pressure[i]);
        if key(k).0 > key(b).0 || (key(k).0 == key(b).0 && key(k).1 > key(b).1) {
            k
        } else {
            b
        }
    })
}

/// Median over the window k - half ..= k + half (clipped at the ends) of each sample.
fn running_median(x: &[f64], half: usize) -> Vec<f64> {
    (0..x.len())
        .map(|k| {
            let mut w = x[k.saturating_sub(half)..(k + half + 1).min(x.len())].to_vec();
            w.sort_by(f64::total_cmp);
            w[w.len() / 2]
        })
        .collect()
}

/// Calibrate k_n: `cem_pressure[s]` is the Weber pressure of CEM forces computed with
/// `guess_kn` (None where CEM did not run), `machine_pressure[s]` the machine's.
pub fn calibrate_kn(
    guess_kn: f64,
    kt_ratio: f64,
    cem_pressure: &[Option<f64>],
    machine_pressure: &[f64],
    target: CalibrationTarget,
) -> Result<Calibration, CalibrateError> {
    if !(guess_kn.is_finite() && guess_kn > 0.0) {
        return Err(CalibrateError::BadGuess(guess_kn));
    }
    if cem_pressure.len() != machine_pressure.len() {
        return Err(CalibrateError::Lengths {
            cem: cem_pressure.len(),
            machine: machine_pressure.len(),
        });
    }
    let (scale, state) = match target {
        CalibrationTarget::LeastSquares => {
            for (state, (c, &m)) in cem_pressure.iter().zip(machine_pressure).enumerate() {
                if let Some(c) = *c {
                    finite(state, c, m)?;
                }
            }
            let (num, den) = cem_pressure
                .iter()
                .zip(machine_pressure)
                .filter_map(|(c, m)| c.map(|c| (c * m, c * c)))
                .fold((0.0, 0.0), |(a, b), (x, y)| (a + x, b + y));
            if den <= 0.0 {
                return Err(CalibrateError::Unloaded);
            }
            (num / den, None)
        }
        CalibrationTarget::State(s) => (ratio_at(s, cem_pressure, machine_pressure)?, Some(s)),
        CalibrationTarget::FirstCyclePeak => {
            let s = first_cycle_peak(machine_pressure).ok_or(CalibrateError::NoCemAt(0))?;
            (ratio_at(s, cem_pressure, machine_pressure)?, Some(s))
        }
    };
    Ok(Calibration {
        k_n: guess_kn * scale,
        k_t: kt_ratio * guess_kn * scale,
        scale,
        state,
    })
}

fn finite(state: usize, cem: f64, machine: f64) -> Result<(), CalibrateError> {
    if cem.is_finite() && machine.is_finite() {
        Ok(())
    } else {
        Err(CalibrateError::NotFinite {
            state,
            cem,
            machine,
        })
    }
}

fn ratio_at(s: usize, cem: &[Option<f64>], machine: &[f64]) -> Result<f64, CalibrateError> {
    let c = cem
        .get(s)
        .copied()
        .flatten()
        .ok_or(CalibrateError::NoCemAt(s))?;
    finite(s, c, machine[s])?;
    if c == 0.0 {
        return Err(CalibrateError::Unloaded);
    }
    Ok(machine[s] / c)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::forces::cem::{CemParams, CemState, NormalLaw, cem_sequence};
    use crate::frame::WallSide;

    #[test]
    fn the_measured_mean_skips_an_axis_the_machine_does_not_measure() {
        assert_eq!(measured_mean([1.0, 3.0], [true, true]), 2.0);
        assert_eq!(measured_mean([1.0, 3.0], [false, true]), 3.0);
        assert_eq!(measured_mean([1.0, 3.0], [true, false]), 1.0);
    }

    #[test]
    fn first_cycle_peak_ignores_spikes_and_stops_at_unloading() {
        // a start-up spike at state 1, a peak at 6, unloading, then a higher second cycle
        let p = [
            0.0, 9.0, 1.0, 2.0, 3.0, 4.0, 5.0, 4.9, 3.0, 2.0, 1.0, 6.0, 7.0, 8.0, 9.0,
        ];
        assert_eq!(first_cycle_peak(&p), Some(6));
        assert_eq!(first_cycle_peak(&[1.0, 2.0, 3.0]), Some(2));
        assert_eq!(first_cycle_peak(&[5.0]), Some(0));
        assert_eq!(first_cycle_peak(&[]), None);
    }

    /// A disk squeezed between the left and right walls, the walls closing in each state.
    fn squeezed(k_n: f64) -> (Vec<Option<f64>>, Vec<Vec<ContactForce>>) {
        let g = vec![Grain {
            centre: [0.0, 0.0],
            radius: 0.01,
            theta: 0.0,
        }];
        let walls: Vec<Walls> = (0..4)
            .map(|k| {
                let o = 1e-6 * k as f64;
                Walls {
                    x_left: -0.01 + o,
                    x_right: 0.01 - o,
                    y_bottom: -0.02,
                    y_top: 0.02,
                }
            })
            .collect();
        let contacts: Vec<Vec<Contact>> = walls
            .iter()
            .map(|w| {
                [WallSide::Left, WallSide::Right]
                    .map(|s| Contact::with_wall(0, &g[0], s, w))
                    .to_vec()
            })
            .collect();
        let states: Vec<CemState> = walls
            .iter()
            .zip(&contacts)
            .map(|(w, c)| CemState {
                grains: &g,
                walls: *w,
                contacts: c,
            })
            .collect();
        let p = CemParams {
            k_n,
            k_t: k_n,
            mu: 0.5,
            mu_wall: 0.5,
            normal: NormalLaw::Incremental,
            window: 1,
        };
        let f: Vec<Vec<ContactForce>> = cem_sequence(&states, &p, None)
            .unwrap()
            .into_iter()
            .map(Option::unwrap)
            .collect();
        let pressure = states
            .iter()
            .zip(&f)
            .map(|(s, f)| Some(weber_pressure(&g, s.contacts, f, &s.walls, 0.06)))
            .collect();
        (pressure, f)
    }

    #[test]
    fn calibration_recovers_the_true_stiffness() {
        let (machine, truth) = squeezed(3e6);
        let machine: Vec<f64> = machine.into_iter().map(Option::unwrap).collect();
        let (cem, guessed) = squeezed(1e6);
        for target in [
            CalibrationTarget::FirstCyclePeak,
            CalibrationTarget::State(2),
            CalibrationTarget::LeastSquares,
        ] {
            let c = calibrate_kn(1e6, 0.5, &cem, &machine, target).unwrap();
            assert!((c.k_n - 3e6).abs() < 1e-6 * 3e6, "{target:?}: {c:?}");
            assert!((c.k_t - 1.5e6).abs() < 1e-6 * 1.5e6);
            let rescaled = c.apply(&guessed[3]);
            assert!((rescaled[0].fn_ - truth[3][0].fn_).abs() < 1e-9);
        }
        assert_eq!(
            calibrate_kn(1e6, 1.0, &cem, &machine, CalibrationTarget::State(0)),
            Err(CalibrateError::Unloaded)
        );
        assert_eq!(
            calibrate_kn(1e6, 1.0, &cem, &machine, CalibrationTarget::State(9)),
            Err(CalibrateError::NoCemAt(9))
        );
        assert!(calibrate_kn(-1.0, 1.0, &cem, &machine, CalibrationTarget::LeastSquares).is_err());
        // a state whose grains were all lost gives a NaN pressure: named, never a NaN k_n
        let mut lost = cem.clone();
        lost[2] = Some(f64::NAN);
        for target in [CalibrationTarget::State(2), CalibrationTarget::LeastSquares] {
            let err = calibrate_kn(1e6, 1.0, &lost, &machine, target).unwrap_err();
            assert!(
                matches!(err, CalibrateError::NotFinite { state: 2, .. }),
                "{err}"
            );
        }
    }
}
