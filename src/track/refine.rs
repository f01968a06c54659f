//! Sub-pixel refinement of a grain's displacement and rotation, (u, v, theta) together.
//!
//! Each reference pixel p_i (offset from the centre c0) is mapped to c0 + t + R(theta) p_i in
//! the target picture, which is sampled there with the prefiltered cubic B-spline. The model
//! a g_i + b = f_i with an affine gray-level change (a, b) is fitted by Gauss-Newton on
//! (t_u, t_v, theta, a, b) with the taper weights; minimising over (a, b) for a fixed geometry
//! leaves (1 - ZNCC^2) var(f), so this maximises the ZNCC while staying a least-squares
//! problem with an analytic Jacobian (a g_u, a g_v, a grad(g) . dR/dtheta p_i, g_i, 1).
//! A parabola through three correlation values pixel-locks at 0.03-0.05 px; this does not.

use super::interp::SplineTile;
use super::pattern::Pattern;
use nalgebra::{Matrix5, Vector5};

/// The outcome of one refinement.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Refined {
    /// Displacement (px) of the centre, reference to target.
    pub t: [f64; 2],
    /// Rotation (rad, CCW physical).
    pub theta: f64,
    /// Weighted ZNCC at the solution.
    pub zncc: f64,
    pub iterations: usize,
    /// The step fell below the tolerance within the iteration cap, inside the tile.
    pub converged: bool,
    /// Fraction of the pattern's weight mapped inside the target picture.
    pub visible: f64,
    /// Standard error of each displacement component (px) and of the rotation (rad), from
    /// the residual variance and the inverse normal matrix of the last iteration.
    pub sigma_px: f64,
    pub sigma_rad: f64,
}

/// One Gauss-Newton step and what its normal equations say about the uncertainty.
struct Step {
    delta: Vector5<f64>,
    /// Diagonal of the inverse normal matrix for (t_u, t_v, theta).
    inverse_diagonal: [f64; 3],
    /// Weighted sum of squared residuals and sum of weights.
    chi2: f64,
    weight: f64,
    /// The moments of pattern and target before the step.
    moments: Moments,
}

/// Refinement settings.
#[derive(Debug, Clone, Copy)]
pub struct RefineSettings {
    pub tolerance_px: f64,
    pub max_iterations: usize,
    /// The solution may not wander further than this (px) from the start.
    pub max_drift_px: f64,
}

/// Target position (u, v) of pattern offset `p` for displacement `t` and rotation `theta`.
pub fn warp(centre: [f64; 2], t: [f64; 2], theta: f64, p: [f64; 2]) -> [f64; 2] {
    Rigid::new(centre, t, theta).apply(p)
}

/// The rigid map p -> centre + t + R(theta) p, with its sine and cosine computed once.
#[derive(Debug, Clone, Copy)]
struct Rigid {
    origin: [f64; 2],
    sin: f64,
    cos: f64,
}

impl Rigid {
    fn new(centre: [f64; 2], t: [f64; 2], theta: f64) -> Rigid {
        let (sin, cos) = theta.sin_cos();
        Rigid {
            origin: [centre[0] + t[0], centre[1] + t[1]],
            sin,
            cos,
        }
    }

    fn apply(&self, p: [f64; 2]) -> [f64; 2] {
        [
            self.origin[0] + self.cos * p[0] + self.sin * p[1],
            self.origin[1] - self.sin * p[0] + self.cos * p[1],
        ]
    }
}

/// Stride of the sparse point subset of the first iterations.
const SPARSE: usize = 4;
/// Step size (px) below which the iterations switch to every point.
const SPARSE_UNTIL_PX: f64 = 0.02;

