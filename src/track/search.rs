//! Pixel-level search with FFTs: the rotation, then the translation, of a grain's pattern.
//!
//! - Rotation first, on a translation-invariant representation: the magnitude of the 2D
//!   Fourier transform of the (mean-removed, windowed) grain does not change when the grain
//!   moves, and turns with it. Resampled in polar coordinates (log magnitude, rings of the
//!   speckle's frequency band, angles over [0, pi) since |F| is point-symmetric), a rotation
//!   becomes a cyclic shift along the angle, found with one 1D FFT correlation summed over the
//!   rings. Any angle is caught, without a loop over angles.
//! - Translation: the pattern pre-rotated by that angle is correlated over the search window
//!   by masked ZNCC (Padfield, IEEE TIP 2012): three FFT correlations give, for every shift,
//!   the masked sums of the window, of its square and of its product with the pattern, hence
//!   the ZNCC at every shift at the cost of a few FFTs.
//! - Angle again: about the matched centres, both pictures are resampled in polar coordinates
//!   over the annulus 0.25..1 of the pattern radius; the 1D FFT correlation along the angle
//!   gives the rotation to a fraction of a degree (if it moved much, the translation is
//!   searched once more with it). [`super::refine`] takes it from there.
//!
//! FFT sizes are 2^a 3^b. A [`Tracker`] owns the FFT plans and scratch buffers and is meant to
//! live in one thread (rayon `map_init`): plans are made once per size and reused.

use super::interp::SplineTile;
use super::pattern::{Pattern, taper_weight};
use super::refine::{RefineSettings, Refined, refine};
use super::{GrainPx, PairTrack, Picture, Status, TrackParams};
use realfft::{ComplexToReal, RealFftPlanner, RealToComplex};
use rustfft::num_complex::Complex32;
use rustfft::{Fft, FftPlanner};
use std::collections::HashMap;
use std::f64::consts::PI;
use std::sync::Arc;

/// The smallest even 2^a 3^b that is >= n.
pub fn fft_size(n: usize) -> usize {
    let mut best = usize::MAX;
    let mut p2 = 2;
    loop {
        let mut m = p2;
        while m < n {
            m *= 3;
        }
        best = best.min(m);
        if p2 >= n {
            break;
        }
        p2 *= 2;
    }
    best
}

/// A square real 2D FFT of size n: rows with realfft, then columns with rustfft. The
/// spectrum is stored column-major: `n / 2 + 1` columns of `n` values.
struct Fft2 {
    n: usize,
    r2c: Arc<dyn RealToComplex<f32>>,
    c2r: Arc<dyn ComplexToReal<f32>>,
    fwd: Arc<dyn Fft<f32>>,
    inv: Arc<dyn Fft<f32>>,
    rows: Vec<Complex32>,
    scratch: Vec<Complex32>,
}

impl Fft2 {
    fn new(n: usize, real: &mut RealFftPlanner<f32>, complex: &mut FftPlanner<f32>) -> Fft2 {
        let r2c = real.plan_fft_forward(n);
        let c2r = real.plan_fft_inverse(n);
        let fwd = complex.plan_fft_forward(n);
        let inv = complex.plan_fft_inverse(n);
        let len = r2c
            .get_scratch_len()
            .max(c2r.get_scratch_len())
            .max(fwd.get_inplace_scratch_len())
            .max(inv.get_inplace_scratch_len());
        Fft2 {
            n,
            r2c,
            c2r,
            fwd,
            inv,
            rows: vec![Complex32::default(); n * (n / 2 + 1)],
            scratch: vec![Complex32::default(); len],
        }
    }

    fn spectrum_len(&self) -> usize {
        self.n * (self.n / 2 + 1)
    }

    /// Forward transform of `input` (n x n, row-major; used as scratch) into `out`.
    fn forward(&mut self, input: &mut [f32], out: &mut [Complex32]) {
        let (n, nc) = (self.n, self.n / 2 + 1);
        for (row_in, row_out) in input
            .chunks_exact_mut(n)
            .zip(self.rows.chunks_exact_mut(nc))
        {
            self.r2c
                .process_with_scratch(row_in, row_out, &mut self.scratch)
                .expect("buffer sizes match the plan");
        }
        for r in 0..n {
            for k in 0..nc {
                out[k * n + r] = self.rows[r * nc + k];
            }
        }
        self.fwd.process_with_scratch(out, &mut self.scratch);
    }

