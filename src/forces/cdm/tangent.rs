//! The tangent stiffness of a contact network, K = sum_c B_c^T D_c B_c + shift, assembled as
//! a sparse matrix and solved by sparse Cholesky (faer's supernodal LL^T with a fill-reducing
//! ordering, which nalgebra-sparse's Cholesky does not have).
//!
//! Every Newton step of the compatible solves ([`super::compatible`]) solves such a network;
//! only the per-contact 2x2 stiffness D_c changes between steps (a contact sticks, slides or
//! opens), never which dofs it couples. So the sparsity pattern, its fill-reducing ordering and
//! the symbolic factorisation are computed once per problem and each step costs one numeric
//! factorisation and two triangular solves. On the 1852-grain packings (5560 dofs) that is a
//! few milliseconds, where Jacobi-preconditioned conjugate gradients needed hundreds of
//! iterations per step (the network's stiffness spans the 1e-6 shift that holds grains with
//! no stuck contact to the full contact stiffness). A dof that no contact touches (a grain
//! left without contacts) gets a unit diagonal and stays at zero.

use super::CdmError;
use super::elastic::Row;
use faer::Side;
use faer::linalg::solvers::Solve;
use faer::sparse::linalg::solvers::{Llt, SymbolicLlt};
use faer::sparse::{Argsort, Pair, SparseColMat, SymbolicSparseColMat};

/// Entries of a contact's 6x6 block in the lower triangle (row >= column in the local order).
const BLOCK: usize = 21;

/// A network's pattern and symbolic factorisation, ready for any tangent stiffness.
pub(super) struct TangentNetwork {
    dofs: usize,
    pattern: SymbolicSparseColMat<usize>,
    order: Argsort<usize>,
    symbolic: SymbolicLlt<usize>,
}

impl TangentNetwork {
    /// The pattern of `rows` over `dofs` dofs: each contact's block and every diagonal.
    pub(super) fn new(rows: &[Row], dofs: usize) -> Result<TangentNetwork, CdmError> {
        let mut pairs = Vec::with_capacity(rows.len() * BLOCK + dofs);
        for r in rows {
            let cols = r.columns();
            for (a, ca) in cols.iter().enumerate() {
                for cb in &cols[..=a] {
                    let (row, col) = (ca.0.max(cb.0), ca.0.min(cb.0));
                    pairs.push(Pair { row, col });
                }
            }
        }
        pairs.extend((0..dofs).map(|k| Pair { row: k, col: k }));
        let (pattern, order) = SymbolicSparseColMat::try_new_from_indices(dofs, dofs, &pairs)
            .map_err(|e| CdmError::Setting(format!("tangent network: {e:?}")))?;
        let symbolic = SymbolicLlt::try_new(pattern.as_ref(), Side::Lower)
            .map_err(|e| CdmError::Setting(format!("tangent network: {e:?}")))?;
        Ok(TangentNetwork {
            dofs,
            pattern,
            order,
            symbolic,
        })
    }

    /// Solve (sum_c B_c^T D_c B_c + diag(shift)) x = rhs, D_c = [a b; b c] given as `d[c]`;
    /// None when the matrix is not positive definite to round-off.
    pub(super) fn solve(
        &self,
        rows: &[Row],
        d: &[[f64; 3]],
        shift: &[f64],
        rhs: &[f64],
    ) -> Option<Vec<f64>> {
        let values = self.values(rows, d, shift);
        let matrix =
            SparseColMat::new_from_argsort(self.pattern.clone(), &self.order, &values).ok()?;
        let factor =
            Llt::try_new_with_symbolic(self.symbolic.clone(), matrix.as_ref(), Side::Lower).ok()?;
        let b = faer::Col::<f64>::from_fn(self.dofs, |k| rhs[k]);
        let x = factor.solve(&b);
        let x: Vec<f64> = (0..self.dofs).map(|k| x[k]).collect();
        x.iter().all(|v| v.is_finite()).then_some(x)
    }

    /// The matrix entries in the order of the pattern's pairs. The shift is a fraction of a
    /// dof's stuck stiffness, so a dof without it is touched by no stiff contact: it gets 1.
    fn values(&self, rows: &[Row], d: &[[f64; 3]], shift: &[f64]) -> Vec<f64> {
        let mut values = Vec::with_capacity(rows.len() * BLOCK + self.dofs);
        for (r, &[a, b, c]) in rows.iter().zip(d) {
            let cols = r.columns();
            for (i, &(_, ni, ti)) in cols.iter().enumerate() {
                // row i of B^T D: (a ni + b ti, b ni + c ti) against column j's (nj, tj)
                let (p, q) = (a * ni + b * ti, b * ni + c * ti);
                values.extend(cols[..=i].iter().map(|&(_, nj, tj)| p * nj + q * tj));
            }
        }
        values.extend(shift.iter().map(|&s| if s > 0.0 { s } else { 1.0 }));
        values
    }
}

