//! Speed of the speckle renderer (Mpixel/s) on a dense scene of the real set-up's grain sizes.
//!
//! Grains of radius 100-125 px on a hexagonal lattice of pitch 250 px (about 75 % of the picture
//! covered by speckled faces, as in a packing), 4x4 supersampling, blur and noise on, both cores.

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use grainforce::frame::PixelFrame;
use grainforce::synth::render::{RenderOptions, Scene, SceneGrain, render};

fn hex_scene(width: usize, height: usize) -> Scene {
    let s = 1e-4;
    let pitch = 250.0;
    let mut grains = Vec::new();
    let rows = (height as f64 / (pitch * 0.866)) as usize + 1;
    let cols = (width as f64 / pitch) as usize + 1;
    for r in 0..rows {
        for c in 0..cols {
            let id = (r * cols + c) as u64;
            let u = c as f64 * pitch + if r % 2 == 1 { pitch / 2.0 } else { 0.0 };
            let v = r as f64 * pitch * 0.866;
            let radius = 100.0 + 25.0 * ((id * 7919) % 100) as f64 / 100.0;
            grains.push(SceneGrain {
                id,
                centre: [u * s, (height as f64 - v) * s],
                radius: radius * s,
                theta: 0.01 * id as f64,
            });
        }
    }
    Scene {
        grains,
        walls: None,
        frame: PixelFrame {
            pixel_size_m: s,
            height_px: height as f64,
            lens: None,
            roll: None,
            perspective: None,
        },
        width_px: width,
        height_px: height,
        picture_index: 0,
    }
}

fn bench_render(c: &mut Criterion) {
    let scene = hex_scene(2000, 1000);
    let opts = RenderOptions::default();
    let mut group = c.benchmark_group("render");
    group.sample_size(10);
    group.throughput(Throughput::Elements((2000 * 1000) as u64));
    group.bench_function("2_mpixel_dense_ss4", |b| b.iter(|| render(&scene, &opts)));
    group.finish();
}

criterion_group!(benches, bench_render);
criterion_main!(benches);
