//! Measured overlaps as evidence: the admissible forces closest to the elastic forces the
//! measured gaps show, shrunk toward the compatible forces as far as the gaps are noisy.
//!
//! Equilibrium under the wall loads fixes the part of the contact forces that the network's
//! geometry determines; what it leaves free is a self-stress (h dimensions, the force
//! indeterminacy). The compatible start ([`super::compatible`]) takes the self-stress of least
//! complementary energy: springs unstretched at the measured geometry. But real contacts are
//! stretched there: f_n = k_n x overlap, and the pictures measure each overlap as -gap to
//! about `gap_sigma` (at kappa 1000 and 0.15 mm pixels the overlaps are 0.11 px on average,
//! the gap error 0.06 px). Springs preloaded by k_n x measured overlap give, after the same
//! selection, the admissible forces closest to those elastic forces (F1); where the gaps are
//! exact this is the truth of a static elastic packing.
//!
//! Noise in the gaps enters F1 only through its self-stress part (the loads fix the rest), so
//! the estimate is F0 + beta (F1 - F0), F0 the compatible forces and beta a Wiener shrinkage
//!   beta = 1 - E|S(noise)|^2 / |S(overlaps)|^2  (clamped to [0, 1]),
//! with S(p) the self-stress that preloads p put into the linear network (every spring stuck,
//! no load; one linear solve), |.| the complementary-energy norm, and the noise preloads those
//! of the gaps re-drawn within their error ([`GeometryNoise`]: centres and radii moved by
//! their own errors, which scatter a gap by gap_sigma; centre errors that move a grain as a
//! whole are mostly absorbed by the network's displacements, radius errors are not, so the
//! split matters). In the linear regime S(overlaps) = F1 - F0, so beta is
//! the share of F1 - F0 that is not noise. F0 and F1 lie in the Coulomb cone, and solved out
//! both balance the loads, so every point between them would be admissible (the damped solves
//! below stop a little short of balance). beta says how far the overlaps could be
//! trusted: 0 when the gaps say nothing beyond their noise (stiff grains, coarse pictures;
//! F1 is then not solved), 1 for exact geometry.
//!
//! F0 and F1 are solved by damped Newton steps ([`DAMPING`]) stopped at the step cap, not out
//! to the least-energy forces: on the 1852-grain MD states that is the more accurate start, and
//! it does not run off along the mechanisms a missed contact leaves; CDM finishes them.
//!
//! k_n is not needed beforehand: it is calibrated per state so that the Weber stress of the
//! forces k_n x measured overlap equals the machine's mean stress (the paper's calibration,
//! applied to the overlaps).

use super::compatible::{
    CompatibleOptions, compatible_forces, compatible_with_preload, complementary_energy,
    linear_self_stress,
};
use super::{CdmError, CdmProblem};
use crate::forces::calibrate::measured_mean;
use crate::frame::{Body, Contact, ContactForce, Grain, Walls};
use crate::mechanics::weber_stress;
use rand::SeedableRng;
use rand_distr::{Distribution, StandardNormal};
use rand_pcg::Pcg64;
use rayon::prelude::*;

/// Damping of the F0 and F1 Newton solves and of beta's linear solves, as a fraction of the
/// stuck stiffness ([`CompatibleOptions::damping`]; 1e-6 solves to the least-energy forces).
/// Damped steps and the 30-step cap stop the solves short of the least-energy forces, nearer
/// the linear network they start from, and CDM finishes them; measured on the 1852-grain MD
/// states with gaps re-drawn as pictures measure them, this is more accurate than solving them
/// out (docs/STAGES.md, Forces): at kappa 1000 / 10000 the error falls from 0.109 / 0.187 to
/// 0.105 / 0.174, and with the loosest 5 % of the contacts missing the start keeps r_n 0.972
/// instead of 0.83 (the undamped iterates run off along the mechanism the missing contacts
/// leave). The same damping in the potential (ground springs, solved out) is worse (0.111).
pub const DAMPING: f64 = 3e-3;

/// Re-drawn geometries per state in the pipeline: each costs one linear solve, and the noise
/// energy is a sum over the h self-stress directions, so two put beta within a few per cent.
pub const NOISE_DRAWS: usize = 2;

