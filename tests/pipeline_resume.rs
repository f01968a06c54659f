//! `grainforce run` killed mid-way by a real signal and run again ends with the same tables
//! as an uninterrupted run; a failed experiment does not stop the others.
//!
//! The experiment starts from kinematics (the MD truth's grains.csv), so the test needs no
//! pictures and exercises the stages whose states are finished through the resume ledger.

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
    let mut child = Command::new(BIN)
        .args(["run", "--quiet"])
        .arg(&c)
        .arg("--out")
        .arg(&killed)
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let parts = killed.join("md/resume/cdm");
    let start = Instant::now();
    let mut interrupted = false;
    while start.elapsed() < Duration::from_secs(120) {
        let n = std::fs::read_dir(&parts).map(|d| d.count()).unwrap_or(0);
        if n >= 1 {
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
    assert_eq!(
        states_without_timings(&whole.join("md/states.csv")),
        states_without_timings(&killed.join("md/states.csv"))
    );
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
}
