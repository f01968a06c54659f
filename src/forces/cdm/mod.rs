//! CDM: contact forces of one state by non-smooth contact dynamics (paper section 2.2).
//!
//! The grains are rigid disks frozen at the measured positions, with masses
//! density x pi R^2 x rod length; every contact of the detected network is held closed with gap
//! 0 (a measured small gap or overlap must neither create nor destroy load), and carries
//! velocity Signorini + Coulomb. The four walls are bodies, each free along its own normal and
//! loaded by the machine's measured stress (force = sigma x wall length x rod length, inward).
//!
//! Why free loaded walls: at a static state every body, walls included, is in equilibrium, so
//! the wall-contact forces must add up to exactly the machine's wall loads and the Weber
//! stress of the network equals the machine's stress; the solver only has to find the
//! internal distribution. Fixed walls with one driven wall would instead give forces set by
//! how far the driven wall is pushed, with no link to the measured load on the other three.
//! A wall the machine measures no stress on (a lateral wall of an oedometer without a sensor)
//! can be held fixed instead ([`CdmProblem::fixed_walls`]): it takes whatever its contacts push
//! it with, and the stress on it is an output. With both lateral walls fixed the vertical
//! loads alone set the forces, and the network's Weber sigma_xx is the inferred lateral stress.
//!
//! While iterating, the local law lets a contact move by one of two flow rules ([`FlowRule`]):
//! the paper's non-associated Coulomb law, or (the default) the associated one, whose local
//! solve projects onto the Coulomb cone. They share every static solution; the associated one
//! is guaranteed to reach one whenever one exists, the Coulomb one can stall in a sliding
//! mechanism of the frozen packing.
//!
//! Time stepping is Moreau-Jean (theta-method) with frozen geometry. With frozen geometry and
//! closed contacts the problem is homogeneous in dt (velocities and impulses scale with it),
//! so dt = 1 and forces are the step impulses. A step from rest solved to convergence is
//! already static (v+ = 0 gives H P = -dt F_ext); several steps with a bounded number of sweeps
//! each carry the residual momentum forward (a dynamic relaxation of the frozen packing).
//!
//! Convergence is declared only when all of these hold (see [`StopCriteria`]): the relative
//! quadratic change of impulses of the last sweep sqrt(sum dP^2 / sum P^2), the per-grain
//! equilibrium residual |F_i| / <f_n> and torque residual |T_i| / (<f_n> R_i), and the load the
//! network actually transmits (each wall's contact forces against its load; the Weber stress
//! against the machine's is reported with them). The impulse criterion alone is not trusted:
//! with heavy walls it is met long before the wall load has reached the network. A state whose
//! residuals stop improving (no static admissible set for this network and load, e.g. a state
//! caught mid-rearrangement) ends early and is flagged.
//!
//! A missed contact leaves a grain that no static force set can balance: the frozen packing has
//! a mechanism there, and Gauss-Seidel, trying to balance it, drains load from the rest of the
//! network (on the 1852-grain kappa 1000 state with its 5 % loosest contacts removed, r_n falls
//! from the overlap start's 0.972 to 0.916 over 60000 sweeps). So a solve that ends unconverged
//! with a grain out of balance by more than 1 % of <f_n> (a solve converging slowly is a
//! hundred times nearer) holds the grains still far from balance in place (infinite mass: they
//! take whatever their contacts give them) and solves again from the same start
//! ([`CdmOptions::hold_unbalanced`]);
//! the rest of the packing then converges around them, the state is reported as
//! [`CdmStatus::Held`] with the held grains listed, and its residuals are over the other grains.

pub mod compatible;
pub mod elastic;
pub mod ensemble;
pub mod overlaps;
pub mod start;
mod system;
mod tangent;

use crate::frame::{Body, Contact, ContactForce, Grain, WallSide, Walls};
use crate::mechanics::{
    distance_from_equilibrium, grain_resultants, mean_normal_force, weber_stress,
};
use rand::SeedableRng;
use rand_pcg::Pcg64;
use system::{ContactSpec, Inertia, System};
use thiserror::Error;