/// The measurement error of the geometry: the standard deviations of each grain's centre
/// coordinates and of its radius (m), independent per grain. A gap (two centres along the
/// normal, two radii) then scatters by sqrt(2 centre^2 + 2 radius^2).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct GeometryNoise {
    pub centre_m: f64,
    pub radius_m: f64,
}

impl GeometryNoise {
    /// A gap error `gap_m` shared evenly: centres and radii both off by gap / 2.
    pub fn even(gap_m: f64) -> GeometryNoise {
        GeometryNoise {
            centre_m: 0.5 * gap_m,
            radius_m: 0.5 * gap_m,
        }
    }

    /// A gap error `gap_m` of which the radii take `radius_m`, the centres the rest; None if
    /// the radius error alone scatters a gap by more than `gap_m` (radius_m > gap_m / sqrt 2).
    pub fn split(gap_m: f64, radius_m: f64) -> Option<GeometryNoise> {
        let centre_sq = 0.5 * gap_m * gap_m - radius_m * radius_m;
        (radius_m >= 0.0 && centre_sq >= 0.0).then(|| GeometryNoise {
            centre_m: centre_sq.sqrt(),
            radius_m,
        })
    }

    /// The standard deviation of a measured gap.
    pub fn gap_m(&self) -> f64 {
        (2.0 * (self.centre_m * self.centre_m + self.radius_m * self.radius_m)).sqrt()
    }

    fn is_valid(&self) -> bool {
        [self.centre_m, self.radius_m]
            .iter()
            .all(|s| s.is_finite() && *s >= 0.0)
    }
}

/// Settings of the overlap estimate.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct OverlapOptions {
    /// The compatible solves (F0, F1); its own gap weighting and damping are not used (the
    /// solves are damped by [`DAMPING`]).
    pub compatible: CompatibleOptions,
    /// The measurement error of centres and radii; zero for exact geometry.
    pub noise: GeometryNoise,
    /// Re-drawn geometries that measure the noise energy, one linear solve each (at least 1
    /// when the noise is not zero and no `beta` is given; [`NOISE_DRAWS`] is the pipeline's).
    pub noise_draws: usize,
    pub seed: u64,
    /// A shrinkage decided elsewhere (e.g. the main solve's, for the members of a force
    /// spread): no noise draws are made.
    pub beta: Option<f64>,
}

/// The estimate and what it rests on.
#[derive(Debug, Clone, PartialEq)]
pub struct OverlapForces {
    /// One per contact (N per rod): F0 + beta (F1 - F0).
    pub forces: Vec<ContactForce>,
    /// The shrinkage toward the compatible forces: 0 = the compatible forces, 1 = F1.
    pub beta: f64,
    /// k_n calibrated on the machine's stress from the measured overlaps (N/m per rod); 0
    /// when the overlaps carry no compressive Weber stress (then beta = 0).
    pub kn_n_m: f64,
    /// Bound on the out-of-balance force of the returned forces, relative to the loads:
    /// (1 - beta) r0 + beta r1 from F0's and F1's (the residual is affine in the forces).
    /// A preloaded solve can stop at its Newton cap short of balance; CDM finishes it.
    pub relative_residual: f64,
    /// Newton steps of the F0 and F1 solves.
    pub newton_steps: usize,
}

