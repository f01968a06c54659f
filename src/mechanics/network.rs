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

use crate::frame::{Body, Contact, Grain, Walls};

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

#[cfg(test)]
mod tests {
    use super::*;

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