/// Material and friction of the assembly.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Material {
    /// Grain density (kg/m^3).
    pub density_kg_m3: f64,
    /// Rod length along the line of sight (m).
    pub rod_length_m: f64,
    /// Grain-grain friction coefficient.
    pub mu: f64,
    /// Grain-wall friction coefficient (the walls take no tangential motion).
    pub mu_wall: f64,
}

/// The stresses the machine measured on the walls (Pa, compression positive).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct WallStress {
    pub sigma_xx_pa: f64,
    pub sigma_yy_pa: f64,
}

/// One state to solve: frozen geometry, detected contacts, walls and their measured load.
#[derive(Debug, Clone, Copy)]
pub struct CdmProblem<'a> {
    pub grains: &'a [Grain],
    pub contacts: &'a [Contact],
    pub walls: Walls,
    pub stress: WallStress,
    pub material: Material,
    /// Walls held in place (indexed by `WallSide as usize`), for a wall the machine measures
    /// no stress on: it is not loaded but takes whatever its contacts push it with, so the
    /// stress on it is an output (the network's Weber stress). The others are free along their
    /// normal, loaded by the measured stress.
    pub fixed_walls: [bool; 4],
}

impl CdmProblem<'_> {
    /// Inward load (N per rod) on one wall: sigma x wall length x rod length; 0 on a fixed
    /// wall (it reacts, it is not loaded).
    pub fn wall_load(&self, side: WallSide) -> f64 {
        if self.fixed_walls[side as usize] {
            return 0.0;
        }
        let sigma = match side {
            WallSide::Left | WallSide::Right => self.stress.sigma_xx_pa,
            WallSide::Bottom | WallSide::Top => self.stress.sigma_yy_pa,
        };
        sigma * self.walls.length(side) * self.material.rod_length_m
    }

    /// Whether the machine's stress on each axis (xx, yy) is used: not where both of the
    /// axis's walls are fixed ([`measured_axes`]).
    pub fn measured_axes(&self) -> [bool; 2] {
        measured_axes(self.fixed_walls)
    }
}

/// Whether the machine measures the stress on each axis (xx, yy), given the fixed walls
/// (indexed by `WallSide as usize`): an axis is measured while one of its walls is loaded.
pub fn measured_axes(fixed_walls: [bool; 4]) -> [bool; 2] {
    [
        !(fixed_walls[WallSide::Left as usize] && fixed_walls[WallSide::Right as usize]),
        !(fixed_walls[WallSide::Bottom as usize] && fixed_walls[WallSide::Top as usize]),
    ]
}

/// Order of the contacts within a Gauss-Seidel sweep.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum SweepOrder {
    /// Fixed order, grains by increasing x; with `threads` > 1 the contacts are coloured into
    /// independent blocks (vertical strips) swept in parallel, then the strip borders.
    Ordered { threads: usize },
    /// A fresh random permutation every sweep (serial), from this seed.
    Random { seed: u64 },
}

/// Flow rule of the local law during the iterations. Both have the same static solutions
/// (every body balanced, every force in its Coulomb cone: the flow rule only says how a body
/// would move, and a static solution does not move), so both report the same kind of answer;
/// they differ in which solution the iteration reaches, and whether it reaches one.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum FlowRule {
    /// Moreau's non-associated Coulomb law (the paper, and standard NSCD codes): a contact
    /// slides without opening. A step can then converge to a sliding mechanism of the frozen
    /// packing that the wall loads keep driving, though a static solution exists: Gauss-Seidel
    /// from zero stalls there on the 1852-grain kappa 1000 and 10000 MD states.
    Coulomb,
    /// Associated (normal) flow: the local solve projects the trial impulse onto the Coulomb
    /// cone. A step is then the minimum of a convex energy over the cones, and whenever a
    /// static admissible set exists the load can do no positive work on any admissible
    /// motion, so the unique minimum is rest: Gauss-Seidel, a block coordinate descent of that
    /// energy, converges to a static solution. When none exists it converges to the admissible
    /// forces closest to balance, and the residuals say so.
    Associated,
}

