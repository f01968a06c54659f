//! Speckle photographs of a scene of disks: the pictures the detection and tracking stages judge.
//!
//! Each grain carries its own speckle pattern fixed in its body frame: a Poisson set of black
//! disks ("blobs") on a white face, seeded by the grain id, with a density chosen so that the
//! blobs cover `fill_fraction` of the face (coverage of a Boolean disk model is 1 - exp(-lambda
//! pi r^2)). Voids are dark and the walls (the region outside the walls' inner faces) are drawn
//! in their own gray or left as void.
//!
//! A pixel is the mean of `supersample` x `supersample` point evaluations of the continuous scene
//! at its sub-pixel points, each point mapped into the body frame of the grain under it, so any
//! sub-pixel translation and any rotation is rendered exactly, never by warping a picture. Each
//! point edge (grain rim, blob rim) is given the coverage of a sample cell across it (a linear
//! ramp one sample spacing wide), which makes the pixel values continuous in the grain's pose.
//! Optional optics (a Gaussian blur) and camera noise (Gaussian, then quantisation to the bit
//! depth) follow. Rows are rendered in parallel; a cell grid over the picture lets each point
//! test only nearby grains, and each grain's blobs are bucketed on a small body-frame grid so a
//! point tests only the few blobs near it.

use std::f64::consts::PI;
use std::path::Path;

use rand::{Rng, SeedableRng};
use rand_distr::{Distribution, Poisson, StandardNormal};
use rand_pcg::Pcg64;
use rayon::prelude::*;
use serde::Deserialize;

use crate::frame::{PixelFrame, Vec2, Walls};
use crate::io::image::{BitDepth, Picture, PictureError, PictureFormat, write_gray};

/// The `[render]` table of a synth TOML.
#[derive(Deserialize, Clone, Debug, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct RenderOptions {
    /// Point evaluations per pixel along each axis (>= 4).
    pub supersample: u32,
    /// Radius of a speckle blob (px).
    pub speckle_radius_px: f64,
    /// Fraction of a grain's face covered by black blobs (0 = plain face, about 0.5 normal).
    pub fill_fraction: f64,
    /// Standard deviation of the optical Gaussian blur (px); 0 = none.
    pub blur_sigma_px: f64,
    /// Standard deviation of the Gaussian camera noise, in gray levels of 255.
    pub noise_sigma: f64,
    /// Bits per sample of the written picture: 8 or 16.
    pub bit_depth: BitDepth,
    /// File format: "png" or "tiff".
    pub format: PictureFormat,
    /// Gray level (0..1) of a grain's white face.
    pub grain_level: f64,
    /// Gray level (0..1) of the black speckle blobs.
    pub speckle_level: f64,
    /// Gray level (0..1) of the voids between grains.
    pub void_level: f64,
    /// Gray level (0..1) of the walls.
    pub wall_level: f64,
    /// Draw the walls (the region outside their inner faces); false leaves it as void.
    pub draw_walls: bool,
    /// Seed of the speckle patterns (mixed with each grain id) and of the camera noise.
    pub seed: u64,
}

impl Default for RenderOptions {
    fn default() -> Self {
        RenderOptions {
            supersample: 4,
            speckle_radius_px: 3.0,
            fill_fraction: 0.5,
            blur_sigma_px: 0.5,
            noise_sigma: 2.0,
            bit_depth: BitDepth::Eight,
            format: PictureFormat::Png,
            grain_level: 0.9,
            speckle_level: 0.1,
            void_level: 0.03,
            wall_level: 0.5,
            draw_walls: true,
            seed: 1,
        }
    }
}

/// A `[render]` value out of range; names the key.
#[derive(Debug, thiserror::Error, PartialEq)]
#[error("[render] {key}: {message}")]
pub struct RenderOptionError {
    pub key: &'static str,
    pub message: String,
}

impl RenderOptions {
    /// Check every value's range; the error names the offending key.
    pub fn validate(&self) -> Result<(), RenderOptionError> {
        let bad = |key, message: String| Err(RenderOptionError { key, message });
        if self.supersample < 4 || self.supersample > 32 {
            return bad(
                "supersample",
                format!("must be 4..=32 per axis, got {}", self.supersample),
            );
        }
        if !(self.speckle_radius_px >= 0.5 && self.speckle_radius_px <= 1000.0) {
            return bad(
                "speckle_radius_px",
                format!("must be 0.5..=1000 px, got {}", self.speckle_radius_px),
            );
        }
        if !(0.0..=0.95).contains(&self.fill_fraction) {
            return bad(
                "fill_fraction",
                format!("must be 0..=0.95, got {}", self.fill_fraction),
            );
        }
        if !(0.0..=50.0).contains(&self.blur_sigma_px) {
            return bad(
                "blur_sigma_px",
                format!("must be 0..=50 px, got {}", self.blur_sigma_px),
            );
        }
        if !(0.0..=255.0).contains(&self.noise_sigma) {
            return bad(
                "noise_sigma",
                format!("must be 0..=255 gray levels, got {}", self.noise_sigma),
            );
        }
        let levels = [
            ("grain_level", self.grain_level),
            ("speckle_level", self.speckle_level),
            ("void_level", self.void_level),
            ("wall_level", self.wall_level),
        ];
        for (key, v) in levels {
            if !(0.0..=1.0).contains(&v) {
                return bad(key, format!("must be a gray level in 0..=1, got {v}"));
            }
        }
        Ok(())
    }
}

