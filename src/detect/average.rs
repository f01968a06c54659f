//! A grain's detection averaged over the pictures of its sequence.
//!
//! Detection fits each rim in the first picture to about 0.05 px (centre RMS on the rendered
//! 1852-grain pictures); tracking then carries the grain on with its displacements, which are
//! ten times more precise, so the first picture's fitting error stays in every state. Fitted
//! again in later pictures, from where tracking put the grain, a rim's error is only about
//! half correlated with the first picture's (the speckle at the rim and the pixel grid have
//! moved), so the mean offset of the fits from the tracked positions, over N pictures,
//! estimates that error: the centre error of the six-picture mean of independent detections
//! on the biaxial test is 0.042 px against 0.051-0.059 for one. Each grain's centre moves by
//! its mean offset in every state, and its radius becomes the mean of its fits (a rigid
//! grain's radius does not change); a grain lost or not refitted in a picture skips it.

use super::refine::Disk;

/// The correction of one grain: centre offset (px, image axes) and averaged radius (px), the
/// number of pictures it rests on (the first included), and the spread of its fits: the RMS
/// distance of each picture's offset from their mean (px; NaN under two pictures). A rim that
/// the speckle or its neighbours make hard to fit disagrees with itself from picture to
/// picture.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Correction {
    pub du: f64,
    pub dv: f64,
    pub radius: f64,
    pub pictures: usize,
    pub spread_px: f64,
}

/// Per grain, from its tracked disks and its refits in each picture (`tracked[p][g]`,
/// `fits[p][g]`; picture 0 is the one detection ran on, where the fit is the tracked disk
/// itself).
pub fn corrections(tracked: &[Vec<Option<Disk>>], fits: &[Vec<Option<Disk>>]) -> Vec<Correction> {
    let grains = tracked.first().map_or(0, Vec::len);
    (0..grains)
        .map(|g| {
            // sums of the offsets, their squares and the radii over the pictures with both
            let (mut du, mut dv, mut sq, mut r, mut n) = (0.0, 0.0, 0.0, 0.0, 0usize);
            for (t, f) in tracked.iter().zip(fits) {
                if let (Some(t), Some(f)) = (t[g], f[g]) {
                    let (u, v) = (f.u - t.u, f.v - t.v);
                    (du, dv, sq, r, n) = (du + u, dv + v, sq + u * u + v * v, r + f.r, n + 1);
                }
            }
            if n == 0 {
                return Correction {
                    du: 0.0,
                    dv: 0.0,
                    radius: tracked[0][g].map_or(f64::NAN, |d| d.r),
                    pictures: 0,
                    spread_px: f64::NAN,
                };
            }
            let k = n as f64;
            let (du, dv) = (du / k, dv / k);
            // mean squared distance from the mean offset: mean |o|^2 - |mean o|^2
            let spread = (sq / k - du * du - dv * dv).max(0.0).sqrt();
            Correction {
                du,
                dv,
                radius: r / k,
                pictures: n,
                spread_px: if n > 1 { spread } else { f64::NAN },
            }
        })
        .collect()
}

/// The pictures to refit among `n`: `count` of them evenly spread, the first included.
pub fn chosen(n: usize, count: usize) -> Vec<usize> {
    let count = count.clamp(1, n.max(1));
    if n == 0 {
        return Vec::new();
    }
    let mut out: Vec<usize> = (0..count)
        .map(|k| {
            if count == 1 {
                0
            } else {
                (k * (n - 1) + (count - 1) / 2) / (count - 1)
            }
        })
        .collect();
    out.dedup();
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn disk(u: f64, v: f64, r: f64) -> Option<Disk> {
        Some(Disk { u, v, r })
    }

    #[test]
    fn the_mean_offset_removes_an_error_the_pictures_do_not_share() {
        // truth at (10 + p, 20), radius 5; the first detection is off by (+0.06, -0.03) and
        // radius +0.02; each refit is off by an error of its own that averages out
        let errors = [(0.0, 0.0, 0.0), (-0.02, 0.01, -0.01), (0.02, -0.01, 0.01)];
        let tracked: Vec<Vec<Option<Disk>>> = (0..3)
            .map(|p| vec![disk(10.06 + p as f64, 19.97, 5.02)])
            .collect();
        let fits: Vec<Vec<Option<Disk>>> = (0..3)
            .map(|p| {
                let (eu, ev, er) = errors[p];
                if p == 0 {
                    tracked[0].clone()
                } else {
                    vec![disk(10.0 + p as f64 + eu, 20.0 + ev, 5.0 + er)]
                }
            })
            .collect();
        let c = corrections(&tracked, &fits)[0];
        assert_eq!(c.pictures, 3);
        // (0 + (-0.06 - 0.02) + (-0.06 + 0.02)) / 3 = -0.04: two thirds of the error removed
        assert!((c.du + 0.04).abs() < 1e-12, "{c:?}");
        assert!((c.dv - 0.02).abs() < 1e-12, "{c:?}");
        assert!((c.radius - (5.02 + 4.99 + 5.01) / 3.0).abs() < 1e-12);
        // offsets (0, 0), (-0.08, 0.04), (-0.04, 0.02) about their mean (-0.04, 0.02)
        assert!(
            (c.spread_px - (0.004f64 / 3.0).sqrt()).abs() < 1e-12,
            "{c:?}"
        );
    }

    #[test]
    fn a_grain_lost_or_not_refitted_skips_the_picture() {
        let tracked = vec![
            vec![disk(0.0, 0.0, 4.0)],
            vec![None],
            vec![disk(1.0, 0.0, 4.0)],
        ];
        let fits = vec![tracked[0].clone(), vec![disk(9.0, 9.0, 9.0)], vec![None]];
        let c = corrections(&tracked, &fits)[0];
        assert_eq!((c.du, c.dv, c.radius, c.pictures), (0.0, 0.0, 4.0, 1));
        assert!(c.spread_px.is_nan(), "a spread from one picture: {c:?}");
    }

    proptest! {
        #[test]
        fn the_chosen_pictures_are_spread_from_the_first_to_the_last(n in 1usize..200, count in 1usize..50) {
            let c = chosen(n, count);
            prop_assert_eq!(c[0], 0);
            prop_assert!(c.windows(2).all(|w| w[0] < w[1]));
            prop_assert!(*c.last().unwrap() < n);
            prop_assert_eq!(c.len(), count.min(n));
            if count >= 2 && n >= 2 {
                prop_assert_eq!(*c.last().unwrap(), n - 1);
            }
        }
    }
}
