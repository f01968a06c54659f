//! The stress on an axis whose walls CDM holds fixed, from the measured overlaps (beyond the
//! paper), with the error bar the gap noise gives it.
//!
//! With both walls of an axis fixed (an oedometer whose lateral walls carry no sensor), the
//! Weber stress of the CDM forces on that axis is what the start and the solve select among
//! the admissible force sets: on the 1852-grain oedometric pictures it follows the true
//! lateral stress at only 57 % (docs/STAGES.md, Forces). The measured overlaps say more: the
//! Weber stress is the sum of a normal part, sum f_n |l| n_a^2, and a tangential one, and
//! with f_n = k_n x overlap the ratio of the two axes' normal parts needs no k_n at all. So
//! the estimate here is
//!   sigma_a = (c N_a + T_a) / V,  c = F_b / N_b,
//! with N the overlap sums (overlap = max(-gap, 0) over the detected network, walls included),
//! F_b the CDM forces' normal part on the loaded axis b (whose Weber stress equilibrium ties
//! to the machine's), T_a the CDM forces' tangential part on axis a (their Weber sum less
//! their normal part), V the volume. Its standard deviation is
//! the gap error propagated through N_a / N_b (independent gaps, each off by `gap_sigma`):
//!   (sd / c N_a)^2 = sigma^2 (sum a_k^2 / N_a^2 + sum b_k^2 / N_b^2 - 2 sum a_k b_k / N_a N_b),
//! with a_k = |l| n_a^2, b_k = |l| n_b^2. It leaves out what CDM's tangential part misses (the
//! friction mobilised along the loading path) and the gaps' shared bias.

use super::{branch_vector, weber_stress};
use crate::frame::{Contact, ContactForce, Grain, Walls};

/// The axis whose walls are both fixed while the other's are loaded (`measured`, by axis,
/// as [`crate::forces::cdm::measured_axes`] gives it), the one this module estimates; None
/// for any other choice.
pub fn estimated_axis(measured: [bool; 2]) -> Option<usize> {
    match measured {
        [false, true] => Some(0),
        [true, false] => Some(1),
        _ => None,
    }
}

/// The estimate on one axis (Pa).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct OverlapStress {
    pub sigma_pa: f64,
    /// Its standard deviation from the gap noise (None without a gap error).
    pub sd_pa: Option<f64>,
}

/// The stress on `axis` (0 xx, 1 yy) from the measured overlaps of `contacts`, scaled on the
/// other axis by the CDM forces' Weber stress, and its gap-noise error (`gap_sigma_m`); None
/// where no contact overlaps along either axis.
pub fn overlap_stress(
    grains: &[Grain],
    contacts: &[Contact],
    cdm: &[ContactForce],
    walls: &Walls,
    rod_length_m: f64,
    axis: usize,
    gap_sigma_m: Option<f64>,
) -> Option<OverlapStress> {
    let other = 1 - axis;
    let volume = walls.area() * rod_length_m;
    let weber = weber_stress(grains, contacts, cdm, walls, rod_length_m);
    let mut sums = Sums::default();
    for (c, f) in contacts.iter().zip(cdm) {
        let l = branch_vector(grains, c);
        let length = l[0].hypot(l[1]);
        let a = length * c.normal[axis].powi(2);
        let b = length * c.normal[other].powi(2);
        sums.add(a, b, (-c.gap).max(0.0), f.fn_);
    }
    if !(sums.overlap[0] > 0.0 && sums.overlap[1] > 0.0) {
        return None;
    }
    let tangential = weber[axis][axis] * volume - sums.cdm_normal[0];
    let normal = sums.cdm_normal[1] / sums.overlap[1] * sums.overlap[0];
    Some(OverlapStress {
        sigma_pa: (normal + tangential) / volume,
        sd_pa: gap_sigma_m.map(|s| normal * s * sums.relative_sd() / volume),
    })
}

/// Sums over the contacts of a state: the overlaps' and CDM's normal parts on the estimated
/// axis and the other (a, b), and the squares and products of the weights a and b.
#[derive(Debug, Default)]
struct Sums {
    overlap: [f64; 2],
    cdm_normal: [f64; 2],
    squares: [f64; 2],
    product: f64,
}

impl Sums {
    fn add(&mut self, a: f64, b: f64, overlap: f64, fn_: f64) {
        self.overlap[0] += overlap * a;
        self.overlap[1] += overlap * b;
        self.cdm_normal[0] += fn_ * a;
        self.cdm_normal[1] += fn_ * b;
        self.squares[0] += a * a;
        self.squares[1] += b * b;
        self.product += a * b;
    }