/// One disk of a scene in the physical frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SceneGrain {
    /// Stable grain id: seeds the grain's speckle pattern.
    pub id: u64,
    /// Centre (m).
    pub centre: Vec2,
    /// Radius (m).
    pub radius: f64,
    /// Rotation (rad, counter-clockwise in the physical frame) of the body frame.
    pub theta: f64,
}

/// What a picture shows: grains, optional walls, the pixel frame and the picture size.
#[derive(Debug, Clone)]
pub struct Scene {
    pub grains: Vec<SceneGrain>,
    pub walls: Option<Walls>,
    pub frame: PixelFrame,
    pub width_px: usize,
    pub height_px: usize,
    /// Index of the picture in its sequence: seeds this picture's camera noise.
    pub picture_index: u64,
}

/// SplitMix64 finaliser: a well-mixed 64-bit hash of a seed.
fn mix(mut z: u64) -> u64 {
    z = z.wrapping_add(0x9e37_79b9_7f4a_7c15);
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    z ^ (z >> 31)
}

/// A grain's speckle in its body frame (px, y up): blob centres bucketed on a square grid.
struct Speckle {
    /// Half-width of the gridded square [-half, half]^2.
    half: f64,
    /// Cell size of the grid.
    cell: f64,
    /// Cells per side.
    n: usize,
    /// CSR offsets into `blobs`, one per cell plus one.
    starts: Vec<u32>,
    /// Blob centres, grouped by cell (a blob appears in every cell its rim can reach).
    blobs: Vec<[f32; 2]>,
}

impl Speckle {
    /// Draw the Poisson blob set of one grain of radius `r` px and bucket it.
    fn new(r: f64, blob_r: f64, fill: f64, reach: f64, seed: u64) -> Speckle {
        let half = r + blob_r;
        let mut rng = Pcg64::seed_from_u64(seed);
        let lambda = -(1.0 - fill).ln() / (PI * blob_r * blob_r);
        let mean = lambda * 4.0 * half * half;
        let count = if mean > 0.0 {
            Poisson::new(mean).map_or(0, |p| p.sample(&mut rng) as usize)
        } else {
            0
        };
        let centres: Vec<[f64; 2]> = (0..count)
            .map(|_| [rng.random_range(-half..half), rng.random_range(-half..half)])
            .filter(|p| p[0].hypot(p[1]) < half)
            .collect();
        let cell = 2.0 * blob_r;
        let n = ((2.0 * half / cell).ceil() as usize).max(1);
        let mut speckle = Speckle {
            half,
            cell,
            n,
            starts: Vec::new(),
            blobs: Vec::new(),
        };
        speckle.bucket(&centres, blob_r + reach);
        speckle
    }

    /// Cell range (inclusive) covering [lo, hi] along one axis.
    fn cell_range(&self, lo: f64, hi: f64) -> (usize, usize) {
        let last = self.n as isize - 1;
        let a = (((lo + self.half) / self.cell).floor() as isize).clamp(0, last);
        let b = (((hi + self.half) / self.cell).floor() as isize).clamp(0, last);
        (a as usize, b as usize)
    }

    /// Put each blob into every cell its disk of radius `reach` overlaps.
    fn bucket(&mut self, centres: &[[f64; 2]], reach: f64) {
        let mut lists: Vec<Vec<[f32; 2]>> = vec![Vec::new(); self.n * self.n];
        for p in centres {
            let (x0, x1) = self.cell_range(p[0] - reach, p[0] + reach);
            let (y0, y1) = self.cell_range(p[1] - reach, p[1] + reach);
            for cy in y0..=y1 {
                for cx in x0..=x1 {
                    lists[cy * self.n + cx].push([p[0] as f32, p[1] as f32]);
                }
            }
        }
        self.starts = Vec::with_capacity(lists.len() + 1);
        self.starts.push(0);
        for l in &lists {
            self.blobs.extend_from_slice(l);
            self.starts.push(self.blobs.len() as u32);
        }
    }

    /// The blobs that can darken any point of a pixel whose centre is at body point (x, y).
    #[inline]
    fn blobs_near(&self, x: f64, y: f64) -> &[[f32; 2]] {
        let (cx, _) = self.cell_range(x, x);
        let (cy, _) = self.cell_range(y, y);
        let k = cy * self.n + cx;
        &self.blobs[self.starts[k] as usize..self.starts[k + 1] as usize]
    }
}

