//! The rotation of a grain between two pictures: first from the Fourier magnitudes (which a
//! translation does not change) resampled in polar coordinates, then about the matched
//! centres from polar resamplings of both pictures; both are 1D FFT correlations along the
//! angle.

use super::fft::fft_size;
use super::{Tracker, block_at, peaks};
use crate::track::Picture;
use crate::track::interp::SplineTile;
use crate::track::pattern::Pattern;
use rustfft::num_complex::Complex32;
use std::f64::consts::PI;

/// Angular bins of the Fourier-magnitude polar grid over [0, pi).
const SPECTRUM_ANGLES: usize = 288;
/// Ring spacing (px) of the polar resampling about the matched centres.
const POLAR_RING_STEP: f64 = 2.0;

impl Tracker {
    /// Rotation hypotheses from the Fourier magnitudes of the grain in both pictures, each in
    /// (predicted - pi/2, predicted + pi/2], best first.
    pub(super) fn spectral_angles(
        &mut self,
        reference: &Picture,
        target: &Picture,
        pattern: &Pattern,
        c1: [f64; 2],
        predicted: f64,
        count: usize,
    ) -> Vec<f64> {
        let f = self.decimation(pattern.radius);
        let cells = pattern.radius / f as f64;
        let n = fft_size(2 * cells.ceil() as usize + 2);
        let a = self.log_spectrum_polar(
            n,
            |x, y| block_at(reference, x, y, f),
            pattern.centre,
            cells,
            f as f64,
        );
        let b = self.log_spectrum_polar(n, |x, y| block_at(target, x, y, f), c1, cells, f as f64);
        let corr = self.angular_correlation(&a, &b, SPECTRUM_ANGLES);
        let bin = PI / SPECTRUM_ANGLES as f64;
        peaks(&corr, count)
            .into_iter()
            .map(|(k, _)| {
                let theta = -k * bin;
                theta - PI * ((theta - predicted) / PI).round()
            })
            .collect()
    }

    /// Log Fourier magnitude of the windowed grain about `centre`, sampled every `step` px
    /// (`radius` in samples), on polar rings (each ring's mean removed):
    /// `rings x SPECTRUM_ANGLES` values.
    fn log_spectrum_polar(
        &mut self,
        n: usize,
        sample: impl Fn(f64, f64) -> f64,
        centre: [f64; 2],
        radius: f64,
        step: f64,
    ) -> Vec<f64> {
        let mut img = vec![0.0f32; n * n];
        let half = n as f64 / 2.0;
        let r2 = radius * radius;
        let (mut sw, mut swv) = (0.0, 0.0);
        let mut weights = vec![0.0f64; n * n];
        for r in 0..n {
            for c in 0..n {
                let d = [c as f64 - half, r as f64 - half];
                let rho2 = (d[0] * d[0] + d[1] * d[1]) / r2;
                if rho2 >= 1.0 {
                    continue;
                }
                // A smooth window (1 - r^2)^2: no leakage from a hard rim, no trigonometry.
                let w = (1.0 - rho2) * (1.0 - rho2);
                let v = sample(centre[0] + step * d[0] - 0.5, centre[1] + step * d[1] - 0.5);
                img[r * n + c] = v as f32;
                weights[r * n + c] = w;
                sw += w;
                swv += w * v;
            }
        }
        let mean = swv / sw.max(1e-300);
        for (v, &w) in img.iter_mut().zip(&weights) {
            *v = if w > 0.0 {
                ((*v as f64 - mean) * w) as f32
            } else {
                0.0
            };
        }
        let fft = self.fft2(n);
        let mut spec = vec![Complex32::default(); fft.spectrum_len()];
        fft.forward(&mut img, &mut spec);
        let nc = n / 2 + 1;
        let log_mag: Vec<f64> = spec
            .iter()
            .map(|c| (c.norm() as f64 + 1e-12).ln())
            .collect();
        let mag = |kx: usize, ky: usize| log_mag[kx * n + ky];
        let rings: Vec<f64> = (3..=n / 4).map(|k| k as f64).collect();
        let mut out = Vec::with_capacity(rings.len() * SPECTRUM_ANGLES);
        for &k in &rings {
            let start = out.len();
            for a in 0..SPECTRUM_ANGLES {
                let phi = PI * a as f64 / SPECTRUM_ANGLES as f64;
                let (mut fx, mut fy) = (k * phi.cos(), k * phi.sin());
                if fx < 0.0 {
                    fx = -fx;
                    fy = -fy;
                }
                let ix = (fx.floor() as usize).min(nc - 2);
                let tx = fx - ix as f64;
                let fyf = fy.floor();
                let ty = fy - fyf;
                let iy0 = (fyf as isize).rem_euclid(n as isize) as usize;
                let iy1 = (iy0 + 1) % n;
                let v = (1.0 - tx) * ((1.0 - ty) * mag(ix, iy0) + ty * mag(ix, iy1))
                    + tx * ((1.0 - ty) * mag(ix + 1, iy0) + ty * mag(ix + 1, iy1));
                out.push(v);
            }
            remove_mean(&mut out[start..]);
        }
        out
    }