/// Mass given to each wall body.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum WallMass {
    /// This multiple of the total mass of the grains touching that wall.
    TouchingGrains(f64),
    /// This mass (kg) for every wall.
    Kilograms(f64),
}

/// When a state counts as converged: all three must hold.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StopCriteria {
    /// Relative quadratic change of impulses over one sweep.
    pub impulse: f64,
    /// Mean per-grain force residual |F_i| / <f_n> and torque residual |T_i| / (<f_n> R_i).
    pub equilibrium: f64,
    /// Relative error of each wall's transmitted load (the Weber stress is reported, not
    /// tested: at a static solution it differs from the machine's by the wall contacts' offset
    /// from the wall faces, about (wall overlap) / (box width), 1e-3 on a 14-grain-wide box
    /// at kappa = 100).
    pub load: f64,
}

impl Default for StopCriteria {
    fn default() -> Self {
        StopCriteria {
            impulse: 1e-6,
            equilibrium: 1e-5,
            load: 1e-3,
        }
    }
}

/// Solver settings.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CdmOptions {
    pub order: SweepOrder,
    /// Over-relaxation factor omega of the local updates (1 = plain Gauss-Seidel). On MD
    /// packings 1.2-1.5 saves 10-35 % of the sweeps; 1.7 and more can stall where contacts
    /// switch between sticking and sliding.
    pub relaxation: f64,
    /// Theta of the Moreau-Jean scheme, in [0.5, 1].
    pub theta: f64,
    pub flow: FlowRule,
    /// Sweeps per time step; a step also ends when the impulse criterion is met.
    pub sweeps_per_step: usize,
    pub max_sweeps: usize,
    /// Give up (status Stalled) when the static residuals have not improved by 1 % for this
    /// many sweeps.
    pub stall_sweeps: usize,
    /// How often (in sweeps) the equilibrium and load criteria are evaluated.
    pub check_every: usize,
    pub wall_mass: WallMass,
    pub stop: StopCriteria,
    /// When a solve ends unconverged with a grain whose distance from equilibrium
    /// |F_i| / <f_n> is above this, hold in place every grain further than [`HOLD_BEYOND`] of
    /// it and solve again from the same start (at most [`HOLD_ROUNDS`] times, each with the full sweep
    /// budget). None never holds (the paper's solver).
    pub hold_unbalanced: Option<f64>,
}

/// Solves again with more grains held, at most, after an unconverged one.
pub const HOLD_ROUNDS: usize = 2;

/// The grains held are those further from equilibrium than this fraction of
/// [`CdmOptions::hold_unbalanced`] (the grains moving with the one out of balance).
pub const HOLD_BEYOND: f64 = 0.1;

/// Holding is a local repair: when it would hold more than this fraction of the grains, the
/// network is broken beyond it, and the unheld solve is reported (flagged). On the 1852-grain
/// kappa 1000 MD state with its 5 % loosest contacts removed it holds 102 grains (5.5 %); with
/// 10 % removed it would hold 69 %, and there holding only keeps the start (at kappa 10000 with
/// 10 % removed, 71 % held: r_n 0.822, against 0.941 unheld).
pub const HOLD_AT_MOST: f64 = 0.1;

impl Default for CdmOptions {
    fn default() -> Self {
        CdmOptions {
            order: SweepOrder::Ordered { threads: 1 },
            relaxation: 1.0,
            theta: 1.0,
            flow: FlowRule::Associated,
            sweeps_per_step: usize::MAX,
            max_sweeps: 200_000,
            stall_sweeps: 20_000,
            check_every: 20,
            wall_mass: WallMass::TouchingGrains(1.0),
            stop: StopCriteria::default(),
            hold_unbalanced: Some(1e-2),
        }
    }
}