/// Gauss-Newton from (t0, theta0); `size` is the target picture's (width, height).
pub fn refine(
    pattern: &Pattern,
    tile: &SplineTile,
    size: (usize, usize),
    t0: [f64; 2],
    theta0: f64,
    settings: &RefineSettings,
) -> Refined {
    let used = visible_points(pattern, tile, size, t0, theta0, settings.max_drift_px);
    let visible = used.iter().map(|&i| pattern.weights[i]).sum::<f64>() / pattern.full_weight;
    let mut state = Refined {
        t: t0,
        theta: theta0,
        zncc: 0.0,
        iterations: 0,
        converged: false,
        visible,
        sigma_px: f64::NAN,
        sigma_rad: f64::NAN,
    };
    if used.len() < 16 {
        return state;
    }
    let rim = pattern.radius.max(1.0);
    // Far from the optimum a sparse subset of the points steers as well as all of them: the
    // first iterations use every SPARSE-th point, until the step is below SPARSE_UNTIL_PX.
    let sparse: Vec<usize> = used.iter().step_by(SPARSE).copied().collect();
    let mut dense = sparse.len() < 64;
    // a starting guess only: the iterations fit (a, b) with the geometry
    let (mut a, mut b) = gray_fit(
        pattern,
        tile,
        if dense { &used } else { &sparse },
        t0,
        theta0,
    );
    // the moments of the last dense iteration, taken before its step
    let mut last_moments = None;
    while state.iterations < settings.max_iterations {
        state.iterations += 1;
        let points = if dense { &used } else { &sparse };
        let Some(Step {
            delta: step,
            inverse_diagonal: inv,
            chi2,
            weight,
            moments,
        }) = gauss_newton_step(pattern, tile, points, state.t, state.theta, a, b)
        else {
            break;
        };
        last_moments = dense.then_some(moments);
        let variance = chi2 / (weight - 5.0).max(1.0);
        state.sigma_px = (variance * 0.5 * (inv[0] + inv[1])).sqrt();
        state.sigma_rad = (variance * inv[2]).sqrt();
        state.t = [state.t[0] + step[0], state.t[1] + step[1]];
        state.theta += step[2];
        a += step[3];
        b += step[4];
        let drift = (state.t[0] - t0[0]).hypot(state.t[1] - t0[1]);
        if drift > settings.max_drift_px || !a.is_finite() {
            // escaped: the tile need not hold the pattern there, and no ZNCC is taken
            return state;
        }
        let size = step[0].hypot(step[1]).max(step[2].abs() * rim);
        if !dense {
            dense = size < SPARSE_UNTIL_PX;
        } else if size < settings.tolerance_px {
            state.converged = true;
            break;
        }
    }
    // converged: the last step moved the geometry by less than the tolerance, so the ZNCC
    // before it is the solution's (to second order in the step) and needs no extra pass
    state.zncc = match last_moments.filter(|_| state.converged) {
        Some(m) => m.zncc(),
        None => zncc_at(pattern, tile, &used, state.t, state.theta),
    };
    state
}

/// Indices of the pattern points whose target, within `margin` px of the start, stays inside
/// the picture (1 px in from its edges) and inside the tile.
fn visible_points(
    pattern: &Pattern,
    tile: &SplineTile,
    size: (usize, usize),
    t: [f64; 2],
    theta: f64,
    margin: f64,
) -> Vec<usize> {
    let (w, h) = (size.0 as f64, size.1 as f64);
    let map = Rigid::new(pattern.centre, t, theta);
    (0..pattern.offsets.len())
        .filter(|&i| {
            let q = map.apply(pattern.offsets[i]);
            let (x, y) = (q[0] - 0.5, q[1] - 0.5);
            x >= 1.0
                && y >= 1.0
                && x <= w - 2.0
                && y <= h - 2.0
                && tile.contains(x - margin, y - margin)
                && tile.contains(x + margin, y + margin)
        })
        .collect()
}

