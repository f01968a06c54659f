//! The whole pipeline with machine.csv's walls not registered to the pictures, as happens when
//! a machine's transducer zero and the camera's frame are set up separately: the shipped
//! sample's pictures with the left wall put 5 px (0.8 mm) beyond the grains that touch it and
//! the top wall 5 px inside them. Read as machine.csv says, the left wall's contacts are
//! missed and CDM finds no static solution; run.log and index.md say which wall and column
//! disagree and by how much. With `walls = "grains"` detection, the averaged refits and the
//! contacts use the walls the grains show, and the forces are the registered run's. A camera
//! rolled against the machine (the sample's pictures turned by 0.3 degrees) shows every wall
//! askew, which no offset corrects; run.log gives the turn, and `camera_roll_deg` turns the
//! positions back, given or measured on the first picture (`"auto"`). A camera tilted against
//! the plane of the grains (the pictures warped into a trapezoid) shows two opposite walls
//! turned against each other, which run.log names as a perspective view, not a roll, and
//! which `perspective = "auto"` measures on the first picture and undoes. A camera knocked
//! during the test (the pictures from the fourth on moved by 48 px and 3 px, beyond the
//! tracking's windows) drifts every wall's offset over the states: tracking finds the grains
//! again from the whole picture's shift, run.log gives the move, and `walls =
//! "grains_per_state"` registers each state's positions to machine.csv.

use imageproc::geometric_transformations::{self, Border, Interpolation};
use std::fs;
use std::path::Path;

use crate::pipeline_support::{
    cdm_score, column, mean, measured_roll, run_and_score, sample_seen_by,
};

/// The applied offsets (px at the sample's 0.16 mm): left wall moved out, top wall moved in.
const SHIFT_PX: f64 = 5.0;
const PIXEL_M: f64 = 1.6e-4;

/// The sample's experiment folder with its left wall moved out and its top wall moved in by
/// [`SHIFT_PX`].
fn shifted_sample(dir: &Path) {
    fs::create_dir_all(dir.join("images")).unwrap();
    for entry in fs::read_dir("sample_images/images").unwrap() {
        let path = entry.unwrap().path();
        fs::copy(&path, dir.join("images").join(path.file_name().unwrap())).unwrap();
    }
    let mut rdr = csv::Reader::from_path("sample_images/machine.csv").unwrap();
    let header = rdr.headers().unwrap().clone();
    let at = |name| header.iter().position(|h| h == name).unwrap();
    let (left, top) = (at("x_left_m"), at("y_top_m"));
    let mut w = csv::Writer::from_path(dir.join("machine.csv")).unwrap();
    w.write_record(&header).unwrap();
    for row in rdr.records() {
        let mut row: Vec<String> = row.unwrap().iter().map(String::from).collect();
        let moved = |v: &str, by: f64| (v.parse::<f64>().unwrap() + by * PIXEL_M).to_string();
        row[left] = moved(&row[left], -SHIFT_PX);
        row[top] = moved(&row[top], -SHIFT_PX);
        w.write_record(&row).unwrap();
    }
    w.flush().unwrap();
}

/// The registered sample, the shifted one read as machine.csv says, and the shifted one
/// placed against its grains (its roll measured too: shifted walls are not askew).
fn campaign(shifted: &Path) -> String {
    let experiment = |name: &str, folder: &Path, walls: &str, roll: &str| {
        format!(
            "[[experiment]]\nname = \"{name}\"\nfolder = \"{}\"\npixel_size_m = {PIXEL_M}\n\
             walls = \"{walls}\"\ncamera_roll_deg = {roll}\nmethods = [\"cdm\"]\n\
             detection = {{ min_radius_px = 20.0, average_pictures = 3 }}\n",
            folder.display()
        )
    };
    let sample = fs::canonicalize("sample_images").unwrap();
    [
        experiment("registered", &sample, "machine", "0"),
        experiment("machine", shifted, "machine", "0"),
        experiment("placed", shifted, "grains", "\"auto\""),
    ]
    .join("\n")
}

