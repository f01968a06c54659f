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
//!
//! The mean weighs each fit by the inverse square of its centre's standard error
//! ([`crate::detect::refine`]'s arc jackknife, floored at [`SIGMA_FLOOR_PX`]): a picture in
//! which the rim is seen on fewer points, on less of its turn or with errors running together
//! counts for less. On the report's 1852-grain biaxial pictures (21 pictures) this puts the
//! centres 0.0389 px RMS from the truth against 0.0445 for the plain mean, and the radii
//! 0.021 against 0.027 (docs/STAGES.md). Where a fit's error is not known (a ledger written
//! before it was kept) the grain takes the plain mean.

use super::refine::Disk;

/// A rim fitted in one picture: the disk and its centre's standard error (px; NaN where it
/// is not known, infinite where the fit does not determine it).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Refit {
    pub disk: Disk,
    pub centre_sigma_px: f64,
}

/// The smallest centre error a fit is weighed by (px): below it the jackknife's own scatter
/// would let one picture outweigh the others.
pub const SIGMA_FLOOR_PX: f64 = 0.01;

/// The weight of a fit of centre error `sigma` (px): 1 / max(sigma, floor)^2, 0 for an
/// undetermined centre, NaN where the error is not known.
fn weight(sigma: f64) -> f64 {
    if sigma.is_nan() {
        return f64::NAN;
    }
    1.0 / sigma.max(SIGMA_FLOOR_PX).powi(2)
}

/// Running sums over a grain's pictures: plain ones for the spread, weighted ones for the
/// correction.
#[derive(Default)]
struct Sums {
    n: usize,
    /// Sum of |offset|^2 and of the offsets (plain).
    sq: f64,
    u: f64,
    v: f64,
    r: f64,
    /// Sum of the weights and of the weighted offsets and radii.
    w: f64,
    wu: f64,
    wv: f64,
    wr: f64,
}

impl Sums {
    fn add(&mut self, u: f64, v: f64, r: f64, sigma: f64) {
        let w = weight(sigma);
        self.n += 1;
        self.sq += u * u + v * v;
        (self.u, self.v, self.r) = (self.u + u, self.v + v, self.r + r);
        (self.w, self.wu, self.wv, self.wr) = (
            self.w + w,
            self.wu + w * u,
            self.wv + w * v,
            self.wr + w * r,
        );
    }

    /// The correction: weighted means where every weight is known and some is not zero, else
    /// plain means.
    fn correction(&self) -> Correction {
        let k = self.n as f64;
        let (u, v) = (self.u / k, self.v / k);
        // mean squared distance from the plain mean offset: mean |o|^2 - |mean o|^2
        let spread = (self.sq / k - u * u - v * v).max(0.0).sqrt();
        let (du, dv, radius) = if self.w.is_finite() && self.w > 0.0 {
            (self.wu / self.w, self.wv / self.w, self.wr / self.w)
        } else {
            (u, v, self.r / k)
        };
        Correction {
            du,
            dv,
            radius,
            pictures: self.n,
            spread_px: if self.n > 1 { spread } else { f64::NAN },
        }
    }
}

