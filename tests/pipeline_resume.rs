//! `grainforce run` killed mid-way by a real signal and run again ends with the same tables
//! as an uninterrupted run; a failed experiment does not stop the others, and a failed re-run
//! with other settings leaves no stale results beside its own; a change of force settings
//! keeps the finished tracking, a change of tracking settings does not; a ledger from before
//! the grains' spread of p or the Weber stress's has CDM solved again.
//!
//! The first experiment starts from kinematics (the MD truth's grains.csv) and is killed
//! during CDM; the second starts from pictures a rolled camera took, its roll measured on the
//! first (`camera_roll_deg = "auto"`), and is killed during tracking, which resumes after the
//! last state it had finished, in the frame of the roll measured.

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

const BIN: &str = env!("CARGO_BIN_EXE_grainforce");

/// A small biaxial MD run with many states (about 60 grains, 21 states).
fn synth(dir: &Path) -> PathBuf {
    let text = std::fs::read_to_string("config/synth_sample.toml")
        .unwrap()
        .replace("count = 86", "count = 26")
        .replace("count = 46", "count = 14")
        .replace("count = 44", "count = 13")
        .replace("count = 24", "count = 7")
        .replace("strain_increment = 5e-4", "strain_increment = 1.25e-4")
        .replace("width_px = 1500", "width_px = 400");
    let cfg = dir.join("synth.toml");
    std::fs::write(&cfg, text).unwrap();
    let out = dir.join("exp");
    grainforce::synth::run(&cfg, &out, grainforce::synth::SynthOptions::default()).unwrap();
    out
}

/// The pictures of `exp` turned clockwise on screen by `degrees`, as a camera rolled against
/// the machine takes them.
fn roll_pictures(exp: &Path, degrees: f32) {
    for entry in std::fs::read_dir(exp.join("images")).unwrap() {
        let path = entry.unwrap().path();
        let picture = image::open(&path).unwrap().to_luma8();
        let turned = imageproc::geometric_transformations::rotate_about_center(
            &picture,
            degrees.to_radians(),
            imageproc::geometric_transformations::Interpolation::Bilinear,
            imageproc::geometric_transformations::Border::Replicate,
        );
        turned.save(&path).unwrap();
    }
}

/// A campaign on the pictures of `exp` (rendered at 1.6e-4 m/px by the sample config), the
/// camera's roll measured on the first picture.
fn picture_campaign(dir: &Path, exp: &Path) -> PathBuf {
    let text = format!(
        "[campaign]\nmax_pictures_in_flight = 3\n[defaults]\npixel_size_m = 1.6e-4\n\
         kn_guess_n_m = 5e7\nmethods = [\"cem\"]\n\
         [[experiment]]\nname = \"pics\"\nfolder = \"{}\"\ncamera_roll_deg = \"auto\"\n",
        exp.display()
    );
    let path = dir.join("pictures.toml");
    std::fs::write(&path, text).unwrap();
    path
}

/// Start a run and kill it (SIGKILL) once `parts` holds at least `n` files; whether the
/// kill interrupted it.
fn kill_after_parts(campaign: &Path, out: &Path, parts: &Path, n: usize) -> bool {
    let mut child = Command::new(BIN)
        .args(["run", "--quiet"])
        .arg(campaign)
        .arg("--out")
        .arg(out)
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let start = Instant::now();
    let mut interrupted = false;
    while start.elapsed() < Duration::from_secs(120) {
        let count = std::fs::read_dir(parts).map(|d| d.count()).unwrap_or(0);
        if count >= n {
            child.kill().unwrap();
            interrupted = child.wait().unwrap().code().is_none();
            break;
        }
        if child.try_wait().unwrap().is_some() {
            break;
        }
        std::thread::sleep(Duration::from_millis(2));
    }
    let _ = child.kill();
    let _ = child.wait();
    interrupted
}

fn campaign(dir: &Path, exp: &Path, extra: &str) -> PathBuf {
    let text = format!(
        "[defaults]\npixel_size_m = 1e-4\nkn_guess_n_m = 5e7\ncem = {{ normal = \"overlap\" }}\n\
         cdm = {{ impulse_tolerance = 1e-10, equilibrium_tolerance = 1e-7, max_sweeps = 400000 }}\n\
         [[experiment]]\nname = \"md\"\nfolder = \"{}\"\ninput = {{ grains_csv = \"{}\" }}\n{extra}",
        exp.display(),
        exp.join("truth/grains.csv").display()
    );
    let path = dir.join("campaign.toml");
    std::fs::write(&path, text).unwrap();
    path
}

fn run(campaign: &Path, out: &Path) -> std::process::Output {
    Command::new(BIN)
        .args(["run", "--quiet"])
        .arg(campaign)
        .arg("--out")
        .arg(out)
        .output()
        .unwrap()
}

