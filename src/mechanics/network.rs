//! Contact-network statistics: coordination number z, rattlers, packing fraction and the
//! degree of hyperstaticity h of the paper's eq. 3, N_I + h = D N_c + k.
//!
//! Conventions (the paper leaves them open; the validation report states them):
//! - only force-carrying contacts count (fn > 0 for forces; the detected network otherwise);
//! - a rattler is a grain with fewer than 2 contacts, removed iteratively (a grain held by a
//!   single contact cannot be in equilibrium under load; removing it may leave its neighbour
//!   with one contact too);
//! - z = (2 N_gg + N_gw) / N_nr over the non-rattler grains, wall contacts counted once;
//! - h from eq. 3 with N_I = 3 N_p and k = 3 N_rattlers (the floating grains' mechanisms),
//!   the walls being fixed: h = 2 N_c + 3 N_r - 3 N_p, N_c counting non-rattler contacts.
//!
//! [`equilibrium_rank`] gives h and k without the rattler assumption, from the rank r of the
//! equilibrium matrix G (3 N_p rows: force and torque balance of each grain; 2 N_c columns:
//! f_n and f_t of each contact): h = 2 N_c - r (self-stresses) and k = 3 N_p - r (mechanisms).
//! A dense SVD of a 5556 x 7000 matrix takes minutes, so the rank comes from a sparse
//! elimination: grains numbered along x so that each column touches a narrow band of rows,
//! columns reduced one at a time against the pivot vectors found so far (largest-entry
//! pivot), each stored as a dense window of rows; a column whose remainder falls below
//! 1e-9 of its norm is dependent. Torque rows are divided by the grain's radius so all
//! entries are O(1) and one relative tolerance fits.

use crate::frame::{Body, Contact, Grain, Vec2, Walls};

/// The network statistics of one state.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct NetworkStats {
    pub grains: usize,
    pub contacts: usize,
    pub rattlers: usize,
    /// Coordination number over non-rattlers.
    pub z: f64,
    /// Degree of hyperstaticity from eq. 3 (see the module doc for k).
    pub h_eq3: i64,
    /// Packing fraction: disk area over the area inside the walls.
    pub phi: f64,
}

impl NetworkStats {
    pub fn rattler_fraction(&self) -> f64 {
        self.rattlers as f64 / self.grains.max(1) as f64
    }
}

/// Rattler flags: grains left with fewer than 2 active contacts after iterative removal.
pub fn rattlers(n_grains: usize, contacts: &[Contact], active: &[bool]) -> Vec<bool> {
    let mut rattler = vec![false; n_grains];
    loop {
        let mut degree = vec![0usize; n_grains];
        for (c, _) in contacts.iter().zip(active).filter(|(_, a)| **a) {
            match c.j {
                Body::Grain(j) if rattler[j] || rattler[c.i] => {}
                Body::Grain(j) => {
                    degree[c.i] += 1;
                    degree[j] += 1;
                }
                Body::Wall(_) => degree[c.i] += 1,
            }
        }
        let mut changed = false;
        for g in 0..n_grains {
            if !rattler[g] && degree[g] < 2 {
                rattler[g] = true;
                changed = true;
            }
        }
        if !changed {
            return rattler;
        }
    }
}

/// Network statistics of a state; `active[c]` says whether contact c carries load.
pub fn network_stats(
    grains: &[Grain],
    contacts: &[Contact],
    active: &[bool],
    walls: &Walls,
) -> NetworkStats {
    let rattler = rattlers(grains.len(), contacts, active);
    let n_r = rattler.iter().filter(|r| **r).count();
    let mut ends = 0usize;
    let mut n_c = 0usize;
    for (c, _) in contacts.iter().zip(active).filter(|(_, a)| **a) {
        if rattler[c.i] {
            continue;
        }
        match c.j {
            Body::Grain(j) if rattler[j] => {}
            Body::Grain(_) => {
                n_c += 1;
                ends += 2;
            }
            Body::Wall(_) => {
                n_c += 1;
                ends += 1;
            }
        }
    }
    let n_p = grains.len();
    let n_nr = n_p - n_r;
    let disk_area: f64 = grains
        .iter()
        .map(|g| std::f64::consts::PI * g.radius * g.radius)
        .sum();
    NetworkStats {
        grains: n_p,
        contacts: n_c,
        rattlers: n_r,
        z: if n_nr > 0 {
            ends as f64 / n_nr as f64
        } else {
            0.0
        },
        h_eq3: 2 * n_c as i64 + 3 * n_r as i64 - 3 * n_p as i64,
        phi: disk_area / walls.area(),
    }
}

/// Degrees of hyperstaticity h and hypostaticity k from the rank of the equilibrium matrix.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Indeterminacy {
    pub rank: usize,
    /// h = 2 N_c - rank: the dimension of the self-stress space (force indeterminacy).
    pub h: i64,
    /// k = 3 N_p - rank: the dimension of the mechanism space (velocity indeterminacy).
    pub k: i64,
}

