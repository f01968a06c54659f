//! The translation of a grain's pattern, pre-rotated, over the search window: masked ZNCC
//! (Padfield, IEEE TIP 2012) at every shift from three FFT cross-correlations, on cells of
//! f x f pixels for wide patterns.

use super::fft::fft_size;
use super::{Coarse, Prediction, Tracker, block_mean, parabola};
use crate::track::Picture;
use crate::track::interp::SplineTile;
use crate::track::pattern::{Pattern, taper_weight};
use rustfft::num_complex::Complex32;

impl Tracker {
    /// Masked ZNCC of the pattern rotated by `theta` over the window of half-width
    /// `half_window` about the predicted centre; the best admissible shift.
    #[allow(clippy::too_many_arguments)]
    pub(super) fn translation(
        &mut self,
        ref_tile: &SplineTile,
        target: &Picture,
        pattern: &Pattern,
        prediction: Prediction,
        theta: f64,
        half_window: usize,
        exclude: &dyn Fn(f64, f64) -> bool,
    ) -> Option<Coarse> {
        // Large patterns are searched on f x f block means: a cell is f pixels.
        let grid = Cells::new(
            pattern,
            prediction,
            half_window,
            self.decimation(pattern.radius),
        );
        let template = grid.template(ref_tile, pattern, theta, self.params.taper)?;
        let (window, squares) = grid.window(target);
        let map = self.zncc_map(&grid, template, window, squares);
        let shifts = grid.shifts();
        // Shift s puts the grain's centre at c1 + (s - m).
        let (f, m) = (grid.f, grid.m);
        let offset = |sx: usize, sy: usize| {
            [
                prediction.du + (f * sx) as f64 - (f * m) as f64,
                prediction.dv + (f * sy) as f64 - (f * m) as f64,
            ]
        };
        let mut best: Option<(usize, usize, f64)> = None;
        for sy in 0..shifts {
            for sx in 0..shifts {
                let z = map[sy * shifts + sx];
                if z.is_finite() && best.is_none_or(|b| z > b.2) {
                    let d = offset(sx, sy);
                    if !exclude(d[0], d[1]) {
                        best = Some((sx, sy, z));
                    }
                }
            }
        }
        let (sx, sy, z) = best?;
        let at = |x: usize, y: usize| map[y * shifts + x];
        let ex = if sx > 0 && sx + 1 < shifts {
            parabola(at(sx - 1, sy), z, at(sx + 1, sy))
        } else {
            0.0
        };
        let ey = if sy > 0 && sy + 1 < shifts {
            parabola(at(sx, sy - 1), z, at(sx, sy + 1))
        } else {
            0.0
        };
        let d = offset(sx, sy);
        Some(Coarse {
            t: [d[0] + f as f64 * ex, d[1] + f as f64 * ey],
            theta,
            zncc: z,
        })
    }

    /// The masked ZNCC of the template at every shift of the window (row-major, shifts x
    /// shifts; -inf where the window is flat), by FFT cross-correlations of the mask and the
    /// template with the window and its squares.
    fn zncc_map(
        &mut self,
        grid: &Cells,
        template: Template,
        mut window: Vec<f32>,
        mut squares: Vec<f32>,
    ) -> Vec<f64> {
        let n = grid.n;
        let Template {
            mut values,
            mut mask,
            sw,
            var_t,
        } = template;
        let fft = self.fft2(n);
        let len = fft.spectrum_len();
        let mut spec_mask = vec![Complex32::default(); len];
        let mut spec_tpl = vec![Complex32::default(); len];
        let mut spec_f = vec![Complex32::default(); len];
        let mut spec_ff = vec![Complex32::default(); len];
        fft.forward(&mut mask, &mut spec_mask);
        fft.forward(&mut values, &mut spec_tpl);
        fft.forward(&mut window, &mut spec_f);
        fft.forward(&mut squares, &mut spec_ff);
        let mut sum_f = vec![0.0f32; n * n];
        let mut sum_ff = vec![0.0f32; n * n];
        let mut sum_ft = vec![0.0f32; n * n];
        let mut work = vec![Complex32::default(); len];
        for (dst, (a, b)) in [
            (&mut sum_f, (&spec_mask, &spec_f)),
            (&mut sum_ff, (&spec_mask, &spec_ff)),
            (&mut sum_ft, (&spec_tpl, &spec_f)),
        ] {
            for ((w, x), y) in work.iter_mut().zip(a.iter()).zip(b.iter()) {
                *w = x.conj() * y;
            }
            fft.inverse(&mut work, dst);
        }
        let norm = 1.0 / (n * n) as f64;
        let shifts = grid.shifts();
        let mut map = vec![f64::NEG_INFINITY; shifts * shifts];
        for sy in 0..shifts {
            for sx in 0..shifts {
                let k = sy * n + sx;
                let sf = sum_f[k] as f64 * norm;
                let var_f = sum_ff[k] as f64 * norm - sf * sf / sw;
                let cov = sum_ft[k] as f64 * norm;
                let den = (var_t * var_f).sqrt();
                if den > 0.0 {
                    map[sy * shifts + sx] = cov / den;
                }
            }
        }
        map
    }
}