    /// The relative standard deviation of `overlap[0] / overlap[1]` per unit gap error.
    fn relative_sd(&self) -> f64 {
        let [na, nb] = self.overlap;
        (self.squares[0] / (na * na) + self.squares[1] / (nb * nb) - 2.0 * self.product / (na * nb))
            .max(0.0)
            .sqrt()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::frame::WallSide;
    use rand::SeedableRng;
    use rand_distr::{Distribution, StandardNormal};
    use rand_pcg::Pcg64;

    fn disk(centre: [f64; 2]) -> Grain {
        Grain {
            centre,
            radius: 0.01,
            theta: 0.0,
        }
    }

    /// A 2 x 2 square of disks in a box, each pressed on its neighbours and the walls by the
    /// overlaps given along x and along y.
    fn scene(overlap_x: f64, overlap_y: f64) -> (Vec<Grain>, Vec<Contact>, Walls) {
        let (dx, dy) = (0.02 - overlap_x, 0.02 - overlap_y);
        let grains = vec![
            disk([0.0, 0.0]),
            disk([dx, 0.0]),
            disk([0.0, dy]),
            disk([dx, dy]),
        ];
        let walls = Walls {
            x_left: -0.01 + overlap_x / 2.0,
            x_right: dx + 0.01 - overlap_x / 2.0,
            y_bottom: -0.01 + overlap_y / 2.0,
            y_top: dy + 0.01 - overlap_y / 2.0,
        };
        let mut contacts = vec![
            Contact::between_grains(0, &grains[0], 1, &grains[1]),
            Contact::between_grains(2, &grains[2], 3, &grains[3]),
            Contact::between_grains(0, &grains[0], 2, &grains[2]),
            Contact::between_grains(1, &grains[1], 3, &grains[3]),
        ];
        for (g, side) in [
            (0, WallSide::Left),
            (2, WallSide::Left),
            (1, WallSide::Right),
            (3, WallSide::Right),
            (0, WallSide::Bottom),
            (1, WallSide::Bottom),
            (2, WallSide::Top),
            (3, WallSide::Top),
        ] {
            contacts.push(Contact::with_wall(g, &grains[g], side, &walls));
        }
        (grains, contacts, walls)
    }

    fn elastic(contacts: &[Contact], k_n: f64) -> Vec<ContactForce> {
        contacts
            .iter()
            .map(|c| ContactForce {
                fn_: k_n * (-c.gap).max(0.0),
                ft: 0.0,
            })
            .collect()
    }

    #[test]
    fn elastic_forces_give_their_own_weber_stress_whatever_the_k_n() {
        let (grains, contacts, walls) = scene(2e-5, 5e-5);
        let truth = elastic(&contacts, 1e7);
        let weber = weber_stress(&grains, &contacts, &truth, &walls, 0.06);
        for axis in [0, 1] {
            let est = overlap_stress(&grains, &contacts, &truth, &walls, 0.06, axis, None);
            let est = est.unwrap();
            assert!(
                (est.sigma_pa / weber[axis][axis] - 1.0).abs() < 1e-12,
                "{est:?}"
            );
            assert_eq!(est.sd_pa, None);
        }
        // forces wrong in their anisotropy (isotropic): the overlaps' ratio still holds
        let flat: Vec<ContactForce> = contacts
            .iter()
            .map(|_| ContactForce {
                fn_: 300.0,
                ft: 0.0,
            })
            .collect();
        let flat_weber = weber_stress(&grains, &contacts, &flat, &walls, 0.06);
        let est = overlap_stress(&grains, &contacts, &flat, &walls, 0.06, 0, None).unwrap();
        let k0 = weber[0][0] / weber[1][1];
        assert!((est.sigma_pa / (k0 * flat_weber[1][1]) - 1.0).abs() < 1e-12);
        assert!((flat_weber[0][0] / flat_weber[1][1] - k0).abs() > 0.1);
    }

    #[test]
    fn a_tangential_part_is_kept_as_cdm_gives_it() {
        let (grains, contacts, walls) = scene(3e-5, 3e-5);
        let mut forces = elastic(&contacts, 1e7);
        forces[2].ft = 40.0;
        forces[3].ft = -40.0;
        let weber = weber_stress(&grains, &contacts, &forces, &walls, 0.06);
        let est = overlap_stress(&grains, &contacts, &forces, &walls, 0.06, 0, None).unwrap();
        assert!(
            (est.sigma_pa / weber[0][0] - 1.0).abs() < 1e-12,
            "{est:?} {weber:?}"
        );
    }

    #[test]
    fn nothing_without_overlaps_on_both_axes() {
        // the rows 10 um apart, every vertical contact open
        let (grains, contacts, walls) = scene(2e-5, -1e-5);
        let f = elastic(&contacts, 1e7);
        assert_eq!(
            overlap_stress(&grains, &contacts, &f, &walls, 0.06, 0, Some(1e-6)),
            None
        );
    }

    #[test]
    fn the_error_bar_is_the_scatter_of_redrawn_gaps() {
        // 40 neighbours of grain 0 in all directions, overlaps 0.5-0.8e-4 m, their gaps
        // re-drawn by N(0, s): the estimate's scatter against its sd
        let mut grains = vec![disk([0.0, 0.0])];
        for k in 0..40 {
            let (a, d) = (k as f64 * 0.77, 0.02 - 5e-5 - 3e-5 * (k % 5) as f64 / 4.0);
            grains.push(disk([d * a.cos(), d * a.sin()]));
        }
        let base: Vec<Contact> = (1..41)
            .map(|k| Contact::between_grains(0, &grains[0], k, &grains[k]))
            .collect();
        let walls = Walls {
            x_left: -0.05,
            x_right: 0.05,
            y_bottom: -0.05,
            y_top: 0.05,
        };
        let truth = elastic(&base, 1e7);
        let s = 5e-6;
        let mut rng = Pcg64::seed_from_u64(7);
        let mut values = Vec::new();
        let mut sd = 0.0;
        for _ in 0..4000 {
            let drawn: Vec<Contact> = base
                .iter()
                .map(|c| Contact {
                    gap: c.gap + s * Distribution::<f64>::sample(&StandardNormal, &mut rng),
                    ..*c
                })
                .collect();
            let est = overlap_stress(&grains, &drawn, &truth, &walls, 0.06, 0, Some(s));
            let est = est.unwrap();
            values.push(est.sigma_pa);
            sd = est.sd_pa.unwrap();
        }
        let n = values.len() as f64;
        let mean = values.iter().sum::<f64>() / n;
        let scatter = (values.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / n).sqrt();
        assert!(
            (scatter / sd - 1.0).abs() < 0.1,
            "scatter {scatter}, sd {sd}"
        );
    }
}
