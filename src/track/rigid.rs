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