/// Which parts of the starting forces are held fixed (paper Fig. 5b).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Fixed {
    #[default]
    Nothing,
    /// Normal forces stay at their start values; the tangential ones are solved.
    Normal,
    /// Tangential forces stay at their start values; the normal ones are solved.
    Tangential,
}

/// Starting forces (N per rod, one per contact) and what is held fixed.
#[derive(Debug, Clone, PartialEq)]
pub struct Seed {
    pub forces: Vec<ContactForce>,
    pub fixed: Fixed,
}

impl Seed {
    /// The paper's start: every force zero.
    pub fn zero(n_contacts: usize) -> Seed {
        Seed {
            forces: vec![ContactForce::default(); n_contacts],
            fixed: Fixed::Nothing,
        }
    }
}

/// Residuals of a set of forces against what a static solution must satisfy (the equilibrium
/// and torque terms over the grains not held, [`CdmResult::held`]).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Residuals {
    /// Relative quadratic change of impulses in the last sweep.
    pub impulse_change: f64,
    /// Mean and max over grains of |F_i| / <f_n>.
    pub equilibrium_mean: f64,
    pub equilibrium_max: f64,
    /// Mean over grains of |T_i| / (<f_n> R_i).
    pub torque_mean: f64,
    /// Max over the loaded (not fixed) walls of |sum of contact normal forces - load| / load.
    pub wall_load_error: f64,
    /// Relative error of the Weber stress sigma_xx and sigma_yy against the machine's (0 on
    /// an axis whose walls are both fixed: the machine measures nothing there).
    pub weber_error: [f64; 2],
}

impl Residuals {
    /// How far the static criteria are from being met: the largest ratio of residual to its
    /// tolerance (equilibrium, torque, wall loads); at most 1 when they all hold.
    pub fn distance(&self, stop: &StopCriteria) -> f64 {
        (self.equilibrium_mean / stop.equilibrium)
            .max(self.torque_mean / stop.equilibrium)
            .max(self.wall_load_error / stop.load)
    }

    /// Whether every criterion of `stop` holds.
    pub fn meets(&self, stop: &StopCriteria) -> bool {
        self.impulse_change <= stop.impulse
            && self.equilibrium_mean <= stop.equilibrium
            && self.torque_mean <= stop.equilibrium
            && self.wall_load_error <= stop.load
    }
}

/// Whether a state's forces can be reported as a solution.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum CdmStatus {
    /// Every criterion met.
    Converged,
    /// The sweep budget ran out first: the forces are not a static solution.
    NotConverged,
    /// The static residuals stopped improving: no static admissible set was found for this
    /// network and load (e.g. a state caught mid-rearrangement, or fixed forces that cannot
    /// balance); the forces are not a static solution.
    Stalled,
    /// Every criterion met on every grain but [`CdmResult::held`]: those could not be balanced
    /// on this network (a missed contact, or a state caught mid-rearrangement) and were held
    /// in place. The forces balance the rest of the packing; the state is not a clean static
    /// solution, and the held grains' own residuals say how much load their missing support
    /// carries.
    Held,
}

/// Tracks the best static residual seen and when it last improved by 1 %.
#[derive(Debug, Default)]
struct Stall {
    best: Option<f64>,
    improved_at: usize,
}

impl Stall {
    fn stalled(&mut self, distance: f64, sweep: usize, window: usize) -> bool {
        if self.best.is_none_or(|b| distance < 0.99 * b) {
            self.best = Some(distance);
            self.improved_at = sweep;
        }
        sweep - self.improved_at >= window
    }
}

/// Forces of one state and how far they are from a static admissible solution.
#[derive(Debug, Clone, PartialEq)]
pub struct CdmResult {
    /// One per contact of the problem, in its order (N per rod).
    pub forces: Vec<ContactForce>,
    pub status: CdmStatus,
    pub sweeps: usize,
    pub steps: usize,
    /// The sweep at which the impulse criterion alone first declared convergence.
    pub impulse_met_at: Option<usize>,
    pub residuals: Residuals,
    /// Grains held in place because no static force set balanced them (ascending indices;
    /// empty unless [`CdmOptions::hold_unbalanced`] acted).
    pub held: Vec<usize>,
}

