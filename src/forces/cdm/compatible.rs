//! The static admissible forces closest to elastic compatibility: the selection rule of Olsen &
//! Kamrin (among the admissible solutions of rigid contact dynamics, pick the one an elastic
//! packing would carry), solved exactly instead of approximated by a warm start.
//!
//! Among all contact forces that balance every grain and wall under the measured wall loads
//! and lie in the Coulomb cone (f_n >= 0, |f_t| <= mu f_n), this finds the one of least
//! complementary energy sum f_n^2 / k_n + f_t^2 / k_t (uniform k_n, k_t = ratio x k_n). That
//! convex problem is the dual of a unilateral elastic network: springs unstretched at the
//! measured geometry that carry no tension and slide (associated) on the Coulomb cone,
//! minimising the potential energy
//!   Pi(u) = sum_c psi_c(-B_c u) - F_ext . u,  psi(s) = max over f in the cone of f.s - f.C f / 2,
//! whose gradient gives each contact's force f_c = proj_cone(k s_c) (the projection in the
//! energy metric). Pi is convex and once differentiable, so a semismooth Newton method with a
//! backtracking line search converges: each step solves the tangent network (stuck contacts
//! full stiffness, sliding ones the stiffness along their cone edge, open ones none) exactly,
//! by sparse Cholesky on a pattern factorised once (`super::tangent`), started from the
//! linear network.
//!
//! Measured gaps: a detected contact is a guess. With `gap_sigma_m`, each contact's springs are
//! scaled by the probability that its measured gap g is really closed, w = min(1, 2 Phi(-g /
//! sigma)), so the energy minimised is sum (f_n^2 / k_n + f_t^2 / k_t) / w. A contact that
//! the pictures show open then carries load only where the packing cannot do without it. The
//! admissible set is unchanged; only the selection within it moves.
//!
//! Its forces are static admissible up to the tolerance, so CDM started from them stops
//! almost at once; what they add over the linear elastic start is that no tension or excess
//! friction has to be projected away by Gauss-Seidel, which loses compatibility. The scale of
//! k_n drops out (the forces scale with the loads); only k_t / k_n matters.

use super::elastic::{Row, dot, loads, rows, tangent_diagonal};
use super::tangent::TangentNetwork;
use super::{CdmError, CdmProblem};
use crate::frame::ContactForce;

/// Settings of the compatible-forces solve.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CompatibleOptions {
    /// k_t / k_n.
    pub tangential_ratio: f64,
    /// Stop when the out-of-balance force |F_ext + B^T f| <= tolerance |F_ext|.
    pub tolerance: f64,
    /// Damping of the Newton steps: the tangent network of each step gets this fraction of
    /// the stuck stiffness on its diagonal (Levenberg-Marquardt). The default 1e-6 only keeps
    /// the grains held by open or sliding contacts from making it singular, so the solve
    /// converges to the least-energy forces; a larger value shortens the steps along the
    /// network's soft modes, and a solve stopped at `max_newton` then stays nearer its linear
    /// start (what the overlap start uses, [`super::overlaps::DAMPING`]).
    pub damping: f64,
    /// Newton steps at most. Near a mechanism of the frozen network (a direction along which
    /// the loads work while every contact opens) the potential keeps falling slowly and the
    /// residual stalls near 1e-4; the forces are then close to admissible and CDM started from
    /// them finishes the job (tens of sweeps undamped; thousands after damped steps, which stop
    /// farther from balance).
    pub max_newton: usize,
    /// Standard deviation of the measured gaps (m), or None. With it, a contact whose measured
    /// gap g is positive is softened by the probability that it is really closed,
    /// w = min(1, 2 Phi(-g / sigma)) (the springs of both directions scaled by w): a detected
    /// contact that images show open carries load only if the packing needs it there.
    pub gap_sigma_m: Option<f64>,
}

impl Default for CompatibleOptions {
    fn default() -> Self {
        CompatibleOptions {
            tangential_ratio: 0.5,
            tolerance: 1e-7,
            damping: 1e-6,
            max_newton: 30,
            gap_sigma_m: None,
        }
    }
}

/// The compatible forces and how well they were found.
#[derive(Debug, Clone, PartialEq)]
pub struct Compatible {
    /// One per contact (N per rod).
    pub forces: Vec<ContactForce>,
    pub newton_steps: usize,
    /// |F_ext + B^T f| / |F_ext| at the end.
    pub relative_residual: f64,
    /// Contacts that carry no force (the network opens them) and that slide.
    pub open: usize,
    pub sliding: usize,
}

/// Complementary energy of a force set with uniform stiffness (k_n = 1, k_t = ratio): what the
/// compatible forces minimise over the admissible set.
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

