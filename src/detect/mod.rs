//! Grain detection: every disk's centre and radius in the first picture (and any later one).
//!
//! The paper's recipe (binarise, distance transform, one grain per maximum), made robust to the
//! speckle and fast on 80-Mpixel pictures by splitting it in two:
//! 1. a coarse pass ([`binarise`], [`flat`], [`distance`]): block maximum by the coarse factor,
//!    a flat field that evens out uneven lighting, Otsu (or fixed) threshold, closing, holes
//!    without void filled (speckle clusters), pores (blocks mostly at the void level) cleared,
//!    Euclidean distance transform, one candidate per distance-map maximum (non-maximum
//!    suppression, minimum radius);
//! 2. a local pass at full resolution ([`refine`]): a circle fitted to the gray-level rim of
//!    each candidate, in parallel over grains;
//! 3. a second look at the candidates left unrefined, and at the uncertain rims (fitted on
//!    under a quarter of their unblocked rays, [`sparse_rim`], or with a centre sigma over
//!    [`UNSURE_CENTRE_PX`]) ([`boxed`]): a grain boxed in by its refined neighbours is the
//!    largest disk between them, refined from there.
//!
//! Radii may be snapped to known diameter classes. Grains cut by the picture border or by the
//! walls (the region of interest) are flagged, as are grains whose rim could not be refined;
//! their numbers are never passed off as trusted. Output coordinates are image coordinates
//! (DESIGN.md section 3: pixel (c, r) has its centre at (c + 0.5, r + 0.5)).

pub mod average;
pub mod binarise;
pub mod boxed;
pub mod distance;
pub mod flat;
pub mod refine;

use rayon::prelude::*;
use serde::Deserialize;

use crate::frame::{PixelFrame, Walls};
use crate::io::image::Picture;
use flat::FlatField;
use refine::{Disk, EdgeFit, RayParams};

/// The `[detect]` table of a campaign TOML.
#[derive(Deserialize, Clone, Debug)]
#[serde(deny_unknown_fields, default)]
pub struct DetectOptions {
    /// Block size of the coarse pass (px); 1 = full resolution.
    pub coarse_factor: usize,
    /// Half-width of the closing that fills speckle-covered blocks (px, full resolution);
    /// absent = 0.12 min_radius_px, which keeps open the pores between grains in contact.
    pub closing_radius_px: Option<f64>,
    /// Fixed threshold on the coarse blocks' maxima (0..1, after the flat field if on);
    /// absent = Otsu.
    pub threshold: Option<f64>,
    /// Even out uneven lighting (vignetting, a lamp on one side) before the threshold: each
    /// coarse block is divided by the local face level ([`flat`]), over tiles 8 min_radius_px
    /// wide (grain face in every tile of a packing whose largest radius is up to 4x the
    /// smallest).
    pub flat_field: bool,
    /// Smallest grain radius (px).
    pub min_radius_px: f64,
    /// Rim length per refinement ray (px).
    pub ray_spacing_px: f64,
    /// Half-width of the first edge search band about the coarse rim (px).
    pub edge_search_px: f64,
    /// Fewest clean edge points a refined rim may rest on.
    pub min_edge_points: usize,
    /// Known grain diameters (px of the ideal picture, through a lens) to snap radii to;
    /// empty = no snapping.
    pub diameter_classes_px: Vec<f64>,
    /// Snap only if the measured diameter is within this of a class (px).
    pub snap_tolerance_px: f64,
    /// The lens the picture was taken through (the experiment's `lens`, not this table's):
    /// rims are fitted as circles in the ideal picture.
    #[serde(skip)]
    pub lens: Option<crate::frame::Lens>,
}

impl Default for DetectOptions {
    fn default() -> Self {
        DetectOptions {
            coarse_factor: 4,
            closing_radius_px: None,
            threshold: None,
            flat_field: true,
            min_radius_px: 20.0,
            ray_spacing_px: 1.0,
            edge_search_px: 12.0,
            min_edge_points: 16,
            diameter_classes_px: Vec::new(),
            snap_tolerance_px: 1.0,
            lens: None,
        }
    }
}

/// A `[detect]` value out of range; names the key.
#[derive(Debug, thiserror::Error, PartialEq)]
#[error("[detect] {key}: {message}")]
pub struct DetectOptionError {
    pub key: &'static str,
    pub message: String,
}

impl DetectOptions {
    /// Check every value's range; the error names the offending key.
    pub fn validate(&self) -> Result<(), DetectOptionError> {
        let bad = |key, message: String| Err(DetectOptionError { key, message });
        if !(1..=32).contains(&self.coarse_factor) {
            return bad(
                "coarse_factor",
                format!("must be 1..=32, got {}", self.coarse_factor),
            );
        }
        if let Some(c) = self
            .closing_radius_px
            .filter(|c| !(0.0..=200.0).contains(c))
        {
            return bad("closing_radius_px", format!("must be 0..=200 px, got {c}"));
        }
        if let Some(t) = self.threshold.filter(|t| !(0.0..=1.0).contains(t)) {
            return bad(
                "threshold",
                format!("must be a gray level in 0..=1, got {t}"),
            );
        }
        if self.min_radius_px.is_nan() || self.min_radius_px < 3.0 {
            return bad(
                "min_radius_px",
                format!("must be at least 3 px, got {}", self.min_radius_px),
            );
        }
        if self.min_radius_px < 2.0 * self.coarse_factor as f64 {
            return bad(
                "coarse_factor",
                format!(
                    "must be at most min_radius_px / 2 = {}, got {}",
                    self.min_radius_px / 2.0,
                    self.coarse_factor
                ),
            );
        }
        if !(self.ray_spacing_px >= 0.1 && self.ray_spacing_px <= 20.0) {
            return bad(
                "ray_spacing_px",
                format!("must be 0.1..=20 px, got {}", self.ray_spacing_px),
            );
        }
        if !(self.edge_search_px >= 4.0 && self.edge_search_px <= 100.0) {
            return bad(
                "edge_search_px",
                format!("must be 4..=100 px, got {}", self.edge_search_px),
            );
        }
        if self.min_edge_points < 5 {
            return bad(
                "min_edge_points",
                format!("must be at least 5, got {}", self.min_edge_points),
            );
        }
        if let Some(d) = self
            .diameter_classes_px
            .iter()
            .find(|d| d.is_nan() || **d <= 0.0)
        {
            return bad(
                "diameter_classes_px",
                format!("diameters must be positive, got {d}"),
            );
        }
        if self.snap_tolerance_px.is_nan() || self.snap_tolerance_px < 0.0 {
            return bad(
                "snap_tolerance_px",
                format!("must be >= 0, got {}", self.snap_tolerance_px),
            );
        }
        Ok(())
    }
}

/// The part of the picture inside the walls (image coordinates, px).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Region {
    pub u_min: f64,
    pub u_max: f64,
    pub v_min: f64,
    pub v_max: f64,
    /// Walls a lens bends or a rolled camera turns: the frame and the walls' faces (m); the box
    /// above then bounds the faces as the picture shows them, and [`Region::contains`] and the
    /// overhang test the physical point.
    pub exact: Option<(PixelFrame, Walls)>,
}

