//! The quick `track` section of the validation report: it runs within its budget, meets its
//! required checks (detection and tracking figures of issue 3, no trusted-but-wrong grain in
//! the failure scans), reports every headline number, and writes its four charts.

use grainforce::validate::{Profile, Section, ValidateOptions, ValidationConfig, run};
use std::collections::BTreeMap;

#[test]
fn quick_track_section_meets_its_checks_and_writes_its_charts() {
    let dir = tempfile::tempdir().unwrap();
    let profile = Profile {
        doc: dir.path().join("VALIDATION.md"),
        figures: dir.path().join("figures"),
        work: dir.path().join("work"),
        scenes: BTreeMap::new(),
    };
    let config = ValidationConfig {
        full: profile.clone(),
        quick: profile,
    };
    let opts = ValidateOptions {
        quick: true,
        only: vec!["track".into()],
        ..ValidateOptions::default()
    };
    let summary = run(&config, &opts).unwrap();
    assert!(summary.failed_sections.is_empty(), "{summary:?}");
    assert!(summary.failed_required.is_empty(), "{summary:?}");
    let text = std::fs::read_to_string(dir.path().join("work/sections/track.toml")).unwrap();
    let section: Section = toml::from_str(&text).unwrap();
    for c in &section.checks {
        eprintln!("{}: {} ({:?})", c.what, c.measured, c.limit);
    }
    let measured = |what: &str| {
        section
            .checks
            .iter()
            .find(|c| c.what.contains(what))
            .unwrap_or_else(|| panic!("no check `{what}`"))
            .measured
    };
    assert!(measured("detection: centre error RMS") <= 0.05);
    assert!(measured("R = 80 px: displacement std") <= 0.003);
    assert!(measured("R = 160 px: rotation std") <= 1e-4);
    assert_eq!(
        measured("trusted (ok or rescued) but more than 0.5 px wrong"),
        0.0
    );
    for png in [
        "track_sweep.png",
        "track_fail_noise.png",
        "track_fail_blur.png",
        "track_fail_rotation.png",
    ] {
        let len = std::fs::metadata(dir.path().join("figures").join(png))
            .map(|m| m.len())
            .unwrap_or(0);
        assert!(len > 1000, "{png}: {len} bytes");
    }
    assert!(
        dir.path()
            .join("work/scratch/track/track_sweep.csv")
            .exists()
    );
}
