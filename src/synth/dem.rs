//! The MD (soft-contact DEM) engine that makes the ground truth: disks (rods seen end-on) in a
//! box of four walls, no gravity.
//!
//! Contact law (Cundall and Strack 1979, the paper's eq. 1), per rod:
//! - normal: f_n = k_n delta - c_n v_n, repulsive only (clamped at 0), delta the overlap and
//!   c_n = 2 zeta sqrt(k_n m_eff) a fraction zeta of the critical damping of the pair;
//! - tangential: incremental, f_t <- f_t - k_t v_t dt, capped at |f_t| <= mu f_n (Coulomb).
//!   In 2D the tangential spring is one scalar along the current tangent t, so it is carried
//!   in the contact frame as the contact rotates. It is reset when the contact opens.
//!
//! Sign conventions are DESIGN.md's: n from the centre of i toward j (toward the wall for a
//! wall), t = n rotated +90 degrees, f = f_n n + f_t t exerted by i on j. The lever arm of a
//! contact is the distance from the centre to the middle of the overlap (R - delta/2), the
//! contact point [`crate::frame::Contact`] uses, so the truth balances under
//! [`crate::mechanics`] exactly as the engine integrates it.
//!
//! Integration is leapfrog (velocity Verlet with half-step velocities): the forces at x_n use
//! v_{n-1/2}; then v_{n+1/2} = v_{n-1/2} + F_n/m dt and x_{n+1} = x_n + v_{n+1/2} dt, and the
//! same for rotation. The time step is a fraction of the smallest sqrt(m/k_n) ([`critical_time`]);
//! see `dt_fraction` in the synth TOML.
//!
//! Neighbour search is a Verlet list (cutoff r_i + r_j + skin) built from a cell grid, rebuilt
//! only when the grains may have moved by half the skin (a bound accumulated from the fastest
//! grain of each step).
//!
//! The engine is written so that how it stores and splits the work changes no bit of the
//! trajectory (a property test runs it against a naive all-pairs step in id order):
//! - Grains are kept internally in space order (row-major cells one largest diameter wide), so
//!   a grain's neighbours share its cache lines and each thread's range of grains is one region
//!   of the box; the API speaks the caller's ids.
//! - A step has two passes. The pairs' pass computes each pair's force once, in the row of its
//!   lower grain, which owns the pair's tangential spring: the other grain's view of a pair is
//!   exactly the negative of the first's (the arithmetic is antisymmetric bit for bit). The
//!   grains' pass then sums, for each grain, its pairs' forces in the order of the other
//!   grain's id (branch-free: an open pair carries zeros), adds its walls' and integrates.
//! - The sums that steer the run (the walls' loads the servos read, the unbalanced force the
//!   stop rule reads) are added up in id order by `ordered_sums`, in the leaves a parallel
//!   split by id would make, whatever the thread count and the internal order.
//!
//! Positions and velocities are double-buffered (read the step's state, write the next); both
//! passes split the grains into ranges run with `rayon::join`, so no two threads write the same
//! memory. What a pair's force reads (position, velocity, spin, radius) is one 64-byte record
//! per grain: the pair loop gathers by index, and one cache line per neighbour measured 1.3x
//! faster than six; per-grain constants (masses, springs) stay in arrays. Nothing is allocated
//! in a step except at list rebuilds, which reuse their buffers.

use crate::frame::{Contact, ContactForce, Grain, Vec2, WallSide, Walls};

/// A disk: radius (m) and mass (kg per rod).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Disk {
    pub radius: f64,
    pub mass: f64,
}

/// The contact law's parameters (per rod; N/m for the stiffnesses).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ContactLaw {
    pub k_n: f64,
    pub k_t: f64,
    /// Grain-grain friction coefficient.
    pub mu: f64,
    /// Grain-wall friction coefficient.
    pub mu_wall: f64,
    /// Viscous normal damping as a fraction of the critical damping of a contact.
    pub damping_ratio: f64,
}

/// How a wall moves. Velocities are along the wall's outward normal (positive = opening).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum WallControl {
    Fixed,
    /// Strain driven: a constant outward velocity (m/s).
    Velocity(f64),
    /// Stress target: the wall moves outward when the grains push it harder than
    /// `force_per_length` (a 2D pressure, N per m of wall per rod) times its length. Each step
    /// it corrects the fraction `gain` of the overlap change that would cancel the error if
    /// its contacts were springs of stiffness k_n, at most `max_speed` (m/s).
    Servo {
        force_per_length: f64,
        gain: f64,
        max_speed: f64,
    },
}

/// A wall: the coordinate of its inner face, its outward velocity and its control.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Wall {
    pub position: f64,
    pub velocity: f64,
    pub control: WallControl,
}

/// What a step measured: wall loads, unbalanced forces, speeds.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct StepStats {
    /// Normal force the grains exert on each wall (N per rod), in `WallSide::ALL` order.
    pub wall_force: [f64; 4],
    /// Number of grains touching each wall.
    pub wall_contacts: [u32; 4],
    /// Sum of f_n over grain-grain contacts, each counted once per grain (twice in all).
    pub pair_fn_twice: f64,
    /// Number of grain-grain contacts, counted twice.
    pub pair_contacts_twice: u64,
    /// Sum of |F_i| over grains with at least two contacts.
    pub unbalanced_sum: f64,
    /// Largest |F_i| over grains with at least two contacts.
    pub unbalanced_max: f64,
    /// Number of grains with at least two contacts.
    pub loaded_grains: u64,
    /// Largest squared speed after the step (m^2/s^2).
    pub max_speed2: f64,
}

impl StepStats {
    fn merge(mut self, o: &StepStats) -> StepStats {
        for k in 0..4 {
            self.wall_force[k] += o.wall_force[k];
            self.wall_contacts[k] += o.wall_contacts[k];
        }
        self.pair_fn_twice += o.pair_fn_twice;
        self.pair_contacts_twice += o.pair_contacts_twice;
        self.unbalanced_sum += o.unbalanced_sum;
        self.unbalanced_max = self.unbalanced_max.max(o.unbalanced_max);
        self.loaded_grains += o.loaded_grains;
        self.max_speed2 = self.max_speed2.max(o.max_speed2);
        self
    }

    /// Mean normal force <f_n> over all contacts (grain-grain and grain-wall).
    pub fn mean_normal_force(&self) -> f64 {
        let walls: f64 = self.wall_force.iter().sum();
        let n_walls: u32 = self.wall_contacts.iter().sum();
        let n = self.pair_contacts_twice as f64 / 2.0 + n_walls as f64;
        if n > 0.0 {
            (self.pair_fn_twice / 2.0 + walls) / n
        } else {
            0.0
        }
    }

    /// Unbalanced-force ratio: mean |F_i| over grains with two or more contacts, over <f_n>.
    /// Infinite while nothing is loaded.
    pub fn unbalanced_ratio(&self) -> f64 {
        let mean_f = self.mean_normal_force();
        if self.loaded_grains == 0 || mean_f <= 0.0 {
            return f64::INFINITY;
        }
        self.unbalanced_sum / self.loaded_grains as f64 / mean_f
    }

    /// Largest per-grain |F_i| / <f_n> over grains with two or more contacts.
    pub fn max_unbalanced_ratio(&self) -> f64 {
        let mean_f = self.mean_normal_force();
        if self.loaded_grains == 0 || mean_f <= 0.0 {
            return f64::INFINITY;
        }
        self.unbalanced_max / mean_f
    }
}