/// A wall's offset (px) as index.md's row gives it (`left +4.81 (beyond ...), right ...`).
fn offset(index: &str, wall: &str) -> f64 {
    let row = index
        .lines()
        .find(|l| l.starts_with("| walls of machine.csv"))
        .expect("index.md has no walls row");
    let cell = row.rsplit(" | ").next().unwrap();
    let after = cell.split(&format!("{wall} ")).nth(1).unwrap();
    after
        .split([' ', ',', ';'])
        .next()
        .unwrap()
        .parse()
        .unwrap()
}

/// The number that follows `marker` in `line` (up to the next space).
fn number_after(line: &str, marker: &str) -> f64 {
    let after = line
        .split(marker)
        .nth(1)
        .unwrap_or_else(|| panic!("{marker:?} in {line}"));
    let word = after.split(' ').next().unwrap();
    word.parse()
        .unwrap_or_else(|e| panic!("{word:?} after {marker:?}: {e}"))
}

#[test]
fn walls_off_the_grains_are_named_and_placed_against_them() {
    let work = tempfile::tempdir().unwrap();
    let shifted = work.path().join("shifted");
    shifted_sample(&shifted);
    let toml = work.path().join("walls.toml");
    fs::write(&toml, campaign(&shifted)).unwrap();
    let out = work.path().join("out");
    let names = ["registered", "machine", "placed"];
    let dirs = run_and_score(&toml, &out, &names, Path::new("sample_images/truth"));
    let read = |d: &Path, f| fs::read_to_string(d.join(f)).unwrap();
    let score = |d: &Path, name| mean(&cdm_score(&d.join("score.csv"), name));
    let converged = |d: &Path| {
        column(&d.join("states.csv"), "cdm_converged")
            .iter()
            .filter(|c| *c == "true")
            .count()
    };
    for (name, d) in names.iter().zip(&dirs) {
        eprintln!(
            "{name}: CDM r_fn {:.4}, missed per state {:.1}, converged {} of 6; walls: {}",
            score(d, "r_fn"),
            score(d, "missed"),
            converged(d),
            read(d, "run.log")
                .lines()
                .find(|l| l.contains("walls against"))
                .unwrap_or("")
        );
    }
    let [registered, machine, placed] = [&dirs[0], &dirs[1], &dirs[2]];

    // registered walls agree with their grains (the wall contacts' own overlaps)
    assert!(!read(registered, "run.log").contains("disagrees"));
    let index = read(registered, "index.md");
    for wall in ["left", "right", "bottom", "top"] {
        let d = offset(&index, wall);
        assert!(d.abs() < 0.4, "{wall}: {d} px");
    }

    // the offsets are measured and the columns named
    let log = read(machine, "run.log");
    assert!(
        log.contains("machine.csv disagrees with the pictures"),
        "{log}"
    );
    assert!(log.contains("the left wall (`x_left_m`) stands"), "{log}");
    assert!(log.contains("beyond the grains that touch it (its contacts are missed)"));
    assert!(log.contains("the top wall (`y_top_m`) stands"), "{log}");
    assert!(log.contains("inside the grains that touch it"), "{log}");
    assert!(log.contains("walls = \"grains\""), "{log}");
    let index = read(machine, "index.md");
    let (left, top) = (offset(&index, "left"), offset(&index, "top"));
    assert!((left - SHIFT_PX).abs() < 0.5, "left {left} px");
    assert!((top + SHIFT_PX).abs() < 0.5, "top {top} px");
    assert!(index.contains("(beyond the grains: check `x_left_m`)"));
    assert!(index.contains("(inside the grains: check `y_top_m`)"));
    // read as machine.csv says, the left wall's contacts are lost and CDM says so
    assert!(score(machine, "missed") > 3.0);
    assert!(converged(machine) < 6);

    // placed against the grains, the run is the registered one's; the walls moved are
    // square with the machine's, so no roll is turned back
    assert!(read(placed, "index.md").contains("each loaded wall moved by its offset"));
    let log = read(placed, "run.log");
    assert!(
        log.contains("4 walls are square with machine.csv's"),
        "{log}"
    );
    assert!(log.contains("none is turned back"), "{log}");
    assert_eq!(converged(placed), 6);
    assert_eq!(score(placed, "missed"), 0.0);
    let (r, p) = (score(registered, "r_fn"), score(placed, "r_fn"));
    assert!(p > r - 0.005, "placed r_fn {p} against {r}");
}