#[cfg(test)]
mod tests {
    use super::TangentNetwork;
    use crate::forces::cdm::elastic::{Row, rows};
    use crate::forces::cdm::{CdmProblem, Material, WallStress};
    use crate::frame::{Contact, Grain, WallSide, Walls};
    use nalgebra::{DMatrix, DVector};
    use proptest::prelude::*;

    /// A row of `n` touching disks between the left and right walls, the middle one free of
    /// contacts when `gap` (its dofs must stay at zero).
    fn chain(n: usize, jitter: &[f64], gap: bool) -> (Vec<Grain>, Vec<Contact>, Walls) {
        let grains: Vec<Grain> = (0..n)
            .map(|k| Grain {
                centre: [2.0 * k as f64 + 1.0, 1.0 + jitter[k]],
                radius: 1.0,
                theta: 0.0,
            })
            .collect();
        let walls = Walls {
            x_left: 0.0,
            x_right: 2.0 * n as f64,
            y_bottom: -5.0,
            y_top: 5.0,
        };
        let free = if gap { Some(n / 2) } else { None };
        let mut contacts: Vec<Contact> = (0..n - 1)
            .filter(|&k| free != Some(k) && free != Some(k + 1))
            .map(|k| Contact::between_grains(k, &grains[k], k + 1, &grains[k + 1]))
            .collect();
        contacts.push(Contact::with_wall(0, &grains[0], WallSide::Left, &walls));
        contacts.push(Contact::with_wall(
            n - 1,
            &grains[n - 1],
            WallSide::Right,
            &walls,
        ));
        (grains, contacts, walls)
    }

    /// The naive reference: the dense matrix column by column, A e_k, from the rows' maps.
    fn dense(rows: &[Row], d: &[[f64; 3]], shift: &[f64], dofs: usize) -> DMatrix<f64> {
        let mut a = DMatrix::zeros(dofs, dofs);
        for k in 0..dofs {
            let mut e = vec![0.0; dofs];
            e[k] = 1.0;
            let mut col = vec![0.0; dofs];
            for (r, &[p, q, s]) in rows.iter().zip(d) {
                let (dn, dt) = r.delta(&e);
                r.add_transpose(&mut col, p * dn + q * dt, q * dn + s * dt);
            }
            col[k] += if shift[k] > 0.0 { shift[k] } else { 1.0 };
            a.set_column(k, &DVector::from_vec(col));
        }
        a
    }

    proptest! {
        #[test]
        fn the_sparse_factor_solves_what_the_dense_matrix_does(
            n in 3usize..7,
            jitter in prop::collection::vec(-0.2f64..0.2, 7),
            gap in any::<bool>(),
            modes in prop::collection::vec(0usize..3, 8),
            rhs in prop::collection::vec(-1.0f64..1.0, 25),
        ) {
            let (grains, contacts, walls) = chain(n, &jitter, gap);
            let problem = CdmProblem {
                grains: &grains,
                contacts: &contacts,
                walls,
                stress: WallStress { sigma_xx_pa: 1.0, sigma_yy_pa: 1.0 },
                material: Material { density_kg_m3: 1.0, rod_length_m: 1.0, mu: 0.3, mu_wall: 0.0 },
                fixed_walls: [false; 4],
            };
            let (rows, dofs) = rows(&problem, 0.5);
            // stuck, sliding (rank one) or open contacts, as Newton's modes make them
            let d: Vec<[f64; 3]> = rows
                .iter()
                .zip(&modes)
                .map(|(_, &m)| match m {
                    0 => [1.0, 0.0, 0.5],
                    1 => [0.8, 0.24, 0.072],
                    _ => [0.0, 0.0, 0.0],
                })
                .collect();
            let mut shift = vec![0.0; dofs];
            for r in &rows {
                for (k, bn, bt) in r.columns() {
                    shift[k] += 1e-3 * (bn * bn + 0.5 * bt * bt);
                }
            }
            // a grain without contacts carries no load
            let touched: Vec<bool> = shift.iter().map(|s| *s > 0.0).collect();
            let b: Vec<f64> = (0..dofs).map(|k| if touched[k] { rhs[k] } else { 0.0 }).collect();
            let x = TangentNetwork::new(&rows, dofs).unwrap().solve(&rows, &d, &shift, &b).unwrap();
            let a = dense(&rows, &d, &shift, dofs);
            let reference = a.clone().lu().solve(&DVector::from_vec(b.clone())).unwrap();
            let scale = reference.amax().max(1.0);
            for k in 0..dofs {
                prop_assert!((x[k] - reference[k]).abs() <= 1e-8 * scale, "dof {k}: {} against {}", x[k], reference[k]);
                if !touched[k] {
                    prop_assert_eq!(x[k], 0.0);
                }
            }
        }
    }
}
