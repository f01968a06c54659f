//! Report section `track`: grain detection and particle image tracking (issue 3) on small
//! synthetic renderings (one grain per picture pair for tracking, a cluster of touching grains
//! for detection; no MD), against the thresholds:
//! - detection: grains found and spurious, centre and radius error RMS (radii >= 30 px);
//! - tracking accuracy: bias and standard deviation of u, v, theta for R = 40, 80, 160 px over
//!   random steps of up to 8 px and +-15 degrees (noise 2/255, 8-bit, default speckle);
//! - speed against accuracy: a sweep over the pattern ratio, the interpolation's pre-smoothing
//!   and the refinement tolerance, one thread, written to a CSV and a chart;
//! - pictures stored as JPEG: detection and tracking against the quality;
//! - where tracking fails: displacement error and lost fraction against image noise, blur and
//!   rotation per step, the breakdown point (first level where fewer than 90 % of the grains
//!   are tracked within 0.05 px) marked, and how many grains were trusted but wrong.

use super::{Check, Context, Limit, Section, number};
use crate::detect::{DetectOptions, DetectedGrain, detect};
use crate::frame::{Lens, PixelFrame};
use crate::io::image::{BitDepth, Encoding, Picture, PictureFormat, stored};
use crate::report::plots::{LineChart, Series, line_chart};
use crate::synth::render::{RenderOptions, Scene, SceneGrain, render, touching_disks};
use crate::track::search::Prediction;
use crate::track::{GrainPx, TrackParams, Tracker};
use plotters::prelude::SeriesLabelPosition;
use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64;
use rayon::prelude::*;
use std::fmt::Write as _;
use std::time::Instant;

/// Pixel size of the scenes (m/px); the detector and tracker see pixels only.
const PIXEL_M: f64 = 1e-4;
/// Largest step (px) and rotation (degrees) of the accuracy trials (issue 3).
const STEP_PX: f64 = 8.0;
const ROTATION_DEG: f64 = 15.0;
/// A found grain is tracked "well" within this displacement error (px; the tracker's default
/// `max_sigma_px`), and "wrong" beyond this one (px).
const GOOD_PX: f64 = 0.05;
const WRONG_PX: f64 = 0.5;
/// Breakdown: the first level where fewer than this fraction of grains are tracked well.
const BREAKDOWN_GOOD: f64 = 0.9;
/// Radius (px) of the grains of the sweep and of the failure scans.
const PROBE_RADIUS: f64 = 80.0;

/// A detection scene: width, height, grains, radius range (px), seed.
type DetectScene = (usize, usize, usize, (f64, f64), u64);

/// How much work each part does in a profile.
struct Sizes {
    /// Detection scenes: (width, height, grains, radius range, seed).
    detect: Vec<DetectScene>,
    /// Trials per radius of R = 40, 80, 160 px.
    accuracy: [usize; 3],
    sweep: usize,
    failure: usize,
}

fn sizes(quick: bool) -> Sizes {
    if quick {
        Sizes {
            detect: vec![(1000, 800, 40, (30.0, 80.0), 11)],
            accuracy: [12, 12, 4],
            sweep: 4,
            failure: 6,
        }
    } else {
        Sizes {
            detect: vec![
                (1000, 800, 40, (30.0, 80.0), 11),
                (2000, 1600, 160, (30.0, 80.0), 12),
                (2400, 1800, 200, (70.0, 180.0), 3),
            ],
            accuracy: [120, 120, 48],
            sweep: 24,
            failure: 40,
        }
    }
}

// ---------------------------------------------------------------------------------------------
// Detection.

/// Scores of one detection against its scene.
struct DetectScore {
    grains: usize,
    found: usize,
    spurious: usize,
    untrusted: usize,
    centre_rms: f64,
    radius_rms: f64,
    seconds: f64,
}

/// Root mean square; NaN for no values (a gap in the charts).
fn rms(v: &[f64]) -> f64 {
    (v.iter().map(|x| x * x).sum::<f64>() / v.len() as f64).sqrt()
}

/// Render a cluster of touching grains with `lighting`'s renderer, detect them (with or
/// without the flat field), and score against the disks: a truth disk is found if a detection
/// lies within 3 px of its centre.
fn detect_scene(scene: &DetectScene, lighting: &RenderOptions, flat_field: bool) -> DetectScore {
    let how = Reading {
        flat_field,
        ..Reading::default()
    };
    detect_through(scene, lighting, how)
}

/// How a detection scene's picture is taken and read: through a lens (given to the detector
/// if `corrected`), with or without the flat field, stored as JPEG of a quality or lossless.
#[derive(Clone, Copy)]
struct Reading {
    lens: Option<Lens>,
    corrected: bool,
    flat_field: bool,
    jpeg: Option<u8>,
}

impl Default for Reading {
    fn default() -> Self {
        Reading {
            lens: None,
            corrected: false,
            flat_field: true,
            jpeg: None,
        }
    }
}