/// Input that cannot be solved.
#[derive(Debug, Error, PartialEq)]
pub enum CdmError {
    #[error(
        "contact {contact} refers to grain {grain}, but the state has {grains} grains; rebuild the contact network from this state's grains"
    )]
    GrainOutOfRange {
        contact: usize,
        grain: usize,
        grains: usize,
    },
    #[error(
        "the start has {got} forces for {expected} contacts; give one force per contact, in the contacts' order"
    )]
    SeedLength { expected: usize, got: usize },
    #[error("{0}")]
    Setting(String),
}

/// Solve one state from a seed (use [`Seed::zero`] for the paper's start); an unconverged
/// solve is repeated with its unbalanced grains held (module doc). Sweeps and steps add up
/// over the solves.
pub fn solve(
    problem: &CdmProblem,
    seed: &Seed,
    options: &CdmOptions,
) -> Result<CdmResult, CdmError> {
    validate(problem, seed, options)?;
    let mut held = vec![false; problem.grains.len()];
    let first = solve_holding(problem, seed, options, &held);
    let Some(limit) = options.hold_unbalanced else {
        return Ok(first);
    };
    if first.status == CdmStatus::Converged {
        return Ok(first);
    }
    let most = (HOLD_AT_MOST * problem.grains.len() as f64).floor() as usize;
    let mut out = first.clone();
    for _ in 0..HOLD_ROUNDS {
        if matches!(out.status, CdmStatus::Converged | CdmStatus::Held)
            || !hold_more(problem, &out.forces, limit, &mut held)
        {
            break;
        }
        if held.iter().filter(|&&h| h).count() > most {
            return Ok(CdmResult {
                sweeps: out.sweeps,
                steps: out.steps,
                ..first
            });
        }
        let next = solve_holding(problem, seed, options, &held);
        out = CdmResult {
            sweeps: out.sweeps + next.sweeps,
            steps: out.steps + next.steps,
            impulse_met_at: out.impulse_met_at,
            ..next
        };
    }
    Ok(out)
}

/// If a grain not yet held is further than `limit` from equilibrium (a grain out of balance,
/// not a solve converging slowly), hold it and every grain further than [`HOLD_BEYOND`] of
/// `limit` (those moving with it); whether any were held.
fn hold_more(problem: &CdmProblem, forces: &[ContactForce], limit: f64, held: &mut [bool]) -> bool {
    let eq = distance_from_equilibrium(problem.grains, problem.contacts, forces);
    if !eq.iter().zip(held.iter()).any(|(&e, &h)| !h && e > limit) {
        return false;
    }
    for (h, e) in held.iter_mut().zip(eq) {
        *h |= e > HOLD_BEYOND * limit;
    }
    true
}

/// The Gauss-Seidel sweeps of one solve: the system and the order it sweeps in.
struct Sweeper {
    system: System,
    order: Vec<usize>,
    /// The random order's generator; None for an ordered sweep.
    rng: Option<Pcg64>,
}

impl Sweeper {
    fn new(problem: &CdmProblem, seed: &Seed, options: &CdmOptions, held: &[bool]) -> Sweeper {
        let (threads, rng) = match options.order {
            SweepOrder::Ordered { threads } => (threads, None),
            SweepOrder::Random { seed } => (1, Some(Pcg64::seed_from_u64(seed))),
        };
        let system = System::build(
            &specs(problem, seed),
            &inertia(problem, options, held),
            options.relaxation,
            threads,
            options.flow == FlowRule::Associated,
        );
        Sweeper {
            system,
            order: (0..problem.contacts.len()).collect(),
            rng,
        }
    }

    /// One sweep; the relative quadratic change of impulses it made.
    fn sweep(&mut self) -> f64 {
        let (dp2, p2) = match self.rng.as_mut() {
            Some(r) => self.system.sweep_random(&mut self.order, r),
            None => self.system.sweep(),
        };
        if p2 > 0.0 { (dp2 / p2).sqrt() } else { 0.0 }
    }
}

