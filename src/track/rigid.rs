//! The rigid motion (a turn and a shift) that best maps one set of points onto another, by
//! least squares (the 2D Procrustes problem): how a knocked camera moved the grains that were
//! found, so that the others can be searched for where it put them.
//!
//! With both sets' centroids removed (a_i, b_i), the turn that minimises
//! sum |R(phi) a_i - b_i|^2 is phi = atan2(sum a_i x b_i, sum a_i . b_i), and the shift then
//! maps centroid onto centroid.

/// A point and where it went.
pub type PointPair = ([f64; 2], [f64; 2]);

/// A turn by `angle` (rad, counter-clockwise in the points' own axes) about `from`, followed by
/// the shift that takes `from` to `to`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Rigid {
    pub angle: f64,
    pub from: [f64; 2],
    pub to: [f64; 2],
}

impl Rigid {
    /// The least-squares rigid motion taking each pair's first point to its second; None with
    /// fewer than two pairs, or when the first points all coincide (no turn is defined).
    pub fn fit(pairs: &[PointPair]) -> Option<Rigid> {
        if pairs.len() < 2 {
            return None;
        }
        let n = pairs.len() as f64;
        let sums = pairs.iter().fold([0.0; 4], |s, (p, q)| {
            [s[0] + p[0], s[1] + p[1], s[2] + q[0], s[3] + q[1]]
        });
        let (from, to) = ([sums[0] / n, sums[1] / n], [sums[2] / n, sums[3] / n]);
        let (mut cross, mut dot, mut spread) = (0.0, 0.0, 0.0);
        for (p, q) in pairs {
            let a = [p[0] - from[0], p[1] - from[1]];
            let b = [q[0] - to[0], q[1] - to[1]];
            cross += a[0] * b[1] - a[1] * b[0];
            dot += a[0] * b[0] + a[1] * b[1];
            spread += a[0] * a[0] + a[1] * a[1];
        }
        (spread > 0.0).then(|| Rigid {
            angle: cross.atan2(dot),
            from,
            to,
        })
    }

    /// The root mean square distance (in the points' unit) between where the motion takes
    /// each pair's first point and its second; 0 without pairs.
    pub fn rms_left(&self, pairs: &[PointPair]) -> f64 {
        if pairs.is_empty() {
            return 0.0;
        }
        let sum: f64 = pairs
            .iter()
            .map(|(p, q)| {
                let r = self.apply(*p);
                (r[0] - q[0]).powi(2) + (r[1] - q[1]).powi(2)
            })
            .sum();
        (sum / pairs.len() as f64).sqrt()
    }

    /// The standard error, per coordinate (in the points' unit), of where the fitted motion
    /// puts `p` as a point that moves with the pairs' points but for a deviation of its own:
    /// the least-squares prediction error s sqrt(1 + 1/n + d^2 / (2 sum |a_i|^2)), with s^2 the
    /// residual sum of squares over its 2n - 3 degrees of freedom (two shifts and a turn
    /// fitted), d the distance of `p` from the first points' centroid and a_i theirs. The 1 is
    /// the point's own deviation, as large as the pairs' (what moves not as one rigid body);
    /// 1/n and the lever are the fitted shift's and turn's errors. None under three pairs
    /// (one degree of freedom or none).
    pub fn prediction_sigma(&self, pairs: &[PointPair], p: [f64; 2]) -> Option<f64> {
        let n = pairs.len();
        if n < 3 {
            return None;
        }
        let residual = self.rms_left(pairs).powi(2) * n as f64;
        let s2 = residual / (2 * n - 3) as f64;
        let arm = |q: [f64; 2]| (q[0] - self.from[0]).powi(2) + (q[1] - self.from[1]).powi(2);
        let spread: f64 = pairs.iter().map(|(a, _)| arm(*a)).sum();
        // the turn's error, s^2 / sum |a_i|^2, moves p across its arm: half on each axis
        let lever = if spread > 0.0 {
            0.5 * arm(p) / spread
        } else {
            0.0
        };
        Some((s2 * (1.0 + 1.0 / n as f64 + lever)).sqrt())
    }

