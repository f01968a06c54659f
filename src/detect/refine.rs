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
    /// Standard error of the centre from the fit (px): the arc jackknife of `centre_sigma`.
    pub centre_sigma: f64,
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
    /// The lens the picture was taken through: rims are then fitted as circles in the ideal
    /// picture (a lens draws them as slightly oval), and the fit is seen back in the picture.
    pub lens: Option<crate::frame::Lens>,
}

/// A disk of the picture in the ideal picture of `lens` (its radius by the local scale).
fn ideal_disk(lens: &crate::frame::Lens, d: &Disk) -> Disk {
    let [u, v] = lens.undistort([d.u, d.v]);
    Disk {
        u,
        v,
        r: d.r / lens.local_scale([u, v]),
    }
}

/// A disk of the ideal picture of `lens` as the picture shows it.
fn picture_disk(lens: &crate::frame::Lens, d: &Disk) -> Disk {
    let [u, v] = lens.distort([d.u, d.v]);
    Disk {
        u,
        v,
        r: d.r * lens.local_scale([d.u, d.v]),
    }
}

/// Edge points in the frame rims are fitted in: the ideal picture where a lens is given.
fn fit_frame(params: &RayParams, pts: Vec<EdgePt>, at: Disk) -> (Vec<EdgePt>, Disk) {
    match &params.lens {
        Some(lens) => {
            let ideal = pts
                .into_iter()
                .map(|(u, v, w)| {
                    let [u, v] = lens.undistort([u, v]);
                    (u, v, w)
                })
                .collect();
            (ideal, ideal_disk(lens, &at))
        }
        None => (pts, at),
    }
}

/// A disk fitted in [`fit_frame`] back in the picture.
fn from_fit_frame(params: &RayParams, d: Disk) -> Disk {
    match &params.lens {
        Some(lens) => picture_disk(lens, &d),
        None => d,
    }
}

const STEP: f64 = 0.25;

/// An edge point (u, v) in image coordinates and its weight (the step's contrast squared: the
/// crossing's noise is inversely proportional to the contrast).
type EdgePt = (f64, f64, f64);
/// Half-width of the second, final search band (px): room for the blurred step and its sides.
const FINAL_BAND: f64 = 3.5;

/// Sample the picture bilinearly (pixel centres at (c + 0.5, r + 0.5)) at the `n` points
/// `start + j step`, j = 0..n, into `out`; false (and `out` unspecified) if any lies outside
/// the pixel centres' hull. The segment is convex, so checking its two ends suffices, and the
/// loop needs no per-sample test.
fn sample_segment(
    pic: &Picture,
    start: (f64, f64),
    step: (f64, f64),
    n: usize,
    out: &mut Vec<f32>,
) -> bool {
    let (x0, y0) = (start.0 - 0.5, start.1 - 0.5);
    let last = (n.max(1) - 1) as f64;
    let (x1, y1) = (x0 + last * step.0, y0 + last * step.1);
    let (xmax, ymax) = ((pic.width - 1) as f64, (pic.height - 1) as f64);
    let inside = |x: f64, y: f64| x >= 0.0 && y >= 0.0 && x < xmax && y < ymax;
    if !inside(x0, y0) || !inside(x1, y1) {
        return false;
    }
    let w = pic.width;
    out.clear();
    out.extend((0..n).map(|j| {
        let (x, y) = (x0 + j as f64 * step.0, y0 + j as f64 * step.1);
        // x, y >= 0: truncation is the floor
        let (c, r) = (x as usize, y as usize);
        let (fx, fy) = ((x - c as f64) as f32, (y - r as f64) as f32);
        let k = r * w + c;
        let (a, b) = (pic.data[k], pic.data[k + 1]);
        let (cc, d) = (pic.data[k + w], pic.data[k + w + 1]);
        let top = a + (b - a) * fx;
        let bottom = cc + (d - cc) * fx;
        top + (bottom - top) * fy
    }));
    true
}