/// [`detect_scene`] read as `how` says: photographed through its lens (the cluster's disks
/// are the ideal picture's), detected with the lens given (`corrected`: rims fitted in the
/// ideal picture, and the grains scored there) or read as a uniform grid (scored where the
/// picture shows them), and stored first as JPEG if it says so.
fn detect_through(
    &(w, h, count, radii, seed): &DetectScene,
    lighting: &RenderOptions,
    how: Reading,
) -> DetectScore {
    let truth = touching_disks(w as f64, h as f64, radii, count, 0.1, 6.0, seed);
    let mut scene = Scene::of_pixel_disks(&truth, w, h, PIXEL_M);
    scene.frame.lens = how.lens;
    let pic = stored_as(render(&scene, lighting), how.jpeg);
    let opts = DetectOptions {
        min_radius_px: 0.8 * radii.0,
        flat_field: how.flat_field,
        lens: how.lens.filter(|_| how.corrected),
        ..DetectOptions::default()
    };
    let start = Instant::now();
    let mut found = detect(&pic, None, &opts).map_or_else(|_| Vec::new(), |d| d.grains);
    let seconds = start.elapsed().as_secs_f64();
    if let Some(lens) = opts.lens {
        for g in &mut found {
            let [u, v] = lens.undistort([g.u, g.v]);
            (g.u, g.v, g.radius) = (u, v, g.radius / lens.local_scale([u, v]));
        }
    }
    let near = |t: &[f64; 3], g: &DetectedGrain| (g.u - t[0]).hypot(g.v - t[1]) < 3.0;
    let (mut centre, mut radius, mut untrusted, mut hits) = (Vec::new(), Vec::new(), 0, 0);
    for t in &truth {
        let Some(g) = found.iter().find(|g| near(t, g)) else {
            continue;
        };
        hits += 1;
        if g.flags.trusted() {
            centre.push((g.u - t[0]).hypot(g.v - t[1]));
            radius.push(g.radius - t[2]);
        } else {
            untrusted += 1;
        }
    }
    DetectScore {
        grains: truth.len(),
        found: hits,
        spurious: found
            .iter()
            .filter(|g| !truth.iter().any(|t| near(t, g)))
            .count(),
        untrusted,
        centre_rms: rms(&centre),
        radius_rms: rms(&radius),
        seconds,
    }
}

fn detection_part(sizes: &Sizes, md: &mut String, checks: &mut Vec<Check>) {
    md.push_str(
        "### Detection\n\nClusters of touching speckled grains (`touching_disks`, 0.1 px \
         overlaps, default renderer: noise 2/255, 8-bit), detected with the default options \
         (minimum radius 0.8 of the smallest). A grain is found if a detection lies within 3 px \
         of its centre; errors are over the found, trusted grains.\n\n\
         | picture | grains | R (px) | found | spurious | untrusted | centre RMS (px) | radius RMS (px) | detect (s) |\n\
         |---|---|---|---|---|---|---|---|---|\n",
    );
    let scores: Vec<(String, (f64, f64), DetectScore)> = sizes
        .detect
        .iter()
        .map(|s| {
            let score = detect_scene(s, &RenderOptions::default(), true);
            (format!("{} x {}", s.0, s.1), s.3, score)
        })
        .collect();
    for (name, radii, s) in &scores {
        let _ = writeln!(
            md,
            "| {name} | {} | {}-{} | {} | {} | {} | {:.4} | {:.4} | {:.2} |",
            s.grains,
            radii.0,
            radii.1,
            s.found,
            s.spurious,
            s.untrusted,
            s.centre_rms,
            s.radius_rms,
            s.seconds
        );
    }
    let missed: usize = scores.iter().map(|(_, _, s)| s.grains - s.found).sum();
    let spurious: usize = scores.iter().map(|(_, _, s)| s.spurious).sum();
    let worst = |f: fn(&DetectScore) -> f64| {
        scores
            .iter()
            .map(|(_, _, s)| f(s))
            .fold(
                f64::NEG_INFINITY,
                |a, b| if b.is_nan() { b } else { a.max(b) },
            )
    };
    checks.push(Check::required(
        "detection: grains missed (touching clusters)",
        missed as f64,
        Limit::AtMost(0.0),
    ));
    checks.push(Check::required(
        "detection: spurious grains",
        spurious as f64,
        Limit::AtMost(0.0),
    ));
    checks.push(Check::required(
        "detection: centre error RMS, worst scene (px)",
        worst(|s| s.centre_rms),
        Limit::AtMost(0.05),
    ));
    checks.push(Check::required(
        "detection: radius error RMS, worst scene (px)",
        worst(|s| s.radius_rms),
        Limit::AtMost(0.1),
    ));
    md.push_str(
        "\nThe threshold + distance-transform finder of the paper's lab finds 70 % of \
         speckled grains at 8 px centre error (issue 3). On the shipped sample (an MD packing \
         with walls, radii 25-62 px, `tests/detect_sample.rs`) the centre RMS is larger for the \
         r = 25 px grains boxed in by neighbours, which show least free rim.\n\n",
    );
}

/// The darkest light (share of the brightest) down to which the flat field must find every
/// grain of the lighting scenes.
const DIMMEST_CHECKED: f64 = 0.2;

/// The lightings of the uneven-lighting table: (light lost left to right, vignetting).
const LIGHTINGS: [(f64, f64); 7] = [
    (0.3, 0.0),
    (0.5, 0.0),
    (0.7, 0.0),
    (0.85, 0.0),
    (0.0, 0.5),
    (0.0, 0.8),
    (0.6, 0.4),
];

/// The lenses of the report's lens table: (k1, k2, p1, p2) on a focal length of the picture's
/// half-diagonal, centred (k1 = -0.01 pulls the corners in by 1 %).
const LENSES: [(f64, f64, f64, f64); 5] = [
    (-0.005, 0.0, 0.0, 0.0),
    (-0.01, 0.0, 0.0, 0.0),
    (-0.02, 0.0, 0.0, 0.0),
    (0.01, 0.0, 0.0, 0.0),
    (-0.01, 0.002, 5e-4, -5e-4),
];

