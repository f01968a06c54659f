//! One MD step's two passes, as free functions over ranges of grains (so `rayon::join` can
//! split them): the pairs' pass computes each pair's force once, in its lower grain's row; the
//! grains' pass sums each grain's forces in id order, adds its walls' and integrates. The
//! sums that steer the run are added in id order by [`ordered_sums`].

use super::neighbours::SECOND;
use super::{ContactLaw, Particle, StepStats, WALL_NORMAL};

/// Grains per leaf of the parallel split.
pub(super) const LEAF: usize = 128;

/// The force a pair carried this step, as its two grains add it up: the force on j by i
/// (`x`, `y`; i subtracts it, j adds it), f_n, and the torques f_t x lever arm of i and of j.
/// All zero for an open pair, so the grains add it without a branch.
#[derive(Debug, Clone, Copy, Default)]
pub(super) struct PairForce {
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
pub(super) struct GrainSums {
    /// f_n on each wall, 0 where the grain does not touch it.
    wall_fn: [f64; 4],
    /// |F_i| if the grain has two or more contacts, else 0.
    unbalanced: f64,
    /// Sum of f_n over the grain's grain-grain contacts.
    pair_fn: f64,
}

/// What a grain multiplies a pair's force by: +1 as the pair's i, -1 as its j.
const SIGN: [f64; 2] = [1.0, -1.0];

/// Read-only inputs of the pairs' pass of a step.
pub(super) struct PairInput<'a> {
    pub(super) kin: &'a [Particle],
    pub(super) pair_start: &'a [usize],
    pub(super) pair_j: &'a [u32],
    pub(super) cn: &'a [f64],
    pub(super) law: ContactLaw,
    pub(super) dt: f64,
}

/// The slices a range of grains writes in the pairs' pass: its pairs' springs and forces.
pub(super) struct PairOutput<'a> {
    pub(super) ft: &'a mut [f64],
    pub(super) force: &'a mut [PairForce],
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
pub(super) struct StepInput<'a> {
    pub(super) kin: &'a [Particle],
    pub(super) inv_mass: &'a [f64],
    pub(super) inv_inertia: &'a [f64],
    pub(super) c_wall: &'a [f64],
    pub(super) start: &'a [usize],
    pub(super) row: &'a [u32],
    pub(super) pair_force: &'a [PairForce],
    /// n_k . (a point of wall k's face), per wall.
    pub(super) wall_offset: [f64; 4],
    pub(super) wall_velocity: [f64; 4],
    pub(super) law: ContactLaw,
    pub(super) dt: f64,
}

/// The slices a range of grains writes in the grains' pass of a step.
pub(super) struct StepOutput<'a> {
    pub(super) p: &'a mut [Particle],
    pub(super) theta: &'a mut [f64],
    pub(super) wall_ft: &'a mut [f64],
    pub(super) sums: &'a mut [GrainSums],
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
pub(super) struct ContactKinematics {
    pub(super) nx: f64,
    pub(super) ny: f64,
    delta: f64,
    /// Lever arm of i (centre to the middle of the overlap).
    pub(super) arm_i: f64,
    /// Relative normal velocity of j with respect to i along n (negative = approaching).
    vn: f64,
    /// Relative tangential velocity of j's contact point with respect to i's, along t.
    vt: f64,
}

/// The contact law: (f_n, f_t) from the kinematics and the previous tangential force.
#[inline(always)]
pub(super) fn contact_force(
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
pub(super) fn pair_kinematics(a: &Particle, b: &Particle) -> Option<ContactKinematics> {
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
pub(super) fn wall_kinematics(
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
pub(super) fn pair_range(inp: &PairInput<'_>, lo: usize, hi: usize, out: PairOutput<'_>) {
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
pub(super) fn step_range(
    inp: &StepInput<'_>,
    lo: usize,
    hi: usize,
    out: StepOutput<'_>,
) -> StepStats {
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
pub(super) fn ordered_sums(
    sums: &[GrainSums],
    internal: &[u32],
    lo: usize,
    hi: usize,
) -> StepStats {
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