/// Relative size below which a reduced column counts as dependent.
const RANK_TOLERANCE: f64 = 1e-9;

/// A column of the equilibrium matrix as (row, value) entries.
type Column = Vec<(usize, f64)>;

/// The two columns (f_n, f_t) of contact c: the forces and torques (torque / radius) it puts
/// on each grain per unit force, rows numbered by `slot[grain]`.
fn contact_columns(grains: &[Grain], c: &Contact, slot: &[usize]) -> [Column; 2] {
    let t = c.tangent();
    let dirs: [Vec2; 2] = [c.normal, t];
    dirs.map(|d| {
        let mut col = Vec::with_capacity(6);
        let mut push = |g: usize, sign: f64| {
            let r = [
                c.point[0] - grains[g].centre[0],
                c.point[1] - grains[g].centre[1],
            ];
            let torque = r[0] * d[1] - r[1] * d[0];
            let row = 3 * slot[g];
            col.push((row, sign * d[0]));
            col.push((row + 1, sign * d[1]));
            col.push((
                row + 2,
                sign * torque / grains[g].radius.max(f64::MIN_POSITIVE),
            ));
        };
        push(c.i, -1.0);
        if let Body::Grain(j) = c.j {
            push(j, 1.0);
        }
        col
    })
}

/// A pivot vector of the elimination: dense values over rows `lo..lo + vals.len()`.
struct PivotVector {
    pivot: usize,
    lo: usize,
    vals: Vec<f64>,
}

/// Incremental rank of a set of sparse columns by elimination against earlier pivots.
struct Elimination {
    basis: Vec<PivotVector>,
    scratch: Vec<f64>,
}

impl Elimination {
    fn new(rows: usize) -> Elimination {
        Elimination {
            basis: Vec::new(),
            scratch: vec![0.0; rows],
        }
    }

    /// Reduce `col` against the pivots; keep it as a new pivot if it is independent.
    fn push(&mut self, col: &Column) {
        let norm = col.iter().map(|(_, v)| v * v).sum::<f64>().sqrt();
        if col.is_empty() || norm == 0.0 {
            return;
        }
        let v = &mut self.scratch;
        let (mut lo, mut hi) = (usize::MAX, 0);
        for &(r, x) in col {
            v[r] += x;
            lo = lo.min(r);
            hi = hi.max(r);
        }
        for b in &self.basis {
            let x = v[b.pivot];
            if x == 0.0 || b.pivot < lo || b.pivot > hi {
                continue;
            }
            let coef = x / b.vals[b.pivot - b.lo];
            for (k, bv) in b.vals.iter().enumerate() {
                v[b.lo + k] -= coef * bv;
            }
            v[b.pivot] = 0.0;
            lo = lo.min(b.lo);
            hi = hi.max(b.lo + b.vals.len() - 1);
        }
        let (pivot, big) = (lo..=hi)
            .map(|r| (r, v[r].abs()))
            .fold((lo, 0.0), |best, x| if x.1 > best.1 { x } else { best });
        if big > RANK_TOLERANCE * norm {
            let first = (lo..=hi).find(|&r| v[r] != 0.0).unwrap_or(pivot);
            let last = (lo..=hi).rev().find(|&r| v[r] != 0.0).unwrap_or(pivot);
            self.basis.push(PivotVector {
                pivot,
                lo: first,
                vals: v[first..=last].to_vec(),
            });
        }
        v[lo..=hi].iter_mut().for_each(|x| *x = 0.0);
    }
}