    /// Inverse transform (unnormalised: n^2 times the signal) of `spec` (used as scratch).
    fn inverse(&mut self, spec: &mut [Complex32], out: &mut [f32]) {
        let (n, nc) = (self.n, self.n / 2 + 1);
        self.inv.process_with_scratch(spec, &mut self.scratch);
        for r in 0..n {
            for k in 0..nc {
                self.rows[r * nc + k] = spec[k * n + r];
            }
            // A real signal's DC and Nyquist bins are real; drop rounding residue.
            self.rows[r * nc].im = 0.0;
            self.rows[r * nc + nc - 1].im = 0.0;
        }
        for (row_in, row_out) in self.rows.chunks_exact_mut(nc).zip(out.chunks_exact_mut(n)) {
            // The DC/Nyquist imaginary parts were zeroed above, so this cannot fail.
            let _ = self
                .c2r
                .process_with_scratch(row_in, row_out, &mut self.scratch);
        }
    }
}

/// Per-thread tracking engine: FFT plans and buffers, reused over grains and pictures.
pub struct Tracker {
    params: TrackParams,
    real: RealFftPlanner<f32>,
    complex: FftPlanner<f32>,
    fft2: HashMap<usize, Fft2>,
}

/// A pixel-level match: displacement (px, sub-pixel from a parabola), rotation, ZNCC.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Coarse {
    pub t: [f64; 2],
    pub theta: f64,
    pub zncc: f64,
}

/// Where to look: the predicted displacement and rotation, reference to target.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Prediction {
    pub du: f64,
    pub dv: f64,
    pub dtheta: f64,
}

/// The refinement may move the solution this far (px) from the pixel-level match.
const MAX_DRIFT_PX: f64 = 4.0;
/// Angular bins of the Fourier-magnitude polar grid over [0, pi).
const SPECTRUM_ANGLES: usize = 288;
/// If the angle about the matched centres differs from the spectral one by more than this
/// (rad), the translation is searched again with it.
const ANGLE_RESEARCH: f64 = 0.05;
/// Ring spacing (px) of the polar resampling about the matched centres.
const POLAR_RING_STEP: f64 = 2.0;

impl Tracker {
    pub fn new(params: TrackParams) -> Tracker {
        Tracker {
            params,
            real: RealFftPlanner::new(),
            complex: FftPlanner::new(),
            fft2: HashMap::new(),
        }
    }

    pub fn params(&self) -> &TrackParams {
        &self.params
    }

    /// Track `grain` (as it is in `reference`) into `target`: the normal search, and the
    /// rescue if the ZNCC is low. `neighbours` are well-tracked grains in the target whose
    /// places the rescue must not take.
    pub fn track(
        &mut self,
        reference: &Picture,
        target: &Picture,
        grain: GrainPx,
        prediction: Prediction,
        neighbours: &[GrainPx],
    ) -> PairTrack {
        let first = self.track_normal(reference, target, grain, prediction);
        if first.status == Status::Ok {
            first
        } else {
            self.rescue(reference, target, grain, prediction, neighbours, first)
        }
    }

    /// The normal search and refinement. Status `Ok` if the ZNCC reaches `rescue_below`,
    /// `Lost` otherwise (pending a rescue).
    pub fn track_normal(
        &mut self,
        reference: &Picture,
        target: &Picture,
        grain: GrainPx,
        prediction: Prediction,
    ) -> PairTrack {
        let pattern = self.pattern(reference, grain);
        let ref_tile = reference_tile(reference, &pattern, self.params.smoothing_px);
        let refined = self
            .locate(
                reference,
                &ref_tile,
                target,
                &pattern,
                grain,
                prediction,
                self.params.search_px,
                1,
                &|_, _| false,
            )
            .map(|(c, tile)| self.refine_from(&pattern, target, &tile, c));
        let (du, dv, dtheta, zncc, sigma_px) = match refined {
            Some(r) if self.trusted(&r) => (r.t[0], r.t[1], r.theta, r.zncc, r.sigma_px),
            Some(r) => (f64::NAN, f64::NAN, f64::NAN, r.zncc, f64::NAN),
            None => (f64::NAN, f64::NAN, f64::NAN, 0.0, f64::NAN),
        };
        let status = if zncc >= self.params.rescue_below && du.is_finite() {
            Status::Ok
        } else {
            Status::Lost
        };
        PairTrack {
            du,
            dv,
            dtheta,
            zncc,
            zncc_rescue: None,
            sigma_px,
            status,
        }
    }