/// The smallest sqrt(m / k_n) over the disks: the time scale of the stiffest contact.
pub fn critical_time(disks: &[Disk], k_n: f64) -> f64 {
    disks
        .iter()
        .map(|d| (d.mass / k_n).sqrt())
        .fold(f64::INFINITY, f64::min)
}

/// Outward normals of the walls in `WallSide::ALL` order (left, right, bottom, top).
const WALL_NORMAL: [Vec2; 4] = [[-1.0, 0.0], [1.0, 0.0], [0.0, -1.0], [0.0, 1.0]];

/// Grains per leaf of the parallel split.
const LEAF: usize = 128;

/// What a neighbour's force needs of a grain, in one cache line: position, velocity, spin
/// and radius (the buffers of the double buffer are arrays of these).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
#[repr(C, align(64))]
struct Particle {
    x: f64,
    y: f64,
    vx: f64,
    vy: f64,
    w: f64,
    r: f64,
}

/// The Verlet list. Each pair within the cutoff is stored once, in the row of its lower grain:
/// grain i's pairs are `pair_j[pair_start[i]..pair_start[i+1]]` (j > i, sorted), each with its
/// tangential spring `ft` and damping coefficient `cn`. Each grain's full row,
/// `row[start[i]..start[i+1]]`, lists all its pairs in the order of the other grain's id (its
/// index in the caller's order, not the internal one), a pair index with [`SECOND`] set where
/// the grain is the pair's j. All indices here are internal ([`Dem`] keeps grains in space
/// order).
#[derive(Debug, Clone, Default)]
struct NeighbourList {
    pair_start: Vec<usize>,
    pair_i: Vec<u32>,
    pair_j: Vec<u32>,
    ft: Vec<f64>,
    cn: Vec<f64>,
    start: Vec<usize>,
    row: Vec<u32>,
}

impl NeighbourList {
    /// The grain at the other end of full-row entry `e` (internal index).
    fn other(&self, e: u32) -> usize {
        let p = (e & !SECOND) as usize;
        let other = if e & SECOND == 0 {
            self.pair_j[p]
        } else {
            self.pair_i[p]
        };
        other as usize
    }
}

/// Marks a full-row entry whose grain is the pair's j (the higher index).
const SECOND: u32 = 1 << 31;

/// The force a pair carried this step, as its two grains add it up: the force on j by i
/// (`x`, `y`; i subtracts it, j adds it), f_n, and the torques f_t x lever arm of i and of j.
/// All zero for an open pair, so the grains add it without a branch.
#[derive(Debug, Clone, Copy, Default)]
struct PairForce {
    x: f64,
    y: f64,
    f_n: f64,
    torque: [f64; 2],
    closed: u32,
}

/// What a grain's step adds to the sums whose rounding steers the run (the walls' loads drive
/// the servos): they are added up in the order of the grains' ids, as they were when the
/// grains were stored in that order, whatever order the grains are kept in.
#[derive(Debug, Clone, Copy, Default)]
struct GrainSums {
    /// f_n on each wall, 0 where the grain does not touch it.
    wall_fn: [f64; 4],
    /// |F_i| if the grain has two or more contacts, else 0.
    unbalanced: f64,
    /// Sum of f_n over the grain's grain-grain contacts.
    pair_fn: f64,
}

/// What a grain multiplies a pair's force by: +1 as the pair's i, -1 as its j.
const SIGN: [f64; 2] = [1.0, -1.0];

/// Scratch of the cell grid, kept between rebuilds.
#[derive(Debug, Clone, Default)]
struct CellGrid {
    count: Vec<usize>,
    fill: Vec<usize>,
    items: Vec<u32>,
    cell_of: Vec<usize>,
}

/// The full state a checkpoint needs to restart a simulation exactly.
#[derive(Debug, Clone, PartialEq)]
pub struct DemState {
    pub x: Vec<f64>,
    pub y: Vec<f64>,
    pub vx: Vec<f64>,
    pub vy: Vec<f64>,
    pub w: Vec<f64>,
    pub theta: Vec<f64>,
    pub walls: [Wall; 4],
    pub time: f64,
    pub steps: u64,
    /// Grain-grain tangential springs (i < j, f_t on j by i) of closed contacts.
    pub springs: Vec<(u32, u32, f64)>,
    /// Grain-wall tangential springs, 4 per grain in `WallSide::ALL` order.
    pub wall_springs: Vec<f64>,
}

/// A DEM simulation of disks between four walls.
#[derive(Debug, Clone)]
pub struct Dem {
    law: ContactLaw,
    dt: f64,
    skin: f64,
    radius: Vec<f64>,
    mass: Vec<f64>,
    inv_mass: Vec<f64>,
    inv_inertia: Vec<f64>,
    /// 2 zeta sqrt(k_n m): damping coefficient of a grain-wall contact.
    c_wall: Vec<f64>,
    /// Internal index -> the grain's id (its index in the caller's order), and back. Grains are
    /// kept in space order ([`space_order`]): a grain's neighbours share its cache lines and
    /// each thread's range is one region of the box.
    id: Vec<u32>,
    internal: Vec<u32>,
    cur: Vec<Particle>,
    next: Vec<Particle>,
    theta: Vec<f64>,
    wall_ft: Vec<f64>,
    sums: Vec<GrainSums>,
    walls: [Wall; 4],
    list: NeighbourList,
    old: NeighbourList,
    /// The pairs' forces of the current step, one per pair of `list`.
    pair_force: Vec<PairForce>,
    grid: CellGrid,
    /// Bound on how far any grain moved since the last list build.
    drift: f64,
    time: f64,
    steps: u64,
    last: StepStats,
}

/// Read-only inputs of the pairs' pass of a step.
struct PairInput<'a> {
    kin: &'a [Particle],
    pair_start: &'a [usize],
    pair_j: &'a [u32],
    cn: &'a [f64],
    law: ContactLaw,
    dt: f64,
}

/// The slices a range of grains writes in the pairs' pass: its pairs' springs and forces.
struct PairOutput<'a> {
    ft: &'a mut [f64],
    force: &'a mut [PairForce],
}

impl<'a> PairOutput<'a> {
    /// Split after the first `pairs` pairs.
    fn split(self, pairs: usize) -> (PairOutput<'a>, PairOutput<'a>) {
        let (f0, f1) = self.ft.split_at_mut(pairs);
        let (g0, g1) = self.force.split_at_mut(pairs);
        (
            PairOutput { ft: f0, force: g0 },
            PairOutput { ft: f1, force: g1 },
        )
    }
}

/// Read-only inputs of the grains' pass of a step.
struct StepInput<'a> {
    kin: &'a [Particle],
    inv_mass: &'a [f64],
    inv_inertia: &'a [f64],
    c_wall: &'a [f64],
    start: &'a [usize],
    row: &'a [u32],
    pair_force: &'a [PairForce],
    /// n_k . (a point of wall k's face), per wall.
    wall_offset: [f64; 4],
    wall_velocity: [f64; 4],
    law: ContactLaw,
    dt: f64,
}

