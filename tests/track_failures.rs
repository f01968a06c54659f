//! Rescue and failure regimes on rendered scenes: a grain jumped 30 px is rescued; heavy
//! noise, blur, a grain leaving the picture and a dropped (blank) frame give a flagged status
//! (`rescued` or `lost`), never an `ok` with a wrong number; the sequence driver carries the
//! grain identities through and finds a grain again after a dropped frame.

use crate::track_scenes::{Pose, picture};
use grainforce::io::image::Picture;
use grainforce::synth::render::RenderOptions;
use grainforce::track::search::Prediction;
use grainforce::track::{Status, TrackParams, Tracker, track_sequence};

/// A 3 x 3 block of grains of radius 40 px with 6 px gaps, in a 360 x 360 picture.
fn block() -> Vec<Pose> {
    let mut poses = Vec::new();
    for j in 0..3 {
        for i in 0..3 {
            poses.push(Pose {
                id: (j * 3 + i) as u64,
                u: 94.3 + 86.0 * i as f64,
                v: 95.1 + 86.0 * j as f64,
                radius: 40.0,
                theta: 0.3 * (i + j) as f64,
            });
        }
    }
    poses
}

/// Every grain moved by a small grain-dependent step and rotation.
fn moved(poses: &[Pose], k: f64) -> Vec<Pose> {
    poses
        .iter()
        .map(|p| Pose {
            u: p.u + k * (0.37 + 0.11 * p.id as f64),
            v: p.v - k * (0.52 - 0.07 * p.id as f64),
            theta: p.theta + k * 0.01 * (p.id as f64 - 4.0),
            ..*p
        })
        .collect()
}

fn quiet() -> TrackParams {
    TrackParams {
        progress: false,
        ..TrackParams::default()
    }
}

/// A flagged result, or an `ok` one that is right to 0.02 px: never a confident wrong number.
fn assert_not_confidently_wrong(status: Status, err_px: f64) {
    assert!(
        status != Status::Ok || err_px < 0.02,
        "status {status} with an error of {err_px} px"
    );
}

#[test]
fn a_grain_jumped_30_px_is_rescued_among_its_neighbours() {
    let opts = RenderOptions::default();
    let mut before = block();
    // Make room: the corner grain 8 jumps 30 px into the free space right and down.
    let size = 400;
    let mut after = moved(&before, 1.0);
    after[8].u = before[8].u + 30.0 * 0.6;
    after[8].v = before[8].v + 30.0 * 0.8;
    before.truncate(9);
    let p0 = picture(size, size, &before, 0, &opts);
    let p1 = picture(size, size, &after, 1, &opts);
    let grains: Vec<_> = before.iter().map(|p| p.grain()).collect();
    let pics = [p0, p1];
    let kin = track_sequence(2, |k| Ok(pics[k].clone()), &grains, &quiet()).unwrap();
    for (i, g) in kin.states[1].iter().enumerate() {
        let err = (g.u - after[i].u).hypot(g.v - after[i].v);
        if i == 8 {
            assert_eq!(g.status, Status::Rescued, "{g:?}");
            assert!(
                g.zncc.unwrap() < 0.9 && g.zncc_rescue.unwrap() > 0.9,
                "{g:?}"
            );
        } else {
            assert_eq!(g.status, Status::Ok, "grain {i}: {g:?}");
        }
        assert!(err < 0.02, "grain {i}: error {err} px, {g:?}");
        let rot = g.theta - (after[i].theta - before[i].theta);
        assert!(rot.abs() < 1e-3, "grain {i}: rotation error {rot}");
    }
}

/// Track one grain of the block from a clean picture to a degraded one.
fn degraded(opts_after: &RenderOptions, shift: (f64, f64)) -> (Status, f64, f64, f64) {
    let before = block();
    let mut after = moved(&before, 1.0);
    after[4].u += shift.0;
    after[4].v += shift.1;
    let p0 = picture(360, 360, &before, 0, &RenderOptions::default());
    let p1 = picture(360, 360, &after, 1, opts_after);
    let mut tracker = Tracker::new(quiet());
    let r = tracker.track(&p0, &p1, before[4].grain(), Prediction::default(), &[]);
    let err = (before[4].u + r.du - after[4].u).hypot(before[4].v + r.dv - after[4].v);
    (r.status, err, r.best_zncc(), r.sigma_px)
}

/// A found grain must be right within its own stated uncertainty (4 sigma in 2D).
fn assert_within_own_uncertainty(status: Status, err: f64, sigma: f64) {
    if status.is_found() {
        assert!(
            err < 4.0 * std::f64::consts::SQRT_2 * sigma,
            "error {err} px, sigma {sigma} px"
        );
    }
}

fn noisy(n: f64) -> RenderOptions {
    RenderOptions {
        noise_sigma: n,
        ..RenderOptions::default()
    }
}

#[test]
fn noise_raises_the_stated_uncertainty_never_the_bias() {
    // 80/255: still measurable; the noise shows in sigma (about 0.001 px when clean), and the
    // smoothing keeps it from pulling the match toward half-pixel positions.
    let (status, err, zncc, sigma) = degraded(&noisy(80.0), (0.0, 0.0));
    println!("noise 80: status {status}, zncc {zncc:.3}, error {err:.4} px, sigma {sigma:.4} px");
    assert!(status.is_found() && sigma > 0.005);
    assert_within_own_uncertainty(status, err, sigma);
}

