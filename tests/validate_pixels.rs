//! The quick `pixels` section of the validation report (end to end from pixels) runs in a
//! scratch folder: scenes rendered, the pipeline run on the pictures, the output scored
//! against the truth. Its headline numbers hold and its figures are real PNGs.

use grainforce::validate::{Section, ValidateOptions, ValidationConfig, run};
use std::path::Path;

/// The measured value of the check named `what`.
fn measured(s: &Section, what: &str) -> f64 {
    s.measured(what)
        .unwrap_or_else(|| panic!("no check `{what}`: {:?}", s.checks))
}

/// A PNG that decodes, of chart size, and not blank.
fn assert_picture(path: &Path) {
    let img = image::open(path)
        .unwrap_or_else(|e| panic!("{}: {e}", path.display()))
        .to_rgb8();
    assert!(
        img.width() >= 400 && img.height() >= 300,
        "{}",
        path.display()
    );
    let dark = img
        .pixels()
        .filter(|p| p.0.iter().all(|&c| c < 128))
        .count();
    assert!(dark > 500, "{} looks blank", path.display());
}

#[test]
fn quick_pixels_section_scores_the_pipeline_against_the_truth() {
    let dir = tempfile::tempdir().unwrap();
    let mut config = ValidationConfig::load(Path::new("config/validation.toml")).unwrap();
    config.quick.doc = dir.path().join("VALIDATION.md");
    config.quick.figures = dir.path().join("figures");
    config.quick.work = dir.path().join("work");
    let opts = ValidateOptions {
        quick: true,
        only: vec!["pixels".into()],
        ..ValidateOptions::default()
    };
    let summary = run(&config, &opts).unwrap();
    assert!(summary.failed_sections.is_empty(), "{summary:?}");
    assert!(summary.failed_required.is_empty(), "{summary:?}");
    let cached = std::fs::read_to_string(dir.path().join("work/sections/pixels.toml")).unwrap();
    let s: Section = toml::from_str(&cached).unwrap();

    for test in ["biaxial", "oedometric"] {
        let found = measured(
            &s,
            &format!("{test}: grains detected in the first picture, fraction"),
        );
        assert!(found >= 0.98, "{test}: {found}");
        let d = measured(&s, &format!("{test}: tracked displacement error, RMS (px)"));
        assert!(d < 0.05, "{test}: displacement error {d}");
        let r_n = measured(&s, &format!("{test}: CDM r_n from pixels"));
        assert!(r_n > 0.8, "{test}: CDM r_n {r_n}");
        let contacts = measured(&s, &format!("{test}: true contacts found, fraction"));
        assert!(contacts > 0.95, "{test}: contacts found {contacts}");
    }
    // The oedometric test with its lateral walls fixed infers the lateral stress (measured
    // 2.4 % off on this scene) and loses almost nothing of r_n (1.4e-4).
    let lateral = measured(
        &s,
        "oedometric, lateral walls fixed: inferred sigma_xx against the machine's, mean relative \
         error",
    );
    assert!(lateral < 0.05, "lateral stress error {lateral}");
    // and its spread over re-drawn geometry (states.csv) has the error's size (measured: the
    // error 0.95 spreads, the median over the states)
    let over = measured(
        &s,
        "oedometric, lateral walls fixed: inferred sigma_xx error over its spread (states.csv), \
         median over the states",
    );
    assert!(
        over > 0.3 && over < 3.0,
        "lateral stress error over spread {over}"
    );
    // The overlaps' sigma_xx (states.csv) is within its gap-noise sd, which is large on 200
    // grains (measured: 2.1 % off, 0.48 sds, the median; the sd 3.5-6 %).
    let overlaps = measured(
        &s,
        "oedometric, lateral walls fixed: sigma_xx from the measured overlaps (states.csv), mean \
         relative error",
    );
    assert!(overlaps < 0.05, "overlaps' lateral stress error {overlaps}");
    let over = measured(
        &s,
        "oedometric, lateral walls fixed: sigma_xx from the measured overlaps, error over its sd, \
         median over the states",
    );
    assert!(
        over > 0.05 && over < 2.0,
        "overlaps' lateral stress error over sd {over}"
    );
    // The spread over re-drawn geometry ranks the error (measured 1.69 on this scene).
    let ranks = measured(
        &s,
        "biaxial: error of the highest-spread quarter over the lowest's",
    );
    assert!(ranks > 1.3, "spread quarter ratio {ranks}");
    // Each grain's stress from pixels (measured r 0.986 / 0.989, error 0.092 / 0.081), and
    // its spread ranks its error too (1.70 over the loaded grains).
    for test in ["biaxial", "oedometric"] {
        let r = measured(
            &s,
            &format!("{test}: CDM per-grain mean stress from pixels, Pearson r"),
        );
        assert!(r > 0.95, "{test}: grain p r {r}");
    }
    let ranks = measured(
        &s,
        "biaxial: grains' p, error of the highest-spread quarter over the lowest's",
    );
    assert!(ranks > 1.3, "grain spread quarter ratio {ranks}");
    // The strong and weak force networks from pixels against the truth's (measured 0.030 /
    // 0.035 for the strong share of p and 0.025 / 0.029 for the weak q / p on these scenes).
    for test in ["biaxial", "oedometric"] {
        for (what, limit) in [
            ("strong network's share of p", 0.05),
            ("weak network's q / p", 0.05),
        ] {
            let d = measured(
                &s,
                &format!(
                    "{test}: CDM {what} from pixels, largest difference from the truth's over the states"
                ),
            );
            assert!(d < limit, "{test}: {what} off by {d}");
        }
    }
    // only this section ran, so the page is the partial one beside the doc
    assert_eq!(summary.doc, dir.path().join("VALIDATION.partial.md"));
    let page = std::fs::read_to_string(&summary.doc).unwrap();
    for figure in [
        "pixels_biaxial_pearson.png",
        "pixels_oedometric_stress.png",
        "pixels_oedometric_equilibrium_cdf.png",
        "pixels_oedometric_chains_cdm.png",
        "pixels_oedometric_grain_stress_cdm.png",
        "pixels_oedometric_grain_stress_truth.png",
        "pixels_spread_error.png",
        "pixels_biaxial_force_networks.png",
    ] {
        assert!(
            page.contains(&format!("figures/{figure}")),
            "{figure} not linked"
        );
        assert_picture(&dir.path().join("figures").join(figure));
    }
    // The contacts table carries the CDM spread and both methods' unbalance of every contact.
    let contacts: Vec<grainforce::io::tables::ContactRow> = grainforce::io::tables::read_csv(
        &dir.path().join("work/scratch/pixels/biaxial/contacts.csv"),
    )
    .unwrap();
    assert!(
        contacts.iter().all(|c| c.fn_spread_n.is_some()
            && c.ft_spread_n.is_some()
            && c.equilibrium_cem.is_some_and(f64::is_finite)
            && c.equilibrium_cdm.is_some_and(f64::is_finite)),
        "a contact without its spread or unbalance"
    );
    // The default overlap start says per state how far it trusted the measured overlaps, and
    // the k_n they imply (the scene's MD has 5e7 N/m).
    let states: Vec<grainforce::report::states::StateRow> = grainforce::io::tables::read_csv(
        &dir.path().join("work/scratch/pixels/biaxial/states.csv"),
    )
    .unwrap();
    for st in &states {
        let beta = st.cdm_overlap_beta.expect("the overlap start's beta");
        assert!(beta > 0.0 && beta <= 1.0, "state {}: beta {beta}", st.state);
        let kn = st.cdm_overlap_kn_n_m.expect("the overlap start's k_n");
        assert!((kn / 5e7 - 1.0).abs() < 0.2, "state {}: k_n {kn}", st.state);
    }
}
