//! The whole pipeline on JPEG pictures, as many cameras write them and many labs keep them:
//! the shipped sample's scene (`config/synth_sample.toml`, 200 grains, 6 states) rendered as
//! before and stored as 8-bit JPEG at quality 90 instead of PNG. JPEG quantises each 8 x 8
//! block's high frequencies, which is where the speckle lives; at that quality every grain is
//! still found, the contacts with them, and CDM converges on every state; the damage falls
//! on a few small grains, which `detection.csv` flags, and averaging the detection over the
//! pictures (whose blocks fall differently on the moving grains) wins most of it back
//! (docs/STAGES.md gives the figures at other qualities).

use std::fs;
use std::path::Path;

use grainforce::synth::{SynthOptions, run_text};

use crate::pipeline_support::{cdm_score, column, column_where, mean, run_and_score};

/// The sample's scene stored as JPEG of the given quality.
fn jpeg_sample(dir: &Path, quality: u8) {
    let text = fs::read_to_string("config/synth_sample.toml").unwrap();
    let jpeg = text.replace(
        "format = \"png\"",
        &format!("format = \"jpeg\"\njpeg_quality = {quality}"),
    );
    assert_ne!(jpeg, text, "the sample's synth config writes no PNG");
    run_text(&jpeg, "jpeg", dir, SynthOptions::default()).unwrap();
}

/// Each first-picture centre's distance (px) from the nearest true centre, in `table`'s order
/// of its state-0 rows (`grains.csv` or `detection.csv`).
fn centre_errors(table: &Path, truth: &Path) -> Vec<f64> {
    let num = |v: Vec<String>| -> Vec<f64> { v.iter().map(|x| x.parse().unwrap()).collect() };
    let first = |path, name| num(column_where(path, name, |r| &r[0] == "0"));
    let (tx, ty) = (first(truth, "x_px"), first(truth, "y_px"));
    let detection = table.ends_with("detection.csv");
    let found = |name| {
        if detection {
            num(column(table, name))
        } else {
            first(table, name)
        }
    };
    let (x, y) = (found("x_px"), found("y_px"));
    x.iter()
        .zip(&y)
        .map(|(x, y)| {
            tx.iter()
                .zip(&ty)
                .map(|(a, b)| (x - a).hypot(y - b))
                .fold(f64::INFINITY, f64::min)
        })
        .collect()
}

fn rms(v: &[f64]) -> f64 {
    (v.iter().map(|e| e * e).sum::<f64>() / v.len() as f64).sqrt()
}

/// Whether `detection.csv` warns about each grain: a coarse or untrusted rim, a centre
/// uncertain by over 0.1 px (the threshold `run.log` names grains at), or a sparse rim (fitted
/// on under a quarter of its unblocked rays).
fn flagged(detection: &Path) -> Vec<bool> {
    let rim = column(detection, "rim");
    let trusted = column(detection, "trusted");
    let sigma = column(detection, "centre_sigma_px");
    let count = |name| -> Vec<f64> {
        column(detection, name)
            .iter()
            .map(|x| x.parse().unwrap())
            .collect()
    };
    let (points, rays) = (count("edge_points"), count("rim_rays"));
    let uncertain = |s: &String| s.parse::<f64>().is_ok_and(|s| s > 0.1);
    (0..rim.len())
        .map(|k| {
            rim[k] != "refined"
                || trusted[k] != "true"
                || uncertain(&sigma[k])
                || points[k] < 0.25 * rays[k]
        })
        .collect()
}

