//! The whole pipeline on pictures taken through a lens with barrel distortion, as a wide
//! lens on an 80-Mpixel camera gives them: the shipped sample's scene (`config/synth_sample.toml`,
//! 200 grains, 6 states) rendered through OpenCV's one-term radial model, k1 = -0.01 on a
//! focal length of the picture's half-diagonal (the corners pulled in by 1 %, 8 px here).
//! With the calibrated lens given to the campaign (`lens`, the line the synth run writes to
//! `lens.toml`) contacts are found and CDM converges on every state; read as a uniform grid,
//! the grains near the walls seem to stand off them, about 46 of the 296 contacts are missed and no
//! state converges.

use std::fs;
use std::path::Path;

use grainforce::synth::{SynthOptions, run_text};

use crate::pipeline_support::{cdm_score, column, column_where, mean, run_and_score};

/// The sample's scene photographed through a barrel lens; returns the campaign's `lens` line.
fn distorted_sample(dir: &Path) -> String {
    let text = fs::read_to_string("config/synth_sample.toml").unwrap();
    let distorted = text.replace("[camera]", "[camera]\nlens = { k1 = -0.01 }");
    assert_ne!(
        distorted, text,
        "the sample's synth config has no [camera] table"
    );
    run_text(&distorted, "lens", dir, SynthOptions::default()).unwrap();
    let written = fs::read_to_string(dir.join("lens.toml")).unwrap();
    let line = written.lines().find(|l| l.starts_with("lens = "));
    line.expect("lens.toml holds the lens line").to_string()
}

/// A campaign of the distorted pictures, read with and without the lens.
fn campaign(folder: &Path, lens: &str) -> String {
    let experiment = |name: &str, lens: &str| {
        format!(
            "[[experiment]]\nname = \"{name}\"\nfolder = \"{}\"\npixel_size_m = 1.6e-4\n\
             kn_guess_n_m = 5.0e7\ncem = {{ normal = \"overlap\" }}\n{lens}\n",
            folder.display()
        )
    };
    format!(
        "{}\n{}",
        experiment("corrected", lens),
        experiment("uniform", "")
    )
}

#[test]
fn the_calibrated_lens_brings_back_the_contacts_a_barrel_distortion_hides() {
    let work = tempfile::tempdir().unwrap();
    let pictures = work.path().join("lens");
    let lens = distorted_sample(&pictures);
    let toml = work.path().join("lens.toml");
    fs::write(&toml, campaign(&pictures, &lens)).unwrap();
    let out = work.path().join("out");
    let names = ["corrected", "uniform"];
    let dirs = run_and_score(&toml, &out, &names, &pictures.join("truth"));
    let mut seen = Vec::new();
    for (name, dir) in names.iter().zip(&dirs) {
        let converged = column(&dir.join("states.csv"), "cdm_converged");
        let missed = mean(&cdm_score(&dir.join("score.csv"), "missed"));
        let r_fn = mean(&cdm_score(&dir.join("score.csv"), "r_fn"));
        eprintln!(
            "{name}: CDM converged {converged:?}, contacts missed per state {missed:.1}, \
             CDM r_fn {r_fn:.4}"
        );
        seen.push((converged, missed, r_fn));
    }
    // measured: corrected 2 of 296 contacts missed per state, r_fn 0.959, 6 of 6 converged
    // (the undistorted sample: 1 missed, 0.969; before the refit about the consensus circle
    // of the usual band, 3 missed, r_fn 0.893, and before any refit 4 missed and none
    // converged); uniform 46 missed, r_fn 0.05, none converged. With the contact threshold
    // widened about the flagged grains (2026-12-24): corrected 0 missed, r_fn 0.962; uniform
    // 21.3 missed, r_fn 0.18, none converged
    let (converged, missed, r_fn) = &seen[0];
    assert!(
        converged.iter().all(|c| c == "true"),
        "corrected: {converged:?}"
    );
    assert!(
        *missed <= 0.5 && *r_fn >= 0.945,
        "corrected: {missed} missed, r_fn {r_fn}"
    );
    check_detection_flags(&dirs[0], &pictures.join("truth/grains.csv"));
    let (converged, missed, r_fn) = &seen[1];
    assert!(
        converged.iter().all(|c| c == "false"),
        "uniform grid: {converged:?}"
    );
    assert!(
        *missed > 20.0 && *r_fn < 0.6,
        "uniform grid: {missed} missed, r_fn {r_fn}"
    );
    // the wall check sees the barrel: every wall beyond its grains (measured: by 2.4 px), the
    // grains spanning 99.56 % of the box, and says a lens not calibrated does that
    let log = fs::read_to_string(dirs[1].join("run.log")).unwrap();
    assert!(
        log.contains("All four walls stand beyond the grains") && log.contains("(`lens`)"),
        "{log}"
    );
    let corrected = fs::read_to_string(dirs[0].join("run.log")).unwrap();
    assert!(!corrected.contains("disagrees"), "{corrected}");
}

/// The corrected run's `detection.csv` is honest: every grain it gives a refined rim lies
/// within 0.5 px of a true centre in the picture, and the grains it gives only a coarse
/// estimate (measured: one, at 0.4 px with a radius 1.6 px short) are named in `run.log`.
fn check_detection_flags(dir: &Path, truth: &Path) {
    let detection = dir.join("detection.csv");
    let num = |v: Vec<String>| -> Vec<f64> { v.iter().map(|x| x.parse().unwrap()).collect() };
    let first = |name| num(column_where(truth, name, |r| &r[0] == "0"));
    let (tx, ty) = (first("x_px"), first("y_px"));
    let (x, y) = (
        num(column(&detection, "x_px")),
        num(column(&detection, "y_px")),
    );
    let rim = column(&detection, "rim");
    let mut coarse = Vec::new();
    for k in 0..rim.len() {
        let off = (0..tx.len())
            .map(|t| (x[k] - tx[t]).hypot(y[k] - ty[t]))
            .fold(f64::INFINITY, f64::min);
        if rim[k] == "coarse" {
            coarse.push(k.to_string());
        } else {
            assert!(off <= 0.5, "grain {k}: refined rim {off} px off");
        }
    }
    assert!(coarse.len() <= 2, "coarse estimates: {coarse:?}");
    let log = fs::read_to_string(dir.join("run.log")).unwrap();
    let named = if coarse.is_empty() {
        "none".to_string()
    } else {
        coarse.join(" ")
    };
    assert!(
        log.contains(&format!("see detection.csv): {named};")),
        "{named} not in {log}"
    );
}