/// Whether a check of the residuals `r` ends the solve, and as what: `converged` (Converged,
/// or Held with grains held) when every criterion holds, Stalled when the static residuals
/// have stopped improving.
fn verdict(
    r: &Residuals,
    options: &CdmOptions,
    stall: &mut Stall,
    sweeps: usize,
    converged: CdmStatus,
) -> Option<CdmStatus> {
    if r.meets(&options.stop) {
        return Some(converged);
    }
    stall
        .stalled(r.distance(&options.stop), sweeps, options.stall_sweeps)
        .then_some(CdmStatus::Stalled)
}

/// One solve from the seed with the `held` grains in place.
fn solve_holding(
    problem: &CdmProblem,
    seed: &Seed,
    options: &CdmOptions,
    held: &[bool],
) -> CdmResult {
    let mut sweeper = Sweeper::new(problem, seed, options, held);
    let mut out = CdmResult {
        forces: Vec::new(),
        status: CdmStatus::NotConverged,
        sweeps: 0,
        steps: 0,
        impulse_met_at: None,
        residuals: Residuals::default(),
        held: (0..held.len()).filter(|&g| held[g]).collect(),
    };
    let converged = if out.held.is_empty() {
        CdmStatus::Converged
    } else {
        CdmStatus::Held
    };
    let mut impulse_change = f64::INFINITY;
    let mut stall = Stall::default();
    'steps: while out.sweeps < options.max_sweeps {
        sweeper.system.begin_step(options.theta);
        out.steps += 1;
        for _ in 0..options.sweeps_per_step {
            impulse_change = sweeper.sweep();
            out.sweeps += 1;
            let step_done = impulse_change <= options.stop.impulse;
            if step_done && out.impulse_met_at.is_none() {
                out.impulse_met_at = Some(out.sweeps);
            }
            let last = out.sweeps >= options.max_sweeps;
            if out.sweeps.is_multiple_of(options.check_every) || last || step_done {
                let forces = forces_of(&sweeper.system);
                out.residuals = residuals_holding(problem, &forces, impulse_change, held);
                if let Some(status) =
                    verdict(&out.residuals, options, &mut stall, out.sweeps, converged)
                {
                    out.status = status;
                    break 'steps;
                }
            }
            if last {
                break 'steps;
            }
            if step_done {
                continue 'steps;
            }
        }
    }
    out.forces = forces_of(&sweeper.system);
    out.residuals = residuals_holding(problem, &out.forces, impulse_change, held);
    out
}

/// Solve independent states in parallel (rayon), one seed per state; each keeps its own
/// result, so one state that fails to converge is flagged without touching the others.
pub fn solve_all(
    problems: &[CdmProblem],
    seeds: &[Seed],
    options: &CdmOptions,
) -> Vec<Result<CdmResult, CdmError>> {
    use rayon::prelude::*;
    problems
        .par_iter()
        .zip(seeds)
        .map(|(p, s)| solve(p, s, options))
        .collect()
}

fn validate(problem: &CdmProblem, seed: &Seed, options: &CdmOptions) -> Result<(), CdmError> {
    validate_problem(problem)?;
    if seed.forces.len() != problem.contacts.len() {
        return Err(CdmError::SeedLength {
            expected: problem.contacts.len(),
            got: seed.forces.len(),
        });
    }
    let checks = [
        (
            options.relaxation > 0.0 && options.relaxation < 2.0,
            "relaxation must lie in (0, 2)",
        ),
        (
            options.theta >= 0.5 && options.theta <= 1.0,
            "theta must lie in [0.5, 1]",
        ),
        (
            options.sweeps_per_step > 0 && options.check_every > 0,
            "sweeps_per_step and check_every must be >= 1",
        ),
        (
            options.flow == FlowRule::Coulomb || seed.fixed == Fixed::Nothing,
            "the associated flow rule projects both components together, so it cannot hold one \
             fixed; with fixed normal or tangential forces use flow = coulomb",
        ),
        (
            options
                .hold_unbalanced
                .is_none_or(|h| h > 0.0 && h.is_finite()),
            "hold_unbalanced must be a positive distance from equilibrium (or none)",
        ),
        (
            match options.wall_mass {
                WallMass::TouchingGrains(r) => r > 0.0,
                WallMass::Kilograms(m) => m > 0.0,
            },
            "the wall mass must be positive",
        ),
    ];
    first_failure(&checks)
}

