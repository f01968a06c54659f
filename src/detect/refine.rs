//! Sub-pixel refinement of a grain's centre and radius from its gray-level edge.
//!
//! Rays are cast from the estimated centre across the estimated rim; along each ray the full
//! resolution picture is sampled (bilinear) every quarter pixel. Walking in from the void, the
//! first sample clearly above the void is the foot of the rim; the edge point is where the
//! profile crosses the mean of the levels on either side of that step, which for a symmetric
//! blur is the rim itself, whether the face there is white or speckled (as long as the speckle
//! is lighter than the void by a few noise sigma). A ray whose rim is as dark as the void finds
//! the first lighter feature inside instead: those points lie inside the rim, scattered, and
//! can be many, so the first circle is a RANSAC consensus
//! (the rim's own points agree to hundredths of a pixel), then least squares on its inliers and
//! a 3-sigma cut. Rays that would cross a neighbour, a wall or
//! the picture border are not cast. The circle is fitted geometrically (Gauss-Newton on the
//! distances to the rim).

use nalgebra::{Matrix3, Vector3};
use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64;

use super::Region;
use crate::io::image::Picture;

/// A disk in image coordinates (px): centre (u, v), radius r.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Disk {
    pub u: f64,
    pub v: f64,
    pub r: f64,
}

/// The refined rim of one grain.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EdgeFit {
    pub disk: Disk,
    /// Edge points kept in the final fit.
    pub points: usize,
    /// Rays cast (those not blocked by neighbours, walls or the border).
    pub rays: usize,
    /// RMS distance of the kept edge points to the fitted rim (px).
    pub rms: f64,
}

/// How rays are cast.
#[derive(Debug, Clone, Copy)]
pub struct RayParams {
    /// Rim length per ray (px).
    pub spacing_px: f64,
    /// Half-width of the first search band about the estimated rim (px)...
    pub band_px: f64,
    /// ... or this fraction of the radius if larger (coarse estimates err more on big grains).
    pub band_per_radius: f64,
    /// Fewest edge points a fit may rest on.
    pub min_points: usize,
    /// Rays passing closer than this to a neighbour's rim are not cast (px): a few px while
    /// the neighbours are coarse estimates, about 1 px once they are refined.
    pub clearance_px: f64,
}

const STEP: f64 = 0.25;

/// An edge point (u, v) in image coordinates and its weight (the step's contrast squared: the
/// crossing's noise is inversely proportional to the contrast).
type EdgePt = (f64, f64, f64);
/// Half-width of the second, final search band (px): room for the blurred step and its sides.
const FINAL_BAND: f64 = 3.5;

/// Bilinear value at image point (u, v), pixel centres at (c + 0.5, r + 0.5); None outside.
#[inline]
fn bilinear(pic: &Picture, u: f64, v: f64) -> Option<f32> {
    let (x, y) = (u - 0.5, v - 0.5);
    let (x0, y0) = (x.floor(), y.floor());
    if x0 < 0.0 || y0 < 0.0 || x0 + 1.0 >= pic.width as f64 || y0 + 1.0 >= pic.height as f64 {
        return None;
    }
    let (fx, fy) = ((x - x0) as f32, (y - y0) as f32);
    let (c, r) = (x0 as usize, y0 as usize);
    let top = pic.get(c, r) * (1.0 - fx) + pic.get(c + 1, r) * fx;
    let bottom = pic.get(c, r + 1) * (1.0 - fx) + pic.get(c + 1, r + 1) * fx;
    Some(top * (1.0 - fy) + bottom * fy)
}

/// Distance from point p to the segment a + t d, t in [t0, t1] (d a unit vector).
fn segment_distance(p: (f64, f64), a: (f64, f64), d: (f64, f64), t0: f64, t1: f64) -> f64 {
    let t = ((p.0 - a.0) * d.0 + (p.1 - a.1) * d.1).clamp(t0, t1);
    (a.0 + t * d.0 - p.0).hypot(a.1 + t * d.1 - p.1)
}

