//! The mechanics that judge a set of contact forces: Weber stress, per-grain distance from
//! equilibrium, the distribution of the normalised normal forces, the network statistics of
//! the paper's Table 1 (z, rattlers, h), the fabric and force anisotropies, the strong and
//! weak force networks, the per-grain stress and the stress on fixed walls from the measured
//! overlaps (beyond the paper).
//!
//! These functions take plain geometry and forces, so the same code scores the MD ground
//! truth, CEM and CDM alike.

pub mod fabric;
pub mod force_networks;
pub mod grain_stress;
pub mod network;
pub mod overlap_stress;

use crate::frame::{Body, Contact, ContactForce, Grain, Vec2, Walls};

/// Weber (1966) stress sigma_ab = (1/V) sum_c f_a l_b, compression positive, with V the area
/// inside the walls times the rod length (DESIGN.md section 3). l is the branch vector from
/// the centre of i to the centre of j, or to the contact point for a wall. Returns
/// [[sxx, sxy], [syx, syy]] in Pa.
pub fn weber_stress(
    grains: &[Grain],
    contacts: &[Contact],
    forces: &[ContactForce],
    walls: &Walls,
    rod_length_m: f64,
) -> [[f64; 2]; 2] {
    let mut s = [[0.0; 2]; 2];
    for (c, f) in contacts.iter().zip(forces) {
        let f = f.vector(c);
        let l = branch_vector(grains, c);
        for a in 0..2 {
            for b in 0..2 {
                s[a][b] += f[a] * l[b];
            }
        }
    }
    let v = walls.area() * rod_length_m;
    s.map(|row| row.map(|x| x / v))
}

/// Branch vector of a contact: centre of i to centre of j, or to the contact point for a wall.
pub fn branch_vector(grains: &[Grain], c: &Contact) -> Vec2 {
    let xi = grains[c.i].centre;
    let xj = match c.j {
        Body::Grain(j) => grains[j].centre,
        Body::Wall(_) => c.point,
    };
    [xj[0] - xi[0], xj[1] - xi[1]]
}

/// Net force (N) and torque (N m) that the contacts exert on each grain.
pub fn grain_resultants(
    grains: &[Grain],
    contacts: &[Contact],
    forces: &[ContactForce],
) -> Vec<(Vec2, f64)> {
    let mut out = vec![([0.0, 0.0], 0.0); grains.len()];
    for (c, f) in contacts.iter().zip(forces) {
        let fv = f.vector(c);
        let mut push = |g: usize, sign: f64| {
            let r = [
                c.point[0] - grains[g].centre[0],
                c.point[1] - grains[g].centre[1],
            ];
            let (force, torque) = &mut out[g];
            force[0] += sign * fv[0];
            force[1] += sign * fv[1];
            *torque += sign * (r[0] * fv[1] - r[1] * fv[0]);
        };
        push(c.i, -1.0);
        if let Body::Grain(j) = c.j {
            push(j, 1.0);
        }
    }
    out
}

/// Mean normal force over the contacts that carry load (fn > 0); 0 when none does.
pub fn mean_normal_force(forces: &[ContactForce]) -> f64 {
    let (sum, n) = forces
        .iter()
        .filter(|f| f.fn_ > 0.0)
        .fold((0.0, 0usize), |(s, n), f| (s + f.fn_, n + 1));
    if n == 0 { 0.0 } else { sum / n as f64 }
}

/// f_n / <f_n> of each load-bearing contact (f_n above [`fabric::LOAD_BEARING_SHARE`] of the
/// loaded contacts' mean), <f_n> over those: the normalised forces whose distribution is the
/// classic picture of force chains. The cut keeps the near pairs an inferred network loads
/// weakly from lowering <f_n>: on the 1852-grain biaxial pictures, CDM's share above 3 <f_n>
/// is 2.45 % over every loaded contact and 1.19 % over the load-bearing ones, against the
/// truth's 1.28 % (docs/STAGES.md).
pub fn normalised_normal_forces(forces: &[ContactForce]) -> Vec<f64> {
    let floor = fabric::LOAD_BEARING_SHARE * mean_normal_force(forces);
    let kept: Vec<f64> = forces
        .iter()
        .map(|f| f.fn_)
        .filter(|&f| f > 0.0 && f > floor)
        .collect();
    let mean = kept.iter().sum::<f64>() / kept.len().max(1) as f64;
    kept.iter().map(|f| f / mean).collect()
}

/// The probability density of the values over `bins` equal bins of [0, max): (bin centre,
/// density), the density integrating over the bins to the share of values below `max`.
pub fn histogram_density(values: &[f64], bins: usize, max: f64) -> Vec<(f64, f64)> {
    let width = max / bins.max(1) as f64;
    let mut count = vec![0usize; bins];
    for &v in values {
        let b = (v / width).floor();
        if v >= 0.0 && b < bins as f64 {
            count[b as usize] += 1;
        }
    }
    let n = values.len().max(1) as f64;
    count
        .iter()
        .enumerate()
        .map(|(b, &c)| ((b as f64 + 0.5) * width, c as f64 / (n * width)))
        .collect()
}