/// The first detection scene through distorting lenses, detected with the calibrated lens and
/// read as a uniform grid.
fn lens_part(sizes: &Sizes, md: &mut String, checks: &mut Vec<Check>) {
    let scene = &sizes.detect[0];
    let (w, h) = (scene.0 as f64, scene.1 as f64);
    let _ = write!(
        md,
        "### Detection through a lens\n\nThe first scene above ({} x {}, {} grains) rendered \
         through OpenCV's distortion model (`frame::lens`; the renderer samples the scene where \
         each sensor point sees it), focal length the picture's half-diagonal, principal point \
         its centre. Detected with the calibrated lens (`lens`: rims fitted as circles in the \
         ideal picture, scored there) and read as a uniform grid (scored where the picture \
         shows the grains). Found within 3 px, RMS over the found, trusted grains.\n\n\
         | k1 | k2 | p1 | p2 | corner shift (px) | found, lens / uniform | centre RMS (px), lens / uniform \
         | radius RMS (px), lens / uniform |\n|---|---|---|---|---|---|---|---|\n",
        scene.0, scene.1, scene.2
    );
    let mut worst: (usize, f64) = (0, 0.0);
    for &(k1, k2, p1, p2) in &LENSES {
        let lens = Lens {
            k2,
            p1,
            p2,
            ..Lens::radial(k1, w.hypot(h) / 2.0, (w, h))
        };
        let lit = RenderOptions::default();
        let through = |corrected| Reading {
            lens: Some(lens),
            corrected,
            ..Reading::default()
        };
        let (fixed, plain) = (
            detect_through(scene, &lit, through(true)),
            detect_through(scene, &lit, through(false)),
        );
        let corner = lens.distort([0.0, 0.0]);
        let shift = corner[0].hypot(corner[1]);
        if shift <= 0.01 * w.hypot(h) / 2.0 + 1e-9 {
            worst.0 += fixed.grains - fixed.found + fixed.spurious;
            worst.1 = worst.1.max(fixed.centre_rms);
        }
        let _ = writeln!(
            md,
            "| {k1} | {k2} | {p1} | {p2} | {shift:.1} | {} / {} | {:.4} / {:.4} | {:.4} / {:.4} |",
            fixed.found,
            plain.found,
            fixed.centre_rms,
            plain.centre_rms,
            fixed.radius_rms,
            plain.radius_rms
        );
    }
    checks.push(Check::required(
        "detection through a calibrated lens (corner shift <= 1 %): grains missed or spurious",
        worst.0 as f64,
        Limit::AtMost(0.0),
    ));
    checks.push(Check::required(
        "detection through a calibrated lens (corner shift <= 1 %): worst centre RMS (px)",
        worst.1,
        Limit::AtMost(0.05),
    ));
    md.push_str(
        "\nOn the shipped sample's dense packing (200 grains, 6 states) through k1 = -0.005, \
         -0.01 and -0.02 the whole pipeline with the calibrated lens converges on every state \
         and the uniform grid on none (`tests/pipeline_lens.rs`); from k1 = -0.01 on, 1-2 \
         small grains boxed in by their neighbours keep a coarse estimate even with the lens, \
         flagged in `detection.csv` (docs/STAGES.md).\n\n",
    );
}

/// The first detection scene under uneven lighting, with and without the flat field: where
/// the flat field finds every grain, and where the dark side's noise defeats it.
fn lighting_part(sizes: &Sizes, md: &mut String, checks: &mut Vec<Check>) {
    let scene = &sizes.detect[0];
    let _ = write!(
        md,
        "### Detection under uneven lighting\n\nThe first scene above ({} x {}, {} grains) \
         rendered with a light gradient (the share of the light lost from the left edge to \
         the right, as under a lamp on one side) and lens vignetting (lost at the corners), \
         before the camera noise, so the dark side has the lower signal-to-noise ratio it has \
         on a sensor. Detected with the flat field (`[detection] flat_field`, the default: each \
         coarse block divided by the local face level) and without it (one threshold on the \
         raw picture).\n\n\
         | light gradient | vignetting | darkest light | found, raw threshold | found, flat field \
         | untrusted | centre RMS (px) | radius RMS (px) |\n|---|---|---|---|---|---|---|---|\n",
        scene.0, scene.1, scene.2
    );
    let mut missed_lit = 0;
    for &(gradient, vignetting) in &LIGHTINGS {
        let lit = RenderOptions {
            light_gradient: gradient,
            vignetting,
            ..RenderOptions::default()
        };
        let (flat, raw) = (
            detect_scene(scene, &lit, true),
            detect_scene(scene, &lit, false),
        );
        // the darkest pixel centre: a right-hand corner
        let (w, h) = (scene.0 as f64, scene.1 as f64);
        let light = lit.light_at(w - 0.5, h - 0.5, (w, h));
        if light >= DIMMEST_CHECKED {
            missed_lit += flat.grains - flat.found + flat.spurious;
        }
        let _ = writeln!(
            md,
            "| {gradient} | {vignetting} | {light:.2} | {} | {} | {} | {:.4} | {:.4} |",
            raw.found, flat.found, flat.untrusted, flat.centre_rms, flat.radius_rms
        );
    }
    checks.push(Check::required(
        "detection under uneven lighting (darkest light >= 0.2), flat field: grains missed or spurious",
        missed_lit as f64,
        Limit::AtMost(0.0),
    ));
    md.push_str(
        "\nThe required check covers the lightings whose darkest light is at least 0.2 of the \
         brightest. At 0.2 the speckle on the dark side is 1.8 noise sigma above the void, \
         inside the 3 sigma a pore's pixels reach, and a block is still told from a pore by how \
         its pixels fall about the void level (`detect::binarise::void_blocks`: most of a \
         pore's within 1 sigma of it, few of the speckle's). Darker (the 0.15 row, 1.3 sigma) \
         a block's 16 pixels no longer tell them apart, and a grain can be lost with either \
         threshold. On the shipped sample's dense packing the flat field finds every grain and \
         CDM converges on every state down to a fifth of the light (`tests/pipeline_lighting.rs`, \
         docs/STAGES.md).\n\n",
    );
}

// ---------------------------------------------------------------------------------------------
// Tracking trials.

/// One rendered step of one grain: the two pictures, the grain in the first, and the true
/// (du, dv, dtheta).
struct Trial {
    p0: Picture,
    p1: Picture,
    grain: GrainPx,
    truth: [f64; 3],
}

