//! Per-contact force uncertainty: the spread of the CDM solution over several randomised
//! Gauss-Seidel orders, which samples the set of static admissible solutions (the force
//! indeterminacy of a hyperstatic network).
//!
//! The members run in parallel (rayon), each serial. Their mean is reported as the estimate:
//! equilibrium is linear and the 2D Coulomb cone convex, so the mean of static admissible
//! solutions is itself static admissible; it sits near the middle of the sampled set.

use super::{CdmError, CdmOptions, CdmProblem, CdmResult, CdmStatus, Seed, SweepOrder, residuals};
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

/// Mean and standard deviation per contact of a set of solutions (population form); zeros for
/// an empty set.
pub fn moments(good: &[&[ContactForce]], n: usize) -> (Vec<ContactForce>, Vec<ContactForce>) {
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
