//! The packed NSCD system and its nonlinear Gauss-Seidel sweep, serial or block-coloured.
//!
//! Bodies are the grains (vx, vy, omega) and the four walls, each wall a body that moves only
//! along its own normal (its velocity vector stays parallel to that normal because every
//! contact on it shares that normal and the wall takes no tangential impulse). Every contact
//! is held closed (gap 0): the local law is velocity Signorini + Coulomb on
//! w = u + b, with b the theta-method share of the pre-step relative velocity. For disks the
//! 2x2 Delassus block is diagonal (W_nt = 0), so the local problem decouples: normal
//! projection first, then the tangential one onto [-mu P_n, mu P_n] (Moreau's NSGS). With the
//! associated flow rule ([`super::FlowRule`]) the local solve is instead the projection of the
//! trial impulse onto the Coulomb cone in the W metric, both components at once.
//!
//! Parallelism: the grains are split into vertical strips of equal count; a contact whose two
//! bodies lie in the same strip belongs to that strip's block, every other contact (strip
//! borders, walls touched from two strips) to the interface. Blocks touch disjoint bodies, so
//! they are independent sets processed in parallel, then the interface is swept serially.
//! Bodies are renumbered strip by strip so each block owns a contiguous slice of velocities
//! (safe `split_at_mut`, no locking); the result is bit-identical to a serial sweep in the
//! order block 0, block 1, ..., interface.

use crate::frame::{Body, WallSide};
use rand::seq::SliceRandom;
use rand_pcg::Pcg64;
use rayon::prelude::*;
use std::ops::Range;

/// One contact as the inner loop sees it: body indices relative to the slice it is swept in,
/// the coefficients of the local law, and its impulses.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct Packed {
    pub i: u32,
    pub j: u32,
    pub n: [f64; 2],
    /// Lever arms |x_c - x_i| and |x_c - x_j| (0 for a wall).
    pub ai: f64,
    pub aj: f64,
    /// Relaxation over the diagonal: omega / W_nn and omega / W_tt; 0 holds that part fixed.
    pub gn: f64,
    pub gt: f64,
    pub mu: f64,
    /// Lower bound of P_n: 0, or |P_t| / mu when the tangential impulse is held fixed.
    pub pn_min: f64,
    pub pn: f64,
    pub pt: f64,
    /// Theta-method offsets (1 - theta)/theta u^- along n and t.
    pub bn: f64,
    pub bt: f64,
}

impl Packed {
    /// Relative velocity (n, t) of j with respect to i at the contact point.
    #[inline(always)]
    fn relative_velocity(&self, vi: [f64; 3], vj: [f64; 3]) -> (f64, f64) {
        let dx = vj[0] - vi[0];
        let dy = vj[1] - vi[1];
        let un = dx * self.n[0] + dy * self.n[1];
        let ut = -dx * self.n[1] + dy * self.n[0] - vi[2] * self.ai - vj[2] * self.aj;
        (un, ut)
    }

    /// Scatter impulse increments (dpn, dpt) onto the two bodies' velocities.
    #[inline(always)]
    fn scatter(&self, b: &mut [BodyState], dpn: f64, dpt: f64) {
        let [nx, ny] = self.n;
        let (i, j) = (self.i as usize, self.j as usize);
        let (fx, fy) = (dpn * nx - dpt * ny, dpn * ny + dpt * nx);
        let bi = &mut b[i];
        bi.v[0] -= bi.inv[0] * fx;
        bi.v[1] -= bi.inv[0] * fy;
        bi.v[2] -= bi.inv[2] * self.ai * dpt;
        let bj = &mut b[j];
        let (a, t) = (bj.inv[0] * dpn, bj.inv[1] * dpt);
        bj.v[0] += a * nx - t * ny;
        bj.v[1] += a * ny + t * nx;
        bj.v[2] -= bj.inv[2] * self.aj * dpt;
    }

