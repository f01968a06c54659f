//! Tracking speed: milliseconds per grain per picture pair (pixel search + rotation +
//! sub-pixel refinement) at R = 40, 80 and 160 px, on one core (a single `Tracker`, no rayon).
//! The pictures are rendered once, outside the timed loop.

use criterion::{Criterion, criterion_group, criterion_main};
use grainforce::frame::PixelFrame;
use grainforce::io::image::Picture;
use grainforce::synth::render::{RenderOptions, Scene, SceneGrain, render};
use grainforce::track::search::Prediction;
use grainforce::track::{GrainPx, Status, TrackParams, Tracker};
use std::hint::black_box;

/// One grain of radius `r` px, centred, rotated by `theta`, shifted by (du, dv).
fn scene(r: f64, du: f64, dv: f64, theta: f64, index: u64) -> Picture {
    let size = (2.0 * r + 80.0) as usize;
    let frame = PixelFrame {
        pixel_size_m: 1e-4,
        height_px: size as f64,
        lens: None,
        roll: None,
        perspective: None,
    };
    let c = size as f64 / 2.0 + 0.3;
    let scene = Scene {
        grains: vec![SceneGrain {
            id: 1,
            centre: frame.to_metres(c + du, c + dv),
            radius: r * 1e-4,
            theta,
        }],
        walls: None,
        frame,
        width_px: size,
        height_px: size,
        picture_index: index,
    };
    render(&scene, &RenderOptions::default())
}

fn bench_track(c: &mut Criterion) {
    let mut group = c.benchmark_group("track");
    group.sample_size(20);
    for r in [40.0, 80.0, 160.0] {
        let p0 = scene(r, 0.0, 0.0, 0.0, 0);
        let p1 = scene(r, 5.3, -3.7, 0.2, 1);
        let centre = (2.0 * r + 80.0).floor() / 2.0 + 0.3;
        let grain = GrainPx {
            u: centre,
            v: centre,
            radius: r,
        };
        let mut tracker = Tracker::new(TrackParams::default());
        let check = tracker.track(&p0, &p1, grain, Prediction::default(), &[]);
        assert_eq!(check.status, Status::Ok);
        group.bench_function(format!("grain_pair_R{r}"), |b| {
            b.iter(|| black_box(tracker.track(&p0, &p1, grain, Prediction::default(), &[])))
        });
    }
    group.finish();
}

criterion_group!(benches, bench_track);
criterion_main!(benches);
