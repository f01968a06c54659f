//! The strong and weak force networks (Radjai, Jean, Moreau & Roux 1998, "Bimodal character
//! of stress transmission in granular packings", PRL 80, 61): the contacts carrying more than
//! the mean normal force form the strong network, chains along the major principal direction
//! that carry nearly all the deviatoric stress; the others, the weak network, prop the chains
//! sideways and add almost only to the mean stress, their directions leaning across the major
//! one as the packing is sheared. Beyond the method paper: a lab reads its inferred forces
//! against this picture, and report section 4 measures how well pictures reproduce it.
//!
//! The partial stress of a subnetwork is the Weber sum over its contacts alone,
//! `sigma_s = (1/V) sum_s f (x) l` with l = L n the branch vector. Its mean stress is
//! `sum_s L f_n / 2V`, and its symmetric deviator, as the doubled-angle vector
//! `((s_xx - s_yy) / 2, s_xy)`, is `sum_s L (f_n d + f_t d') / 2V` with `d = (cos 2 theta,
//! sin 2 theta)` and `d' = (-sin 2 theta, cos 2 theta)`. The two networks' partial stresses
//! add up to the whole set's, so each network's share of p is a ratio of sums. Its part of q
//! is the projection of its deviator on the whole set's, and is given, as Radjai et al. plot
//! it, over the whole set's p: the weak network's q / p, about nought, negative where its
//! deviator opposes the whole's, and the strong network has the rest of the set's q / p. (A
//! share of q instead would divide by a deviator that vanishes near isotropy: measured on
//! report section 4's oedometric test, where q / p falls to 0.04, the share's error from
//! pixels reached 0.28.)

use super::fabric::{Harmonic, Oriented, doubled, fabric};
use crate::frame::Vec2;

/// The strong and weak networks of a set of contacts.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ForceNetworks {
    /// The share of the contacts in the strong network (f_n above the set's mean).
    pub strong_contacts: f64,
    /// The share of the mean stress p that the strong network's partial stress carries.
    pub strong_p: f64,
    /// The weak network's q over the set's p, its deviator projected on the set's (signed);
    /// None where the set's deviator is nought (q / p under 1e-12: no direction to project on).
    pub weak_q_over_p: Option<f64>,
    /// a_c of the strong network's contact directions.
    pub strong_fabric: Harmonic,
    /// a_c of the weak network's.
    pub weak_fabric: Harmonic,
}

impl ForceNetworks {
    /// How far `other` is from these networks: the absolute differences of the strong
    /// network's share of the contacts and of p and of the weak network's q / p (None where
    /// either has none), and the distances of the strong and of the weak network's a_c (as
    /// doubled-angle vectors, [`Harmonic::distance`]).
    pub fn differences(&self, other: &ForceNetworks) -> [Option<f64>; 5] {
        let q = self
            .weak_q_over_p
            .zip(other.weak_q_over_p)
            .map(|(a, b)| (a - b).abs());
        [
            Some((self.strong_contacts - other.strong_contacts).abs()),
            Some((self.strong_p - other.strong_p).abs()),
            q,
            Some(self.strong_fabric.distance(other.strong_fabric)),
            Some(self.weak_fabric.distance(other.weak_fabric)),
        ]
    }
}

/// The sums of a partial stress times 2V: `sum L f_n` and the deviator's doubled-angle vector.
#[derive(Debug, Clone, Copy, Default)]
struct Partial {
    pressure: f64,
    deviator: Vec2,
}

impl Partial {
    fn of<'a>(contacts: impl Iterator<Item = &'a Oriented>) -> Partial {
        contacts.fold(Partial::default(), |s, c| {
            let d = doubled(c.normal);
            Partial {
                pressure: s.pressure + c.branch * c.fn_,
                deviator: [
                    s.deviator[0] + c.branch * (c.fn_ * d[0] - c.ft * d[1]),
                    s.deviator[1] + c.branch * (c.fn_ * d[1] + c.ft * d[0]),
                ],
            }
        })
    }
}