/// The paper's distance from equilibrium per grain: |F_i| / <f_n>, with F_i the unbalanced
/// force on grain i and <f_n> the mean normal force over the network.
pub fn distance_from_equilibrium(
    grains: &[Grain],
    contacts: &[Contact],
    forces: &[ContactForce],
) -> Vec<f64> {
    let mean = mean_normal_force(forces);
    grain_resultants(grains, contacts, forces)
        .into_iter()
        .map(|(f, _)| {
            if mean > 0.0 {
                f[0].hypot(f[1]) / mean
            } else {
                0.0
            }
        })
        .collect()
}

/// Per contact, the larger distance from equilibrium of its grains under these forces (a wall
/// side counts 0): a contact touching a grain the forces leave out of balance (a missed
/// contact, a solve that did not converge, noisy CEM increments) shows it.
pub fn contact_distance_from_equilibrium(
    grains: &[Grain],
    contacts: &[Contact],
    forces: &[ContactForce],
) -> Vec<f64> {
    let eq = distance_from_equilibrium(grains, contacts, forces);
    contacts
        .iter()
        .map(|c| match c.j {
            Body::Grain(j) => eq[c.i].max(eq[j]),
            Body::Wall(_) => eq[c.i],
        })
        .collect()
}

/// A contact whose grains are further than this from equilibrium (|F_i| / <f_n>) is marked as
/// not part of a static solution (the CDM force-chain maps draw it grey): 100x CDM's stop
/// tolerance on the mean, 7x the largest a converged state of the shipped sample leaves
/// (1.4e-4).
pub const UNBALANCED_MARK: f64 = 1e-3;

#[cfg(test)]
mod tests {
    use super::*;
    use crate::frame::WallSide;

    #[test]
    fn force_density_integrates_to_the_share_below_its_range() {
        let f = |x: f64| ContactForce { fn_: x, ft: 0.0 };
        // mean of the load-bearing 2.0: ratios 0.25, 0.75, 1, 2 (the unloaded one and the one
        // under 5 % of the loaded mean, 0.05 < 0.1, left out)
        let r = normalised_normal_forces(&[f(0.5), f(1.5), f(2.0), f(4.0), f(0.0), f(0.05)]);
        assert_eq!(r, vec![0.25, 0.75, 1.0, 2.0]);
        let d = histogram_density(&r, 4, 2.0);
        assert_eq!(d.len(), 4);
        // bins of 0.5: 0.25 and 0.75 in the first two, 1.0 in the third, 2.0 beyond the range
        assert_eq!(d[0], (0.25, 0.5));
        assert_eq!(d[2], (1.25, 0.5));
        let integral: f64 = d.iter().map(|(_, p)| p * 0.5).sum();
        assert!((integral - 0.75).abs() < 1e-12);
        assert!(normalised_normal_forces(&[f(0.0)]).is_empty());
    }

    /// One disk squeezed between the left and right walls by force P.
    fn squeezed_disk(p: f64) -> (Vec<Grain>, Vec<Contact>, Vec<ContactForce>, Walls) {
        let walls = Walls {
            x_left: 0.0,
            x_right: 2.0,
            y_bottom: 0.0,
            y_top: 4.0,
        };
        let g = vec![Grain {
            centre: [1.0, 2.0],
            radius: 1.0,
            theta: 0.0,
        }];
        let c: Vec<Contact> = [WallSide::Left, WallSide::Right]
            .into_iter()
            .map(|w| Contact::with_wall(0, &g[0], w, &walls))
            .collect();
        let f = vec![ContactForce { fn_: p, ft: 0.0 }; 2];
        (g, c, f, walls)
    }

    #[test]
    fn weber_stress_of_a_squeezed_disk_is_force_over_wall_area() {
        let (g, c, f, walls) = squeezed_disk(10.0);
        let s = weber_stress(&g, &c, &f, &walls, 0.5);
        // sigma_xx = 2 * P * R / (A * L) = 2*10*1/(8*0.5) = 5 = P / (wall length * L)
        assert!((s[0][0] - 5.0).abs() < 1e-12);
        assert!(s[1][1].abs() < 1e-12 && s[0][1].abs() < 1e-12);
    }

    #[test]
    fn balanced_disk_has_zero_distance_from_equilibrium() {
        let (g, c, mut f, _) = squeezed_disk(10.0);
        assert!(distance_from_equilibrium(&g, &c, &f)[0] < 1e-12);
        f[1].fn_ = 5.0;
        let d = distance_from_equilibrium(&g, &c, &f)[0];
        assert!((d - 5.0 / 7.5).abs() < 1e-12);
    }

    #[test]
    fn tangential_force_makes_torque_with_the_right_sign() {
        let a = Grain {
            centre: [0.0, 0.0],
            radius: 1.0,
            theta: 0.0,
        };
        let b = Grain {
            centre: [2.0, 0.0],
            radius: 1.0,
            theta: 0.0,
        };
        let c = Contact::between_grains(0, &a, 1, &b);
        // ft > 0 pushes j along +y at its left side: counter-clockwise? r_j = (-1, 0), f = (0, ft)
        // torque_j = rx fy - ry fx = -ft (clockwise); i gets -f at r_i = (1, 0): also -ft.
        let r = grain_resultants(&[a, b], &[c], &[ContactForce { fn_: 0.0, ft: 2.0 }]);
        assert!((r[0].1 + 2.0).abs() < 1e-12 && (r[1].1 + 2.0).abs() < 1e-12);
        assert_eq!(r[0].0, [0.0, -2.0]);
        assert_eq!(r[1].0, [0.0, 2.0]);
    }
}