fn first_failure(checks: &[(bool, &str)]) -> Result<(), CdmError> {
    match checks.iter().find(|(ok, _)| !ok) {
        Some((_, what)) => Err(CdmError::Setting(format!("CDM setting rejected: {what}"))),
        None => Ok(()),
    }
}

/// Contacts that name existing grains, a usable material and positive radii.
fn validate_problem(problem: &CdmProblem) -> Result<(), CdmError> {
    let n = problem.grains.len();
    for (k, c) in problem.contacts.iter().enumerate() {
        for g in [
            Some(c.i),
            if let Body::Grain(j) = c.j {
                Some(j)
            } else {
                None
            },
        ]
        .into_iter()
        .flatten()
        {
            if g >= n {
                return Err(CdmError::GrainOutOfRange {
                    contact: k,
                    grain: g,
                    grains: n,
                });
            }
        }
    }
    let m = &problem.material;
    first_failure(&[
        (
            m.density_kg_m3 > 0.0 && m.rod_length_m > 0.0,
            "density and rod length must be positive",
        ),
        (
            m.mu >= 0.0 && m.mu_wall >= 0.0,
            "friction coefficients must be >= 0",
        ),
        (
            problem.grains.iter().all(|g| g.radius > 0.0),
            "every grain radius must be positive",
        ),
        (
            problem.fixed_walls.contains(&false),
            "every wall is fixed, so nothing loads the packing: leave at least one wall loaded \
             by its measured stress",
        ),
    ])
}

/// Mass of a grain: density x pi R^2 x rod length.
pub fn grain_mass(g: &Grain, m: &Material) -> f64 {
    m.density_kg_m3 * std::f64::consts::PI * g.radius * g.radius * m.rod_length_m
}

/// Masses and inertias of the bodies; a held grain's and a fixed wall's are infinite (it
/// does not move).
fn inertia(problem: &CdmProblem, options: &CdmOptions, held: &[bool]) -> Inertia {
    let mass: Vec<f64> = problem
        .grains
        .iter()
        .map(|g| grain_mass(g, &problem.material))
        .collect();
    let grain_inertia = problem
        .grains
        .iter()
        .zip(&mass)
        .zip(held)
        .map(|((g, m), &h)| {
            if h {
                f64::INFINITY
            } else {
                0.5 * m * g.radius * g.radius
            }
        })
        .collect();
    let mut touching = [0.0; 4];
    for c in problem.contacts {
        if let Body::Wall(w) = c.j
            && !held[c.i]
        {
            touching[w as usize] += mass[c.i];
        }
    }
    let mean = mass.iter().sum::<f64>() / mass.len().max(1) as f64;
    let free_mass = match options.wall_mass {
        WallMass::TouchingGrains(r) => touching.map(|t| r * if t > 0.0 { t } else { mean }),
        WallMass::Kilograms(m) => [m; 4],
    };
    let wall_mass: [f64; 4] = std::array::from_fn(|w| {
        if problem.fixed_walls[w] {
            f64::INFINITY
        } else {
            free_mass[w]
        }
    });
    let grain_mass = mass
        .iter()
        .zip(held)
        .map(|(&m, &h)| if h { f64::INFINITY } else { m })
        .collect();
    Inertia {
        grain_x: problem.grains.iter().map(|g| g.centre[0]).collect(),
        grain_mass,
        grain_inertia,
        wall_mass,
        wall_impulse: WallSide::ALL.map(|w| problem.wall_load(w)),
    }
}