    /// The rotation (rad) about the matched centres, from polar resamplings of the annulus
    /// 0.25..1 pattern radius in both pictures; the peak nearest `near` within +-0.3 rad.
    pub(super) fn polar_angle(
        &mut self,
        ref_tile: &SplineTile,
        tile: &SplineTile,
        pattern: &Pattern,
        t: [f64; 2],
        near: f64,
    ) -> f64 {
        let centre = [pattern.centre[0] + t[0], pattern.centre[1] + t[1]];
        let angles = fft_size((PI * pattern.radius).ceil() as usize);
        let r_in = 0.25 * pattern.radius;
        let r_out = pattern.radius - 1.0;
        let a = polar_grid(ref_tile, pattern.centre, r_in, r_out, angles);
        let b = polar_grid(tile, centre, r_in, r_out, angles);
        let corr = self.angular_correlation(&a, &b, angles);
        let bin = 2.0 * PI / angles as f64;
        let wrapped = |k: f64| {
            let theta = -k * bin;
            theta - 2.0 * PI * ((theta - near) / (2.0 * PI)).round()
        };
        peaks(&corr, 8)
            .into_iter()
            .map(|(k, _)| wrapped(k))
            .find(|theta| (theta - near).abs() <= 0.3)
            .unwrap_or(near)
    }

    /// Cyclic cross-correlation along the angle, summed over rings, normalised to [-1, 1]:
    /// c(k) = sum_r sum_j a_r(j) b_r(j + k).
    fn angular_correlation(&mut self, a: &[f64], b: &[f64], angles: usize) -> Vec<f64> {
        let fwd = self.complex.plan_fft_forward(angles);
        let inv = self.complex.plan_fft_inverse(angles);
        let mut acc = vec![Complex32::default(); angles];
        let mut ra = vec![Complex32::default(); angles];
        let mut rb = vec![Complex32::default(); angles];
        for (ring_a, ring_b) in a.chunks_exact(angles).zip(b.chunks_exact(angles)) {
            for j in 0..angles {
                ra[j] = Complex32::new(ring_a[j] as f32, 0.0);
                rb[j] = Complex32::new(ring_b[j] as f32, 0.0);
            }
            fwd.process(&mut ra);
            fwd.process(&mut rb);
            for j in 0..angles {
                acc[j] += ra[j].conj() * rb[j];
            }
        }
        inv.process(&mut acc);
        let norm =
            (a.iter().map(|v| v * v).sum::<f64>() * b.iter().map(|v| v * v).sum::<f64>()).sqrt();
        acc.iter()
            .map(|c| c.re as f64 / (angles as f64 * norm.max(1e-300)))
            .collect()
    }
}

/// Polar resampling about `centre` (u, v): rings every [`POLAR_RING_STEP`] px from r_in to r_out, `angles`
/// samples each over [0, 2 pi) (angle measured from +u toward +v), ring means removed.
fn polar_grid(
    tile: &SplineTile,
    centre: [f64; 2],
    r_in: f64,
    r_out: f64,
    angles: usize,
) -> Vec<f64> {
    let rings = ((r_out - r_in) / POLAR_RING_STEP).floor() as usize + 1;
    let trig: Vec<(f64, f64)> = (0..angles)
        .map(|a| (2.0 * PI * a as f64 / angles as f64).sin_cos())
        .collect();
    let mut out = Vec::with_capacity(rings * angles);
    for ring in 0..rings {
        let r = r_in + POLAR_RING_STEP * ring as f64;
        let start = out.len();
        for &(s, c) in &trig {
            let (x, y) = (centre[0] + r * c - 0.5, centre[1] + r * s - 0.5);
            out.push(if tile.contains(x, y) {
                tile.value(x, y)
            } else {
                0.0
            });
        }
        remove_mean(&mut out[start..]);
    }
    out
}

fn remove_mean(v: &mut [f64]) {
    let mean = v.iter().sum::<f64>() / v.len().max(1) as f64;
    v.iter_mut().for_each(|x| *x -= mean);
}
