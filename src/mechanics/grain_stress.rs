//! Per-grain stress (Love 1927, Weber 1966; beyond the method paper): the average stress
//! inside each grain, `sigma_i = (1 / V_i) sum_c f_c (x) r_c` over the grain's contacts, with
//! f_c the force the grain exerts at contact c (compression positive, as the box's Weber
//! stress), r_c the vector from its centre to the contact point and `V_i = pi R_i^2` times the
//! rod length.
//!
//! Why: a force-chain map colours branches, but what a photoelastic experiment pictures, and
//! what a lab compares its maps with, is a stress per grain. The grains' stresses also add up
//! to the box's Weber stress exactly: a grain-grain contact gives `f (x) (c - x_i)` to i and
//! `-f (x) (c - x_j)` to j, together `f (x) l`, and a wall contact gives its grain the Weber
//! sum's own term, so `sum_i V_i sigma_i = V sigma`. A stress map shows where the machine's
//! stress goes.
//!
//! The tensor is symmetric only for a grain in torque balance; its skew part is the torque
//! residual, which the distance from equilibrium reports, so the symmetric part is kept. Its
//! mean stress is `p = (s_xx + s_yy) / 2` and its deviator `q = s_1 - s_2`, as `states.csv`
//! gives them for the box.

use crate::frame::{Body, Contact, ContactForce, Grain, Vec2};

/// The symmetric part of a grain's stress (Pa, compression positive).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct GrainStress {
    pub sxx: f64,
    pub syy: f64,
    pub sxy: f64,
}

impl GrainStress {
    /// Mean stress (s_1 + s_2) / 2.
    pub fn p(&self) -> f64 {
        0.5 * (self.sxx + self.syy)
    }

    /// Deviator s_1 - s_2 (>= 0).
    pub fn q(&self) -> f64 {
        2.0 * (0.5 * (self.sxx - self.syy)).hypot(self.sxy)
    }
}

/// A grain's sum `sum_c f_c (x) r_c` (N m), [xx, xy, yx, yy] with f_c the force the grain
/// exerts and r_c its centre to the contact point.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct LoveSum(pub [f64; 4]);

impl LoveSum {
    /// Add one contact: `exerted` is the force the grain exerts on the other body (minus the
    /// force it takes), `arm` its centre to the contact point.
    pub fn add(&mut self, exerted: Vec2, arm: Vec2) {
        self.0[0] += exerted[0] * arm[0];
        self.0[1] += exerted[0] * arm[1];
        self.0[2] += exerted[1] * arm[0];
        self.0[3] += exerted[1] * arm[1];
    }

    /// The symmetric part of the sum over the grain's volume (m^3).
    pub fn stress(&self, volume: f64) -> GrainStress {
        let [xx, xy, yx, yy] = self.0;
        GrainStress {
            sxx: xx / volume,
            syy: yy / volume,
            sxy: 0.5 * (xy + yx) / volume,
        }
    }
}

/// The Love sums of every grain of a state (zero for a grain no contact touches).
pub fn love_sums(grains: &[Grain], contacts: &[Contact], forces: &[ContactForce]) -> Vec<LoveSum> {
    let mut sums = vec![LoveSum::default(); grains.len()];
    for (c, f) in contacts.iter().zip(forces) {
        let fv = f.vector(c);
        let arm = |g: usize| {
            [
                c.point[0] - grains[g].centre[0],
                c.point[1] - grains[g].centre[1],
            ]
        };
        sums[c.i].add(fv, arm(c.i));
        if let Body::Grain(j) = c.j {
            sums[j].add([-fv[0], -fv[1]], arm(j));
        }
    }
    sums
}