/// Darkness (0 = face, 1 = blob) at body point (x, y) under the given blobs: the union of
/// their sample-cell coverages, taken as independent where two rims cross one cell
/// (1 - prod(1 - c)); (cos, sin) of the grain's rotation orient the cell.
#[inline]
fn darkness(blobs: &[[f32; 2]], x: f64, y: f64, blob: &Rim, cos: f64, sin: f64) -> f64 {
    let mut light = 1.0f64;
    for p in blobs {
        let dx = x - p[0] as f64;
        let dy = y - p[1] as f64;
        let d2 = dx * dx + dy * dy;
        if d2 >= blob.outer2 {
            continue;
        }
        if d2 <= blob.inner2 {
            return 1.0;
        }
        // The cell is square in the image frame: rotate the offset back to it.
        let du = cos * dx - sin * dy;
        let dv = sin * dx + cos * dy;
        light *= 1.0 - blob.coverage(d2, du, dv);
    }
    1.0 - light
}

/// A circular rim of radius r seen by square sample cells of side h: the exact area of the cell
/// on the inner side of the rim's tangent line (an axis-aligned square cut by a line at any
/// angle), so a sample's value is continuous in the pose and the cells tile each pixel.
struct Rim {
    r: f64,
    h: f64,
    /// (r -+ h/sqrt 2)^2: closer than inner2 the whole cell is inside, beyond outer2 outside.
    inner2: f64,
    outer2: f64,
}

impl Rim {
    fn new(r: f64, h: f64) -> Rim {
        let reach = h * std::f64::consts::FRAC_1_SQRT_2;
        let inner = (r - reach).max(0.0);
        Rim {
            r,
            h,
            inner2: inner * inner,
            outer2: (r + reach) * (r + reach),
        }
    }

    /// Fraction of the sample cell inside the rim, for a sample at distance sqrt(d2) from the
    /// rim's centre in image direction (du, dv) (any length).
    #[inline]
    fn coverage(&self, d2: f64, du: f64, dv: f64) -> f64 {
        let d = d2.sqrt();
        if d == 0.0 {
            return 1.0;
        }
        let a = self.h * du.abs().max(dv.abs()) / d;
        let b = self.h * du.abs().min(dv.abs()) / d;
        square_cut_area(self.r - d, a, b)
    }
}

/// P(a U1 + b U2 < t) for independent U uniform on (-1/2, 1/2), a >= b >= 0 (a > 0): the area
/// fraction of a unit cell on the inner side of a line at signed distance t from its centre.
#[inline]
fn square_cut_area(t: f64, a: f64, b: f64) -> f64 {
    let half = 0.5 * (a + b);
    if t <= -half {
        return 0.0;
    }
    if t >= half {
        return 1.0;
    }
    let flat = 0.5 * (a - b);
    if t.abs() <= flat {
        return 0.5 + t / a;
    }
    let tail = (half - t.abs()).powi(2) / (2.0 * a * b);
    if t < 0.0 { tail } else { 1.0 - tail }
}

/// A grain in pixel units, ready to be sampled.
struct PixGrain {
    u: f64,
    v: f64,
    rim: Rim,
    cos: f64,
    sin: f64,
    speckle: Speckle,
}

/// Uniform cell grid over the picture listing the grains whose disk reaches each cell.
struct GrainGrid {
    cell: f64,
    nx: usize,
    ny: usize,
    starts: Vec<u32>,
    items: Vec<u32>,
}

impl GrainGrid {
    const CELL_PX: f64 = 32.0;

    fn new(grains: &[PixGrain], width: usize, height: usize) -> GrainGrid {
        let cell = Self::CELL_PX;
        let nx = (width as f64 / cell).ceil().max(1.0) as usize;
        let ny = (height as f64 / cell).ceil().max(1.0) as usize;
        let span = |lo: f64, hi: f64, n: usize| -> Option<(usize, usize)> {
            let a = (lo / cell).floor().max(0.0) as usize;
            let b = ((hi / cell).floor() as isize).min(n as isize - 1);
            (b >= 0 && a as isize <= b).then_some((a, b as usize))
        };
        let mut lists: Vec<Vec<u32>> = vec![Vec::new(); nx * ny];
        for (i, g) in grains.iter().enumerate() {
            let reach = g.rim.r + g.rim.h + 1.0;
            let (Some((x0, x1)), Some((y0, y1))) = (
                span(g.u - reach, g.u + reach, nx),
                span(g.v - reach, g.v + reach, ny),
            ) else {
                continue;
            };
            for cy in y0..=y1 {
                for cx in x0..=x1 {
                    lists[cy * nx + cx].push(i as u32);
                }
            }
        }
        let mut starts = Vec::with_capacity(nx * ny + 1);
        starts.push(0u32);
        let mut items = Vec::new();
        for l in &lists {
            items.extend_from_slice(l);
            starts.push(items.len() as u32);
        }
        GrainGrid {
            cell,
            nx,
            ny,
            starts,
            items,
        }
    }