fn specs(problem: &CdmProblem, seed: &Seed) -> Vec<ContactSpec> {
    let lever = |g: usize, p: [f64; 2]| {
        let c = problem.grains[g].centre;
        (p[0] - c[0]).hypot(p[1] - c[1])
    };
    problem
        .contacts
        .iter()
        .zip(&seed.forces)
        .map(|(c, f)| {
            let (aj, mu) = match c.j {
                Body::Grain(j) => (lever(j, c.point), problem.material.mu),
                Body::Wall(_) => (0.0, problem.material.mu_wall),
            };
            ContactSpec {
                i: c.i,
                j: c.j,
                n: c.normal,
                ai: lever(c.i, c.point),
                aj,
                mu,
                pn: f.fn_,
                pt: f.ft,
                fix_normal: seed.fixed == Fixed::Normal,
                fix_tangential: seed.fixed == Fixed::Tangential,
            }
        })
        .collect()
}

fn forces_of(system: &System) -> Vec<ContactForce> {
    system
        .impulses()
        .into_iter()
        .map(|(fn_, ft)| ContactForce { fn_, ft })
        .collect()
}

/// Residuals of any set of forces on a problem (the impulse change is passed in).
pub fn residuals(problem: &CdmProblem, forces: &[ContactForce], impulse_change: f64) -> Residuals {
    residuals_holding(
        problem,
        forces,
        impulse_change,
        &vec![false; problem.grains.len()],
    )
}

/// [`residuals`] with the equilibrium and torque terms over the grains not `held`.
fn residuals_holding(
    problem: &CdmProblem,
    forces: &[ContactForce],
    impulse_change: f64,
    held: &[bool],
) -> Residuals {
    let grains = problem.grains;
    let eq: Vec<f64> = distance_from_equilibrium(grains, problem.contacts, forces)
        .into_iter()
        .zip(held)
        .filter_map(|(e, &h)| (!h).then_some(e))
        .collect();
    let n = eq.len().max(1) as f64;
    let mean_fn = mean_normal_force(forces);
    let torque_mean = if mean_fn > 0.0 {
        grain_resultants(grains, problem.contacts, forces)
            .iter()
            .zip(grains)
            .zip(held)
            .filter(|(_, h)| !**h)
            .map(|(((_, t), g), _)| t.abs() / (mean_fn * g.radius))
            .sum::<f64>()
            / n
    } else {
        0.0
    };
    let mut on_wall = [0.0; 4];
    for (c, f) in problem.contacts.iter().zip(forces) {
        if let Body::Wall(w) = c.j {
            on_wall[w as usize] += f.fn_;
        }
    }
    let wall_load_error = WallSide::ALL
        .into_iter()
        .filter(|&w| !problem.fixed_walls[w as usize])
        .map(|w| relative_error(on_wall[w as usize], problem.wall_load(w)))
        .fold(0.0, f64::max);
    let s = weber_stress(
        grains,
        problem.contacts,
        forces,
        &problem.walls,
        problem.material.rod_length_m,
    );
    let [xx, yy] = problem.measured_axes();
    let error_if = |measured: bool, got: f64, want: f64| {
        if measured {
            relative_error(got, want)
        } else {
            0.0
        }
    };
    Residuals {
        impulse_change,
        equilibrium_mean: eq.iter().sum::<f64>() / n,
        equilibrium_max: eq.iter().copied().fold(0.0, f64::max),
        torque_mean,
        wall_load_error,
        weber_error: [
            error_if(xx, s[0][0], problem.stress.sigma_xx_pa),
            error_if(yy, s[1][1], problem.stress.sigma_yy_pa),
        ],
    }
}

/// |got - want| / |want|, or |got| when nothing is wanted.
fn relative_error(got: f64, want: f64) -> f64 {
    if want != 0.0 {
        (got - want).abs() / want.abs()
    } else {
        got.abs()
    }
}