#[test]
fn heavy_noise_is_flagged() {
    // 160/255: the ZNCC falls below the rescue threshold: flagged, and still honest.
    let (status, err, zncc, sigma) = degraded(&noisy(160.0), (0.0, 0.0));
    println!("noise 160: status {status}, zncc {zncc:.3}, error {err:.4} px, sigma {sigma:.4} px");
    assert_ne!(status, Status::Ok);
    assert_within_own_uncertainty(status, err, sigma);
    // 255/255: the picture is mostly noise: lost.
    let (status, _, zncc, _) = degraded(&noisy(255.0), (0.0, 0.0));
    assert_eq!(status, Status::Lost, "zncc {zncc}");
}

#[test]
fn strong_blur_is_flagged() {
    let blurred = RenderOptions {
        blur_sigma_px: 4.0,
        ..RenderOptions::default()
    };
    let (status, err, zncc, sigma) = degraded(&blurred, (0.0, 0.0));
    println!("status {status}, zncc {zncc:.3}, error {err:.3} px, sigma {sigma:.3} px");
    assert_ne!(status, Status::Ok, "zncc {zncc}, error {err}");
    assert_not_confidently_wrong(status, err);
}

#[test]
fn mild_degradation_stays_ok_and_right() {
    let mild = RenderOptions {
        noise_sigma: 6.0,
        blur_sigma_px: 0.8,
        ..RenderOptions::default()
    };
    let (status, err, _, _) = degraded(&mild, (0.0, 0.0));
    assert_eq!(status, Status::Ok);
    assert!(err < 0.03, "error {err} px");
}

#[test]
fn a_grain_leaving_the_picture_is_lost() {
    // The centre grain is carried 150 px to the right: its pattern is cut by the border.
    let opts = RenderOptions::default();
    let before = vec![Pose {
        id: 3,
        u: 200.2,
        v: 180.7,
        radius: 40.0,
        theta: 0.0,
    }];
    let mut tracker = Tracker::new(quiet());
    let p0 = picture(240, 360, &before, 0, &opts);
    for (k, du) in [(1u64, 25.0), (2, 40.0)] {
        let after = vec![Pose {
            u: before[0].u + du,
            ..before[0]
        }];
        let p1 = picture(240, 360, &after, k, &opts);
        let r = tracker.track(
            &p0,
            &p1,
            before[0].grain(),
            Prediction {
                du,
                dv: 0.0,
                dtheta: 0.0,
            },
            &[],
        );
        // 25 px: two thirds of the pattern is still visible; 40 px: half of it is gone.
        if du < 30.0 {
            assert!(r.status.is_found(), "{r:?}");
            assert!((r.du - du).abs() < 0.02 && r.dv.abs() < 0.02, "{r:?}");
        } else {
            assert_eq!(r.status, Status::Lost, "{r:?}");
            assert!(r.du.is_nan() && r.dtheta.is_nan());
        }
    }
}

#[test]
#[allow(clippy::needless_range_loop)] // grain i is indexed in several states at once
fn a_dropped_frame_is_lost_then_found_again() {
    let opts = RenderOptions::default();
    let poses = block();
    let truth = [
        poses.clone(),
        moved(&poses, 1.0),
        moved(&poses, 2.0),
        moved(&poses, 3.0),
    ];
    let pics: Vec<Picture> = (0..4)
        .map(|k| {
            if k == 2 {
                Picture::filled(360, 360, 0.03)
            } else {
                picture(360, 360, &truth[k], k as u64, &opts)
            }
        })
        .collect();
    let grains: Vec<_> = poses.iter().map(|p| p.grain()).collect();
    let kin = track_sequence(4, |k| Ok(pics[k].clone()), &grains, &quiet()).unwrap();
    assert_eq!(kin.states.len(), 4);
    for i in 0..9 {
        let lost = kin.states[2][i];
        assert_eq!(lost.status, Status::Lost, "{lost:?}");
        assert!(lost.u.is_nan() && lost.du.is_nan() && lost.theta.is_nan());
        for k in [1, 3] {
            let g = kin.states[k][i];
            assert!(g.status.is_found(), "state {k} grain {i}: {g:?}");
            let err = (g.u - truth[k][i].u).hypot(g.v - truth[k][i].v);
            assert!(err < 0.02, "state {k} grain {i}: error {err} px");
            let rot = g.theta - (truth[k][i].theta - truth[0][i].theta);
            assert!(
                rot.abs() < 1e-3,
                "state {k} grain {i}: rotation error {rot}"
            );
        }
        // The increment into state 3 is unknown (state 2 is lost); into state 1 it is not.
        assert!(kin.states[3][i].du.is_nan());
        assert!((kin.states[1][i].du - (truth[1][i].u - truth[0][i].u)).abs() < 0.02);
    }
}

#[test]
fn a_picture_of_another_size_is_an_error() {
    let grains = [Pose {
        id: 0,
        u: 50.0,
        v: 50.0,
        radius: 20.0,
        theta: 0.0,
    }
    .grain()];
    let pics = [
        Picture::filled(100, 100, 0.5),
        Picture::filled(100, 90, 0.5),
    ];
    let err = track_sequence(2, |k| Ok(pics[k].clone()), &grains, &quiet()).unwrap_err();
    assert!(err.to_string().contains("picture 1 is 100 x 90"), "{err}");
}
