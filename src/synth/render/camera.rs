//! The camera after the scene: optics (a separable Gaussian blur) and sensor noise (Gaussian,
//! then quantisation to the bit depth, seeded per picture).

use super::RenderOptions;
use super::speckle::mix;
use crate::io::image::Picture;
use rand::{Rng, SeedableRng};
use rand_distr::StandardNormal;
use rand_pcg::Pcg64;
use rayon::prelude::*;

/// Normalised Gaussian kernel of standard deviation `sigma`, half-width ceil(4 sigma).
fn gaussian_kernel(sigma: f64) -> Vec<f32> {
    let half = (4.0 * sigma).ceil() as isize;
    let k: Vec<f64> = (-half..=half)
        .map(|i| (-(i * i) as f64 / (2.0 * sigma * sigma)).exp())
        .collect();
    let sum: f64 = k.iter().sum();
    k.iter().map(|x| (x / sum) as f32).collect()
}

/// Separable Gaussian blur with clamped edges, in place, parallel over rows in both passes.
pub(super) fn gaussian_blur(pic: &mut Picture, sigma: f64) {
    let k = gaussian_kernel(sigma);
    let half = (k.len() / 2) as isize;
    let (w, h) = (pic.width, pic.height);
    let mut tmp = Picture::filled(w, h, 0.0);
    tmp.data.par_chunks_mut(w).enumerate().for_each(|(r, out)| {
        let src = pic.row(r);
        for (c, o) in out.iter_mut().enumerate() {
            *o = k
                .iter()
                .enumerate()
                .map(|(t, kt)| {
                    let cc = (c as isize + t as isize - half).clamp(0, w as isize - 1);
                    kt * src[cc as usize]
                })
                .sum();
        }
    });
    pic.data.par_chunks_mut(w).enumerate().for_each(|(r, o)| {
        o.fill(0.0);
        for (t, kt) in k.iter().enumerate() {
            let rr = (r as isize + t as isize - half).clamp(0, h as isize - 1);
            for (x, s) in o.iter_mut().zip(tmp.row(rr as usize)) {
                *x += kt * s;
            }
        }
    });
}

/// Add Gaussian camera noise (per-row deterministic streams) and quantise to the bit depth.
pub(super) fn add_noise_and_quantise(pic: &mut Picture, opts: &RenderOptions, picture_index: u64) {
    let sigma = (opts.noise_sigma / 255.0) as f32;
    let max = opts.bit_depth.max_code();
    let w = pic.width.max(1);
    let base = mix(opts.seed ^ mix(picture_index ^ 0x006e_6f69_7365));
    pic.data.par_chunks_mut(w).enumerate().for_each(|(r, row)| {
        let mut rng = Pcg64::seed_from_u64(mix(base ^ r as u64));
        for x in row {
            let n: f32 = if sigma > 0.0 {
                sigma * rng.sample::<f32, _>(StandardNormal)
            } else {
                0.0
            };
            *x = ((*x + n).clamp(0.0, 1.0) * max).round() / max;
        }
    });
}