/// The correction of one grain: centre offset (px, image axes) and averaged radius (px), both
/// means weighted by the fits' centre errors, the number of pictures it rests on (the first
/// included), and the spread of its fits: the RMS distance of each picture's offset from
/// their plain mean (px; NaN under two pictures). A rim that the speckle or its neighbours
/// make hard to fit disagrees with itself from picture to picture.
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
/// itself, with detection's centre error).
pub fn corrections(tracked: &[Vec<Option<Disk>>], fits: &[Vec<Option<Refit>>]) -> Vec<Correction> {
    let grains = tracked.first().map_or(0, Vec::len);
    (0..grains)
        .map(|g| {
            let mut sums = Sums::default();
            for (t, f) in tracked.iter().zip(fits) {
                if let (Some(t), Some(f)) = (t[g], f[g]) {
                    let d = f.disk;
                    sums.add(d.u - t.u, d.v - t.v, d.r, f.centre_sigma_px);
                }
            }
            if sums.n == 0 {
                return Correction {
                    du: 0.0,
                    dv: 0.0,
                    radius: tracked[0][g].map_or(f64::NAN, |d| d.r),
                    pictures: 0,
                    spread_px: f64::NAN,
                };
            }
            sums.correction()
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

    /// The fits of `disks`, every centre known to `sigma` px.
    fn fitted(disks: &[Option<Disk>], sigma: f64) -> Vec<Option<Refit>> {
        disks
            .iter()
            .map(|d| {
                d.map(|disk| Refit {
                    disk,
                    centre_sigma_px: sigma,
                })
            })
            .collect()
    }

    #[test]
    fn the_mean_offset_removes_an_error_the_pictures_do_not_share() {
        // truth at (10 + p, 20), radius 5; the first detection is off by (+0.06, -0.03) and
        // radius +0.02; each refit is off by an error of its own that averages out
        let errors = [(0.0, 0.0, 0.0), (-0.02, 0.01, -0.01), (0.02, -0.01, 0.01)];
        let tracked: Vec<Vec<Option<Disk>>> = (0..3)
            .map(|p| vec![disk(10.06 + p as f64, 19.97, 5.02)])
            .collect();
        let fits: Vec<Vec<Option<Refit>>> = (0..3)
            .map(|p| {
                let (eu, ev, er) = errors[p];
                if p == 0 {
                    fitted(&tracked[0], 0.03)
                } else {
                    fitted(&[disk(10.0 + p as f64 + eu, 20.0 + ev, 5.0 + er)], 0.03)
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
        let fits = vec![
            fitted(&tracked[0], 0.03),
            fitted(&[disk(9.0, 9.0, 9.0)], 0.03),
            vec![None],
        ];
        let c = corrections(&tracked, &fits)[0];
        assert_eq!((c.du, c.dv, c.radius, c.pictures), (0.0, 0.0, 4.0, 1));
        assert!(c.spread_px.is_nan(), "a spread from one picture: {c:?}");
    }

    #[test]
    fn each_fit_counts_by_the_inverse_square_of_its_centre_error() {
        // offsets 0 (sigma 0.02), 0.3 (sigma 0.06) and 0.1 (sigma 0.005, floored to 0.01)
        let tracked = vec![vec![disk(0.0, 0.0, 4.0)]; 3];
        let fit = |u: f64, r: f64, sigma: f64| {
            vec![Some(Refit {
                disk: Disk { u, v: 0.0, r },
                centre_sigma_px: sigma,
            })]
        };
        let fits = vec![
            fit(0.0, 4.0, 0.02),
            fit(0.3, 4.3, 0.06),
            fit(0.1, 4.1, 0.005),
        ];
        let c = corrections(&tracked, &fits)[0];
        let w = [
            1.0 / 0.02f64.powi(2),
            1.0 / 0.06f64.powi(2),
            1.0 / 0.01f64.powi(2),
        ];
        let du = (0.3 * w[1] + 0.1 * w[2]) / w.iter().sum::<f64>();
        assert!(
            (c.du - du).abs() < 1e-12 && c.dv == 0.0,
            "{c:?} against {du}"
        );
        assert!((c.radius - (4.0 + du)).abs() < 1e-12, "{c:?}");
        // the spread is still about the plain mean (0.4 / 3)
        let m: f64 = 0.4 / 3.0;
        let spread = ((m * m + (0.3 - m).powi(2) + (0.1 - m).powi(2)) / 3.0).sqrt();
        assert!((c.spread_px - spread).abs() < 1e-12, "{c:?}");
        // an undetermined centre does not count; an unknown error gives the plain mean
        let fits = vec![
            fit(0.0, 4.0, 0.02),
            fit(0.3, 4.3, f64::INFINITY),
            fit(0.1, 4.1, 0.02),
        ];
        assert!((corrections(&tracked, &fits)[0].du - 0.05).abs() < 1e-12);
        let fits = vec![
            fit(0.0, 4.0, 0.02),
            fit(0.3, 4.3, f64::NAN),
            fit(0.1, 4.1, 0.02),
        ];
        assert!((corrections(&tracked, &fits)[0].du - m).abs() < 1e-12);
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