    /// One local solve, Signorini-Coulomb or (ASSOCIATED) the cone projection; returns
    /// (|dP|^2, |P|^2) for the impulse criterion.
    #[inline(always)]
    pub fn update<const ASSOCIATED: bool>(&mut self, b: &mut [BodyState]) -> (f64, f64) {
        let (un, ut) = self.relative_velocity(b[self.i as usize].v, b[self.j as usize].v);
        let (pn, pt) = if ASSOCIATED {
            cone_projection(
                self.pn - self.gn * (un + self.bn),
                self.pt - self.gt * (ut + self.bt),
                self.gt / self.gn,
                self.mu,
            )
        } else {
            self.coulomb(un, ut)
        };
        let (dpn, dpt) = (pn - self.pn, pt - self.pt);
        self.pn = pn;
        self.pt = pt;
        self.scatter(b, dpn, dpt);
        (dpn * dpn + dpt * dpt, pn * pn + pt * pt)
    }

    /// Moreau's decoupled local law: the normal projection, then the tangential one onto
    /// [-mu P_n, mu P_n]; a held part keeps its value.
    #[inline(always)]
    fn coulomb(&self, un: f64, ut: f64) -> (f64, f64) {
        // Plain comparisons (no NaN handling: every input is finite) keep the loop tight.
        let trial = self.pn - self.gn * (un + self.bn);
        let pn = if trial > self.pn_min {
            trial
        } else {
            self.pn_min
        };
        let pt = if self.gt > 0.0 {
            let bound = self.mu * pn;
            let trial = self.pt - self.gt * (ut + self.bt);
            if trial > bound {
                bound
            } else if trial < -bound {
                -bound
            } else {
                trial
            }
        } else {
            self.pt
        };
        (pn, pt)
    }
}

/// The point of the Coulomb cone |P_t| <= mu P_n nearest to the trial impulse (tn, tt) in the
/// metric W_nn dn^2 + W_tt dt^2, given ratio = W_nn / W_tt (the associated local law: it
/// minimises the local kinetic-energy change over the cone).
#[inline(always)]
pub(crate) fn cone_projection(tn: f64, tt: f64, ratio: f64, mu: f64) -> (f64, f64) {
    let at = tt.abs();
    if at <= mu * tn {
        return (tn, tt);
    }
    // Nearest point of the edge ray P = x (1, +-mu), x >= 0.
    let x = (ratio * tn + mu * at) / (ratio + mu * mu);
    if x > 0.0 {
        (x, mu * x * tt.signum())
    } else {
        (0.0, 0.0)
    }
}

/// A body as the inner loop sees it: velocity (vx, vy, omega) and inverse inertia
/// (1/m along n, 1/m along t, 1/I). A wall has (1/m_w, 0, 0): it moves only along its normal.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub(crate) struct BodyState {
    pub v: [f64; 3],
    pub inv: [f64; 3],
}

/// Sweep a run of contacts in storage order over their bodies' velocity slice.
fn sweep_slice<const ASSOCIATED: bool>(contacts: &mut [Packed], v: &mut [BodyState]) -> (f64, f64) {
    let mut acc = (0.0, 0.0);
    for c in contacts {
        let (d, p) = c.update::<ASSOCIATED>(v);
        acc.0 += d;
        acc.1 += p;
    }
    acc
}

/// A parallel block: its contacts and the contiguous bodies they touch.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct Block {
    pub contacts: Range<usize>,
    pub bodies: Range<usize>,
}

/// The whole packed system of one state.
#[derive(Debug, Clone)]
pub(crate) struct System {
    /// Velocity and inverse inertia per renumbered body; a wall's (vx, vy) is along its normal.
    pub v: Vec<BodyState>,
    pub contacts: Vec<Packed>,
    pub blocks: Vec<Block>,
    /// Contacts swept serially after the blocks, with body indices into the whole of `v`.
    pub interface: Range<usize>,
    /// Renumbered body of each wall (WallSide::ALL order).
    pub body_of_wall: [usize; 4],
    /// Packed position -> the problem's contact index.
    pub original: Vec<usize>,
    /// Inverse mass of each wall and the impulse its load gives per step (dt = 1), inward.
    pub wall_inv_mass: [f64; 4],
    pub wall_impulse: [f64; 4],
    /// Offset of each block's first body, to turn block-relative indices global.
    offsets: Vec<u32>,
    /// The local law: the cone projection (associated flow) or Moreau's decoupled one.
    associated: bool,
}