impl Region {
    /// The walls' inner faces seen in the picture: through a lens, whose distortion bends
    /// them, or a rolled camera, which turns them, the box around the faces.
    pub fn from_walls(walls: &Walls, frame: &PixelFrame) -> Region {
        let [u_min, v_min] = frame.to_pixels([walls.x_left, walls.y_top]);
        let [u_max, v_max] = frame.to_pixels([walls.x_right, walls.y_bottom]);
        let mut region = Region {
            u_min,
            u_max,
            v_min,
            v_max,
            exact: None,
        };
        if !frame.is_uniform() {
            region.exact = Some((*frame, *walls));
            const STEPS: usize = 64;
            for k in 0..=STEPS {
                let t = k as f64 / STEPS as f64;
                let x = walls.x_left + t * walls.width();
                let y = walls.y_bottom + t * walls.height();
                for p in [
                    [x, walls.y_top],
                    [x, walls.y_bottom],
                    [walls.x_left, y],
                    [walls.x_right, y],
                ] {
                    let [u, v] = frame.to_pixels(p);
                    region.u_min = region.u_min.min(u);
                    region.u_max = region.u_max.max(u);
                    region.v_min = region.v_min.min(v);
                    region.v_max = region.v_max.max(v);
                }
            }
        }
        region
    }

    pub fn contains(&self, u: f64, v: f64) -> bool {
        let inside_box = u >= self.u_min && u < self.u_max && v >= self.v_min && v < self.v_max;
        match &self.exact {
            Some((frame, w)) if inside_box => {
                let [x, y] = frame.to_metres(u, v);
                x >= w.x_left && x < w.x_right && y > w.y_bottom && y <= w.y_top
            }
            _ => inside_box,
        }
    }

    /// How far a disk reaches beyond the region (px; <= 0 if inside).
    fn overhang(&self, d: &Disk) -> f64 {
        if let Some((frame, w)) = &self.exact {
            let [x, y] = frame.to_metres(d.u, d.v);
            let r = frame.length_to_metres(d.u, d.v, d.r);
            let beyond = [
                w.x_left - (x - r),
                x + r - w.x_right,
                w.y_bottom - (y - r),
                y + r - w.y_top,
            ]
            .into_iter()
            .fold(f64::NEG_INFINITY, f64::max);
            return beyond / frame.pixel_size_m;
        }
        [
            self.u_min - (d.u - d.r),
            d.u + d.r - self.u_max,
            self.v_min - (d.v - d.r),
            d.v + d.r - self.v_max,
        ]
        .into_iter()
        .fold(f64::NEG_INFINITY, f64::max)
    }
}

/// Why a detected grain's numbers need care.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct DetectFlags {
    /// Part of the disk lies outside the picture.
    pub cut_by_border: bool,
    /// Part of the disk lies beyond the walls (more than 1 px).
    pub cut_by_wall: bool,
    /// The rim could not be refined: centre and radius are the coarse estimates (or, for a
    /// small grain, the disk its neighbours box in).
    pub unrefined: bool,
    /// The radius was snapped to a diameter class.
    pub snapped: bool,
}

impl DetectFlags {
    /// Centre and radius measured on a fully visible, refined rim.
    pub fn trusted(&self) -> bool {
        !(self.cut_by_border || self.cut_by_wall || self.unrefined)
    }
}

/// One detected grain in image coordinates (px).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DetectedGrain {
    pub u: f64,
    pub v: f64,
    pub radius: f64,
    pub flags: DetectFlags,
    /// Edge points the refined rim rests on (0 if unrefined).
    pub edge_points: usize,
    /// Rays the final fit cast across the rim, those its neighbours, the walls and the
    /// border do not block (0 if unrefined): `edge_points` over it is the share of the
    /// visible rim the fit rests on.
    pub rim_rays: usize,
    /// RMS distance of those points to the rim (px).
    pub edge_rms_px: f64,
    /// Standard error of the centre from the rim's fit (px; NaN if unrefined).
    pub centre_sigma_px: f64,
}

/// The share of a rim's unblocked rays with a clean edge point under which its fit is a
/// sparse rim. On the report's 1852-grain biaxial pictures stored as JPEG 90 (first picture)
/// it marks 20 of the 1848 refined rims, 7 of them flagged by nothing else, among those the
/// one wrong circle (2.4 px off) the other flags missed: the unflagged centres' RMS error goes
/// from 0.074 to 0.046 px. On the PNG it marks 1 rim, already flagged; the median share is
/// 0.52 there and 0.44 at JPEG 90, for small and large grains alike (docs/STAGES.md).
pub const SPARSE_RIM_SHARE: f64 = 0.25;

/// The standard error of a centre (px) above which a rim is uncertain: `run.log` names the
/// grain, `detection.csv` flags it, and detection fits it again from the disk its neighbours
/// box in. On the report's 1852-grain biaxial pictures the 51 first-picture centres above it
/// erred 0.25 px RMS, against 0.060 px over all (docs/STAGES.md).
pub const UNSURE_CENTRE_PX: f64 = 0.1;

/// Whether a rim fitted on `points` edge points of `rays` unblocked rays is sparse: so few of
/// a boxed grain's points can agree with each other on a wrong circle, and its centre sigma
/// not see it. Never for a coarse estimate (no rays).
pub fn sparse_rim(points: usize, rays: usize) -> bool {
    (points as f64) < SPARSE_RIM_SHARE * rays as f64
}

/// The grains of one picture and the threshold the coarse pass used.
#[derive(Debug, Clone)]
pub struct Detection {
    pub grains: Vec<DetectedGrain>,
    pub threshold: f32,
}

/// A picture in which no grains can be told from voids.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum DetectError {
    #[error("the region of interest holds no pixel of the picture")]
    EmptyRegion,
    #[error("the picture is uniform: no threshold separates grains from voids")]
    Uniform,
}

