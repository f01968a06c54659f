//! Speed of grain detection (ms per Mpixel) on a rendered picture of touching speckled grains
//! with the real set-up's radii (70-180 px), default options, both cores; and without the flat
//! field (`flat_field = false`), so the ratio is its cost.

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use grainforce::detect::{DetectOptions, detect};
use grainforce::synth::render::{RenderOptions, Scene, render, touching_disks};

fn bench_detect(c: &mut Criterion) {
    let (w, h) = (2400usize, 1800usize);
    let disks = touching_disks(w as f64, h as f64, (70.0, 180.0), 200, 0.2, 4.0, 3);
    let pic = render(
        &Scene::of_pixel_disks(&disks, w, h, 5.6e-5),
        &RenderOptions::default(),
    );
    let mut group = c.benchmark_group("detect");
    group.sample_size(10);
    group.throughput(Throughput::Elements((w * h) as u64));
    for (name, flat_field) in [("", true), ("_no_flat_field", false)] {
        let opts = DetectOptions {
            flat_field,
            ..DetectOptions::default()
        };
        let found = detect(&pic, None, &opts).unwrap().grains.len();
        assert_eq!(found, disks.len(), "bench scene not detected in full");
        group.bench_function(
            format!(
                "{:.1}_mpixel_{}_grains{name}",
                (w * h) as f64 / 1e6,
                disks.len()
            ),
            |b| b.iter(|| detect(&pic, None, &opts).unwrap()),
        );
    }
    group.finish();
}

criterion_group!(benches, bench_detect);
criterion_main!(benches);