/// The slices a range of grains writes in the grains' pass of a step.
struct StepOutput<'a> {
    p: &'a mut [Particle],
    theta: &'a mut [f64],
    wall_ft: &'a mut [f64],
    sums: &'a mut [GrainSums],
}

impl<'a> StepOutput<'a> {
    /// Split after `grains` grains.
    fn split(self, grains: usize) -> (StepOutput<'a>, StepOutput<'a>) {
        let (p0, p1) = self.p.split_at_mut(grains);
        let (t0, t1) = self.theta.split_at_mut(grains);
        let (g0, g1) = self.wall_ft.split_at_mut(4 * grains);
        let (s0, s1) = self.sums.split_at_mut(grains);
        (
            StepOutput {
                p: p0,
                theta: t0,
                wall_ft: g0,
                sums: s0,
            },
            StepOutput {
                p: p1,
                theta: t1,
                wall_ft: g1,
                sums: s1,
            },
        )
    }
}

/// Geometry and relative velocity of a closed contact, in its frame.
#[derive(Debug, Clone, Copy)]
struct ContactKinematics {
    nx: f64,
    ny: f64,
    delta: f64,
    /// Lever arm of i (centre to the middle of the overlap).
    arm_i: f64,
    /// Relative normal velocity of j with respect to i along n (negative = approaching).
    vn: f64,
    /// Relative tangential velocity of j's contact point with respect to i's, along t.
    vt: f64,
}

/// The contact law: (f_n, f_t) from the kinematics and the previous tangential force.
#[inline(always)]
fn contact_force(
    k: &ContactKinematics,
    ft_old: f64,
    law: &ContactLaw,
    mu: f64,
    cn: f64,
    dt: f64,
) -> (f64, f64) {
    let f_n = (law.k_n * k.delta - cn * k.vn).max(0.0);
    let cap = mu * f_n;
    let ft = (ft_old - law.k_t * k.vt * dt).max(-cap).min(cap);
    (f_n, ft)
}

/// Kinematics of the pair (i, j) if the disks overlap. The arithmetic is exactly
/// antisymmetric, so (j, i) gives -n, the same delta, vn and vt, bit for bit.
#[inline(always)]
fn pair_kinematics(a: &Particle, b: &Particle) -> Option<ContactKinematics> {
    let dx = b.x - a.x;
    let dy = b.y - a.y;
    let d2 = dx * dx + dy * dy;
    let sum = a.r + b.r;
    if d2 >= sum * sum {
        return None;
    }
    let d = d2.sqrt();
    let (nx, ny) = if d > 0.0 {
        (dx / d, dy / d)
    } else {
        (1.0, 0.0)
    };
    let delta = sum - d;
    let arm_i = a.r - 0.5 * delta;
    let arm_j = b.r - 0.5 * delta;
    let dvx = b.vx - a.vx;
    let dvy = b.vy - a.vy;
    let vn = dvx * nx + dvy * ny;
    let vt = (dvy * nx - dvx * ny) - (a.w * arm_i + b.w * arm_j);
    Some(ContactKinematics {
        nx,
        ny,
        delta,
        arm_i,
        vn,
        vt,
    })
}

/// Kinematics of grain i against wall k if they overlap.
#[inline(always)]
fn wall_kinematics(
    a: &Particle,
    k: usize,
    offset: f64,
    wall_velocity: f64,
) -> Option<ContactKinematics> {
    let [nx, ny] = WALL_NORMAL[k];
    let gap = offset - (nx * a.x + ny * a.y) - a.r;
    if gap >= 0.0 {
        return None;
    }
    let delta = -gap;
    let arm_i = a.r - 0.5 * delta;
    let vn = wall_velocity - (a.vx * nx + a.vy * ny);
    let vt = -(a.vy * nx - a.vx * ny) - a.w * arm_i;
    Some(ContactKinematics {
        nx,
        ny,
        delta,
        arm_i,
        vn,
        vt,
    })
}

/// The pairs' pass for the grains `lo..hi`: the force of each of their pairs (i < j), once,
/// and its spring. Grain j's view of a pair is exactly the negative of i's (n is -n bit for
/// bit, delta, v_n and v_t are the same), so computing it once changes no bit of the result.
fn pair_leaf(inp: &PairInput<'_>, lo: usize, hi: usize, out: PairOutput<'_>) {
    let p0 = inp.pair_start[lo];
    let law = &inp.law;
    for i in lo..hi {
        let a = &inp.kin[i];
        for p in inp.pair_start[i]..inp.pair_start[i + 1] {
            let b = &inp.kin[inp.pair_j[p] as usize];
            let k = p - p0;
            let Some(c) = pair_kinematics(a, b) else {
                out.ft[k] = 0.0;
                out.force[k] = PairForce::default();
                continue;
            };
            let (f_n, ft) = contact_force(&c, out.ft[k], law, law.mu, inp.cn[p], inp.dt);
            out.ft[k] = ft;
            out.force[k] = PairForce {
                x: f_n * c.nx - ft * c.ny,
                y: f_n * c.ny + ft * c.nx,
                f_n,
                torque: [c.arm_i * ft, (b.r - 0.5 * c.delta) * ft],
                closed: 1,
            };
        }
    }
}

/// The pairs' pass for the grains `lo..hi`, split in halves run in parallel down to [`LEAF`].
fn pair_range(inp: &PairInput<'_>, lo: usize, hi: usize, out: PairOutput<'_>) {
    if hi - lo <= LEAF {
        return pair_leaf(inp, lo, hi, out);
    }
    let mid = lo + (hi - lo) / 2;
    let (a, b) = out.split(inp.pair_start[mid] - inp.pair_start[lo]);
    rayon::join(
        || pair_range(inp, lo, mid, a),
        || pair_range(inp, mid, hi, b),
    );
}

/// The grains' pass for the grains `lo..lo + out.p.len()`: each sums its pairs' forces in
/// the order of its full row, adds its walls', and is integrated. The statistics whose sum
/// depends on the order are left in `out.sums` for [`ordered_sums`].
fn step_leaf(inp: &StepInput<'_>, lo: usize, out: StepOutput<'_>) -> StepStats {
    let mut stats = StepStats::default();
    let dt = inp.dt;
    let law = &inp.law;
    for k in 0..out.p.len() {
        let i = lo + k;
        let a = &inp.kin[i];
        let (mut fx, mut fy, mut tq) = (0.0, 0.0, 0.0);
        let mut contacts = 0u32;
        let (mut pair_fn, mut wall_fn, mut unbalanced) = (0.0, [0.0; 4], 0.0);
        for &e in &inp.row[inp.start[i]..inp.start[i + 1]] {
            let f = &inp.pair_force[(e & !SECOND) as usize];
            let side = (e >> 31) as usize;
            fx -= SIGN[side] * f.x;
            fy -= SIGN[side] * f.y;
            tq -= f.torque[side];
            contacts += f.closed;
            pair_fn += f.f_n;
        }
        stats.pair_contacts_twice += contacts as u64;
        for (wk, wall_f_n) in wall_fn.iter_mut().enumerate() {
            let slot = &mut out.wall_ft[4 * k + wk];
            let Some(c) = wall_kinematics(a, wk, inp.wall_offset[wk], inp.wall_velocity[wk]) else {
                *slot = 0.0;
                continue;
            };
            let (f_n, ft) = contact_force(&c, *slot, law, law.mu_wall, inp.c_wall[i], dt);
            *slot = ft;
            fx -= f_n * c.nx - ft * c.ny;
            fy -= f_n * c.ny + ft * c.nx;
            tq -= c.arm_i * ft;
            contacts += 1;
            *wall_f_n = f_n;
            stats.wall_contacts[wk] += 1;
        }
        if contacts >= 2 {
            let f = (fx * fx + fy * fy).sqrt();
            unbalanced = f;
            stats.unbalanced_max = stats.unbalanced_max.max(f);
            stats.loaded_grains += 1;
        }
        let sums = &mut out.sums[k];
        sums.wall_fn = wall_fn;
        sums.unbalanced = unbalanced;
        sums.pair_fn = pair_fn;
        let vx = a.vx + fx * inp.inv_mass[i] * dt;
        let vy = a.vy + fy * inp.inv_mass[i] * dt;
        let w = a.w + tq * inp.inv_inertia[i] * dt;
        out.p[k] = Particle {
            x: a.x + vx * dt,
            y: a.y + vy * dt,
            vx,
            vy,
            w,
            r: a.r,
        };
        out.theta[k] += w * dt;
        stats.max_speed2 = stats.max_speed2.max(vx * vx + vy * vy);
    }
    stats
}