    /// The rescue of a grain the normal search did not find: a wider window, every angle
    /// hypothesis of the spectrum plus the predicted one, and no position overlapping a
    /// neighbour. `Rescued` if the ZNCC reaches `lost_below`, else `Lost`.
    pub fn rescue(
        &mut self,
        reference: &Picture,
        target: &Picture,
        grain: GrainPx,
        prediction: Prediction,
        neighbours: &[GrainPx],
        first: PairTrack,
    ) -> PairTrack {
        let pattern = self.pattern(reference, grain);
        let ref_tile = reference_tile(reference, &pattern, self.params.smoothing_px);
        let overlaps = |du: f64, dv: f64| {
            let (u, v) = (grain.u + du, grain.v + dv);
            neighbours.iter().any(|n| {
                let d = (n.u - u).hypot(n.v - v);
                d < 0.8 * (n.radius + grain.radius)
            })
        };
        let refined = self
            .locate(
                reference,
                &ref_tile,
                target,
                &pattern,
                grain,
                prediction,
                self.params.rescue_px,
                3,
                &overlaps,
            )
            .map(|(c, tile)| self.refine_from(&pattern, target, &tile, c))
            .filter(|r| self.trusted(r) && !overlaps(r.t[0], r.t[1]));
        let mut out = first;
        out.zncc_rescue = Some(refined.map_or(0.0, |r| r.zncc));
        match refined {
            Some(r) if r.zncc >= self.params.lost_below => {
                out.du = r.t[0];
                out.dv = r.t[1];
                out.dtheta = r.theta;
                out.sigma_px = r.sigma_px;
                out.status = Status::Rescued;
            }
            _ => {
                out.du = f64::NAN;
                out.dv = f64::NAN;
                out.dtheta = f64::NAN;
                out.sigma_px = f64::NAN;
                out.status = Status::Lost;
            }
        }
        out
    }

    fn pattern(&self, reference: &Picture, grain: GrainPx) -> Pattern {
        Pattern::new(
            reference,
            [grain.u, grain.v],
            grain.radius,
            self.params.pattern_ratio,
            self.params.taper,
            self.params.smoothing_px,
        )
    }

    fn trusted(&self, r: &Refined) -> bool {
        r.converged
            && r.visible >= self.params.min_visible
            && r.zncc.is_finite()
            && r.sigma_px <= self.params.max_sigma_px
    }

    fn refine_from(
        &self,
        pattern: &Pattern,
        target: &Picture,
        tile: &SplineTile,
        c: Coarse,
    ) -> Refined {
        let settings = RefineSettings {
            tolerance_px: self.params.tolerance_px,
            max_iterations: self.params.max_iterations,
            max_drift_px: MAX_DRIFT_PX,
        };
        refine(
            pattern,
            tile,
            (target.width, target.height),
            c.t,
            c.theta,
            &settings,
        )
    }

