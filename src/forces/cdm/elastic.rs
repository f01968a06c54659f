//! An elastically compatible start for CDM, from the geometry and the wall loads alone.
//!
//! Rigid CDM has a whole set of static admissible solutions (force indeterminacy); which one
//! Gauss-Seidel returns depends on its start and order. Real grains are elastic: their forces
//! also derive from a displacement field through contact springs. Following the selection idea
//! of Olsen & Kamrin (pick, among admissible solutions, one close to elastic compatibility),
//! this solves the linear elastic network on the detected contacts - springs k_n, k_t = ratio
//! x k_n, unstretched at the measured geometry, loaded by the measured wall stresses - and
//! returns its forces. They balance every grain and wall and are compatible, but may hold a
//! little tension or exceed Coulomb; CDM started from them projects onto the admissible set
//! nearby. The scale of k_n drops out (forces do not depend on it), only the ratio matters.
//!
//! The network K u = F_ext (K = sum_c B_c^T diag(k_n, k_t) B_c, B_c the contact's relative
//! displacement map) is solved by Jacobi-preconditioned conjugate gradients, matrix-free.
//! Grains without contacts (and rigid-body modes of the whole box) are null directions the
//! balanced loads do not excite.

use super::{CdmError, CdmProblem};
use crate::frame::{Body, ContactForce, WallSide};

/// Settings of the elastic network solve.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ElasticOptions {
    /// k_t / k_n (the walls take no tangential spring when their friction is 0).
    pub tangential_ratio: f64,
    /// Stop when |F_ext - K u| <= tolerance |F_ext|.
    pub tolerance: f64,
    pub max_iterations: usize,
}

impl Default for ElasticOptions {
    fn default() -> Self {
        ElasticOptions {
            tangential_ratio: 0.5,
            tolerance: 1e-10,
            max_iterations: 20_000,
        }
    }
}

/// The elastic network's forces and how well it was solved.
#[derive(Debug, Clone, PartialEq)]
pub struct ElasticNetwork {
    pub forces: Vec<ContactForce>,
    pub iterations: usize,
    /// |F_ext - K u| / |F_ext| at the end.
    pub relative_residual: f64,
}

/// What the second body of a contact is, in the network.
#[derive(Clone, Copy)]
enum Other {
    /// A grain: three dofs from `j`.
    Grain,
    /// A loaded wall: one dof `j`, along its normal.
    Wall,
    /// A fixed wall: no dof (`j` names its unused one).
    Fixed,
}

/// One contact's relative-displacement map: dofs of i (3), of j (3, a wall's 1 or a fixed
/// wall's none), geometry.
pub(super) struct Row {
    i: usize,
    j: usize,
    other: Other,
    n: [f64; 2],
    ai: f64,
    aj: f64,
    /// Normal stiffness of this contact (1 here; the compatible start weighs it).
    pub(super) kn: f64,
    /// Tangential stiffness: k_t / k_n x kn (0 for a frictionless contact).
    pub(super) kt: f64,
    /// Its friction coefficient.
    pub(super) mu: f64,
    /// Normal stretch the spring already has at the measured geometry (the compatible start
    /// with measured overlaps: k_n x overlap in units of this row's kn); 0 otherwise.
    pub(super) preload: f64,
}

impl Row {
    /// (delta_n, delta_t) of j relative to i for displacements x.
    pub(super) fn delta(&self, x: &[f64]) -> (f64, f64) {
        let (ui, i) = ([x[self.i], x[self.i + 1]], x[self.i + 2]);
        let (uj, rj) = match self.other {
            Other::Grain => ([x[self.j], x[self.j + 1]], x[self.j + 2]),
            Other::Wall => ([x[self.j] * self.n[0], x[self.j] * self.n[1]], 0.0),
            Other::Fixed => ([0.0, 0.0], 0.0),
        };
        let (dx, dy) = (uj[0] - ui[0], uj[1] - ui[1]);
        let dn = dx * self.n[0] + dy * self.n[1];
        let dt = -dx * self.n[1] + dy * self.n[0] - i * self.ai - rj * self.aj;
        (dn, dt)
    }

    /// The columns of B that can be non-zero: (dof, d delta_n / d dof, d delta_t / d dof).
    /// A wall has one dof; its two unused entries are zero columns on it (all three on a
    /// fixed wall's, which no contact then moves).
    pub(super) fn columns(&self) -> [(usize, f64, f64); 6] {
        let [nx, ny] = self.n;
        let (i, j) = (self.i, self.j);
        let grain_i = [(i, -nx, ny), (i + 1, -ny, -nx), (i + 2, 0.0, -self.ai)];
        let other = match self.other {
            Other::Grain => [(j, nx, -ny), (j + 1, ny, nx), (j + 2, 0.0, -self.aj)],
            Other::Wall => [(j, 1.0, 0.0), (j, 0.0, 0.0), (j, 0.0, 0.0)],
            Other::Fixed => [(j, 0.0, 0.0); 3],
        };
        [
            grain_i[0], grain_i[1], grain_i[2], other[0], other[1], other[2],
        ]
    }

    /// y += B^T (a, b).
    pub(super) fn add_transpose(&self, y: &mut [f64], a: f64, b: f64) {
        let (fx, fy) = (a * self.n[0] - b * self.n[1], a * self.n[1] + b * self.n[0]);
        y[self.i] -= fx;
        y[self.i + 1] -= fy;
        y[self.i + 2] -= self.ai * b;
        match self.other {
            Other::Grain => {
                y[self.j] += fx;
                y[self.j + 1] += fy;
                y[self.j + 2] -= self.aj * b;
            }
            Other::Wall => y[self.j] += a,
            Other::Fixed => {}
        }
    }
}