/// A picture of one grain at (u, v, theta) (px, rad); `index` seeds the camera noise.
fn one_grain(
    size: usize,
    pose: [f64; 3],
    radius: f64,
    id: u64,
    index: u64,
    opts: &RenderOptions,
) -> Picture {
    let frame = PixelFrame {
        pixel_size_m: PIXEL_M,
        height_px: size as f64,
        lens: None,
        roll: None,
        perspective: None,
    };
    let scene = Scene {
        grains: vec![SceneGrain {
            id,
            centre: frame.to_metres(pose[0], pose[1]),
            radius: radius * PIXEL_M,
            theta: pose[2],
        }],
        walls: None,
        frame,
        width_px: size,
        height_px: size,
        picture_index: index,
    };
    render(&scene, opts)
}

/// How a set of trials moves its grain: steps of up to `step` px in a random direction and
/// rotations uniform in +-`rotation` rad, or of exactly +-`rotation` if `fixed_rotation`.
#[derive(Clone, Copy)]
struct Motion {
    step: f64,
    rotation: f64,
    fixed_rotation: bool,
}

const ACCURACY_MOTION: Motion = Motion {
    step: STEP_PX,
    rotation: ROTATION_DEG * std::f64::consts::PI / 180.0,
    fixed_rotation: false,
};

/// `count` random steps of a grain of radius `radius`, rendered with `opts` (in parallel).
fn trials(
    radius: f64,
    count: usize,
    motion: Motion,
    opts: &RenderOptions,
    seed: u64,
) -> Vec<Trial> {
    let size = (2.0 * (radius + motion.step) + 40.0).ceil() as usize;
    let mut rng = Pcg64::seed_from_u64(seed);
    let plans: Vec<([f64; 3], [f64; 3])> = (0..count)
        .map(|_| {
            let c = size as f64 / 2.0 - 0.5 * motion.step;
            let start = [
                c + rng.random_range(-1.0..1.0),
                c + rng.random_range(-1.0..1.0),
                rng.random_range(-3.0..3.0),
            ];
            let d: f64 = rng.random_range(0.0..motion.step);
            let dir: f64 = rng.random_range(0.0..std::f64::consts::TAU);
            let rot = if motion.fixed_rotation {
                motion.rotation * if rng.random_bool(0.5) { 1.0 } else { -1.0 }
            } else {
                rng.random_range(-motion.rotation..=motion.rotation)
            };
            (start, [d * dir.cos(), d * dir.sin(), rot])
        })
        .collect();
    plans
        .into_par_iter()
        .enumerate()
        .map(|(k, (s, t))| {
            let k = k as u64;
            let moved = [s[0] + t[0], s[1] + t[1], s[2] + t[2]];
            Trial {
                p0: one_grain(size, s, radius, seed + k, 2 * k, opts),
                p1: one_grain(size, moved, radius, seed + k, 2 * k + 1, opts),
                grain: GrainPx {
                    u: s[0],
                    v: s[1],
                    radius,
                },
                truth: t,
            }
        })
        .collect()
}

/// Track every trial (in parallel): the error (found - true) of each, None where lost.
fn track_all(set: &[Trial], params: &TrackParams) -> Vec<Option<[f64; 3]>> {
    set.par_iter()
        .map_init(|| Tracker::new(params.clone()), error_of)
        .collect()
}

fn error_of(tracker: &mut Tracker, t: &Trial) -> Option<[f64; 3]> {
    let r = tracker.track(&t.p0, &t.p1, t.grain, Prediction::default(), &[]);
    r.status
        .is_found()
        .then(|| [r.du - t.truth[0], r.dv - t.truth[1], r.dtheta - t.truth[2]])
}

fn quiet_defaults() -> TrackParams {
    TrackParams {
        progress: false,
        ..TrackParams::default()
    }
}

/// Mean and (sample) standard deviation.
fn mean_std(x: &[f64]) -> (f64, f64) {
    let n = x.len() as f64;
    let mean = x.iter().sum::<f64>() / n;
    let var = x.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / (n - 1.0).max(1.0);
    (mean, var.sqrt())
}

// ---------------------------------------------------------------------------------------------
// Accuracy.

fn accuracy_part(sizes: &Sizes, md: &mut String, checks: &mut Vec<Check>) {
    md.push_str(
        "### Tracking accuracy\n\nOne grain per picture pair, moved by a random step of up to \
         8 px and rotated by up to +-15 degrees, default settings. Bias and standard deviation \
         of the errors (found - true); issue 3's limits: displacement bias <= 0.002 px and std \
         <= 0.003 px for R >= 80 px (<= 0.008 px for R = 40 px), rotation std <= 1e-4 rad for \
         R >= 80 px. TRACKER (brute force + Powell, cubic interpolation) reaches 0.006-0.009 px \
         and 2-4e-4 rad on this kind of picture.\n\n\
         | R (px) | trials | lost | du bias | du std | dv bias | dv std | theta bias (rad) | theta std (rad) |\n\
         |---|---|---|---|---|---|---|---|---|\n",
    );
    let params = quiet_defaults();
    for (k, (&radius, &count)) in [40.0, 80.0, 160.0].iter().zip(&sizes.accuracy).enumerate() {
        let set = trials(
            radius,
            count,
            ACCURACY_MOTION,
            &RenderOptions::default(),
            40 + k as u64,
        );
        let errs = track_all(&set, &params);
        let found: Vec<[f64; 3]> = errs.iter().flatten().copied().collect();
        let col = |i: usize| mean_std(&found.iter().map(|e| e[i]).collect::<Vec<_>>());
        let (u, v, t) = (col(0), col(1), col(2));
        let lost = count - found.len();
        let _ = writeln!(
            md,
            "| {radius} | {count} | {lost} | {:+.5} | {:.5} | {:+.5} | {:.5} | {:+.2e} | {:.2e} |",
            u.0, u.1, v.0, v.1, t.0, t.1
        );
        let (bias_max, std_max) = if radius < 80.0 {
            (0.008, 0.008)
        } else {
            (0.002, 0.003)
        };
        let tracker_paper = "TRACKER 0.006-0.009 px";
        checks.push(Check::required(
            format!("tracking R = {radius} px: grains lost"),
            lost as f64,
            Limit::AtMost(0.0),
        ));
        checks.push(
            Check::required(
                format!(
                    "tracking R = {radius} px: displacement bias magnitude, worse of u, v (px)"
                ),
                u.0.abs().max(v.0.abs()),
                Limit::AtMost(bias_max),
            )
            .paper(tracker_paper),
        );
        checks.push(
            Check::required(
                format!("tracking R = {radius} px: displacement std, worse of u, v (px)"),
                u.1.max(v.1),
                Limit::AtMost(std_max),
            )
            .paper(tracker_paper),
        );
        if radius >= 80.0 {
            checks.push(
                Check::required(
                    format!("tracking R = {radius} px: rotation std (rad)"),
                    t.1,
                    Limit::AtMost(1e-4),
                )
                .paper("TRACKER 2-4e-4 rad"),
            );
        }
    }
    md.push('\n');
}