/// The contact-level inputs `System::build` packs.
pub(crate) struct ContactSpec {
    pub i: usize,
    pub j: Body,
    pub n: [f64; 2],
    pub ai: f64,
    pub aj: f64,
    pub mu: f64,
    pub pn: f64,
    pub pt: f64,
    pub fix_normal: bool,
    pub fix_tangential: bool,
}

/// Bodies' inertia: grain masses and moments, wall masses and loads.
pub(crate) struct Inertia {
    pub grain_mass: Vec<f64>,
    pub grain_inertia: Vec<f64>,
    /// x of each grain's centre, for the strips.
    pub grain_x: Vec<f64>,
    pub wall_mass: [f64; 4],
    pub wall_impulse: [f64; 4],
}

/// Strip of every grain: equal counts by increasing x.
fn strips(grain_x: &[f64], threads: usize) -> Vec<usize> {
    let mut rank: Vec<usize> = (0..grain_x.len()).collect();
    rank.sort_by(|&a, &b| grain_x[a].total_cmp(&grain_x[b]).then(a.cmp(&b)));
    let mut strip = vec![0; grain_x.len()];
    for (r, &g) in rank.iter().enumerate() {
        strip[g] = r * threads / grain_x.len().max(1);
    }
    strip
}

/// Strip owning each wall: the one all its grains lie in, or None (interface).
fn wall_strips(specs: &[ContactSpec], strip: &[usize]) -> [Option<usize>; 4] {
    let mut owner: [Option<Option<usize>>; 4] = [None; 4];
    for c in specs {
        if let Body::Wall(w) = c.j {
            let k = w as usize;
            owner[k] = match owner[k] {
                None => Some(Some(strip[c.i])),
                Some(Some(s)) if s == strip[c.i] => Some(Some(s)),
                _ => Some(None),
            };
        }
    }
    owner.map(|o| o.unwrap_or(Some(0)))
}

/// Within each block, interleave `STREAMS` equal runs of the body-sorted contacts (a0, b0,
/// c0, d0, a1, ...): consecutive updates then touch bodies far apart, so the processor
/// overlaps them instead of waiting on the previous store, while each run still sweeps the
/// packing in space order (which propagates load across it in one sweep, unlike a colouring).
/// Keys are (block, low body, high body, contact), sorted by block.
fn interleave(order: &mut [(usize, usize, usize, usize)]) {
    const STREAMS: usize = 4;
    let mut start = 0;
    while start < order.len() {
        let block = order[start].0;
        let len = order[start..].iter().take_while(|o| o.0 == block).count();
        let run = len.div_ceil(STREAMS);
        let src: Vec<_> = order[start..start + len].to_vec();
        let picked = (0..run)
            .flat_map(|k| (0..STREAMS).map(move |s| s * run + k))
            .filter(|&i| i < len);
        for (dst, i) in order[start..start + len].iter_mut().zip(picked) {
            *dst = src[i];
        }
        start += len;
    }
}

/// The bodies renumbered strip by strip: each strip's grains by increasing x, then the walls
/// only its grains touch; the walls shared by strips come last.
struct Numbering {
    body_of_grain: Vec<usize>,
    body_of_wall: [usize; 4],
    /// First body of each strip, then the end of the last strip's bodies (`threads + 1`).
    starts: Vec<usize>,
    /// Number of bodies, the shared walls included.
    bodies: usize,
}

