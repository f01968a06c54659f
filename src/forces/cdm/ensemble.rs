//! Per-contact force uncertainty: the spread of the CDM solution over several randomised
//! Gauss-Seidel orders, which samples the set of static admissible solutions (the force
//! indeterminacy of a hyperstatic network).
//!
//! The members run in parallel (rayon), each serial. Their mean is reported as the estimate:
//! equilibrium is linear and the 2D Coulomb cone convex, so the mean of static admissible
//! solutions is itself static admissible; it sits near the middle of the sampled set.
//!
//! [`compatible_mean`] is the selection rule that uses no truth: pool admissible solutions
//! reached from zero and from the elastic network's forces (random orders), keep
//! the half closest to elastic compatibility (least complementary energy
//! sum fn^2 + ft^2 / (k_t/k_n), uniform stiffness) and average them.

use super::elastic::{ElasticOptions, elastic_network};
use super::{
    CdmError, CdmOptions, CdmProblem, CdmResult, CdmStatus, Fixed, Seed, SweepOrder, residuals,
};
use crate::frame::ContactForce;
use rayon::prelude::*;

/// The sampled solutions of one state.
#[derive(Debug, Clone, PartialEq)]
pub struct Ensemble {
    /// Mean force per contact over the converged members.
    pub mean: Vec<ContactForce>,
    /// Standard deviation of fn and ft per contact over the converged members.
    pub spread: Vec<ContactForce>,
    /// Residuals of the mean forces.
    pub mean_residuals: super::Residuals,
    /// Every member, converged or not.
    pub members: Vec<CdmResult>,
}

impl Ensemble {
    /// Members that converged; only they enter the mean and the spread.
    pub fn converged(&self) -> usize {
        self.members
            .iter()
            .filter(|m| m.status == CdmStatus::Converged)
            .count()
    }
}

/// Solve the state `members` times with random sweep orders seeded `seed, seed + 1, ...`.
pub fn sample(
    problem: &CdmProblem,
    start: &Seed,
    options: &CdmOptions,
    members: usize,
    seed: u64,
) -> Result<Ensemble, CdmError> {
    let runs: Vec<CdmResult> = (0..members as u64)
        .into_par_iter()
        .map(|k| {
            let o = CdmOptions {
                order: SweepOrder::Random { seed: seed + k },
                ..*options
            };
            super::solve(problem, start, &o)
        })
        .collect::<Result<_, _>>()?;
    let good: Vec<&[ContactForce]> = runs
        .iter()
        .filter(|r| r.status == CdmStatus::Converged)
        .map(|r| r.forces.as_slice())
        .collect();
    let (mean, spread) = moments(&good, problem.contacts.len());
    Ok(Ensemble {
        mean_residuals: residuals(problem, &mean, 0.0),
        mean,
        spread,
        members: runs,
    })
}

/// Mean and standard deviation per contact of a set of solutions.
fn moments(good: &[&[ContactForce]], n: usize) -> (Vec<ContactForce>, Vec<ContactForce>) {
    let count = good.len().max(1) as f64;
    let mut mean = vec![ContactForce::default(); n];
    let mut spread = vec![ContactForce::default(); n];
    for r in good {
        for (m, f) in mean.iter_mut().zip(r.iter()) {
            m.fn_ += f.fn_ / count;
            m.ft += f.ft / count;
        }
    }
    for r in good {
        for ((s, m), f) in spread.iter_mut().zip(&mean).zip(r.iter()) {
            s.fn_ += (f.fn_ - m.fn_).powi(2) / count;
            s.ft += (f.ft - m.ft).powi(2) / count;
        }
    }
    for s in &mut spread {
        s.fn_ = s.fn_.sqrt();
        s.ft = s.ft.sqrt();
    }
    (mean, spread)
}

/// Complementary energy of a force set with uniform stiffness (k_n = 1, k_t = ratio).
pub fn complementary_energy(forces: &[ContactForce], tangential_ratio: f64) -> f64 {
    forces
        .iter()
        .map(|f| {
            f.fn_ * f.fn_
                + if tangential_ratio > 0.0 {
                    f.ft * f.ft / tangential_ratio
                } else {
                    0.0
                }
        })
        .sum()
}

/// The selection rule without truth (module doc): `members` random orders from zero and as
/// many from the elastic network, the least-energy half of the converged ones averaged.
/// `Ensemble::members` holds every run; `mean` and `spread` are over the kept half.
pub fn compatible_mean(
    problem: &CdmProblem,
    options: &CdmOptions,
    members: usize,
    seed: u64,
    elastic: &ElasticOptions,
) -> Result<Ensemble, CdmError> {
    let from_zero = sample(
        problem,
        &Seed::zero(problem.contacts.len()),
        options,
        members,
        seed,
    )?;
    let start = Seed {
        forces: elastic_network(problem, elastic)?.forces,
        fixed: Fixed::Nothing,
    };
    let from_elastic = sample(problem, &start, options, members, seed + members as u64)?;
    let mut runs = from_zero.members;
    runs.extend(from_elastic.members);
    let mut good: Vec<(f64, &[ContactForce])> = runs
        .iter()
        .filter(|r| r.status == CdmStatus::Converged)
        .map(|r| {
            (
                complementary_energy(&r.forces, elastic.tangential_ratio),
                r.forces.as_slice(),
            )
        })
        .collect();
    good.sort_by(|a, b| a.0.total_cmp(&b.0));
    let kept: Vec<&[ContactForce]> = good
        .iter()
        .take(good.len().div_ceil(2))
        .map(|g| g.1)
        .collect();
    let (mean, spread) = moments(&kept, problem.contacts.len());
    Ok(Ensemble {
        mean_residuals: residuals(problem, &mean, 0.0),
        mean,
        spread,
        members: runs,
    })
}
