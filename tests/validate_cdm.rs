//! The report's CDM section on the quick scenes (200 grains, made once under
//! out/validation/quick/scenes and reused): its required checks hold, its headline numbers are
//! where grainforce stands, and every figure it links is written.

use grainforce::validate::{Context, SECTIONS, ValidationConfig};
use std::path::Path;

fn measured(s: &grainforce::validate::Section, what: &str) -> f64 {
    s.measured(what)
        .unwrap_or_else(|| panic!("no check `{what}`: {:?}", s.checks))
}

#[test]
fn cdm_section_on_the_quick_scenes() {
    let config = ValidationConfig::load(Path::new("config/validation.toml")).unwrap();
    let out = tempfile::tempdir().unwrap();
    let mut profile = config.quick.clone();
    profile.doc = out.path().join("VALIDATION.md");
    profile.figures = out.path().join("figures");
    let ctx = Context {
        quick: true,
        profile,
    };
    let (_, section) = SECTIONS.iter().find(|s| s.0 == "cdm").expect("registered");
    let s = section(&ctx).unwrap();

    let failed: Vec<&str> = s
        .checks
        .iter()
        .filter(|c| c.required && !c.met())
        .map(|c| c.what.as_str())
        .collect();
    assert!(failed.is_empty(), "required checks failed: {failed:?}");

    // The default start reads the measured overlaps: on soft and medium packings, with gaps
    // off by the rendered pictures' error, it beats the compatible forces it shrinks toward.
    for k in ["100", "1000"] {
        let overlaps = measured(
            &s,
            &format!(
                "kappa {k}: overlap start (the default), gaps off by the rendered pictures' error, mean normalised fn error"
            ),
        );
        let compatible = measured(
            &s,
            &format!(
                "kappa {k}: compatible start, isotropic state, mean normalised fn error (standard solver's)"
            ),
        );
        assert!(
            overlaps < 0.8 * compatible,
            "kappa {k}: {overlaps} {compatible}"
        );
    }
    // Headline numbers: the zero start correlates better with stiffer packings (paper Fig. 4a),
    // fixing one part at the truth recovers the other (Fig. 5b), and the added contacts of
    // a 10 % over-detected network carry weak forces (Fig. 8).
    let rn = |k: &str| measured(&s, &format!("kappa {k}: zero start, isotropic state, r_n"));
    assert!(rn("100") < rn("1000") && rn("1000") < rn("10000"));
    // The associated flow rule reaches a balanced static solution from zero at every kappa.
    for k in ["100", "1000", "10000"] {
        let eq = format!(
            "kappa {k}: zero start, associated flow, isotropic state, mean distance from equilibrium"
        );
        assert!(measured(&s, &eq) <= 1e-4, "{eq}");
    }
    // Over the strain series the associated law converges at least as often as the Coulomb
    // law, and on the stiffest packing more often: there Gauss-Seidel with the Coulomb law
    // stalls in sliding mechanisms on states that have a static solution.
    let converged = |k: &str, what: &str| {
        measured(
            &s,
            &format!("kappa {k}: strain series, fraction of states converged from zero{what}"),
        )
    };
    for k in ["100", "1000", "10000"] {
        assert!(
            converged(k, ", associated flow") >= converged(k, ""),
            "kappa {k}"
        );
    }
    assert!(converged("10000", ", associated flow") > converged("10000", ""));
    assert!(measured(&s, "kappa 1000: fn fixed at the truth, mean r_t") > 0.99);
    assert!(measured(&s, "kappa 1000: ft fixed at the truth, mean r_n") > 0.99);
    for k in ["100", "1000", "10000"] {
        let weak =
            format!("kappa {k}: +10 % contacts, fraction of added contacts carrying fn < <fn>");
        assert!(measured(&s, &weak) > 0.5);
    }

    // Every figure the markdown links exists and is a PNG.
    let links: Vec<&str> = s
        .markdown
        .split("](")
        .skip(1)
        .map(|t| t.split(')').next().unwrap())
        .collect();
    assert_eq!(links.len(), 7);
    for l in links {
        let png = std::fs::read(out.path().join(l)).unwrap();
        assert_eq!(&png[1..4], b"PNG", "{l}");
    }
    assert!(!s.markdown.contains("NaN"), "a number is missing");
}