/// The coarse grain mask (inside the region), its width, height and threshold.
fn coarse_mask(
    pic: &Picture,
    region: Option<&Region>,
    opts: &DetectOptions,
) -> Result<(Vec<bool>, usize, usize, f32), DetectError> {
    let f = opts.coarse_factor;
    let mut coarse = binarise::block_max(pic, f);
    let (w, h) = (coarse.width, coarse.height);
    let inside: Vec<bool> = (0..w * h)
        .map(|i| {
            let (u, v) = (
                ((i % w) as f64 + 0.5) * f as f64,
                ((i / w) as f64 + 0.5) * f as f64,
            );
            region.is_none_or(|g| g.contains(u, v))
        })
        .collect();
    if !inside.iter().any(|&b| b) {
        return Err(DetectError::EmptyRegion);
    }
    let flat = flat_field(&coarse, &inside, opts);
    if let Some(flat) = &flat {
        flat.apply(&mut coarse);
    }
    let t = match opts.threshold {
        Some(t) => t as f32,
        None => binarise::otsu(&coarse.data, &inside).ok_or(DetectError::Uniform)?,
    };
    let raw: Vec<bool> = coarse
        .data
        .iter()
        .zip(&inside)
        .map(|(&x, &i)| i && x > t)
        .collect();
    // the pore between three touching disks of radius r holds a disk of radius 0.155 r: the
    // default closing (0.12 of the smallest radius) keeps every pore open
    let closing = opts.closing_radius_px.unwrap_or(0.12 * opts.min_radius_px);
    let k = (closing / f as f64).ceil() as usize;
    let closed = binarise::close(&raw, w, h, k);
    let mut mask: Vec<bool> = closed.iter().zip(&inside).map(|(&m, &i)| m && i).collect();
    // the pore between three touching disks of radius r has area (sqrt 3 - pi/2) r^2 = 0.16 r^2
    let max_hole = (0.1 * (opts.min_radius_px / f as f64).powi(2)).floor() as usize;
    let gain = flat.as_ref().map(|flat| &flat.gain);
    let pores = pore_blocks(pic, &coarse.data, &inside, (w, t, f), gain);
    let voids = pores.as_ref().map(|p| p.data.as_slice());
    binarise::fill_holes(&mut mask, &inside, (w, h), max_hole, voids);
    // clear the blocks that are mostly void: the closing and the block maximum fill the small
    // pores of a dense packing, and without them grains in contact merge and the distance
    // map's maxima fall between grains
    for (m, p) in mask.iter_mut().zip(voids.into_iter().flatten()) {
        *m &= !p;
    }
    Ok((mask, w, h, t))
}

/// The flat field of the block maxima when the options ask for one, over tiles 8 min_radius_px
/// wide; None when off or when no tile shows grain face (the picture is then thresholded raw).
fn flat_field(
    coarse: &binarise::Grid<f32>,
    inside: &[bool],
    opts: &DetectOptions,
) -> Option<FlatField> {
    if !opts.flat_field {
        return None;
    }
    let tile = (8.0 * opts.min_radius_px / opts.coarse_factor as f64).round() as usize;
    FlatField::estimate(coarse, inside, tile)
}

/// The blocks that are mostly void at full resolution (below the void level plus 3 noise
/// sigma; the void level is read off the blocks under the threshold); None if no block is.
/// With a flat field the void level and noise are read off the blocks it does not brighten
/// (gain <= 1), where its gain has not amplified the noise, if there are any.
fn pore_blocks(
    pic: &Picture,
    block_max: &[f32],
    inside: &[bool],
    (w, t, f): (usize, f32, usize),
    gain: Option<&binarise::Grid<f32>>,
) -> Option<binarise::Grid<bool>> {
    let dark: Vec<bool> = block_max
        .iter()
        .zip(inside)
        .map(|(&x, &i)| i && x <= t)
        .collect();
    let well_lit = gain.map(|g| -> Vec<bool> {
        dark.iter()
            .zip(&g.data)
            .map(|(&d, &g)| d && g <= 1.0)
            .collect()
    });
    let (void, noise) = well_lit
        .and_then(|d| binarise::void_level(pic, f, &d, w, gain))
        .or_else(|| binarise::void_level(pic, f, &dark, w, gain))?;
    Some(binarise::void_blocks(pic, f, (void, noise.max(1e-3)), gain))
}

/// Disks near `d` (whose rims could block its rays), excluding `d` itself.
fn neighbours(all: &[Disk], i: usize, reach: f64) -> Vec<Disk> {
    let d = all[i];
    all.iter()
        .enumerate()
        .filter(|(j, o)| {
            let (du, dv, near) = (o.u - d.u, o.v - d.v, d.r + o.r + reach);
            *j != i && du * du + dv * dv < near * near
        })
        .map(|(_, o)| *o)
        .collect()
}

/// How far beyond a guess's rim its rays may meet a neighbour's (px): refine's widest band and
/// the clearance.
fn ray_reach(guess: &Disk, p: &RayParams) -> f64 {
    p.band_px.max(p.band_per_radius * guess.r) + p.clearance_px + 1.0
}

/// The disks of `all` (a grain's neighbours, itself not among them) whose rims a guess's rays
/// may meet.
fn others_near(all: &[Disk]) -> impl Fn(&Disk, &RayParams) -> Vec<Disk> + '_ {
    move |g, p| {
        let reach = ray_reach(g, p);
        all.iter()
            .filter(|o| (o.u - g.u).hypot(o.v - g.v) < g.r + o.r + reach)
            .copied()
            .collect()
    }
}

/// Snap a radius to the nearest diameter class within tolerance.
fn snap(radius: f64, opts: &DetectOptions) -> Option<f64> {
    opts.diameter_classes_px
        .iter()
        .map(|d| 0.5 * d)
        .min_by(|a, b| (a - radius).abs().total_cmp(&(b - radius).abs()))
        .filter(|r| (2.0 * (r - radius)).abs() <= opts.snap_tolerance_px)
}

/// Flag a grain (refined rim `fit`, else the coarse estimate) and snap its radius.
fn finish(
    pic: &Picture,
    coarse: Disk,
    fit: Option<EdgeFit>,
    region: Option<&Region>,
    opts: &DetectOptions,
) -> DetectedGrain {
    let disk = fit.map_or(coarse, |f| f.disk);
    let mut flags = DetectFlags {
        unrefined: fit.is_none(),
        cut_by_border: disk.u - disk.r < 0.0
            || disk.v - disk.r < 0.0
            || disk.u + disk.r > pic.width as f64
            || disk.v + disk.r > pic.height as f64,
        cut_by_wall: region.is_some_and(|g| g.overhang(&disk) > 1.0),
        snapped: false,
    };
    // the classes are physical: through a lens, the ideal picture's radius is snapped and
    // shown at the lens's scale where the grain is
    let scale = opts
        .lens
        .map_or(1.0, |l| l.local_scale(l.undistort([disk.u, disk.v])));
    let mut radius = disk.r;
    if let Some(r) = snap(radius / scale, opts).filter(|_| !flags.unrefined) {
        radius = r * scale;
        flags.snapped = true;
    }
    DetectedGrain {
        u: disk.u,
        v: disk.v,
        radius,
        flags,
        edge_points: fit.map_or(0, |f| f.points),
        rim_rays: fit.map_or(0, |f| f.rays),
        edge_rms_px: fit.map_or(f64::NAN, |f| f.rms),
        centre_sigma_px: fit.map_or(f64::NAN, |f| f.centre_sigma),
    }
}

/// A grain between the rounds: its coarse estimate and its refined rim, if any.
#[derive(Clone, Copy)]
struct Estimate {
    coarse: Disk,
    fit: Option<EdgeFit>,
}

impl Estimate {
    fn disk(&self) -> Disk {
        self.fit.map_or(self.coarse, |f| f.disk)
    }
}