/// The cells of one translation search: cells of f x f pixels, the pattern p = 2h + 1 cells
/// wide about the predicted centre c1 (anchored at the pixel g holding it), padded to an FFT
/// size n with m cells of search margin on each side.
struct Cells {
    f: usize,
    h: usize,
    n: usize,
    m: usize,
    g: [isize; 2],
    c1: [f64; 2],
}

/// The reference rotated onto the cells: tapered weights (mask), the weighted values with
/// their weighted mean removed, the weights' sum and the template's weighted variance.
struct Template {
    values: Vec<f32>,
    mask: Vec<f32>,
    sw: f64,
    var_t: f64,
}

impl Cells {
    fn new(pattern: &Pattern, prediction: Prediction, half_window: usize, f: usize) -> Cells {
        let c0 = pattern.centre;
        let c1 = [c0[0] + prediction.du, c0[1] + prediction.dv];
        let h = (pattern.radius / f as f64).ceil() as usize + 1;
        let p = 2 * h + 1;
        let n = fft_size(p + 2 * half_window.div_ceil(f));
        Cells {
            f,
            h,
            n,
            m: (n - p) / 2,
            g: [c1[0].floor() as isize, c1[1].floor() as isize],
            c1,
        }
    }

    /// The pattern's width in cells.
    fn p(&self) -> usize {
        2 * self.h + 1
    }

    /// Shifts searched along each axis.
    fn shifts(&self) -> usize {
        self.n - self.p() + 1
    }

    /// The template: the reference as it would look rotated by theta, on the target's cells;
    /// None when no weighted cell falls on the reference tile.
    fn template(
        &self,
        ref_tile: &SplineTile,
        pattern: &Pattern,
        theta: f64,
        taper: f64,
    ) -> Option<Template> {
        let (n, p, h, fi) = (self.n, self.p(), self.h, self.f as isize);
        let (c0, c1, g) = (pattern.centre, self.c1, self.g);
        let mut values = vec![0.0f32; n * n];
        let mut mask = vec![0.0f32; n * n];
        let (s, c) = theta.sin_cos();
        let (mut sw, mut swt) = (0.0f64, 0.0f64);
        let half_cell = self.f as f64 / 2.0;
        for j in 0..p {
            for i in 0..p {
                let q = [
                    (g[0] + fi * (i as isize - h as isize)) as f64 + half_cell - c1[0],
                    (g[1] + fi * (j as isize - h as isize)) as f64 + half_cell - c1[1],
                ];
                let w = taper_weight((q[0] * q[0] + q[1] * q[1]).sqrt(), pattern.radius, taper);
                if w <= 0.0 {
                    continue;
                }
                // Reference offset R^-1 q.
                let x = c0[0] + c * q[0] - s * q[1] - 0.5;
                let y = c0[1] + s * q[0] + c * q[1] - 0.5;
                if !ref_tile.contains(x, y) {
                    continue;
                }
                let v = ref_tile.value(x, y);
                values[j * n + i] = v as f32;
                mask[j * n + i] = w as f32;
                sw += w;
                swt += w * v;
            }
        }
        if sw <= 0.0 {
            return None;
        }
        let mean_t = (swt / sw) as f32;
        let mut var_t = 0.0f64;
        for (t, &w) in values.iter_mut().zip(&mask) {
            if w > 0.0 {
                *t = (*t - mean_t) * w;
                var_t += (*t as f64) * (*t as f64) / w as f64;
            } else {
                *t = 0.0;
            }
        }
        Some(Template {
            values,
            mask,
            sw,
            var_t,
        })
    }

    /// The target's window in block means with its mean removed (for precision), and its
    /// squares.
    fn window(&self, target: &Picture) -> (Vec<f32>, Vec<f32>) {
        let (n, fi) = (self.n, self.f as isize);
        let x0 = self.g[0] - fi * (self.h + self.m) as isize;
        let y0 = self.g[1] - fi * (self.h + self.m) as isize;
        let mut window = vec![0.0f32; n * n];
        for r in 0..n {
            for col in 0..n {
                window[r * n + col] =
                    block_mean(target, x0 + fi * col as isize, y0 + fi * r as isize, self.f);
            }
        }
        let mean_f = window.iter().map(|&v| v as f64).sum::<f64>() / (n * n) as f64;
        window.iter_mut().for_each(|v| *v -= mean_f as f32);
        let squares: Vec<f32> = window.iter().map(|v| v * v).collect();
        (window, squares)
    }
}

