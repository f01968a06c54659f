//! The motion of a whole picture against another, by phase correlation: how far a camera
//! knocked between two pictures moved and turned everything in them.
//!
//! Tracking searches each grain `search_px` around where it was, then `rescue_px` for the
//! grains that search misses; a camera knocked by more than that moves every grain out of
//! both windows. Both pictures are reduced by block means to at most [`SIDE`] px a side,
//! their means removed and a Hann window applied, and the highest peak of the inverse
//! transform of their normalised cross-power spectrum is the common shift (Kuglin and Hines,
//! 1975), to a fraction of a reduced pixel by a parabola through the peak along each axis.
//! A turn weakens that peak (at 3 deg on the sample's 1168 px pictures it falls under
//! [`LEAST_PEAK`]), so the target is first turned back by each of [`TURNS`] trial turns
//! [`TURN_STEP_DEG`] apart about its middle; the highest peak's turn, refined by a parabola
//! through its neighbours' peaks, and the shift found there make the picture's rigid motion.

use super::{Tracker, fft_size, parabola};
use crate::track::Picture;
use crate::track::rigid::Rigid;
use rustfft::num_complex::Complex32;

/// The reduced pictures' longer side (px) at most.
const SIDE: usize = 256;

/// The height of the correlation peak (1 for a pure shift of the whole picture) below which
/// no shift is taken: the pictures share too little.
const LEAST_PEAK: f64 = 0.05;

/// Trial turns on each side of none (so 2 x TURNS + 1 in all).
const TURNS: i32 = 10;

/// The spacing of the trial turns (deg).
const TURN_STEP_DEG: f64 = 1.0;

/// How the target picture's content moved against the reference's (px, in (u, v); the turn in
/// (u right, v down), clockwise in the physical frame), and the height of the correlation
/// peak that says so (0 to 1).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PictureMotion {
    pub motion: Rigid,
    pub peak: f64,
}

/// The reduced reference's spectrum and the target's block means, to correlate at any turn.
struct Reduced {
    /// The reduction factor and the reduced size (w, h), in an n x n transform.
    f: usize,
    size: [usize; 2],
    n: usize,
    reference: Vec<Complex32>,
    target: Vec<f32>,
}

impl Tracker {
    /// The rigid motion of `target`'s content against `reference`'s (same size); None where
    /// no trial turn's correlation peak reaches `LEAST_PEAK` (no common motion).
    pub fn picture_motion(
        &mut self,
        reference: &Picture,
        target: &Picture,
    ) -> Option<PictureMotion> {
        let f = reference.width.max(reference.height).div_ceil(SIDE).max(1);
        let size = [reference.width / f, reference.height / f];
        let n = fft_size(size[0].max(size[1]));
        let mut windowed = vec![0.0f32; n * n];
        place_windowed(&block_means(reference, f, size), size, n, &mut windowed);
        let fft = self.fft2(n);
        let mut spectrum = vec![Complex32::default(); fft.spectrum_len()];
        fft.forward(&mut windowed, &mut spectrum);
        let reduced = Reduced {
            f,
            size,
            n,
            reference: spectrum,
            target: block_means(target, f, size),
        };
        let peaks: Vec<(f64, [f64; 3])> = (-TURNS..=TURNS)
            .filter_map(|k| {
                let turn = (f64::from(k) * TURN_STEP_DEG).to_radians();
                Some((turn, self.correlation_peak(&reduced, turn)?))
            })
            .collect();
        let best = (0..peaks.len()).max_by(|&a, &b| peaks[a].1[2].total_cmp(&peaks[b].1[2]))?;
        let (mut turn, mut peak) = peaks[best];
        if peak[2] < LEAST_PEAK {
            return None;
        }
        if (1..peaks.len() - 1).contains(&best) {
            let h = |i: usize| peaks[i].1[2];
            let refined =
                turn + parabola(h(best - 1), h(best), h(best + 1)) * TURN_STEP_DEG.to_radians();
            if let Some(p) = self.correlation_peak(&reduced, refined) {
                (turn, peak) = (refined, p);
            }
        }
        Some(PictureMotion {
            motion: full_size(&reduced, turn, [peak[0], peak[1]]),
            peak: peak[2],
        })
    }