/// Refine every estimate against its neighbours' current disks, in parallel.
fn refine_round(
    pic: &Picture,
    est: &[Estimate],
    region: Option<&Region>,
    params: &RayParams,
) -> Vec<Estimate> {
    let disks: Vec<Disk> = est.iter().map(Estimate::disk).collect();
    (0..est.len())
        .into_par_iter()
        .map(|i| {
            // a candidate still unrefined that fails with the usual band gets a narrower one
            // (a small grain boxed in by its neighbours and a wall shows its rim on short rays
            // only), then one of half its radius (the distance map of a grain cut by a deep
            // speckle bay can put it far off), then that band about a disk half as large again
            // (a bay only ever shrinks the distance map's radius); the wide band first would
            // end its rays on the neighbours of a dense packing
            let d = disks[i];
            let short = short_rays(params);
            let wide = RayParams {
                band_per_radius: 0.5,
                ..*params
            };
            let grown = Disk { r: 1.5 * d.r, ..d };
            let tries: &[(Disk, RayParams)] = if est[i].fit.is_none() {
                &[(d, *params), (d, short), (d, wide), (grown, wide)]
            } else {
                &[(d, *params)]
            };
            let others_of = |guess: &Disk, p: &RayParams| {
                neighbours(&disks, i, guess.r - d.r + ray_reach(guess, p))
            };
            let fit = tries.iter().find_map(|(guess, p)| {
                refine::refine(pic, *guess, &others_of(guess, p), region, p)
            });
            let fit = fit.or_else(|| {
                if est[i].fit.is_some() {
                    return None;
                }
                refine_about_consensus(pic, d, &others_of, region, params)
            });
            let fit = fit.or(est[i].fit);
            Estimate { fit, ..est[i] }
        })
        .collect()
}

/// The last try at a rim that failed every band: the narrow band again about the circle most
/// of its edge points agree on (that of the usual band `params`, then of the narrow one). A
/// coarse disk a block off (small grains boxed in by a wall and neighbours) can leave too few
/// rays on the rim for a fit, though the consensus is right. `others_of` gives the disks near
/// a guess that its rays may meet.
fn refine_about_consensus(
    pic: &Picture,
    d: Disk,
    others_of: &dyn Fn(&Disk, &RayParams) -> Vec<Disk>,
    region: Option<&Region>,
    params: &RayParams,
) -> Option<EdgeFit> {
    let short = short_rays(params);
    [params, &short].into_iter().find_map(|p| {
        let better = refine::consensus(pic, d, &others_of(&d, p), region, p)?;
        refine::refine(pic, better, &others_of(&better, &short), region, &short)
    })
}

/// The narrow band of a retry (a small grain boxed in by its neighbours and a wall shows its
/// rim on short rays only).
fn short_rays(params: &RayParams) -> RayParams {
    RayParams {
        band_px: 0.7 * params.band_px,
        band_per_radius: 0.0,
        ..*params
    }
}

/// Drop estimates smaller than the minimum or whose centre lies inside a larger one already
/// kept (two candidates that converged on one rim).
fn deduplicate(mut est: Vec<Estimate>, min_radius: f64) -> Vec<Estimate> {
    est.retain(|e| e.disk().r >= min_radius);
    est.sort_by(|a, b| b.disk().r.total_cmp(&a.disk().r));
    let mut kept: Vec<Estimate> = Vec::with_capacity(est.len());
    for e in est {
        let d = e.disk();
        if !kept.iter().any(|k| {
            let k = k.disk();
            let (du, dv) = (k.u - d.u, k.v - d.v);
            du * du + dv * dv < k.r * k.r
        }) {
            kept.push(e);
        }
    }
    kept
}

/// What the second looks of [`boxed`] share: the picture, its coarse grain mask, the region,
/// the rays and the smallest radius a grain may have.
struct SecondLook<'a> {
    pic: &'a Picture,
    mask: &'a boxed::CoarseMask<'a>,
    region: Option<&'a Region>,
    params: &'a RayParams,
    min_radius: f64,
}

impl SecondLook<'_> {
    /// The disk `others` box in about `seed`, if it is a grain, and its rim fitted from there.
    fn boxed(&self, seed: Disk, others: &[Disk]) -> Option<(Disk, Option<EdgeFit>)> {
        let (pic, mask, region) = (self.pic, self.mask, self.region);
        boxed::boxed_grain(
            pic,
            mask,
            seed,
            others,
            region,
            self.params,
            self.min_radius,
        )
    }

    /// The grains that the estimates `kept` box in about the unrefined candidates `seeds`,
    /// one per gap.
    fn boxed_in(&self, kept: &[Estimate], seeds: &[Estimate]) -> Vec<Estimate> {
        let disks: Vec<Disk> = kept.iter().map(Estimate::disk).collect();
        let found: Vec<Estimate> = seeds
            .par_iter()
            .filter_map(|s| {
                let (coarse, fit) = self.boxed(s.coarse, &disks)?;
                Some(Estimate { coarse, fit })
            })
            .collect();
        deduplicate(found, self.min_radius)
    }

    /// The large candidates left unrefined (kept in any case): one whose refined neighbours
    /// box in a disk whose rim can be fitted (from it, or about its consensus circle) is moved
    /// there. A coarse estimate a block or two off and small leaves too few clean rays,
    /// whatever the grain's size.
    fn rescue_boxed(&self, kept: &mut [Estimate]) {
        let refined: Vec<Disk> = kept
            .iter()
            .filter(|e| e.fit.is_some())
            .map(Estimate::disk)
            .collect();
        let others_of = others_near(&refined);
        kept.par_iter_mut()
            .filter(|e| e.fit.is_none())
            .for_each(|e| {
                let Some((gap, fit)) = self.boxed(e.coarse, &refined) else {
                    return;
                };
                let fit = fit.or_else(|| {
                    refine_about_consensus(self.pic, gap, &others_of, self.region, self.params)
                });
                if fit.is_some() {
                    *e = Estimate { coarse: gap, fit };
                }
            });
    }

    /// Uncertain rims ([`unsure_rim`]): refitted from the disk their neighbours box in, and
    /// moved there if that fit is [`better`]. A small grain boxed in by its neighbours shows
    /// its rim on few rays, and from a start a block off its few edge points can agree on a
    /// wrong circle (on the report's 1852-grain pictures stored as JPEG 90, one 2.4 px off on
    /// 20 of its 82 rays; from the boxed disk its rim shows 29 % of its rays and lies 0.04 px
    /// from the truth). Over those pictures' first picture it takes the centre RMS from 0.060
    /// to 0.056 px (PNG) and from 0.126 to 0.060 px (JPEG 90; docs/STAGES.md).
    fn rescue_unsure(&self, kept: &mut [Estimate]) {
        let disks: Vec<Disk> = kept.iter().map(Estimate::disk).collect();
        let moved: Vec<Option<Estimate>> = (0..kept.len())
            .into_par_iter()
            .map(|i| {
                let fit = kept[i].fit.filter(unsure_rim)?;
                // those `boxed` looks at: centres within their radius and twice the seed's
                let others = neighbours(&disks, i, fit.disk.r);
                let (gap, new) = self.boxed(fit.disk, &others)?;
                let new = new.filter(|n| better(n, &fit))?;
                Some(Estimate {
                    coarse: gap,
                    fit: Some(new),
                })
            })
            .collect();
        for (e, m) in kept.iter_mut().zip(moved) {
            if let Some(m) = m {
                *e = m;
            }
        }
    }
}