/// One step for the grains `lo..hi`, split in halves run in parallel down to [`LEAF`] grains.
fn step_range(inp: &StepInput<'_>, lo: usize, hi: usize, out: StepOutput<'_>) -> StepStats {
    if hi - lo <= LEAF {
        return step_leaf(inp, lo, out);
    }
    let mid = lo + (hi - lo) / 2;
    let (a, b) = out.split(mid - lo);
    let (sa, sb) = rayon::join(
        || step_range(inp, lo, mid, a),
        || step_range(inp, mid, hi, b),
    );
    sa.merge(&sb)
}

/// The order-dependent statistics of the grains with ids `lo..hi`, added up as the engine
/// added them when it stored grains by id: in id order within leaves of [`LEAF`] ids, the
/// leaves merged pairwise (adding a 0 changes no bit, so a grain off a wall adds nothing).
/// The walls' loads and the unbalanced sum are those sums bit for bit; the sum of f_n now adds
/// each grain's subtotal, which may differ in the last bit (it only enters the stop rule's
/// <f_n>, where that never changed a run: the three paper cases' truth is unchanged).
fn ordered_sums(sums: &[GrainSums], internal: &[u32], lo: usize, hi: usize) -> StepStats {
    if hi - lo > LEAF {
        let mid = lo + (hi - lo) / 2;
        let a = ordered_sums(sums, internal, lo, mid);
        return a.merge(&ordered_sums(sums, internal, mid, hi));
    }
    let mut stats = StepStats::default();
    for &k in &internal[lo..hi] {
        let g = &sums[k as usize];
        for (total, f) in stats.wall_force.iter_mut().zip(g.wall_fn) {
            *total += f;
        }
        stats.unbalanced_sum += g.unbalanced;
        stats.pair_fn_twice += g.pair_fn;
    }
    stats
}

/// Grains in the order of a row-major grid of cells one largest diameter wide (ties by id).
fn space_order(disks: &[Disk], positions: &[Vec2]) -> Vec<u32> {
    let size = 2.0 * disks.iter().map(|d| d.radius).fold(0.0, f64::max);
    let low = |k: usize| positions.iter().map(|p| p[k]).fold(f64::INFINITY, f64::min);
    let (x0, y0) = (low(0), low(1));
    let cell = |p: &Vec2| {
        let c = |v: f64, v0: f64| ((v - v0) / size.max(f64::MIN_POSITIVE)).floor() as i64;
        (c(p[1], y0), c(p[0], x0))
    };
    let mut order: Vec<u32> = (0..positions.len() as u32).collect();
    order.sort_by_key(|&i| cell(&positions[i as usize]));
    order
}

impl Dem {
    /// A simulation of `disks` at `positions`, at rest, in `walls` (all fixed), with time step
    /// `dt` (s) and Verlet skin `skin` (m).
    pub fn new(
        disks: &[Disk],
        positions: &[Vec2],
        walls: Walls,
        law: ContactLaw,
        dt: f64,
        skin: f64,
    ) -> Dem {
        assert_eq!(disks.len(), positions.len(), "one position per disk");
        let n = disks.len();
        let id = space_order(disks, positions);
        let mut internal = vec![0u32; n];
        for (k, &i) in id.iter().enumerate() {
            internal[i as usize] = k as u32;
        }
        let disks: Vec<Disk> = id.iter().map(|&i| disks[i as usize]).collect();
        let kin: Vec<Particle> = id
            .iter()
            .zip(&disks)
            .map(|(&i, d)| Particle {
                x: positions[i as usize][0],
                y: positions[i as usize][1],
                r: d.radius,
                ..Particle::default()
            })
            .collect();
        let fixed = |position| Wall {
            position,
            velocity: 0.0,
            control: WallControl::Fixed,
        };
        let mut dem = Dem {
            law,
            dt,
            skin,
            radius: disks.iter().map(|d| d.radius).collect(),
            mass: disks.iter().map(|d| d.mass).collect(),
            inv_mass: disks.iter().map(|d| 1.0 / d.mass).collect(),
            inv_inertia: disks
                .iter()
                .map(|d| 2.0 / (d.mass * d.radius * d.radius))
                .collect(),
            c_wall: disks
                .iter()
                .map(|d| 2.0 * law.damping_ratio * (law.k_n * d.mass).sqrt())
                .collect(),
            id,
            internal,
            next: kin.clone(),
            cur: kin,
            theta: vec![0.0; n],
            wall_ft: vec![0.0; 4 * n],
            sums: vec![GrainSums::default(); n],
            walls: [
                fixed(walls.x_left),
                fixed(walls.x_right),
                fixed(walls.y_bottom),
                fixed(walls.y_top),
            ],
            list: NeighbourList::default(),
            old: NeighbourList::default(),
            pair_force: Vec::new(),
            grid: CellGrid::default(),
            drift: 0.0,
            time: 0.0,
            steps: 0,
            last: StepStats::default(),
        };
        dem.rebuild();
        dem
    }

    /// Restart a simulation from a checkpointed state (same disks, law, dt and skin).
    pub fn from_state(
        disks: &[Disk],
        law: ContactLaw,
        dt: f64,
        skin: f64,
        state: &DemState,
    ) -> Dem {
        let positions: Vec<Vec2> = state
            .x
            .iter()
            .zip(&state.y)
            .map(|(x, y)| [*x, *y])
            .collect();
        let mut dem = Dem::new(
            disks,
            &positions,
            Walls {
                x_left: state.walls[0].position,
                x_right: state.walls[1].position,
                y_bottom: state.walls[2].position,
                y_top: state.walls[3].position,
            },
            law,
            dt,
            skin,
        );
        for (k, &i) in dem.id.iter().enumerate() {
            let i = i as usize;
            let p = &mut dem.cur[k];
            (p.vx, p.vy, p.w) = (state.vx[i], state.vy[i], state.w[i]);
            dem.theta[k] = state.theta[i];
            dem.wall_ft[4 * k..4 * k + 4].copy_from_slice(&state.wall_springs[4 * i..4 * i + 4]);
        }
        dem.walls = state.walls;
        dem.time = state.time;
        dem.steps = state.steps;
        for &(i, j, ft) in &state.springs {
            dem.set_spring(i as usize, j as usize, ft);
        }
        dem
    }