impl Numbering {
    fn new(specs: &[ContactSpec], inertia: &Inertia, threads: usize) -> Self {
        let n_grains = inertia.grain_mass.len();
        let strip = strips(&inertia.grain_x, threads);
        let wall_strip = wall_strips(specs, &strip);
        let mut body_of_grain = vec![0; n_grains];
        let mut body_of_wall = [0; 4];
        let mut starts = Vec::with_capacity(threads + 1);
        let mut next = 0;
        let mut by_x: Vec<usize> = (0..n_grains).collect();
        by_x.sort_by(|&a, &b| inertia.grain_x[a].total_cmp(&inertia.grain_x[b]));
        for s in 0..threads {
            starts.push(next);
            for &g in by_x.iter().filter(|&&g| strip[g] == s) {
                body_of_grain[g] = next;
                next += 1;
            }
            for k in (0..4).filter(|&k| wall_strip[k] == Some(s)) {
                body_of_wall[k] = next;
                next += 1;
            }
        }
        for k in (0..4).filter(|&k| wall_strip[k].is_none()) {
            body_of_wall[k] = next;
            next += 1;
        }
        starts.push(next);
        Numbering {
            body_of_grain,
            body_of_wall,
            starts,
            bodies: next,
        }
    }

    fn body(&self, j: Body) -> usize {
        match j {
            Body::Grain(g) => self.body_of_grain[g],
            Body::Wall(w) => self.body_of_wall[w as usize],
        }
    }

    /// The strip a body belongs to; None for a wall shared by strips.
    fn strip_of(&self, b: usize) -> Option<usize> {
        self.starts.windows(2).position(|w| b >= w[0] && b < w[1])
    }

    /// Every contact's key (block, low body, high body, contact), in sweep order: by block
    /// (the strip both bodies lie in, or `threads` for the interface), then by bodies,
    /// interleaved (`interleave`).
    fn contact_order(
        &self,
        specs: &[ContactSpec],
        threads: usize,
    ) -> Vec<(usize, usize, usize, usize)> {
        let mut order: Vec<(usize, usize, usize, usize)> = specs
            .iter()
            .enumerate()
            .map(|(k, c)| {
                let (bi, bj) = (self.body_of_grain[c.i], self.body(c.j));
                let block = match (self.strip_of(bi), self.strip_of(bj)) {
                    (Some(a), Some(b)) if a == b => a,
                    _ => threads,
                };
                (block, bi.min(bj), bi.max(bj), k)
            })
            .collect();
        order.sort_unstable();
        interleave(&mut order);
        order
    }

    /// Each body's inverse inertia, at rest.
    fn body_states(&self, inertia: &Inertia) -> Vec<BodyState> {
        let mut v = vec![BodyState::default(); self.bodies];
        for (g, &b) in self.body_of_grain.iter().enumerate() {
            let im = 1.0 / inertia.grain_mass[g];
            v[b].inv = [im, im, 1.0 / inertia.grain_inertia[g]];
        }
        for (k, &b) in self.body_of_wall.iter().enumerate() {
            v[b].inv = [1.0 / inertia.wall_mass[k], 0.0, 0.0];
        }
        v
    }
}

impl System {
    /// Pack a state: renumber bodies strip by strip, sort contacts into blocks and interface.
    pub fn build(
        specs: &[ContactSpec],
        inertia: &Inertia,
        relaxation: f64,
        threads: usize,
        associated: bool,
    ) -> Self {
        let threads = threads.clamp(1, inertia.grain_mass.len().max(1));
        let num = Numbering::new(specs, inertia, threads);
        let order = num.contact_order(specs, threads);
        let mut blocks = Vec::with_capacity(threads);
        let mut contacts = Vec::with_capacity(specs.len());
        let mut original = Vec::with_capacity(specs.len());
        let mut offsets = Vec::with_capacity(specs.len());
        for s in 0..=threads {
            let first = contacts.len();
            let base = if s < threads { num.starts[s] } else { 0 };
            for &(_, _, _, k) in order.iter().filter(|o| o.0 == s) {
                let c = &specs[k];
                contacts.push(Self::pack(
                    c,
                    num.body_of_grain[c.i] - base,
                    num.body(c.j) - base,
                    inertia,
                    relaxation,
                ));
                original.push(k);
                offsets.push(base as u32);
            }
            if s < threads {
                blocks.push(Block {
                    contacts: first..contacts.len(),
                    bodies: num.starts[s]..num.starts[s + 1],
                });
            }
        }
        let interface = blocks.last().map_or(0, |b| b.contacts.end)..contacts.len();
        let wall_inv_mass = inertia
            .wall_mass
            .map(|m| if m > 0.0 { 1.0 / m } else { 0.0 });
        System {
            v: num.body_states(inertia),
            contacts,
            blocks,
            interface,
            body_of_wall: num.body_of_wall,
            original,
            wall_inv_mass,
            wall_impulse: inertia.wall_impulse,
            offsets,
            associated,
        }
    }