// ---------------------------------------------------------------------------------------------
// JPEG.

/// The qualities of the JPEG table (None: lossless, the other tables' pictures).
const JPEG_QUALITIES: [Option<u8>; 7] = [
    None,
    Some(98),
    Some(95),
    Some(90),
    Some(80),
    Some(50),
    Some(20),
];
/// The lowest JPEG quality checked against the lossless limits.
const JPEG_CHECKED: u8 = 95;

/// The picture as it reads back stored as 8-bit JPEG of `quality`; unchanged for None.
fn stored_as(picture: Picture, quality: Option<u8>) -> Picture {
    let Some(jpeg_quality) = quality else {
        return picture;
    };
    let encoding = Encoding {
        format: PictureFormat::Jpeg,
        depth: BitDepth::Eight,
        jpeg_quality,
    };
    stored(&picture, encoding).expect("an 8-bit gray picture encodes as JPEG")
}

/// Tracking scores of one set of trials: lost, worse displacement bias and std of u and v
/// (px), rotation std (rad), and the share of the set tracked within [`GOOD_PX`].
fn tracking_scores(set: &[Trial]) -> (usize, f64, f64, f64, f64) {
    let errs = track_all(set, &quiet_defaults());
    let found: Vec<[f64; 3]> = errs.iter().flatten().copied().collect();
    let col = |i: usize| mean_std(&found.iter().map(|e| e[i]).collect::<Vec<_>>());
    let (u, v, t) = (col(0), col(1), col(2));
    let well = found.iter().filter(|e| e[0].hypot(e[1]) <= GOOD_PX).count();
    (
        set.len() - found.len(),
        u.0.abs().max(v.0.abs()),
        u.1.max(v.1),
        t.1,
        well as f64 / set.len() as f64,
    )
}

/// Detection (the last, largest detection scene) and tracking (the accuracy trials at R = 80
/// px) on pictures stored as JPEG of falling quality.
fn jpeg_part(sizes: &Sizes, md: &mut String, checks: &mut Vec<Check>) {
    let scene = sizes.detect.last().expect("a detection scene");
    let _ = write!(
        md,
        "### Pictures stored as JPEG\n\nThe last detection scene above ({} x {}, R {}-{} px) and {} tracking trials at R = {PROBE_RADIUS} px (steps up to 8 px, +-15 \
         degrees), each picture stored as 8-bit JPEG of the quality (the image crate's \
         encoder) before it is read. Detection as in its table; tracking: worse of u and v, \
         the share tracked within {GOOD_PX} px. On the shipped sample's dense packing JPEG \
         costs more: docs/STAGES.md (Detection and tracking, JPEG).\n\n\
         | stored as | found | spurious | untrusted | centre RMS (px) | radius RMS (px) | lost | \
         displacement bias (px) | displacement std (px) | rotation std (rad) | tracked well |\n\
         |---|---|---|---|---|---|---|---|---|---|---|\n",
        scene.0, scene.1, scene.3.0, scene.3.1, sizes.failure
    );
    let lossless = trials(
        PROBE_RADIUS,
        sizes.failure,
        ACCURACY_MOTION,
        &RenderOptions::default(),
        70,
    );
    for quality in JPEG_QUALITIES {
        let how = Reading {
            jpeg: quality,
            ..Reading::default()
        };
        let d = detect_through(scene, &RenderOptions::default(), how);
        let set: Vec<Trial> = lossless
            .iter()
            .map(|t| Trial {
                p0: stored_as(t.p0.clone(), quality),
                p1: stored_as(t.p1.clone(), quality),
                ..*t
            })
            .collect();
        let (lost, bias, std, rotation, well) = tracking_scores(&set);
        let name = quality.map_or("lossless".to_string(), |q| format!("JPEG {q}"));
        let _ = writeln!(
            md,
            "| {name} | {} / {} | {} | {} | {:.4} | {:.4} | {lost} | {bias:.5} | {std:.5} | \
             {rotation:.2e} | {:.0} % |",
            d.found,
            d.grains,
            d.spurious,
            d.untrusted,
            d.centre_rms,
            d.radius_rms,
            100.0 * well
        );
        if quality == Some(JPEG_CHECKED) {
            jpeg_checks(checks, &d, (lost, std, rotation));
        }
    }
    md.push('\n');
}