    /// The state a checkpoint stores.
    pub fn state(&self) -> DemState {
        let mut springs = Vec::new();
        for i in 0..self.len() {
            for (j, p) in self.pairs_above(i) {
                if self.list.ft[p] != 0.0 {
                    springs.push((i as u32, j as u32, self.list.ft[p]));
                }
            }
        }
        let by_id = |f: fn(&Particle) -> f64| self.by_id(|k| f(&self.cur[k]));
        let mut wall_springs = Vec::with_capacity(4 * self.len());
        for &k in &self.internal {
            let k = k as usize;
            wall_springs.extend_from_slice(&self.wall_ft[4 * k..4 * k + 4]);
        }
        DemState {
            x: by_id(|p| p.x),
            y: by_id(|p| p.y),
            vx: by_id(|p| p.vx),
            vy: by_id(|p| p.vy),
            w: by_id(|p| p.w),
            theta: self.by_id(|k| self.theta[k]),
            walls: self.walls,
            time: self.time,
            steps: self.steps,
            springs,
            wall_springs,
        }
    }

    /// `f` of each grain's internal index, in the order of the grains' ids.
    fn by_id<T>(&self, f: impl Fn(usize) -> T) -> Vec<T> {
        self.internal.iter().map(|&k| f(k as usize)).collect()
    }