/// states.csv without its wall-time columns (the only ones that differ between runs).
fn states_without_timings(path: &Path) -> Vec<Vec<String>> {
    let mut rdr = csv::Reader::from_path(path).unwrap();
    let header: Vec<String> = rdr.headers().unwrap().iter().map(String::from).collect();
    let keep: Vec<usize> = (0..header.len())
        .filter(|&k| !header[k].starts_with("seconds_"))
        .collect();
    rdr.records()
        .map(|r| {
            let r = r.unwrap();
            keep.iter().map(|&k| r[k].to_string()).collect()
        })
        .collect()
}

#[test]
fn killed_run_resumes_to_the_same_tables() {
    let dir = tempfile::tempdir().unwrap();
    let exp = synth(dir.path());
    let c = campaign(dir.path(), &exp, "");

    let whole = dir.path().join("whole");
    let out = run(&c, &whole);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );

    // Kill the second run as soon as it has finished some but not all CDM states.
    let killed = dir.path().join("killed");
    let interrupted = kill_after_parts(&c, &killed, &killed.join("md/resume/cdm"), 1);
    assert!(interrupted, "the run finished before it could be killed");
    assert!(!killed.join("md/states.csv").exists());

    let out = run(&c, &killed);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    for table in ["grains.csv", "contacts.csv"] {
        let a = std::fs::read(whole.join("md").join(table)).unwrap();
        let b = std::fs::read(killed.join("md").join(table)).unwrap();
        assert!(a == b, "{table} differs after resume");
    }
    // kinematics read from a table: no detection ran, so there is no detection.csv
    assert!(!whole.join("md/detection.csv").exists());
    assert_eq!(
        states_without_timings(&whole.join("md/states.csv")),
        states_without_timings(&killed.join("md/states.csv"))
    );
}

/// The `p_cdm_spread_pa` column of `grain_stress.csv`.
fn grain_p_spread(dir: &Path) -> Vec<String> {
    column(&dir.join("grain_stress.csv"), "p_cdm_spread_pa")
}

/// The cells of column `name` of the table at `path`.
fn column(path: &Path, name: &str) -> Vec<String> {
    let mut rdr = csv::Reader::from_path(path).unwrap();
    let k = rdr
        .headers()
        .unwrap()
        .iter()
        .position(|h| h == name)
        .unwrap();
    rdr.records().map(|r| r.unwrap()[k].to_string()).collect()
}

/// A ledger written before the grains' spread of p (no `cdm_grains` stage) has CDM solved
/// again, so the resumed run fills the column as a fresh one does; a complete ledger is read.
#[test]
fn a_ledger_without_the_grains_spread_solves_cdm_again() {
    let dir = tempfile::tempdir().unwrap();
    let exp = synth(dir.path());
    let c = campaign(
        dir.path(),
        &exp,
        "states = { last = 2 }
cdm = { uncertainty_runs = 2 }
",
    );
    let out_dir = dir.path().join("out");
    assert!(run(&c, &out_dir).status.success());
    let md = out_dir.join("md");
    let fresh = grain_p_spread(&md);
    assert!(!fresh.is_empty() && fresh.iter().all(|v| v.parse::<f64>().is_ok()));
    // read back from the ledger: the same cells
    assert!(run(&c, &out_dir).status.success());
    assert_eq!(grain_p_spread(&md), fresh);
    // the older ledger: the stage's line and parts gone
    let ledger = md.join("resume/ledger.txt");
    let text = std::fs::read_to_string(&ledger).unwrap();
    assert!(text.contains("stage cdm_grains "));
    let older: String = text
        .lines()
        .filter(|l| !l.starts_with("stage cdm_grains "))
        .map(|l| format!("{l}\n"))
        .collect();
    std::fs::write(&ledger, older).unwrap();
    std::fs::remove_dir_all(md.join("resume/cdm_grains")).unwrap();
    assert!(run(&c, &out_dir).status.success());
    assert_eq!(grain_p_spread(&md), fresh);
    // the info written before the Weber stress's spread (its last two fields): solved again
    let stress = column(&md.join("states.csv"), "sigma_xx_cdm_spread_pa");
    assert!(
        stress
            .iter()
            .all(|v| v.parse::<f64>().is_ok_and(|s| s > 0.0))
    );
    for entry in std::fs::read_dir(md.join("resume/cdm_info")).unwrap() {
        let path = entry.unwrap().path();
        let row = std::fs::read_to_string(&path).unwrap();
        let fields: Vec<&str> = row.trim_end().split(',').collect();
        std::fs::write(&path, fields[..fields.len() - 2].join(",") + "\n").unwrap();
    }
    assert!(run(&c, &out_dir).status.success());
    assert_eq!(
        column(&md.join("states.csv"), "sigma_xx_cdm_spread_pa"),
        stress
    );
}

