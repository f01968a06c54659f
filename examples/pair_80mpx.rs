//! The end-to-end speed figure of issue 3: seconds per 80-Mpixel picture pair of the real
//! set-up's 1852 grains, detection and tracking included, on all cores (rayon's default pool).
//!
//! The grains are those of a finished ground-truth experiment (the MD's packing, which no
//! random placement reaches: 1852 rods of radius 4-10 mm filling 85 % of the box), two of its
//! states photographed by the default renderer with walls, the box framed in about 80 Mpixel
//! (pixel 58.5 um: radii 68-171 px, close to the 70-180 px). The second state is
//! `STATE_B - STATE_A` snapshots later, so the displacement and rotation field between the
//! pictures is the MD's own. Then, timed: detection of picture 1 (inside the walls), tracking of
//! every detected grain into picture 2; printed with the accuracy against the truth
//! (detection centre and radius errors, displacement and rotation errors, grains lost).
//!
//! With TURN_DEG DU_PX DV_PX the camera is knocked between the two pictures: the second is
//! drawn with everything turned by TURN_DEG (counter-clockwise in the physical frame) about
//! the picture's centre and moved by (DU_PX, DV_PX) (u right, v down), without the walls
//! (which the renderer draws square); the truth moves with it.
//!
//! cargo run --release --example pair_80mpx -- [SCENE_DIR [STATE_A STATE_B [PIXEL_SIZE_M
//! [TURN_DEG DU_PX DV_PX]]]]
//! (defaults: out/validation/full/scenes/kappa1000, 0, 25, 5.85e-5, no knock; about a minute
//! and 1.4 GB of memory)

use std::path::{Path, PathBuf};
use std::time::Instant;

use grainforce::detect::{DetectOptions, Region, detect};
use grainforce::frame::{PixelFrame, Walls};
use grainforce::io::image::Picture;
use grainforce::io::tables::{GrainRow, MachineRow, read_csv};
use grainforce::synth::render::{RenderOptions, Scene, SceneGrain, render};
use grainforce::track::{GrainPx, Status, TrackParams, track_sequence};

/// Margin of void around the walls' box (px).
const MARGIN_PX: f64 = 40.0;

/// The truth of one state: grains (x, y in the picture's metres, radius m, theta) and walls.
struct State {
    grains: Vec<[f64; 4]>,
    walls: Walls,
}

/// States `a` and `b` of the experiment in `dir`, shifted so that state a's box sits
/// `MARGIN_PX` inside the picture; the picture's size (px).
fn load_states(
    dir: &Path,
    a: usize,
    b: usize,
    s: f64,
) -> anyhow::Result<([State; 2], usize, usize)> {
    let machine: Vec<MachineRow> = read_csv(&dir.join("machine.csv"))?;
    let box_a = machine
        .get(a)
        .ok_or_else(|| anyhow::anyhow!("{} has no state {a}", dir.display()))?
        .walls();
    let (ox, oy) = (MARGIN_PX * s - box_a.x_left, MARGIN_PX * s - box_a.y_bottom);
    let width = ((box_a.x_right - box_a.x_left) / s).ceil() as usize + 2 * MARGIN_PX as usize;
    let height = ((box_a.y_top - box_a.y_bottom) / s).ceil() as usize + 2 * MARGIN_PX as usize;
    let mut grains = [Vec::new(), Vec::new()];
    let mut reader = csv::Reader::from_path(dir.join("truth/grains.csv"))?;
    for row in reader.deserialize::<GrainRow>() {
        let g = row?;
        if let Some(k) = [a, b].iter().position(|&st| st == g.state) {
            grains[k].push([g.x_m + ox, g.y_m + oy, g.radius_m, g.theta_rad]);
        }
    }
    let walls = |k: usize| -> anyhow::Result<Walls> {
        let w = machine
            .get(k)
            .ok_or_else(|| anyhow::anyhow!("{} has no state {k}", dir.display()))?
            .walls();
        Ok(Walls {
            x_left: w.x_left + ox,
            x_right: w.x_right + ox,
            y_bottom: w.y_bottom + oy,
            y_top: w.y_top + oy,
        })
    };
    anyhow::ensure!(
        !grains[0].is_empty() && grains[0].len() == grains[1].len(),
        "states {a} and {b} of {} hold {} and {} grains",
        dir.display(),
        grains[0].len(),
        grains[1].len()
    );
    let [ga, gb] = grains;
    let states = [
        State {
            grains: ga,
            walls: walls(a)?,
        },
        State {
            grains: gb,
            walls: walls(b)?,
        },
    ];
    Ok((states, width, height))
}