/// The sample's pictures turned clockwise (on screen) by `degrees` about their centres, as a
/// camera rolled against the machine takes them.
fn rolled_sample(dir: &Path, degrees: f32) {
    sample_seen_by(dir, |_, picture| {
        geometric_transformations::rotate_about_center(
            picture,
            degrees.to_radians(),
            Interpolation::Bilinear,
            Border::Replicate,
        )
    });
}

/// The sample's pictures with their top corners moved in by `px` (a projective warp), as a
/// camera tilted down at the machine's face takes them: the box a trapezoid.
fn keystoned_sample(dir: &Path, px: f32) {
    sample_seen_by(dir, |_, picture| {
        let (w, h) = (picture.width() as f32, picture.height() as f32);
        let corners = [(0.0, 0.0), (w, 0.0), (w, h), (0.0, h)];
        let seen = [(px, 0.0), (w - px, 0.0), (w, h), (0.0, h)];
        let tilt = geometric_transformations::Projection::from_control_points(corners, seen);
        geometric_transformations::warp(
            picture,
            tilt.unwrap(),
            Interpolation::Bilinear,
            Border::Replicate,
        )
    });
}

#[test]
fn a_camera_tilted_against_the_plane_is_named_and_its_perspective_undone() {
    let work = tempfile::tempdir().unwrap();
    let seen = work.path().join("keystoned");
    keystoned_sample(&seen, 4.0);
    let toml = work.path().join("keystoned.toml");
    let experiment = |name: &str, camera: &str| {
        format!(
            "[[experiment]]\nname = \"{name}\"\nfolder = \"{}\"\n\
             pixel_size_m = {PIXEL_M}\n{camera}\nmethods = [\"cdm\"]\n\
             detection = {{ min_radius_px = 20.0 }}\n",
            seen.display()
        )
    };
    let experiments = [
        experiment("keystoned", "camera_roll_deg = \"auto\""),
        experiment("mapped", "perspective = \"auto\""),
    ];
    fs::write(&toml, experiments.join("\n")).unwrap();
    let out = work.path().join("out");
    let names = ["keystoned", "mapped"];
    let dirs = run_and_score(&toml, &out, &names, Path::new("sample_images/truth"));
    let score = |d: &Path, name| mean(&cdm_score(&d.join("score.csv"), name));
    for (name, d) in names.iter().zip(&dirs) {
        eprintln!(
            "{name}: CDM r_fn {:.4}, missed per state {:.2}",
            score(d, "r_fn"),
            score(d, "missed")
        );
    }
    let log = fs::read_to_string(dirs[0].join("run.log")).unwrap();
    let line = log.lines().find(|l| l.contains("walls against")).unwrap();
    eprintln!("{line}");
    assert!(
        line.contains("The left and right walls turn against each other"),
        "{line}"
    );
    assert!(line.contains("a perspective view"), "{line}");
    assert!(!line.contains("set `camera_roll_deg"), "{line}");
    // no roll is measured: the walls do not turn together
    let roll = log.lines().find(|l| l.contains("camera roll")).unwrap();
    assert!(roll.contains("not all the same way"), "{roll}");
    assert!(roll.contains("none is turned back"), "{roll}");
    let index = fs::read_to_string(dirs[0].join("index.md")).unwrap();
    assert_eq!(index.matches("(askew by").count(), 2, "{index}");
    // and CDM says the states are not clean
    let converged = column(&dirs[0].join("states.csv"), "cdm_converged");
    assert!(converged.iter().any(|c| c == "false"), "{converged:?}");

    // the projective map measured on the first picture squares the walls again
    let mapped = &dirs[1];
    let log = fs::read_to_string(mapped.join("run.log")).unwrap();
    let line = log.lines().find(|l| l.contains("perspective (")).unwrap();
    assert!(line.contains("positions are mapped through"), "{line}");
    assert!(!log.contains("askew of machine.csv's:"), "{log}");
    assert!(!log.contains("disagrees"), "{log}");
    let converged = column(&mapped.join("states.csv"), "cdm_converged");
    assert!(converged.iter().all(|c| c == "true"), "{converged:?}");
    assert_eq!(score(mapped, "missed"), 0.0);
    assert!(score(mapped, "r_fn") > 0.93);
    let index = fs::read_to_string(mapped.join("index.md")).unwrap();
    assert!(index.contains("a perspective measured on the first picture"));
}

