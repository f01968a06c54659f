//! The rasteriser: a cell grid over the picture so each sub-pixel point tests only nearby
//! grains, the scene's grains prepared in pixels (pose, speckle), and the supersampled pixel
//! means, rows in parallel. Through a lens the scene is sampled where each sensor point sees
//! it: the pixel's centre brought to the ideal picture, its sub-pixel points spread by the
//! lens's local Jacobian there.

use super::speckle::{Rim, Speckle, darkness, mix};
use super::{RenderOptions, Scene};
use crate::frame::Lens;
use rayon::prelude::*;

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
        self.near_point(c as f64, r as f64)
    }

    /// Grains that may cover points within a pixel of (u, v) (clamped to the grid).
    #[inline]
    fn near_point(&self, u: f64, v: f64) -> &[u32] {
        let cx = ((u.max(0.0) / self.cell) as usize).min(self.nx - 1);
        let cy = ((v.max(0.0) / self.cell) as usize).min(self.ny - 1);
        let k = cy * self.nx + cx;
        &self.items[self.starts[k] as usize..self.starts[k + 1] as usize]
    }
}

/// Everything a row renderer needs, prepared once per picture.
pub(super) struct Prepared<'a> {
    grains: Vec<PixGrain>,
    grid: GrainGrid,
    /// Wall faces in image coordinates: (u_left, u_right, v_top, v_bottom), if drawn.
    walls: Option<[f64; 4]>,
    blob: Rim,
    opts: &'a RenderOptions,
    /// The lens the sensor sees the scene through (grains and walls are in the ideal picture).
    lens: Option<Lens>,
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
    pub(super) fn row(&self, r: usize, out: &mut [f32]) {
        if let Some(lens) = &self.lens {
            return self.row_through(lens, r, out);
        }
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

    /// One row seen through `lens`: each pixel's sample points taken in the ideal picture
    /// (every point evaluated; the fast paths assume an undistorted pixel square).
    fn row_through(&self, lens: &Lens, r: usize, out: &mut [f32]) {
        let ss = self.opts.supersample as usize;
        let step = 1.0 / ss as f64;
        for (c, px) in out.iter_mut().enumerate() {
            let [uc, vc] = lens.undistort([c as f64 + 0.5, r as f64 + 0.5]);
            let j = lens.jacobian([uc, vc]);
            // d(ideal)/d(picture) is the inverse of the lens's Jacobian
            let det = j[0][0] * j[1][1] - j[0][1] * j[1][0];
            let inv = [
                [j[1][1] / det, -j[0][1] / det],
                [-j[1][0] / det, j[0][0] / det],
            ];
            let near = self.grid.near_point(uc, vc);
            let mut acc = 0.0;
            for jv in 0..ss {
                let ov = (jv as f64 + 0.5) * step - 0.5;
                for iu in 0..ss {
                    let ou = (iu as f64 + 0.5) * step - 0.5;
                    let u = uc + inv[0][0] * ou + inv[0][1] * ov;
                    let v = vc + inv[1][0] * ou + inv[1][1] * ov;
                    acc += self.sample(u, v, near);
                }
            }
            *px = (acc / (ss * ss) as f64) as f32;
        }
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
pub(super) fn prepare<'a>(scene: &Scene, opts: &'a RenderOptions) -> Prepared<'a> {
    let s = scene.frame.pixel_size_m;
    let ideal = scene.frame.ideal();
    let h = 1.0 / opts.supersample as f64;
    let blob = Rim::new(opts.speckle_radius_px, h);
    let grains: Vec<PixGrain> = scene
        .grains
        .par_iter()
        .map(|g| {
            let [u, v] = ideal.to_pixels(g.centre);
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
        let [ul, vt] = ideal.to_pixels([w.x_left, w.y_top]);
        let [ur, vb] = ideal.to_pixels([w.x_right, w.y_bottom]);
        [ul, ur, vt, vb]
    });
    Prepared {
        grains,
        grid,
        walls,
        blob,
        opts,
        lens: scene.frame.lens,
    }
}

#[cfg(test)]
mod tests {
    use super::prepare;
    use crate::synth::render::tests::{grain_px, quiet, scene};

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
}
