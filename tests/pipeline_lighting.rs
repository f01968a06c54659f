//! The whole pipeline on pictures lit unevenly, as a shear apparatus photographed under a lamp
//! on one side often is: the shipped sample's scene (`config/synth_sample.toml`, 200 grains,
//! 6 states) rendered with 50 % of the light lost from left to right, 50 % lens vignetting at
//! the corners (the darkest corner gets a quarter of the light) and 3 % exposure flicker
//! between pictures. With the detection's flat field (the default) every grain is found, nearly
//! every contact, and CDM converges on every state; thresholding the raw pictures loses a
//! tenth of the grains on the dark side, and CDM says it found no static solution.

use std::fs;
use std::path::Path;

use grainforce::synth::{SynthOptions, run_text};

use crate::pipeline_support::{cdm_score, column, mean, run_and_score};

/// The sample's scene with uneven lighting in its `[render]` table.
fn lit_sample(dir: &Path) {
    let text = fs::read_to_string("config/synth_sample.toml").unwrap();
    let lit = text.replace(
        "[render]",
        "[render]\nlight_gradient = 0.5\nvignetting = 0.5\nexposure_jitter = 0.03",
    );
    assert_ne!(lit, text, "the sample's synth config has no [render] table");
    run_text(&lit, "lit", dir, SynthOptions::default()).unwrap();
}

/// A campaign of the lit pictures, detected with and without the flat field.
fn campaign(folder: &Path) -> String {
    let experiment = |name: &str, flat: bool| {
        format!(
            "[[experiment]]\nname = \"{name}\"\nfolder = \"{}\"\npixel_size_m = 1.6e-4\n\
             kn_guess_n_m = 5.0e7\ncem = {{ normal = \"overlap\" }}\n\
             detection = {{ min_radius_px = 20.0, flat_field = {flat} }}\n",
            folder.display()
        )
    };
    format!("{}\n{}", experiment("flat", true), experiment("raw", false))
}

#[test]
fn the_flat_field_keeps_every_grain_and_force_under_uneven_lighting() {
    let work = tempfile::tempdir().unwrap();
    let pictures = work.path().join("lit");
    lit_sample(&pictures);
    let toml = work.path().join("lit.toml");
    fs::write(&toml, campaign(&pictures)).unwrap();
    let out = work.path().join("out");
    let names = ["flat", "raw"];
    let dirs = run_and_score(&toml, &out, &names, &pictures.join("truth"));
    let mut seen = Vec::new();
    for (name, dir) in names.iter().zip(&dirs) {
        let grains = column(&dir.join("states.csv"), "grains");
        let converged = column(&dir.join("states.csv"), "cdm_converged");
        let missed = mean(&cdm_score(&dir.join("score.csv"), "missed"));
        let r_fn = mean(&cdm_score(&dir.join("score.csv"), "r_fn"));
        eprintln!(
            "{name}: grains {grains:?}, CDM converged {converged:?}, contacts missed per \
             state {missed:.1}, CDM r_fn {r_fn:.4}"
        );
        seen.push((grains, converged, missed, r_fn));
    }
    // measured when this was written: flat 200 grains, 1 of 298 contacts missed per state,
    // r_fn 0.930 (the evenly lit sample: 0.977, 0 missed; the dark side's noise moves its
    // rims); raw 176 grains, 62 contacts missed per state, r_fn 0.47, no state converged.
    // With the contact threshold widened about the flagged grains (2026-12-24): flat 0
    // missed, r_fn 0.945; raw 60.5 missed, r_fn 0.46
    let (grains, converged, missed, r_fn) = &seen[0];
    assert!(
        grains.iter().all(|g| g == "200"),
        "flat field: grains {grains:?}"
    );
    assert!(
        converged.iter().all(|c| c == "true"),
        "flat field: {converged:?}"
    );
    assert!(
        *missed <= 0.5 && *r_fn >= 0.93,
        "flat field: {missed} missed, r_fn {r_fn}"
    );
    let (grains, converged, missed, _) = &seen[1];
    assert!(
        grains.iter().all(|g| g != "200"),
        "raw threshold: grains {grains:?}"
    );
    assert!(
        converged.iter().all(|c| c == "false"),
        "raw threshold: {converged:?}"
    );
    assert!(
        *missed > 10.0,
        "raw threshold: {missed} contacts missed per state"
    );
}
