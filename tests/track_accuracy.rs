//! Accuracy of the tracker on rendered ground truth: bias and standard deviation of the
//! displacement and rotation errors over random sub-pixel steps (up to 8 px) and rotations
//! (up to +-15 degrees), for grain radii 40, 80 and 160 px (issue 3's acceptance figures),
//! and what storing the pictures as JPEG costs.

use crate::track_scenes::{Pose, mean_std, picture};
use grainforce::io::image::{BitDepth, Encoding, Picture, PictureFormat, stored};
use grainforce::synth::render::RenderOptions;
use grainforce::track::search::Prediction;
use grainforce::track::{Status, TrackParams, Tracker};
use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64;

struct Errors {
    du: Vec<f64>,
    dv: Vec<f64>,
    dtheta: Vec<f64>,
    sigma: Vec<f64>,
}

/// Track `trials` random steps of one grain of radius `radius`; the errors (found - true).
fn measure(radius: f64, trials: usize, seed: u64) -> Errors {
    measure_stored(radius, trials, seed, None)
}

/// The picture as read back after storing it in `encoding` (a lossy one changes it).
fn stored_as(picture: Picture, encoding: Option<Encoding>) -> Picture {
    match encoding {
        Some(e) => stored(&picture, e).unwrap(),
        None => picture,
    }
}

/// [`measure`] with both pictures of each step stored in `encoding` first.
fn measure_stored(radius: f64, trials: usize, seed: u64, encoding: Option<Encoding>) -> Errors {
    let opts = RenderOptions::default();
    let size = (2.0 * radius + 60.0).ceil() as usize;
    let mut rng = Pcg64::seed_from_u64(seed);
    let mut tracker = Tracker::new(TrackParams::default());
    let mut e = Errors {
        du: vec![],
        dv: vec![],
        dtheta: vec![],
        sigma: vec![],
    };
    for k in 0..trials {
        let step: f64 = rng.random_range(0.0..8.0);
        let dir: f64 = rng.random_range(0.0..std::f64::consts::TAU);
        let rot: f64 = rng.random_range(-15f64..15.0).to_radians();
        let before = Pose {
            id: 7 + k as u64,
            u: size as f64 / 2.0 + rng.random_range(-4.0..4.0),
            v: size as f64 / 2.0 + rng.random_range(-4.0..4.0),
            radius,
            theta: rng.random_range(-3.0..3.0),
        };
        let after = Pose {
            u: before.u + step * dir.cos(),
            v: before.v + step * dir.sin(),
            theta: before.theta + rot,
            ..before
        };
        let p0 = stored_as(
            picture(size, size, &[before], 2 * k as u64, &opts),
            encoding,
        );
        let p1 = stored_as(
            picture(size, size, &[after], 2 * k as u64 + 1, &opts),
            encoding,
        );
        let r = tracker.track(&p0, &p1, before.grain(), Prediction::default(), &[]);
        assert_eq!(r.status, Status::Ok, "trial {k}: {r:?}");
        e.du.push(r.du - (after.u - before.u));
        e.dv.push(r.dv - (after.v - before.v));
        e.dtheta.push(r.dtheta - rot);
        e.sigma.push(r.sigma_px);
    }
    e
}

fn report(radius: f64, e: &Errors) -> ((f64, f64), (f64, f64), (f64, f64)) {
    let (u, v, t) = (mean_std(&e.du), mean_std(&e.dv), mean_std(&e.dtheta));
    println!(
        "R = {radius} px, {} trials: du bias {:+.5} std {:.5} px; dv bias {:+.5} std {:.5} px; dtheta bias {:+.2e} std {:.2e} rad",
        e.du.len(),
        u.0,
        u.1,
        v.0,
        v.1,
        t.0,
        t.1
    );
    // The tracker's own uncertainty estimate must describe the real scatter.
    let predicted = mean_std(&e.sigma).0;
    println!("R = {radius} px: predicted sigma {predicted:.5} px");
    let measured = 0.5 * (u.1 + v.1);
    assert!(
        predicted > measured / 3.0 && predicted < 3.0 * measured,
        "predicted sigma {predicted} px, measured {measured} px"
    );
    (u, v, t)
}

#[test]
fn radius_80_meets_the_displacement_and_rotation_figures() {
    let e = measure(80.0, 30, 80);
    let (u, v, t) = report(80.0, &e);
    for (bias, std) in [u, v] {
        assert!(bias.abs() <= 0.002 && std <= 0.003, "bias {bias} std {std}");
    }
    assert!(t.1 <= 1e-4, "rotation std {}", t.1);
}

#[test]
fn radius_40_meets_the_displacement_figure() {
    let e = measure(40.0, 30, 40);
    let (u, v, _) = report(40.0, &e);
    for (bias, std) in [u, v] {
        assert!(bias.abs() <= 0.008 && std <= 0.008, "bias {bias} std {std}");
    }
}

#[test]
fn radius_160_meets_the_displacement_and_rotation_figures() {
    let e = measure(160.0, 12, 160);
    let (u, v, t) = report(160.0, &e);
    for (bias, std) in [u, v] {
        assert!(bias.abs() <= 0.002 && std <= 0.003, "bias {bias} std {std}");
    }
    assert!(t.1 <= 1e-4, "rotation std {}", t.1);
}

#[test]
fn jpeg_storage_costs_tracking_accuracy_only_at_low_quality() {
    let jpeg = |jpeg_quality| Encoding {
        format: PictureFormat::Jpeg,
        depth: BitDepth::Eight,
        jpeg_quality,
    };
    let mut seen = Vec::new();
    for quality in [None, Some(95), Some(50), Some(20)] {
        let e = measure_stored(80.0, 20, 80, quality.map(jpeg));
        println!("stored as {quality:?} (None: lossless):");
        let (u, v, t) = report(80.0, &e);
        seen.push((0.5 * (u.1 + v.1), u.0.abs().max(v.0.abs()), t.1));
    }
    // measured when this was written (displacement std, px): lossless 0.0010, quality 95
    // 0.0010, 50 0.0015, 20 0.0045 (rotation std 1.9e-5 / 2.1e-5 / 2.7e-5 / 8.1e-5 rad): the
    // speckle's correlation survives block quantisation that hurts the rims (detection)
    let lossless = seen[0].0;
    let (std95, bias95, rot95) = seen[1];
    assert!(
        std95 <= 1.25 * lossless && bias95 <= 0.002 && rot95 <= 1e-4,
        "quality 95: std {std95} px (lossless {lossless}), bias {bias95} px, rotation std {rot95} rad"
    );
    assert!(
        seen[2].0 > std95 && seen[3].0 > 2.0 * lossless,
        "displacement std lossless / 95 / 50 / 20: {seen:?}"
    );
}
