//! Particle image tracking (PIT): every grain's sub-pixel displacement and rotation from one
//! picture to the next (Tolomeo et al. 2019, section 2.2; the method of TRACKER, Combe &
//! Richefeu 2013), done with FFTs instead of a brute-force search.
//!
//! For one grain and one picture pair the steps are:
//! 1. [`pattern`]: the reference pattern, the pixels of the disk of radius 0.8 R about the
//!    grain's centre in picture k, with a smooth taper at its edge;
//! 2. [`search`]: the rotation from the Fourier magnitude (translation invariant) resampled in
//!    polar coordinates, where a rotation is a cyclic shift found by a 1D FFT correlation;
//!    then the pixel-level translation as the peak of the masked zero-normalised
//!    cross-correlation (ZNCC) of the pre-rotated pattern over a search window, computed with
//!    FFTs (Padfield 2012); then the angle again about the matched centres;
//! 3. [`refine`]: Gauss-Newton on (u, v, theta) and an affine gray-level change, which is the
//!    maximisation of ZNCC, with the picture interpolated by prefiltered cubic B-splines
//!    ([`interp`]) after a light Gaussian smoothing of both pictures (which removes the
//!    noise-induced pull toward half-pixel positions); its normal equations give each grain's
//!    standard error, and a measurement above `max_sigma_px` is not trusted;
//! 4. a grain whose ZNCC is low is searched again over a wider window, every angle hypothesis
//!    and away from its well-tracked neighbours; still low, it is `lost`, and said so.
//!
//! [`sequence`] carries grain identities through a whole sequence in parallel (rayon) and
//! turns the results into the rows of `grains.csv`.
//!
//! Angles: `theta` is counter-clockwise positive in the physical frame (y up), which is
//! clockwise on screen in (u right, v down). A pattern offset p = (du, dv) about the centre
//! moves to R(theta) p with R = [[cos, sin], [-sin, cos]] in (u, v).

pub mod interp;
pub mod pattern;
pub mod refine;
pub mod rigid;
pub mod search;
pub mod sequence;

pub use crate::io::image::Picture;
use std::fmt;

/// Errors of the tracking stage.
#[derive(Debug, thiserror::Error)]
pub enum TrackError {
    #[error(
        "picture {index} is {got_w} x {got_h} but the sequence started with {want_w} x {want_h}; every picture of a sequence must have the same size"
    )]
    SequenceSize {
        index: usize,
        got_w: usize,
        got_h: usize,
        want_w: usize,
        want_h: usize,
    },
    #[error("tracking parameter {name} = {value}: {reason}")]
    Parameter {
        name: &'static str,
        value: f64,
        reason: &'static str,
    },
    #[error("loading picture {index}: {message}")]
    Load { index: usize, message: String },
}

/// Tracking settings (the TOML `[tracking]` table maps onto these).
#[derive(Debug, Clone, PartialEq)]
pub struct TrackParams {
    /// Pattern radius as a fraction of the grain radius.
    pub pattern_ratio: f64,
    /// Gaussian smoothing (px) of both pictures before the refinement (0: none); it removes
    /// the noise-induced pull toward half-pixel positions.
    pub smoothing_px: f64,
    /// Width of the pattern's edge taper, as a fraction of the pattern radius.
    pub taper: f64,
    /// Half-width (px) of the pixel-level search window about the predicted position.
    pub search_px: usize,
    /// Pattern radius (in cells) of the pixel-level search: larger patterns are searched on
    /// f x f block means, f = ceil(pattern radius / coarse_radius).
    pub coarse_radius: f64,
    /// Half-width (px) of the rescue search window.
    pub rescue_px: usize,
    /// Below this ZNCC a grain is searched again (rescue).
    pub rescue_below: f64,
    /// Below this ZNCC after the rescue a grain is `lost`.
    pub lost_below: f64,
    /// A measurement whose estimated standard error exceeds this (px) is not trusted.
    pub max_sigma_px: f64,
    /// Minimum fraction of the pattern's weight that must stay inside the picture.
    pub min_visible: f64,
    /// Gauss-Newton on every point stops when the step is below this (px, and px at the
    /// pattern's rim). At 1e-2 it takes one step after the sparse iterations (which end at
    /// 0.02 px) on most grains, with the errors of a 2e-5 stop (the report's sweep).
    pub tolerance_px: f64,
    /// Gauss-Newton iteration cap.
    pub max_iterations: usize,
    /// Reference picture: the previous one (incremental) or the first one.
    pub reference: Reference,
    /// Show a progress bar (it is hidden anyway when stderr is not a terminal).
    pub progress: bool,
}

