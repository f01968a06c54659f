//! Fabric and force anisotropies of a contact network (Rothenburg & Bathurst 1989): the
//! second-harmonic description of how contacts and forces are spread over directions, which
//! granular-mechanics labs read beside the stresses (beyond the method paper).
//!
//! With theta a contact normal's direction (mod pi), the model is
//! - contacts per direction `E(theta) = (1 + a_c cos 2(theta - theta_c)) / pi`,
//! - mean normal force `f_n(theta) = <f> (1 + a_n cos 2(theta - theta_n))`,
//! - mean tangential force `f_t(theta) = -<f> a_t sin 2(theta - theta_t)`,
//!
//! with t the normal turned by +90 degrees (the data contract's). Each harmonic is kept as its
//! vector in the doubled angle, A = a (cos 2 theta_0, sin 2 theta_0), so that the
//! stress-force-fabric relation is a sum of vectors: for equal branch lengths the deviator of
//! the Weber stress over the mean stress is exactly (A_c + A_n + A_t) / (2 (1 + A_c . A_n / 2)),
//! so q / p = 2 (s_1 - s_2) / (s_1 + s_2) is a_c + a_n + a_t to first order where they are
//! coaxial. The coefficients are solved exactly within the model from the contacts' averages
//! (the product of E and f_n puts A_c . A_n / 2 into the mean force), not by the first-order
//! shortcut a_n = a_(c+n) - a_c.

use super::branch_vector;
use crate::frame::{Body, Contact, ContactForce, Grain, Vec2};

/// The share of the mean normal force below which an inferred contact is not counted in the
/// anisotropies of a method's forces ([`load_bearing`]). A detected network holds near pairs
/// that are not contacts; CDM leaves most of them unloaded or loads them weakly, but each would
/// count fully in a_c and pull it toward isotropy. Measured on the 1852-grain biaxial pictures
/// (report section 4; 18 % spurious contacts): a_c over every loaded contact 0.029-0.096
/// against the truth's 0.035-0.119, the largest error 0.054; over those above 5 % of <f_n>
/// within 0.020 of it (median state 0.008), while the truth's own a_c moves by at most 0.014
/// (median 0.008) when its contacts under 5 % are left out. 2 % and 10 % give 0.025 (docs/STAGES.md).
pub const LOAD_BEARING_SHARE: f64 = 0.05;

/// One harmonic: its amplitude and its major direction.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Harmonic {
    /// a (dimensionless, >= 0).
    pub amplitude: f64,
    /// theta_0 (rad), counter-clockwise from x, in [0, pi) (vertical is pi/2, so a vertical
    /// major direction does not flip between the ends of the range).
    pub angle: f64,
}

impl Harmonic {
    /// From its doubled-angle vector a (cos 2 theta_0, sin 2 theta_0).
    fn from_vector(v: Vec2) -> Harmonic {
        let amplitude = v[0].hypot(v[1]);
        let angle = (0.5 * v[1].atan2(v[0])).rem_euclid(std::f64::consts::PI);
        Harmonic { amplitude, angle }
    }

    /// Its doubled-angle vector.
    pub fn vector(&self) -> Vec2 {
        let (s, c) = (2.0 * self.angle).sin_cos();
        [self.amplitude * c, self.amplitude * s]
    }

    /// The distance to another harmonic as doubled-angle vectors: the amplitudes' difference
    /// where the directions agree, more where they do not (a direction counts modulo pi, and
    /// not at all where the amplitude is nought).
    pub fn distance(&self, other: Harmonic) -> f64 {
        let (u, v) = (self.vector(), other.vector());
        (u[0] - v[0]).hypot(u[1] - v[1])
    }

    /// The major direction in degrees, in [0, 180).
    pub fn angle_deg(&self) -> f64 {
        self.angle.to_degrees()
    }
}

/// A contact as the anisotropies see it: its unit normal, force components (N) and branch
/// length (m, centre to centre; the partial stresses of [`super::force_networks`] weigh by it).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Oriented {
    pub normal: Vec2,
    pub fn_: f64,
    pub ft: f64,
    pub branch: f64,
}