    /// Where the motion takes `p`.
    pub fn apply(&self, p: [f64; 2]) -> [f64; 2] {
        let (sin, cos) = self.angle.sin_cos();
        let (x, y) = (p[0] - self.from[0], p[1] - self.from[1]);
        [
            self.to[0] + cos * x - sin * y,
            self.to[1] + sin * x + cos * y,
        ]
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn a_turned_and_shifted_cloud_is_recovered() {
        let m = Rigid {
            angle: 0.3,
            from: [10.0, -4.0],
            to: [55.0, 20.0],
        };
        let points = [[0.0, 0.0], [100.0, 5.0], [40.0, 80.0], [-30.0, 60.0]];
        let pairs: Vec<_> = points.iter().map(|&p| (p, m.apply(p))).collect();
        let fit = Rigid::fit(&pairs).unwrap();
        for &p in &points {
            let (a, b) = (fit.apply(p), m.apply(p));
            assert!((a[0] - b[0]).abs() < 1e-9 && (a[1] - b[1]).abs() < 1e-9);
        }
        assert!((fit.angle - 0.3).abs() < 1e-12);
        assert!(fit.rms_left(&pairs) < 1e-9);
    }

    #[test]
    fn no_turn_without_two_distinct_points() {
        assert!(Rigid::fit(&[([1.0, 2.0], [3.0, 4.0])]).is_none());
        assert!(Rigid::fit(&[([1.0, 2.0], [3.0, 4.0]), ([1.0, 2.0], [5.0, 4.0])]).is_none());
    }

    #[test]
    fn the_prediction_sigma_is_the_error_of_a_point_that_deviates_like_the_pairs() {
        // four neighbours about a point that all move rigidly but for N(0, 0.1) per
        // coordinate: over many draws the prediction's actual error, per coordinate, is the
        // predicted sigma (RMS over the draws), which the residuals alone would understate
        use rand::SeedableRng;
        use rand_distr::{Distribution, StandardNormal};
        let mut rng = rand_pcg::Pcg64::seed_from_u64(5);
        let mut z = || -> f64 { 0.1 * Distribution::<f64>::sample(&StandardNormal, &mut rng) };
        let m = Rigid {
            angle: 0.05,
            from: [0.0, 0.0],
            to: [3.0, -1.0],
        };
        let about = [[2.0, 0.0], [0.0, 2.1], [-1.9, 0.0], [0.0, -2.0]];
        // off the centroid, so that the turn's error counts too
        let p = [2.5, 1.5];
        let (mut err2, mut sigma2, mut rms2) = (0.0, 0.0, 0.0);
        let draws = 20000;
        for _ in 0..draws {
            let pairs: Vec<PointPair> = about
                .iter()
                .map(|&a| {
                    let b = m.apply(a);
                    (a, [b[0] + z(), b[1] + z()])
                })
                .collect();
            let fit = Rigid::fit(&pairs).unwrap();
            let (got, truth) = (fit.apply(p), m.apply(p));
            let truth = [truth[0] + z(), truth[1] + z()];
            err2 += 0.5 * ((got[0] - truth[0]).powi(2) + (got[1] - truth[1]).powi(2));
            sigma2 += fit.prediction_sigma(&pairs, p).unwrap().powi(2);
            rms2 += 0.5 * fit.rms_left(&pairs).powi(2);
        }
        let (err, sigma, rms) = [err2, sigma2, rms2]
            .map(|v| (v / draws as f64).sqrt())
            .into();
        assert!(
            (sigma / err - 1.0).abs() < 0.03,
            "sigma {sigma} error {err}"
        );
        assert!(rms < 0.7 * err, "the residuals alone {rms} against {err}");
        assert!(
            m.prediction_sigma(&[([0.0, 0.0], [1.0, 1.0]); 2], p)
                .is_none()
        );
    }

    proptest! {
        /// The naive reference: for each turn on a fine grid the best shift maps centroid onto
        /// centroid, and no grid turn fits better than the closed form.
        #[test]
        fn no_turn_on_a_fine_grid_fits_better(
            pairs in prop::collection::vec(
                (prop::array::uniform2(-50.0f64..50.0), prop::array::uniform2(-50.0f64..50.0)),
                2..12,
            )
        ) {
            let Some(fit) = Rigid::fit(&pairs) else { return Ok(()) };
            let best = fit.rms_left(&pairs);
            for k in 0..3600 {
                let angle = -std::f64::consts::PI + k as f64 * std::f64::consts::PI / 1800.0;
                let trial = Rigid { angle, ..fit };
                prop_assert!(best <= trial.rms_left(&pairs) * (1.0 + 1e-12) + 1e-9);
            }
        }
    }
}
