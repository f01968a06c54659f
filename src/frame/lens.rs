//! Lens distortion: the radial and tangential (Brown-Conrady) model of OpenCV's camera
//! calibration, so a lab can paste the coefficients `cv2.calibrateCamera` gave for its lens.
//!
//! Why: an 80-Mpixel picture of a shear box through a real lens is not a uniform grid of the
//! plane. A barrel distortion of 1 % at the corners moves the grains there by tens of pixels,
//! so grains near the walls seem to stand off them (the machine measures the walls in metres)
//! and wall contacts are missed; it also squeezes each grain more radially than tangentially,
//! so gaps between neighbours shift by a good part of the contact threshold. The pipeline reads
//! every position through [`Lens::undistort`] before it becomes metres.
//!
//! The model, in OpenCV's pixel convention (pixel centres at integer coordinates, so the
//! principal point `cx, cy` is what OpenCV reports): the ideal point (x, y) = ((u - cx) / fx,
//! (v - cy) / fy) of a pinhole camera is seen at
//!
//!   x_d = x (1 + k1 r^2 + k2 r^4 + k3 r^6) + 2 p1 x y + p2 (r^2 + 2 x^2),
//!   y_d = y (1 + k1 r^2 + k2 r^4 + k3 r^6) + p1 (r^2 + 2 y^2) + 2 p2 x y,  r^2 = x^2 + y^2,
//!
//! that is at u_d = fx x_d + cx, v_d = fy y_d + cy ([`Lens::distort`]). The ideal pixel
//! position (the undistorted picture with the same camera matrix, as `cv2.undistortPoints(...,
//! P=K)` gives it) is found by Newton's method on that map ([`Lens::undistort`]). Our image
//! coordinates put pixel centres at half-integers (DESIGN.md section 3), half a pixel from
//! OpenCV's; the conversion is done here.

use serde::{Deserialize, Serialize};

use super::Vec2;

/// OpenCV's pixel centres sit at integers, ours at half-integers.
const OPENCV_OFFSET: f64 = 0.5;

/// Most Newton steps of [`Lens::undistort`].
const MAX_NEWTON: usize = 50;

/// A calibrated lens: OpenCV's camera matrix (fx, fy, cx, cy in px) and distortion
/// coefficients (k1, k2, p1, p2, k3; missing ones are 0).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Lens {
    pub fx: f64,
    pub fy: f64,
    pub cx: f64,
    pub cy: f64,
    #[serde(default)]
    pub k1: f64,
    #[serde(default)]
    pub k2: f64,
    #[serde(default)]
    pub k3: f64,
    #[serde(default)]
    pub p1: f64,
    #[serde(default)]
    pub p2: f64,
}

/// A lens that cannot be used: names the coefficient or the picture point, and the fix.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("lens.{key}: {message}")]
pub struct LensError {
    pub key: &'static str,
    pub message: String,
}

impl Lens {
    /// A lens with only the first radial coefficient, centred on a picture of `(width,
    /// height)` px, focal length `f` px: the usual one-term barrel (k1 < 0) or pincushion.
    pub fn radial(k1: f64, f: f64, (width, height): (f64, f64)) -> Lens {
        Lens {
            fx: f,
            fy: f,
            cx: width / 2.0 - OPENCV_OFFSET,
            cy: height / 2.0 - OPENCV_OFFSET,
            k1,
            k2: 0.0,
            k3: 0.0,
            p1: 0.0,
            p2: 0.0,
        }
    }

    /// Every value finite and the focal lengths positive.
    pub fn validate(&self) -> Result<(), LensError> {
        for (key, v) in [("fx", self.fx), ("fy", self.fy)] {
            if !(v.is_finite() && v > 0.0) {
                return Err(LensError {
                    key,
                    message: format!("focal length must be > 0 px, got {v}"),
                });
            }
        }
        let rest = [
            ("cx", self.cx),
            ("cy", self.cy),
            ("k1", self.k1),
            ("k2", self.k2),
            ("k3", self.k3),
            ("p1", self.p1),
            ("p2", self.p2),
        ];
        for (key, v) in rest {
            if !v.is_finite() {
                return Err(LensError {
                    key,
                    message: format!("must be a finite number, got {v}"),
                });
            }
        }
        Ok(())
    }