/// A rim fit whose centre is uncertain: a sparse rim, or a centre sigma over
/// [`UNSURE_CENTRE_PX`].
fn unsure_rim(f: &EdgeFit) -> bool {
    sparse_rim(f.points, f.rays) || f.centre_sigma > UNSURE_CENTRE_PX
}

/// Whether the second look's fit `new` is better than `old`: not sparse, and on a larger
/// share of its rays than a sparse `old`, or with a smaller centre sigma than another (a
/// stricter rule, the new fit not uncertain at all, keeps a third of the gain: docs/STAGES.md).
fn better(new: &EdgeFit, old: &EdgeFit) -> bool {
    let share = |f: &EdgeFit| f.points as f64 / f.rays.max(1) as f64;
    !sparse_rim(new.points, new.rays)
        && if sparse_rim(old.points, old.rays) {
            share(new) > share(old)
        } else {
            new.centre_sigma < old.centre_sigma
        }
}

/// Refinement rounds against the refined neighbours: each frees the rays near contacts that
/// the previous round's rims still blocked or biased (on the shipped sample the second round
/// takes the centre error RMS from 0.089 to 0.056 px; a third changes it by < 0.001 px).
const NARROW_ROUNDS: usize = 2;

/// The rays of the rounds against refined neighbours: a narrow band, 1 px clearance.
fn narrow_rays(opts: &DetectOptions) -> RayParams {
    RayParams {
        spacing_px: opts.ray_spacing_px,
        band_px: 7.0,
        band_per_radius: 0.0,
        min_points: opts.min_edge_points,
        clearance_px: 1.0,
        lens: opts.lens,
    }
}

/// Detect the grains of a picture; `region` (the inside of the walls) limits the search.
/// `opts` must be valid ([`DetectOptions::validate`]). Candidates under twice the minimum
/// radius whose rim cannot be refined are dropped (necks and pores of the coarse mask) unless
/// their refined neighbours box a grain in there ([`boxed`]); larger ones are kept, moved to
/// the disk their refined neighbours box in where its rim can be fitted there, else flagged
/// `unrefined`; an uncertain rim (sparse, or its centre sigma over 0.1 px) is fitted again
/// from the disk its neighbours box in (`SecondLook::rescue_unsure`). Refinement rounds: the first
/// against the coarse neighbours (wide band, wide clearance), then `NARROW_ROUNDS` against
/// the refined ones (narrow band, 1 px clearance), which free the rays near contacts.
pub fn detect(
    pic: &Picture,
    region: Option<&Region>,
    opts: &DetectOptions,
) -> Result<Detection, DetectError> {
    let (mask, w, h, threshold) = coarse_mask(pic, region, opts)?;
    let f = opts.coarse_factor as f64;
    let coarse: Vec<Estimate> = distance::candidates(&mask, w, h, opts.min_radius_px / f)
        .into_iter()
        .map(|c| Estimate {
            coarse: Disk {
                u: c.x * f,
                v: c.y * f,
                r: c.radius * f,
            },
            fit: None,
        })
        .collect();
    let wide = RayParams {
        spacing_px: opts.ray_spacing_px,
        band_px: opts.edge_search_px,
        band_per_radius: 0.2,
        min_points: opts.min_edge_points,
        clearance_px: 3.0,
        lens: opts.lens,
    };
    let first = deduplicate(
        refine_round(pic, &coarse, region, &wide),
        opts.min_radius_px,
    );
    let narrow = narrow_rays(opts);
    let mut second = first;
    for _ in 0..NARROW_ROUNDS {
        second = deduplicate(
            refine_round(pic, &second, region, &narrow),
            opts.min_radius_px,
        );
    }
    // a small candidate whose rim shows no clean edge is a neck or pore of the coarse mask,
    // unless its refined neighbours box a grain in about it
    let (mut kept, unrefined): (Vec<Estimate>, Vec<Estimate>) = second
        .into_iter()
        .partition(|e| e.fit.is_some() || e.coarse.r >= 2.0 * opts.min_radius_px);
    let mask = boxed::CoarseMask {
        data: &mask,
        width: w,
        factor: opts.coarse_factor,
    };
    let look = SecondLook {
        pic,
        mask: &mask,
        region,
        params: &narrow,
        min_radius: opts.min_radius_px,
    };
    look.rescue_boxed(&mut kept);
    look.rescue_unsure(&mut kept);
    let boxed = look.boxed_in(&kept, &unrefined);
    kept.extend(boxed);
    let mut grains: Vec<DetectedGrain> = kept
        .iter()
        .map(|e| finish(pic, e.coarse, e.fit, region, opts))
        .collect();
    grains.sort_by(|a, b| a.v.total_cmp(&b.v).then(a.u.total_cmp(&b.u)));
    Ok(Detection { grains, threshold })
}

