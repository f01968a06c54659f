//! Cubic B-spline interpolation of a picture region, with the exact prefilter.
//!
//! Sub-pixel registration is only as good as its interpolation: a plain bicubic (Keys) kernel
//! or a B-spline without prefiltering smooths the picture and biases the displacement by a
//! few hundredths of a pixel, periodically in the sub-pixel phase. The interpolating cubic
//! B-spline (Unser 1999; Thevenaz, Blu & Unser 2000) first turns the samples into spline
//! coefficients with a recursive filter (pole z = sqrt(3) - 2, causal then anti-causal), so
//! that the spline passes through every sample and reproduces cubic polynomials exactly.
//!
//! Coefficients are computed on a tile around one grain, not on the whole picture: the
//! recursive filter's memory decays as |z|^n = 0.268^n, so a border of [`TILE_BORDER`] pixels
//! makes the tile's coefficients equal to the whole picture's to 1e-7. Outside the picture the
//! samples are mirrored (whole-sample symmetry), the boundary condition the filter assumes.
//!
//! Coordinates are the picture's array coordinates (x = u - 0.5, y = v - 0.5): sample (c, r)
//! sits at (c, r).

use super::Picture;

/// The cubic B-spline's prefilter pole.
const POLE: f64 = -0.267_949_192_431_122_7; // sqrt(3) - 2

/// Extra pixels around a tile's useful area, so that the truncated filter is exact to 1e-7.
pub const TILE_BORDER: usize = 14;

/// Spline coefficients of a rectangular picture region.
#[derive(Debug, Clone)]
pub struct SplineTile {
    x0: isize,
    y0: isize,
    width: usize,
    height: usize,
    coef: Vec<f32>,
}

/// Value and gradient (d/dx, d/dy) of the interpolated picture at a point.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Sample {
    pub value: f64,
    pub dx: f64,
    pub dy: f64,
}

impl SplineTile {
    /// Coefficients of the region whose array coordinates span [x_min, x_max] x [y_min, y_max]
    /// (a [`TILE_BORDER`] is added on every side), of the picture smoothed by a Gaussian of
    /// standard deviation `smoothing` px (0: none). The picture is mirrored beyond its edges.
    pub fn around(
        pic: &Picture,
        x_min: f64,
        x_max: f64,
        y_min: f64,
        y_max: f64,
        smoothing: f64,
    ) -> SplineTile {
        let b = TILE_BORDER as isize;
        let x0 = x_min.floor() as isize - b;
        let y0 = y_min.floor() as isize - b;
        let width = (x_max.ceil() as isize - x0 + b + 1).max(1) as usize;
        let height = (y_max.ceil() as isize - y0 + b + 1).max(1) as usize;
        let coef = region(pic, x0, y0, width, height, smoothing);
        let mut tile = SplineTile {
            x0,
            y0,
            width,
            height,
            coef,
        };
        tile.prefilter();
        tile
    }

    /// Whether the 4 x 4 support of the spline at (x, y) lies inside the tile.
    pub fn contains(&self, x: f64, y: f64) -> bool {
        let (i, j) = (
            (x.floor() as isize) - self.x0,
            (y.floor() as isize) - self.y0,
        );
        i >= 1 && j >= 1 && i + 2 < self.width as isize && j + 2 < self.height as isize
    }

    /// Interpolated value at (x, y); the point must be [`contains`](Self::contains)ed.
    pub fn value(&self, x: f64, y: f64) -> f64 {
        let (i, tx) = split(x - self.x0 as f64);
        let (j, ty) = split(y - self.y0 as f64);
        let wx = weights(tx);
        let wy = weights(ty);
        let mut acc = 0.0;
        for (m, wym) in wy.iter().enumerate() {
            let row = &self.coef[(j + m - 1) * self.width + i - 1..][..4];
            acc += wym * dot4(row, &wx);
        }
        acc
    }

    /// Interpolated value and gradient at (x, y); the point must be contained.
    pub fn sample(&self, x: f64, y: f64) -> Sample {
        let (i, tx) = split(x - self.x0 as f64);
        let (j, ty) = split(y - self.y0 as f64);
        let wx = weights(tx);
        let dwx = derivative_weights(tx);
        let wy = weights(ty);
        let dwy = derivative_weights(ty);
        let (mut value, mut dx, mut dy) = (0.0, 0.0, 0.0);
        for m in 0..4 {
            let row = &self.coef[(j + m - 1) * self.width + i - 1..][..4];
            let along = dot4(row, &wx);
            value += wy[m] * along;
            dy += dwy[m] * along;
            dx += wy[m] * dot4(row, &dwx);
        }
        Sample { value, dx, dy }
    }