/// The lossless limits, checked at [`JPEG_CHECKED`].
fn jpeg_checks(checks: &mut Vec<Check>, d: &DetectScore, (lost, std, rotation): (usize, f64, f64)) {
    let at = format!("JPEG {JPEG_CHECKED}");
    let limits = [
        (
            format!("{at}: detection, grains missed or spurious"),
            (d.grains - d.found + d.spurious) as f64,
            0.0,
        ),
        (
            format!("{at}: detection, centre error RMS (px)"),
            d.centre_rms,
            0.05,
        ),
        (
            format!("{at}: tracking R = {PROBE_RADIUS} px, grains lost"),
            lost as f64,
            0.0,
        ),
        (
            format!("{at}: tracking R = {PROBE_RADIUS} px, displacement std (px)"),
            std,
            0.003,
        ),
        (
            format!("{at}: tracking R = {PROBE_RADIUS} px, rotation std (rad)"),
            rotation,
            1e-4,
        ),
    ];
    for (name, value, limit) in limits {
        checks.push(Check::required(name, value, Limit::AtMost(limit)));
    }
}

// ---------------------------------------------------------------------------------------------
// Speed against accuracy.

/// One setting of the sweep and what it gave.
struct SweepRow {
    ratio: f64,
    smoothing: f64,
    tolerance: f64,
    ms: f64,
    disp_rms: f64,
    rot_rms: f64,
    lost: usize,
}

/// Timings of one (trial, setting) pair; the fastest counts (a shared machine's load only ever
/// adds time).
const TIMING_REPEATS: usize = 3;

/// Track every trial with every setting on this thread, the settings taking turns on each
/// trial (so a shared machine's changing load hits them alike): per setting, the median over
/// trials of the ms per grain and the RMS errors of the found grains.
fn timed(set: &[Trial], settings: Vec<TrackParams>) -> Vec<SweepRow> {
    let mut trackers: Vec<Tracker> = settings.into_iter().map(Tracker::new).collect();
    let mut ms = vec![Vec::new(); trackers.len()];
    let mut found = vec![Vec::new(); trackers.len()];
    for t in set {
        for (k, tracker) in trackers.iter_mut().enumerate() {
            let mut fastest = f64::INFINITY;
            for _ in 0..TIMING_REPEATS {
                let start = Instant::now();
                std::hint::black_box(error_of(tracker, t));
                fastest = fastest.min(start.elapsed().as_secs_f64() * 1e3);
            }
            ms[k].push(fastest);
            found[k].extend(error_of(tracker, t));
        }
    }
    trackers
        .iter()
        .zip(ms.iter_mut().zip(&found))
        .map(|(tracker, (ms, found))| {
            let params = tracker.params();
            ms.sort_by(f64::total_cmp);
            let disp: Vec<f64> = found.iter().flat_map(|e| [e[0], e[1]]).collect();
            let rot: Vec<f64> = found.iter().map(|e| e[2]).collect();
            SweepRow {
                ratio: params.pattern_ratio,
                smoothing: params.smoothing_px,
                tolerance: params.tolerance_px,
                ms: ms[ms.len() / 2],
                disp_rms: rms(&disp),
                rot_rms: rms(&rot),
                lost: set.len() - found.len(),
            }
        })
        .collect()
}

/// The sweep's settings: pattern ratio x interpolation pre-smoothing x refinement tolerance.
fn sweep_settings() -> Vec<TrackParams> {
    let mut out = Vec::new();
    for ratio in [0.5, 0.65, 0.8] {
        for smoothing in [0.0, 0.8] {
            for tolerance in [1e-2, 1e-3, 2e-5] {
                out.push(TrackParams {
                    pattern_ratio: ratio,
                    smoothing_px: smoothing,
                    tolerance_px: tolerance,
                    ..quiet_defaults()
                });
            }
        }
    }
    out
}

/// Write the sweep's CSV (in the section's scratch folder).
fn sweep_csv(path: &std::path::Path, rows: &[SweepRow]) -> anyhow::Result<()> {
    let mut text = String::from(
        "radius_px,pattern_ratio,smoothing_px,tolerance_px,ms_per_grain,disp_rms_px,rot_rms_rad,lost\n",
    );
    for r in rows {
        let _ = writeln!(
            text,
            "{PROBE_RADIUS},{},{},{:e},{:.3},{:.6},{:.3e},{}",
            r.ratio, r.smoothing, r.tolerance, r.ms, r.disp_rms, r.rot_rms, r.lost
        );
    }
    crate::io::atomic_write(path, |w| w.write_all(text.as_bytes()))?;
    Ok(())
}

const COLOURS: [[u8; 3]; 6] = [
    [200, 40, 40],
    [40, 80, 200],
    [30, 140, 60],
    [150, 60, 160],
    [230, 140, 20],
    [90, 90, 90],
];

/// Speed against accuracy: the tracker's settings swept on random steps, a table and a figure.
fn sweep_part(ctx: &Context, sizes: &Sizes, md: &mut String) -> anyhow::Result<()> {
    let set = trials(
        PROBE_RADIUS,
        sizes.sweep,
        ACCURACY_MOTION,
        &RenderOptions::default(),
        7,
    );
    let rows = timed(&set, sweep_settings());
    let csv = ctx.scratch("track")?.join("track_sweep.csv");
    sweep_csv(&csv, &rows)?;
    let _ = write!(
        md,
        "### Speed against accuracy\n\nR = {PROBE_RADIUS} px, {} random steps (<= 8 px, \
         +-15 degrees), one thread, wall time per grain per picture pair (median over the steps of \
         the fastest of 3 runs). Settings: \
         pattern ratio (pattern radius / R), the interpolation (prefiltered cubic B-spline, the \
         only kernel the tracker has, of the pictures smoothed by a Gaussian of sigma 0 or \
         0.8 px) and the Gauss-Newton tolerance. The CSV is `{}`.\n\n\
         | pattern ratio | smoothing (px) | tolerance (px) | ms per grain | displacement RMS (px) | rotation RMS (rad) | lost |\n\
         |---|---|---|---|---|---|---|\n",
        set.len(),
        csv.display()
    );
    for r in &rows {
        let mark = if is_default(r) { " (default)" } else { "" };
        let _ = writeln!(
            md,
            "| {}{mark} | {} | {:e} | {:.2} | {:.5} | {:.2e} | {} |",
            r.ratio, r.smoothing, r.tolerance, r.ms, r.disp_rms, r.rot_rms, r.lost
        );
    }
    md.push('\n');
    md.push_str(&sweep_figure(ctx, &rows)?);
    md.push('\n');
    Ok(())
}