    /// Grains that may cover the pixel (c, r).
    #[inline]
    fn near(&self, c: usize, r: usize) -> &[u32] {
        let cx = ((c as f64 / self.cell) as usize).min(self.nx - 1);
        let cy = ((r as f64 / self.cell) as usize).min(self.ny - 1);
        let k = cy * self.nx + cx;
        &self.items[self.starts[k] as usize..self.starts[k + 1] as usize]
    }
}

/// Everything a row renderer needs, prepared once per picture.
struct Prepared<'a> {
    grains: Vec<PixGrain>,
    grid: GrainGrid,
    /// Wall faces in image coordinates: (u_left, u_right, v_top, v_bottom), if drawn.
    walls: Option<[f64; 4]>,
    blob: Rim,
    opts: &'a RenderOptions,
}

impl Prepared<'_> {
    /// Gray level of the background (void or wall) at image point (u, v).
    #[inline]
    fn background(&self, u: f64, v: f64) -> f64 {
        match self.walls {
            Some([ul, ur, vt, vb]) if u < ul || u >= ur || v < vt || v >= vb => {
                self.opts.wall_level
            }
            _ => self.opts.void_level,
        }
    }

    /// Gray level of the continuous scene at image point (u, v).
    #[inline]
    fn sample(&self, u: f64, v: f64, near: &[u32]) -> f64 {
        for &i in near {
            let g = &self.grains[i as usize];
            let du = u - g.u;
            let dv = v - g.v;
            let d2 = du * du + dv * dv;
            if d2 >= g.rim.outer2 {
                continue;
            }
            // Body frame: physical offset (du, -dv) rotated by -theta.
            let bx = g.cos * du - g.sin * dv;
            let by = -g.sin * du - g.cos * dv;
            let blobs = g.speckle.blobs_near(bx, by);
            let dark = darkness(blobs, bx, by, &self.blob, g.cos, g.sin);
            let face =
                self.opts.grain_level + (self.opts.speckle_level - self.opts.grain_level) * dark;
            if d2 <= g.rim.inner2 {
                return face;
            }
            let cover = g.rim.coverage(d2, du, dv);
            return cover * face + (1.0 - cover) * self.background(u, v);
        }
        self.background(u, v)
    }

    /// Render one row of pixels.
    fn row(&self, r: usize, out: &mut [f32]) {
        for (c, px) in out.iter_mut().enumerate() {
            let near = self.grid.near(c, r);
            let (uc, vc) = (c as f64 + 0.5, r as f64 + 0.5);
            let value = match self.sole_cover(uc, vc, near) {
                Some(g) => self.interior_pixel(g, uc, vc),
                None => None,
            };
            *px = value.unwrap_or_else(|| self.supersampled(c, r, near)) as f32;
        }
    }

    /// The grain covering the whole pixel centred at (uc, vc), if one does.
    #[inline]
    fn sole_cover(&self, uc: f64, vc: f64, near: &[u32]) -> Option<&PixGrain> {
        near.iter().map(|&i| &self.grains[i as usize]).find(|g| {
            let inner = g.rim.r - PIXEL_REACH;
            let d2 = (uc - g.u).powi(2) + (vc - g.v).powi(2);
            inner > 0.0 && d2 <= inner * inner
        })
    }

    /// A pixel inside one grain: uniform if no blob rim crosses it, else supersampled over only
    /// the few blobs whose rim does. None if too many rims cross it (then the general path).
    fn interior_pixel(&self, g: &PixGrain, uc: f64, vc: f64) -> Option<f64> {
        let (du, dv) = (uc - g.u, vc - g.v);
        let bx = g.cos * du - g.sin * dv;
        let by = -g.sin * du - g.cos * dv;
        let rb = self.blob.r;
        let (full, clear) = (
            (rb - PIXEL_REACH).max(0.0).powi(2),
            (rb + PIXEL_REACH).powi(2),
        );
        let mut crossing = [[0.0f32; 2]; 16];
        let mut n = 0;
        for p in g.speckle.blobs_near(bx, by) {
            let d2 = (bx - p[0] as f64).powi(2) + (by - p[1] as f64).powi(2);
            if d2 <= full {
                return Some(self.opts.speckle_level);
            }
            if d2 < clear {
                *crossing.get_mut(n)? = *p;
                n += 1;
            }
        }
        let (face, speck) = (self.opts.grain_level, self.opts.speckle_level);
        if n == 0 {
            return Some(face);
        }
        let ss = self.opts.supersample as usize;
        let step = 1.0 / ss as f64;
        let mut acc = 0.0;
        for j in 0..ss {
            let ov = (j as f64 + 0.5) * step - 0.5;
            for i in 0..ss {
                let ou = (i as f64 + 0.5) * step - 0.5;
                let x = bx + g.cos * ou - g.sin * ov;
                let y = by - g.sin * ou - g.cos * ov;
                acc += darkness(&crossing[..n], x, y, &self.blob, g.cos, g.sin);
            }
        }
        Some(face + (speck - face) * acc / (ss * ss) as f64)
    }

    /// The general pixel (grain rims, walls, several grains): every sample point evaluated.
    fn supersampled(&self, c: usize, r: usize, near: &[u32]) -> f64 {
        let ss = self.opts.supersample as usize;
        let step = 1.0 / ss as f64;
        let mut acc = 0.0;
        for j in 0..ss {
            let v = r as f64 + (j as f64 + 0.5) * step;
            for i in 0..ss {
                let u = c as f64 + (i as f64 + 0.5) * step;
                acc += self.sample(u, v, near);
            }
        }
        acc / (ss * ss) as f64
    }
}