    fn pack(c: &ContactSpec, bi: usize, bj: usize, inertia: &Inertia, relaxation: f64) -> Packed {
        let wi = 1.0 / inertia.grain_mass[c.i];
        let ri = c.ai / inertia.grain_inertia[c.i];
        let (wjn, wjt, rj, aj) = match c.j {
            Body::Grain(g) => {
                let w = 1.0 / inertia.grain_mass[g];
                (w, w, c.aj / inertia.grain_inertia[g], c.aj)
            }
            Body::Wall(w) => (1.0 / inertia.wall_mass[w as usize], 0.0, 0.0, 0.0),
        };
        let wnn = wi + wjn;
        let wtt = wi + wjt + c.ai * ri + aj * rj;
        let pn_min = if c.fix_tangential && c.mu > 0.0 {
            c.pt.abs() / c.mu
        } else {
            0.0
        };
        Packed {
            i: bi as u32,
            j: bj as u32,
            n: c.n,
            ai: c.ai,
            aj,
            // two held grains (infinite masses): the contact keeps its start
            gn: if c.fix_normal || wnn == 0.0 {
                0.0
            } else {
                relaxation / wnn
            },
            gt: if c.fix_tangential || wtt == 0.0 {
                0.0
            } else {
                relaxation / wtt
            },
            mu: c.mu,
            pn_min,
            pn: c.pn.max(pn_min),
            pt: if c.fix_tangential {
                c.pt
            } else {
                c.pt.clamp(-c.mu * c.pn.max(0.0), c.mu * c.pn.max(0.0))
            },
            bn: 0.0,
            bt: 0.0,
        }
    }

    /// A contact with global body indices (blocks store theirs relative to the block).
    fn global(&self, k: usize) -> Packed {
        let mut c = self.contacts[k];
        c.i += self.offsets[k];
        c.j += self.offsets[k];
        c
    }

    /// Start a time step: v^- is the current velocity; the theta offsets come from it, then
    /// the walls' load impulses and the warm-start impulses are applied (v = v^- + M^-1 (dt F
    /// + H P)), so the velocities stay consistent with the impulses during the sweeps.
    pub fn begin_step(&mut self, theta: f64) {
        let share = (1.0 - theta) / theta;
        for k in 0..self.contacts.len() {
            let g = self.global(k);
            let (un, ut) = g.relative_velocity(self.v[g.i as usize].v, self.v[g.j as usize].v);
            self.contacts[k].bn = share * un;
            self.contacts[k].bt = share * ut;
        }
        for (k, w) in WallSide::ALL.into_iter().enumerate() {
            let dv = self.wall_impulse[k] * self.wall_inv_mass[k];
            let n = w.normal();
            let b = self.body_of_wall[k];
            self.v[b].v[0] -= dv * n[0];
            self.v[b].v[1] -= dv * n[1];
        }
        for k in 0..self.contacts.len() {
            let g = self.global(k);
            g.scatter(&mut self.v, g.pn, g.pt);
        }
    }