    /// The pixel-level match: spectral rotation hypotheses (the best `hypotheses` of them,
    /// plus the predicted angle when more than one is asked), masked-ZNCC translation for
    /// each, the best kept; then the angle about the matched centres. Also returns the
    /// target's spline tile about the match, which the refinement reads.
    #[allow(clippy::too_many_arguments)]
    pub fn locate(
        &mut self,
        reference: &Picture,
        ref_tile: &SplineTile,
        target: &Picture,
        pattern: &Pattern,
        grain: GrainPx,
        prediction: Prediction,
        half_window: usize,
        hypotheses: usize,
        exclude: &dyn Fn(f64, f64) -> bool,
    ) -> Option<(Coarse, SplineTile)> {
        let c1 = [grain.u + prediction.du, grain.v + prediction.dv];
        let mut angles = self.spectral_angles(
            reference,
            target,
            pattern,
            c1,
            prediction.dtheta,
            hypotheses,
        );
        if hypotheses > 1 {
            angles.push(prediction.dtheta);
        }
        let best = angles
            .into_iter()
            .filter_map(|theta| {
                self.translation(
                    ref_tile,
                    target,
                    pattern,
                    prediction,
                    theta,
                    half_window,
                    exclude,
                )
            })
            .max_by(|a, b| a.zncc.total_cmp(&b.zncc))?;
        let tile = target_tile(target, pattern, best.t, self.params.smoothing_px);
        let theta = self.polar_angle(ref_tile, &tile, pattern, best.t, best.theta);
        if (theta - best.theta).abs() <= ANGLE_RESEARCH {
            return Some((Coarse { theta, ..best }, tile));
        }
        let again = self.translation(
            ref_tile,
            target,
            pattern,
            prediction,
            theta,
            half_window,
            exclude,
        )?;
        if again.zncc <= best.zncc {
            return Some((best, tile));
        }
        let moved = (again.t[0] - best.t[0]).hypot(again.t[1] - best.t[1]);
        let tile = if moved > 1.0 {
            target_tile(target, pattern, again.t, self.params.smoothing_px)
        } else {
            tile
        };
        Some((again, tile))
    }

    /// Block size (px) of the pixel-level search: patterns wider than `coarse_radius` cells
    /// are searched on block means, which is as reliable and f^2 times cheaper.
    fn decimation(&self, radius: f64) -> usize {
        ((radius / self.params.coarse_radius).ceil() as usize).max(1)
    }

    fn fft2(&mut self, n: usize) -> &mut Fft2 {
        let (real, complex) = (&mut self.real, &mut self.complex);
        self.fft2
            .entry(n)
            .or_insert_with(|| Fft2::new(n, real, complex))
    }