#[test]
fn a_camera_rolled_against_the_machine_is_measured_and_turned_back() {
    let work = tempfile::tempdir().unwrap();
    let rolled = work.path().join("rolled");
    rolled_sample(&rolled, 0.3);
    let toml = work.path().join("rolled.toml");
    let experiment = |name: &str, roll: &str| {
        format!(
            "[[experiment]]\nname = \"{name}\"\nfolder = \"{}\"\npixel_size_m = {PIXEL_M}\n\
             camera_roll_deg = {roll}\nmethods = [\"cdm\"]\n\
             detection = {{ min_radius_px = 20.0 }}\n",
            rolled.display()
        )
    };
    fs::write(
        &toml,
        [
            experiment("rolled", "0"),
            experiment("turned", "-0.3"),
            experiment("measured", "\"auto\""),
        ]
        .join("\n"),
    )
    .unwrap();
    let out = work.path().join("out");
    let names = ["rolled", "turned", "measured"];
    let dirs = run_and_score(&toml, &out, &names, Path::new("sample_images/truth"));
    let read = |d: &Path, f| fs::read_to_string(d.join(f)).unwrap();
    let score = |d: &Path, name| mean(&cdm_score(&d.join("score.csv"), name));
    for (name, d) in names.iter().zip(&dirs) {
        eprintln!(
            "{name}: CDM r_fn {:.4}, missed per state {:.1}, states {:?}",
            score(d, "r_fn"),
            score(d, "missed"),
            column(&d.join("states.csv"), "cdm_converged")
        );
    }
    let log = read(&dirs[0], "run.log");
    let line = log.lines().find(|l| l.contains("walls against")).unwrap();
    eprintln!("{line}");
    assert!(
        line.contains("The grains show walls askew of machine.csv's"),
        "{line}"
    );
    // clockwise on screen is clockwise in the physical frame too: a turn of -0.3 deg, which
    // run.log says to set
    let turn = number_after(line, "Together the walls turn by about ");
    assert!((turn + 0.3).abs() < 0.1, "turn {turn} deg");
    assert!(
        line.contains(&format!("set `camera_roll_deg = {turn:.2}`")),
        "{line}"
    );
    assert_eq!(read(&dirs[0], "index.md").matches("(askew by").count(), 4);
    assert!(score(&dirs[0], "r_fn") < 0.8);

    // turned back, the walls are square with the grains and CDM converges everywhere; the
    // pictures' resampling costs what a 0.05 deg turn does (docs/STAGES.md)
    let turned = &dirs[1];
    assert!(!read(turned, "run.log").contains("askew"));
    let converged = column(&turned.join("states.csv"), "cdm_converged");
    assert!(converged.iter().all(|c| c == "true"), "{converged:?}");
    assert!(score(turned, "r_fn") > 0.94);

    // measured on the first picture, the roll is the one given, and so is the run
    let measured = &dirs[2];
    let log = read(measured, "run.log");
    let roll = measured_roll(&log);
    assert!((roll + 0.3).abs() < 0.05, "measured roll {roll} deg");
    assert!(!log.contains("askew of machine.csv's:"), "{log}");
    let index = read(measured, "index.md");
    assert!(
        index.contains(&format!("camera roll {roll:+.3} deg measured")),
        "{index}"
    );
    let converged = column(&measured.join("states.csv"), "cdm_converged");
    assert!(converged.iter().all(|c| c == "true"), "{converged:?}");
    let (given, auto) = (score(turned, "r_fn"), score(measured, "r_fn"));
    assert!(
        (auto - given).abs() < 0.005,
        "r_fn {auto} measured, {given} given"
    );
}