/// Whether a row of the sweep has the tracker's default settings.
fn is_default(r: &SweepRow) -> bool {
    let default = quiet_defaults();
    r.ratio == default.pattern_ratio
        && r.smoothing == default.smoothing_px
        && r.tolerance == default.tolerance_px
}

/// Time against displacement error, one curve per pattern ratio and smoothing, the default
/// marked.
fn sweep_figure(ctx: &Context, rows: &[SweepRow]) -> anyhow::Result<String> {
    // one curve per (ratio, smoothing), its points in order of time; the default on its own
    let groups: Vec<(f64, f64)> =
        rows.iter()
            .map(|r| (r.ratio, r.smoothing))
            .fold(Vec::new(), |mut g, k| {
                if !g.contains(&k) {
                    g.push(k);
                }
                g
            });
    let curves: Vec<(String, Vec<f64>, Vec<f64>)> = groups
        .iter()
        .map(|&(ratio, smoothing)| {
            let mut pts: Vec<(f64, f64)> = rows
                .iter()
                .filter(|r| r.ratio == ratio && r.smoothing == smoothing)
                .map(|r| (r.ms, r.disp_rms))
                .collect();
            pts.sort_by(|a, b| a.0.total_cmp(&b.0));
            (
                format!("ratio {ratio}, smoothing {smoothing} px"),
                pts.iter().map(|p| p.0).collect(),
                pts.iter().map(|p| p.1).collect(),
            )
        })
        .collect();
    let mark: Vec<&SweepRow> = rows.iter().filter(|r| is_default(r)).collect();
    let (mx, my): (Vec<f64>, Vec<f64>) = mark.iter().map(|r| (r.ms, r.disp_rms)).unzip();
    let mut series: Vec<Series> = curves
        .iter()
        .zip(COLOURS.iter().cycle())
        .map(|((label, x, y), &colour)| Series {
            label: label.clone(),
            x,
            y,
            colour,
            width: 2,
            dashed: false,
            markers: true,
        })
        .collect();
    series.push(Series {
        label: "default".into(),
        x: &mx,
        y: &my,
        colour: [0, 0, 0],
        width: 8,
        dashed: false,
        markers: true,
    });
    let (png, link) = ctx.figure(
        "track_sweep.png",
        "tracking: time per grain against displacement error",
    )?;
    line_chart(
        &png,
        &LineChart {
            title: "Tracking speed against accuracy (R = 80 px)",
            x_label: "ms per grain per picture pair (one thread)",
            y_label: "displacement error RMS (px)",
            series,
            y_range: None,
            log_x: false,
            log_y: true,
            legend: SeriesLabelPosition::UpperRight,
        },
    )?;
    Ok(link)
}

// ---------------------------------------------------------------------------------------------
// Where tracking fails.

/// One level of a failure scan.
struct Level {
    value: f64,
    disp_rms: f64,
    lost: f64,
    good: f64,
    wrong: usize,
}

/// A failure scan: its name, axis label, levels, and how each level sets up the trials.
struct Scan {
    file: &'static str,
    what: &'static str,
    axis: &'static str,
    levels: &'static [f64],
    setup: fn(f64) -> (RenderOptions, Motion),
}

const SCANS: [Scan; 3] = [
    Scan {
        file: "track_fail_noise.png",
        what: "image noise",
        axis: "camera noise sigma (gray levels of 255)",
        levels: &[2.0, 8.0, 16.0, 32.0, 48.0, 64.0, 96.0, 128.0],
        setup: |x| {
            (
                RenderOptions {
                    noise_sigma: x,
                    ..RenderOptions::default()
                },
                ACCURACY_MOTION,
            )
        },
    },
    Scan {
        file: "track_fail_blur.png",
        what: "blur",
        axis: "optical blur sigma (px)",
        levels: &[0.5, 1.0, 2.0, 4.0, 6.0, 8.0, 12.0, 16.0],
        setup: |x| {
            (
                RenderOptions {
                    blur_sigma_px: x,
                    ..RenderOptions::default()
                },
                ACCURACY_MOTION,
            )
        },
    },
    Scan {
        file: "track_fail_rotation.png",
        what: "rotation per step",
        axis: "rotation per step (degrees, either sign)",
        levels: &[5.0, 15.0, 30.0, 45.0, 60.0, 75.0, 90.0, 135.0],
        setup: |x| {
            (
                RenderOptions::default(),
                Motion {
                    rotation: x.to_radians(),
                    fixed_rotation: true,
                    ..ACCURACY_MOTION
                },
            )
        },
    },
];

impl Scan {
    /// The scan over the rotation per step (the one with an acceptance figure).
    fn is_rotation(&self) -> bool {
        (self.setup)(ROTATION_DEG).1.fixed_rotation
    }
}

fn scan_level(scan: &Scan, value: f64, count: usize, seed: u64) -> Level {
    let (opts, motion) = (scan.setup)(value);
    let set = trials(PROBE_RADIUS, count, motion, &opts, seed);
    let errs = track_all(&set, &quiet_defaults());
    let disp: Vec<f64> = errs.iter().flatten().map(|e| e[0].hypot(e[1])).collect();
    let n = count as f64;
    Level {
        value,
        disp_rms: rms(&disp),
        lost: (count - disp.len()) as f64 / n,
        good: disp.iter().filter(|&&e| e <= GOOD_PX).count() as f64 / n,
        wrong: disp.iter().filter(|&&e| e > WRONG_PX).count(),
    }
}