/// Each grain's stress (Pa), with `V_i = pi R_i^2 x rod_length_m`.
pub fn grain_stresses(
    grains: &[Grain],
    contacts: &[Contact],
    forces: &[ContactForce],
    rod_length_m: f64,
) -> Vec<GrainStress> {
    love_sums(grains, contacts, forces)
        .iter()
        .zip(grains)
        .map(|(s, g)| s.stress(std::f64::consts::PI * g.radius * g.radius * rod_length_m))
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::frame::{WallSide, Walls};
    use crate::mechanics::weber_stress;
    use proptest::prelude::*;

    fn disk(x: f64, y: f64, r: f64) -> Grain {
        Grain {
            centre: [x, y],
            radius: r,
            theta: 0.0,
        }
    }

    /// A disk squeezed between two walls by F: sigma_yy = F 2R / (pi R^2 L), sigma_xx = 0.
    #[test]
    fn a_disk_squeezed_top_and_bottom_carries_a_uniaxial_stress() {
        let (r, f, l) = (0.01, 30.0, 0.06);
        let grains = [disk(0.0, 0.0, r)];
        let up = Contact {
            i: 0,
            j: Body::Wall(WallSide::Top),
            point: [0.0, r],
            normal: [0.0, 1.0],
            gap: 0.0,
        };
        let down = Contact {
            point: [0.0, -r],
            normal: [0.0, -1.0],
            j: Body::Wall(WallSide::Bottom),
            ..up
        };
        let forces = [ContactForce { fn_: f, ft: 0.0 }; 2];
        let s = grain_stresses(&grains, &[up, down], &forces, l)[0];
        let expected = f * 2.0 * r / (std::f64::consts::PI * r * r * l);
        assert!((s.syy - expected).abs() < 1e-9 * expected, "{s:?}");
        assert!(s.sxx.abs() < 1e-12 && s.sxy.abs() < 1e-12);
        assert!((s.p() - expected / 2.0).abs() < 1e-9 * expected);
        assert!((s.q() - expected).abs() < 1e-9 * expected);
    }

    /// Two disks pressed together along x by a normal and a tangential force: each carries
    /// the same compression along the branch, and the tangential force only shears.
    #[test]
    fn both_grains_of_a_contact_take_compression_along_its_normal() {
        let grains = [disk(0.0, 0.0, 1.0), disk(3.0, 0.0, 2.0)];
        let c = Contact {
            i: 0,
            j: Body::Grain(1),
            point: [1.0, 0.0],
            normal: [1.0, 0.0],
            gap: 0.0,
        };
        let sums = love_sums(&grains, &[c], &[ContactForce { fn_: 2.0, ft: 0.5 }]);
        // grain 0: f (x) (1, 0) with f = (2, 0.5); grain 1: -f (x) (-2, 0)
        assert_eq!(sums[0].0, [2.0, 0.0, 0.5, 0.0]);
        assert_eq!(sums[1].0, [4.0, 0.0, 1.0, 0.0]);
        assert!(sums.iter().all(|s| s.stress(1.0).p() > 0.0));
    }

    fn scene() -> impl Strategy<Value = (Vec<Grain>, Vec<Contact>, Vec<ContactForce>)> {
        let grain = (0.1..0.9f64, 0.1..0.9f64, 0.01..0.05f64).prop_map(|(x, y, r)| disk(x, y, r));
        prop::collection::vec(grain, 2..12).prop_flat_map(|grains| {
            let n = grains.len();
            let contact = (0..n, 0..n + 4, 0.0..10.0f64, -3.0..3.0f64);
            (Just(grains), prop::collection::vec(contact, 1..30)).prop_map(|(grains, raw)| {
                let sides = [
                    WallSide::Left,
                    WallSide::Right,
                    WallSide::Bottom,
                    WallSide::Top,
                ];
                let mut contacts = Vec::new();
                let mut forces = Vec::new();
                for (i, j, fn_, ft) in raw {
                    let c = if j >= grains.len() {
                        let (point, normal) = wall_point(&grains[i], sides[j - grains.len()]);
                        Contact {
                            i,
                            j: Body::Wall(sides[j - grains.len()]),
                            point,
                            normal,
                            gap: 0.0,
                        }
                    } else if j != i {
                        Contact::between_grains(i, &grains[i], j, &grains[j])
                    } else {
                        continue;
                    };
                    contacts.push(c);
                    forces.push(ContactForce { fn_, ft });
                }
                (grains, contacts, forces)
            })
        })
    }

    fn wall_point(g: &Grain, side: WallSide) -> (Vec2, Vec2) {
        let n = match side {
            WallSide::Left => [-1.0, 0.0],
            WallSide::Right => [1.0, 0.0],
            WallSide::Bottom => [0.0, -1.0],
            WallSide::Top => [0.0, 1.0],
        };
        (
            [g.centre[0] + g.radius * n[0], g.centre[1] + g.radius * n[1]],
            n,
        )
    }

    proptest! {
        /// sum_i V_i sigma_i is the box's Weber sum V sigma (symmetric parts), whatever the
        /// forces, balanced or not.
        #[test]
        fn the_grains_stresses_add_up_to_the_weber_stress((grains, contacts, forces) in scene()) {
            let walls = Walls { x_left: 0.0, x_right: 1.0, y_bottom: 0.0, y_top: 1.0 };
            let l = 0.06;
            let w = weber_stress(&grains, &contacts, &forces, &walls, l);
            let v = walls.area() * l;
            let mut sum = [0.0; 3];
            for (s, g) in grain_stresses(&grains, &contacts, &forces, l).iter().zip(&grains) {
                let vi = std::f64::consts::PI * g.radius * g.radius * l;
                sum[0] += vi * s.sxx;
                sum[1] += vi * s.syy;
                sum[2] += vi * s.sxy;
            }
            let expected = [v * w[0][0], v * w[1][1], 0.5 * v * (w[0][1] + w[1][0])];
            let scale = forces.iter().map(|f| f.fn_.abs() + f.ft.abs()).sum::<f64>().max(1.0);
            for (a, b) in sum.iter().zip(expected) {
                prop_assert!((a - b).abs() <= 1e-12 * scale, "{sum:?} against {expected:?}");
            }
        }
    }
}