    /// Check that the lens maps a picture of `(width, height)` px one to one: on a grid of
    /// points over the picture the inverse converges and the map does not fold (positive
    /// Jacobian). Coefficients fitted on a smaller picture, or with a sign slipped, fail here.
    pub fn check_picture(&self, (width, height): (f64, f64)) -> Result<(), LensError> {
        self.validate()?;
        const N: usize = 16;
        for j in 0..=N {
            for i in 0..=N {
                let p = [width * i as f64 / N as f64, height * j as f64 / N as f64];
                let ideal = self.try_undistort(p);
                let folded = ideal.is_none_or(|q| self.jacobian_det(q) <= 0.0);
                if folded {
                    return Err(LensError {
                        key: "k1",
                        message: format!(
                            "the distortion coefficients fold the picture near pixel ({:.0}, \
                             {:.0}) of a {width} x {height} picture: check them, and fx, fy, cx, \
                             cy, against the calibration of this camera at this resolution",
                            p[0], p[1]
                        ),
                    });
                }
            }
        }
        Ok(())
    }

    /// The picture point (px, our convention) where the ideal point `p` is seen.
    pub fn distort(&self, p: Vec2) -> Vec2 {
        let (x, y) = self.normalised(p);
        let (xd, yd) = self.distort_normalised(x, y);
        self.pixel(xd, yd)
    }

    /// The ideal point (px, our convention) seen at picture point `p`. Within a picture
    /// [`Lens::check_picture`] accepted, Newton's method converges to rounding; elsewhere the
    /// best iterate is returned.
    pub fn undistort(&self, p: Vec2) -> Vec2 {
        self.newton(p).0
    }

    /// The Jacobian d(distorted)/d(ideal) at the ideal point `p`, in px per px (row-major).
    pub fn jacobian(&self, p: Vec2) -> [[f64; 2]; 2] {
        let (x, y) = self.normalised(p);
        let j = self.jacobian_normalised(x, y);
        // pixel = f * normalised: scale rows by f and columns by 1 / f
        [
            [j[0][0], j[0][1] * self.fx / self.fy],
            [j[1][0] * self.fy / self.fx, j[1][1]],
        ]
    }

    /// How much the lens scales a small length near the ideal point `p` (the square root of
    /// the Jacobian's determinant: areas scale by its square).
    pub fn local_scale(&self, p: Vec2) -> f64 {
        self.jacobian_det(p).sqrt()
    }

    fn jacobian_det(&self, p: Vec2) -> f64 {
        let j = self.jacobian(p);
        j[0][0] * j[1][1] - j[0][1] * j[1][0]
    }

    fn try_undistort(&self, p: Vec2) -> Option<Vec2> {
        let (q, converged) = self.newton(p);
        converged.then_some(q)
    }

    /// Newton's method on the normalised map from the distorted point itself; the flag says
    /// whether it converged (step below 1e-13 of the normalised radius, to rounding in px).
    fn newton(&self, p: Vec2) -> (Vec2, bool) {
        let (xd, yd) = self.normalised(p);
        let (mut x, mut y) = (xd, yd);
        for _ in 0..MAX_NEWTON {
            let (fx, fy) = self.distort_normalised(x, y);
            let (rx, ry) = (fx - xd, fy - yd);
            let j = self.jacobian_normalised(x, y);
            let det = j[0][0] * j[1][1] - j[0][1] * j[1][0];
            if !(det.is_finite() && det > 0.0) {
                return (self.pixel(x, y), false);
            }
            let sx = (j[1][1] * rx - j[0][1] * ry) / det;
            let sy = (j[0][0] * ry - j[1][0] * rx) / det;
            x -= sx;
            y -= sy;
            if sx.hypot(sy) <= 1e-13 * (1.0 + x.hypot(y)) {
                return (self.pixel(x, y), true);
            }
        }
        (self.pixel(x, y), false)
    }

    fn normalised(&self, p: Vec2) -> (f64, f64) {
        (
            (p[0] - OPENCV_OFFSET - self.cx) / self.fx,
            (p[1] - OPENCV_OFFSET - self.cy) / self.fy,
        )
    }

    fn pixel(&self, x: f64, y: f64) -> Vec2 {
        [
            self.fx * x + self.cx + OPENCV_OFFSET,
            self.fy * y + self.cy + OPENCV_OFFSET,
        ]
    }

    fn radial_factor(&self, r2: f64) -> (f64, f64) {
        let f = 1.0 + r2 * (self.k1 + r2 * (self.k2 + r2 * self.k3));
        let df_dr2 = self.k1 + r2 * (2.0 * self.k2 + 3.0 * r2 * self.k3);
        (f, df_dr2)
    }