/// How a contact's spring is working at the current displacements.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Mode {
    Stick,
    /// On the cone edge of this sign of f_t.
    Slide(f64),
    Open,
}

/// One contact's force from its closing displacement s = (s_n, s_t) (k_n = 1): the trial
/// force (s_n, k_t s_t) projected onto the Coulomb cone in the metric diag(1, 1 / k_t).
fn project(r: &Row, s: (f64, f64)) -> (ContactForce, Mode) {
    let (sn, st) = s;
    let fn_ = r.kn * sn;
    if r.kt == 0.0 || r.mu == 0.0 {
        return if sn > 0.0 {
            (ContactForce { fn_, ft: 0.0 }, Mode::Stick)
        } else {
            (ContactForce::default(), Mode::Open)
        };
    }
    let ft = r.kt * st;
    if ft.abs() <= r.mu * fn_ {
        return (ContactForce { fn_, ft }, Mode::Stick);
    }
    let sign = ft.signum();
    let alpha = (sn + r.mu * sign * st) / (1.0 / r.kn + r.mu * r.mu / r.kt);
    if alpha > 0.0 {
        let f = ContactForce {
            fn_: alpha,
            ft: sign * r.mu * alpha,
        };
        (f, Mode::Slide(sign))
    } else {
        (ContactForce::default(), Mode::Open)
    }
}

/// psi of a contact (its share of the network's energy) for a force found by `project`.
fn energy(r: &Row, f: &ContactForce, mode: Mode) -> f64 {
    match mode {
        Mode::Open => 0.0,
        Mode::Stick if r.kt > 0.0 => 0.5 * (f.fn_ * f.fn_ / r.kn + f.ft * f.ft / r.kt),
        Mode::Stick => 0.5 * f.fn_ * f.fn_ / r.kn,
        Mode::Slide(_) => 0.5 * f.fn_ * f.fn_ * (1.0 / r.kn + r.mu * r.mu / r.kt),
    }
}

/// The tangent stiffness [a, b, c] (symmetric 2x2 in (n, t)) of a contact in its mode.
fn tangent(r: &Row, mode: Mode) -> [f64; 3] {
    match mode {
        Mode::Open => [0.0, 0.0, 0.0],
        Mode::Stick => [r.kn, 0.0, r.kt],
        Mode::Slide(sign) => {
            let k = 1.0 / (1.0 / r.kn + r.mu * r.mu / r.kt);
            let m = sign * r.mu;
            [k, k * m, k * m * m]
        }
    }
}

/// Forces, modes, potential energy Pi and out-of-balance force F_ext + B^T f at displacements u.
#[derive(Clone)]
struct State {
    forces: Vec<ContactForce>,
    modes: Vec<Mode>,
    potential: f64,
    residual: Vec<f64>,
}

fn state(rows: &[Row], f_ext: &[f64], u: &[f64]) -> State {
    let mut residual = f_ext.to_vec();
    let mut potential = -dot(f_ext, u);
    let mut forces = Vec::with_capacity(rows.len());
    let mut modes = Vec::with_capacity(rows.len());
    for r in rows {
        let (dn, dt) = r.delta(u);
        let (f, mode) = project(r, (r.preload - dn, -dt));
        potential += energy(r, &f, mode);
        r.add_transpose(&mut residual, f.fn_, f.ft);
        forces.push(f);
        modes.push(mode);
    }
    State {
        forces,
        modes,
        potential,
        residual,
    }
}

/// The diagonal shift of every tangent network: the fraction `damping` of each dof's stuck
/// stiffness ([`CompatibleOptions::damping`]).
fn tangent_shift(rows: &[Row], dofs: usize, damping: f64) -> Vec<f64> {
    tangent_diagonal(rows, dofs, |_, r| [r.kn, 0.0, r.kt])
        .iter()
        .map(|k| damping * k)
        .collect()
}

/// Solve the tangent network for the Newton step, A du = rhs with A the tangent stiffness of
/// the contacts in their modes plus `shift` ([`tangent_shift`]); None if its factorisation
/// fails (not positive definite to round-off).
fn newton_step(
    network: &TangentNetwork,
    rows: &[Row],
    modes: &[Mode],
    shift: &[f64],
    rhs: &[f64],
) -> Option<Vec<f64>> {
    let d: Vec<[f64; 3]> = rows
        .iter()
        .zip(modes)
        .map(|(r, &m)| tangent(r, m))
        .collect();
    network.solve(rows, &d, shift, rhs)
}

/// The weight of a contact of measured gap `gap`: min(1, 2 Phi(-gap / sigma)) = erfc(x / sqrt 2)
/// for x = gap / sigma > 0, floored at [`MIN_WEIGHT`] so that no spring vanishes (which would
/// leave the tangent network ill-conditioned).
pub fn gap_weight(gap: f64, sigma: f64) -> f64 {
    let x = gap / sigma;
    if x <= 0.0 {
        1.0
    } else {
        erfc(x / std::f64::consts::SQRT_2).max(MIN_WEIGHT)
    }
}