/// Squared distance from point p to the segment a + t d, t in [t0, t1] (d a unit vector).
fn segment_distance2(p: (f64, f64), a: (f64, f64), d: (f64, f64), t0: f64, t1: f64) -> f64 {
    let t = ((p.0 - a.0) * d.0 + (p.1 - a.1) * d.1).clamp(t0, t1);
    let (ex, ey) = (a.0 + t * d.0 - p.0, a.1 + t * d.1 - p.1);
    ex * ex + ey * ey
}

/// Distance between two points.
#[inline]
fn dist(ax: f64, ay: f64, bx: f64, by: f64) -> f64 {
    let (dx, dy) = (ax - bx, ay - by);
    (dx * dx + dy * dy).sqrt()
}

/// The cast rays: directions and their profiles (radii r - band + j STEP), `samples` each,
/// stored one after the other.
struct Rays {
    dirs: Vec<(f64, f64)>,
    samples: usize,
    data: Vec<f32>,
}

impl Rays {
    fn len(&self) -> usize {
        self.dirs.len()
    }

    fn profile(&self, k: usize) -> &[f32] {
        &self.data[k * self.samples..(k + 1) * self.samples]
    }

    fn profiles(&self) -> impl Iterator<Item = &[f32]> {
        self.data.chunks_exact(self.samples)
    }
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
) -> Rays {
    let n = ((2.0 * std::f64::consts::PI * at.r / spacing).round() as usize).clamp(64, 1440);
    let clearance = params.clearance_px;
    let samples = (2.0 * band / STEP).round() as usize + 1;
    let rho0 = at.r - band;
    let reach2: Vec<f64> = others.iter().map(|o| (o.r + clearance).powi(2)).collect();
    let mut rays = Rays {
        dirs: Vec::with_capacity(n),
        samples,
        data: Vec::with_capacity(n * samples),
    };
    let mut profile = Vec::with_capacity(samples);
    for k in 0..n {
        let phi = 2.0 * std::f64::consts::PI * (k as f64 + 0.5) / n as f64;
        let dir = (phi.cos(), phi.sin());
        let blocked = others.iter().zip(&reach2).any(|(o, &r2)| {
            segment_distance2((o.u, o.v), (at.u, at.v), dir, at.r - 1.5, at.r + band) < r2
        });
        if blocked {
            continue;
        }
        let outer = (at.u + (at.r + band) * dir.0, at.v + (at.r + band) * dir.1);
        if region.is_some_and(|g| !g.contains(outer.0, outer.1)) {
            continue;
        }
        let start = (at.u + rho0 * dir.0, at.v + rho0 * dir.1);
        let step = (STEP * dir.0, STEP * dir.1);
        if sample_segment(pic, start, step, samples, &mut profile) {
            rays.dirs.push(dir);
            rays.data.extend_from_slice(&profile);
        }
    }
    rays
}