    /// Masked ZNCC of the pattern rotated by `theta` over the window of half-width
    /// `half_window` about the predicted centre; the best admissible shift.
    #[allow(clippy::too_many_arguments)]
    fn translation(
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

    /// Rotation hypotheses from the Fourier magnitudes of the grain in both pictures, each in
    /// (predicted - pi/2, predicted + pi/2], best first.
    fn spectral_angles(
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
    fn polar_angle(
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

/// The spline tile of the target about the grain displaced by `t`, wide enough for the
/// refinement to drift by [`MAX_DRIFT_PX`].
fn target_tile(target: &Picture, pattern: &Pattern, t: [f64; 2], smoothing: f64) -> SplineTile {
    let reach = pattern.radius + MAX_DRIFT_PX + 4.0;
    let [u, v] = [pattern.centre[0] + t[0], pattern.centre[1] + t[1]];
    SplineTile::around(
        target,
        u - 0.5 - reach,
        u - 0.5 + reach,
        v - 0.5 - reach,
        v - 0.5 + reach,
        smoothing,
    )
}

/// The spline tile of the reference picture that the pre-rotated template and the polar
/// resampling read.
fn reference_tile(reference: &Picture, pattern: &Pattern, smoothing: f64) -> SplineTile {
    let reach = pattern.radius + 3.0;
    let [u, v] = pattern.centre;
    SplineTile::around(
        reference,
        u - 0.5 - reach,
        u - 0.5 + reach,
        v - 0.5 - reach,
        v - 0.5 + reach,
        smoothing,
    )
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

/// Mean of the f x f pixels whose top-left one is (c0, r0), clamped to the picture.
fn block_mean(pic: &Picture, c0: isize, r0: isize, f: usize) -> f32 {
    let mut sum = 0.0f32;
    let inside =
        c0 >= 0 && r0 >= 0 && c0 as usize + f <= pic.width && r0 as usize + f <= pic.height;
    if inside {
        let (c0, r0) = (c0 as usize, r0 as usize);
        for r in r0..r0 + f {
            sum += pic.data[r * pic.width + c0..][..f].iter().sum::<f32>();
        }
        return sum / (f * f) as f32;
    }
    for r in r0..r0 + f as isize {
        let row = clamp(r, pic.height) * pic.width;
        for c in c0..c0 + f as isize {
            sum += pic.data[row + clamp(c, pic.width)];
        }
    }
    sum / (f * f) as f32
}

/// Mean of the f x f block of pixels centred nearest to array coordinates (x, y).
fn block_at(pic: &Picture, x: f64, y: f64, f: usize) -> f64 {
    let back = (f as f64 - 1.0) / 2.0;
    block_mean(
        pic,
        (x - back).round() as isize,
        (y - back).round() as isize,
        f,
    ) as f64
}

fn clamp(i: isize, n: usize) -> usize {
    i.clamp(0, n as isize - 1) as usize
}

/// Vertex offset in (-0.5, 0.5) of the parabola through (-1, a), (0, b), (1, c).
fn parabola(a: f64, b: f64, c: f64) -> f64 {
    let den = a - 2.0 * b + c;
    if den < 0.0 && a.is_finite() && c.is_finite() {
        (0.5 * (a - c) / den).clamp(-0.5, 0.5)
    } else {
        0.0
    }
}

/// The `count` highest local maxima of a cyclic sequence, (sub-bin position, value), best first.
fn peaks(c: &[f64], count: usize) -> Vec<(f64, f64)> {
    let n = c.len();
    let mut found: Vec<(f64, f64)> = (0..n)
        .filter_map(|k| {
            let (a, b, d) = (c[(k + n - 1) % n], c[k], c[(k + 1) % n]);
            (b > a && b >= d).then(|| (k as f64 + parabola(a, b, d), b))
        })
        .collect();
    found.sort_by(|x, y| y.1.total_cmp(&x.1));
    found.truncate(count);
    found
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;
    use rand::{Rng, SeedableRng};
    use rand_pcg::Pcg64;

    #[test]
    fn fft_sizes_are_even_2a3b() {
        assert_eq!(fft_size(1), 2);
        assert_eq!(fft_size(100), 108);
        assert_eq!(fft_size(129), 144);
        assert_eq!(fft_size(145), 162);
        for n in 1..500 {
            let mut m = fft_size(n);
            assert!(m >= n && m.is_multiple_of(2));
            while m.is_multiple_of(2) {
                m /= 2;
            }
            while m.is_multiple_of(3) {
                m /= 3;
            }
            assert_eq!(m, 1);
        }
    }

    #[test]
    fn fft2_round_trip_and_correlation() {
        let mut tracker = Tracker::new(TrackParams::default());
        let n = 12;
        let mut rng = Pcg64::seed_from_u64(3);
        let a: Vec<f32> = (0..n * n).map(|_| rng.random()).collect();
        let b: Vec<f32> = (0..n * n).map(|_| rng.random()).collect();
        let fft = tracker.fft2(n);
        let (mut sa, mut sb) = (
            vec![Complex32::default(); fft.spectrum_len()],
            vec![Complex32::default(); fft.spectrum_len()],
        );
        fft.forward(&mut a.clone(), &mut sa);
        fft.forward(&mut b.clone(), &mut sb);
        let mut back = vec![0.0f32; n * n];
        fft.inverse(&mut sa.clone(), &mut back);
        for (x, y) in a.iter().zip(&back) {
            assert!((x - y / (n * n) as f32).abs() < 1e-5);
        }
        let mut prod: Vec<Complex32> = sa.iter().zip(&sb).map(|(x, y)| x.conj() * y).collect();
        fft.inverse(&mut prod, &mut back);
        for (sx, sy) in [(0, 0), (3, 5), (11, 1)] {
            let mut direct = 0.0f64;
            for y in 0..n {
                for x in 0..n {
                    direct += a[y * n + x] as f64 * b[((y + sy) % n) * n + (x + sx) % n] as f64;
                }
            }
            assert!((direct - back[sy * n + sx] as f64 / (n * n) as f64).abs() < 1e-3);
        }
    }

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

    #[test]
    fn peaks_and_parabola() {
        let c: Vec<f64> = (0..16).map(|k| -((k as f64 - 5.3) / 2.0).powi(2)).collect();
        let p = peaks(&c, 1);
        assert!((p[0].0 - 5.3).abs() < 1e-9);
        assert_eq!(parabola(0.0, 1.0, 0.0), 0.0);
    }
}
