//! The README's main command on the shipped sample: `grainforce run config/sample.toml`
//! produces every table, plot and the index page, and `grainforce score` scores it.

use std::path::Path;
use std::process::Command;

use crate::pipeline_support::{cdm_score, mean, score};

const BIN: &str = env!("CARGO_BIN_EXE_grainforce");

fn rows(path: &Path) -> usize {
    csv::Reader::from_path(path).unwrap().records().count()
}

#[test]
fn sample_run_writes_every_table_and_plot() {
    let out = tempfile::tempdir().unwrap();
    let run = Command::new(BIN)
        .args(["run", "config/sample.toml", "--quiet", "--out"])
        .arg(out.path())
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&run.stdout);
    assert!(
        run.status.success(),
        "{stdout}{}",
        String::from_utf8_lossy(&run.stderr)
    );
    assert!(stdout.contains("1 finished, 0 failed"), "{stdout}");
    let dir = out.path().join("sample");
    for f in [
        "grains.csv",
        "detection.csv",
        "contacts.csv",
        "fabric.csv",
        "grain_stress.csv",
        "states.csv",
        "config.toml",
        "index.md",
    ] {
        assert!(dir.join(f).is_file(), "{f} missing");
    }
    assert_eq!(rows(&dir.join("states.csv")), 6);
    // every grain of the sample's first picture rests on a refined, fully visible rim
    let detection = std::fs::read_to_string(dir.join("detection.csv")).unwrap();
    let mut table = csv::Reader::from_reader(detection.as_bytes());
    let trusted = table.headers().unwrap().iter().position(|c| c == "trusted");
    let trusted = trusted.expect("detection.csv has a trusted column");
    let untrusted = table
        .records()
        .filter(|r| &r.as_ref().unwrap()[trusted] != "true");
    assert_eq!(untrusted.count(), 0, "{detection}");
    let index = std::fs::read_to_string(dir.join("index.md")).unwrap();
    assert!(
        index.contains("in the first picture | 0 (see detection.csv) |"),
        "{index}"
    );
    // index.md counts the centres uncertain by over 0.1 px, by fit or by spread (the sample
    // config averages over its 6 pictures): a few of the boxed-in small grains
    let mut table = csv::Reader::from_reader(detection.as_bytes());
    let h = table.headers().unwrap().clone();
    let col = |name: &str| h.iter().position(|c| c == name).unwrap();
    let (sigma, spread) = (col("centre_sigma_px"), col("rim_spread_px"));
    let over = |r: &csv::StringRecord, k: usize| r[k].parse::<f64>().is_ok_and(|x| x > 0.1);
    let uncertain = table
        .records()
        .map(Result::unwrap)
        .filter(|r| over(r, sigma) || over(r, spread))
        .count();
    assert!(
        (1..20).contains(&uncertain),
        "{uncertain} uncertain centres"
    );
    assert!(
        index.contains(&format!(
            "(`centre_sigma_px`, `rim_spread_px`) | {uncertain} (named in run.log) |"
        )),
        "{index}"
    );
    // and the sparse rims (fitted on under a quarter of their unblocked rays; none on the
    // sample's PNG when this was written)
    let mut table = csv::Reader::from_reader(detection.as_bytes());
    let h = table.headers().unwrap().clone();
    let col = |name: &str| h.iter().position(|c| c == name).unwrap();
    let (points, rays) = (col("edge_points"), col("rim_rays"));
    let count = |r: &csv::StringRecord, k: usize| r[k].parse::<usize>().unwrap();
    let sparse = table
        .records()
        .map(Result::unwrap)
        .filter(|r| grainforce::detect::sparse_rim(count(r, points), count(r, rays)))
        .count();
    assert!(sparse <= 5, "{sparse} sparse rims");
    let mut table = csv::Reader::from_reader(detection.as_bytes());
    let at = table.headers().unwrap().iter().position(|c| c == "flagged");
    let at = at.expect("detection.csv has a flagged column");
    let flagged = table
        .records()
        .filter(|r| &r.as_ref().unwrap()[at] == "true")
        .count();
    assert!(
        flagged >= uncertain,
        "{flagged} flagged, {uncertain} uncertain"
    );
    assert!(
        index.contains(&format!("by `contacts.flagged_margin_px`) | {flagged} |")),
        "{index}"
    );
    assert!(
        index.contains(&format!(
            "may be a wrong circle) | {sparse} (named in run.log) |"
        )),
        "{index}"
    );
    assert_eq!(detection.lines().count(), 201);
    let grains = rows(&dir.join("grains.csv"));
    assert!(
        grains.is_multiple_of(6) && grains >= 6 * 150,
        "{grains} grain rows"
    );
    // Every state's CDM converged: its forces balance every grain, so no contact is marked;
    // CEM from the pictures' increments does not balance them (the paper's Section 4.2).
    let mut rdr = csv::Reader::from_path(dir.join("contacts.csv")).unwrap();
    let h = rdr.headers().unwrap().clone();
    let col = |name: &str| h.iter().position(|x| x == name).unwrap();
    let (cem_eq, cdm_eq) = (col("equilibrium_cem"), col("equilibrium_cdm"));
    let (mut cem, mut cdm): (Vec<f64>, Vec<f64>) = rdr
        .records()
        .map(|r| {
            let r = r.unwrap();
            (
                r[cem_eq].parse::<f64>().unwrap(),
                r[cdm_eq].parse::<f64>().unwrap(),
            )
        })
        .unzip();
    cem.sort_by(f64::total_cmp);
    cdm.sort_by(f64::total_cmp);
    let (cdm_max, cem_median) = (cdm[cdm.len() - 1], cem[cem.len() / 2]);
    assert!(
        cdm_max <= 1e-3 && cem_median >= 100.0 * cdm_max,
        "CDM max {cdm_max}, CEM median {cem_median}"
    );
    let index = std::fs::read_to_string(dir.join("index.md")).unwrap();
    for plot in [
        "force_chains_cem_state0000.png",
        "force_chains_cdm_state0005.png",
        "displacements_state0005.png",
        "stress_evolution.png",
        "equilibrium_cdf.png",
        "pearson.png",
        "anisotropy.png",
        "rose_cdm_state0005.png",
        "force_distribution.png",
        "force_networks.png",
        "grain_stress_cdm_state0005.png",
        "grain_stress_cem_state0000.png",
    ] {
        let p = dir.join("plots").join(plot);
        assert!(p.is_file(), "{plot} missing");
        assert!(image::open(&p).is_ok(), "{plot} is not a picture");
        assert!(index.contains(plot), "index.md does not show {plot}");
    }

    score(&dir, Path::new("sample_images/truth"));
    assert_eq!(rows(&dir.join("score.csv")), 12);
    // The sample's CDM (the default start, measured overlaps shrunk by their noise) against the
    // truth: r_fn 0.977 over the states when this was written; the compatible start gives 0.876
    // and the paper's zero start 0.81 here.
    let r = cdm_score(&dir.join("score.csv"), "r_fn");
    assert!(r.len() == 6 && mean(&r) >= 0.93, "CDM r_fn {r:?}");
    fabric_follows_the_loading(&dir);
    force_networks_are_bimodal(&dir);
    grain_stresses_add_up_and_follow_the_truth(&dir);
}

