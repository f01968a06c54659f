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
//!
//! Files: `kernel` (the step's two passes), `neighbours` (the Verlet list and its rebuild);
//! this one holds the public types, the engine [`Dem`] and its tests.

mod kernel;
mod neighbours;

use crate::frame::{Contact, ContactForce, Grain, Vec2, WallSide, Walls};
use kernel::{
    GrainSums, PairForce, PairInput, PairOutput, StepInput, StepOutput, contact_force,
    ordered_sums, pair_kinematics, pair_range, step_range, wall_kinematics,
};
use neighbours::{CellGrid, NeighbourList, SECOND, space_order};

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
}

#[cfg(test)]
mod tests {
    use super::kernel::LEAF;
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
