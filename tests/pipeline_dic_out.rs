//! Entry from TRACKER kinematics: the sample's tracked grains written as `dic_out_N.txt` files
//! (TRACKER's conventions: pixel centres at integer coordinates, integer reference
//! coordinates, rotation counter-clockwise on screen) and run with `input = { dic_out = .. }`
//! give the same grains and contacts as the run from the pictures.

use crate::pipeline_support::measured_roll;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::process::Command;

const BIN: &str = env!("CARGO_BIN_EXE_grainforce");

/// The sample campaign reading `input`. TRACKER's tables carry no detection flags, so the
/// run from the pictures does not widen the contact threshold about its flagged grains
/// either (`contacts.flagged_margin_px = 0`): the same grains then give the same contacts.
fn campaign(dir: &Path, input: &str) -> PathBuf {
    let sample = std::env::current_dir().unwrap().join("sample_images");
    let text = format!(
        "[defaults]\npixel_size_m = 1.6e-4\nkn_guess_n_m = 5e7\nmethods = [\"cem\"]\n\
         cem = {{ normal = \"overlap\" }}\ndetection = {{ min_radius_px = 20.0 }}\n\
         contacts = {{ flagged_margin_px = 0.0 }}\n\
         [[experiment]]\nname = \"e\"\nfolder = \"{}\"\n{input}",
        sample.display()
    );
    let path = dir.join(format!("campaign{}.toml", input.len()));
    std::fs::write(&path, text).unwrap();
    path
}

fn run(campaign: &Path, out: &Path) {
    let o = Command::new(BIN)
        .args(["run", "--quiet"])
        .arg(campaign)
        .arg("--out")
        .arg(out)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stdout));
}

type Rows = Vec<csv::StringRecord>;

fn table(path: &Path) -> (csv::StringRecord, Rows) {
    let mut r = csv::Reader::from_path(path).unwrap();
    let h = r.headers().unwrap().clone();
    (h, r.records().map(|x| x.unwrap()).collect())
}

fn col(h: &csv::StringRecord, name: &str) -> usize {
    h.iter().position(|c| c == name).unwrap()
}

/// TRACKER files written independently of grainforce's exporter, from our grains.csv.
fn write_dic_out(grains: &Path, dir: &Path) {
    write_turned_dic_out(grains, dir, 0.0);
}

/// The same, as a camera rolled by `degrees` (clockwise on screen, about the picture's centre)
/// would have seen the grains.
fn write_turned_dic_out(grains: &Path, dir: &Path, degrees: f64) {
    let (w, h) = image::image_dimensions("sample_images/images/IMG_0001.png").unwrap();
    let centre = [0.5 * w as f64, 0.5 * h as f64];
    let (sin, cos) = degrees.to_radians().sin_cos();
    // y runs down the picture: this matrix turns clockwise on screen
    let turn = |[u, v]: [f64; 2]| [cos * u - sin * v, sin * u + cos * v];
    let at = |p: [f64; 2]| {
        let [u, v] = turn([p[0] - centre[0], p[1] - centre[1]]);
        [centre[0] + u, centre[1] + v]
    };
    let (h, rows) = table(grains);
    let f = |r: &csv::StringRecord, name: &str| -> f64 { r[col(&h, name)].parse().unwrap() };
    let s = 1.6e-4;
    let states = rows.iter().map(|r| f(r, "state") as usize).max().unwrap() + 1;
    let first: Vec<&csv::StringRecord> = rows.iter().filter(|r| f(r, "state") == 0.0).collect();
    std::fs::create_dir_all(dir).unwrap();
    for k in 0..states {
        let now: Vec<&csv::StringRecord> =
            rows.iter().filter(|r| f(r, "state") == k as f64).collect();
        let mut text = format!("{}\n", now.len());
        for (g0, g) in first.iter().zip(&now) {
            let [x0, y0] = at([f(g0, "x_px"), f(g0, "y_px")]);
            let [x, y] = at([f(g, "x_px"), f(g, "y_px")]);
            let [du, dv] = turn([f(g, "dx_m") / s, -f(g, "dy_m") / s]);
            let (rx, ry) = ((x0 - 0.5).round(), (y0 - 0.5).round());
            let ncc = if g[col(&h, "zncc")].is_empty() {
                1.0
            } else {
                f(g, "zncc")
            };
            writeln!(
                text,
                "{rx} {ry} 0 {} {} {} {} {} {} {} {ncc} 0 {ncc}",
                f(g, "radius_px"),
                x - 0.5 - rx,
                y - 0.5 - ry,
                f(g, "theta_rad"),
                du,
                dv,
                f(g, "dtheta_rad"),
            )
            .unwrap();
        }
        std::fs::write(dir.join(format!("dic_out_{}.txt", k + 1)), text).unwrap();
    }
}