/// The sample's pictures from the fourth on moved by (`du`, `dv`) px, as a camera knocked
/// between the third and the fourth takes them.
fn knocked_sample(dir: &Path, du: f32, dv: f32) {
    sample_seen_by(dir, |k, picture| {
        if k < 3 {
            return picture.clone();
        }
        geometric_transformations::warp(
            picture,
            geometric_transformations::Projection::translate(du, dv),
            Interpolation::Bilinear,
            Border::Replicate,
        )
    });
}

#[test]
fn a_camera_knocked_during_the_test_is_named_and_each_state_placed_against_its_grains() {
    let work = tempfile::tempdir().unwrap();
    let seen = work.path().join("knocked");
    // 48 px right and 3 px up on the screen (+x and +y in the physical frame): beyond the
    // tracking's search and rescue windows (12 and 40 px)
    knocked_sample(&seen, 48.0, -3.0);
    let toml = work.path().join("knocked.toml");
    let experiment = |name: &str, walls: &str| {
        format!(
            "[[experiment]]\nname = \"{name}\"\nfolder = \"{}\"\n\
             pixel_size_m = {PIXEL_M}\nwalls = \"{walls}\"\nmethods = [\"cdm\"]\n\
             detection = {{ min_radius_px = 20.0, average_pictures = 3 }}\n",
            seen.display()
        )
    };
    let experiments = [
        experiment("knocked", "machine"),
        experiment("followed", "grains_per_state"),
    ];
    fs::write(&toml, experiments.join("\n")).unwrap();
    let out = work.path().join("out");
    // the knocked run's positions are 48 px off the truth's from state 3 on: score refuses it
    let dirs = run_and_score(&toml, &out, &["followed"], Path::new("sample_images/truth"));
    let (knocked, followed) = (&out.join("knocked"), &dirs[0]);
    let score = |d: &Path, name| mean(&cdm_score(&d.join("score.csv"), name));
    let converged = |d: &Path| column(&d.join("states.csv"), "cdm_converged");
    eprintln!(
        "followed: CDM r_fn {:.4}, missed per state {:.2}; states {:?}, knocked {:?}",
        score(followed, "r_fn"),
        score(followed, "missed"),
        converged(followed),
        converged(knocked)
    );
    let log = fs::read_to_string(knocked.join("run.log")).unwrap();
    let line = log.lines().find(|l| l.contains("walls against")).unwrap();
    eprintln!("{line}");
    // the move is measured along both axes, from the fourth picture (state 3) on
    let moved = |axis: &str| -> f64 {
        let before = format!(" px along {axis} (beyond the threshold from state 3 on");
        let head = line.split(&before).next().unwrap();
        head.rsplit("up to ").next().unwrap().parse().unwrap()
    };
    assert!((moved("x") - 48.0).abs() < 0.15, "{line}");
    assert!((moved("y") - 3.0).abs() < 0.15, "{line}");
    assert!(line.contains("a camera knocked or creeping"), "{line}");
    assert!(
        line.contains("set `walls = \"grains_per_state\"`"),
        "{line}"
    );
    let index = fs::read_to_string(knocked.join("index.md")).unwrap();
    assert_eq!(index.matches("(drifting: ").count(), 4, "{index}");
    assert!(converged(knocked).iter().any(|c| c == "false"));
    // tracking found the grains again: the whole picture's shift moved their predictions
    let tracked = log
        .lines()
        .find(|l| l.contains("tracking: in state 3"))
        .unwrap();
    assert!(tracked.contains("200 of 200 grains were found only by a wider search"));
    let lost = column(&knocked.join("grains.csv"), "status");
    assert!(lost.iter().all(|s| s != "lost"), "{lost:?}");

    // each state's positions registered to machine.csv: clean again, the grains where the
    // truth has them
    let index = fs::read_to_string(followed.join("index.md")).unwrap();
    assert!(index.contains("each state's positions registered to machine.csv"));
    let log = fs::read_to_string(followed.join("run.log")).unwrap();
    let line = log.lines().find(|l| l.contains("registered to")).unwrap();
    assert!(line.contains("up to +48.0"), "{line}");
    assert!(!log.contains("drifting"), "{log}");
    assert!(converged(followed).iter().all(|c| c == "true"));
    assert_eq!(score(followed, "missed"), 0.0);
    assert!(score(followed, "r_fn") > 0.97);
}