/// Distance from a pixel's centre to its corners (plus rounding room): a rim farther than
/// this from the centre does not cross the pixel.
const PIXEL_REACH: f64 = std::f64::consts::FRAC_1_SQRT_2 + 1e-9;

/// Bring the scene to pixel units and build the patterns and the grid.
fn prepare<'a>(scene: &Scene, opts: &'a RenderOptions) -> Prepared<'a> {
    let s = scene.frame.pixel_size_m;
    let h = 1.0 / opts.supersample as f64;
    let blob = Rim::new(opts.speckle_radius_px, h);
    let grains: Vec<PixGrain> = scene
        .grains
        .par_iter()
        .map(|g| {
            let [u, v] = scene.frame.to_pixels(g.centre);
            let r = g.radius / s;
            PixGrain {
                u,
                v,
                rim: Rim::new(r, h),
                cos: g.theta.cos(),
                sin: g.theta.sin(),
                speckle: Speckle::new(
                    r,
                    opts.speckle_radius_px,
                    opts.fill_fraction,
                    PIXEL_REACH + 0.01,
                    mix(opts.seed ^ mix(g.id)),
                ),
            }
        })
        .collect();
    let grid = GrainGrid::new(&grains, scene.width_px, scene.height_px);
    let walls = scene.walls.filter(|_| opts.draw_walls).map(|w| {
        let [ul, vt] = scene.frame.to_pixels([w.x_left, w.y_top]);
        let [ur, vb] = scene.frame.to_pixels([w.x_right, w.y_bottom]);
        [ul, ur, vt, vb]
    });
    Prepared {
        grains,
        grid,
        walls,
        blob,
        opts,
    }
}