#[test]
fn jpeg_pictures_at_quality_90_keep_every_grain_contact_and_force() {
    let work = tempfile::tempdir().unwrap();
    let pictures = work.path().join("jpeg");
    jpeg_sample(&pictures, 90);
    let names: Vec<String> = fs::read_dir(pictures.join("images"))
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    assert!(
        !names.is_empty() && names.iter().all(|n| n.ends_with(".jpg")),
        "{names:?}"
    );
    let toml = work.path().join("jpeg.toml");
    let experiment = |name: &str, average: usize, margin_px: f64| {
        format!(
            "[[experiment]]\nname = \"{name}\"\nfolder = \"{}\"\npixel_size_m = 1.6e-4\n\
             kn_guess_n_m = 5.0e7\ncem = {{ normal = \"overlap\" }}\n\
             detection = {{ min_radius_px = 20.0, average_pictures = {average} }}\n\
             contacts = {{ flagged_margin_px = {margin_px:?} }}\n",
            pictures.display()
        )
    };
    // the third without the wider contact threshold about the flagged grains
    let campaign = format!(
        "{}\n{}\n{}",
        experiment("single", 1, 3.0),
        experiment("averaged", 6, 3.0),
        experiment("unwidened", 1, 0.0)
    );
    fs::write(&toml, campaign).unwrap();
    let out = work.path().join("out");
    let truth = pictures.join("truth");
    let dirs = run_and_score(&toml, &out, &["single", "averaged", "unwidened"], &truth);
    let mut seen = Vec::new();
    for (name, dir) in ["single", "averaged"].iter().zip(&dirs) {
        let grains = column(&dir.join("states.csv"), "grains");
        let converged = column(&dir.join("states.csv"), "cdm_converged");
        let missed = mean(&cdm_score(&dir.join("score.csv"), "missed"));
        let r_fn = mean(&cdm_score(&dir.join("score.csv"), "r_fn"));
        let centre = rms(&centre_errors(
            &dir.join("grains.csv"),
            &truth.join("grains.csv"),
        ));
        eprintln!(
            "{name}: grains {grains:?}, CDM converged {converged:?}, contacts missed per \
             state {missed:.1}, CDM r_fn {r_fn:.4}, centre RMS {centre:.4} px"
        );
        assert!(
            grains.iter().all(|g| g == "200"),
            "{name}: grains {grains:?}"
        );
        assert!(
            converged.iter().all(|c| c == "true"),
            "{name}: {converged:?}"
        );
        seen.push((missed, r_fn, centre));
    }
    // measured when this was written: single 0 of 298 contacts missed per state, r_fn 0.949,
    // centre RMS 0.099 px; averaged 0 missed, r_fn 0.966, 0.061 px (the PNG sample: 0 missed,
    // r_fn 0.977 / 0.978, 0.057 / 0.053 px); without the flagged grains' wider threshold the
    // single picture missed 1 per state (r_fn 0.948)
    let ((missed, r_fn, single), (_, r_fn_averaged, averaged)) = (seen[0], seen[1]);
    assert!(
        missed == 0.0 && r_fn >= 0.93,
        "single picture: {missed} missed, r_fn {r_fn}"
    );
    let unwidened = mean(&cdm_score(&dirs[2].join("score.csv"), "missed"));
    assert!(
        unwidened >= 0.5,
        "without the wider threshold {unwidened} contacts missed per state"
    );
    assert!(
        r_fn_averaged >= 0.955 && averaged <= 0.8 * single,
        "averaged: r_fn {r_fn_averaged}, centre RMS {averaged} px against {single} px"
    );
    check_flags(&dirs[0], &truth.join("grains.csv"));
    let index = fs::read_to_string(dirs[0].join("index.md")).unwrap();
    assert!(
        index.contains("| pictures stored as JPEG (lossy") && index.contains("| 6 of 6 |"),
        "{index}"
    );
    let log = fs::read_to_string(dirs[0].join("run.log")).unwrap();
    assert!(log.contains("pictures: 6 of 6 are JPEG (lossy)"), "{log}");
    assert!(
        log.contains("threshold widened by 3 px about the ")
            && log.contains(" grains detection flagged (`contacts.flagged_margin_px`)"),
        "{log}"
    );
}

/// JPEG's damage falls on a few grains (small ones boxed in by their neighbours, whose rims
/// show few clean rays), and `detection.csv` names them: every grain more than 0.3 px off is
/// flagged, and the others are as accurate as the PNG sample's (measured: 23 flagged, 2 of
/// them sparse rims only, both grains beyond 0.3 px among them, the others' RMS 0.046 px;
/// PNG 7 flagged, 0.048 px).
fn check_flags(dir: &Path, truth: &Path) {
    let detection = dir.join("detection.csv");
    let errors = centre_errors(&detection, truth);
    let flags = flagged(&detection);
    // the table's own `flagged` column is that union
    let column_flags: Vec<bool> = column(&detection, "flagged")
        .iter()
        .map(|f| f == "true")
        .collect();
    assert_eq!(column_flags, flags);
    let far: Vec<usize> = (0..errors.len()).filter(|&k| errors[k] > 0.3).collect();
    assert!(
        far.iter().all(|&k| flags[k]),
        "grains over 0.3 px off {far:?}, flags {:?}",
        far.iter().map(|&k| flags[k]).collect::<Vec<_>>()
    );
    let unflagged: Vec<f64> = (0..errors.len())
        .filter(|&k| !flags[k])
        .map(|k| errors[k])
        .collect();
    let count = errors.len() - unflagged.len();
    assert!(
        count <= 30 && rms(&unflagged) <= 0.055,
        "{count} flagged, the others' RMS {} px",
        rms(&unflagged)
    );
}
