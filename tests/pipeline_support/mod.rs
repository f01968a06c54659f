//! The tests that run the whole pipeline on rendered pictures: running a campaign and scoring
//! its experiments against the truth, and reading their tables (a column of `states.csv` or
//! `score.csv`, CDM's rows of a score, a mean), and copies of the sample as another camera
//! sees it.

use std::fs;
use std::path::{Path, PathBuf};
use std::process::Command;

const BIN: &str = env!("CARGO_BIN_EXE_grainforce");

/// Run the campaign `toml` into `out`, then score each experiment of `names` against the
/// truth folder `truth`: their results folders, in order.
pub fn run_and_score(toml: &Path, out: &Path, names: &[&str], truth: &Path) -> Vec<PathBuf> {
    let run = Command::new(BIN)
        .arg("run")
        .arg(toml)
        .args(["--quiet", "--out"])
        .arg(out)
        .output()
        .unwrap();
    assert!(
        run.status.success(),
        "{}{}",
        String::from_utf8_lossy(&run.stdout),
        String::from_utf8_lossy(&run.stderr)
    );
    names
        .iter()
        .map(|name| {
            let dir = out.join(name);
            score(&dir, truth);
            dir
        })
        .collect()
}

/// `grainforce score` of the results folder `dir` against the truth folder `truth`.
pub fn score(dir: &Path, truth: &Path) {
    let score = Command::new(BIN)
        .arg("score")
        .arg(dir)
        .arg("--truth")
        .arg(truth)
        .output()
        .unwrap();
    assert!(
        score.status.success(),
        "{}",
        String::from_utf8_lossy(&score.stderr)
    );
}

/// The values of column `name` of a CSV table, on the rows that `keep` accepts.
pub fn column_where(
    path: &Path,
    name: &str,
    keep: impl Fn(&csv::StringRecord) -> bool,
) -> Vec<String> {
    let mut rdr = csv::Reader::from_path(path).unwrap();
    let col = rdr.headers().unwrap().iter().position(|x| x == name);
    let col = col.unwrap_or_else(|| panic!("{} has no column {name}", path.display()));
    rdr.records()
        .map(|r| r.unwrap())
        .filter(|r| keep(r))
        .map(|r| r[col].to_string())
        .collect()
}

pub fn column(path: &Path, name: &str) -> Vec<String> {
    column_where(path, name, |_| true)
}

/// A score.csv column on CDM's rows (method is its second column).
pub fn cdm_score(path: &Path, name: &str) -> Vec<String> {
    column_where(path, name, |r| &r[1] == "cdm")
}

pub fn mean(v: &[String]) -> f64 {
    v.iter().map(|x| x.parse::<f64>().unwrap()).sum::<f64>() / v.len() as f64
}

/// The camera roll (deg) that `camera_roll_deg = "auto"` turned back, as run.log gives it.
pub fn measured_roll(log: &str) -> f64 {
    log.split("positions are turned back by ")
        .nth(1)
        .and_then(|t| t.split(' ').next())
        .unwrap_or_else(|| panic!("no roll measured: {log}"))
        .parse()
        .unwrap()
}

/// The sample's pictures as `camera` takes them (each one changed by it, given its place in
/// the sequence); machine.csv as it is.
pub fn sample_seen_by(dir: &Path, camera: impl Fn(usize, &image::GrayImage) -> image::GrayImage) {
    fs::create_dir_all(dir.join("images")).unwrap();
    let mut paths: Vec<_> = fs::read_dir("sample_images/images")
        .unwrap()
        .map(|entry| entry.unwrap().path())
        .collect();
    paths.sort();
    for (k, path) in paths.iter().enumerate() {
        let picture = image::open(path).unwrap().to_luma8();
        camera(k, &picture)
            .save(dir.join("images").join(path.file_name().unwrap()))
            .unwrap();
    }
    fs::copy("sample_images/machine.csv", dir.join("machine.csv")).unwrap();
}