#[test]
fn a_camera_knocked_and_turned_by_degrees_is_followed_and_registered_state_by_state() {
    let work = tempfile::tempdir().unwrap();
    let seen = work.path().join("turned");
    // from the fourth picture on: turned clockwise on the screen by 3 deg (-3 deg in the
    // physical frame) and moved 30 px right: the grains at the top and bottom move 27 px
    // more or less than those in the middle, which one shift does not follow
    sample_seen_by(&seen, |k, picture| {
        if k < 3 {
            return picture.clone();
        }
        let turned = geometric_transformations::rotate_about_center(
            picture,
            3f32.to_radians(),
            Interpolation::Bilinear,
            Border::Replicate,
        );
        geometric_transformations::warp(
            &turned,
            geometric_transformations::Projection::translate(30.0, 0.0),
            Interpolation::Bilinear,
            Border::Replicate,
        )
    });
    let toml = work.path().join("turned.toml");
    fs::write(
        &toml,
        format!(
            "[[experiment]]\nname = \"turned\"\nfolder = \"{}\"\npixel_size_m = {PIXEL_M}\n\
             walls = \"grains_per_state\"\nmethods = [\"cdm\"]\n\
             detection = {{ min_radius_px = 20.0 }}\n",
            seen.display()
        ),
    )
    .unwrap();
    let out = work.path().join("out");
    let dirs = run_and_score(&toml, &out, &["turned"], Path::new("sample_images/truth"));
    let score = |name| mean(&cdm_score(&dirs[0].join("score.csv"), name));
    let converged = column(&dirs[0].join("states.csv"), "cdm_converged");
    eprintln!(
        "turned: CDM r_fn {:.4}, missed per state {:.2}, states {converged:?}",
        score("r_fn"),
        score("missed")
    );
    let log = fs::read_to_string(dirs[0].join("run.log")).unwrap();
    let line = log.lines().find(|l| l.contains("registered to")).unwrap();
    eprintln!("{line}");
    let turn = number_after(line, "a turn of up to ");
    // the turn measured again on the grains turned back (the first pass overshoots by 0.1 deg)
    assert!((turn + 3.0).abs() < 0.02, "turn {turn} deg");
    // tracking followed the turn: the grains it found moved the others' predictions, and
    // run.log gives the turn of their steps
    let status = column(&dirs[0].join("grains.csv"), "status");
    assert!(status.iter().all(|s| s != "lost"), "{status:?}");
    let tracked = log
        .lines()
        .find(|l| l.contains("tracking: in state 3"))
        .unwrap();
    let steps_turn = number_after(tracked, "turns by ");
    assert!((steps_turn + 3.0).abs() < 0.05, "{tracked}");
    assert!(!log.contains("drifting"), "{log}");
    assert!(!log.contains("askew of machine.csv's:"), "{log}");
    assert!(converged.iter().all(|c| c == "true"), "{converged:?}");
    assert_eq!(score("missed"), 0.0);
    assert!(score("r_fn") > 0.97);
}