/// One cast ray: direction and its profile (radii r - band + j STEP).
struct Ray {
    dir: (f64, f64),
    profile: Vec<f32>,
}

/// Cast the unblocked rays across the rim of `at`.
fn cast(
    pic: &Picture,
    at: &Disk,
    band: f64,
    others: &[Disk],
    region: Option<&Region>,
    params: &RayParams,
    spacing: f64,
) -> Vec<Ray> {
    let n = ((2.0 * std::f64::consts::PI * at.r / spacing).round() as usize).clamp(64, 1440);
    let clearance = params.clearance_px;
    let samples = (2.0 * band / STEP).round() as usize + 1;
    let rho0 = at.r - band;
    (0..n)
        .filter_map(|k| {
            let phi = 2.0 * std::f64::consts::PI * (k as f64 + 0.5) / n as f64;
            let dir = (phi.cos(), phi.sin());
            let blocked = others.iter().any(|o| {
                segment_distance((o.u, o.v), (at.u, at.v), dir, at.r - 1.5, at.r + band)
                    < o.r + clearance
            });
            if blocked {
                return None;
            }
            let outer = (at.u + (at.r + band) * dir.0, at.v + (at.r + band) * dir.1);
            if region.is_some_and(|g| !g.contains(outer.0, outer.1)) {
                return None;
            }
            let profile = (0..samples)
                .map(|j| {
                    let rho = rho0 + j as f64 * STEP;
                    bilinear(pic, at.u + rho * dir.0, at.v + rho * dir.1)
                })
                .collect::<Option<Vec<f32>>>()?;
            Some(Ray { dir, profile })
        })
        .collect()
}

/// Median of a small sample (NaN-free).
fn median(mut v: Vec<f32>) -> f32 {
    quantile(&mut v, 0.5)
}

/// The q-quantile of a sample (reorders it; linear-time selection).
fn quantile(v: &mut [f32], q: f64) -> f32 {
    let k = ((v.len() as f64 * q) as usize).min(v.len() - 1);
    *v.select_nth_unstable_by(k, f32::total_cmp).1
}

/// Levels around this rim: the void (median of the outermost 1.5 px of every ray), the
/// void's noise (robust sigma of those samples) and the face (90th percentile of the samples
/// more than 1 px inside the estimated rim).
struct Levels {
    void: f32,
    noise: f32,
    face: f32,
}

fn levels(rays: &[Ray], band: f64) -> Levels {
    let outer_from = ((2.0 * band - 1.5) / STEP) as usize;
    let inner_to = ((band - 1.0) / STEP) as usize;
    let void: Vec<f32> = rays
        .iter()
        .flat_map(|r| r.profile[outer_from..].iter().copied())
        .collect();
    let v = median(void.clone());
    let noise = 1.4826 * median(void.iter().map(|x| (x - v).abs()).collect());
    let mut face: Vec<f32> = rays
        .iter()
        .flat_map(|r| r.profile[..inner_to].iter().copied())
        .collect();

    Levels {
        void: v,
        noise,
        face: quantile(&mut face, 0.9),
    }
}

/// Outermost crossing (in samples) of `level` going inward, interpolated linearly.
fn crossing(p: &[f32], level: f32) -> Option<f64> {
    let k = (0..p.len() - 1).rev().find(|&k| p[k] >= level)?;
    let frac = (p[k] - level) / (p[k] - p[k + 1]);
    Some(k as f64 + frac as f64)
}