/// `grain_stress.csv`: a row per grain and state; at every state the grains' CDM stresses,
/// weighted by their areas, add up to the Weber stress of `states.csv` (phi x the
/// area-weighted mean p is the box's p); against the truth (score.csv) each grain's p has
/// Pearson r of at least 0.95 (0.985-0.989 when this was written) and a mean error under
/// 0.15 of the mean true p (0.079-0.097).
fn grain_stresses_add_up_and_follow_the_truth(dir: &Path) {
    let read = |file: &str| {
        let mut rdr = csv::Reader::from_path(dir.join(file)).unwrap();
        let h = rdr.headers().unwrap().clone();
        let rows: Vec<csv::StringRecord> = rdr.records().map(|r| r.unwrap()).collect();
        (h, rows)
    };
    let num = |h: &csv::StringRecord, r: &csv::StringRecord, name: &str| {
        let k = h.iter().position(|x| x == name).unwrap();
        r[k].parse::<f64>().unwrap()
    };
    let (hs, stresses) = read("grain_stress.csv");
    let (hg, grains) = read("grains.csv");
    let (hst, states) = read("states.csv");
    assert_eq!(stresses.len(), grains.len());
    for (k, st) in states.iter().enumerate() {
        let (mut weighted, mut area) = (0.0, 0.0);
        for (s, g) in stresses.iter().zip(&grains) {
            assert_eq!((&s[0], &s[1]), (&g[0], &g[2]), "rows in grains.csv's order");
            if num(&hs, s, "state") as usize == k {
                let r2 = num(&hg, g, "radius_m").powi(2);
                weighted += r2 * num(&hs, s, "p_cdm_pa");
                area += r2;
            }
        }
        let p = num(&hst, st, "phi") * weighted / area;
        let weber = 0.5 * (num(&hst, st, "sigma_xx_cdm_pa") + num(&hst, st, "sigma_yy_cdm_pa"));
        assert!(
            (p - weber).abs() < 1e-9 * weber,
            "state {k}: {p} against {weber}"
        );
    }
    let r = cdm_score(&dir.join("score.csv"), "grain_p_r");
    assert!(
        r.len() == 6 && r.iter().all(|r| r.parse::<f64>().unwrap() >= 0.95),
        "{r:?}"
    );
    let e = cdm_score(&dir.join("score.csv"), "grain_p_error");
    assert!(e.iter().all(|e| e.parse::<f64>().unwrap() < 0.15), "{e:?}");
}