/// The state as a camera turned by `turn_deg` about the picture's centre and moved by `by`
/// px sees it (the grains only).
fn knocked(
    state: &mut State,
    frame: PixelFrame,
    (w, h): (usize, usize),
    turn_deg: f64,
    by: [f64; 2],
) {
    let centre = frame.to_metres(0.5 * w as f64, 0.5 * h as f64);
    let (sin, cos) = turn_deg.to_radians().sin_cos();
    let s = frame.pixel_size_m;
    for g in &mut state.grains {
        let (x, y) = (g[0] - centre[0], g[1] - centre[1]);
        g[0] = centre[0] + cos * x - sin * y + by[0] * s;
        g[1] = centre[1] + sin * x + cos * y - by[1] * s;
        g[3] += turn_deg.to_radians();
    }
}

/// The picture of one state, with its walls when `walls` is true.
fn picture(
    state: &State,
    walls: bool,
    frame: PixelFrame,
    (w, h): (usize, usize),
    index: u64,
) -> Picture {
    let scene = Scene {
        grains: state
            .grains
            .iter()
            .enumerate()
            .map(|(i, g)| SceneGrain {
                id: i as u64,
                centre: [g[0], g[1]],
                radius: g[2],
                theta: g[3],
            })
            .collect(),
        walls: walls.then_some(state.walls),
        frame,
        width_px: w,
        height_px: h,
        picture_index: index,
    };
    render(&scene, &RenderOptions::default())
}

/// CPU seconds (user + system, all threads) this process has used so far, from
/// /proc/self/stat (Linux; clock ticks of 1/100 s); NaN elsewhere. On a machine shared with
/// other work the wall time of a part overstates it, its CPU time does not.
fn cpu_seconds() -> f64 {
    let Ok(stat) = std::fs::read_to_string("/proc/self/stat") else {
        return f64::NAN;
    };
    // the fields after the command name (which is in parentheses): utime and stime are the
    // 12th and 13th of them
    let after = stat.rsplit(')').next().unwrap_or("");
    let ticks: Vec<f64> = after
        .split_whitespace()
        .skip(11)
        .take(2)
        .filter_map(|x| x.parse().ok())
        .collect();
    if ticks.len() == 2 {
        (ticks[0] + ticks[1]) / 100.0
    } else {
        f64::NAN
    }
}