/// Which picture a grain's pattern comes from.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Reference {
    /// Picture k for the pair (k, k+1): robust to large cumulated rotations.
    Previous,
    /// The first picture for every pair: no accumulation of per-step errors.
    First,
}

impl Default for TrackParams {
    fn default() -> Self {
        TrackParams {
            pattern_ratio: 0.8,
            smoothing_px: 0.8,
            taper: 0.1,
            search_px: 12,
            coarse_radius: 16.0,
            rescue_px: 40,
            rescue_below: 0.9,
            lost_below: 0.75,
            max_sigma_px: 0.05,
            min_visible: 0.7,
            tolerance_px: 1e-2,
            max_iterations: 30,
            reference: Reference::Previous,
            progress: true,
        }
    }
}

impl TrackParams {
    /// Check ranges; the error names the parameter.
    pub fn validate(&self) -> Result<(), TrackError> {
        let bad = |name, value: f64, reason| {
            Err(TrackError::Parameter {
                name,
                value,
                reason,
            })
        };
        if !(0.2..=1.0).contains(&self.pattern_ratio) {
            return bad("pattern_ratio", self.pattern_ratio, "must be in [0.2, 1]");
        }
        if self.coarse_radius.is_nan() || self.coarse_radius < 8.0 {
            return bad("coarse_radius", self.coarse_radius, "must be >= 8 cells");
        }
        if !(0.0..=5.0).contains(&self.smoothing_px) {
            return bad("smoothing_px", self.smoothing_px, "must be in [0, 5] px");
        }
        if !(0.0..0.5).contains(&self.taper) {
            return bad("taper", self.taper, "must be in [0, 0.5)");
        }
        if self.search_px == 0 || self.rescue_px < self.search_px {
            return bad(
                "rescue_px",
                self.rescue_px as f64,
                "search_px must be >= 1 and rescue_px >= search_px",
            );
        }
        if !(self.lost_below <= self.rescue_below && self.rescue_below <= 1.0) {
            return bad(
                "lost_below",
                self.lost_below,
                "must be <= rescue_below <= 1",
            );
        }
        if self.max_sigma_px.is_nan() || self.max_sigma_px <= 0.0 {
            return bad("max_sigma_px", self.max_sigma_px, "must be > 0");
        }
        if !(0.0..=1.0).contains(&self.min_visible) {
            return bad("min_visible", self.min_visible, "must be in [0, 1]");
        }
        if self.tolerance_px.is_nan() || self.tolerance_px <= 0.0 || self.max_iterations == 0 {
            return bad(
                "tolerance_px",
                self.tolerance_px,
                "must be > 0 with max_iterations >= 1",
            );
        }
        Ok(())
    }
}

/// How far a grain's measurement can be trusted.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Status {
    /// Found by the normal search with a high ZNCC.
    Ok,
    /// Found only by the rescue search, with a ZNCC above `lost_below`.
    Rescued,
    /// Not found: no position or rotation is given.
    Lost,
}

impl Status {
    pub fn name(self) -> &'static str {
        match self {
            Status::Ok => "ok",
            Status::Rescued => "rescued",
            Status::Lost => "lost",
        }
    }

    /// A measurement that can be used (ok or rescued).
    pub fn is_found(self) -> bool {
        self != Status::Lost
    }
}

impl fmt::Display for Status {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// A grain in one picture: centre (u, v) and radius in pixels.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GrainPx {
    pub u: f64,
    pub v: f64,
    pub radius: f64,
}

impl From<&crate::detect::DetectedGrain> for GrainPx {
    /// What tracking needs of a detected grain: its centre and radius.
    fn from(g: &crate::detect::DetectedGrain) -> Self {
        GrainPx {
            u: g.u,
            v: g.v,
            radius: g.radius,
        }
    }
}

/// The result of tracking one grain over one picture pair.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PairTrack {
    /// Displacement (px) of the centre from the reference picture to the target.
    pub du: f64,
    pub dv: f64,
    /// Rotation (rad, CCW in the physical frame) from the reference picture to the target.
    pub dtheta: f64,
    /// ZNCC of the normal search (after refinement).
    pub zncc: f64,
    /// ZNCC after the rescue, if one was run.
    pub zncc_rescue: Option<f64>,
    /// Estimated standard error of each displacement component (px); NaN if lost.
    pub sigma_px: f64,
    pub status: Status,
}

impl PairTrack {
    /// The best ZNCC reached.
    pub fn best_zncc(&self) -> f64 {
        self.zncc_rescue.map_or(self.zncc, |r| r.max(self.zncc))
    }
}

pub use search::Tracker;
pub use sequence::{GrainState, Kinematics, track_sequence};
