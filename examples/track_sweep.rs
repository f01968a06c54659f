//! Speed against accuracy of the tracker: a sweep over the pattern ratio, the pixel-level
//! search's block size (`coarse_radius`) and the refinement tolerance, on rendered grains of
//! radius R moved by random sub-pixel steps (<= 8 px) and rotations (<= 15 degrees). Each
//! setting's median wall time per grain (one thread) and its displacement
//! and rotation errors (RMS against truth) go to a CSV, and a chart (time per grain against
//! displacement error) to a PNG, so a user can pick a point on the curve.
//!
//! cargo run --release --example track_sweep -- OUT_DIR [R] [TRIALS] [FONT.ttf]
//! (the chart needs a TrueType font for its labels; without one only the CSV is written)

use grainforce::frame::PixelFrame;
use grainforce::io::image::Picture;
use grainforce::synth::render::{RenderOptions, Scene, SceneGrain, render};
use grainforce::track::search::Prediction;
use grainforce::track::{GrainPx, TrackParams, Tracker};
use plotters::prelude::*;
use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64;
use std::io::Write;
use std::path::PathBuf;
use std::time::Instant;

struct Trial {
    p0: Picture,
    p1: Picture,
    grain: GrainPx,
    truth: [f64; 3],
}

fn trials(radius: f64, count: usize) -> Vec<Trial> {
    let size = (2.0 * radius + 60.0) as usize;
    let frame = PixelFrame {
        pixel_size_m: 1e-4,
        height_px: size as f64,
    };
    let mut rng = Pcg64::seed_from_u64(5);
    // Grain `id` at (u, v, theta) in the picture of index `index` (which seeds the noise).
    let pic = |u: f64, v: f64, theta: f64, id: u64, index: u64| {
        let scene = Scene {
            grains: vec![SceneGrain {
                id,
                centre: frame.to_metres(u, v),
                radius: radius * 1e-4,
                theta,
            }],
            walls: None,
            frame,
            width_px: size,
            height_px: size,
            picture_index: index,
        };
        render(&scene, &RenderOptions::default())
    };
    (0..count as u64)
        .map(|k| {
            let c = size as f64 / 2.0 + rng.random_range(-1.0..1.0);
            let (d, dir): (f64, f64) = (rng.random_range(0.0..8.0), rng.random_range(0.0..6.3));
            let rot = rng.random_range(-15f64..15.0).to_radians();
            let truth = [d * dir.cos(), d * dir.sin(), rot];
            Trial {
                p0: pic(c, c, 0.0, k, 2 * k),
                p1: pic(c + truth[0], c + truth[1], rot, k, 2 * k + 1),
                grain: GrainPx { u: c, v: c, radius },
                truth,
            }
        })
        .collect()
}

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    anyhow::ensure!(
        !args.is_empty(),
        "usage: track_sweep OUT_DIR [R] [TRIALS] [FONT.ttf]"
    );
    let out = PathBuf::from(&args[0]);
    let radius: f64 = args.get(1).map_or(Ok(80.0), |a| a.parse())?;
    let count: usize = args.get(2).map_or(Ok(12), |a| a.parse())?;
    std::fs::create_dir_all(&out)?;
    let set = trials(radius, count);
    let mut rows = Vec::new();
    for ratio in [0.5, 0.65, 0.8] {
        for coarse in [16.0, 32.0, 64.0] {
            for tol in [1e-2, 1e-3, 2e-5] {
                let params = TrackParams {
                    pattern_ratio: ratio,
                    coarse_radius: coarse,
                    tolerance_px: tol,
                    progress: false,
                    ..TrackParams::default()
                };
                let mut tracker = Tracker::new(params);
                let (mut times, mut e2, mut r2, mut bad) = (Vec::new(), 0.0, 0.0, 0);
                for t in &set {
                    let start = Instant::now();
                    let r = tracker.track(&t.p0, &t.p1, t.grain, Prediction::default(), &[]);
                    times.push(start.elapsed().as_secs_f64() * 1e3);
                    if r.status.is_found() {
                        e2 += (r.du - t.truth[0]).powi(2) + (r.dv - t.truth[1]).powi(2);
                        r2 += (r.dtheta - t.truth[2]).powi(2);
                    } else {
                        bad += 1;
                    }
                }
                times.sort_by(f64::total_cmp);
                let found = (count - bad).max(1) as f64;
                rows.push((
                    ratio,
                    coarse,
                    tol,
                    times[times.len() / 2],
                    (e2 / (2.0 * found)).sqrt(),
                    (r2 / found).sqrt(),
                    bad,
                ));
            }
        }
    }
    let csv = out.join("track_sweep.csv");
    let mut f = std::fs::File::create(&csv)?;
    writeln!(
        f,
        "radius_px,pattern_ratio,coarse_radius,tolerance_px,ms_per_grain,disp_rms_px,rot_rms_rad,not_found"
    )?;
    for r in &rows {
        writeln!(
            f,
            "{radius},{},{},{},{:.3},{:.6},{:.3e},{}",
            r.0, r.1, r.2, r.3, r.4, r.5, r.6
        )?;
        println!(
            "ratio {} coarse {} tol {:e}: {:.2} ms, {:.5} px, {:.2e} rad, {} not found",
            r.0, r.1, r.2, r.3, r.4, r.5, r.6
        );
    }
    println!("wrote {}", csv.display());
    let Some(font) = args.get(3) else {
        println!("no font given: chart skipped");
        return Ok(());
    };
    let bytes: &'static [u8] = Box::leak(std::fs::read(font)?.into_boxed_slice());
    plotters::style::register_font("sans-serif", FontStyle::Normal, bytes)
        .map_err(|_| anyhow::anyhow!("{font}: not a TrueType font"))?;
    let png = out.join("track_sweep.png");
    let root = BitMapBackend::new(&png, (900, 600)).into_drawing_area();
    root.fill(&WHITE)?;
    let xmax = rows.iter().map(|r| r.3).fold(0.0, f64::max) * 1.1;
    let (ymin, ymax) = rows
        .iter()
        .fold((f64::MAX, 0.0f64), |(a, b), r| (a.min(r.4), b.max(r.4)));
    let mut chart = ChartBuilder::on(&root)
        .caption(
            format!("Tracking speed against accuracy, R = {radius} px"),
            ("sans-serif", 22),
        )
        .margin(15)
        .x_label_area_size(45)
        .y_label_area_size(70)
        .build_cartesian_2d(0.0..xmax, (ymin * 0.8..ymax * 1.25).log_scale())?;
    chart
        .configure_mesh()
        .x_desc("ms per grain per picture pair (one thread)")
        .y_desc("displacement error RMS (px)")
        .draw()?;
    for (ratio, color) in [(0.5, RED), (0.65, BLUE), (0.8, BLACK)] {
        chart
            .draw_series(
                rows.iter()
                    .filter(|r| r.0 == ratio)
                    .map(|r| Circle::new((r.3, r.4), 5, color.filled())),
            )?
            .label(format!("pattern ratio {ratio}"))
            .legend(move |(x, y)| Circle::new((x, y), 5, color.filled()));
    }
    chart
        .configure_series_labels()
        .background_style(WHITE)
        .border_style(BLACK)
        .draw()?;
    root.present()?;
    println!("wrote {}", png.display());
    Ok(())
}