/// The three anisotropies of a set of contacts.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Anisotropies {
    /// How many contacts they are measured over.
    pub contacts: usize,
    /// a_c: contact orientations (fabric).
    pub fabric: Harmonic,
    /// a_n: mean normal force per direction.
    pub normal: Harmonic,
    /// a_t: mean tangential force per direction.
    pub tangential: Harmonic,
}

impl Anisotropies {
    /// The stress-force-fabric estimate of q / p (paper's q = s_1 - s_2, p = (s_1 + s_2) / 2)
    /// for equal branch lengths: |A_c + A_n + A_t| / (1 + A_c . A_n / 2).
    pub fn q_over_p(&self) -> f64 {
        let (c, n, t) = (
            self.fabric.vector(),
            self.normal.vector(),
            self.tangential.vector(),
        );
        let sum = [c[0] + n[0] + t[0], c[1] + n[1] + t[1]];
        sum[0].hypot(sum[1]) / (1.0 + 0.5 * dot(c, n))
    }
}

fn dot(a: Vec2, b: Vec2) -> f64 {
    a[0] * b[0] + a[1] * b[1]
}

/// cos 2 theta and sin 2 theta of a unit normal.
pub(super) fn doubled(n: Vec2) -> Vec2 {
    [n[0] * n[0] - n[1] * n[1], 2.0 * n[0] * n[1]]
}

/// The grain-grain contacts of a network with their forces, as the anisotropies see them
/// (wall contacts left out).
pub fn grain_grain(
    grains: &[Grain],
    contacts: &[Contact],
    forces: &[ContactForce],
) -> Vec<Oriented> {
    contacts
        .iter()
        .zip(forces)
        .filter(|(c, _)| matches!(c.j, Body::Grain(_)))
        .map(|(c, f)| {
            let l = branch_vector(grains, c);
            Oriented {
                normal: c.normal,
                fn_: f.fn_,
                ft: f.ft,
                branch: l[0].hypot(l[1]),
            }
        })
        .collect()
}

/// The contacts carrying more than [`LOAD_BEARING_SHARE`] of the mean normal force of those
/// carrying any.
pub fn load_bearing(contacts: &[Oriented]) -> Vec<Oriented> {
    let loaded = contacts.iter().filter(|c| c.fn_ > 0.0);
    let (sum, n) = loaded
        .clone()
        .fold((0.0, 0usize), |(s, n), c| (s + c.fn_, n + 1));
    let floor = LOAD_BEARING_SHARE * sum / n.max(1) as f64;
    loaded.filter(|c| c.fn_ > floor).copied().collect()
}

/// The anisotropies of the given contacts, each counted once (the caller chooses the set: the
/// grain-grain contacts a method loads, say). None for an empty set or one whose normal forces
/// sum to zero or less, or where the model cannot hold the data (a few contacts whose spread
/// puts the model's directional mean force `<f>` at zero or below).
pub fn anisotropies(contacts: &[Oriented]) -> Option<Anisotropies> {
    let n = contacts.len() as f64;
    let (mut e, mut wn, mut wt, mut fn_sum) = ([0.0; 2], [0.0; 2], [0.0; 2], 0.0);
    for c in contacts {
        let d = doubled(c.normal);
        for k in 0..2 {
            e[k] += d[k];
            wn[k] += c.fn_ * d[k];
        }
        wt[0] -= c.ft * d[1];
        wt[1] += c.ft * d[0];
        fn_sum += c.fn_;
    }
    if contacts.is_empty() || fn_sum.is_nan() || fn_sum <= 0.0 {
        return None;
    }
    let a_c = fabric_vector(e, n);
    // sum f_n (cos, sin) 2 theta / sum f_n = (A_c + A_n) / (2 (1 + A_c . A_n / 2)), solved for
    // A_n by Sherman-Morrison: (I - R_n A_c^T) A_n = 2 R_n - A_c
    let r_n = [wn[0] / fn_sum, wn[1] / fn_sum];
    let det = 1.0 - dot(a_c, r_n);
    if det.abs() < 1e-9 {
        return None;
    }
    let b = [2.0 * r_n[0] - a_c[0], 2.0 * r_n[1] - a_c[1]];
    let s = dot(a_c, b) / det;
    let a_n = [b[0] + r_n[0] * s, b[1] + r_n[1] * s];
    // the directional mean <f> = <f_n> / (1 + A_c . A_n / 2); <f_t (-sin, cos) 2 theta> = <f> A_t / 2
    let scale = 1.0 + 0.5 * dot(a_c, a_n);
    if scale < 1e-9 {
        return None;
    }
    let mean_f = fn_sum / n / scale;
    let a_t = [2.0 * wt[0] / n / mean_f, 2.0 * wt[1] / n / mean_f];
    Some(Anisotropies {
        contacts: contacts.len(),
        fabric: Harmonic::from_vector(a_c),
        normal: Harmonic::from_vector(a_n),
        tangential: Harmonic::from_vector(a_t),
    })
}

