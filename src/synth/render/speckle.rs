//! Each grain's own speckle: a Poisson set of black blobs fixed in the body frame, seeded by
//! the grain id and bucketed on a small body-frame grid, and the edge coverage (a ramp one
//! sample spacing wide) that keeps pixel values continuous in the grain's pose.

use rand::{Rng, SeedableRng};
use rand_distr::{Distribution, Poisson};
use rand_pcg::Pcg64;
use std::f64::consts::PI;

/// SplitMix64 finaliser: a well-mixed 64-bit hash of a seed.
pub(super) fn mix(mut z: u64) -> u64 {
    z = z.wrapping_add(0x9e37_79b9_7f4a_7c15);
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    z ^ (z >> 31)
}

/// A grain's speckle in its body frame (px, y up): blob centres bucketed on a square grid.
pub(super) struct Speckle {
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
    pub(super) fn new(r: f64, blob_r: f64, fill: f64, reach: f64, seed: u64) -> Speckle {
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
    pub(super) fn blobs_near(&self, x: f64, y: f64) -> &[[f32; 2]] {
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
pub(super) fn darkness(blobs: &[[f32; 2]], x: f64, y: f64, blob: &Rim, cos: f64, sin: f64) -> f64 {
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
pub(super) struct Rim {
    pub(super) r: f64,
    pub(super) h: f64,
    /// (r -+ h/sqrt 2)^2: closer than inner2 the whole cell is inside, beyond outer2 outside.
    pub(super) inner2: f64,
    pub(super) outer2: f64,
}

impl Rim {
    pub(super) fn new(r: f64, h: f64) -> Rim {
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
    pub(super) fn coverage(&self, d2: f64, du: f64, dv: f64) -> f64 {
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
