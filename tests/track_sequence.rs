//! The sequence driver on a rendered sequence: identities carried through every picture,
//! rotations accumulating far beyond one step's +-15 degrees, in both reference modes
//! (pattern from the previous picture, or always from the first one), and the grains.csv
//! rows in the physical frame.

use crate::track_scenes::{PIXEL_M, Pose, picture};
use grainforce::frame::PixelFrame;
use grainforce::io::image::Picture;
use grainforce::synth::render::RenderOptions;
use grainforce::track::{Reference, Status, TrackParams, track_sequence};

/// Four grains of radius 50 px, each turning 12 degrees per picture (alternate senses) and
/// moving 2-4 px per picture, over five pictures.
fn sequence() -> (Vec<Vec<Pose>>, Vec<Picture>) {
    let opts = RenderOptions::default();
    let start: Vec<Pose> = (0..4)
        .map(|i| Pose {
            id: 20 + i as u64,
            u: 90.4 + 140.0 * (i % 2) as f64,
            v: 88.8 + 140.0 * (i / 2) as f64,
            radius: 50.0,
            theta: 0.5 * i as f64,
        })
        .collect();
    let truth: Vec<Vec<Pose>> = (0..5)
        .map(|k| {
            start
                .iter()
                .enumerate()
                .map(|(i, p)| {
                    let sense = if i % 2 == 0 { 1.0 } else { -1.0 };
                    Pose {
                        u: p.u + k as f64 * (2.0 + 0.5 * i as f64),
                        v: p.v - k as f64 * (3.1 - 0.3 * i as f64),
                        theta: p.theta + sense * k as f64 * 12f64.to_radians(),
                        ..*p
                    }
                })
                .collect()
        })
        .collect();
    let pics = truth
        .iter()
        .enumerate()
        .map(|(k, poses)| picture(340, 340, poses, k as u64, &opts))
        .collect();
    (truth, pics)
}

#[test]
fn identities_and_accumulated_rotations_in_both_reference_modes() {
    let (truth, pics) = sequence();
    let grains: Vec<_> = truth[0].iter().map(|p| p.grain()).collect();
    for reference in [Reference::Previous, Reference::First] {
        let params = TrackParams {
            reference,
            progress: false,
            ..TrackParams::default()
        };
        let kin = track_sequence(5, |k| Ok(pics[k].clone()), &grains, &params).unwrap();
        for k in 1..5 {
            for (i, g) in kin.states[k].iter().enumerate() {
                let t = truth[k][i];
                assert_eq!(
                    g.status,
                    Status::Ok,
                    "{reference:?} state {k} grain {i}: {g:?}"
                );
                let err = (g.u - t.u).hypot(g.v - t.v);
                assert!(err < 0.015, "{reference:?} state {k} grain {i}: {err} px");
                let rot = g.theta - (t.theta - truth[0][i].theta);
                assert!(
                    rot.abs() < 3e-4,
                    "{reference:?} state {k} grain {i}: {rot} rad"
                );
                let inc = g.dtheta - (t.theta - truth[k - 1][i].theta);
                assert!(inc.abs() < 5e-4, "{reference:?} increment {inc} rad");
            }
        }
        // Four pictures of 12 degrees: 48 degrees in all, tracked in First mode in one jump.
        assert!(kin.states[4][0].theta.to_degrees() > 47.9);
    }
}

#[test]
fn grains_csv_rows_follow_the_data_contract() {
    let (truth, pics) = sequence();
    let grains: Vec<_> = truth[0].iter().map(|p| p.grain()).collect();
    let params = TrackParams {
        progress: false,
        ..TrackParams::default()
    };
    let kin = track_sequence(2, |k| Ok(pics[k].clone()), &grains, &params).unwrap();
    let frame = PixelFrame {
        pixel_size_m: PIXEL_M,
        height_px: 340.0,
        lens: None,
        roll: None,
        perspective: None,
    };
    let names = vec!["a.png".to_string(), "b.png".to_string()];
    let rows = kin.grain_rows(&frame, &names);
    assert_eq!(rows.len(), 8);
    let r = rows.iter().find(|r| r.state == 1 && r.grain == 2).unwrap();
    let t = truth[1][2];
    assert_eq!(r.image, "b.png");
    assert!((r.x_m - t.u * PIXEL_M).abs() < 0.02 * PIXEL_M);
    assert!((r.y_m - (340.0 - t.v) * PIXEL_M).abs() < 0.02 * PIXEL_M);
    // The grain moved up the screen (v decreased): dy > 0 in the physical frame.
    assert!(r.dy_m > 0.0 && (r.dy_m - (truth[0][2].v - t.v) * PIXEL_M).abs() < 0.02 * PIXEL_M);
    assert!(r.zncc.unwrap() > 0.9 && r.status == "ok");
    let first = rows.iter().find(|r| r.state == 0 && r.grain == 2).unwrap();
    assert_eq!((first.zncc, first.theta_rad, first.dx_m), (None, 0.0, 0.0));
}

#[test]
fn a_camera_knocked_and_turned_by_degrees_is_followed_to_every_grain() {
    // 36 grains of radius 30 px on a 70 px lattice; in the second picture everything turned
    // by 6 degrees about the middle (clockwise on the screen) and moved (30, 4) px: the
    // corner grains move 26 px more or less than the middle ones, beyond the rescue window
    // about the one shift of the whole picture
    let opts = RenderOptions::default();
    let first: Vec<Pose> = (0..36)
        .map(|i| Pose {
            id: 100 + i as u64,
            u: 65.3 + 70.0 * (i % 6) as f64,
            v: 64.8 + 70.0 * (i / 6) as f64,
            radius: 30.0,
            theta: 0.1 * i as f64,
        })
        .collect();
    let phi = 6f64.to_radians();
    let (sin, cos) = phi.sin_cos();
    let knocked: Vec<Pose> = first
        .iter()
        .map(|p| {
            let (du, dv) = (p.u - 240.0, p.v - 240.0);
            Pose {
                u: 240.0 + cos * du - sin * dv + 30.0,
                v: 240.0 + sin * du + cos * dv + 4.0,
                theta: p.theta - phi,
                ..*p
            }
        })
        .collect();
    let pics = [
        picture(480, 480, &first, 0, &opts),
        picture(480, 480, &knocked, 1, &opts),
    ];
    let grains: Vec<_> = first.iter().map(|p| p.grain()).collect();
    let params = TrackParams {
        rescue_px: 20,
        progress: false,
        ..TrackParams::default()
    };
    let kin = track_sequence(2, |k| Ok(pics[k].clone()), &grains, &params).unwrap();
    for (i, g) in kin.states[1].iter().enumerate() {
        let t = knocked[i];
        assert!(g.status.is_found(), "grain {i}: {g:?}");
        let err = (g.u - t.u).hypot(g.v - t.v);
        assert!(err < 0.05, "grain {i}: {err} px");
        assert!((g.theta + phi).abs() < 1e-3, "grain {i}: {} rad", g.theta);
    }
}
