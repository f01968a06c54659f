//! A many-grain tracking run on rendered ground truth, for the figures the tests are too
//! small for: grains on a jittered triangular lattice (radii uniform in [r_min, r_max], gaps
//! wide enough that steps of up to `step` px never make grains touch), moved between pictures
//! by random steps (<= `step` px) and rotations (<= `rot` degrees), rendered with the default
//! speckle and camera (noise 2/255, 8-bit), then tracked with `track_sequence` on all cores.
//! Prints the wall time per picture pair, the statuses and the errors against truth.
//!
//! cargo run --release --example track_scene -- GRAINS R_MIN R_MAX WIDTH HEIGHT PICTURES [STEP ROT]
//! e.g. 1852 grains of R 40-90 px in an 80-Mpixel (10320 x 7752) picture:
//! cargo run --release --example track_scene -- 1852 40 90 10320 7752 2

use grainforce::frame::PixelFrame;
use grainforce::synth::render::{RenderOptions, Scene, SceneGrain, render};
use grainforce::track::{GrainPx, Status, TrackParams, track_sequence};
use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64;
use std::time::Instant;

fn main() -> anyhow::Result<()> {
    let args: Vec<f64> = std::env::args()
        .skip(1)
        .map(|a| a.parse::<f64>())
        .collect::<Result<_, _>>()?;
    anyhow::ensure!(
        args.len() >= 6,
        "usage: track_scene GRAINS R_MIN R_MAX WIDTH HEIGHT PICTURES [STEP ROT]"
    );
    let (count, r_min, r_max) = (args[0] as usize, args[1], args[2]);
    let (width, height, pictures) = (args[3] as usize, args[4] as usize, args[5] as usize);
    let step = args.get(6).copied().unwrap_or(8.0);
    let rot = args.get(7).copied().unwrap_or(15.0).to_radians();
    let mut rng = Pcg64::seed_from_u64(11);
    // Triangular lattice with room for the largest grain and the accumulated motion.
    let spacing = 2.0 * r_max + 2.0 * step * pictures as f64 + 8.0;
    let margin = r_max + step * pictures as f64 + 4.0;
    let mut sites = Vec::new();
    let mut row = 0;
    while margin + row as f64 * spacing * 0.866 < height as f64 - margin {
        let v = margin + row as f64 * spacing * 0.866;
        let mut u = margin + if row % 2 == 1 { spacing / 2.0 } else { 0.0 };
        while u < width as f64 - margin {
            sites.push((u, v));
            u += spacing;
        }
        row += 1;
    }
    anyhow::ensure!(
        sites.len() >= count,
        "only {} lattice sites fit; enlarge the picture or shrink the grains",
        sites.len()
    );
    let mut poses: Vec<[f64; 4]> = sites[..count]
        .iter()
        .map(|&(u, v)| {
            [
                u + rng.random_range(-0.5..0.5),
                v + rng.random_range(-0.5..0.5),
                rng.random_range(r_min..=r_max),
                rng.random_range(-3.0..3.0),
            ]
        })
        .collect();
    let frame = PixelFrame {
        pixel_size_m: 1e-4,
        height_px: height as f64,
        lens: None,
        roll: None,
        perspective: None,
    };
    let opts = RenderOptions::default();
    let mut truth = vec![poses.clone()];
    let mut rendered = Vec::new();
    let t0 = Instant::now();
    for k in 0..pictures {
        if k > 0 {
            for p in poses.iter_mut() {
                let (d, dir): (f64, f64) =
                    (rng.random_range(0.0..step), rng.random_range(0.0..6.3));
                p[0] += d * dir.cos();
                p[1] += d * dir.sin();
                p[3] += rng.random_range(-rot..rot);
            }
            truth.push(poses.clone());
        }
        let scene = Scene {
            grains: poses
                .iter()
                .enumerate()
                .map(|(i, p)| SceneGrain {
                    id: i as u64,
                    centre: frame.to_metres(p[0], p[1]),
                    radius: p[2] * 1e-4,
                    theta: p[3],
                })
                .collect(),
            walls: None,
            frame,
            width_px: width,
            height_px: height,
            picture_index: k as u64,
        };
        rendered.push(render(&scene, &opts));
    }
    println!(
        "rendered {pictures} pictures in {:.1} s",
        t0.elapsed().as_secs_f64()
    );
    let grains: Vec<GrainPx> = truth[0]
        .iter()
        .map(|p| GrainPx {
            u: p[0],
            v: p[1],
            radius: p[2],
        })
        .collect();
    let t0 = Instant::now();
    let kin = track_sequence(
        pictures,
        |k| Ok(rendered[k].clone()),
        &grains,
        &TrackParams::default(),
    )?;
    let secs = t0.elapsed().as_secs_f64();
    println!(
        "tracked {count} grains over {} picture pairs in {secs:.2} s on {} threads: {:.2} s per pair, {:.2} ms per grain per pair",
        pictures - 1,
        rayon::current_num_threads(),
        secs / (pictures - 1) as f64,
        1e3 * secs / ((pictures - 1) * count) as f64
    );
    let (mut ok, mut rescued, mut lost) = (0, 0, 0);
    let (mut e2, mut emax, mut r2, mut n) = (0.0f64, 0.0f64, 0.0f64, 0usize);
    for k in 1..pictures {
        for (i, (g, t)) in kin.states[k].iter().zip(&truth[k]).enumerate() {
            match g.status {
                Status::Ok => ok += 1,
                Status::Rescued => rescued += 1,
                Status::Lost => lost += 1,
            }
            if g.status.is_found() {
                let e = (g.u - t[0]).hypot(g.v - t[1]);
                e2 += e * e;
                emax = emax.max(e);
                r2 += (g.theta - (t[3] - truth[0][i][3])).powi(2);
                n += 1;
            }
        }
    }
    println!(
        "statuses: {ok} ok, {rescued} rescued, {lost} lost; position error RMS {:.4} px, max {:.4} px; rotation error RMS {:.2e} rad",
        (e2 / n.max(1) as f64).sqrt(),
        emax,
        (r2 / n.max(1) as f64).sqrt()
    );
    Ok(())
}