/// Median of a short window (at most 32 samples), without allocating.
fn window_median(w: &[f32]) -> f32 {
    let mut buf = [0f32; 32];
    let v = &mut buf[..w.len()];
    v.copy_from_slice(w);
    quantile(v, 0.5)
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

fn levels(rays: &Rays, band: f64) -> Levels {
    let outer_from = ((2.0 * band - 1.5) / STEP) as usize;
    let inner_to = ((band - 1.0) / STEP) as usize;
    let void: Vec<f32> = rays
        .profiles()
        .flat_map(|p| p[outer_from..].iter().copied())
        .collect();
    let v = median(void.clone());
    let noise = 1.4826 * median(void.iter().map(|x| (x - v).abs()).collect());
    let mut face: Vec<f32> = rays
        .profiles()
        .flat_map(|p| p[..inner_to].iter().copied())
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
    let mut hi = window_median(window(foot - steps(3.0), foot - steps(2.0))?);
    let mut lo = window_median(window(foot + steps(1.0), (foot + steps(2.5)).min(last))?);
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
        hi = window_median(inside);
        lo = window_median(outside);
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
    if rays.len() == 0 {
        return (Vec::new(), 0);
    }
    let lv = levels(&rays, band);
    if lv.face - lv.void < 0.05 {
        return (Vec::new(), rays.len());
    }
    let pts = (0..rays.len())
        .filter_map(|k| {
            let (edge, contrast) = edge_on_ray(rays.profile(k), &lv)?;
            let rho = at.r - band + edge;
            let w = (contrast as f64).powi(2);
            let dir = rays.dirs[k];
            Some((at.u + rho * dir.0, at.v + rho * dir.1, w))
        })
        .collect();
    (pts, rays.len())
}

/// Signed distances of points to a circle's rim (positive outside).
fn residuals(pts: &[EdgePt], c: &Disk) -> Vec<f64> {
    pts.iter().map(|p| dist(p.0, p.1, c.u, c.v) - c.r).collect()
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
            let d = (dx * dx + dy * dy).sqrt().max(1e-12);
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
        r: dist(a.0, a.1, u, v),
    })
}

/// Points within `tol` of a circle's rim.
fn inliers(pts: &[EdgePt], c: &Disk, tol: f64) -> Vec<EdgePt> {
    pts.iter()
        .copied()
        .filter(|p| (dist(p.0, p.1, c.u, c.v) - c.r).abs() <= tol)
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
        let plausible = (c.r - guess.r).abs() <= band && dist(c.u, c.v, guess.u, guess.v) <= band;
        if !plausible {
            continue;
        }
        // |d - r| <= TOL, compared squared
        let (lo, hi) = ((c.r - TOL).max(0.0).powi(2), (c.r + TOL).powi(2));
        let score = pts
            .iter()
            .filter(|p| {
                let (dx, dy) = (p.0 - c.u, p.1 - c.v);
                (lo..=hi).contains(&(dx * dx + dy * dy))
            })
            .count();
        if best.is_none_or(|(s, _)| score > s) {
            best = Some((score, c));
        }
    }
    best.map(|(_, c)| c)
}

/// A robust rim fit: the circle, the points kept and their RMS residual.
struct RimFit {
    disk: Disk,
    kept: Vec<EdgePt>,
    rms: f64,
}

/// Least-squares circle on the points within 0.5 px of `init`, then on those within 3 robust
/// sigma of that fit.
fn robust_fit(pts: &[EdgePt], init: Disk, min_points: usize) -> Option<RimFit> {
    let near = inliers(pts, &init, 0.5);
    if near.len() < min_points {
        return None;
    }
    let c = fit_circle(&near, init)?;
    // residuals scaled to a common noise: z = e sqrt(w / median w)
    let mut ws: Vec<f32> = near.iter().map(|p| p.2 as f32).collect();
    let w_mid = median(std::mem::take(&mut ws)) as f64;
    let z = |p: &EdgePt| (dist(p.0, p.1, c.u, c.v) - c.r) * (p.2 / w_mid).sqrt();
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
    Some(RimFit { disk: c, kept, rms })
}

