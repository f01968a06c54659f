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
    /// (floor(x) - x0 in [1, width - 3], x0 an integer: compared without the floor.)
    #[inline]
    pub fn contains(&self, x: f64, y: f64) -> bool {
        let (lx, ly) = (x - self.x0 as f64, y - self.y0 as f64);
        lx >= 1.0 && ly >= 1.0 && lx < (self.width as f64 - 2.0) && ly < (self.height as f64 - 2.0)
    }

    /// The 4 x 4 coefficients under the spline at local integer position (i, j), row by row.
    #[inline]
    fn block(&self, i: usize, j: usize) -> [&[f32; 4]; 4] {
        let w = self.width;
        let base = (j - 1) * w + i - 1;
        let rows = &self.coef[base..base + 3 * w + 4];
        std::array::from_fn(|m| rows[m * w..m * w + 4].try_into().expect("a slice of four"))
    }

    /// Interpolated value at (x, y); the point must be [`contains`](Self::contains)ed.
    #[inline]
    pub fn value(&self, x: f64, y: f64) -> f64 {
        let (i, tx) = split(x - self.x0 as f64);
        let (j, ty) = split(y - self.y0 as f64);
        let column = combine_rows(self.block(i, j), &weights(ty));
        dot4(&column, &weights(tx))
    }

    /// Interpolated value and gradient at (x, y); the point must be contained.
    #[inline]
    pub fn sample(&self, x: f64, y: f64) -> Sample {
        let (i, tx) = split(x - self.x0 as f64);
        let (j, ty) = split(y - self.y0 as f64);
        let rows = self.block(i, j);
        let column = combine_rows(rows, &weights(ty));
        let d_column = combine_rows(rows, &derivative_weights(ty));
        let wx = weights(tx);
        Sample {
            value: dot4(&column, &wx),
            dx: dot4(&column, &derivative_weights(tx)),
            dy: dot4(&d_column, &wx),
        }
    }

    /// Rows, then columns, in f64; the column pass runs along the rows (every column at
    /// once), so it reads the tile in memory order.
    fn prefilter(&mut self) {
        let (w, h) = (self.width, self.height);
        let mut c: Vec<f64> = self.coef.iter().map(|&v| v as f64).collect();
        for row in c.chunks_exact_mut(w) {
            prefilter_f64(row);
        }
        prefilter_columns(&mut c, w, h);
        for (dst, src) in self.coef.iter_mut().zip(&c) {
            *dst = *src as f32;
        }
    }
}

/// [`prefilter_f64`] down every column of a `w` x `h` row-major array, all columns at once.
fn prefilter_columns(c: &mut [f64], w: usize, h: usize) {
    if h < 2 {
        return;
    }
    let z = POLE;
    let gain = (1.0 - z) * (1.0 - 1.0 / z);
    c.iter_mut().for_each(|v| *v *= gain);
    let mut init = vec![0.0f64; w];
    let mut zk = 1.0;
    for k in 0..horizon().min(2 * h - 2) {
        let r = mirror(k as isize, h);
        for (s, v) in init.iter_mut().zip(&c[r * w..(r + 1) * w]) {
            *s += zk * v;
        }
        zk *= z;
    }
    c[..w].copy_from_slice(&init);
    for r in 1..h {
        let (done, rest) = c.split_at_mut(r * w);
        for (v, p) in rest[..w].iter_mut().zip(&done[(r - 1) * w..]) {
            *v += z * p;
        }
    }
    let (head, last) = c.split_at_mut((h - 1) * w);
    for (v, p) in last.iter_mut().zip(&head[(h - 2) * w..]) {
        *v = (z / (z * z - 1.0)) * (z * p + *v);
    }
    for r in (0..h - 1).rev() {
        let (head, tail) = c.split_at_mut((r + 1) * w);
        for (v, n) in head[r * w..].iter_mut().zip(&tail[..w]) {
            *v = z * (n - *v);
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
    let mut raw = vec![0.0f32; w * h];
    let inside = ox >= 0 && ox as usize + w <= pic.width;
    for (r, dst) in raw.chunks_exact_mut(w).enumerate() {
        let src = &pic.data[mirror(oy + r as isize, pic.height) * pic.width..][..pic.width];
        if inside {
            dst.copy_from_slice(&src[ox as usize..ox as usize + w]);
        } else {
            for (c, d) in dst.iter_mut().enumerate() {
                *d = src[mirror(ox + c as isize, pic.width)];
            }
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
    // Rows: w x h -> width x h; then columns: width x h -> width x height; tap by tap, so
    // that the inner loops run along memory.
    let mut rows = vec![0.0f32; width * h];
    for (line, out) in raw.chunks_exact(w).zip(rows.chunks_exact_mut(width)) {
        for (t, k) in kernel.iter().enumerate() {
            for (o, v) in out.iter_mut().zip(&line[t..t + width]) {
                *o += k * v;
            }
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

/// The four rows weighted by `w` and summed, lane by lane (in f32: four-wide SIMD; the
/// rounding, about 1e-7 of the gray range, is far below the camera noise).
#[inline]
fn combine_rows(rows: [&[f32; 4]; 4], w: &[f64; 4]) -> [f32; 4] {
    let w = w.map(|v| v as f32);
    std::array::from_fn(|k| {
        w[0] * rows[0][k] + w[1] * rows[1][k] + w[2] * rows[2][k] + w[3] * rows[3][k]
    })
}

#[inline]
fn dot4(row: &[f32; 4], w: &[f64; 4]) -> f64 {
    row[0] as f64 * w[0] + row[1] as f64 * w[1] + row[2] as f64 * w[2] + row[3] as f64 * w[3]
}

/// Cubic B-spline weights of the samples at floor(x) - 1 .. floor(x) + 2, t = frac(x).
#[inline]
pub fn weights(t: f64) -> [f64; 4] {
    const SIXTH: f64 = 1.0 / 6.0;
    let s = 1.0 - t;
    let t2 = t * t;
    let t3 = t2 * t;
    [
        s * s * s * SIXTH,
        (0.5 * t3 - t2) + 4.0 * SIXTH,
        (-0.5 * t3 + 0.5 * (t2 + t)) + SIXTH,
        t3 * SIXTH,
    ]
}

/// Derivatives of [`weights`] with respect to t.
#[inline]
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

/// Terms of the causal initial sum: where |z|^k < 1e-9.
fn horizon() -> usize {
    ((1e-9f64).ln() / POLE.abs().ln()).ceil() as usize
}

/// In-place conversion of samples to cubic B-spline coefficients, mirror boundaries.
pub fn prefilter_line(line: &mut [f32]) {
    let mut c: Vec<f64> = line.iter().map(|&v| v as f64).collect();
    prefilter_f64(&mut c);
    for (dst, src) in line.iter_mut().zip(c) {
        *dst = src as f32;
    }
}

/// [`prefilter_line`] on f64 samples.
fn prefilter_f64(c: &mut [f64]) {
    let n = c.len();
    if n < 2 {
        return;
    }
    let z = POLE;
    let gain = (1.0 - z) * (1.0 - 1.0 / z);
    c.iter_mut().for_each(|v| *v *= gain);
    // Causal initialisation: sum of the mirrored past, truncated where z^k < 1e-9.
    let mut sum = 0.0;
    let mut zk = 1.0;
    for k in 0..horizon().min(2 * n - 2) {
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