#[cfg(test)]
mod tests {
    use super::super::reference_tile;
    use super::*;
    use crate::track::{GrainPx, TrackParams};
    use proptest::prelude::*;
    use rand::{Rng, SeedableRng};
    use rand_pcg::Pcg64;

    /// Direct masked ZNCC of the pattern against the window at a shift (naive reference).
    fn direct_zncc(
        tpl: &[f64],
        mask: &[f64],
        p: usize,
        win: &[f64],
        n: usize,
        sx: usize,
        sy: usize,
    ) -> f64 {
        let (mut sw, mut st, mut sf) = (0.0, 0.0, 0.0);
        for j in 0..p {
            for i in 0..p {
                let w = mask[j * p + i];
                sw += w;
                st += w * tpl[j * p + i];
                sf += w * win[(j + sy) * n + i + sx];
            }
        }
        let (mt, mf) = (st / sw, sf / sw);
        let (mut cov, mut vt, mut vf) = (0.0, 0.0, 0.0);
        for j in 0..p {
            for i in 0..p {
                let w = mask[j * p + i];
                let (a, b) = (tpl[j * p + i] - mt, win[(j + sy) * n + i + sx] - mf);
                cov += w * a * b;
                vt += w * a * a;
                vf += w * b * b;
            }
        }
        cov / (vt * vf).sqrt()
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(24))]
        /// The FFT search's map equals the direct masked ZNCC at every shift: checked through
        /// `translation` on a random picture whose template is the reference itself.
        #[test]
        fn fft_masked_zncc_matches_direct(seed in 0u64..10_000, du in -3i32..=3, dv in -3i32..=3) {
            let mut rng = Pcg64::seed_from_u64(seed);
            let size = 40;
            let reference: Vec<f32> = (0..size * size).map(|_| rng.random::<f32>()).collect();
            let reference = Picture { width: size, height: size, data: reference };
            // Target: the reference shifted by an integer (du, dv), plus noise.
            let mut target = vec![0.0f32; size * size];
            for r in 0..size {
                for c in 0..size {
                    let (sc, sr) = (c as i32 - du, r as i32 - dv);
                    let base = if (0..size as i32).contains(&sc) && (0..size as i32).contains(&sr) {
                        reference.get(sc as usize, sr as usize)
                    } else { 0.5 };
                    target[r * size + c] = base + 0.3 * rng.random::<f32>();
                }
            }
            let target = Picture { width: size, height: size, data: target };
            let params = TrackParams { taper: 0.3, smoothing_px: 0.0, ..TrackParams::default() };
            let mut tracker = Tracker::new(params);
            let grain = GrainPx { u: 20.0, v: 20.0, radius: 8.0 };
            let pattern = tracker.pattern(&reference, grain);
            let tile = reference_tile(&reference, &pattern, 0.0);
            let found = tracker
                .translation(&tile, &target, &pattern, Prediction::default(), 0.0, 4, &|_, _| false)
                .unwrap();
            // The direct reference over the same shifts.
            let h = pattern.radius.ceil() as usize + 1;
            let p = 2 * h + 1;
            let mut tpl = vec![0.0; p * p];
            let mut mask = vec![0.0; p * p];
            for j in 0..p {
                for i in 0..p {
                    let q = [i as f64 - h as f64 + 0.5, j as f64 - h as f64 + 0.5];
                    mask[j * p + i] = taper_weight(q[0].hypot(q[1]), pattern.radius, 0.3);
                    tpl[j * p + i] = reference.get(20 - h + i, 20 - h + j) as f64;
                }
            }
            let win: Vec<f64> = target.data.iter().map(|&v| v as f64).collect();
            let mut best = (0, 0, f64::NEG_INFINITY);
            for sy in 0..=8 {
                for sx in 0..=8 {
                    let z = direct_zncc(&tpl, &mask, p, &win[((20 - h - 4) * size + 20 - h - 4)..], size, sx, sy);
                    if z > best.2 { best = (sx, sy, z); }
                }
            }
            prop_assert_eq!((best.0 as i32 - 4, best.1 as i32 - 4), (du, dv));
            prop_assert!((found.t[0].round() - du as f64).abs() < 1e-9);
            prop_assert!((found.t[1].round() - dv as f64).abs() < 1e-9);
            prop_assert!((found.zncc - best.2).abs() < 1e-4, "{} vs {}", found.zncc, best.2);
        }
    }
}
