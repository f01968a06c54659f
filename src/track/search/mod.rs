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
//!
//! Files: `fft` (2^a 3^b sizes and the square real 2D FFT), `rotation` (the spectral and the
//! polar angle), `translation` (masked ZNCC over the window), `knock` (a whole picture's
//! turn and shift, for a camera knocked between two pictures); this one holds the [`Tracker`]
//! and its passes (normal search, rescue, refinement) and the sampling helpers they share.

mod fft;
mod knock;
mod rotation;
mod translation;

use super::interp::SplineTile;
use super::pattern::Pattern;
use super::refine::{RefineSettings, Refined, refine};
use super::{GrainPx, PairTrack, Picture, Status, TrackParams};
use fft::Fft2;
pub use fft::fft_size;
pub use knock::PictureMotion;
use realfft::RealFftPlanner;
use rustfft::FftPlanner;
use std::collections::HashMap;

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
/// If the angle about the matched centres differs from the spectral one by more than this
/// (rad), the translation is searched again with it.
const ANGLE_RESEARCH: f64 = 0.05;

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

    #[test]
    fn peaks_and_parabola() {
        let c: Vec<f64> = (0..16).map(|k| -((k as f64 - 5.3) / 2.0).powi(2)).collect();
        let p = peaks(&c, 1);
        assert!((p[0].0 - 5.3).abs() < 1e-9);
        assert_eq!(parabola(0.0, 1.0, 0.0), 0.0);
    }
}