/// Edge radius on one ray (relative to the ray's start) and the step's contrast. Walking in from the void, the foot of
/// the rim is the first sample clearly above the void (5 noise sigma); the edge is where the
/// profile crosses the mean of the plateaus either side of the step, whatever the face's gray
/// there (white face or darker speckle). The ray is kept only if both plateaus are flat over
/// 1.5 px (within 4 noise sigma or a quarter of the step), so a step that is not a clean rim
/// (speckle starting just inside it) gives no point rather than a biased one.
fn edge_on_ray(p: &[f32], lv: &Levels) -> Option<(f64, f32)> {
    let rise = lv.void + (5.0 * lv.noise).max(0.02 * (lv.face - lv.void));
    let steps = |px: f64| (px / STEP).round() as isize;
    let last = p.len() as isize - 1;
    if p[(last + 1 - steps(1.5)) as usize..]
        .iter()
        .any(|&x| x >= rise)
    {
        return None;
    }
    let foot = (0..=last as usize).rev().find(|&j| p[j] >= rise)? as isize;
    let window = |from: isize, to: isize| -> Option<&[f32]> {
        (from >= 0 && to <= last && from <= to).then(|| &p[from as usize..=to as usize])
    };
    let mut hi = median(window(foot - steps(3.0), foot - steps(2.0))?.to_vec());
    let mut lo = median(window(foot + steps(1.0), (foot + steps(2.5)).min(last))?.to_vec());
    let mut edge = 0.0;
    for _ in 0..2 {
        if hi - lo < 2.0 * (rise - lv.void) {
            return None;
        }
        edge = crossing(p, 0.5 * (hi + lo))?;
        let e = edge.round() as isize;
        let inside = window(e - steps(2.25), e - steps(0.75))?;
        let outside = window(e + steps(0.75), (e + steps(2.25)).min(last))?;
        let tol = (4.0 * lv.noise).max(0.25 * (hi - lo));
        let flat = |w: &[f32], m: f32| w.iter().all(|&x| (x - m).abs() <= tol);
        if !flat(inside, hi) || !flat(outside, lo) {
            return None;
        }
        hi = median(inside.to_vec());
        lo = median(outside.to_vec());
    }
    Some((edge * STEP, hi - lo))
}

/// Edge points (image coordinates) of the rim near `at`.
fn edge_points(
    pic: &Picture,
    at: &Disk,
    band: f64,
    others: &[Disk],
    region: Option<&Region>,
    params: &RayParams,
    spacing: f64,
) -> (Vec<EdgePt>, usize) {
    let rays = cast(pic, at, band, others, region, params, spacing);
    if rays.is_empty() {
        return (Vec::new(), 0);
    }
    let lv = levels(&rays, band);
    if lv.face - lv.void < 0.05 {
        return (Vec::new(), rays.len());
    }
    let pts = rays
        .iter()
        .filter_map(|ray| {
            let (edge, contrast) = edge_on_ray(&ray.profile, &lv)?;
            let rho = at.r - band + edge;
            let w = (contrast as f64).powi(2);
            Some((at.u + rho * ray.dir.0, at.v + rho * ray.dir.1, w))
        })
        .collect();
    (pts, rays.len())
}

/// Signed distances of points to a circle's rim (positive outside).
fn residuals(pts: &[EdgePt], c: &Disk) -> Vec<f64> {
    pts.iter()
        .map(|p| (p.0 - c.u).hypot(p.1 - c.v) - c.r)
        .collect()
}

/// Weighted geometric least-squares circle (Gauss-Newton from `init`); None if degenerate.
pub fn fit_circle(pts: &[EdgePt], init: Disk) -> Option<Disk> {
    if pts.len() < 3 {
        return None;
    }
    let mut c = init;
    for _ in 0..20 {
        let mut jtj = Matrix3::<f64>::zeros();
        let mut jtr = Vector3::<f64>::zeros();
        for p in pts {
            let (dx, dy) = (p.0 - c.u, p.1 - c.v);
            let d = dx.hypot(dy).max(1e-12);
            let j = Vector3::new(-dx / d, -dy / d, -1.0);
            jtj += p.2 * j * j.transpose();
            jtr += p.2 * (d - c.r) * j;
        }
        let step = jtj.lu().solve(&(-jtr))?;
        c = Disk {
            u: c.u + step[0],
            v: c.v + step[1],
            r: c.r + step[2],
        };
        if step.norm() < 1e-9 {
            break;
        }
    }
    (c.r > 0.0 && c.u.is_finite() && c.v.is_finite()).then_some(c)
}

