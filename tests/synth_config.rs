//! Bad synth TOML fails with a message naming the key, through the library and the CLI.

use grainforce::synth::config::SynthConfig;

const GOOD: &str = r#"
seed = 1
[packing]
classes = [{ diameter_m = 0.01, count = 20 }, { diameter_m = 0.014, count = 10 }]
[isotropic]
kappa = 1000.0
[camera]
width_px = 400
"#;

fn error_of(text: &str) -> String {
    SynthConfig::parse(text, "bad.toml")
        .unwrap_err()
        .to_string()
}

#[test]
fn a_good_config_resolves_the_2d_pressure_and_the_masses() {
    let c = SynthConfig::parse(GOOD, "good.toml").unwrap();
    assert!((c.pressure_2d - 5e4).abs() < 1e-9);
    assert!((c.to_pa(c.pressure_2d) - 5e4 / 0.06).abs() < 1e-6);
    let d = c.disks();
    assert_eq!(d.len(), 30);
    let m = 700.0 * std::f64::consts::PI * 0.005f64.powi(2) * 0.06;
    assert!((d[0].mass - m).abs() < 1e-15);
    assert!((d[29].radius - 0.007).abs() < 1e-15);
}

#[test]
fn the_default_packing_is_the_papers() {
    let c = SynthConfig::parse(
        "seed = 1\n[isotropic]\nkappa = 100.0\n[camera]\nwidth_px = 100\n",
        "x",
    )
    .unwrap();
    let d = c.disks();
    assert_eq!(d.len(), 1852);
    assert_eq!(
        d.iter()
            .filter(|d| (d.radius - 0.004).abs() < 1e-12)
            .count(),
        797
    );
    assert_eq!(
        d.iter()
            .filter(|d| (d.radius - 0.010).abs() < 1e-12)
            .count(),
        224
    );
}

#[test]
fn a_diameter_deviation_scatters_each_rods_diameter_about_its_class() {
    let scattered = GOOD
        .replace("count = 20 }", "count = 2000, diameter_sd_m = 5e-5 }")
        .replace("count = 10 }", "count = 10, diameter_sd_m = 0.0 }");
    let d = SynthConfig::parse(&scattered, "x").unwrap().disks();
    let first: Vec<f64> = d[..2000].iter().map(|d| 2.0 * d.radius).collect();
    let mean = first.iter().sum::<f64>() / 2000.0;
    let sd = (first.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / 1999.0).sqrt();
    // 2000 draws: the mean within 4 standard errors, the deviation within 10 %
    assert!(
        (mean - 0.01).abs() < 4.0 * 5e-5 / 2000f64.sqrt(),
        "mean {mean}"
    );
    assert!((sd / 5e-5 - 1.0).abs() < 0.1, "sd {sd}");
    assert!(first.iter().all(|x| (x - 0.01).abs() <= 3.0 * 5e-5 + 1e-15));
    let m = |r: f64| 700.0 * std::f64::consts::PI * r * r * 0.06;
    assert!(d.iter().all(|d| (d.mass - m(d.radius)).abs() < 1e-15));
    // a class without deviation keeps its diameter, and so do the draws of the others
    assert!(d[2000..].iter().all(|d| d.radius == 0.007));
    let again = SynthConfig::parse(&scattered, "x").unwrap().disks();
    assert_eq!(d, again, "the scatter is not fixed by the seed");
    let e = error_of(&GOOD.replace("count = 10 }", "count = 10, diameter_sd_m = 0.002 }"));
    assert!(e.contains("packing.classes[1].diameter_sd_m"), "{e}");
    let e = error_of(&GOOD.replace("count = 10 }", "count = 10, diameter_sd_m = -1e-5 }"));
    assert!(e.contains("packing.classes[1].diameter_sd_m"), "{e}");
}

#[test]
fn an_unknown_key_is_named() {
    let e = error_of(&GOOD.replace("kappa = 1000.0", "kappa = 1000.0\nkapa = 3.0"));
    assert!(e.contains("bad.toml") && e.contains("kapa"), "{e}");
}

#[test]
fn a_negative_count_is_named() {
    let e = error_of(&GOOD.replace("count = 10", "count = -10"));
    assert!(e.contains("packing.classes[1].count"), "{e}");
}

#[test]
fn a_missing_field_is_named() {
    let e = error_of(&GOOD.replace("kappa = 1000.0", "inertial_number = 1e-3"));
    assert!(e.contains("kappa"), "{e}");
    let e = error_of(&GOOD.replace("count = 20 }", "}"));
    assert!(e.contains("count"), "{e}");
}

#[test]
fn out_of_range_values_are_named() {
    let e = error_of(&GOOD.replace("kappa = 1000.0", "kappa = -5.0"));
    assert!(e.contains("isotropic.kappa"), "{e}");
    let e = error_of(&format!("{GOOD}pixel_size_m = 1e-4\n"));
    assert!(e.contains("camera"), "{e}");
    let both = format!(
        "{GOOD}[biaxial]\ntotal_strain = 0.01\n[oedometric]\ncycles = 1\npeak_pressure_n_per_m = 1e5\n"
    );
    assert!(error_of(&both).contains("biaxial"));
    // the [render] table's ranges are checked too (they were not before 2026-12-21)
    let e = error_of(&format!("{GOOD}[render]\nsupersample = 2\n"));
    assert!(e.contains("render.supersample"), "{e}");
    let e = error_of(&format!("{GOOD}[render]\nvignetting = 1.5\n"));
    assert!(e.contains("render.vignetting"), "{e}");
}

#[test]
fn the_cli_exits_non_zero_and_names_the_key() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("bad.toml");
    std::fs::write(&path, GOOD.replace("count = 10", "count = -10")).unwrap();
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_grainforce"))
        .args(["synth", path.to_str().unwrap(), "--out"])
        .arg(dir.path().join("out"))
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("packing.classes[1].count") && err.contains("bad.toml"),
        "{err}"
    );
}

#[test]
fn the_shipped_configs_are_valid() {
    for name in [
        "synth_sample",
        "synth_kappa100",
        "synth_kappa1000",
        "synth_kappa10000",
    ] {
        let path =
            std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join(format!("config/{name}.toml"));
        let c = SynthConfig::load(&path).unwrap_or_else(|e| panic!("{e}"));
        assert!(c.pressure_2d > 0.0);
    }
}