#[test]
fn tracking_killed_mid_sequence_resumes_after_its_last_finished_state() {
    let dir = tempfile::tempdir().unwrap();
    let exp = synth(dir.path());
    roll_pictures(&exp, 1.0);
    let c = picture_campaign(dir.path(), &exp);
    let whole = dir.path().join("whole");
    let out = run(&c, &whole);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    // the roll measured before tracking is the one the resumed run tracks in
    let log = std::fs::read_to_string(whole.join("pics/run.log")).unwrap();
    let roll = crate::pipeline_support::measured_roll(&log);
    eprintln!("measured roll {roll} deg");
    assert!((roll + 1.0).abs() < 0.1, "measured roll {roll} deg");

    let killed = dir.path().join("killed");
    let parts = killed.join("pics/resume/kinematics");
    assert!(kill_after_parts(&c, &killed, &parts, 4), "not interrupted");
    let finished = std::fs::read_dir(&parts).unwrap().count();
    assert!(finished < 21, "tracking had finished all {finished} states");
    assert!(!killed.join("pics/grains.csv").exists());

    let out = run(&c, &killed);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let log = std::fs::read_to_string(killed.join("pics/run.log")).unwrap();
    assert!(log.contains("resuming: "), "{log}");
    for table in ["grains.csv", "detection.csv", "contacts.csv", "fabric.csv"] {
        let a = std::fs::read(whole.join("pics").join(table)).unwrap();
        let b = std::fs::read(killed.join("pics").join(table)).unwrap();
        assert!(a == b, "{table} differs after resume");
    }

    // A force setting changed: tracking is kept (21 states and the detection), the rest
    // redone. A tracking setting changed: everything is redone.
    let grains = std::fs::read(whole.join("pics/grains.csv")).unwrap();
    let log_of_next_run = |text: &str| {
        let before = std::fs::read_to_string(whole.join("pics/run.log"))
            .unwrap()
            .len();
        let campaign = dir.path().join("changed.toml");
        std::fs::write(&campaign, text).unwrap();
        let out = run(&campaign, &whole);
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stdout)
        );
        std::fs::read_to_string(whole.join("pics/run.log")).unwrap()[before..].to_string()
    };
    let base = std::fs::read_to_string(&c).unwrap();
    let log = log_of_next_run(&base.replace("kn_guess_n_m = 5e7", "kn_guess_n_m = 6e7"));
    assert!(log.contains("resuming: 23 finished parts kept"), "{log}");
    assert!(log.contains("other inputs or settings removed"), "{log}");
    assert_eq!(
        std::fs::read(whole.join("pics/grains.csv")).unwrap(),
        grains
    );
    let log = log_of_next_run(&base.replace(
        "methods = [\"cem\"]\n",
        "methods = [\"cem\"]\ntracking = { search_px = 10 }\n",
    ));
    assert!(!log.contains("resuming: "), "{log}");
}

#[test]
fn a_failed_experiment_does_not_stop_the_others() {
    let dir = tempfile::tempdir().unwrap();
    let exp = synth(dir.path());
    let c = campaign(
        dir.path(),
        &exp,
        "[[experiment]]\nname = \"missing\"\nfolder = \"/no/such/folder\"\n",
    );
    let out = run(&c, &dir.path().join("out"));
    assert_eq!(out.status.code(), Some(1));
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(stdout.contains("missing: FAILED"), "{stdout}");
    assert!(stdout.contains("/no/such/folder"), "{stdout}");
    assert!(stdout.contains("1 finished, 1 failed"), "{stdout}");
    assert!(dir.path().join("out/md/contacts.csv").exists());

    // Run again with other settings that fail at calibration (after grains.csv, which is the
    // new run's own): the old forces must not stay beside the new config.toml and grains, and
    // run.log says what happened.
    let other = dir.path().join("other");
    std::fs::create_dir(&other).unwrap();
    let c = campaign(&other, &exp, "calibration = { state = 99 }\n");
    let out = run(&c, &dir.path().join("out"));
    assert_eq!(out.status.code(), Some(1));
    let md = dir.path().join("out/md");
    for stale in ["contacts.csv", "states.csv", "index.md", "plots"] {
        assert!(
            !md.join(stale).exists(),
            "{stale} of the earlier run is still there"
        );
    }
    let log = std::fs::read_to_string(md.join("run.log")).unwrap();
    assert!(log.contains("other inputs or settings removed"), "{log}");
    assert!(
        log.contains("FAILED: ") && log.contains("state 99"),
        "{log}"
    );
}