/// The circle through three points, if they are not collinear.
fn circle_through(a: EdgePt, b: EdgePt, c: EdgePt) -> Option<Disk> {
    let d = 2.0 * (a.0 * (b.1 - c.1) + b.0 * (c.1 - a.1) + c.0 * (a.1 - b.1));
    if d.abs() < 1e-9 {
        return None;
    }
    let (a2, b2, c2) = (
        a.0 * a.0 + a.1 * a.1,
        b.0 * b.0 + b.1 * b.1,
        c.0 * c.0 + c.1 * c.1,
    );
    let u = (a2 * (b.1 - c.1) + b2 * (c.1 - a.1) + c2 * (a.1 - b.1)) / d;
    let v = (a2 * (c.0 - b.0) + b2 * (a.0 - c.0) + c2 * (b.0 - a.0)) / d;
    Some(Disk {
        u,
        v,
        r: (a.0 - u).hypot(a.1 - v),
    })
}

/// Points within `tol` of a circle's rim.
fn inliers(pts: &[EdgePt], c: &Disk, tol: f64) -> Vec<EdgePt> {
    pts.iter()
        .copied()
        .filter(|p| ((p.0 - c.u).hypot(p.1 - c.v) - c.r).abs() <= tol)
        .collect()
}

/// RANSAC: of circles through random triples of edge points that stay within `band` of the
/// estimate, the one most points lie on (within 0.3 px). The rim's own points agree to a few
/// hundredths of a pixel while points on speckle inside it scatter, so the consensus is the rim
/// even when half of the points are such outliers and only part of the rim is seen.
fn consensus_circle(pts: &[EdgePt], guess: Disk, band: f64) -> Option<Disk> {
    const HYPOTHESES: usize = 128;
    const TOL: f64 = 0.3;
    if pts.len() < 3 {
        return None;
    }
    let mut rng = Pcg64::seed_from_u64(pts.len() as u64);
    let mut best: Option<(usize, Disk)> = None;
    for _ in 0..HYPOTHESES {
        let pick = |rng: &mut Pcg64| pts[rng.random_range(0..pts.len())];
        let Some(c) = circle_through(pick(&mut rng), pick(&mut rng), pick(&mut rng)) else {
            continue;
        };
        let plausible =
            (c.r - guess.r).abs() <= band && (c.u - guess.u).hypot(c.v - guess.v) <= band;
        if !plausible {
            continue;
        }
        let score = pts
            .iter()
            .filter(|p| ((p.0 - c.u).hypot(p.1 - c.v) - c.r).abs() <= TOL)
            .count();
        if best.is_none_or(|(s, _)| score > s) {
            best = Some((score, c));
        }
    }
    best.map(|(_, c)| c)
}

/// Least-squares circle on the points within 0.5 px of `init`, then on those within 3 robust
/// sigma of that fit: (circle, points kept, RMS residual).
fn robust_fit(pts: &[EdgePt], init: Disk, min_points: usize) -> Option<(Disk, usize, f64)> {
    let near = inliers(pts, &init, 0.5);
    if near.len() < min_points {
        return None;
    }
    let c = fit_circle(&near, init)?;
    // residuals scaled to a common noise: z = e sqrt(w / median w)
    let mut ws: Vec<f32> = near.iter().map(|p| p.2 as f32).collect();
    let w_mid = median(std::mem::take(&mut ws)) as f64;
    let z = |p: &EdgePt| ((p.0 - c.u).hypot(p.1 - c.v) - c.r) * (p.2 / w_mid).sqrt();
    let sigma =
        (1.4826 * median(near.iter().map(|p| z(p).abs() as f32).collect()) as f64).max(0.03);
    let kept: Vec<EdgePt> = near
        .iter()
        .copied()
        .filter(|p| z(p).abs() <= 3.0 * sigma)
        .collect();
    if kept.len() < min_points {
        return None;
    }
    let c = fit_circle(&kept, c)?;
    let res = residuals(&kept, &c);
    let rms = (res.iter().map(|e| e * e).sum::<f64>() / res.len() as f64).sqrt();
    Some((c, kept.len(), rms))
}

