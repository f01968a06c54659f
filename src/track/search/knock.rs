//! The shift of a whole picture against another, by phase correlation: how far a camera
//! knocked between two pictures moved everything in them.
//!
//! Tracking searches each grain `search_px` around where it was, then `rescue_px` for the
//! grains that search misses; a camera knocked by more than that moves every grain out of
//! both windows. Both pictures are reduced by block means to at most [`SIDE`] px a side,
//! their means removed and a Hann window applied, and the highest peak of the inverse
//! transform of their normalised cross-power spectrum is the common shift (Kuglin and Hines,
//! 1975), to a fraction of a reduced pixel by a parabola through the peak along each axis.

use super::{Tracker, fft_size, parabola};
use crate::track::Picture;
use rustfft::num_complex::Complex32;

/// The reduced pictures' longer side (px) at most.
const SIDE: usize = 256;

/// The height of the correlation peak (1 for a pure shift of the whole picture) below which
/// no shift is taken: the pictures share too little.
const LEAST_PEAK: f64 = 0.05;

/// How far (px) the target picture's content moved against the reference's, and the height of
/// the correlation peak that says so (0 to 1).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PictureShift {
    pub du: f64,
    pub dv: f64,
    pub peak: f64,
}

impl Tracker {
    /// The shift of `target`'s content against `reference`'s (same size); None where the
    /// correlation peak is under `LEAST_PEAK` (no common shift).
    pub fn picture_shift(&mut self, reference: &Picture, target: &Picture) -> Option<PictureShift> {
        let f = reference.width.max(reference.height).div_ceil(SIDE).max(1);
        let (w, h) = (reference.width / f, reference.height / f);
        let n = fft_size(w.max(h));
        let fft = self.fft2(n);
        let len = fft.spectrum_len();
        let mut spectra = [reference, target].map(|picture| {
            let mut reduced = reduced(picture, f, [w, h], n);
            let mut spectrum = vec![Complex32::default(); len];
            fft.forward(&mut reduced, &mut spectrum);
            spectrum
        });
        let [a, b] = &mut spectra;
        for (x, y) in a.iter_mut().zip(b.iter()) {
            let c = x.conj() * y;
            let m = c.norm();
            *x = if m > 1e-20 {
                c / m
            } else {
                Complex32::default()
            };
        }
        let mut out = vec![0.0f32; n * n];
        fft.inverse(a, &mut out);
        let (best, _) = out.iter().enumerate().max_by(|p, q| p.1.total_cmp(q.1))?;
        let (row, col) = (best / n, best % n);
        let at = |r: usize, c: usize| f64::from(out[(r % n) * n + c % n]);
        let peak = at(row, col) / (n * n) as f64;
        if peak < LEAST_PEAK {
            return None;
        }
        let signed = |i: usize| {
            if i > n / 2 {
                i as f64 - n as f64
            } else {
                i as f64
            }
        };
        let du = signed(col) + parabola(at(row, col + n - 1), at(row, col), at(row, col + 1));
        let dv = signed(row) + parabola(at(row + n - 1, col), at(row, col), at(row + 1, col));
        Some(PictureShift {
            du: du * f as f64,
            dv: dv * f as f64,
            peak,
        })
    }
}

/// The picture reduced by means over `f` x `f` blocks to `size` (w, h), its mean removed and
/// a Hann window applied, in the top left corner of an n x n row-major buffer.
fn reduced(picture: &Picture, f: usize, [w, h]: [usize; 2], n: usize) -> Vec<f32> {
    let mut out = vec![0.0f32; n * n];
    for r in 0..h {
        for c in 0..w {
            let mut sum = 0.0f32;
            for y in r * f..(r + 1) * f {
                let row = &picture.data[y * picture.width..][c * f..(c + 1) * f];
                sum += row.iter().sum::<f32>();
            }
            out[r * n + c] = sum / (f * f) as f32;
        }
    }
    let mean = out.iter().sum::<f32>() / (w * h) as f32;
    let hann = |i: usize, m: usize| {
        let x = std::f32::consts::PI * (i as f32 + 0.5) / m as f32;
        x.sin().powi(2)
    };
    for r in 0..h {
        for c in 0..w {
            out[r * n + c] = (out[r * n + c] - mean) * hann(r, h) * hann(c, w);
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::track::TrackParams;
    use rand::{Rng, SeedableRng};
    use rand_pcg::Pcg64;

    /// A speckle picture: random blobs of a few px, bilinear on a coarse grid.
    fn speckle(w: usize, h: usize, seed: u64) -> Vec<f32> {
        let mut rng = Pcg64::seed_from_u64(seed);
        let (gw, gh) = (w / 4 + 2, h / 4 + 2);
        let grid: Vec<f32> = (0..gw * gh).map(|_| rng.random()).collect();
        let mut data = vec![0.0; w * h];
        for y in 0..h {
            for x in 0..w {
                let (gx, gy) = (x as f32 / 4.0, y as f32 / 4.0);
                let (i, j) = (gx as usize, gy as usize);
                let (fx, fy) = (gx - i as f32, gy - j as f32);
                let g = |a: usize, b: usize| grid[b * gw + a];
                data[y * w + x] = (1.0 - fy) * ((1.0 - fx) * g(i, j) + fx * g(i + 1, j))
                    + fy * ((1.0 - fx) * g(i, j + 1) + fx * g(i + 1, j + 1));
            }
        }
        data
    }

    /// Crops of one larger speckle field: the second moved by (du, dv) whole px.
    fn pair(du: isize, dv: isize) -> (Picture, Picture) {
        let (w, h, m) = (600, 450, 80);
        let big = speckle(w + 2 * m, h + 2 * m, 7);
        let crop = |ox: isize, oy: isize| Picture {
            width: w,
            height: h,
            data: (0..h)
                .flat_map(|y| (0..w).map(move |x| (x, y)))
                .map(|(x, y)| {
                    let (bx, by) = (x as isize + m as isize - ox, y as isize + m as isize - oy);
                    big[by as usize * (w + 2 * m) + bx as usize]
                })
                .collect(),
        };
        (crop(0, 0), crop(du, dv))
    }

    #[test]
    fn a_picture_moved_as_a_whole_is_found_within_a_pixel() {
        let mut tracker = Tracker::new(TrackParams::default());
        for (du, dv) in [(0, 0), (37, -12), (-61, 45), (5, 3)] {
            let (a, b) = pair(du, dv);
            let s = tracker.picture_shift(&a, &b).expect("a shift");
            assert!(
                (s.du - du as f64).abs() < 1.0 && (s.dv - dv as f64).abs() < 1.0,
                "({du}, {dv}): {s:?}"
            );
            assert!(s.peak > 0.2, "{s:?}");
        }
    }

    #[test]
    fn pictures_that_share_nothing_give_no_shift() {
        let mut tracker = Tracker::new(TrackParams::default());
        let a = Picture {
            width: 600,
            height: 450,
            data: speckle(600, 450, 1),
        };
        let b = Picture {
            data: speckle(600, 450, 2),
            ..a.clone()
        };
        assert_eq!(tracker.picture_shift(&a, &b), None);
    }
}