/// The strong and weak networks of the given contacts (the caller chooses the set: a
/// method's load-bearing grain-grain contacts, say), split at their mean normal force. None
/// for a set whose normal forces do not sum above zero, or where either network is empty (all
/// forces equal).
pub fn force_networks(contacts: &[Oriented]) -> Option<ForceNetworks> {
    let n = contacts.len();
    let mean = contacts.iter().map(|c| c.fn_).sum::<f64>() / n as f64;
    if n == 0 || mean.is_nan() || mean <= 0.0 {
        return None;
    }
    let (strong, weak): (Vec<Oriented>, Vec<Oriented>) =
        contacts.iter().partition(|c| c.fn_ > mean);
    let (s, w) = (Partial::of(strong.iter()), Partial::of(weak.iter()));
    let whole = [s.deviator[0] + w.deviator[0], s.deviator[1] + w.deviator[1]];
    let pressure = s.pressure + w.pressure;
    let norm = whole[0].hypot(whole[1]);
    // q = 2 |D| / 2V and p = P / 2V
    let weak_q_over_p = (2.0 * norm > 1e-12 * pressure)
        .then(|| 2.0 * (w.deviator[0] * whole[0] + w.deviator[1] * whole[1]) / norm / pressure);
    Some(ForceNetworks {
        strong_contacts: strong.len() as f64 / n as f64,
        strong_p: s.pressure / pressure,
        weak_q_over_p,
        strong_fabric: fabric(&strong)?,
        weak_fabric: fabric(&weak)?,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;
    use std::f64::consts::PI;

    fn at(deg: f64, f_n: f64, f_t: f64, branch: f64) -> Oriented {
        let t = deg.to_radians();
        Oriented {
            normal: [t.cos(), t.sin()],
            fn_: f_n,
            ft: f_t,
            branch,
        }
    }

    /// The naive reference: the partial Weber tensor sum f (x) l over the contacts, summed
    /// component by component.
    fn weber(contacts: &[&Oriented]) -> [[f64; 2]; 2] {
        let mut s = [[0.0; 2]; 2];
        for c in contacts {
            let t = [-c.normal[1], c.normal[0]];
            let f = [
                c.fn_ * c.normal[0] + c.ft * t[0],
                c.fn_ * c.normal[1] + c.ft * t[1],
            ];
            for (row, fa) in s.iter_mut().zip(f) {
                for (x, nb) in row.iter_mut().zip(c.normal) {
                    *x += fa * c.branch * nb;
                }
            }
        }
        s
    }

    /// Trace and symmetric deviator (xx - yy) / 2, (xy + yx) / 2 of a tensor.
    fn split(s: [[f64; 2]; 2]) -> (f64, Vec2) {
        (
            s[0][0] + s[1][1],
            [0.5 * (s[0][0] - s[1][1]), 0.5 * (s[0][1] + s[1][0])],
        )
    }

    proptest! {
        /// The shares against the partial Weber tensors summed naively.
        #[test]
        fn shares_are_those_of_the_partial_weber_stresses(
            contacts in proptest::collection::vec(
                (0.0..PI, 0.01..10.0f64, -3.0..3.0f64, 0.5..2.0f64), 4..60),
        ) {
            let contacts: Vec<Oriented> = contacts
                .iter()
                .map(|&(t, f_n, f_t, l)| at(t.to_degrees(), f_n, f_t, l))
                .collect();
            let mean = contacts.iter().map(|c| c.fn_).sum::<f64>() / contacts.len() as f64;
            let strong: Vec<&Oriented> = contacts.iter().filter(|c| c.fn_ > mean).collect();
            let all: Vec<&Oriented> = contacts.iter().collect();
            let weak: Vec<&Oriented> = contacts.iter().filter(|c| c.fn_ <= mean).collect();
            let Some(net) = force_networks(&contacts) else {
                prop_assert!(strong.is_empty() || weak.is_empty());
                return Ok(());
            };
            let ((p_s, _), (_, d_w), (p, d)) =
                (split(weber(&strong)), split(weber(&weak)), split(weber(&all)));
            prop_assert!((net.strong_p - p_s / p).abs() < 1e-9);
            prop_assert!((net.strong_contacts - strong.len() as f64 / contacts.len() as f64).abs() < 1e-12);
            // q = 2 |deviator|, p = trace / 2
            let naive = 4.0 * (d_w[0] * d[0] + d_w[1] * d[1]) / d[0].hypot(d[1]) / p;
            let q = net.weak_q_over_p.expect("a deviator");
            prop_assert!((q - naive).abs() < 1e-9 * (1.0 + naive.abs()), "{q} {naive}");
        }
    }

    #[test]
    fn vertical_chains_propped_sideways() {
        // strong contacts vertical (f_n 3), weak ones horizontal (f_n 1), equal branches: q / p
        // is (3 - 1) / (3 + 1) times 2, and the weak network's deviator opposes the whole's
        let contacts = [at(90.0, 3.0, 0.0, 1.0), at(0.0, 1.0, 0.0, 1.0)];
        let net = force_networks(&contacts).expect("two networks");
        assert_eq!(net.strong_contacts, 0.5);
        assert!((net.strong_p - 0.75).abs() < 1e-12);
        assert!((net.weak_q_over_p.expect("sheared") + 0.5).abs() < 1e-12);
        assert!((net.strong_fabric.angle_deg() - 90.0).abs() < 1e-9);
        assert!(net.weak_fabric.angle_deg().abs() < 1e-9);
        // longer strong branches carry more of both
        let longer = [at(90.0, 3.0, 0.0, 2.0), at(0.0, 1.0, 0.0, 1.0)];
        let net = force_networks(&longer).expect("two networks");
        assert!((net.strong_p - 6.0 / 7.0).abs() < 1e-12);
        assert!((net.weak_q_over_p.expect("sheared") + 2.0 / 7.0).abs() < 1e-12);
    }

    #[test]
    fn no_weak_q_without_a_deviator_and_none_without_two_networks() {
        // the same forces at 0, 45, 90 and 135 degrees, stronger ones at 0 and 90: isotropic
        let contacts = [
            at(0.0, 2.0, 0.0, 1.0),
            at(45.0, 1.0, 0.0, 1.0),
            at(90.0, 2.0, 0.0, 1.0),
            at(135.0, 1.0, 0.0, 1.0),
        ];
        let net = force_networks(&contacts).expect("two networks");
        assert_eq!(net.weak_q_over_p, None);
        assert!((net.strong_p - 2.0 / 3.0).abs() < 1e-12);
        let sheared = force_networks(&[at(90.0, 3.0, 0.0, 1.0), at(0.0, 1.0, 0.0, 1.0)]).unwrap();
        let d = net.differences(&sheared);
        assert_eq!(d[2], None);
        assert!(
            (d[0].unwrap()).abs() < 1e-12 && (d[1].unwrap() - (0.75 - 2.0 / 3.0)).abs() < 1e-12
        );
        assert_eq!(sheared.differences(&sheared), [Some(0.0); 5]);
        assert_eq!(force_networks(&[at(0.0, 1.0, 0.0, 1.0); 3]), None);
        assert_eq!(force_networks(&[]), None);
        assert_eq!(force_networks(&[at(0.0, 0.0, 0.0, 1.0); 2]), None);
    }
}