/// a_c of the given contacts' directions alone (whatever their forces); None for an empty set.
pub fn fabric(contacts: &[Oriented]) -> Option<Harmonic> {
    let e = contacts.iter().fold([0.0; 2], |e, c| {
        let d = doubled(c.normal);
        [e[0] + d[0], e[1] + d[1]]
    });
    (!contacts.is_empty()).then(|| Harmonic::from_vector(fabric_vector(e, contacts.len() as f64)))
}

/// A_c from the sum `e` of the doubled-angle normals of `n` contacts: `<cos 2 theta>` is
/// `a_c cos 2 theta_c / 2` over E(theta).
fn fabric_vector(e: Vec2, n: f64) -> Vec2 {
    [2.0 * e[0] / n, 2.0 * e[1] / n]
}

/// Contacts and their normal force in one direction bin of [`direction_bins`].
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct DirectionBin {
    pub contacts: usize,
    pub fn_sum: f64,
}

/// The contacts binned by direction over [0, pi) in `bins` equal bins (a normal and its
/// opposite are the same direction), with the sum of their normal forces: the rose diagram's
/// data.
pub fn direction_bins(contacts: &[Oriented], bins: usize) -> Vec<DirectionBin> {
    let mut out = vec![DirectionBin::default(); bins];
    if bins == 0 {
        return out;
    }
    let width = std::f64::consts::PI / bins as f64;
    for c in contacts {
        let theta = c.normal[1]
            .atan2(c.normal[0])
            .rem_euclid(std::f64::consts::PI);
        let b = ((theta / width) as usize).min(bins - 1);
        out[b].contacts += 1;
        out[b].fn_sum += c.fn_;
    }
    out
}