/// The affine gray-level fit (a, b) of f = a g + b at the starting geometry.
fn gray_fit(
    pattern: &Pattern,
    tile: &SplineTile,
    used: &[usize],
    t: [f64; 2],
    theta: f64,
) -> (f64, f64) {
    let m = moments(pattern, tile, used, t, theta);
    let a = if m.gg > 0.0 { m.fg / m.gg } else { 1.0 };
    (a, m.mean_f - a * m.mean_g)
}

/// Weighted means and centred second moments of the pattern (f) and the target (g).
struct Moments {
    mean_f: f64,
    mean_g: f64,
    ff: f64,
    gg: f64,
    fg: f64,
}

/// Weighted sums of f, g and their products, turned into [`Moments`] at the end.
#[derive(Default)]
struct MomentSums {
    w: f64,
    f: f64,
    g: f64,
    ff: f64,
    gg: f64,
    fg: f64,
}

impl MomentSums {
    #[inline]
    fn add(&mut self, f: f64, g: f64, w: f64) {
        self.w += w;
        self.f += w * f;
        self.g += w * g;
        self.ff += w * f * f;
        self.gg += w * g * g;
        self.fg += w * f * g;
    }

    fn moments(&self) -> Moments {
        let (mf, mg) = (self.f / self.w, self.g / self.w);
        Moments {
            mean_f: mf,
            mean_g: mg,
            ff: self.ff - self.w * mf * mf,
            gg: self.gg - self.w * mg * mg,
            fg: self.fg - self.w * mf * mg,
        }
    }
}

impl Moments {
    /// The weighted ZNCC; 0 for a flat target.
    fn zncc(&self) -> f64 {
        let den = (self.ff * self.gg).sqrt();
        if den > 1e-12 * (self.ff + self.gg).max(1e-300) && den > 0.0 {
            self.fg / den
        } else {
            0.0
        }
    }
}

fn moments(
    pattern: &Pattern,
    tile: &SplineTile,
    used: &[usize],
    t: [f64; 2],
    theta: f64,
) -> Moments {
    let mut sums = MomentSums::default();
    let map = Rigid::new(pattern.centre, t, theta);
    for &i in used {
        let q = map.apply(pattern.offsets[i]);
        let g = tile.value(q[0] - 0.5, q[1] - 0.5);
        sums.add(pattern.values[i], g, pattern.weights[i]);
    }
    sums.moments()
}

/// Weighted ZNCC of the pattern against the target at (t, theta); 0 for a flat target.
pub fn zncc_at(
    pattern: &Pattern,
    tile: &SplineTile,
    used: &[usize],
    t: [f64; 2],
    theta: f64,
) -> f64 {
    if used.is_empty() {
        return 0.0;
    }
    moments(pattern, tile, used, t, theta).zncc()
}