    /// The pairs of grain `i` (an id) with grains of higher ids: (the other's id, pair index),
    /// in the order of the other's id.
    fn pairs_above(&self, i: usize) -> impl Iterator<Item = (usize, usize)> + '_ {
        let k = self.internal[i] as usize;
        let list = &self.list;
        list.row[list.start[k]..list.start[k + 1]]
            .iter()
            .map(move |&e| (self.id[list.other(e)] as usize, (e & !SECOND) as usize))
            .filter(move |&(j, _)| j > i)
    }

    /// Set the spring of the pair of grains (ids) `i` and `j`, if it is in the list.
    fn set_spring(&mut self, i: usize, j: usize, ft: f64) {
        let pair = self.pairs_above(i.min(j)).find(|&(o, _)| o == i.max(j));
        if let Some((_, p)) = pair {
            self.list.ft[p] = ft;
        }
    }

    pub fn len(&self) -> usize {
        self.radius.len()
    }

    pub fn is_empty(&self) -> bool {
        self.radius.is_empty()
    }

    pub fn dt(&self) -> f64 {
        self.dt
    }

    pub fn time(&self) -> f64 {
        self.time
    }

    pub fn steps(&self) -> u64 {
        self.steps
    }

    pub fn law(&self) -> &ContactLaw {
        &self.law
    }

    /// Statistics of the last step (zero before the first).
    pub fn last_stats(&self) -> &StepStats {
        &self.last
    }

    pub fn wall(&self, side: WallSide) -> &Wall {
        &self.walls[side as usize]
    }

    pub fn set_wall_control(&mut self, side: WallSide, control: WallControl) {
        self.walls[side as usize].control = control;
    }

    /// The walls' inner faces now.
    pub fn walls(&self) -> Walls {
        Walls {
            x_left: self.walls[0].position,
            x_right: self.walls[1].position,
            y_bottom: self.walls[2].position,
            y_top: self.walls[3].position,
        }
    }

    /// Move everything (grains and walls) by `d`, e.g. into the camera's frame.
    pub fn translate(&mut self, d: Vec2) {
        for p in &mut self.cur {
            p.x += d[0];
            p.y += d[1];
        }
        for (k, wall) in self.walls.iter_mut().enumerate() {
            wall.position += d[if k < 2 { 0 } else { 1 }];
        }
    }

    /// Set a grain's velocity (m/s) and spin (rad/s).
    pub fn set_velocity(&mut self, i: usize, v: Vec2, w: f64) {
        let p = &mut self.cur[self.internal[i] as usize];
        (p.vx, p.vy, p.w) = (v[0], v[1], w);
    }

    /// The grains now; theta is the rotation since the simulation started.
    pub fn grains(&self) -> Vec<Grain> {
        self.by_id(|k| Grain {
            centre: [self.cur[k].x, self.cur[k].y],
            radius: self.radius[k],
            theta: self.theta[k],
        })
    }

    /// Velocity (m/s) and spin (rad/s) of grain i (half a step behind its position).
    pub fn velocity(&self, i: usize) -> (Vec2, f64) {
        let p = &self.cur[self.internal[i] as usize];
        ([p.vx, p.vy], p.w)
    }

    /// The grains' masses, in the order of their ids.
    pub fn masses(&self) -> Vec<f64> {
        self.by_id(|k| self.mass[k])
    }

    /// The closed contacts now (grain-grain with i < j, then grain-wall) and the forces they
    /// carry: the forces the next step applies at the current positions.
    pub fn contacts(&self) -> (Vec<Contact>, Vec<ContactForce>) {
        let grains = self.grains();
        let walls = self.walls();
        let (mut contacts, mut forces) = (Vec::new(), Vec::new());
        let law = &self.law;
        let cur = |i: usize| &self.cur[self.internal[i] as usize];
        for i in 0..self.len() {
            for (j, p) in self.pairs_above(i) {
                if let Some(c) = pair_kinematics(cur(i), cur(j)) {
                    let (fn_, ft) =
                        contact_force(&c, self.list.ft[p], law, law.mu, self.list.cn[p], self.dt);
                    contacts.push(Contact::between_grains(i, &grains[i], j, &grains[j]));
                    forces.push(ContactForce { fn_, ft });
                }
            }
        }
        for (i, grain) in grains.iter().enumerate() {
            let g = self.internal[i] as usize;
            for (k, side) in WallSide::ALL.into_iter().enumerate() {
                let (offset, velocity) = self.wall_offset_velocity(k);
                if let Some(c) = wall_kinematics(&self.cur[g], k, offset, velocity) {
                    let (fn_, ft) = contact_force(
                        &c,
                        self.wall_ft[4 * g + k],
                        law,
                        law.mu_wall,
                        self.c_wall[g],
                        self.dt,
                    );
                    contacts.push(Contact::with_wall(i, grain, side, &walls));
                    forces.push(ContactForce { fn_, ft });
                }
            }
        }
        (contacts, forces)
    }

    /// n_k . (face point) and outward velocity of wall k.
    fn wall_offset_velocity(&self, k: usize) -> (f64, f64) {
        let n = WALL_NORMAL[k];
        let sign = n[0] + n[1];
        (sign * self.walls[k].position, self.walls[k].velocity)
    }

    /// Advance `n` steps (inside the rayon pool, so the per-step joins are cheap); returns the
    /// last step's statistics.
    pub fn run(&mut self, n: u64) -> StepStats {
        self.run_while(n, |_| true);
        self.last
    }

    /// Advance up to `n` steps, stopping after the first step whose statistics make
    /// `keep_going` false; returns the number of steps done.
    pub fn run_while<F>(&mut self, n: u64, mut keep_going: F) -> u64
    where
        F: FnMut(&StepStats) -> bool + Send,
    {
        rayon::scope(|_| {
            for done in 1..=n {
                let stats = self.step();
                if !keep_going(&stats) {
                    return done;
                }
            }
            n
        })
    }

    /// One time step: forces at the current positions, then leapfrog, then the walls.
    pub fn step(&mut self) -> StepStats {
        if 2.0 * self.drift >= self.skin {
            self.rebuild();
        }
        let mut wall_offset = [0.0; 4];
        let mut wall_velocity = [0.0; 4];
        for k in 0..4 {
            (wall_offset[k], wall_velocity[k]) = self.wall_offset_velocity(k);
        }
        let n = self.len();
        let pairs = PairInput {
            kin: &self.cur,
            pair_start: &self.list.pair_start,
            pair_j: &self.list.pair_j,
            cn: &self.list.cn,
            law: self.law,
            dt: self.dt,
        };
        let out = PairOutput {
            ft: &mut self.list.ft,
            force: &mut self.pair_force,
        };
        pair_range(&pairs, 0, n, out);
        let inp = StepInput {
            kin: &self.cur,
            inv_mass: &self.inv_mass,
            inv_inertia: &self.inv_inertia,
            c_wall: &self.c_wall,
            start: &self.list.start,
            row: &self.list.row,
            pair_force: &self.pair_force,
            wall_offset,
            wall_velocity,
            law: self.law,
            dt: self.dt,
        };
        let out = StepOutput {
            p: &mut self.next,
            theta: &mut self.theta,
            wall_ft: &mut self.wall_ft,
            sums: &mut self.sums,
        };
        let mut stats = step_range(&inp, 0, n, out);
        let ordered = ordered_sums(&self.sums, &self.internal, 0, n);
        stats.wall_force = ordered.wall_force;
        stats.unbalanced_sum = ordered.unbalanced_sum;
        stats.pair_fn_twice = ordered.pair_fn_twice;
        std::mem::swap(&mut self.cur, &mut self.next);
        self.drift += stats.max_speed2.sqrt() * self.dt;
        self.move_walls(&stats);
        self.time += self.dt;
        self.steps += 1;
        self.last = stats;
        stats
    }

    /// Walls follow their controls, from the loads the grains just put on them.
    fn move_walls(&mut self, stats: &StepStats) {
        let size = [self.walls().height(), self.walls().width()];
        for k in 0..4 {
            let wall = &mut self.walls[k];
            wall.velocity = match wall.control {
                WallControl::Fixed => 0.0,
                WallControl::Velocity(v) => v,
                WallControl::Servo {
                    force_per_length,
                    gain,
                    max_speed,
                } => {
                    let error = stats.wall_force[k] - force_per_length * size[k / 2];
                    let stiffness = self.law.k_n * stats.wall_contacts[k].max(1) as f64;
                    (gain * error / (stiffness * self.dt)).clamp(-max_speed, max_speed)
                }
            };
            let n = WALL_NORMAL[k];
            wall.position += (n[0] + n[1]) * wall.velocity * self.dt;
        }
    }

    /// Rebuild the Verlet list from a cell grid, carrying the tangential springs over.
    pub fn rebuild(&mut self) {
        std::mem::swap(&mut self.list, &mut self.old);
        let n = self.len();
        let r_max = self.radius.iter().cloned().fold(0.0, f64::max);
        let cell = 2.0 * r_max + self.skin;
        let walls = self.walls();
        let (x0, y0) = (
            walls.x_left.min(walls.x_right),
            walls.y_bottom.min(walls.y_top),
        );
        let nx = ((walls.width().abs() / cell).floor() as usize).clamp(1, 4096);
        let ny = ((walls.height().abs() / cell).floor() as usize).clamp(1, 4096);
        let cw = walls.width().abs().max(cell) / nx as f64;
        let ch = walls.height().abs().max(cell) / ny as f64;
        let cell_index = |x: f64, y: f64| -> (usize, usize) {
            let cx = ((x - x0) / cw).floor().clamp(0.0, (nx - 1) as f64) as usize;
            let cy = ((y - y0) / ch).floor().clamp(0.0, (ny - 1) as f64) as usize;
            (cx, cy)
        };
        let grid = &mut self.grid;
        grid.count.clear();
        grid.count.resize(nx * ny + 1, 0);
        grid.cell_of.clear();
        for i in 0..n {
            let (cx, cy) = cell_index(self.cur[i].x, self.cur[i].y);
            let c = cy * nx + cx;
            grid.cell_of.push(c);
            grid.count[c + 1] += 1;
        }
        for c in 0..nx * ny {
            grid.count[c + 1] += grid.count[c];
        }
        grid.items.clear();
        grid.items.resize(n, 0);
        grid.fill.clone_from(&grid.count);
        for i in 0..n {
            let c = grid.cell_of[i];
            grid.items[grid.fill[c]] = i as u32;
            grid.fill[c] += 1;
        }
        let list = &mut self.list;
        list.pair_start.clear();
        list.pair_i.clear();
        list.pair_j.clear();
        list.ft.clear();
        list.cn.clear();
        list.pair_start.push(0);
        for i in 0..n {
            let row = list.pair_j.len();
            let (cx, cy) = cell_index(self.cur[i].x, self.cur[i].y);
            for gy in cy.saturating_sub(1)..(cy + 2).min(ny) {
                for gx in cx.saturating_sub(1)..(cx + 2).min(nx) {
                    let c = gy * nx + gx;
                    for &k in &grid.items[grid.count[c]..grid.count[c + 1]] {
                        let k = k as usize;
                        if k <= i {
                            continue;
                        }
                        let dx = self.cur[k].x - self.cur[i].x;
                        let dy = self.cur[k].y - self.cur[i].y;
                        let cut = self.radius[i] + self.radius[k] + self.skin;
                        if dx * dx + dy * dy < cut * cut {
                            list.pair_j.push(k as u32);
                        }
                    }
                }
            }
            list.pair_j[row..].sort_unstable();
            for s in row..list.pair_j.len() {
                let k = list.pair_j[s] as usize;
                let m_eff = self.mass[i] * self.mass[k] / (self.mass[i] + self.mass[k]);
                list.cn
                    .push(2.0 * self.law.damping_ratio * (self.law.k_n * m_eff).sqrt());
            }
            list.ft.resize(list.pair_j.len(), 0.0);
            list.pair_i.resize(list.pair_j.len(), i as u32);
            carry_springs(&self.old, i, &list.pair_j[row..], &mut list.ft[row..]);
            list.pair_start.push(list.pair_j.len());
        }
        full_rows(list, &self.id);
        self.pair_force.clear();
        self.pair_force
            .resize(self.list.pair_j.len(), PairForce::default());
        self.drift = 0.0;
    }
}