    /// One sweep in storage order, the blocks in parallel when there are several.
    pub fn sweep(&mut self) -> (f64, f64) {
        let (head, tail) = self.contacts.split_at_mut(self.interface.start);
        let mut jobs: Vec<(&mut [Packed], &mut [BodyState])> =
            Vec::with_capacity(self.blocks.len());
        let (mut c_rest, mut v_rest) = (head, self.v.as_mut_slice());
        for b in &self.blocks {
            let (c, cr) = c_rest.split_at_mut(b.contacts.len());
            let (v, vr) = v_rest.split_at_mut(b.bodies.len());
            jobs.push((c, v));
            c_rest = cr;
            v_rest = vr;
        }
        let slice = if self.associated {
            sweep_slice::<true>
        } else {
            sweep_slice::<false>
        };
        let blocks = if jobs.len() > 1 {
            jobs.into_par_iter()
                .map(|(c, v)| slice(c, v))
                .reduce(|| (0.0, 0.0), |a, b| (a.0 + b.0, a.1 + b.1))
        } else {
            jobs.into_iter()
                .map(|(c, v)| slice(c, v))
                .fold((0.0, 0.0), |a, b| (a.0 + b.0, a.1 + b.1))
        };
        let edge = slice(tail, &mut self.v);
        (blocks.0 + edge.0, blocks.1 + edge.1)
    }

    #[cfg(test)]
    /// The same sweep done serially, block after block (the reference for the parallel one).
    pub fn sweep_serial(&mut self) -> (f64, f64) {
        let mut acc = (0.0, 0.0);
        for k in 0..self.contacts.len() {
            let (d, p) = self.update_global(k);
            acc.0 += d;
            acc.1 += p;
        }
        acc
    }

    /// One sweep in a fresh random order over all contacts.
    pub fn sweep_random(&mut self, order: &mut [usize], rng: &mut Pcg64) -> (f64, f64) {
        order.shuffle(rng);
        let mut acc = (0.0, 0.0);
        for &k in order.iter() {
            let (d, p) = self.update_global(k);
            acc.0 += d;
            acc.1 += p;
        }
        acc
    }

    fn update_global(&mut self, k: usize) -> (f64, f64) {
        let off = self.offsets[k] as usize;
        let v = &mut self.v[off..];
        if self.associated {
            self.contacts[k].update::<true>(v)
        } else {
            self.contacts[k].update::<false>(v)
        }
    }