fn failure_part(
    ctx: &Context,
    sizes: &Sizes,
    md: &mut String,
    checks: &mut Vec<Check>,
) -> anyhow::Result<()> {
    let _ = write!(
        md,
        "### Where tracking fails\n\nR = {PROBE_RADIUS} px, {} trials per level, default \
         settings; one rendering parameter is pushed at a time (the others the defaults: noise \
         2/255, blur 0.5 px, steps <= 8 px and +-15 degrees). A grain is tracked well if it is \
         found within {GOOD_PX} px, wrong if it is found (ok or rescued) more than {WRONG_PX} px \
         off. The breakdown point (marked) is the first level where fewer than {} % are \
         tracked well.\n\n",
        sizes.failure,
        100.0 * BREAKDOWN_GOOD
    );
    let mut wrong = 0;
    for (k, scan) in SCANS.iter().enumerate() {
        let levels: Vec<Level> = scan
            .levels
            .iter()
            .enumerate()
            .map(|(j, &x)| scan_level(scan, x, sizes.failure, 100 * k as u64 + j as u64))
            .collect();
        wrong += levels.iter().map(|l| l.wrong).sum::<usize>();
        let breakdown = levels.iter().find(|l| l.good < BREAKDOWN_GOOD);
        let _ = write!(
            md,
            "{}: breakdown at {}.\n\n| {} | displacement RMS of found (px) | lost | tracked well | wrong |\n|---|---|---|---|---|\n",
            scan.what,
            breakdown.map_or("none within the scan".into(), |l| number(l.value)),
            scan.axis
        );
        for l in &levels {
            let _ = writeln!(
                md,
                "| {} | {} | {:.0} % | {:.0} % | {} |",
                number(l.value),
                if l.disp_rms.is_nan() {
                    "-".to_string()
                } else {
                    format!("{:.4}", l.disp_rms)
                },
                100.0 * l.lost,
                100.0 * l.good,
                l.wrong
            );
        }
        md.push('\n');
        md.push_str(&failure_chart(ctx, scan, &levels, breakdown)?);
        md.push('\n');
        if scan.is_rotation() {
            // issue 3: rotations of at least +-15 degrees per step are caught
            let held = levels
                .iter()
                .take_while(|l| l.good >= BREAKDOWN_GOOD)
                .last()
                .map_or(f64::NAN, |l| l.value);
            checks.push(Check::required(
                "tracking: largest rotation per step tracked well, before the breakdown (degrees)",
                held,
                Limit::AtLeast(ROTATION_DEG),
            ));
        }
    }
    checks.push(Check::required(
        "tracking: grains trusted (ok or rescued) but more than 0.5 px wrong, all failure scans",
        wrong as f64,
        Limit::AtMost(0.0),
    ));
    Ok(())
}

fn failure_chart(
    ctx: &Context,
    scan: &Scan,
    levels: &[Level],
    breakdown: Option<&Level>,
) -> anyhow::Result<String> {
    let x: Vec<f64> = levels.iter().map(|l| l.value).collect();
    let err: Vec<f64> = levels.iter().map(|l| l.disp_rms).collect();
    let lost: Vec<f64> = levels.iter().map(|l| l.lost).collect();
    let not_good: Vec<f64> = levels.iter().map(|l| 1.0 - l.good).collect();
    let (bx, by): (Vec<f64>, Vec<f64>) = breakdown
        .map(|l| (l.value, 1.0 - l.good))
        .into_iter()
        .unzip();
    let series = vec![
        Series {
            label: "displacement error RMS of found grains (px)".into(),
            x: &x,
            y: &err,
            colour: COLOURS[1],
            width: 2,
            dashed: false,
            markers: true,
        },
        Series {
            label: "fraction lost (0 not drawn)".into(),
            x: &x,
            y: &lost,
            colour: COLOURS[0],
            width: 2,
            dashed: true,
            markers: true,
        },
        Series {
            label: format!("fraction not within {GOOD_PX} px"),
            x: &x,
            y: &not_good,
            colour: COLOURS[2],
            width: 2,
            dashed: false,
            markers: true,
        },
        Series {
            label: "breakdown point".into(),
            x: &bx,
            y: &by,
            colour: [0, 0, 0],
            width: 8,
            dashed: false,
            markers: true,
        },
    ];
    let title = format!("Tracking against {} (R = 80 px)", scan.what);
    let (png, link) = ctx.figure(scan.file, &format!("tracking against {}", scan.what))?;
    line_chart(
        &png,
        &LineChart {
            title: &title,
            x_label: scan.axis,
            y_label: "error (px) / fraction of grains",
            series,
            y_range: None,
            log_x: true,
            log_y: true,
            legend: SeriesLabelPosition::UpperLeft,
        },
    )?;
    Ok(link)
}

pub fn section(ctx: &Context) -> anyhow::Result<Section> {
    let sizes = sizes(ctx.quick);
    let mut md = String::new();
    let mut checks = Vec::new();
    detection_part(&sizes, &mut md, &mut checks);
    lighting_part(&sizes, &mut md, &mut checks);
    lens_part(&sizes, &mut md, &mut checks);
    accuracy_part(&sizes, &mut md, &mut checks);
    jpeg_part(&sizes, &mut md, &mut checks);
    sweep_part(ctx, &sizes, &mut md)?;
    failure_part(ctx, &sizes, &mut md, &mut checks)?;
    Ok(Section {
        title: "5. Detection and tracking (issue 3): accuracy, speed against accuracy, where tracking fails".into(),
        markdown: md,
        checks,
        seconds: 0.0,
    })
}