/// Standard error of a fitted circle's centre (px, sqrt(var u + var v)): the delete-one-arc
/// jackknife over 16 equal arcs of the rim (each arc's points left out in turn, the circle
/// fitted again by one Gauss-Newton step from the full fit, which is as good as a full refit
/// for a shift this small and costs one pass over the points). Whole arcs, not single points, because the edge points' errors are not
/// independent: a speckle band across the rim or a blurred contact biases a run of
/// neighbouring points together, and the least-squares formula, which counts every point as
/// independent, put the centre's error at a third of what the truth shows (docs/STAGES.md). It
/// grows as the points thin out, scatter, or cover less of the rim (a grain boxed in by its
/// neighbours shows only arcs of it). Infinite when fewer than three arcs hold points.
fn centre_sigma(pts: &[EdgePt], c: &Disk) -> f64 {
    const ARCS: usize = 16;
    // per arc, the Gauss-Newton normal matrix and gradient of the fit at c
    let mut normal = [Matrix3::<f64>::zeros(); ARCS];
    let mut gradient = [Vector3::<f64>::zeros(); ARCS];
    let mut filled = [false; ARCS];
    for p in pts {
        let (dx, dy) = (p.0 - c.u, p.1 - c.v);
        let d = (dx * dx + dy * dy).sqrt().max(1e-12);
        let angle = dy.atan2(dx) + std::f64::consts::PI;
        let k = ((angle / std::f64::consts::TAU * ARCS as f64) as usize).min(ARCS - 1);
        let j = Vector3::new(-dx / d, -dy / d, -1.0);
        normal[k] += p.2 * j * j.transpose();
        gradient[k] += p.2 * (d - c.r) * j;
        filled[k] = true;
    }
    let all_n: Matrix3<f64> = normal.iter().sum();
    let all_g: Vector3<f64> = gradient.iter().sum();
    // each arc left out: one Gauss-Newton step from the full fit on the other arcs' points
    let shifts: Option<Vec<Vector3<f64>>> = (0..ARCS)
        .filter(|&k| filled[k])
        .map(|k| (all_n - normal[k]).lu().solve(&(gradient[k] - all_g)))
        .collect();
    let shifts = shifts.unwrap_or_default();
    if shifts.len() < 3 {
        return f64::INFINITY;
    }
    let m = shifts.len() as f64;
    let mean: Vector3<f64> = shifts.iter().sum::<Vector3<f64>>() / m;
    let ss: f64 = shifts
        .iter()
        .map(|s| (s[0] - mean[0]).powi(2) + (s[1] - mean[1]).powi(2))
        .sum();
    ((m - 1.0) / m * ss).sqrt()
}

/// Refine a grain's rim from the estimate `guess`: a wide pass seeding a consensus circle,
/// then `polish` about its result with half that band. `others` are the neighbouring grains
/// (their rims block rays). None if the rim shows too few clean edge points.
pub fn refine(
    pic: &Picture,
    guess: Disk,
    others: &[Disk],
    region: Option<&Region>,
    params: &RayParams,
) -> Option<EdgeFit> {
    let (pts, start, min_points, first) = first_pass(pic, guess, others, region, params)?;
    let at = robust_fit(&pts, start, min_points)?.disk;
    polish(
        pic,
        from_fit_frame(params, at),
        (0.5 * first).max(FINAL_BAND),
        others,
        region,
        params,
    )
}

/// The consensus circle of [`refine`]'s wide pass about `guess`, in the picture, even where too
/// few edge points agree with it for a fit: a better guess to refine from again.
pub fn consensus(
    pic: &Picture,
    guess: Disk,
    others: &[Disk],
    region: Option<&Region>,
    params: &RayParams,
) -> Option<Disk> {
    let (_, start, _, _) = first_pass(pic, guess, others, region, params)?;
    Some(from_fit_frame(params, start))
}

/// The wide pass: edge points within the first band about `guess` (in the fit frame), their
/// consensus circle, the fewest points a fit may rest on, and the band.
fn first_pass(
    pic: &Picture,
    guess: Disk,
    others: &[Disk],
    region: Option<&Region>,
    params: &RayParams,
) -> Option<(Vec<EdgePt>, Disk, usize, f64)> {
    let first = params.band_px.max(params.band_per_radius * guess.r);
    let band = first.min(0.9 * guess.r);
    let (pts, rays) = edge_points(
        pic,
        &guess,
        band,
        others,
        region,
        params,
        sparse(params, &guess),
    );
    let min_points = params.min_points.max(rays / 10);
    let (pts, ideal_guess) = fit_frame(params, pts, guess);
    let start = consensus_circle(&pts, ideal_guess, band)?;
    Some((pts, start, min_points, first))
}