    fn prefilter(&mut self) {
        let (w, h) = (self.width, self.height);
        for row in self.coef.chunks_exact_mut(w) {
            prefilter_line(row);
        }
        let mut column = vec![0.0f32; h];
        for c in 0..w {
            for (r, v) in column.iter_mut().enumerate() {
                *v = self.coef[r * w + c];
            }
            prefilter_line(&mut column);
            for (r, v) in column.iter().enumerate() {
                self.coef[r * w + c] = *v;
            }
        }
    }
}

/// The `width` x `height` pixels from (x0, y0), mirrored beyond the picture, smoothed by a
/// separable Gaussian of standard deviation `sigma` px (none if 0).
///
/// Smoothing both pictures a little (sigma about 0.8 px, far below the speckle size) is what
/// keeps camera noise from biasing the refinement: the variance of interpolated white noise
/// depends on the sub-pixel phase (it is lowest half-way between samples), which pulls an
/// unsmoothed match toward half-pixel positions by an amount growing with the noise
/// (Pan 2013, Gaussian prefiltering for DIC).
pub fn region(
    pic: &Picture,
    x0: isize,
    y0: isize,
    width: usize,
    height: usize,
    sigma: f64,
) -> Vec<f32> {
    let half = if sigma > 0.0 {
        (3.0 * sigma).ceil() as usize
    } else {
        0
    };
    let (w, h) = (width + 2 * half, height + 2 * half);
    let (ox, oy) = (x0 - half as isize, y0 - half as isize);
    let mut raw = Vec::with_capacity(w * h);
    for r in 0..h as isize {
        let row = mirror(oy + r, pic.height) * pic.width;
        for c in 0..w as isize {
            raw.push(pic.data[row + mirror(ox + c, pic.width)]);
        }
    }
    if half == 0 {
        return raw;
    }
    let kernel: Vec<f32> = {
        let k: Vec<f64> = (-(half as isize)..=half as isize)
            .map(|i| (-((i * i) as f64) / (2.0 * sigma * sigma)).exp())
            .collect();
        let sum: f64 = k.iter().sum();
        k.iter().map(|v| (v / sum) as f32).collect()
    };
    // Rows: w x h -> width x h; then columns: width x h -> width x height.
    let mut rows: Vec<f32> = Vec::with_capacity(width * h);
    for r in 0..h {
        let line = &raw[r * w..(r + 1) * w];
        for c in 0..width {
            rows.push(
                line[c..c + kernel.len()]
                    .iter()
                    .zip(&kernel)
                    .map(|(a, k)| a * k)
                    .sum(),
            );
        }
    }
    let mut out = vec![0.0f32; width * height];
    for (t, k) in kernel.iter().enumerate() {
        for r in 0..height {
            let src = &rows[(r + t) * width..(r + t + 1) * width];
            for (o, v) in out[r * width..(r + 1) * width].iter_mut().zip(src) {
                *o += k * v;
            }
        }
    }
    out
}

/// Index of a mirrored (whole-sample symmetric) sample: -1 -> 1, n -> n - 2.
fn mirror(i: isize, n: usize) -> usize {
    if n == 1 {
        return 0;
    }
    let period = 2 * (n as isize - 1);
    let k = i.rem_euclid(period);
    (if k < n as isize { k } else { period - k }) as usize
}

/// Integer and fractional parts of a local coordinate, which is >= 1 for contained points
/// (so truncation is floor).
fn split(x: f64) -> (usize, f64) {
    let i = x as usize;
    (i, x - i as f64)
}

fn dot4(row: &[f32], w: &[f64; 4]) -> f64 {
    row[0] as f64 * w[0] + row[1] as f64 * w[1] + row[2] as f64 * w[2] + row[3] as f64 * w[3]
}

/// Cubic B-spline weights of the samples at floor(x) - 1 .. floor(x) + 2, t = frac(x).
pub fn weights(t: f64) -> [f64; 4] {
    let s = 1.0 - t;
    let t2 = t * t;
    let t3 = t2 * t;
    [
        s * s * s / 6.0,
        (3.0 * t3 - 6.0 * t2 + 4.0) / 6.0,
        (-3.0 * t3 + 3.0 * t2 + 3.0 * t + 1.0) / 6.0,
        t3 / 6.0,
    ]
}

/// Derivatives of [`weights`] with respect to t.
pub fn derivative_weights(t: f64) -> [f64; 4] {
    let s = 1.0 - t;
    let t2 = t * t;
    [
        -0.5 * s * s,
        1.5 * t2 - 2.0 * t,
        -1.5 * t2 + t + 0.5,
        0.5 * t2,
    ]
}