/// Each disk's rim fitted again in another picture of a sequence, from where tracking put it
/// (the fit, with its centre's error): the narrow round of [`detect`], the other disks as its
/// neighbours; None where the rim gives no clean fit. Used to average each grain's detection over the pictures
/// ([`average`]).
pub fn refit(
    pic: &Picture,
    disks: &[Disk],
    region: Option<&Region>,
    opts: &DetectOptions,
) -> Vec<Option<EdgeFit>> {
    let narrow = narrow_rays(opts);
    let reach = narrow.band_px + narrow.clearance_px + 1.0;
    (0..disks.len())
        .into_par_iter()
        .map(|i| {
            let others = neighbours(disks, i, reach);
            refine::refine(pic, disks[i], &others, region, &narrow)
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::synth::render::{RenderOptions, Scene, render, touching_disks};

    /// Matches of truth disks to detections: (truth index, detection index) within 3 px.
    fn matches(truth: &[[f64; 3]], found: &[DetectedGrain]) -> Vec<(usize, usize)> {
        truth
            .iter()
            .enumerate()
            .filter_map(|(i, t)| {
                found
                    .iter()
                    .position(|g| (g.u - t[0]).hypot(g.v - t[1]) < 3.0)
                    .map(|j| (i, j))
            })
            .collect()
    }

    fn rms(v: impl Iterator<Item = f64>) -> f64 {
        let v: Vec<f64> = v.collect();
        (v.iter().map(|x| x * x).sum::<f64>() / v.len() as f64).sqrt()
    }

    /// 40 touching speckled disks (R 30-80 px) in a 1000 x 800 picture, and their truth.
    fn touching_scene() -> (Vec<[f64; 3]>, Picture) {
        let (w, h) = (1000usize, 800usize);
        let truth = touching_disks(w as f64, h as f64, (30.0, 80.0), 40, 0.1, 6.0, 11);
        let pic = render(
            &Scene::of_pixel_disks(&truth, w, h, 1e-4),
            &RenderOptions::default(),
        );
        (truth, pic)
    }

    #[test]
    fn touching_speckled_grains_are_all_found_to_sub_pixel_accuracy() {
        let (truth, pic) = touching_scene();
        let det = detect(&pic, None, &DetectOptions::default()).unwrap();
        let m = matches(&truth, &det.grains);
        assert_eq!(m.len(), truth.len(), "found {} of {}", m.len(), truth.len());
        assert_eq!(det.grains.len(), truth.len(), "spurious grains");
        let centre = rms(m
            .iter()
            .map(|&(i, j)| (det.grains[j].u - truth[i][0]).hypot(det.grains[j].v - truth[i][1])));
        let radius = rms(m.iter().map(|&(i, j)| det.grains[j].radius - truth[i][2]));
        eprintln!(
            "{} grains: centre RMS {centre:.4} px, radius RMS {radius:.4} px",
            truth.len()
        );
        assert!(m.iter().all(|&(_, j)| det.grains[j].flags.trusted()));
        assert!(centre <= 0.05, "centre RMS {centre} px");
        assert!(radius <= 0.1, "radius RMS {radius} px");
    }

    /// (found and trusted, centre RMS, radius RMS) of a detection against the truth.
    fn score(truth: &[[f64; 3]], det: &Detection) -> (usize, f64, f64) {
        let m: Vec<(usize, usize)> = matches(truth, &det.grains)
            .into_iter()
            .filter(|&(_, j)| det.grains[j].flags.trusted())
            .collect();
        let centre = rms(m
            .iter()
            .map(|&(i, j)| (det.grains[j].u - truth[i][0]).hypot(det.grains[j].v - truth[i][1])));
        let radius = rms(m.iter().map(|&(i, j)| det.grains[j].radius - truth[i][2]));
        (m.len(), centre, radius)
    }

    #[test]
    fn the_flat_field_finds_every_grain_under_a_lamp_on_one_side_and_vignetting() {
        let (w, h) = (1000usize, 800usize);
        let truth = touching_disks(w as f64, h as f64, (30.0, 80.0), 40, 0.1, 6.0, 11);
        let scene = Scene::of_pixel_disks(&truth, w, h, 1e-4);
        let mut lost_raw = 0;
        for (gradient, vignetting) in [(0.8, 0.0), (0.7, 0.3), (0.6, 0.5), (0.0, 0.8)] {
            let lit = RenderOptions {
                light_gradient: gradient,
                vignetting,
                ..RenderOptions::default()
            };
            let pic = render(&scene, &lit);
            let flat = detect(&pic, None, &DetectOptions::default()).unwrap();
            let raw = DetectOptions {
                flat_field: false,
                ..DetectOptions::default()
            };
            let raw = detect(&pic, None, &raw).unwrap();
            let (found, centre, radius) = score(&truth, &flat);
            let (found_raw, ..) = score(&truth, &raw);
            eprintln!(
                "gradient {gradient}, vignetting {vignetting}: {found} of {} found and trusted \
                 (centre RMS {centre:.4} px, radius RMS {radius:.4} px), {} detections; \
                 {found_raw} without the flat field",
                truth.len(),
                flat.grains.len()
            );
            assert_eq!(found, truth.len(), "found {found} of {}", truth.len());
            assert_eq!(flat.grains.len(), truth.len(), "spurious grains");
            assert!(centre <= 0.05, "centre RMS {centre} px");
            assert!(radius <= 0.1, "radius RMS {radius} px");
            lost_raw += truth.len() - found_raw;
        }
        // the darkest corners get a fifth of the light; the raw picture's one threshold loses
        // grains on the dark side (6, 2, 2 and 0 here), so these scenes test the flat field
        assert!(lost_raw > 0, "the raw threshold found every grain");
    }

    #[test]
    fn a_rim_refitted_from_a_tracked_position_off_by_a_third_of_a_pixel_finds_the_grain() {
        let (truth, pic) = touching_scene();
        let tracked: Vec<Disk> = truth
            .iter()
            .map(|t| Disk {
                u: t[0] + 0.3,
                v: t[1] - 0.2,
                r: t[2] + 0.1,
            })
            .collect();
        let fits = refit(&pic, &tracked, None, &DetectOptions::default());
        assert!(fits.iter().all(Option::is_some), "every rim refitted");
        let centre = rms(fits
            .iter()
            .zip(&truth)
            .map(|(f, t)| (f.unwrap().disk.u - t[0]).hypot(f.unwrap().disk.v - t[1])));
        let radius = rms(fits
            .iter()
            .zip(&truth)
            .map(|(f, t)| f.unwrap().disk.r - t[2]));
        assert!(centre <= 0.05, "centre RMS {centre} px");
        assert!(radius <= 0.1, "radius RMS {radius} px");
    }

    /// Paint a speckle-gray disk (the renderer's blob level, 0.1) into a picture.
    fn paint_blob(pic: &mut Picture, (u, v, r): (f64, f64, f64)) {
        for row in (v - r).floor() as usize..(v + r).ceil() as usize {
            for col in (u - r).floor() as usize..(u + r).ceil() as usize {
                if (col as f64 + 0.5 - u).hypot(row as f64 + 0.5 - v) < r {
                    pic.data[row * pic.width + col] = 0.1;
                }
            }
        }
    }

    #[test]
    fn a_large_speckle_cluster_inside_a_grain_is_not_a_pore() {
        // a cluster of blobs covering 4 x 4 coarse blocks, well inside the rims, punches a
        // hole in the block-maximum mask larger than a pore of the smallest grains: unless it
        // is filled, the distance map's maximum moves off the centre, below the minimum radius
        // on the small grain (not found)
        let truth = [
            [150.0, 150.0, 66.7],
            [150.0 + 66.7 + 26.6, 150.0, 26.7],
            [150.0, 150.0 + 66.7 + 39.9, 40.0],
        ];
        let (w, h) = (320usize, 320usize);
        let mut pic = render(
            &Scene::of_pixel_disks(&truth, w, h, 1e-4),
            &RenderOptions::default(),
        );
        paint_blob(&mut pic, (150.0, 118.0, 9.0));
        paint_blob(&mut pic, (243.4, 144.0, 8.0));
        let opts = DetectOptions::default();
        let det = detect(&pic, None, &opts).unwrap();
        let m = matches(&truth, &det.grains);
        assert_eq!(m.len(), truth.len(), "{:?}", det.grains);
        for &(i, j) in &m {
            let (g, t) = (&det.grains[j], truth[i]);
            assert!(g.flags.trusted(), "{g:?}");
            assert!(
                (g.u - t[0]).hypot(g.v - t[1]) < 0.1 && (g.radius - t[2]).abs() < 0.1,
                "{g:?} vs {t:?}"
            );
        }
    }

    #[test]
    fn small_grains_boxed_in_by_their_neighbours_are_found() {
        // two neighbourhoods of the 1852-grain pixel scene (kappa 1000, state 0), same ids
        // (speckle patterns) and render settings: the first grain of each, R 26.7 px, touches
        // four or five neighbours, and from its coarse estimate (3 px off, 2.7 px small) its
        // rim shows too few clean edge points
        let scenes: [&[(u64, [f64; 3])]; 2] = [
            &[
                (147, [160.219, 160.595, 26.667]),
                (268, [147.549, 108.862, 26.667]),
                (292, [242.420, 153.683, 26.667]),
                (497, [181.797, 68.077, 26.667]),
                (559, [198.553, 123.755, 26.667]),
                (604, [109.031, 145.726, 26.667]),
                (831, [91.050, 73.882, 40.000]),
                (863, [247.545, 78.776, 40.000]),
                (1317, [210.156, 219.433, 46.667]),
                (1457, [116.854, 219.482, 46.667]),
            ],
            &[
                (169, [160.302, 160.961, 26.667]),
                (124, [282.123, 172.505, 26.667]),
                (187, [192.070, 203.661, 26.667]),
                (591, [229.100, 165.275, 26.667]),
                (747, [47.683, 125.618, 26.667]),
                (773, [239.566, 227.847, 26.667]),
                (985, [113.196, 113.814, 40.000]),
                (1243, [102.053, 205.426, 46.667]),
                (1397, [198.419, 98.445, 46.667]),
            ],
        ];
        let opts = DetectOptions {
            min_radius_px: 20.0,
            ..DetectOptions::default()
        };
        for grains in scenes {
            let disks: Vec<[f64; 3]> = grains.iter().map(|g| g.1).collect();
            let mut scene = Scene::of_pixel_disks(&disks, 320, 300, 1.5e-4);
            for (g, &(id, _)) in scene.grains.iter_mut().zip(grains) {
                g.id = id;
            }
            let pic = render(&scene, &RenderOptions::default());
            let det = detect(&pic, None, &opts).unwrap();
            let spurious = det
                .grains
                .iter()
                .filter(|g| !disks.iter().any(|t| (g.u - t[0]).hypot(g.v - t[1]) < 1.0));
            assert_eq!(spurious.count(), 0, "{:?}", det.grains);
            let t = disks[0];
            let g = det
                .grains
                .iter()
                .find(|g| (g.u - t[0]).hypot(g.v - t[1]) < 1.0)
                .unwrap_or_else(|| panic!("{t:?} not found in {:?}", det.grains));
            assert!(g.flags.trusted(), "{g:?}");
            assert!(
                (g.u - t[0]).hypot(g.v - t[1]) < 0.3 && (g.radius - t[2]).abs() < 0.2,
                "{g:?} vs {t:?}"
            );
        }
    }

    #[test]
    fn a_sparse_wrong_circle_is_fitted_again_from_the_disk_its_neighbours_box_in() {
        // the neighbourhood of grain 728 (R 26.7 px, boxed in by four neighbours) in the
        // 1852-grain pixel scene (kappa 1000, state 0): stored as JPEG 90 there, its rim fit
        // rested on 20 of its 82 unblocked rays and lay 2.4 px off, its radius 1.6 px short.
        // Here that fit is put in place of the right one, and the second look must find the
        // grain again from the disk its neighbours box in.
        let grains: [(u64, [f64; 3]); 49] = [
            (728, [240.929, 241.676, 26.667]),
            (47, [254.231, 293.201, 26.667]),
            (115, [201.039, 277.046, 26.667]),
            (1385, [176.564, 206.967, 46.667]),
            (1698, [334.010, 244.812, 66.667]),
            (524, [290.600, 332.324, 26.667]),
            (1431, [217.490, 356.520, 46.667]),
            (855, [140.280, 304.431, 40.000]),
            (1641, [283.492, 121.689, 66.667]),
            (446, [111.243, 244.421, 26.667]),
            (601, [164.343, 134.679, 26.667]),
            (407, [343.720, 337.702, 26.667]),
            (330, [195.277, 91.287, 26.667]),
            (240, [149.211, 383.593, 26.667]),
            (1256, [308.069, 403.620, 46.667]),
            (1415, [395.163, 145.807, 46.667]),
            (1822, [74.211, 158.750, 66.667]),
            (1063, [46.886, 261.874, 40.000]),
            (1249, [436.630, 292.025, 46.667]),
            (1253, [78.045, 364.716, 46.667]),
            (684, [251.346, 34.323, 26.667]),
            (1225, [225.917, 449.344, 46.667]),
            (50, [195.641, 37.984, 26.667]),
            (1277, [404.088, 379.387, 46.667]),
            (416, [453.907, 220.824, 26.667]),
            (1086, [99.545, 54.726, 40.000]),
            (1275, [133.012, 457.332, 46.667]),
            (544, [293.671, 1.932, 26.667]),
            (202, [-6.472, 205.510, 26.667]),
            (1171, [0.079, 326.900, 40.000]),
            (1724, [382.860, 29.173, 66.667]),
            (576, [143.845, 4.699, 26.667]),
            (3, [450.291, 93.631, 26.667]),
            (762, [501.188, 255.921, 26.667]),
            (1351, [488.437, 156.204, 46.667]),
            (586, [62.818, 436.436, 26.667]),
            (1400, [376.207, 468.347, 46.667]),
            (1412, [294.221, 512.828, 46.667]),
            (846, [-31.340, 143.724, 40.000]),
            (1562, [8.302, 66.694, 46.667]),
            (1681, [218.000, -52.601, 66.667]),
            (578, [61.929, 490.727, 26.667]),
            (1451, [471.239, 444.274, 46.667]),
            (1706, [533.910, 349.457, 66.667]),
            (1556, [78.756, -39.950, 46.667]),
            (1438, [519.317, 68.150, 46.667]),
            (1693, [-30.177, 429.727, 66.667]),
            (1329, [485.518, -18.730, 46.667]),
            (1074, [-5.209, -18.783, 40.000]),
        ];
        let disks: Vec<[f64; 3]> = grains.iter().map(|g| g.1).collect();
        let mut scene = Scene::of_pixel_disks(&disks, 480, 480, 1.5e-4);
        for (g, &(id, _)) in scene.grains.iter_mut().zip(&grains) {
            g.id = id;
        }
        let pic = render(&scene, &RenderOptions::default());
        let opts = DetectOptions {
            min_radius_px: 20.0,
            ..DetectOptions::default()
        };
        let near = |g: &DetectedGrain, t: [f64; 3]| (g.u - t[0]).hypot(g.v - t[1]) < 1.0;
        let t = disks[0];
        let found = detect(&pic, None, &opts).unwrap().grains;
        let mut kept: Vec<Estimate> = found
            .iter()
            .map(|g| {
                let disk = Disk {
                    u: g.u,
                    v: g.v,
                    r: g.radius,
                };
                let fit = EdgeFit {
                    disk,
                    points: g.edge_points,
                    rays: g.rim_rays,
                    rms: g.edge_rms_px,
                    centre_sigma: g.centre_sigma_px,
                };
                Estimate {
                    coarse: disk,
                    fit: Some(fit),
                }
            })
            .collect();
        let k = found
            .iter()
            .position(|g| near(g, t))
            .expect("grain 728 found");
        let wrong = Disk {
            u: t[0] - 1.06,
            v: t[1] + 2.17,
            r: t[2] - 1.63,
        };
        kept[k].fit = Some(EdgeFit {
            disk: wrong,
            points: 20,
            rays: 82,
            rms: 0.25,
            centre_sigma: 0.092,
        });
        let (mask, w, _, _) = coarse_mask(&pic, None, &opts).unwrap();
        let mask = boxed::CoarseMask {
            data: &mask,
            width: w,
            factor: opts.coarse_factor,
        };
        let look = SecondLook {
            pic: &pic,
            mask: &mask,
            region: None,
            params: &narrow_rays(&opts),
            min_radius: opts.min_radius_px,
        };
        look.rescue_unsure(&mut kept);
        let fixed = kept[k].fit.expect("refitted");
        let error = (fixed.disk.u - t[0]).hypot(fixed.disk.v - t[1]);
        assert!(
            error < 0.3 && (fixed.disk.r - t[2]).abs() < 0.2,
            "{fixed:?} vs {t:?}"
        );
        assert!(!sparse_rim(fixed.points, fixed.rays), "{fixed:?}");
        // the others are left as they were
        let moved = (0..kept.len()).filter(|&i| {
            i != k
                && kept[i].disk()
                    != Disk {
                        u: found[i].u,
                        v: found[i].v,
                        r: found[i].radius,
                    }
        });
        assert_eq!(moved.count(), 0);
    }

    #[test]
    fn grains_cut_by_the_border_or_a_wall_are_flagged() {
        let (w, h) = (500usize, 400usize);
        // one grain cut by the left border, one reaching beyond the right wall, one touching
        // the bottom wall (fully visible), one free
        let truth = [
            [20.0, 200.0, 45.0],
            [415.0, 120.0, 40.0],
            [250.0, 309.9, 40.0],
            [230.0, 150.0, 50.0],
        ];
        let mut scene = Scene::of_pixel_disks(&truth, w, h, 1e-4);
        let walls = Walls {
            x_left: 0.0,
            x_right: 430.0 * 1e-4,
            y_bottom: (400.0 - 350.0) * 1e-4,
            y_top: 400.0 * 1e-4,
        };
        scene.walls = Some(walls);
        let pic = render(&scene, &RenderOptions::default());
        let region = Region::from_walls(&walls, &scene.frame);
        assert!((region.u_max - 430.0).abs() < 1e-9 && (region.v_max - 350.0).abs() < 1e-9);
        let det = detect(&pic, Some(&region), &DetectOptions::default()).unwrap();
        let find = |t: &[f64; 3]| {
            det.grains
                .iter()
                .find(|g| (g.u - t[0]).hypot(g.v - t[1]) < 5.0)
                .unwrap_or_else(|| panic!("{t:?} not found in {:?}", det.grains))
        };
        assert!(find(&truth[0]).flags.cut_by_border, "{:?}", find(&truth[0]));
        assert!(find(&truth[1]).flags.cut_by_wall, "{:?}", find(&truth[1]));
        for t in &truth[2..] {
            let g = find(t);
            assert!(g.flags.trusted(), "{g:?}");
            assert!(
                (g.u - t[0]).hypot(g.v - t[1]) < 0.1 && (g.radius - t[2]).abs() < 0.1,
                "{g:?}"
            );
        }
        assert_eq!(det.grains.len(), 4, "{:?}", det.grains);
    }

    #[test]
    fn radii_snap_to_diameter_classes_within_tolerance() {
        let opts = DetectOptions {
            diameter_classes_px: vec![80.0, 120.0],
            snap_tolerance_px: 1.0,
            ..DetectOptions::default()
        };
        assert_eq!(snap(40.3, &opts), Some(40.0));
        assert_eq!(snap(59.6, &opts), Some(60.0));
        assert_eq!(snap(41.0, &opts), None);
    }

    #[test]
    fn bad_options_name_the_key() {
        assert!(DetectOptions::default().validate().is_ok());
        let e = DetectOptions {
            coarse_factor: 0,
            ..DetectOptions::default()
        };
        assert_eq!(e.validate().unwrap_err().key, "coarse_factor");
        let e = DetectOptions {
            threshold: Some(1.5),
            ..DetectOptions::default()
        };
        assert_eq!(e.validate().unwrap_err().key, "threshold");
        let e = DetectOptions {
            diameter_classes_px: vec![80.0, -1.0],
            ..DetectOptions::default()
        };
        assert_eq!(e.validate().unwrap_err().key, "diameter_classes_px");
        let parsed: Result<DetectOptions, _> = toml::from_str("min_radius = 3");
        assert!(parsed.unwrap_err().to_string().contains("min_radius"));
        let parsed: DetectOptions = toml::from_str("threshold = 0.3\ncoarse_factor = 2").unwrap();
        assert_eq!((parsed.threshold, parsed.coarse_factor), (Some(0.3), 2));
    }

    #[test]
    fn a_uniform_picture_is_an_error_not_an_empty_success() {
        let pic = Picture::filled(64, 64, 0.5);
        assert_eq!(
            detect(&pic, None, &DetectOptions::default()).unwrap_err(),
            DetectError::Uniform
        );
        let off = Region {
            u_min: 100.0,
            u_max: 200.0,
            v_min: 0.0,
            v_max: 10.0,
            exact: None,
        };
        assert_eq!(
            detect(&pic, Some(&off), &DetectOptions::default()).unwrap_err(),
            DetectError::EmptyRegion
        );
    }

    #[test]
    fn through_a_lens_the_ideal_radius_is_snapped_to_its_physical_class() {
        // a grain near a corner of a picture taken through a 2 % barrel, whose radius in the
        // ideal picture is 25.3 px; the class is 50 px across in the ideal picture
        let (w, h): (f64, f64) = (1200.0, 1000.0);
        let lens = crate::frame::Lens::radial(-0.02, 0.5 * w.hypot(h), (w, h));
        let (u, v) = (150.0, 140.0);
        let scale = lens.local_scale(lens.undistort([u, v]));
        assert!(
            scale < 0.99,
            "scale {scale}: the test needs a strong lens there"
        );
        let fit = EdgeFit {
            disk: Disk {
                u,
                v,
                r: 25.3 * scale,
            },
            points: 100,
            rays: 150,
            rms: 0.05,
            centre_sigma: 0.01,
        };
        let opts = DetectOptions {
            diameter_classes_px: vec![50.0],
            lens: Some(lens),
            ..DetectOptions::default()
        };
        let pic = Picture::filled(w as usize, h as usize, 0.0);
        let g = finish(&pic, fit.disk, Some(fit), None, &opts);
        assert!(g.flags.snapped);
        assert!((g.radius - 25.0 * scale).abs() < 1e-12, "{}", g.radius);
        let frame = PixelFrame {
            pixel_size_m: 1e-4,
            height_px: h,
            lens: Some(lens),
            roll: None,
            perspective: None,
        };
        let radius_m = frame.length_to_metres(g.u, g.v, g.radius);
        assert!((radius_m - 25.0e-4).abs() < 1e-15, "{radius_m}");
    }
}