/// q / p of a stress tensor (paper's q = s_1 - s_2, p = (s_1 + s_2) / 2); None where p <= 0.
pub fn stress_q_over_p(s: [[f64; 2]; 2]) -> Option<f64> {
    let p = 0.5 * (s[0][0] + s[1][1]);
    let sxy = 0.5 * (s[0][1] + s[1][0]);
    let half_q = (0.5 * (s[0][0] - s[1][1])).hypot(sxy);
    (p > 0.0).then(|| 2.0 * half_q / p)
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;
    use std::f64::consts::PI;

    /// Model parameters: (a, theta_0) of fabric, normal and tangential harmonics.
    type Model = [(f64, f64); 3];

    /// `m` contacts drawn exactly from the model: normals at the quantiles (k + 1/2) / m of
    /// E(theta) on [0, pi), each carrying the model's mean forces at its direction. Averages over
    /// them are the midpoint rule of smooth periodic integrands in the quantile, accurate far
    /// beyond what the tests ask.
    fn model_contacts(model: Model, m: usize, mean_f: f64) -> Vec<Oriented> {
        let [(ac, tc), (an, tn), (at, tt)] = model;
        let cdf = |t: f64| (t + 0.5 * ac * ((2.0 * (t - tc)).sin() + (2.0 * tc).sin())) / PI;
        (0..m)
            .map(|k| {
                let u = (k as f64 + 0.5) / m as f64;
                let (mut lo, mut hi) = (0.0, PI);
                for _ in 0..60 {
                    let mid = 0.5 * (lo + hi);
                    if cdf(mid) < u {
                        lo = mid;
                    } else {
                        hi = mid;
                    }
                }
                let t = 0.5 * (lo + hi);
                Oriented {
                    normal: [t.cos(), t.sin()],
                    fn_: mean_f * (1.0 + an * (2.0 * (t - tn)).cos()),
                    ft: -mean_f * at * (2.0 * (t - tt)).sin(),
                    branch: 1.0,
                }
            })
            .collect()
    }

    /// The distance of a harmonic from the one of amplitude `a` at `angle`.
    fn gap(h: Harmonic, a: f64, angle: f64) -> f64 {
        h.distance(Harmonic {
            amplitude: a,
            angle,
        })
    }

    proptest! {
        #[test]
        fn recovers_the_model_it_was_drawn_from(
            ac in 0.0..0.8f64, tc in -1.5..1.5f64,
            an in 0.0..0.8f64, tn in -1.5..1.5f64,
            at in 0.0..0.4f64, tt in -1.5..1.5f64,
            mean_f in 1.0..1e4f64,
        ) {
            let model = [(ac, tc), (an, tn), (at, tt)];
            let a = anisotropies(&model_contacts(model, 4000, mean_f)).expect("anisotropies");
            prop_assert!(gap(a.fabric, ac, tc) < 1e-6, "{:?}", a.fabric);
            prop_assert!(gap(a.normal, an, tn) < 1e-6, "{:?}", a.normal);
            prop_assert!(gap(a.tangential, at, tt) < 1e-6, "{:?}", a.tangential);
        }

        /// Against the naive reference: the Weber stress of the contacts with one branch
        /// length, summed tensor by tensor, has the q / p the anisotropies predict.
        #[test]
        fn stress_force_fabric_is_the_weber_stress_for_equal_branches(
            angles in proptest::collection::vec(0.0..PI, 3..40),
            forces in proptest::collection::vec((0.1..10.0f64, -5.0..5.0f64), 40),
        ) {
            let contacts: Vec<Oriented> = angles
                .iter()
                .zip(&forces)
                .map(|(&t, &(f_n, f_t))| Oriented { normal: [t.cos(), t.sin()], fn_: f_n, ft: f_t, branch: 1.0 })
                .collect();
            let mut s = [[0.0; 2]; 2];
            for c in &contacts {
                let t = [-c.normal[1], c.normal[0]];
                let f = [c.fn_ * c.normal[0] + c.ft * t[0], c.fn_ * c.normal[1] + c.ft * t[1]];
                for (row, fa) in s.iter_mut().zip(f) {
                    for (x, nb) in row.iter_mut().zip(c.normal) {
                        *x += fa * nb;
                    }
                }
            }
            let weber = stress_q_over_p(s).expect("compressive");
            if let Some(a) = anisotropies(&contacts) {
                prop_assert!((a.q_over_p() - weber).abs() < 1e-9 * (1.0 + weber), "{} {}", a.q_over_p(), weber);
            }
        }
    }

    #[test]
    fn an_isotropic_network_has_no_anisotropy_and_a_reversed_normal_changes_nothing() {
        let model = [(0.0, 0.0); 3];
        let contacts = model_contacts(model, 360, 5.0);
        let a = anisotropies(&contacts).expect("anisotropies");
        assert!(a.fabric.amplitude < 1e-12 && a.normal.amplitude < 1e-12);
        assert!(a.tangential.amplitude < 1e-12);
        // a contact listed as (j, i): n -> -n and t -> -t, the same f_n, f_t
        let model = [(0.3, 1.2), (0.5, 1.0), (0.1, 0.2)];
        let mut contacts = model_contacts(model, 500, 2.0);
        let before = anisotropies(&contacts).expect("anisotropies");
        for c in contacts.iter_mut().step_by(3) {
            c.normal = [-c.normal[0], -c.normal[1]];
        }
        let after = anisotropies(&contacts).expect("anisotropies");
        assert!(gap(after.fabric, before.fabric.amplitude, before.fabric.angle) < 1e-12);
        assert!(gap(after.normal, before.normal.amplitude, before.normal.angle) < 1e-12);
        assert!(
            gap(
                after.tangential,
                before.tangential.amplitude,
                before.tangential.angle
            ) < 1e-12
        );
    }

    #[test]
    fn vertical_contacts_and_forces_point_up_and_no_load_gives_none() {
        // more, and more loaded, contacts near the vertical: a_c and a_n at +90 degrees
        let model = [(0.4, PI / 2.0), (0.3, PI / 2.0), (0.0, 0.0)];
        let a = anisotropies(&model_contacts(model, 1000, 1.0)).expect("anisotropies");
        assert!((a.fabric.angle_deg() - 90.0).abs() < 1e-6, "{:?}", a.fabric);
        assert!((a.normal.angle_deg() - 90.0).abs() < 1e-6, "{:?}", a.normal);
        // first order: q / p about a_c + a_n
        assert!((a.q_over_p() - 0.7 / 1.06).abs() < 1e-6, "{}", a.q_over_p());
        assert_eq!(anisotropies(&[]), None);
        let unloaded = Oriented {
            normal: [1.0, 0.0],
            fn_: 0.0,
            ft: 0.0,
            branch: 1.0,
        };
        assert_eq!(anisotropies(&[unloaded; 3]), None);
    }

    #[test]
    fn load_bearing_leaves_out_the_weak_and_the_unloaded() {
        let at = |f_n: f64| Oriented {
            normal: [1.0, 0.0],
            fn_: f_n,
            ft: 0.0,
            branch: 1.0,
        };
        // mean of the loaded: 1.0; 5 % of it is 0.05
        let contacts = [at(0.0), at(0.04), at(0.06), at(1.9), at(2.0)];
        let kept: Vec<f64> = load_bearing(&contacts).iter().map(|c| c.fn_).collect();
        assert_eq!(kept, vec![0.06, 1.9, 2.0]);
        assert!(load_bearing(&[at(0.0)]).is_empty());
    }

    #[test]
    fn direction_bins_fold_opposite_normals_together() {
        let at = |deg: f64, f_n: f64| {
            let t = deg.to_radians();
            Oriented {
                normal: [t.cos(), t.sin()],
                fn_: f_n,
                ft: 0.0,
                branch: 1.0,
            }
        };
        // 18 bins of 10 degrees: 5 and 185 degrees share bin 0, 95 and -85 share bin 9
        let bins = direction_bins(
            &[
                at(5.0, 1.0),
                at(185.0, 2.0),
                at(95.0, 4.0),
                at(-85.0, 8.0),
                at(179.0, 1.0),
            ],
            18,
        );
        assert_eq!((bins[0].contacts, bins[0].fn_sum), (2, 3.0));
        assert_eq!((bins[9].contacts, bins[9].fn_sum), (2, 12.0));
        assert_eq!(bins[17].contacts, 1);
        assert_eq!(bins.iter().map(|b| b.contacts).sum::<usize>(), 5);
    }

    #[test]
    fn q_over_p_of_a_stress() {
        // principal stresses 3 and 1 turned by 30 degrees: q / p = 2 / 2
        let (s, c) = (PI / 6.0).sin_cos();
        let r = [[c, -s], [s, c]];
        let d = [3.0, 1.0];
        let mut m = [[0.0; 2]; 2];
        for a in 0..2 {
            for b in 0..2 {
                m[a][b] = (0..2).map(|k| r[a][k] * d[k] * r[b][k]).sum();
            }
        }
        assert!((stress_q_over_p(m).expect("compressive") - 1.0).abs() < 1e-12);
        assert_eq!(stress_q_over_p([[-1.0, 0.0], [0.0, -1.0]]), None);
    }
}