/// `fabric.csv`'s strong and weak networks of CDM (Radjai et al. 1998): at every state the
/// strong network is 35-50 % of the contacts (0.42-0.47 when this was written) and carries
/// 65-85 % of p (0.73-0.80), the weak network adds next to nothing to q / p (-0.06 to -0.03)
/// and its contacts lean across the strong one's (a_c weak along the strong -0.32 to -0.16);
/// at the last state the strong network's contacts point up (91 degrees).
fn force_networks_are_bimodal(dir: &Path) {
    let mut rdr = csv::Reader::from_path(dir.join("fabric.csv")).unwrap();
    let h = rdr.headers().unwrap().clone();
    let col = |name: &str| h.iter().position(|x| x == name).unwrap();
    let cdm: Vec<csv::StringRecord> = rdr
        .records()
        .map(|r| r.unwrap())
        .filter(|r| &r[col("method")] == "cdm")
        .collect();
    assert_eq!(cdm.len(), 6);
    let num = |r: &csv::StringRecord, name: &str| r[col(name)].parse::<f64>().unwrap();
    for r in &cdm {
        let share = num(r, "strong_contacts");
        assert!((0.35..0.5).contains(&share), "strong share {share}: {r:?}");
        let p = num(r, "strong_p_share");
        assert!((0.65..0.85).contains(&p), "strong share of p {p}: {r:?}");
        assert!(num(r, "weak_q_over_p").abs() < 0.1, "{r:?}");
        let turn = 2.0 * (num(r, "a_c_weak_deg") - num(r, "a_c_strong_deg")).to_radians();
        assert!(num(r, "a_c_weak") * turn.cos() < 0.0, "{r:?}");
    }
    assert!((num(&cdm[5], "a_c_strong_deg") - 90.0).abs() < 20.0);
    // against the truth (score.csv): the strong share of p within 0.05 (0.001-0.023 when
    // this was written), the weak q / p within 0.05 (0.002-0.027)
    for column in ["strong_p_error", "weak_q_error"] {
        let errors = cdm_score(&dir.join("score.csv"), column);
        assert!(
            errors.len() == 6 && errors.iter().all(|e| e.parse::<f64>().unwrap() < 0.05),
            "CDM {column} {errors:?}"
        );
    }
}

/// `fabric.csv`: a network row and a row per method for each of the 6 states. The sample is
/// loaded vertically: CDM's a_n grows with the strain (0.113 -> 0.266 when this was written),
/// points up (90 degrees at the last state), and stays within 0.06 of the truth's (0.007-0.033;
/// CEM from the increments 0.093-0.110), and the anisotropies give the Weber stress's q / p to
/// within 0.02 (0.003-0.016; equal branch lengths assumed).
fn fabric_follows_the_loading(dir: &Path) {
    let mut rdr = csv::Reader::from_path(dir.join("fabric.csv")).unwrap();
    let h = rdr.headers().unwrap().clone();
    let col = |name: &str| h.iter().position(|x| x == name).unwrap();
    let (method, a_n, a_n_deg) = (col("method"), col("a_n"), col("a_n_deg"));
    let (weber, fabric) = (col("q_over_p_weber"), col("q_over_p_fabric"));
    let records: Vec<csv::StringRecord> = rdr.records().map(|r| r.unwrap()).collect();
    assert_eq!(records.len(), 18);
    let cdm: Vec<&csv::StringRecord> = records.iter().filter(|r| &r[method] == "cdm").collect();
    let num = |r: &csv::StringRecord, k: usize| r[k].parse::<f64>().unwrap();
    assert_eq!(cdm.len(), 6);
    let (first, last) = (num(cdm[0], a_n), num(cdm[5], a_n));
    assert!(last > first + 0.1, "CDM a_n {first} -> {last}");
    assert!((num(cdm[5], a_n_deg) - 90.0).abs() < 10.0);
    for r in &cdm {
        assert!((num(r, weber) - num(r, fabric)).abs() < 0.02, "{r:?}");
    }
    let errors = cdm_score(&dir.join("score.csv"), "a_n_error");
    assert!(
        errors.iter().all(|e| e.parse::<f64>().unwrap() < 0.06),
        "CDM a_n error {errors:?}"
    );
}
