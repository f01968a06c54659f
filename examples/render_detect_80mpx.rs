//! One full-size run of the renderer and the detector: an 80-Mpixel picture (the real set-up's
//! 556 mm x 459 mm frame at 56.5 um per pixel) of touching speckled grains with the paper's
//! radii (4-10 mm, 71-177 px), timed stage by stage, the detection scored against the scene.
//!
//! `cargo run --release --example render_detect_80mpx` (about a minute and 1 GB of memory).

use std::time::Instant;

use grainforce::detect::{DetectOptions, detect};
use grainforce::synth::render::{RenderOptions, Scene, render, touching_disks};

fn main() {
    let (w, h) = (9840usize, 8124usize);
    let t = Instant::now();
    let disks = touching_disks(w as f64, h as f64, (71.0, 177.0), 1852, 0.2, 4.0, 7);
    println!(
        "scene: {} grains placed in {:.1} s",
        disks.len(),
        t.elapsed().as_secs_f64()
    );
    let scene = Scene::of_pixel_disks(&disks, w, h, 5.65e-5);
    let t = Instant::now();
    let pic = render(&scene, &RenderOptions::default());
    let dt = t.elapsed().as_secs_f64();
    let mpx = (w * h) as f64 / 1e6;
    println!(
        "render: {mpx:.1} Mpixel in {dt:.2} s = {:.2} Mpixel/s",
        mpx / dt
    );
    let t = Instant::now();
    // the smallest grain is 71 px in radius: tell the detector (it sets the closing from it)
    let opts = DetectOptions {
        min_radius_px: 60.0,
        ..DetectOptions::default()
    };
    let det = detect(&pic, None, &opts).expect("detection");
    let dt = t.elapsed().as_secs_f64();
    println!(
        "detect: {} grains in {dt:.2} s = {:.0} ms/Mpixel",
        det.grains.len(),
        1e3 * dt / mpx
    );
    let mut errs = Vec::new();
    for d in &disks {
        let hit = det
            .grains
            .iter()
            .find(|g| (g.u - d[0]).hypot(g.v - d[1]) < 3.0);
        match hit {
            Some(g) => {
                errs.push(((g.u - d[0]).hypot(g.v - d[1]), g.radius - d[2]));
                if (g.radius - d[2]).abs() > 0.2 {
                    println!(
                        "  radius off by {:+.3} px: {d:?} found {g:?}",
                        g.radius - d[2]
                    );
                }
            }
            None => println!("  missed {d:?}"),
        }
    }
    let rms = |f: &dyn Fn(&(f64, f64)) -> f64| {
        (errs.iter().map(|e| f(e).powi(2)).sum::<f64>() / errs.len() as f64).sqrt()
    };
    println!(
        "found {} of {} ({} spurious); centre RMS {:.4} px, radius RMS {:.4} px",
        errs.len(),
        disks.len(),
        det.grains.len() - errs.len(),
        rms(&|e| e.0),
        rms(&|e| e.1)
    );
}