/// Render the scene: supersampled speckle, then blur, camera noise and quantisation to the
/// bit depth (so the picture equals what [`write_picture`] stores). `opts` must be valid.
pub fn render(scene: &Scene, opts: &RenderOptions) -> Picture {
    let prepared = prepare(scene, opts);
    let (w, h) = (scene.width_px, scene.height_px);
    let mut pic = Picture::filled(w, h, 0.0);
    pic.data
        .par_chunks_mut(w.max(1))
        .enumerate()
        .for_each(|(r, row)| prepared.row(r, row));
    if opts.blur_sigma_px > 0.0 {
        gaussian_blur(&mut pic, opts.blur_sigma_px);
    }
    add_noise_and_quantise(&mut pic, opts, scene.picture_index);
    pic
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
fn gaussian_blur(pic: &mut Picture, sigma: f64) {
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
fn add_noise_and_quantise(pic: &mut Picture, opts: &RenderOptions, picture_index: u64) {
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

/// Write a rendered picture in the options' bit depth and format, atomically.
pub fn write_picture(
    path: &Path,
    picture: &Picture,
    opts: &RenderOptions,
) -> Result<(), PictureError> {
    write_gray(path, picture, opts.bit_depth, opts.format)
}

/// A random cluster of touching disks `[u, v, r]` (px) for tests and benches of the stages that
/// read pictures: each disk is placed tangent to a random earlier one (overlapping it by
/// `overlap` px), and kept if it overlaps no other by more and stays `margin` px inside the
/// picture. Stops at `count` disks or after 200 attempts per disk.
pub fn touching_disks(
    width: f64,
    height: f64,
    radii: (f64, f64),
    count: usize,
    overlap: f64,
    margin: f64,
    seed: u64,
) -> Vec<[f64; 3]> {
    let mut rng = Pcg64::seed_from_u64(seed);
    let mut disks: Vec<[f64; 3]> = Vec::with_capacity(count);
    let first = rng.random_range(radii.0..=radii.1);
    disks.push([width / 2.0, height / 2.0, first]);
    let mut attempts = 0;
    while disks.len() < count && attempts < 200 * count {
        attempts += 1;
        let a = disks[rng.random_range(0..disks.len())];
        let r = rng.random_range(radii.0..=radii.1);
        let phi = rng.random_range(0.0..2.0 * PI);
        let d = a[2] + r - overlap;
        let (u, v) = (a[0] + d * phi.cos(), a[1] + d * phi.sin());
        let inside = u - r >= margin
            && v - r >= margin
            && u + r <= width - margin
            && v + r <= height - margin;
        let free = disks
            .iter()
            .all(|o| (o[0] - u).hypot(o[1] - v) >= o[2] + r - overlap - 1e-9);
        if inside && free {
            disks.push([u, v, r]);
        }
    }
    disks
}

impl Scene {
    /// A scene of disks given in pixels `[u, v, r]` (ids in order, no rotation, no walls).
    pub fn of_pixel_disks(
        disks: &[[f64; 3]],
        width: usize,
        height: usize,
        pixel_size_m: f64,
    ) -> Scene {
        let frame = PixelFrame {
            pixel_size_m,
            height_px: height as f64,
        };
        let grains = disks
            .iter()
            .enumerate()
            .map(|(i, d)| SceneGrain {
                id: i as u64,
                centre: frame.to_metres(d[0], d[1]),
                radius: d[2] * pixel_size_m,
                theta: 0.0,
            })
            .collect();
        Scene {
            grains,
            walls: None,
            frame,
            width_px: width,
            height_px: height,
            picture_index: 0,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const S: f64 = 1e-4;

    fn scene(grains: Vec<SceneGrain>, w: usize, h: usize) -> Scene {
        Scene {
            grains,
            walls: None,
            frame: PixelFrame {
                pixel_size_m: S,
                height_px: h as f64,
            },
            width_px: w,
            height_px: h,
            picture_index: 0,
        }
    }

    fn grain_px(id: u64, u: f64, v: f64, r: f64, theta: f64, h: usize) -> SceneGrain {
        SceneGrain {
            id,
            centre: [u * S, (h as f64 - v) * S],
            radius: r * S,
            theta,
        }
    }

    fn quiet() -> RenderOptions {
        RenderOptions {
            noise_sigma: 0.0,
            blur_sigma_px: 0.0,
            bit_depth: BitDepth::Sixteen,
            ..RenderOptions::default()
        }
    }

    /// Intensity-weighted centroid of (pixel - void level).
    fn centroid(pic: &Picture, void: f32) -> (f64, f64) {
        let (mut m, mut mu, mut mv) = (0.0, 0.0, 0.0);
        for r in 0..pic.height {
            for c in 0..pic.width {
                let w = (pic.get(c, r) - void) as f64;
                m += w;
                mu += w * (c as f64 + 0.5);
                mv += w * (r as f64 + 0.5);
            }
        }
        (mu / m, mv / m)
    }

    #[test]
    fn plain_disk_centroid_matches_scene() {
        let opts = RenderOptions {
            fill_fraction: 0.0,
            ..quiet()
        };
        let mut worst: f64 = 0.0;
        for (k, (u, v)) in [(40.0, 41.0), (40.37, 41.81), (39.913, 40.052)]
            .into_iter()
            .enumerate()
        {
            let sc = scene(vec![grain_px(k as u64, u, v, 25.3, 0.0, 82)], 82, 82);
            let pic = render(&sc, &opts);
            let (cu, cv) = centroid(&pic, opts.void_level as f32);
            worst = worst.max((cu - u).abs()).max((cv - v).abs());
        }
        assert!(worst < 0.01, "centroid error {worst} px");
    }

    /// Complex moments c_m = sum darkness (z/radius)^m (1 - |z/radius|^2)^2 (m = 1..=orders) of
    /// the speckle about a known centre, z = x + i y in the physical sense (y up): smooth weights,
    /// so their pixel sums are accurate on a band-limited picture. A rotation by delta
    /// multiplies c_m by exp(i m delta).
    fn angular_harmonics(
        pic: &Picture,
        u0: f64,
        v0: f64,
        radius: f64,
        orders: usize,
    ) -> Vec<(f64, f64)> {
        let mut c = vec![(0.0, 0.0); orders];
        for r in 0..pic.height {
            for col in 0..pic.width {
                let x = col as f64 + 0.5 - u0;
                let y = -(r as f64 + 0.5 - v0);
                let d = x.hypot(y);
                if d > radius {
                    continue;
                }
                let w = (1.0 - pic.get(col, r) as f64) * (1.0 - (d / radius).powi(2)).powi(2);
                let (zx, zy) = (x / radius, y / radius);
                let (mut px, mut py) = (w, 0.0);
                for cm in c.iter_mut() {
                    (px, py) = (px * zx - py * zy, px * zy + py * zx);
                    cm.0 += px;
                    cm.1 += py;
                }
            }
        }
        c
    }

    /// Rotation between two pictures of one grain from the phase advance of its angular
    /// harmonics: low orders first (no wrapping), then a least-squares fit over all orders.
    fn measured_rotation(p0: &Picture, p1: &Picture, u0: f64, v0: f64, radius: f64) -> f64 {
        const ORDERS: usize = 24;
        let c0 = angular_harmonics(p0, u0, v0, radius, ORDERS);
        let c1 = angular_harmonics(p1, u0, v0, radius, ORDERS);
        let (mut num, mut den, mut delta) = (0.0, 0.0, 0.0);
        for (k, (a, b)) in c0.iter().zip(&c1).enumerate() {
            let m = (k + 1) as f64;
            // phase of c1 conj(c0), relative to the current prediction m delta
            let re = b.0 * a.0 + b.1 * a.1;
            let im = b.1 * a.0 - b.0 * a.1;
            let dphi = (im.atan2(re) - m * delta + PI).rem_euclid(2.0 * PI) - PI + m * delta;
            let w = re.hypot(im);
            num += w * m * dphi;
            den += w * m * m;
            delta = num / den;
        }
        delta
    }

    #[test]
    fn rotation_measured_on_pixels_matches_scene() {
        // A band-limiting optical blur makes the pixel sums of the moments accurate.
        let opts = RenderOptions {
            blur_sigma_px: 2.0,
            ..quiet()
        };
        let (u, v, r, h) = (60.25, 59.6, 50.0, 120);
        let render_at = |theta| render(&scene(vec![grain_px(7, u, v, r, theta, h)], 120, h), &opts);
        let p0 = render_at(0.1);
        for dtheta in [0.2f64, -0.002, 0.0003, 0.01, 0.26] {
            let p1 = render_at(0.1 + dtheta);
            let measured = measured_rotation(&p0, &p1, u, v, 0.95 * r);
            let err = (measured - dtheta).abs();
            assert!(
                err < 1e-4,
                "rotation {dtheta}: measured {measured}, error {err}"
            );
        }
    }

    #[test]
    fn interior_fast_path_equals_every_sample_evaluated() {
        let opts = quiet();
        let sc = scene(vec![grain_px(5, 40.3, 39.8, 35.0, 0.7, 80)], 80, 80);
        let prep = prepare(&sc, &opts);
        let mut checked = 0;
        for r in 0..80 {
            for c in 0..80 {
                let near = prep.grid.near(c, r);
                let (uc, vc) = (c as f64 + 0.5, r as f64 + 0.5);
                let Some(g) = prep.sole_cover(uc, vc, near) else {
                    continue;
                };
                let Some(fast) = prep.interior_pixel(g, uc, vc) else {
                    continue;
                };
                let slow = prep.supersampled(c, r, near);
                assert!(
                    (fast - slow).abs() < 1e-12,
                    "pixel ({c}, {r}): {fast} vs {slow}"
                );
                checked += 1;
            }
        }
        assert!(checked > 3000, "only {checked} interior pixels");
    }

    #[test]
    fn sub_pixel_shift_changes_pixels_smoothly() {
        let opts = quiet();
        let at = |du: f64| {
            render(
                &scene(vec![grain_px(3, 30.0 + du, 30.0, 20.0, 0.0, 60)], 60, 60),
                &opts,
            )
        };
        let p0 = at(0.0);
        let diff = |a: &Picture, b: &Picture| -> f64 {
            a.data
                .iter()
                .zip(&b.data)
                .map(|(x, y)| (x - y).abs() as f64)
                .sum()
        };
        let d1 = diff(&p0, &at(0.01));
        let d2 = diff(&p0, &at(0.02));
        let d4 = diff(&p0, &at(0.04));
        assert!(d1 > 0.0, "a 0.01 px shift changed nothing");
        // Linear in the shift to within the sample-cell granularity.
        assert!((d2 / d1 - 2.0).abs() < 0.3, "d2/d1 = {}", d2 / d1);
        assert!((d4 / d2 - 2.0).abs() < 0.3, "d4/d2 = {}", d4 / d2);
    }

    #[test]
    fn pattern_is_fixed_in_the_body_frame_and_fills_about_half() {
        let opts = quiet();
        let a = render(
            &scene(vec![grain_px(11, 40.0, 40.0, 30.0, 0.0, 80)], 80, 80),
            &opts,
        );
        let b = render(
            &scene(vec![grain_px(11, 40.0, 40.0, 30.0, 0.0, 80)], 80, 80),
            &opts,
        );
        assert_eq!(a, b);
        let c = render(
            &scene(vec![grain_px(12, 40.0, 40.0, 30.0, 0.0, 80)], 80, 80),
            &opts,
        );
        assert_ne!(a, c, "different grains must carry different patterns");
        let mid = 0.5 * (opts.grain_level + opts.speckle_level) as f32;
        let (mut dark, mut all) = (0usize, 0usize);
        for r in 0..80 {
            for col in 0..80 {
                if (col as f64 + 0.5 - 40.0).hypot(r as f64 + 0.5 - 40.0) < 28.0 {
                    all += 1;
                    dark += (a.get(col, r) < mid) as usize;
                }
            }
        }
        let f = dark as f64 / all as f64;
        assert!((0.35..0.65).contains(&f), "dark fraction {f}");
    }

    #[test]
    fn noise_sigma_is_as_configured() {
        let opts = RenderOptions {
            noise_sigma: 2.0,
            blur_sigma_px: 0.0,
            bit_depth: BitDepth::Eight,
            ..RenderOptions::default()
        };
        let pic = render(&scene(vec![], 200, 200), &opts);
        let n = pic.data.len() as f64;
        let mean = pic.data.iter().map(|&x| x as f64).sum::<f64>() / n;
        let var = pic
            .data
            .iter()
            .map(|&x| (x as f64 - mean).powi(2))
            .sum::<f64>()
            / n;
        let sigma = var.sqrt() * 255.0;
        // Quantisation adds 1/12 level^2 in quadrature.
        let expected = (4.0f64 + 1.0 / 12.0).sqrt();
        assert!(
            (sigma - expected).abs() < 0.05 * expected,
            "noise sigma {sigma}"
        );
        let other = render(
            &Scene {
                picture_index: 1,
                ..scene(vec![], 200, 200)
            },
            &opts,
        );
        assert_ne!(pic, other, "noise must differ between pictures");
    }

    #[test]
    fn walls_are_drawn_outside_their_faces() {
        let mut sc = scene(vec![], 50, 40);
        sc.walls = Some(Walls {
            x_left: 10.0 * S,
            x_right: 40.0 * S,
            y_bottom: 5.0 * S,
            y_top: 35.0 * S,
        });
        let opts = quiet();
        let pic = render(&sc, &opts);
        let near = |a: f32, b: f64| (a as f64 - b).abs() < 1e-3;
        assert!(near(pic.get(5, 20), opts.wall_level));
        assert!(near(pic.get(45, 20), opts.wall_level));
        assert!(near(pic.get(20, 2), opts.wall_level));
        assert!(near(pic.get(20, 38), opts.wall_level));
        assert!(near(pic.get(20, 20), opts.void_level));
        let hidden = render(
            &sc,
            &RenderOptions {
                draw_walls: false,
                ..quiet()
            },
        );
        assert!(near(hidden.get(5, 20), opts.void_level));
    }

    #[test]
    fn blur_keeps_the_mean_and_smooths_an_edge() {
        let mut pic = Picture::filled(40, 10, 0.0);
        for r in 0..10 {
            for c in 20..40 {
                pic.data[r * 40 + c] = 1.0;
            }
        }
        let mut b = pic.clone();
        gaussian_blur(&mut b, 1.5);
        let mean = |p: &Picture| p.data.iter().sum::<f32>() / p.data.len() as f32;
        assert!((mean(&b) - mean(&pic)).abs() < 1e-4);
        assert!((b.get(19, 5) + b.get(20, 5) - 1.0).abs() < 1e-4);
        assert!(b.get(19, 5) > 0.2 && b.get(17, 5) > 0.0 && b.get(10, 5) < 1e-6);
    }

    #[test]
    fn touching_disks_touch_and_do_not_overlap() {
        let d = touching_disks(800.0, 600.0, (30.0, 60.0), 30, 0.2, 5.0, 4);
        assert_eq!(d.len(), 30);
        let mut contacts = 0;
        for (i, a) in d.iter().enumerate() {
            assert!(a[0] - a[2] >= 5.0 && a[1] + a[2] <= 595.0);
            for b in &d[i + 1..] {
                let gap = (a[0] - b[0]).hypot(a[1] - b[1]) - a[2] - b[2];
                assert!(gap >= -0.2 - 1e-6, "overlap {gap}");
                contacts += (gap < 0.0) as usize;
            }
        }
        assert!(contacts >= 29, "{contacts} contacts");
    }

    #[test]
    fn bad_options_name_the_key() {
        let bad = RenderOptions {
            supersample: 2,
            ..RenderOptions::default()
        };
        assert_eq!(bad.validate().unwrap_err().key, "supersample");
        let bad = RenderOptions {
            void_level: 1.5,
            ..RenderOptions::default()
        };
        assert_eq!(bad.validate().unwrap_err().key, "void_level");
        assert!(RenderOptions::default().validate().is_ok());
        let parsed: Result<RenderOptions, _> = toml::from_str("bit_depth = 12");
        assert!(parsed.unwrap_err().to_string().contains("8 or 16"));
        let parsed: Result<RenderOptions, _> = toml::from_str("speckle_size = 3");
        assert!(parsed.unwrap_err().to_string().contains("speckle_size"));
        let parsed: RenderOptions = toml::from_str("format = \"tiff\"\nbit_depth = 16").unwrap();
        assert_eq!(parsed.format, PictureFormat::Tiff);
        assert_eq!(parsed.bit_depth, BitDepth::Sixteen);
    }
}