fn rms(v: &[f64]) -> f64 {
    (v.iter().map(|x| x * x).sum::<f64>() / v.len().max(1) as f64).sqrt()
}

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let dir = PathBuf::from(
        args.first()
            .map_or("out/validation/full/scenes/kappa1000", String::as_str),
    );
    let a: usize = args.get(1).map_or(Ok(0), |x| x.parse())?;
    let b: usize = args.get(2).map_or(Ok(25), |x| x.parse())?;
    let s: f64 = args.get(3).map_or(Ok(5.85e-5), |x| x.parse())?;
    let knock: Option<[f64; 3]> = match args.get(4..7) {
        Some(k) => Some([k[0].parse()?, k[1].parse()?, k[2].parse()?]),
        None => None,
    };
    let (mut states, w, h) = load_states(&dir, a, b, s)?;
    let frame = PixelFrame {
        pixel_size_m: s,
        height_px: h as f64,
        lens: None,
        roll: None,
        perspective: None,
    };
    if let Some([turn, du, dv]) = knock {
        knocked(&mut states[1], frame, (w, h), turn, [du, dv]);
        println!("second picture knocked: turned by {turn} deg and moved by ({du}, {dv}) px");
    }
    let px = |g: &[f64; 4]| {
        let [u, v] = frame.to_pixels([g[0], g[1]]);
        [u, v, g[2] / s]
    };
    let truth: Vec<[[f64; 3]; 2]> = (0..states[0].grains.len())
        .map(|i| [px(&states[0].grains[i]), px(&states[1].grains[i])])
        .collect();
    let r_min = truth.iter().map(|t| t[0][2]).fold(f64::INFINITY, f64::min);
    let r_max = truth.iter().map(|t| t[0][2]).fold(0.0, f64::max);
    let t = Instant::now();
    let pics = [
        picture(&states[0], true, frame, (w, h), 0),
        picture(&states[1], knock.is_none(), frame, (w, h), 1),
    ];
    println!(
        "{} grains (R {r_min:.0}-{r_max:.0} px), states {a} and {b}: two {w} x {h} pictures ({:.1} Mpixel) rendered in {:.1} s",
        truth.len(),
        (w * h) as f64 / 1e6,
        t.elapsed().as_secs_f64()
    );
    let threads = rayon::current_num_threads();

    let (t, c) = (Instant::now(), cpu_seconds());
    let region = Region::from_walls(&states[0].walls, &frame);
    let opts = DetectOptions {
        min_radius_px: (0.85 * r_min).floor(),
        ..DetectOptions::default()
    };
    let det = detect(&pics[0], Some(&region), &opts)?;
    let (t_detect, c_detect) = (t.elapsed().as_secs_f64(), cpu_seconds() - c);

    let grains: Vec<GrainPx> = det.grains.iter().map(GrainPx::from).collect();
    let params = TrackParams {
        progress: false,
        ..TrackParams::default()
    };
    let (t, c) = (Instant::now(), cpu_seconds());
    let kin = track_sequence(2, |k| Ok(pics[k].clone()), &grains, &params)?;
    let (t_track, c_track) = (t.elapsed().as_secs_f64(), cpu_seconds() - c);
    println!(
        "on {threads} threads: detection {t_detect:.2} s, tracking {t_track:.2} s ({:.2} ms per grain), total {:.2} s per pair",
        1e3 * t_track / grains.len() as f64,
        t_detect + t_track
    );
    println!(
        "CPU time: detection {c_detect:.2} s, tracking {c_track:.2} s ({:.2} ms per grain), total {:.2} s",
        1e3 * c_track / grains.len() as f64,
        c_detect + c_track
    );

    // score: each truth grain against the detection within 3 px of it
    let (mut centre, mut radius, mut disp, mut rot) = (vec![], vec![], vec![], vec![]);
    let (mut missed, mut lost, mut rescued, mut untrusted) = (0, 0, 0, 0);
    // lost grains that the second picture cuts (a knocked camera can turn them out of it)
    let mut cut = 0;
    let inside = |t: [f64; 3]| {
        t[0] > t[2] && t[1] > t[2] && t[0] + t[2] < w as f64 && t[1] + t[2] < h as f64
    };
    for (i, t) in truth.iter().enumerate() {
        let Some(j) = det
            .grains
            .iter()
            .position(|g| (g.u - t[0][0]).hypot(g.v - t[0][1]) < 3.0)
        else {
            missed += 1;
            continue;
        };
        let g = &det.grains[j];
        untrusted += usize::from(!g.flags.trusted());
        centre.push((g.u - t[0][0]).hypot(g.v - t[0][1]));
        radius.push(g.radius - t[0][2]);
        let k = &kin.states[1][j];
        match k.status {
            Status::Lost => {
                lost += 1;
                cut += usize::from(!inside(t[1]));
                continue;
            }
            Status::Rescued => rescued += 1,
            Status::Ok => {}
        }
        let (du, dv) = (k.u - g.u, k.v - g.v);
        let (tu, tv) = (t[1][0] - t[0][0], t[1][1] - t[0][1]);
        disp.push((du - tu).hypot(dv - tv));
        rot.push(k.theta - (states[1].grains[i][3] - states[0].grains[i][3]));
    }
    let moved = rms(&truth
        .iter()
        .map(|t| (t[1][0] - t[0][0]).hypot(t[1][1] - t[0][1]))
        .collect::<Vec<_>>());
    println!(
        "detection: {} of {} found ({missed} missed, {} spurious, {untrusted} not trusted); centre RMS {:.4} px, radius RMS {:.4} px",
        centre.len(),
        truth.len(),
        det.grains.len() - centre.len(),
        rms(&centre),
        rms(&radius)
    );
    println!(
        "tracking (true displacement RMS {moved:.2} px): {} tracked, {rescued} rescued, {lost} lost ({cut} of them cut by the picture's border); displacement error RMS {:.4} px, max {:.4} px; rotation error RMS {:.2e} rad",
        disp.len(),
        rms(&disp),
        disp.iter().copied().fold(0.0, f64::max),
        rms(&rot)
    );
    Ok(())
}
