//! The report's CEM section (`grainforce validate --only cem`) on the quick scenes (200 grains,
//! 0.5 % strain), made afresh in a temporary folder: its required checks hold, its headline
//! numbers are the paper's trends (r_n from overlaps about 1, r_t falling as the strain window
//! widens, the memory raising r_t, CEM failing at the experiments' displacement noise), and
//! its five charts are written.

use grainforce::validate::{Context, SECTIONS, Section, ValidationConfig};
use std::path::Path;

fn cem_section(work: &Path) -> Section {
    let config = ValidationConfig::load(Path::new("config/validation.toml")).unwrap();
    let ctx = Context {
        quick: true,
        profile: config.quick.redirected(work),
    };
    let (_, section) = SECTIONS
        .iter()
        .find(|s| s.0 == "cem")
        .expect("a cem section");
    section(&ctx).unwrap()
}

fn measured(s: &Section, what: &str) -> f64 {
    s.measured(what)
        .unwrap_or_else(|| panic!("no check `{what}`: {:?}", s.checks))
}

#[test]
fn the_cem_section_reproduces_the_trends_and_writes_its_charts() {
    let dir = tempfile::tempdir().unwrap();
    let s = cem_section(dir.path());
    for c in s.checks.iter().filter(|c| c.required) {
        assert!(c.met(), "{}: {} vs {:?}", c.what, c.measured, c.limit);
    }
    let r_n = measured(
        &s,
        "kappa 1000: CEM with overlaps, r_n mean over the states",
    );
    assert!(r_n > 0.9999, "{r_n}");
    // Where CEM with overlaps falls short of the truth, the MD was moving there (its damping).
    for k in [1000, 10000] {
        let link = measured(
            &s,
            &format!(
                "kappa {k}: CEM with overlaps, Pearson r over the states of log(1 - r_n) and \
                 log(MD unbalance) (the shortfall is the MD's damping)"
            ),
        );
        assert!(link > 0.9, "kappa {k}: {link}");
    }
    let one = measured(
        &s,
        "kappa 1000: CEM r_t, window 1x, end of loading (measured minus a margin)",
    );
    assert!((0.6..0.9).contains(&one), "{one}");
    let gain = measured(&s, "kappa 1000: r_t end of loading, true memory minus none");
    assert!(gain > 0.1, "{gain}");
    let noisy = measured(
        &s,
        "kappa 1000: CEM incremental f_n, experiments' 0.05 px noise, r_n end",
    );
    assert!(
        noisy < 0.9,
        "CEM should fail at the experiments' noise: {noisy}"
    );
    for png in [
        "cem_windows.png",
        "cem_memory.png",
        "cem_kappa.png",
        "cem_noise.png",
        "cem_kt.png",
    ] {
        let path = dir.path().join("figures").join(png);
        let bytes = std::fs::metadata(&path).map(|m| m.len()).unwrap_or(0);
        assert!(bytes > 10_000, "{}: {bytes} bytes", path.display());
        assert!(s.markdown.contains(png), "{png} not linked");
    }
    assert!(!s.markdown.contains("NaN"), "{}", s.markdown);
}