    /// The shift (reduced px, u and v) and height of the highest correlation peak of the
    /// reference with the target turned back by `turn` (rad, in (u, v)) about its middle.
    fn correlation_peak(&mut self, r: &Reduced, turn: f64) -> Option<[f64; 3]> {
        let n = r.n;
        let mut windowed = vec![0.0f32; n * n];
        place_windowed(&turned(&r.target, r.size, turn), r.size, n, &mut windowed);
        let fft = self.fft2(n);
        let mut spectrum = vec![Complex32::default(); fft.spectrum_len()];
        fft.forward(&mut windowed, &mut spectrum);
        for (y, x) in spectrum.iter_mut().zip(&r.reference) {
            let c = x.conj() * *y;
            let m = c.norm();
            *y = if m > 1e-20 {
                c / m
            } else {
                Complex32::default()
            };
        }
        let mut out = vec![0.0f32; n * n];
        fft.inverse(&mut spectrum, &mut out);
        let (best, _) = out.iter().enumerate().max_by(|p, q| p.1.total_cmp(q.1))?;
        let (row, col) = (best / n, best % n);
        let at = |r: usize, c: usize| f64::from(out[(r % n) * n + c % n]);
        let signed = |i: usize| {
            if i > n / 2 {
                i as f64 - n as f64
            } else {
                i as f64
            }
        };
        let du = signed(col) + parabola(at(row, col + n - 1), at(row, col), at(row, col + 1));
        let dv = signed(row) + parabola(at(row + n - 1, col), at(row, col), at(row + 1, col));
        Some([du, dv, at(row, col) / (n * n) as f64])
    }
}

/// The rigid motion in the full pictures' px of the reduced target turned back by `turn`
/// about the reduced middle c and found there moved by `shift` against the reference: the
/// content at p goes to c + R(turn) (p + shift - c). A reduced px r is the block of full
/// px [r f, (r + 1) f), centred on f (r + 0.5) - 0.5.
fn full_size(r: &Reduced, turn: f64, shift: [f64; 2]) -> Rigid {
    let c = r.size.map(|m| 0.5 * m as f64);
    let full = |x: f64| r.f as f64 * (x + 0.5) - 0.5;
    Rigid {
        angle: turn,
        from: [full(c[0] - shift[0]), full(c[1] - shift[1])],
        to: [full(c[0]), full(c[1])],
    }
}

/// The picture's means over `f` x `f` blocks, `size` (w, h) of them, row-major.
fn block_means(picture: &Picture, f: usize, [w, h]: [usize; 2]) -> Vec<f32> {
    let mut out = vec![0.0f32; w * h];
    for r in 0..h {
        for c in 0..w {
            let mut sum = 0.0f32;
            for y in r * f..(r + 1) * f {
                let row = &picture.data[y * picture.width..][c * f..(c + 1) * f];
                sum += row.iter().sum::<f32>();
            }
            out[r * w + c] = sum / (f * f) as f32;
        }
    }
    out
}

/// The w x h `image` sampled (bilinear) where a turn by `turn` (rad, in (u, v)) about its
/// middle takes each pixel: the image turned back by it. Outside it, its mean.
fn turned(image: &[f32], [w, h]: [usize; 2], turn: f64) -> Vec<f32> {
    if turn == 0.0 {
        return image.to_vec();
    }
    let mean = image.iter().sum::<f32>() / image.len() as f32;
    let (sin, cos) = turn.sin_cos();
    let (cu, cv) = (0.5 * w as f64 - 0.5, 0.5 * h as f64 - 0.5);
    let at = |c: usize, r: usize| image[r * w + c];
    let mut out = vec![mean; w * h];
    for r in 0..h {
        for c in 0..w {
            let (x, y) = (c as f64 - cu, r as f64 - cv);
            let (u, v) = (cu + cos * x - sin * y, cv + sin * x + cos * y);
            if u < 0.0 || v < 0.0 || u >= (w - 1) as f64 || v >= (h - 1) as f64 {
                continue;
            }
            let (i, j) = (u as usize, v as usize);
            let (fu, fv) = ((u - i as f64) as f32, (v - j as f64) as f32);
            out[r * w + c] = (1.0 - fv) * ((1.0 - fu) * at(i, j) + fu * at(i + 1, j))
                + fv * ((1.0 - fu) * at(i, j + 1) + fu * at(i + 1, j + 1));
        }
    }
    out
}