/// Rank of the equilibrium matrix of the active contacts, and h, k from it.
pub fn equilibrium_rank(grains: &[Grain], contacts: &[Contact], active: &[bool]) -> Indeterminacy {
    let mut order: Vec<usize> = (0..grains.len()).collect();
    order.sort_by(|&a, &b| grains[a].centre[0].total_cmp(&grains[b].centre[0]));
    let mut slot = vec![0; grains.len()];
    for (s, &g) in order.iter().enumerate() {
        slot[g] = s;
    }
    let mut live: Vec<&Contact> = contacts
        .iter()
        .zip(active)
        .filter(|(_, a)| **a)
        .map(|(c, _)| c)
        .collect();
    let first_slot = |c: &Contact| match c.j {
        Body::Grain(j) => slot[c.i].min(slot[j]),
        Body::Wall(_) => slot[c.i],
    };
    live.sort_by_key(|c| first_slot(c));
    let mut elim = Elimination::new(3 * grains.len());
    for c in &live {
        for col in contact_columns(grains, c, &slot) {
            elim.push(&col);
        }
    }
    let rank = elim.basis.len();
    Indeterminacy {
        rank,
        h: 2 * live.len() as i64 - rank as i64,
        k: 3 * grains.len() as i64 - rank as i64,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    /// The dense equilibrium matrix and its rank by SVD, the reference for the elimination.
    fn svd_rank(grains: &[Grain], contacts: &[Contact]) -> usize {
        let slot: Vec<usize> = (0..grains.len()).collect();
        let mut g = nalgebra::DMatrix::<f64>::zeros(3 * grains.len(), 2 * contacts.len());
        for (k, c) in contacts.iter().enumerate() {
            for (m, col) in contact_columns(grains, c, &slot).iter().enumerate() {
                for &(r, x) in col {
                    g[(r, 2 * k + m)] += x;
                }
            }
        }
        if g.is_empty() {
            return 0;
        }
        g.svd(false, false).rank(1e-9)
    }

    /// Random disks in a unit box; contacts between every pair closer than `reach` plus
    /// wall contacts near the box's edges.
    fn random_network(points: &[(f64, f64, f64)], reach: f64) -> (Vec<Grain>, Vec<Contact>) {
        let grains: Vec<Grain> = points
            .iter()
            .map(|&(x, y, r)| Grain {
                centre: [x, y],
                radius: r,
                theta: 0.0,
            })
            .collect();
        let walls = Walls {
            x_left: 0.0,
            x_right: 1.0,
            y_bottom: 0.0,
            y_top: 1.0,
        };
        let contacts = crate::contacts::detect_contacts(&grains, &walls, reach);
        (grains, contacts)
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(48))]
        #[test]
        fn elimination_rank_equals_dense_svd_rank(
            points in prop::collection::vec((0.0..1.0f64, 0.0..1.0f64, 0.02..0.08f64), 1..40),
            reach in 0.0..0.25f64,
        ) {
            let (grains, contacts) = random_network(&points, reach);
            let ind = equilibrium_rank(&grains, &contacts, &vec![true; contacts.len()]);
            prop_assert_eq!(ind.rank, svd_rank(&grains, &contacts));
            prop_assert_eq!(ind.h, 2 * contacts.len() as i64 - ind.rank as i64);
        }
    }

    #[test]
    fn rank_counts_a_triangle_in_a_box() {
        // one free disk: 3 mechanisms; two disks touching: one contact, rank 2
        let g = vec![
            Grain {
                centre: [0.0, 0.0],
                radius: 1.0,
                theta: 0.0,
            },
            Grain {
                centre: [2.0, 0.0],
                radius: 1.0,
                theta: 0.0,
            },
            Grain {
                centre: [1.0, 3f64.sqrt()],
                radius: 1.0,
                theta: 0.0,
            },
        ];
        let c = vec![
            Contact::between_grains(0, &g[0], 1, &g[1]),
            Contact::between_grains(1, &g[1], 2, &g[2]),
            Contact::between_grains(0, &g[0], 2, &g[2]),
        ];
        // a closed frictional triangle: 6 unknowns, the 9 balance equations of which 3 are
        // global (rigid motions of the triangle) leave rank 6: h = 0, k = 3
        let ind = equilibrium_rank(&g, &c, &[true; 3]);
        assert_eq!(
            ind,
            Indeterminacy {
                rank: 6,
                h: 0,
                k: 3
            }
        );
        let ind = equilibrium_rank(&g, &c, &[true, false, false]);
        assert_eq!(
            ind,
            Indeterminacy {
                rank: 2,
                h: 0,
                k: 7
            }
        );
    }

    fn chain(n: usize) -> (Vec<Grain>, Vec<Contact>) {
        let g: Vec<Grain> = (0..n)
            .map(|k| Grain {
                centre: [2.0 * k as f64, 0.0],
                radius: 1.0,
                theta: 0.0,
            })
            .collect();
        let c = (1..n)
            .map(|k| Contact::between_grains(k - 1, &g[k - 1], k, &g[k]))
            .collect();
        (g, c)
    }

    #[test]
    fn a_free_chain_is_all_rattlers_removed_iteratively() {
        let (g, c) = chain(5);
        let r = rattlers(g.len(), &c, &vec![true; c.len()]);
        assert!(r.iter().all(|x| *x));
    }

    #[test]
    fn a_chain_between_walls_has_no_rattler() {
        let (g, mut c) = chain(3);
        let walls = Walls {
            x_left: -1.0,
            x_right: 5.0,
            y_bottom: -3.0,
            y_top: 3.0,
        };
        c.push(Contact::with_wall(
            0,
            &g[0],
            crate::frame::WallSide::Left,
            &walls,
        ));
        c.push(Contact::with_wall(
            2,
            &g[2],
            crate::frame::WallSide::Right,
            &walls,
        ));
        let s = network_stats(&g, &c, &vec![true; c.len()], &walls);
        assert_eq!(s.rattlers, 0);
        assert_eq!(s.contacts, 4);
        assert!((s.z - 6.0 / 3.0).abs() < 1e-12);
        assert_eq!(s.h_eq3, 8 - 9);
        // an inactive contact turns the chain into rattlers
        let s = network_stats(&g, &c, &[true, false, true, true], &walls);
        assert_eq!(s.rattlers, 3);
    }
}