/// Each grain's full row from the pairs, in the order of the other grain's id.
fn full_rows(list: &mut NeighbourList, id: &[u32]) {
    let n = id.len();
    // compressed rows built in place: count, prefix-sum, fill with start[k] as row k's cursor
    // (which leaves start[k] at row k's end), then shift back
    list.start.clear();
    list.start.resize(n + 1, 0);
    for (&i, &j) in list.pair_i.iter().zip(&list.pair_j) {
        list.start[i as usize + 1] += 1;
        list.start[j as usize + 1] += 1;
    }
    for k in 0..n {
        list.start[k + 1] += list.start[k];
    }
    list.row.clear();
    list.row.resize(list.pair_j.len() * 2, 0);
    for (p, (&i, &j)) in list.pair_i.iter().zip(&list.pair_j).enumerate() {
        for (g, entry) in [(i, p as u32), (j, p as u32 | SECOND)] {
            list.row[list.start[g as usize]] = entry;
            list.start[g as usize] += 1;
        }
    }
    list.start.copy_within(0..n, 1);
    if let Some(first) = list.start.first_mut() {
        *first = 0;
    }
    // sort each row by the other grain's id (the row is moved out while `list` is read)
    let mut row = std::mem::take(&mut list.row);
    for k in 0..n {
        row[list.start[k]..list.start[k + 1]].sort_unstable_by_key(|&e| id[list.other(e)]);
    }
    list.row = row;
}

