//! The loading protocols of the paper's Sections 3 and 4, as wall controls of a [`Dem`]:
//! (a) isotropic compression by four servo walls to p_2D, then relaxation until static;
//! (b) biaxial compression: top wall at a constant strain rate, lateral walls servo-held at
//!     p_2D, bottom fixed;
//! (c) oedometric cycles: lateral and bottom walls fixed, top wall strain driven to a peak
//!     vertical pressure, back to an unloading one, repeated.
//!
//! Loading advances in strain increments (the snapshot grid): each increment is a whole number
//! of steps, the strain rate being lowered from the one the inertial-number target allows so
//! that increments land exactly on the grid. All pressures here are 2D (N/m, see
//! [`super::config`]).

use super::config::{SynthConfig, SynthToml};
use super::dem::{Dem, StepStats, WallControl};
use crate::frame::WallSide;

/// Steps between two convergence checks of the isotropic relaxation.
const CHECK_EVERY: u64 = 200;

/// The isotropic relaxation did not become static in the allowed steps.
#[derive(Debug, thiserror::Error)]
#[error(
    "isotropic compression not static after {steps} steps: unbalanced ratio {ratio:.2e} \
     (max {max_ratio:.2e}), worst wall stress error {stress_error:.2e}; raise \
     isotropic.max_steps or loosen isotropic.unbalanced_ratio / max_unbalanced_ratio"
)]
pub struct NotStatic {
    pub steps: u64,
    pub ratio: f64,
    pub max_ratio: f64,
    pub stress_error: f64,
}

/// How the isotropic preparation ended.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct IsotropicReport {
    pub steps: u64,
    pub unbalanced_ratio: f64,
    pub max_unbalanced_ratio: f64,
    pub stress_error: f64,
}

/// Largest relative error of the four walls' 2D pressures against `p`.
pub fn wall_stress_error(dem: &Dem, stats: &StepStats, p: f64) -> f64 {
    let walls = dem.walls();
    WallSide::ALL
        .into_iter()
        .map(|side| (stats.wall_force[side as usize] / walls.length(side) - p).abs() / p)
        .fold(0.0, f64::max)
}

/// Compress with four servo walls to the isotropic p_2D, then relax until the unbalanced-force
/// ratios and the wall stress errors are below the configured targets. `progress` sees the
/// state of every check (every `CHECK_EVERY` steps).
pub fn isotropic(
    dem: &mut Dem,
    cfg: &SynthConfig,
    progress: &mut dyn FnMut(&Dem, &IsotropicReport),
) -> Result<IsotropicReport, NotStatic> {
    let iso = &cfg.toml.isotropic;
    let p = cfg.pressure_2d;
    let rate = cfg.strain_rate(iso.inertial_number, p);
    let walls = dem.walls();
    for side in WallSide::ALL {
        let span = match side {
            WallSide::Left | WallSide::Right => walls.width(),
            WallSide::Bottom | WallSide::Top => walls.height(),
        };
        dem.set_wall_control(
            side,
            WallControl::Servo {
                force_per_length: p,
                gain: iso.servo_gain,
                max_speed: 0.5 * rate * span,
            },
        );
    }
    let start = dem.steps();
    loop {
        let stats = dem.run(CHECK_EVERY);
        let report = IsotropicReport {
            steps: dem.steps() - start,
            unbalanced_ratio: stats.unbalanced_ratio(),
            max_unbalanced_ratio: stats.max_unbalanced_ratio(),
            stress_error: wall_stress_error(dem, &stats, p),
        };
        progress(dem, &report);
        if report.unbalanced_ratio < iso.unbalanced_ratio
            && report.max_unbalanced_ratio < iso.max_unbalanced_ratio
            && report.stress_error < iso.stress_tolerance
        {
            return Ok(report);
        }
        if report.steps >= iso.max_steps {
            return Err(NotStatic {
                steps: report.steps,
                ratio: report.unbalanced_ratio,
                max_ratio: report.max_unbalanced_ratio,
                stress_error: report.stress_error,
            });
        }
    }
}

/// Which loading follows the isotropic state.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Test {
    Biaxial {
        increments: u64,
        servo_gain: f64,
        p: f64,
    },
    Oedometric {
        cycles: u32,
        peak: f64,
        unload: f64,
    },
    /// Only the isotropic state.
    None,
}

/// The loading's progress: what a checkpoint must hold to continue it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Loading {
    pub test: Test,
    /// Box height and width at the isotropic state (strain reference).
    pub h0: f64,
    pub w0: f64,
    /// Steps per strain increment and the top wall's speed (m/s).
    pub steps_per_increment: u64,
    pub speed: f64,
    /// Increments done.
    pub increments: u64,
    /// Oedometric: cycles finished, and whether the top wall is compressing.
    pub cycles_done: u32,
    pub compressing: bool,
    pub finished: bool,
}