/// The smallest gap weight.
pub const MIN_WEIGHT: f64 = 1e-3;

/// erfc(z) for z >= 0, Abramowitz & Stegun 7.1.26 (absolute error <= 1.5e-7).
fn erfc(z: f64) -> f64 {
    const P: f64 = 0.327_591_1;
    const A: [f64; 5] = [
        0.254_829_592,
        -0.284_496_736,
        1.421_413_741,
        -1.453_152_027,
        1.061_405_429,
    ];
    let t = 1.0 / (1.0 + P * z);
    let poly = A.iter().rev().fold(0.0, |acc, a| acc * t + a) * t;
    poly * (-z * z).exp()
}

fn weigh_by_gap(rows: &mut [Row], problem: &CdmProblem, sigma: f64) -> Result<(), CdmError> {
    if sigma.is_nan() || sigma <= 0.0 || sigma.is_infinite() {
        return Err(CdmError::Setting(
            "compatible forces: the gap standard deviation must be > 0".into(),
        ));
    }
    for (r, c) in rows.iter_mut().zip(problem.contacts) {
        let w = gap_weight(c.gap, sigma);
        r.kn *= w;
        r.kt *= w;
    }
    Ok(())
}

/// The static admissible forces of least complementary energy (module doc).
pub fn compatible_forces(
    problem: &CdmProblem,
    options: &CompatibleOptions,
) -> Result<Compatible, CdmError> {
    solve(problem, options, None)
}

/// The same selection with springs that already carry `preload_n[c]` (N per rod, k_n x the
/// measured overlap) at the measured geometry: the admissible forces closest, in
/// complementary energy, to those elastic forces (what [`super::overlaps`] builds on). With
/// zero preloads this is [`compatible_forces`].
pub fn compatible_with_preload(
    problem: &CdmProblem,
    options: &CompatibleOptions,
    preload_n: &[f64],
) -> Result<Compatible, CdmError> {
    if preload_n.len() != problem.contacts.len() || preload_n.iter().any(|p| !p.is_finite()) {
        return Err(CdmError::Setting(format!(
            "compatible forces: {} finite preloads needed, one per contact, {} given",
            problem.contacts.len(),
            preload_n.len()
        )));
    }
    solve(problem, options, Some(preload_n))
}

fn solve(
    problem: &CdmProblem,
    options: &CompatibleOptions,
    preload_n: Option<&[f64]>,
) -> Result<Compatible, CdmError> {
    if !(options.tangential_ratio > 0.0 && options.tolerance > 0.0 && is_damping(options.damping)) {
        return Err(CdmError::Setting(
            "compatible forces: the tangential ratio and the tolerance must be > 0, the damping \
             in (0, 1]"
                .into(),
        ));
    }
    super::validate_problem(problem)?;
    let (mut rows, dofs) = rows(problem, options.tangential_ratio);
    if let Some(sigma) = options.gap_sigma_m {
        weigh_by_gap(&mut rows, problem, sigma)?;
    }
    if let Some(p) = preload_n {
        for (r, p) in rows.iter_mut().zip(p) {
            r.preload = *p;
        }
    }
    let f_ext = loads(problem, dofs);
    let shift = tangent_shift(&rows, dofs, options.damping);
    let network = TangentNetwork::new(&rows, dofs)?;
    // The Newton start: the linear network, every spring stuck, balancing what the loads and
    // the preloads leave out of balance at the measured geometry.
    let stuck = vec![Mode::Stick; rows.len()];
    let at_rest = state(&rows, &f_ext, &vec![0.0; dofs]).residual;
    let mut u =
        newton_step(&network, &rows, &stuck, &shift, &at_rest).ok_or_else(not_positive_definite)?;
    let mut s = state(&rows, &f_ext, &u);
    let norm = dot(&f_ext, &f_ext).sqrt().max(f64::MIN_POSITIVE);
    let mut steps = 0;
    let mut best = Best::default();
    while steps < options.max_newton
        && dot(&s.residual, &s.residual).sqrt() > options.tolerance * norm
    {
        best.record(&s);
        // a failed factorisation ends the solve at its best iterate, as a stalled line search does
        let Some(du) = newton_step(&network, &rows, &s.modes, &shift, &s.residual) else {
            break;
        };
        steps += 1;
        match line_search(&rows, &f_ext, &u, &du, &s) {
            Some((next, moved)) => {
                u = moved;
                s = next;
            }
            None => break,
        }
    }
    best.record(&s);
    let s = best.state.unwrap_or(s);
    let relative_residual = dot(&s.residual, &s.residual).sqrt() / norm;
    Ok(Compatible {
        open: s.modes.iter().filter(|m| **m == Mode::Open).count(),
        sliding: s
            .modes
            .iter()
            .filter(|m| matches!(m, Mode::Slide(_)))
            .count(),
        forces: s.forces,
        newton_steps: steps,
        relative_residual,
    })
}

