//! Speed of reading a picture (Mpixel/s) in each format grainforce reads: 8- and 16-bit gray
//! PNG and TIFF, and 8-bit JPEG at quality 95. A lab's test is hundreds of 80-Mpixel pictures,
//! each read once by tracking (and once more per refit with `average_pictures`), so this is
//! the part of the run that the choice of format sets.
//!
//! The picture is the detect bench's: touching speckled grains with the real set-up's radii
//! (70-180 px) on 4.3 Mpixel, camera noise on, written once per format before timing.

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use grainforce::io::image::{BitDepth, Encoding, PictureFormat, read_picture, write_gray};
use grainforce::synth::render::{RenderOptions, Scene, render, touching_disks};

fn bench_read(c: &mut Criterion) {
    let (w, h) = (2400usize, 1800usize);
    let disks = touching_disks(w as f64, h as f64, (70.0, 180.0), 200, 0.2, 4.0, 3);
    let picture = render(
        &Scene::of_pixel_disks(&disks, w, h, 5.6e-5),
        &RenderOptions::default(),
    );
    let dir = tempfile::tempdir().unwrap();
    let encodings = [
        (
            "png_8",
            Encoding::lossless(PictureFormat::Png, BitDepth::Eight),
        ),
        (
            "png_16",
            Encoding::lossless(PictureFormat::Png, BitDepth::Sixteen),
        ),
        (
            "tiff_8",
            Encoding::lossless(PictureFormat::Tiff, BitDepth::Eight),
        ),
        (
            "tiff_16",
            Encoding::lossless(PictureFormat::Tiff, BitDepth::Sixteen),
        ),
        (
            "jpeg_95",
            Encoding {
                format: PictureFormat::Jpeg,
                depth: BitDepth::Eight,
                jpeg_quality: 95,
            },
        ),
    ];
    let mut group = c.benchmark_group("read_picture");
    group.sample_size(10);
    group.throughput(Throughput::Elements((w * h) as u64));
    for (name, encoding) in encodings {
        let path = dir
            .path()
            .join(format!("{name}.{}", encoding.format.extension()));
        write_gray(&path, &picture, encoding).unwrap();
        group.bench_function(format!("4.3_mpixel_{name}"), |b| {
            b.iter(|| read_picture(&path).unwrap())
        });
    }
    group.finish();
}

criterion_group!(benches, bench_read);
criterion_main!(benches);