/// In-place conversion of samples to cubic B-spline coefficients, mirror boundaries.
pub fn prefilter_line(line: &mut [f32]) {
    let n = line.len();
    if n < 2 {
        return;
    }
    let z = POLE;
    let gain = (1.0 - z) * (1.0 - 1.0 / z);
    let mut c: Vec<f64> = line.iter().map(|&v| v as f64 * gain).collect();
    // Causal initialisation: sum of the mirrored past, truncated where z^k < 1e-9.
    let horizon = ((1e-9f64).ln() / z.abs().ln()).ceil() as usize;
    let mut sum = 0.0;
    let mut zk = 1.0;
    for k in 0..horizon.min(2 * n - 2) {
        sum += zk * c[mirror(k as isize, n)];
        zk *= z;
    }
    c[0] = sum;
    for k in 1..n {
        c[k] += z * c[k - 1];
    }
    c[n - 1] = (z / (z * z - 1.0)) * (z * c[n - 2] + c[n - 1]);
    for k in (0..n - 1).rev() {
        c[k] = z * (c[k + 1] - c[k]);
    }
    for (dst, src) in line.iter_mut().zip(c) {
        *dst = src as f32;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn picture(width: usize, height: usize, f: impl Fn(f64, f64) -> f64) -> Picture {
        let mut pixels = Vec::with_capacity(width * height);
        for r in 0..height {
            for c in 0..width {
                pixels.push(f(c as f64, r as f64) as f32);
            }
        }
        Picture {
            width,
            height,
            data: pixels,
        }
    }

    #[test]
    fn mirror_indices() {
        let got: Vec<usize> = (-3..8).map(|i| mirror(i, 5)).collect();
        assert_eq!(got, vec![3, 2, 1, 0, 1, 2, 3, 4, 3, 2, 1]);
    }

    proptest! {
        #[test]
        fn spline_passes_through_every_sample(seed in 0u64..1000) {
            let pic = picture(40, 30, |x, y| {
                let h = ((x * 12.9898 + y * 78.233 + seed as f64).sin() * 43758.5453).fract();
                h.abs()
            });
            let tile = SplineTile::around(&pic, 5.0, 30.0, 4.0, 25.0, 0.0);
            for r in 4..=25 {
                for c in 5..=30 {
                    let v = tile.value(c as f64, r as f64);
                    prop_assert!((v - pic.data[r * 40 + c] as f64).abs() < 2e-6);
                }
            }
        }

        #[test]
        fn spline_reproduces_cubic_polynomials(x in 20.0f64..40.0, y in 20.0f64..40.0) {
            // Far from the tile's edges the mirror boundary no longer matters.
            let f = |x: f64, y: f64| 0.5 + 1e-3 * (x - 30.0) - 2e-4 * (y - 30.0).powi(2)
                + 3e-6 * (x - 30.0).powi(3) + 1e-6 * (x - 30.0) * (y - 30.0).powi(2);
            let pic = picture(60, 60, f);
            let tile = SplineTile::around(&pic, 15.0, 45.0, 15.0, 45.0, 0.0);
            let s = tile.sample(x, y);
            prop_assert!((s.value - f(x, y)).abs() < 1e-5, "{} vs {}", s.value, f(x, y));
            let h = 1e-4;
            let gx = (f(x + h, y) - f(x - h, y)) / (2.0 * h);
            let gy = (f(x, y + h) - f(x, y - h)) / (2.0 * h);
            prop_assert!((s.dx - gx).abs() < 1e-5 && (s.dy - gy).abs() < 1e-5);
        }
    }

    #[test]
    fn tile_equals_whole_picture_spline() {
        let pic = picture(80, 70, |x, y| {
            ((x * 0.7).sin() * (y * 0.45).cos() + 1.0) * 0.5
        });
        let whole = SplineTile::around(&pic, 0.0, 79.0, 0.0, 69.0, 0.8);
        let tile = SplineTile::around(&pic, 30.0, 45.0, 25.0, 40.0, 0.8);
        for k in 0..50 {
            let x = 30.0 + 15.0 * (k as f64 * 0.37).fract();
            let y = 25.0 + 15.0 * (k as f64 * 0.61).fract();
            assert!((whole.value(x, y) - tile.value(x, y)).abs() < 1e-6);
        }
    }

    #[test]
    fn smoothing_keeps_constants_and_averages_noise() {
        let pic = picture(50, 50, |x, y| {
            if (x as usize + y as usize).is_multiple_of(2) {
                1.0
            } else {
                0.0
            }
        });
        let flat = region(&Picture::filled(20, 20, 0.25), -3, -3, 26, 26, 0.8);
        assert!(flat.iter().all(|v| (v - 0.25).abs() < 1e-6));
        let smooth = region(&pic, 10, 10, 20, 20, 0.8);
        assert!(smooth.iter().all(|v| (v - 0.5).abs() < 0.1));
        let raw = region(&pic, 10, 10, 3, 1, 0.0);
        assert_eq!(raw, vec![1.0, 0.0, 1.0]);
    }

    #[test]
    fn weights_sum_to_one_and_derivatives_to_zero() {
        for k in 0..=10 {
            let t = k as f64 / 10.0;
            assert!((weights(t).iter().sum::<f64>() - 1.0).abs() < 1e-15);
            assert!(derivative_weights(t).iter().sum::<f64>().abs() < 1e-15);
        }
    }
}