/// Refine a grain's rim from the estimate `guess`: a wide pass, then narrower ones about its
/// result. `others` are the neighbouring grains (their rims block rays). None if the rim
/// shows too few clean edge points.
pub fn refine(
    pic: &Picture,
    guess: Disk,
    others: &[Disk],
    region: Option<&Region>,
    params: &RayParams,
) -> Option<EdgeFit> {
    let mut at = guess;
    let mut last = None;
    let first = params.band_px.max(params.band_per_radius * guess.r);
    // the wide pass only seeds the consensus: at most 256 rays
    let sparse = params
        .spacing_px
        .max(2.0 * std::f64::consts::PI * guess.r / 256.0);
    for (pass, band) in [first, 0.5 * first, FINAL_BAND].into_iter().enumerate() {
        let band = band.min(0.9 * at.r);
        let spacing = if pass == 0 { sparse } else { params.spacing_px };
        let (pts, rays) = edge_points(pic, &at, band, others, region, params, spacing);
        let min_points = params.min_points.max(rays / 10);
        let start = if pass == 0 {
            consensus_circle(&pts, at, band)?
        } else {
            at
        };
        let (disk, points, rms) = robust_fit(&pts, start, min_points)?;
        at = disk;
        last = Some(EdgeFit {
            disk,
            points,
            rays,
            rms,
        });
    }
    last
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn circle_fit_recovers_an_exact_circle() {
        let truth = Disk {
            u: 12.3,
            v: -4.5,
            r: 7.7,
        };
        let pts: Vec<EdgePt> = (0..40)
            .map(|k| {
                let a = k as f64 * 0.3;
                (
                    truth.u + truth.r * a.cos(),
                    truth.v + truth.r * a.sin(),
                    1.0,
                )
            })
            .collect();
        let c = fit_circle(
            &pts,
            Disk {
                u: 11.0,
                v: -3.0,
                r: 9.0,
            },
        )
        .unwrap();
        assert!(
            (c.u - truth.u).abs() < 1e-9
                && (c.v - truth.v).abs() < 1e-9
                && (c.r - truth.r).abs() < 1e-9
        );
    }

    #[test]
    fn robust_fit_ignores_points_inside_the_rim() {
        let truth = Disk {
            u: 0.0,
            v: 0.0,
            r: 40.0,
        };
        let pts: Vec<EdgePt> = (0..200)
            .map(|k| {
                let a = k as f64 * std::f64::consts::PI / 100.0;
                // every other point falls 0.5..4 px inside, as speckle at the rim does
                let depth = if k % 2 == 0 {
                    0.0
                } else {
                    0.5 + (k % 7) as f64 * 0.5
                };
                (
                    (truth.r - depth) * a.cos(),
                    (truth.r - depth) * a.sin(),
                    1.0,
                )
            })
            .collect();
        let guess = Disk {
            u: 1.0,
            v: -1.0,
            r: 37.0,
        };
        let start = consensus_circle(&pts, guess, 8.0).unwrap();
        let (c, kept, _) = robust_fit(&pts, start, 20).unwrap();
        assert!(c.u.hypot(c.v) < 1e-6 && (c.r - 40.0).abs() < 1e-6, "{c:?}");
        assert_eq!(kept, 100);
    }

    #[test]
    fn segment_distance_clamps_to_the_ends() {
        let d = segment_distance((5.0, 3.0), (0.0, 0.0), (1.0, 0.0), 1.0, 4.0);
        assert!((d - 10.0f64.sqrt()).abs() < 1e-12);
        assert!(
            (segment_distance((2.0, 3.0), (0.0, 0.0), (1.0, 0.0), 1.0, 4.0) - 3.0).abs() < 1e-12
        );
    }
}