impl Loading {
    /// The loading of `cfg`, starting from the isotropic state of `dem`.
    pub fn new(dem: &Dem, cfg: &SynthConfig) -> Loading {
        let t: &SynthToml = &cfg.toml;
        let walls = dem.walls();
        let (h0, w0) = (walls.height(), walls.width());
        let p = cfg.pressure_2d;
        let (test, inertial) = match (&t.biaxial, &t.oedometric) {
            (Some(b), _) => (
                Test::Biaxial {
                    increments: (b.total_strain / t.snapshots.strain_increment).round() as u64,
                    servo_gain: b.servo_gain,
                    p,
                },
                b.inertial_number,
            ),
            (None, Some(o)) => (
                Test::Oedometric {
                    cycles: o.cycles as u32,
                    peak: o.peak_pressure_n_per_m,
                    unload: o.unload_pressure_n_per_m.unwrap_or(p),
                },
                o.inertial_number,
            ),
            (None, None) => (Test::None, 1.0),
        };
        let rate = cfg.strain_rate(inertial, p);
        let d_eps = t.snapshots.strain_increment;
        let steps_per_increment = (d_eps / (rate * dem.dt())).ceil().max(1.0) as u64;
        let speed = d_eps * h0 / (steps_per_increment as f64 * dem.dt());
        Loading {
            test,
            h0,
            w0,
            steps_per_increment,
            speed,
            increments: 0,
            cycles_done: 0,
            compressing: true,
            finished: matches!(test, Test::None),
        }
    }

    /// Set the walls' controls for the current phase of the loading.
    pub fn apply_controls(&self, dem: &mut Dem) {
        let top = if self.finished {
            WallControl::Fixed
        } else if self.compressing {
            WallControl::Velocity(-self.speed)
        } else {
            WallControl::Velocity(self.speed)
        };
        dem.set_wall_control(WallSide::Top, top);
        dem.set_wall_control(WallSide::Bottom, WallControl::Fixed);
        let lateral = match self.test {
            Test::Biaxial { servo_gain, p, .. } if !self.finished => WallControl::Servo {
                force_per_length: p,
                gain: servo_gain,
                max_speed: 5.0 * self.speed / self.h0 * self.w0,
            },
            _ => WallControl::Fixed,
        };
        dem.set_wall_control(WallSide::Left, lateral);
        dem.set_wall_control(WallSide::Right, lateral);
    }

    /// Run one strain increment (an oedometric test may finish inside it and stop there).
    pub fn advance(&mut self, dem: &mut Dem) {
        if self.finished {
            return;
        }
        self.apply_controls(dem);
        match self.test {
            Test::Biaxial { increments, .. } => {
                dem.run(self.steps_per_increment);
                self.increments += 1;
                self.finished = self.increments >= increments;
            }
            Test::Oedometric {
                cycles,
                peak,
                unload,
            } => {
                let mut left = self.steps_per_increment;
                while left > 0 && !self.finished {
                    let compressing = self.compressing;
                    let width = dem.walls().width();
                    let done = dem.run_while(left, |s| {
                        let p_top = s.wall_force[WallSide::Top as usize] / width;
                        if compressing {
                            p_top < peak
                        } else {
                            p_top > unload
                        }
                    });
                    left -= done;
                    if left > 0 || self.turning_point(dem, peak, unload) {
                        self.turn(cycles);
                        self.apply_controls(dem);
                    }
                }
                self.increments += 1;
            }
            Test::None => self.finished = true,
        }
        if self.finished {
            self.apply_controls(dem);
        }
    }

    /// Whether the last step of a completed increment reached the current phase's target.
    fn turning_point(&self, dem: &Dem, peak: f64, unload: f64) -> bool {
        let p_top = dem.last_stats().wall_force[WallSide::Top as usize] / dem.walls().width();
        if self.compressing {
            p_top >= peak
        } else {
            p_top <= unload
        }
    }

    /// Reverse the top wall; an unloading that ends completes a cycle.
    fn turn(&mut self, cycles: u32) {
        if self.compressing {
            self.compressing = false;
        } else {
            self.cycles_done += 1;
            self.compressing = true;
            self.finished = self.cycles_done >= cycles;
        }
    }

    /// Vertical and horizontal strains since the isotropic state (compression positive).
    pub fn strains(&self, dem: &Dem) -> (f64, f64) {
        let w = dem.walls();
        (
            (self.w0 - w.width()) / self.w0,
            (self.h0 - w.height()) / self.h0,
        )
    }
}