#[test]
fn dic_out_entry_reproduces_the_tracked_run() {
    let dir = tempfile::tempdir().unwrap();
    let pictures = dir.path().join("pictures");
    run(&campaign(dir.path(), ""), &pictures);
    let dic = dir.path().join("dic");
    write_dic_out(&pictures.join("e/grains.csv"), &dic);
    let tracker = dir.path().join("tracker");
    let input = format!("input = {{ dic_out = \"{}\" }}\n", dic.display());
    run(&campaign(dir.path(), &input), &tracker);

    let (h, a) = table(&pictures.join("e/grains.csv"));
    let (_, b) = table(&tracker.join("e/grains.csv"));
    assert_eq!(a.len(), b.len());
    for name in ["x_m", "y_m", "theta_rad", "dx_m", "dy_m"] {
        let c = col(&h, name);
        for (ra, rb) in a.iter().zip(&b) {
            let (x, y): (f64, f64) = (ra[c].parse().unwrap(), rb[c].parse().unwrap());
            assert!(
                (x - y).abs() <= 1e-9 * x.abs().max(1e-3),
                "{name}: {x} vs {y}"
            );
        }
    }
    let (_, ca) = table(&pictures.join("e/contacts.csv"));
    let (_, cb) = table(&tracker.join("e/contacts.csv"));
    assert_eq!(ca.len(), cb.len());
}

/// TRACKER's positions from a camera rolled by 0.3 degrees: `camera_roll_deg = "auto"`
/// measures the roll on the first state's grains against machine.csv's walls and turns the
/// positions back to the pictures' run, within what the measured roll moves them.
#[test]
fn a_rolled_camera_is_measured_on_tracker_positions_and_turned_back() {
    let dir = tempfile::tempdir().unwrap();
    let pictures = dir.path().join("pictures");
    run(&campaign(dir.path(), ""), &pictures);
    let dic = dir.path().join("dic");
    write_turned_dic_out(&pictures.join("e/grains.csv"), &dic, 0.3);
    let tracker = dir.path().join("tracker");
    let input = format!(
        "input = {{ dic_out = \"{}\" }}\ncamera_roll_deg = \"auto\"\n",
        dic.display()
    );
    run(&campaign(dir.path(), &input), &tracker);

    let log = std::fs::read_to_string(tracker.join("e/run.log")).unwrap();
    let roll = measured_roll(&log);
    eprintln!("measured roll {roll} deg");
    assert!((roll + 0.3).abs() < 0.05, "measured roll {roll} deg");
    // 0.05 deg over the picture's half-diagonal (about 825 px) is 0.7 px
    let px = 1.6e-4;
    let tolerance = (roll + 0.3).abs().to_radians() * 825.0 * px + 1e-3 * px;
    let worst = largest_difference(&pictures, &tracker);
    eprintln!("largest position difference {:.3} px", worst / px);
    assert!(worst <= tolerance, "{} px", worst / px);

    // `perspective = "auto"` undoes the roll as a projective map, on the same positions
    let mapped = dir.path().join("mapped");
    let input = format!(
        "input = {{ dic_out = \"{}\" }}\nperspective = \"auto\"\n",
        dic.display()
    );
    run(&campaign(dir.path(), &input), &mapped);
    let log = std::fs::read_to_string(mapped.join("e/run.log")).unwrap();
    assert!(log.contains("positions are mapped through"), "{log}");
    let worst = largest_difference(&pictures, &mapped);
    eprintln!("mapped: largest position difference {:.3} px", worst / px);
    assert!(worst <= 0.5 * px, "{} px", worst / px);
}

/// The largest difference (m) between the positions of two runs' grains.csv.
fn largest_difference(a: &Path, b: &Path) -> f64 {
    let (h, a) = table(&a.join("e/grains.csv"));
    let (_, b) = table(&b.join("e/grains.csv"));
    assert_eq!(a.len(), b.len());
    let mut worst: f64 = 0.0;
    for name in ["x_m", "y_m"] {
        let c = col(&h, name);
        for (ra, rb) in a.iter().zip(&b) {
            let (x, y): (f64, f64) = (ra[c].parse().unwrap(), rb[c].parse().unwrap());
            worst = worst.max((x - y).abs());
        }
    }
    worst
}