/// The self-stress that preloads alone put into the linear network (every spring stuck, no
/// cone, no external load): the forces K (s0 - B u) with u balancing them. This is the part of
/// a preload the loads do not fix, in the linear regime: what [`super::overlaps`] uses to
/// measure how much of F1 - F0 gap noise explains, at the cost of one linear solve. The
/// network's diagonal carries `damping` as a Newton step's does.
pub fn linear_self_stress(
    problem: &CdmProblem,
    tangential_ratio: f64,
    preload_n: &[f64],
    damping: f64,
) -> Result<Vec<ContactForce>, CdmError> {
    if preload_n.len() != problem.contacts.len() || !is_damping(damping) {
        return Err(CdmError::Setting(
            "linear self-stress: one preload per contact and a damping in (0, 1] needed".into(),
        ));
    }
    let (rows, dofs) = rows(problem, tangential_ratio);
    let shift = tangent_shift(&rows, dofs, damping);
    let mut rhs = vec![0.0; dofs];
    for (r, p) in rows.iter().zip(preload_n) {
        r.add_transpose(&mut rhs, r.kn * p, 0.0);
    }
    let stuck = vec![Mode::Stick; rows.len()];
    let network = TangentNetwork::new(&rows, dofs)?;
    let u = newton_step(&network, &rows, &stuck, &shift, &rhs).ok_or_else(not_positive_definite)?;
    Ok(rows
        .iter()
        .zip(preload_n)
        .map(|(r, p)| {
            let (dn, dt) = r.delta(&u);
            ContactForce {
                fn_: r.kn * (p - dn),
                ft: -r.kt * dt,
            }
        })
        .collect())
}

fn is_damping(d: f64) -> bool {
    d > 0.0 && d <= 1.0
}

fn not_positive_definite() -> CdmError {
    CdmError::Setting(
        "compatible forces: the linear contact network is not positive definite; check the \
         state's grains and contacts for NaN or zero radii"
            .into(),
    )
}

/// The iterate of least out-of-balance force seen: what the solve returns. Semismooth Newton
/// does not lower the residual at every step (it can rise several times over while the open
/// and sliding contacts settle, then converge), and on a network with a mechanism the loads
/// can work along (no admissible set: e.g. a detected network with missing grains) the
/// iterates run off along the mechanism with a growing residual: the last iterate is then not
/// the best start for CDM.
#[derive(Default)]
struct Best {
    state: Option<State>,
    residual: f64,
}

impl Best {
    fn record(&mut self, s: &State) {
        let r = dot(&s.residual, &s.residual).sqrt();
        if self.state.is_none() || r < self.residual {
            self.residual = r;
            self.state = Some(s.clone());
        }
    }
}

/// Backtracking (Armijo) along du from u; None when no step lowers Pi (the minimum is reached
/// to round-off).
fn line_search(
    rows: &[Row],
    f_ext: &[f64],
    u: &[f64],
    du: &[f64],
    s: &State,
) -> Option<(State, Vec<f64>)> {
    let slope = dot(&s.residual, du);
    if slope.is_nan() || slope <= 0.0 {
        return None;
    }
    let mut t = 1.0;
    for _ in 0..40 {
        let moved: Vec<f64> = u.iter().zip(du).map(|(a, b)| a + t * b).collect();
        let next = state(rows, f_ext, &moved);
        if next.potential <= s.potential - 1e-4 * t * slope {
            return Some((next, moved));
        }
        t *= 0.5;
    }
    None
}

#[cfg(test)]
mod tests {
    use super::gap_weight;

    #[test]
    fn the_gap_weight_is_one_for_overlaps_and_falls_with_the_gap() {
        let sigma = 0.1;
        assert_eq!(gap_weight(-0.05, sigma), 1.0);
        assert_eq!(gap_weight(0.0, sigma), 1.0);
        // 2 Phi(-1) = 0.317, 2 Phi(-2) = 0.046, within the logistic approximation.
        assert!((gap_weight(0.1, sigma) - 0.317_311).abs() < 1e-6);
        assert!((gap_weight(0.2, sigma) - 0.045_500).abs() < 1e-6);
        assert_eq!(gap_weight(10.0, sigma), super::MIN_WEIGHT);
        let w: Vec<f64> = (0..20)
            .map(|k| gap_weight(0.02 * k as f64, sigma))
            .collect();
        assert!(w.windows(2).all(|p| p[1] <= p[0]));
    }
}