/// `image` (w x h) with its mean removed and a Hann window applied, into the top left corner
/// of the n x n row-major `out` (the rest zero).
fn place_windowed(image: &[f32], [w, h]: [usize; 2], n: usize, out: &mut [f32]) {
    let mean = image.iter().sum::<f32>() / (w * h) as f32;
    let hann = |i: usize, m: usize| {
        let x = std::f32::consts::PI * (i as f32 + 0.5) / m as f32;
        x.sin().powi(2)
    };
    out.fill(0.0);
    for r in 0..h {
        for c in 0..w {
            out[r * n + c] = (image[r * w + c] - mean) * hann(r, h) * hann(c, w);
        }
    }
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
            let m = tracker.picture_motion(&a, &b).expect("a motion");
            for p in [[0.0, 0.0], [300.0, 225.0], [599.0, 449.0]] {
                let q = m.motion.apply(p);
                let (eu, ev) = (q[0] - p[0] - du as f64, q[1] - p[1] - dv as f64);
                assert!(
                    eu.abs() < 1.0 && ev.abs() < 1.0,
                    "({du}, {dv}) at {p:?}: {m:?}"
                );
            }
            assert!(m.peak > 0.2, "{m:?}");
        }
    }

    #[test]
    fn a_picture_turned_and_moved_is_found_within_a_pixel() {
        // the second picture: the first's field turned by 4 deg about (300, 225) and moved
        // (40, -25) px, sampled (bilinear) where that motion takes each pixel from
        let (w, h, m) = (600, 450, 120);
        let big = speckle(w + 2 * m, h + 2 * m, 7);
        let at = |x: f64, y: f64| {
            let (bx, by) = (x + m as f64, y + m as f64);
            let (i, j) = (bx as usize, by as usize);
            let (fx, fy) = ((bx - i as f64) as f32, (by - j as f64) as f32);
            let g = |a: usize, b: usize| big[b * (w + 2 * m) + a];
            (1.0 - fy) * ((1.0 - fx) * g(i, j) + fx * g(i + 1, j))
                + fy * ((1.0 - fx) * g(i, j + 1) + fx * g(i + 1, j + 1))
        };
        let truth = Rigid {
            angle: 4f64.to_radians(),
            from: [300.0, 225.0],
            to: [340.0, 200.0],
        };
        let back = Rigid {
            angle: -truth.angle,
            from: truth.to,
            to: truth.from,
        };
        let picture = |moved: bool| Picture {
            width: w,
            height: h,
            data: (0..h)
                .flat_map(|y| (0..w).map(move |x| [x as f64, y as f64]))
                .map(|p| {
                    let [x, y] = if moved { back.apply(p) } else { p };
                    at(x, y)
                })
                .collect(),
        };
        let mut tracker = Tracker::new(TrackParams::default());
        let found = tracker
            .picture_motion(&picture(false), &picture(true))
            .expect("a motion");
        assert!(
            (found.motion.angle - truth.angle).abs() < 0.3f64.to_radians(),
            "{found:?}"
        );
        for p in [[100.0, 100.0], [300.0, 225.0], [500.0, 350.0]] {
            let (a, b) = (found.motion.apply(p), truth.apply(p));
            assert!(
                (a[0] - b[0]).hypot(a[1] - b[1]) < 1.5,
                "at {p:?}: {found:?}"
            );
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
        assert_eq!(tracker.picture_motion(&a, &b), None);
    }
}