/// The spacing of the passes that only bring a rim closer: at most 256 rays (the final pass
/// casts one ray per `spacing_px` of rim).
fn sparse(params: &RayParams, at: &Disk) -> f64 {
    params
        .spacing_px
        .max(2.0 * std::f64::consts::PI * at.r / 256.0)
}

/// Fit a rim known to about `band` px again: a pass on at most 256 rays within `band` of it,
/// then the final pass on every ray (one per `spacing_px` of rim) within [`FINAL_BAND`],
/// each a robust least-squares circle on the edge points. `others` (the neighbours' current
/// disks) block rays. None if the rim shows too few clean edge points.
fn polish(
    pic: &Picture,
    start: Disk,
    band: f64,
    others: &[Disk],
    region: Option<&Region>,
    params: &RayParams,
) -> Option<EdgeFit> {
    let mut at = start;
    let mut last = None;
    let passes = [(band, sparse(params, &at)), (FINAL_BAND, params.spacing_px)];
    for (pass, (band, spacing)) in passes.into_iter().enumerate() {
        let band = band.min(0.9 * at.r);
        let (pts, rays) = edge_points(pic, &at, band, others, region, params, spacing);
        let min_points = params.min_points.max(rays / 10);
        let (pts, ideal_at) = fit_frame(params, pts, at);
        let fit = robust_fit(&pts, ideal_at, min_points)?;
        let disk = from_fit_frame(params, fit.disk);
        at = disk;
        // the centre's error only for the final pass's fit, the one kept
        let final_pass = pass + 1 == passes.len();
        last = Some(EdgeFit {
            disk,
            points: fit.kept.len(),
            rays,
            rms: fit.rms,
            centre_sigma: if final_pass {
                centre_sigma(&fit.kept, &fit.disk)
            } else {
                f64::NAN
            },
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
        let fit = robust_fit(&pts, start, 20).unwrap();
        let c = fit.disk;
        assert!(c.u.hypot(c.v) < 1e-6 && (c.r - 40.0).abs() < 1e-6, "{c:?}");
        assert_eq!(fit.kept.len(), 100);
    }

    /// `n` points round the arc [from, from + span) of the unit-weight circle (0, 0, 30),
    /// each off the rim by `off(k)`.
    fn rim(n: usize, from: f64, span: f64, off: impl Fn(usize) -> f64) -> Vec<EdgePt> {
        (0..n)
            .map(|k| {
                let a = from + span * k as f64 / n as f64;
                let rho = 30.0 + off(k);
                (rho * a.cos(), rho * a.sin(), 1.0)
            })
            .collect()
    }

    /// Points off the rim by independent N(0, sigma) errors.
    fn noisy_rim(n: usize, span: f64, sigma: f64, seed: u64) -> Vec<EdgePt> {
        use rand_distr::{Distribution, Normal};
        let mut rng = Pcg64::seed_from_u64(seed);
        let noise = Normal::new(0.0, sigma).unwrap();
        let off: Vec<f64> = (0..n).map(|_| noise.sample(&mut rng)).collect();
        rim(n, 0.3, span, |k| off[k])
    }

    fn fitted(pts: &[EdgePt]) -> Disk {
        let guess = Disk {
            u: 0.2,
            v: -0.1,
            r: 29.0,
        };
        fit_circle(pts, guess).unwrap()
    }

    /// The naive reference: each arc left out, the circle fitted again to convergence.
    fn refit_jackknife(pts: &[EdgePt], c: &Disk) -> f64 {
        let arc = |p: &EdgePt| {
            let a = (p.1 - c.v).atan2(p.0 - c.u) + std::f64::consts::PI;
            ((a / std::f64::consts::TAU * 16.0) as usize).min(15)
        };
        let fits: Vec<Disk> = (0..16)
            .filter(|&k| pts.iter().any(|p| arc(p) == k))
            .map(|k| {
                let rest: Vec<EdgePt> = pts.iter().copied().filter(|p| arc(p) != k).collect();
                fit_circle(&rest, *c).unwrap()
            })
            .collect();
        let m = fits.len() as f64;
        let (mu, mv) = (
            fits.iter().map(|d| d.u).sum::<f64>() / m,
            fits.iter().map(|d| d.v).sum::<f64>() / m,
        );
        let ss: f64 = fits
            .iter()
            .map(|d| (d.u - mu).powi(2) + (d.v - mv).powi(2))
            .sum();
        ((m - 1.0) / m * ss).sqrt()
    }

    #[test]
    fn centre_sigma_is_nought_on_an_exact_rim_and_the_centre_error_under_independent_noise() {
        let exact = rim(120, 0.0, std::f64::consts::TAU, |_| 0.0);
        assert!(centre_sigma(&exact, &fitted(&exact)) < 1e-9);
        // independent errors: the centre's error is 2 sigma / sqrt(n) (sqrt(var u + var v)),
        // and so is the jackknife's mean square over many rims
        let (n, sigma, rims) = (160, 0.1, 200);
        let mean_square = (0..rims)
            .map(|seed| {
                let pts = noisy_rim(n, std::f64::consts::TAU, sigma, seed);
                centre_sigma(&pts, &fitted(&pts)).powi(2)
            })
            .sum::<f64>()
            / rims as f64;
        let expected = 2.0 * sigma / (n as f64).sqrt();
        let ratio = mean_square.sqrt() / expected;
        assert!((0.9..1.1).contains(&ratio), "{ratio}");
    }

    #[test]
    fn centre_sigma_grows_when_the_rim_is_half_hidden_or_its_errors_run_together() {
        let full = noisy_rim(160, std::f64::consts::TAU, 0.1, 7);
        let whole = centre_sigma(&full, &fitted(&full));
        // a grain boxed in by its neighbours: the same noise on half the rim (measured 1.9x;
        // half the points alone give sqrt 2)
        let half = noisy_rim(80, std::f64::consts::PI, 0.1, 7);
        let hidden = centre_sigma(&half, &fitted(&half));
        assert!(hidden > 1.5 * whole, "{hidden} against {whole}");
        // the same size of error, but in runs of 20 neighbouring points (a speckle band
        // across the rim), so the points are not independent
        let runs = rim(160, 0.0, std::f64::consts::TAU, |k| {
            if (k / 20) % 2 == 0 { 0.1 } else { -0.1 }
        });
        let together = centre_sigma(&runs, &fitted(&runs));
        assert!(together > 3.0 * whole, "{together} against {whole}");
        assert_eq!(centre_sigma(&half[..2], &fitted(&half)), f64::INFINITY);
    }

    proptest::proptest! {
        /// The one Gauss-Newton step per left-out arc gives the full refits' jackknife.
        #[test]
        fn centre_sigma_matches_the_full_refit_jackknife(
            seed in 0u64..1000,
            span in 2.0f64..6.3,
            sigma in 0.02f64..0.3,
        ) {
            let pts = noisy_rim(120, span, sigma, seed);
            let c = fitted(&pts);
            let (fast, naive) = (centre_sigma(&pts, &c), refit_jackknife(&pts, &c));
            proptest::prop_assert!((fast - naive).abs() <= 0.02 * naive + 1e-9, "{} {}", fast, naive);
        }
    }

    #[test]
    fn segment_distance_clamps_to_the_ends() {
        let d = segment_distance2((5.0, 3.0), (0.0, 0.0), (1.0, 0.0), 1.0, 4.0);
        assert!((d - 10.0).abs() < 1e-12);
        assert!(
            (segment_distance2((2.0, 3.0), (0.0, 0.0), (1.0, 0.0), 1.0, 4.0) - 9.0).abs() < 1e-12
        );
    }
}