    fn distort_normalised(&self, x: f64, y: f64) -> (f64, f64) {
        let r2 = x * x + y * y;
        let (f, _) = self.radial_factor(r2);
        (
            x * f + 2.0 * self.p1 * x * y + self.p2 * (r2 + 2.0 * x * x),
            y * f + self.p1 * (r2 + 2.0 * y * y) + 2.0 * self.p2 * x * y,
        )
    }

    fn jacobian_normalised(&self, x: f64, y: f64) -> [[f64; 2]; 2] {
        let (f, g) = self.radial_factor(x * x + y * y);
        let (p1, p2) = (self.p1, self.p2);
        let cross = 2.0 * g * x * y + 2.0 * p1 * x + 2.0 * p2 * y;
        [
            [f + 2.0 * g * x * x + 2.0 * p1 * y + 6.0 * p2 * x, cross],
            [cross, f + 2.0 * g * y * y + 6.0 * p1 * y + 2.0 * p2 * x],
        ]
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    /// A lens of the strength a lab meets: 1.3 % barrel at the corner of a 1300 x 1000
    /// picture, with some k2 and tangential terms and an off-centre principal point.
    fn lens() -> Lens {
        Lens {
            fx: 1500.0,
            fy: 1490.0,
            cx: 655.0,
            cy: 480.0,
            k1: -0.05,
            k2: 0.01,
            k3: -0.002,
            p1: 4e-4,
            p2: -3e-4,
        }
    }

    #[test]
    fn distort_is_opencvs_formula_written_out() {
        let l = lens();
        // ideal OpenCV pixel (1200, 900) -> our (1200.5, 900.5)
        let (x, y) = ((1200.0 - 655.0) / 1500.0, (900.0 - 480.0) / 1490.0);
        let r2: f64 = x * x + y * y;
        let radial = 1.0 - 0.05 * r2 + 0.01 * r2 * r2 - 0.002 * r2.powi(3);
        let xd = x * radial + 2.0 * 4e-4 * x * y - 3e-4 * (r2 + 2.0 * x * x);
        let yd = y * radial + 4e-4 * (r2 + 2.0 * y * y) + 2.0 * -3e-4 * x * y;
        let expect = [1500.0 * xd + 655.0 + 0.5, 1490.0 * yd + 480.0 + 0.5];
        let got = l.distort([1200.5, 900.5]);
        assert!((got[0] - expect[0]).abs() < 1e-9 && (got[1] - expect[1]).abs() < 1e-9);
        // a barrel pulls the corner in by several px
        assert!(got[0] < 1195.0 && got[1] < 897.0, "{got:?}");
    }

    #[test]
    fn the_jacobian_is_the_maps_derivative() {
        let l = lens();
        let p = [1100.3, 120.7];
        let j = l.jacobian(p);
        let h = 1e-4;
        for (axis, col) in [(0, [h, 0.0]), (1, [0.0, h])] {
            let a = l.distort([p[0] + col[0], p[1] + col[1]]);
            let b = l.distort([p[0] - col[0], p[1] - col[1]]);
            for row in 0..2 {
                let fd = (a[row] - b[row]) / (2.0 * h);
                assert!(
                    (fd - j[row][axis]).abs() < 1e-7,
                    "{row},{axis}: {fd} vs {j:?}"
                );
            }
        }
    }

    #[test]
    fn a_folding_lens_and_bad_values_are_refused_by_name() {
        let picture = (1300.0, 1000.0);
        assert_eq!(lens().check_picture(picture), Ok(()));
        // so strong a barrel that the map turns back before the corner
        let folded = Lens::radial(-0.9, 900.0, picture).check_picture(picture);
        let err = folded.unwrap_err().to_string();
        assert!(
            err.starts_with("lens.k1: ") && err.contains("fold"),
            "{err}"
        );
        let mut bad = lens();
        bad.fy = 0.0;
        assert_eq!(bad.validate().unwrap_err().key, "fy");
        bad = lens();
        bad.p2 = f64::NAN;
        assert_eq!(bad.check_picture(picture).unwrap_err().key, "p2");
    }

    proptest! {
        #[test]
        fn undistort_inverts_distort_over_the_picture(u in 0.0..1300.0f64, v in 0.0..1000.0f64) {
            let l = lens();
            let ideal = l.undistort([u, v]);
            let back = l.distort(ideal);
            prop_assert!((back[0] - u).abs() < 1e-9 && (back[1] - v).abs() < 1e-9);
            let again = l.undistort(l.distort([u, v]));
            prop_assert!((again[0] - u).abs() < 1e-9 && (again[1] - v).abs() < 1e-9);
        }
    }
}