/// One Gauss-Newton step (dt_u, dt_v, dtheta, da, db), or None if the system is singular.
/// The residuals are those before the step.
fn gauss_newton_step(
    pattern: &Pattern,
    tile: &SplineTile,
    used: &[usize],
    t: [f64; 2],
    theta: f64,
    a: f64,
    b: f64,
) -> Option<Step> {
    let map = Rigid::new(pattern.centre, t, theta);
    let (s, c) = (map.sin, map.cos);
    // Upper triangle of the normal matrix and the gradient, accumulated in plain arrays.
    let mut h = [0.0f64; 15];
    let mut gr = [0.0f64; 5];
    let (mut chi2, mut weight) = (0.0, 0.0);
    let mut sums = MomentSums::default();
    for &i in used {
        let p = pattern.offsets[i];
        let q = map.apply(p);
        let g = tile.sample(q[0] - 0.5, q[1] - 0.5);
        let w = pattern.weights[i];
        let e = a * g.value + b - pattern.values[i];
        let du_dth = -s * p[0] + c * p[1];
        let dv_dth = -c * p[0] - s * p[1];
        let j = [
            a * g.dx,
            a * g.dy,
            a * (g.dx * du_dth + g.dy * dv_dth),
            g.value,
            1.0,
        ];
        chi2 += w * e * e;
        weight += w;
        sums.add(pattern.values[i], g.value, w);
        let mut k = 0;
        for r in 0..5 {
            let wj = w * j[r];
            gr[r] += wj * e;
            for jc in &j[r..] {
                h[k] += wj * jc;
                k += 1;
            }
        }
    }
    let mut hess = Matrix5::<f64>::zeros();
    let mut k = 0;
    for r in 0..5 {
        for col in r..5 {
            hess[(r, col)] = h[k];
            hess[(col, r)] = h[k];
            k += 1;
        }
    }
    let grad = Vector5::from_column_slice(&gr);
    let ch = hess.cholesky()?;
    let inverse = ch.inverse();
    Some(Step {
        delta: -ch.solve(&grad),
        inverse_diagonal: [inverse[(0, 0)], inverse[(1, 1)], inverse[(2, 2)]],
        chi2,
        weight,
        moments: sums.moments(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::track::Picture;

    /// A smooth random texture: a sum of a few plane waves (exactly known at any point).
    fn texture(x: f64, y: f64) -> f64 {
        let waves = [
            (0.31, 0.17, 0.3),
            (-0.23, 0.41, 1.1),
            (0.52, -0.12, 2.0),
            (0.09, -0.37, 0.7),
            (0.44, 0.29, 2.9),
        ];
        0.5 + waves
            .iter()
            .map(|&(kx, ky, ph)| 0.08 * (kx * x + ky * y + ph).sin())
            .sum::<f64>()
    }

    fn render(width: usize, height: usize, f: impl Fn(f64, f64) -> f64) -> Picture {
        let mut px = Vec::with_capacity(width * height);
        for r in 0..height {
            for c in 0..width {
                px.push(f(c as f64 + 0.5, r as f64 + 0.5) as f32);
            }
        }
        Picture {
            width,
            height,
            data: px,
        }
    }

    #[test]
    fn recovers_a_known_rigid_motion_of_a_smooth_texture() {
        let centre = [60.2, 58.7];
        let (t, theta): ([f64; 2], f64) = ([1.37, -0.62], 0.05);
        let reference = render(120, 120, texture);
        // Target: I1(c0 + t + R p) = I0(c0 + p), i.e. I1(q) = I0(c0 + R^-1 (q - c0 - t)).
        let target = render(120, 120, |u, v| {
            let d = [u - centre[0] - t[0], v - centre[1] - t[1]];
            let (s, c) = theta.sin_cos();
            texture(
                centre[0] + c * d[0] - s * d[1],
                centre[1] + s * d[0] + c * d[1],
            )
        });
        let pattern = Pattern::new(&reference, centre, 40.0, 0.8, 0.1, 0.0);
        let tile = SplineTile::around(&target, 10.0, 110.0, 10.0, 110.0, 0.0);
        let settings = RefineSettings {
            tolerance_px: 1e-6,
            max_iterations: 30,
            max_drift_px: 4.0,
        };
        let r = refine(&pattern, &tile, (120, 120), [1.0, -1.0], 0.03, &settings);
        assert!(r.converged, "{r:?}");
        assert!(
            (r.t[0] - t[0]).abs() < 2e-3 && (r.t[1] - t[1]).abs() < 2e-3,
            "{r:?}"
        );
        assert!((r.theta - theta).abs() < 1e-4, "{r:?}");
        assert!(r.zncc > 0.999);
        assert!((r.visible - 1.0).abs() < 1e-12);
    }

    #[test]
    fn warp_is_counter_clockwise_in_the_physical_frame() {
        // A point right of the centre, rotated by +90 degrees CCW, goes up (v decreases).
        let q = warp(
            [0.0, 0.0],
            [0.0, 0.0],
            std::f64::consts::FRAC_PI_2,
            [1.0, 0.0],
        );
        assert!(q[0].abs() < 1e-12 && (q[1] + 1.0).abs() < 1e-12);
    }
}