/// The overlap estimate of a state (module doc).
pub fn overlap_forces(
    problem: &CdmProblem,
    options: &OverlapOptions,
) -> Result<OverlapForces, CdmError> {
    if !options.noise.is_valid() {
        return Err(CdmError::Setting(
            "overlap start: the centre and radius standard deviations must be finite and >= 0"
                .into(),
        ));
    }
    if options.noise.gap_m() > 0.0 && options.noise_draws == 0 && options.beta.is_none() {
        return Err(CdmError::Setting(
            "overlap start: noisy gaps need at least one noise draw".into(),
        ));
    }
    let compatible = CompatibleOptions {
        gap_sigma_m: None,
        damping: DAMPING,
        ..options.compatible
    };
    let ratio = compatible.tangential_ratio;
    let overlaps: Vec<f64> = problem.contacts.iter().map(|c| -c.gap).collect();
    let kn = calibrated_stiffness(problem, &overlaps);
    let preload: Vec<f64> = overlaps.iter().map(|d| kn * d).collect();
    let beta = match options.beta {
        _ if kn <= 0.0 => 0.0,
        Some(b) => b.clamp(0.0, 1.0),
        None => measured_shrinkage(problem, options, ratio, kn, &preload)?,
    };
    if beta == 0.0 {
        // the overlaps say nothing beyond their noise: the compatible forces, F1 not solved
        let f0 = compatible_forces(problem, &compatible)?;
        return Ok(OverlapForces {
            beta,
            kn_n_m: kn,
            relative_residual: f0.relative_residual,
            newton_steps: f0.newton_steps,
            forces: f0.forces,
        });
    }
    let (f0, f1) = rayon::join(
        || compatible_forces(problem, &compatible),
        || compatible_with_preload(problem, &compatible, &preload),
    );
    let (f0, f1) = (f0?, f1?);
    let forces = f0
        .forces
        .iter()
        .zip(&f1.forces)
        .map(|(a, b)| ContactForce {
            fn_: a.fn_ + beta * (b.fn_ - a.fn_),
            ft: a.ft + beta * (b.ft - a.ft),
        })
        .collect();
    Ok(OverlapForces {
        forces,
        beta,
        kn_n_m: kn,
        relative_residual: (1.0 - beta) * f0.relative_residual + beta * f1.relative_residual,
        newton_steps: f0.newton_steps + f1.newton_steps,
    })
}

/// beta from the linear network (one linear solve each): the self-stress energy of the
/// measured overlaps' preloads against the mean of that of gap noise alone, the preload changes
/// of `noise_draws` re-drawn geometries (none for exact gaps: beta 1).
fn measured_shrinkage(
    problem: &CdmProblem,
    options: &OverlapOptions,
    ratio: f64,
    kn: f64,
    preload: &[f64],
) -> Result<f64, CdmError> {
    let draws = if options.noise.gap_m() > 0.0 {
        options.noise_draws
    } else {
        0
    };
    let noise: Vec<Vec<f64>> = (0..draws)
        .map(|d| {
            let seed = options.seed.wrapping_add(d as u64);
            let moved = redrawn_gaps(problem, options.noise, seed);
            problem
                .contacts
                .iter()
                .zip(moved)
                .map(|(c, g)| -kn * (g - c.gap))
                .collect()
        })
        .collect();
    let energies: Vec<f64> = std::iter::once(preload)
        .chain(noise.iter().map(Vec::as_slice))
        .collect::<Vec<_>>()
        .par_iter()
        .map(|p| {
            let s = linear_self_stress(problem, ratio, p, DAMPING)?;
            Ok(complementary_energy(&s, ratio))
        })
        .collect::<Result<_, CdmError>>()?;
    let noise = match energies.len() {
        1 => 0.0,
        n => energies[1..].iter().sum::<f64>() / (n - 1) as f64,
    };
    Ok(shrinkage(energies[0], noise))
}

/// Wiener shrinkage 1 - noise / measured, clamped to [0, 1]: `measured` is the self-stress
/// energy of the measured overlaps (true self-stress plus noise), `noise` that of noise alone.
pub fn shrinkage(measured: f64, noise: f64) -> f64 {
    if measured <= 0.0 {
        return 0.0;
    }
    (1.0 - noise / measured).clamp(0.0, 1.0)
}

/// k_n such that the Weber mean stress of k_n x overlap (normal forces only, a contact whose
/// measured gap is open carrying none) equals the machine's mean stress (over the axes it
/// measures, [`CdmProblem::measured_axes`]); 0 when no contact is
/// measured closed. Counting the open ones as tension would bias k_n up by the near pairs a
/// detection threshold adds: on the 1852-grain pictures (1 % threshold, 11.6 % spurious
/// contacts) 5.8-6.5e7 instead of 5.1e7 against the MD's 5e7.
pub fn calibrated_stiffness(problem: &CdmProblem, overlaps: &[f64]) -> f64 {
    let unit: Vec<ContactForce> = overlaps
        .iter()
        .map(|&o| ContactForce {
            fn_: o.max(0.0),
            ft: 0.0,
        })
        .collect();
    let w = weber_stress(
        problem.grains,
        problem.contacts,
        &unit,
        &problem.walls,
        problem.material.rod_length_m,
    );
    let axes = problem.measured_axes();
    let weber = measured_mean([w[0][0], w[1][1]], axes);
    let machine = measured_mean(
        [problem.stress.sigma_xx_pa, problem.stress.sigma_yy_pa],
        axes,
    );
    if weber > 0.0 && machine > 0.0 {
        machine / weber
    } else {
        0.0
    }
}