pub(super) fn rows(problem: &CdmProblem, ratio: f64) -> (Vec<Row>, usize) {
    let n3 = 3 * problem.grains.len();
    let lever = |g: usize, p: [f64; 2]| {
        let c = problem.grains[g].centre;
        (p[0] - c[0]).hypot(p[1] - c[1])
    };
    let rows = problem
        .contacts
        .iter()
        .map(|c| {
            let (j, other, aj, mu) = match c.j {
                Body::Grain(j) => (3 * j, Other::Grain, lever(j, c.point), problem.material.mu),
                Body::Wall(w) => {
                    let other = if problem.fixed_walls[w as usize] {
                        Other::Fixed
                    } else {
                        Other::Wall
                    };
                    (n3 + w as usize, other, 0.0, problem.material.mu_wall)
                }
            };
            Row {
                i: 3 * c.i,
                j,
                other,
                n: c.normal,
                ai: lever(c.i, c.point),
                aj,
                kn: 1.0,
                kt: if mu > 0.0 { ratio } else { 0.0 },
                mu,
                preload: 0.0,
            }
        })
        .collect();
    (rows, n3 + 4)
}

fn apply(rows: &[Row], x: &[f64], y: &mut [f64]) {
    y.iter_mut().for_each(|v| *v = 0.0);
    for r in rows {
        let (dn, dt) = r.delta(x);
        r.add_transpose(y, r.kn * dn, r.kt * dt);
    }
}

fn diagonal(rows: &[Row], dofs: usize) -> Vec<f64> {
    tangent_diagonal(rows, dofs, |_, r| [r.kn, 0.0, r.kt])
}

/// Diagonal of sum_c B_c^T D_c B_c for per-contact symmetric 2x2 matrices D_c = [a b; b c] in
/// (n, t), given as [a, b, c] (the preconditioner of every network solve).
pub(super) fn tangent_diagonal(
    rows: &[Row],
    dofs: usize,
    d: impl Fn(usize, &Row) -> [f64; 3],
) -> Vec<f64> {
    let mut out = vec![0.0; dofs];
    for (k, r) in rows.iter().enumerate() {
        let [a, b, c] = d(k, r);
        for (k, bn, bt) in r.columns() {
            out[k] += a * bn * bn + 2.0 * b * bn * bt + c * bt * bt;
        }
    }
    out
}

/// The external load vector: each wall's load on its dof (grains and fixed walls carry none).
pub(super) fn loads(problem: &CdmProblem, dofs: usize) -> Vec<f64> {
    let n3 = 3 * problem.grains.len();
    let mut f = vec![0.0; dofs];
    for w in WallSide::ALL {
        f[n3 + w as usize] = -problem.wall_load(w);
    }
    f
}

pub(super) fn dot(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}

/// Solve the elastic network of a state (k_n = 1; forces do not depend on the scale).
pub fn elastic_network(
    problem: &CdmProblem,
    options: &ElasticOptions,
) -> Result<ElasticNetwork, CdmError> {
    if !(options.tangential_ratio >= 0.0 && options.tolerance > 0.0) {
        return Err(CdmError::Setting(
            "elastic start: the tangential ratio must be >= 0 and the tolerance > 0".into(),
        ));
    }
    super::validate_problem(problem)?;
    let (rows, dofs) = rows(problem, options.tangential_ratio);
    let f = loads(problem, dofs);
    let inv_d: Vec<f64> = diagonal(&rows, dofs)
        .iter()
        .map(|&d| if d > 0.0 { 1.0 / d } else { 0.0 })
        .collect();
    let (x, iterations, relative_residual) = conjugate_gradients(&rows, &f, &inv_d, options);
    let forces = rows
        .iter()
        .map(|r| {
            let (dn, dt) = r.delta(&x);
            ContactForce {
                fn_: -r.kn * dn,
                ft: -r.kt * dt,
            }
        })
        .collect();
    Ok(ElasticNetwork {
        forces,
        iterations,
        relative_residual,
    })
}

fn conjugate_gradients(
    rows: &[Row],
    f: &[f64],
    inv_d: &[f64],
    o: &ElasticOptions,
) -> (Vec<f64>, usize, f64) {
    let norm_f = dot(f, f).sqrt();
    let mut x = vec![0.0; f.len()];
    let mut r = f.to_vec();
    let mut z: Vec<f64> = r.iter().zip(inv_d).map(|(a, b)| a * b).collect();
    let mut p = z.clone();
    let mut q = vec![0.0; f.len()];
    let mut rz = dot(&r, &z);
    let mut k = 0;
    while k < o.max_iterations && dot(&r, &r).sqrt() > o.tolerance * norm_f {
        apply(rows, &p, &mut q);
        let pq = dot(&p, &q);
        if pq <= 0.0 {
            break;
        }
        let alpha = rz / pq;
        for ((xi, ri), (pi, qi)) in x.iter_mut().zip(r.iter_mut()).zip(p.iter().zip(&q)) {
            *xi += alpha * pi;
            *ri -= alpha * qi;
        }
        for ((zi, ri), di) in z.iter_mut().zip(&r).zip(inv_d) {
            *zi = ri * di;
        }
        let rz_new = dot(&r, &z);
        let beta = rz_new / rz;
        rz = rz_new;
        for (pi, zi) in p.iter_mut().zip(&z) {
            *pi = zi + beta * *pi;
        }
        k += 1;
    }
    let res = if norm_f > 0.0 {
        dot(&r, &r).sqrt() / norm_f
    } else {
        0.0
    };
    (x, k, res)
}