    /// Impulses (P_n, P_t) per contact of the problem, in the problem's order.
    pub fn impulses(&self) -> Vec<(f64, f64)> {
        let mut out = vec![(0.0, 0.0); self.contacts.len()];
        for (c, &k) in self.contacts.iter().zip(&self.original) {
            out[k] = (c.pn, c.pt);
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    /// A random network of `n` grains: random pairs, some wall contacts, random normals.
    fn random_specs(n: usize, pairs: &[(usize, usize, f64, f64)]) -> (Vec<ContactSpec>, Inertia) {
        let specs = pairs
            .iter()
            .map(|&(a, b, angle, p)| {
                let j = if b % 5 == 0 {
                    Body::Wall(WallSide::ALL[b % 4])
                } else {
                    Body::Grain(b % n)
                };
                let n_ = match j {
                    Body::Wall(w) => w.normal(),
                    Body::Grain(_) => [angle.cos(), angle.sin()],
                };
                ContactSpec {
                    i: a % n,
                    j,
                    n: n_,
                    ai: 1.0 + 0.1 * p,
                    aj: 0.8,
                    mu: 0.4,
                    pn: p,
                    pt: 0.1 * p,
                    fix_normal: false,
                    fix_tangential: false,
                }
            })
            .filter(|c| c.j != Body::Grain(c.i))
            .collect();
        let inertia = Inertia {
            grain_mass: (0..n).map(|g| 1.0 + g as f64 * 0.1).collect(),
            grain_inertia: (0..n).map(|g| 0.5 + g as f64 * 0.05).collect(),
            grain_x: (0..n).map(|g| ((g * 7919) % n) as f64).collect(),
            wall_mass: [3.0, 4.0, 5.0, 6.0],
            wall_impulse: [1.0, 1.0, 2.0, 2.0],
        };
        (specs, inertia)
    }

    /// Textbook NSGS on the problem's own numbering: body velocities, r x omega terms, the
    /// Delassus diagonal from its definition. Sweeps the contacts in the given order.
    fn naive(
        specs: &[ContactSpec],
        m: &Inertia,
        order: &[usize],
        sweeps: usize,
        omega: f64,
        associated: bool,
    ) -> Vec<(f64, f64)> {
        let n = m.grain_mass.len();
        let mut v = vec![[0.0f64; 3]; n];
        let mut wall = [0.0f64; 4];
        let mut p: Vec<(f64, f64)> = specs
            .iter()
            .map(|c| (c.pn, c.pt.clamp(-c.mu * c.pn, c.mu * c.pn)))
            .collect();
        for ((w, j), mass) in wall.iter_mut().zip(&m.wall_impulse).zip(&m.wall_mass) {
            *w = -j / mass;
        }
        let apply =
            |v: &mut Vec<[f64; 3]>, wall: &mut [f64; 4], c: &ContactSpec, dn: f64, dt: f64| {
                let t = [-c.n[1], c.n[0]];
                let f = [dn * c.n[0] + dt * t[0], dn * c.n[1] + dt * t[1]];
                let mi = m.grain_mass[c.i];
                // r_i = ai n; torque on i of -f: (ai n) x (-f) = -ai dt
                v[c.i] = [
                    v[c.i][0] - f[0] / mi,
                    v[c.i][1] - f[1] / mi,
                    v[c.i][2] - c.ai * dt / m.grain_inertia[c.i],
                ];
                match c.j {
                    Body::Grain(j) => {
                        let mj = m.grain_mass[j];
                        // r_j = -aj n; torque of f: (-aj n) x f = -aj dt
                        v[j] = [
                            v[j][0] + f[0] / mj,
                            v[j][1] + f[1] / mj,
                            v[j][2] - c.aj * dt / m.grain_inertia[j],
                        ];
                    }
                    Body::Wall(w) => wall[w as usize] += dn / m.wall_mass[w as usize],
                }
            };
        for (c, q) in specs.iter().zip(&p) {
            apply(&mut v, &mut wall, c, q.0, q.1);
        }
        for _ in 0..sweeps {
            for &k in order {
                let c = &specs[k];
                let t = [-c.n[1], c.n[0]];
                let vi = v[c.i];
                // velocity of i's material point at the contact: v + omega z x (ai n) = v + omega ai t
                let pi = [vi[0] + vi[2] * c.ai * t[0], vi[1] + vi[2] * c.ai * t[1]];
                let (pj, wnn, wtt) = match c.j {
                    Body::Grain(j) => {
                        let vj = v[j];
                        let (mj, ij) = (m.grain_mass[j], m.grain_inertia[j]);
                        let pj = [vj[0] - vj[2] * c.aj * t[0], vj[1] - vj[2] * c.aj * t[1]];
                        let mi = m.grain_mass[c.i];
                        (
                            pj,
                            1.0 / mi + 1.0 / mj,
                            1.0 / mi
                                + 1.0 / mj
                                + c.ai * c.ai / m.grain_inertia[c.i]
                                + c.aj * c.aj / ij,
                        )
                    }
                    Body::Wall(w) => {
                        let vw = wall[w as usize];
                        let mi = m.grain_mass[c.i];
                        (
                            [vw * c.n[0], vw * c.n[1]],
                            1.0 / mi + 1.0 / m.wall_mass[w as usize],
                            1.0 / mi + c.ai * c.ai / m.grain_inertia[c.i],
                        )
                    }
                };
                let u = [pj[0] - pi[0], pj[1] - pi[1]];
                let un = u[0] * c.n[0] + u[1] * c.n[1];
                let ut = u[0] * t[0] + u[1] * t[1];
                let trial = (p[k].0 - omega * un / wnn, p[k].1 - omega * ut / wtt);
                let (pn, pt) = if associated {
                    nearest_in_cone(trial, wnn, wtt, c.mu)
                } else {
                    let pn = trial.0.max(0.0);
                    (pn, trial.1.clamp(-c.mu * pn, c.mu * pn))
                };
                apply(&mut v, &mut wall, c, pn - p[k].0, pt - p[k].1);
                p[k] = (pn, pt);
            }
        }
        p
    }

    /// Reference projection onto the cone |t| <= mu n in the metric wnn dn^2 + wtt dt^2: the
    /// nearest of the candidates (the point itself when inside, the apex, the foot on either
    /// edge ray).
    fn nearest_in_cone(p: (f64, f64), wnn: f64, wtt: f64, mu: f64) -> (f64, f64) {
        let dist = |q: (f64, f64)| wnn * (q.0 - p.0).powi(2) + wtt * (q.1 - p.1).powi(2);
        let mut candidates = vec![(0.0, 0.0)];
        if p.1.abs() <= mu * p.0 {
            candidates.push(p);
        }
        for s in [-1.0, 1.0] {
            let x = ((wnn * p.0 + wtt * s * mu * p.1) / (wnn + wtt * mu * mu)).max(0.0);
            candidates.push((x, s * mu * x));
        }
        candidates
            .into_iter()
            .min_by(|a, b| dist(*a).total_cmp(&dist(*b)))
            .unwrap()
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(256))]
        #[test]
        fn cone_projection_is_the_nearest_point_of_the_cone(
            tn in -3.0f64..3.0,
            tt in -3.0f64..3.0,
            wnn in 0.1f64..10.0,
            wtt in 0.1f64..10.0,
            mu in 0.0f64..2.0,
        ) {
            let got = cone_projection(tn, tt, wnn / wtt, mu);
            prop_assert!(got.0 >= 0.0 && got.1.abs() <= mu * got.0 * (1.0 + 1e-12) + 1e-15);
            let want = nearest_in_cone((tn, tt), wnn, wtt, mu);
            prop_assert!((got.0 - want.0).abs() < 1e-9 && (got.1 - want.1).abs() < 1e-9, "{:?} vs {:?}", got, want);
            // No point of a fine sample of the cone is nearer.
            let dist = |q: (f64, f64)| wnn * (q.0 - tn).powi(2) + wtt * (q.1 - tt).powi(2);
            for a in 0..=40 {
                for r in 0..=60 {
                    let x = r as f64 * 0.1;
                    let q = (x, mu * x * (a as f64 / 20.0 - 1.0));
                    prop_assert!(dist(got) <= dist(q) + 1e-9);
                }
            }
        }
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(48))]
        #[test]
        fn block_sweeps_match_the_serial_sweep_and_a_textbook_reference(
            n in 4usize..40,
            pairs in prop::collection::vec((0usize..40, 0usize..40, 0.0f64..6.3, 0.0f64..2.0), 1..120),
            threads in 1usize..4,
            omega in 0.5f64..1.9,
            associated in any::<bool>(),
        ) {
            let (specs, inertia) = random_specs(n, &pairs);
            let mut par = System::build(&specs, &inertia, omega, threads, associated);
            let mut ser = par.clone();
            par.begin_step(1.0);
            ser.begin_step(1.0);
            for _ in 0..5 {
                // The sums are added in another order; the impulses must be identical.
                let (a, b) = (par.sweep(), ser.sweep_serial());
                prop_assert!((a.0 - b.0).abs() <= 1e-12 * b.0 && (a.1 - b.1).abs() <= 1e-12 * b.1);
            }
            prop_assert_eq!(par.impulses(), ser.impulses());
            let order: Vec<usize> = par.original.clone();
            let want = naive(&specs, &inertia, &order, 5, omega, associated);
            for (a, b) in par.impulses().iter().zip(&want) {
                let scale = 1.0 + b.0.abs() + b.1.abs();
                prop_assert!((a.0 - b.0).abs() < 1e-9 * scale && (a.1 - b.1).abs() < 1e-9 * scale, "{:?} vs {:?}", a, b);
            }
        }
    }
}