/// Every contact's gap on a geometry re-drawn within its error (the walls stay).
fn redrawn_gaps(problem: &CdmProblem, noise: GeometryNoise, seed: u64) -> Vec<f64> {
    let grains = redraw(problem.grains, noise, seed);
    rebuild(problem.contacts, &grains, &problem.walls)
        .iter()
        .map(|c| c.gap)
        .collect()
}

/// Grains as a measurement within its error sees them: each centre moved by N(0, centre) along
/// x and y and each radius by N(0, radius) (lost grains, NaN, stay lost; nothing moves for a
/// zero error).
pub fn redraw(grains: &[Grain], noise: GeometryNoise, seed: u64) -> Vec<Grain> {
    if noise.gap_m() <= 0.0 {
        return grains.to_vec();
    }
    let mut rng = Pcg64::seed_from_u64(seed);
    let mut z = || -> f64 { StandardNormal.sample(&mut rng) };
    grains
        .iter()
        .map(|g| Grain {
            centre: [
                g.centre[0] + noise.centre_m * z(),
                g.centre[1] + noise.centre_m * z(),
            ],
            radius: g.radius + noise.radius_m * z(),
            theta: g.theta,
        })
        .collect()
}

/// The same pairs rebuilt on other grain positions (normals, points and gaps follow them).
pub fn rebuild(contacts: &[Contact], grains: &[Grain], walls: &Walls) -> Vec<Contact> {
    contacts
        .iter()
        .map(|c| match c.j {
            Body::Grain(j) => Contact::between_grains(c.i, &grains[c.i], j, &grains[j]),
            Body::Wall(side) => Contact::with_wall(c.i, &grains[c.i], side, walls),
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::{GeometryNoise, redraw, shrinkage};
    use crate::frame::Grain;

    #[test]
    fn shrinkage_is_the_signal_share_of_the_measured_energy() {
        assert_eq!(shrinkage(4.0, 1.0), 0.75);
        assert_eq!(shrinkage(4.0, 0.0), 1.0);
        // noise that explains all of it, or more (a draw above the measurement), or nothing
        assert_eq!(shrinkage(1.0, 1.0), 0.0);
        assert_eq!(shrinkage(1.0, 3.0), 0.0);
        assert_eq!(shrinkage(0.0, 0.0), 0.0);
    }

    #[test]
    fn a_split_keeps_the_gap_error_and_refuses_a_radius_error_above_it() {
        let even = GeometryNoise::even(0.07);
        assert!((even.gap_m() - 0.07).abs() < 1e-15);
        let s = GeometryNoise::split(0.07, 0.021).unwrap();
        assert!((s.gap_m() - 0.07).abs() < 1e-15);
        assert!((s.centre_m - (0.5 * 0.07f64.powi(2) - 0.021f64.powi(2)).sqrt()).abs() < 1e-15);
        assert!(GeometryNoise::split(0.07, 0.05).is_none());
        assert!(GeometryNoise::split(0.07, -0.01).is_none());
    }

    #[test]
    fn a_redraw_moves_found_grains_only_and_nothing_without_an_error() {
        let g = [
            Grain {
                centre: [0.0, 0.0],
                radius: 0.01,
                theta: 0.0,
            },
            Grain {
                centre: [f64::NAN, f64::NAN],
                radius: f64::NAN,
                theta: 0.0,
            },
        ];
        assert_eq!(redraw(&g, GeometryNoise::default(), 3)[0], g[0]);
        let e = GeometryNoise::even(2e-5);
        let moved = redraw(&g, e, 3);
        assert_ne!(moved[0], g[0]);
        assert!(moved[1].radius.is_nan());
        assert_eq!(moved[0], redraw(&g, e, 3)[0]);
        // a radius-only error moves no centre
        let r = GeometryNoise {
            centre_m: 0.0,
            radius_m: 1e-5,
        };
        let moved = redraw(&g, r, 3);
        assert_eq!(moved[0].centre, g[0].centre);
        assert_ne!(moved[0].radius, g[0].radius);
    }
}