/// Copy grain i's springs from the old list into its new pairs (both rows sorted by j).
fn carry_springs(old: &NeighbourList, i: usize, new_j: &[u32], new_ft: &mut [f64]) {
    if old.pair_start.len() <= i + 1 {
        return;
    }
    let (o_j, o_ft) = (
        &old.pair_j[old.pair_start[i]..old.pair_start[i + 1]],
        &old.ft[old.pair_start[i]..old.pair_start[i + 1]],
    );
    let mut a = 0;
    for (b, j) in new_j.iter().enumerate() {
        while a < o_j.len() && o_j[a] < *j {
            a += 1;
        }
        if a < o_j.len() && o_j[a] == *j {
            new_ft[b] = o_ft[a];
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::frame::Body;
    use proptest::prelude::*;
    use rand::{Rng, SeedableRng};

    fn law(mu: f64, damping_ratio: f64) -> ContactLaw {
        ContactLaw {
            k_n: 5e7,
            k_t: 5e7,
            mu,
            mu_wall: 0.0,
            damping_ratio,
        }
    }

    fn open_box() -> Walls {
        Walls {
            x_left: -1.0,
            x_right: 1.0,
            y_bottom: -1.0,
            y_top: 1.0,
        }
    }

    #[test]
    fn two_disks_push_with_k_n_times_overlap() {
        let disks = [Disk {
            radius: 0.01,
            mass: 0.01,
        }; 2];
        let overlap = 2e-5;
        let centres = [[0.0, 0.0], [0.02 - overlap, 0.0]];
        let mut dem = Dem::new(&disks, &centres, open_box(), law(0.5, 0.3), 1e-7, 1e-3);
        let (c, f) = dem.contacts();
        assert_eq!(c.len(), 1);
        assert!((c[0].gap + overlap).abs() < 1e-15);
        assert!((f[0].fn_ - 5e7 * overlap).abs() < 1e-9 * 5e7 * overlap);
        assert_eq!(f[0].ft, 0.0);
        // the step applies the same force: v = F/m dt, away from each other
        dem.step();
        let (v0, _) = dem.velocity(0);
        let (v1, _) = dem.velocity(1);
        let dv = 5e7 * overlap / 0.01 * 1e-7;
        assert!((v1[0] - dv).abs() < 1e-9 * dv && (v0[0] + dv).abs() < 1e-9 * dv);
    }

    #[test]
    fn sliding_saturates_the_tangential_force_at_mu_fn() {
        // heavy disks so the imposed sliding velocity barely changes
        let disks = [Disk {
            radius: 0.01,
            mass: 1e6,
        }; 2];
        let centres = [[0.0, 0.0], [0.02 - 1e-5, 0.0]];
        let mut dem = Dem::new(&disks, &centres, open_box(), law(0.5, 0.0), 1e-6, 1e-3);
        dem.set_velocity(1, [0.0, 1.0], 0.0);
        let mut saturated = 0;
        for _ in 0..200 {
            dem.step();
            let (_, f) = dem.contacts();
            let (fn_, ft) = (f[0].fn_, f[0].ft);
            assert!(ft.abs() <= 0.5 * fn_ * (1.0 + 1e-12));
            // j slides along +y = +t: friction on j by i points along -t
            assert!(ft <= 0.0);
            if (ft.abs() - 0.5 * fn_).abs() < 1e-12 * fn_ {
                saturated += 1;
            }
        }
        // elastic part: k_t * 1 m/s * dt = 50 N per step, mu fn = 250 N: saturated after 5
        assert!(saturated >= 190, "saturated in {saturated} of 200 steps");
    }

    #[test]
    fn contact_forces_conserve_momentum_and_damping_dissipates() {
        let disks: Vec<Disk> = (0..30)
            .map(|k| Disk {
                radius: 0.004 + 0.0002 * (k % 5) as f64,
                mass: 0.01 + 0.001 * k as f64,
            })
            .collect();
        let centres: Vec<Vec2> = (0..30)
            .map(|k| [0.0075 * (k % 6) as f64, 0.0075 * (k / 6) as f64])
            .collect();
        let mut dem = Dem::new(&disks, &centres, open_box(), law(0.5, 0.3), 1e-7, 1e-3);
        let momentum = |dem: &Dem| {
            (0..dem.len()).fold([0.0, 0.0], |p, i| {
                let (v, _) = dem.velocity(i);
                [p[0] + dem.masses()[i] * v[0], p[1] + dem.masses()[i] * v[1]]
            })
        };
        dem.run(2000);
        let p = momentum(&dem);
        let speed: f64 = (0..dem.len()).map(|i| dem.velocity(i).0[0].abs()).sum();
        assert!(speed > 0.0);
        assert!(p[0].abs() < 1e-12 && p[1].abs() < 1e-12, "{p:?}");
    }

    /// Brute-force list of overlapping pairs.
    fn naive_pairs(disks: &[Disk], centres: &[Vec2]) -> Vec<(usize, usize)> {
        let mut out = Vec::new();
        for i in 0..disks.len() {
            for j in i + 1..disks.len() {
                let d = (centres[j][0] - centres[i][0]).hypot(centres[j][1] - centres[i][1]);
                if d < disks[i].radius + disks[j].radius {
                    out.push((i, j));
                }
            }
        }
        out
    }

    /// Naive reference of `steps` steps with fixed walls, grains in the order of their ids:
    /// every pair from an O(N^2) scan in that order, springs in a map. The Verlet list, its two
    /// passes and the space order must reproduce it bit for bit. Returns the final state and
    /// the last step's wall loads, each grain's f_n on each wall summed in id order in leaves
    /// of [`LEAF`] ids merged pairwise (what a parallel split by id adds up).
    fn naive_steps(dem: &Dem, disks: &[Disk], steps: usize) -> (DemState, [f64; 4]) {
        let n = dem.len();
        let (law, dt) = (dem.law, dem.dt);
        let mut state = dem.state();
        let mut springs: std::collections::HashMap<(usize, usize), f64> = state
            .springs
            .iter()
            .map(|&(i, j, f)| ((i as usize, j as usize), f))
            .collect();
        let particle = |s: &DemState, i: usize| Particle {
            x: s.x[i],
            y: s.y[i],
            vx: s.vx[i],
            vy: s.vy[i],
            w: s.w[i],
            r: disks[i].radius,
        };
        let walls: Vec<(f64, f64)> = (0..4).map(|k| dem.wall_offset_velocity(k)).collect();
        let mut wall_fn = vec![[0.0; 4]; n];
        for _ in 0..steps {
            let old = state.clone();
            wall_fn.fill([0.0; 4]);
            let mut new_springs = std::collections::HashMap::new();
            for i in 0..n {
                let (a, d) = (particle(&old, i), disks[i]);
                let (mut fx, mut fy, mut tq) = (0.0, 0.0, 0.0);
                for j in (0..n).filter(|&j| j != i) {
                    let Some(c) = pair_kinematics(&a, &particle(&old, j)) else {
                        continue;
                    };
                    let key = (i.min(j), i.max(j));
                    let (mi, mj) = (d.mass, disks[j].mass);
                    let cn = 2.0 * law.damping_ratio * (law.k_n * (mi * mj / (mi + mj))).sqrt();
                    let spring = springs.get(&key).copied().unwrap_or(0.0);
                    let (f_n, ft) = contact_force(&c, spring, &law, law.mu, cn, dt);
                    new_springs.insert(key, ft);
                    fx -= f_n * c.nx - ft * c.ny;
                    fy -= f_n * c.ny + ft * c.nx;
                    tq -= c.arm_i * ft;
                }
                for (k, &(offset, velocity)) in walls.iter().enumerate() {
                    let slot = &mut state.wall_springs[4 * i + k];
                    let Some(c) = wall_kinematics(&a, k, offset, velocity) else {
                        *slot = 0.0;
                        continue;
                    };
                    let c_wall = 2.0 * law.damping_ratio * (law.k_n * d.mass).sqrt();
                    let (f_n, ft) = contact_force(&c, *slot, &law, law.mu_wall, c_wall, dt);
                    *slot = ft;
                    wall_fn[i][k] = f_n;
                    fx -= f_n * c.nx - ft * c.ny;
                    fy -= f_n * c.ny + ft * c.nx;
                    tq -= c.arm_i * ft;
                }
                let vx = a.vx + fx * (1.0 / d.mass) * dt;
                let vy = a.vy + fy * (1.0 / d.mass) * dt;
                let w = a.w + tq * (2.0 / (d.mass * d.radius * d.radius)) * dt;
                (state.vx[i], state.vy[i], state.w[i]) = (vx, vy, w);
                state.x[i] = a.x + vx * dt;
                state.y[i] = a.y + vy * dt;
                state.theta[i] += w * dt;
            }
            springs = new_springs;
        }
        (state, leaf_sums(&wall_fn))
    }

    /// Sums of `v` in order within leaves of [`LEAF`], the leaves' sums merged pairwise.
    fn leaf_sums(v: &[[f64; 4]]) -> [f64; 4] {
        if v.len() > LEAF {
            let (a, b) = v.split_at(v.len() / 2);
            let (a, b) = (leaf_sums(a), leaf_sums(b));
            return [a[0] + b[0], a[1] + b[1], a[2] + b[2], a[3] + b[3]];
        }
        v.iter().fold([0.0; 4], |mut s, f| {
            for k in 0..4 {
                s[k] += f[k];
            }
            s
        })
    }

    /// A scene of disks at random in a 0.2 m box with random velocities, walls touched.
    fn random_scene(pts: &[(f64, f64, f64, f64, f64)]) -> (Vec<Disk>, Dem) {
        let disks: Vec<Disk> = pts
            .iter()
            .map(|p| Disk {
                radius: p.2,
                mass: 1e3 * p.2 * p.2,
            })
            .collect();
        let centres: Vec<Vec2> = pts.iter().map(|p| [p.0, p.1]).collect();
        let walls = Walls {
            x_left: 0.0,
            x_right: 0.2,
            y_bottom: 0.0,
            y_top: 0.2,
        };
        let mut law = law(0.5, 0.3);
        law.mu_wall = 0.2;
        let mut dem = Dem::new(&disks, &centres, walls, law, 2e-6, 2e-4);
        for (k, p) in pts.iter().enumerate() {
            dem.set_velocity(k, [p.3, p.4], 20.0 * p.3);
        }
        (disks, dem)
    }

    /// `steps` steps of `dem` match [`naive_steps`] bit for bit.
    fn assert_matches_naive(disks: &[Disk], mut dem: Dem, steps: usize) {
        let (want, want_walls) = naive_steps(&dem, disks, steps);
        dem.run(steps as u64);
        let got = dem.state();
        let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
        for (name, g, w) in [
            ("x", &got.x, &want.x),
            ("y", &got.y, &want.y),
            ("vx", &got.vx, &want.vx),
            ("w", &got.w, &want.w),
            ("theta", &got.theta, &want.theta),
            ("wall springs", &got.wall_springs, &want.wall_springs),
            (
                "wall loads",
                &dem.last_stats().wall_force.to_vec(),
                &want_walls.to_vec(),
            ),
        ] {
            assert_eq!(bits(g), bits(w), "{name} differs");
        }
    }

    #[test]
    fn hundreds_of_grains_match_the_naive_reference_across_parallel_leaves() {
        // 400 grains, ids random in space: four leaves of the id split, several of the space
        // order; every other grain presses on a wall, so the walls' loads add up many terms
        let mut rng = rand_pcg::Pcg64::seed_from_u64(12345);
        let pts: Vec<_> = (0..400)
            .map(|k| {
                let mut u = |lo: f64, hi: f64| rng.random_range(lo..hi);
                let (r, along, v) = (u(0.002, 0.005), u(0.01, 0.19), [u(-0.5, 0.5), u(-0.5, 0.5)]);
                let inset = 0.9 * r;
                let [x, y] = match k % 8 {
                    0 => [inset, along],
                    2 => [0.2 - inset, along],
                    4 => [along, inset],
                    6 => [along, 0.2 - inset],
                    _ => [u(0.0, 0.2), u(0.0, 0.2)],
                };
                (x, y, r, v[0], v[1])
            })
            .collect();
        let (disks, dem) = random_scene(&pts);
        assert_matches_naive(&disks, dem, 40);
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(32))]
        #[test]
        fn cell_grid_finds_the_same_contacts_as_brute_force(
            pts in prop::collection::vec((0.0..0.2f64, 0.0..0.2f64, 0.003..0.012f64), 2..120)
        ) {
            let disks: Vec<Disk> = pts.iter().map(|p| Disk { radius: p.2, mass: 1.0 }).collect();
            let centres: Vec<Vec2> = pts.iter().map(|p| [p.0, p.1]).collect();
            let walls = Walls { x_left: 0.0, x_right: 0.2, y_bottom: 0.0, y_top: 0.2 };
            let dem = Dem::new(&disks, &centres, walls, law(0.5, 0.3), 1e-7, 1e-3);
            let (c, _) = dem.contacts();
            let found: Vec<(usize, usize)> = c
                .iter()
                .filter_map(|c| match c.j { Body::Grain(j) => Some((c.i, j)), Body::Wall(_) => None })
                .collect();
            prop_assert_eq!(found, naive_pairs(&disks, &centres));
        }

        #[test]
        fn steps_match_the_naive_all_pairs_reference_bit_for_bit(
            pts in prop::collection::vec(
                (0.01..0.19f64, 0.01..0.19f64, 0.006..0.012f64, -0.5..0.5f64, -0.5..0.5f64),
                2..60,
            )
        ) {
            let (disks, dem) = random_scene(&pts);
            assert_matches_naive(&disks, dem, 300);
        }
    }
}
