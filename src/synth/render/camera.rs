//! The camera after the scene: lighting (vignetting, a gradient across the picture, exposure
//! flicker), optics (a separable Gaussian blur) and sensor noise (Gaussian, then quantisation to
//! the bit depth, seeded per picture).

use super::RenderOptions;
use super::speckle::mix;
use crate::io::image::Picture;
use rand::{Rng, SeedableRng};
use rand_distr::StandardNormal;
use rand_pcg::Pcg64;
use rayon::prelude::*;

/// This picture's exposure: 1 + `exposure_jitter` x a standard normal drawn from the seed and
/// the picture index (clamped to 0.5..1.5), or exactly 1 without jitter.
fn exposure(opts: &RenderOptions, picture_index: u64) -> f64 {
    if opts.exposure_jitter == 0.0 {
        return 1.0;
    }
    let mut rng = Pcg64::seed_from_u64(mix(opts.seed ^ mix(picture_index ^ 0x006c_6967_6874)));
    let z: f64 = rng.sample(StandardNormal);
    (1.0 + opts.exposure_jitter * z).clamp(0.5, 1.5)
}

/// Multiply the scene by its lighting: the exposure, the vignetting (quadratic in the distance
/// from the picture centre, `vignetting` lost at the corners) and the gradient (`light_gradient`
/// lost from the left edge to the right). Leaves the picture untouched when all three are off.
pub(super) fn illuminate(pic: &mut Picture, opts: &RenderOptions, picture_index: u64) {
    let gain = exposure(opts, picture_index);
    if gain == 1.0 && opts.vignetting == 0.0 && opts.light_gradient == 0.0 {
        return;
    }
    let size = (pic.width as f64, pic.height as f64);
    pic.data
        .par_chunks_mut(pic.width.max(1))
        .enumerate()
        .for_each(|(r, row)| {
            let v = r as f64 + 0.5;
            for (c, x) in row.iter_mut().enumerate() {
                let light = gain * opts.light_at(c as f64 + 0.5, v, size);
                *x = (*x as f64 * light) as f32;
            }
        });
}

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
