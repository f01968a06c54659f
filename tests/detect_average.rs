//! Detection averaged over a sequence (`[detection] average_pictures`) on the shipped sample's
//! pictures: every state of a grain moves by one correction (the tracked displacements are
//! kept), the radii become one per grain, and a re-run reuses the refits it finished.

use std::collections::HashMap;
use std::path::Path;
use std::process::Command;

const BIN: &str = env!("CARGO_BIN_EXE_grainforce");

fn campaign(dir: &Path, average: usize) -> std::path::PathBuf {
    let text = format!(
        "[defaults]\npixel_size_m = 1.6e-4\nkn_guess_n_m = 5e7\nmethods = [\"cem\"]\n\
         [defaults.detection]\naverage_pictures = {average}\n\
         [[experiment]]\nname = \"s\"\nfolder = \"{}\"\n",
        std::fs::canonicalize("sample_images").unwrap().display()
    );
    let path = dir.join(format!("a{average}.toml"));
    std::fs::write(&path, text).unwrap();
    path
}

fn run(config: &Path, out: &Path) -> String {
    let r = Command::new(BIN)
        .args(["run", "--quiet", "--out"])
        .arg(out)
        .arg(config)
        .output()
        .unwrap();
    assert!(r.status.success(), "{}", String::from_utf8_lossy(&r.stderr));
    std::fs::read_to_string(out.join("s/grains.csv")).unwrap()
}

/// (state, grain) -> (x_px, y_px, radius_px, status).
fn rows(text: &str) -> HashMap<(usize, usize), (f64, f64, f64, String)> {
    let mut r = csv::Reader::from_reader(text.as_bytes());
    let h = r.headers().unwrap().clone();
    let col = |name: &str| h.iter().position(|c| c == name).unwrap();
    let (s, g, x, y, rad, st) = (
        col("state"),
        col("grain"),
        col("x_px"),
        col("y_px"),
        col("radius_px"),
        col("status"),
    );
    r.records()
        .map(|rec| {
            let rec = rec.unwrap();
            let f = |i: usize| rec[i].parse::<f64>().unwrap();
            (
                (rec[s].parse().unwrap(), rec[g].parse().unwrap()),
                (f(x), f(y), f(rad), rec[st].to_string()),
            )
        })
        .collect()
}

#[test]
fn each_grain_moves_by_one_correction_in_every_state_and_a_rerun_reuses_the_refits() {
    let dir = tempfile::tempdir().unwrap();
    let plain = rows(&run(&campaign(dir.path(), 1), &dir.path().join("plain")));
    let out = dir.path().join("averaged");
    let config = campaign(dir.path(), 3);
    let text = run(&config, &out);
    let averaged = rows(&text);
    assert_eq!(plain.len(), averaged.len());
    let mut per_grain: HashMap<usize, (f64, f64, f64)> = HashMap::new();
    let mut moved = 0;
    for (&(state, grain), p) in &plain {
        let a = &averaged[&(state, grain)];
        assert_eq!(p.3, a.3, "the status is tracking's");
        if p.3 == "lost" {
            continue;
        }
        let d = (a.0 - p.0, a.1 - p.1, a.2);
        let first = *per_grain.entry(grain).or_insert(d);
        assert!(
            (d.0 - first.0).abs() < 1e-9 && (d.1 - first.1).abs() < 1e-9 && d.2 == first.2,
            "grain {grain}, state {state}: {d:?} against {first:?}"
        );
        assert!(
            d.0.hypot(d.1) < 0.5,
            "a correction is a detection error, not a move"
        );
        moved += usize::from(d.0 != 0.0 || d.1 != 0.0);
    }
    assert!(moved > 0, "the refits moved the grains");
    spread_ranks_the_error(&dir.path().join("plain/s"), &out.join("s"));
    // a re-run with everything finished writes the same table
    assert_eq!(run(&config, &out), text);
    let log = std::fs::read_to_string(out.join("s/run.log")).unwrap();
    assert!(log.contains("resuming"), "{log}");
    // ... from the refits it finished, not new ones: a refit moved by 0.3 px in the ledger
    // moves its grain by 0.3 w / W px in every state, w its weight and W the sum of the
    // weights of the pictures its mean rests on (the first and those with a refit)
    let rims = out.join("s/resume/rims");
    let weights = weights_per_grain(&rims, &out.join("s/detection.csv"));
    let shifted = shift_last_refits(&rims, 0.3);
    let again = rows(&run(&config, &out));
    for (&(state, grain), a) in &averaged {
        if a.3 == "lost" {
            continue;
        }
        let expected = if shifted.contains(&grain) {
            let (all, last) = weights[&grain];
            0.3 * last / all
        } else {
            0.0
        };
        let dx = again[&(state, grain)].0 - a.0;
        assert!(
            (dx - expected).abs() < 1e-6,
            "grain {grain}, state {state}: moved {dx}"
        );
    }
    assert!(!shifted.is_empty());
}

/// detection.csv's averaging columns: empty without averaging; with it, every grain's count
/// of pictures and, from two on, the spread of its fits, which ranks the averaged centres'
/// error against the truth (measured: the highest-spread quarter errs 4.2x as much as the
/// lowest, 0.094 against 0.0225 px RMS).
fn spread_ranks_the_error(plain: &Path, averaged: &Path) {
    let table = |dir: &Path, file: &str| {
        let text = std::fs::read_to_string(dir.join(file)).unwrap();
        let mut r = csv::Reader::from_reader(text.as_bytes());
        let h = r.headers().unwrap().clone();
        let rows: Vec<HashMap<String, String>> = r
            .records()
            .map(|rec| {
                let rec = rec.unwrap();
                h.iter()
                    .zip(rec.iter())
                    .map(|(k, v)| (k.into(), v.into()))
                    .collect()
            })
            .collect();
        rows
    };
    let plain_log = std::fs::read_to_string(plain.join("run.log")).unwrap();
    let uncertain = named_in(&plain_log, "`centre_sigma_px`): ");
    for row in table(plain, "detection.csv") {
        assert!(row["averaged_pictures"].is_empty() && row["rim_spread_px"].is_empty());
        // every refined rim has its fit's centre uncertainty, and run.log names those over
        // 0.1 px
        let sigma: f64 = row["centre_sigma_px"].parse().unwrap();
        assert_eq!(row["rim"], "refined");
        assert_eq!(
            uncertain.contains(&row["grain"]),
            sigma > 0.1,
            "{row:?}: {uncertain:?}"
        );
    }
    assert!(
        !uncertain.is_empty(),
        "the sample's boxed small grains are named"
    );
    let truth: Vec<(f64, f64)> = table(Path::new("sample_images/truth"), "grains.csv")
        .iter()
        .filter(|r| r["state"] == "0")
        .map(|r| (r["x_px"].parse().unwrap(), r["y_px"].parse().unwrap()))
        .collect();
    let centres: HashMap<String, (f64, f64)> = table(averaged, "grains.csv")
        .iter()
        .filter(|r| r["state"] == "0")
        .map(|r| {
            let x = (r["x_px"].parse().unwrap(), r["y_px"].parse().unwrap());
            (r["grain"].clone(), x)
        })
        .collect();
    averaging_beats_one_picture(&table(plain, "grains.csv"), &centres, &truth);
    let log = std::fs::read_to_string(averaged.join("run.log")).unwrap();
    let named = named_in(&log, "`rim_spread_px`): ");
    let mut scored: Vec<(f64, f64)> = Vec::new();
    for row in table(averaged, "detection.csv") {
        let pictures: usize = row["averaged_pictures"].parse().unwrap();
        assert!((1..=3).contains(&pictures), "{row:?}");
        assert_eq!(row["rim_spread_px"].is_empty(), pictures < 2, "{row:?}");
        let Ok(spread) = row["rim_spread_px"].parse::<f64>() else {
            continue;
        };
        assert_eq!(
            named.contains(&row["grain"]),
            spread > 0.1,
            "{row:?}: {named:?}"
        );
        let (x, y) = centres[&row["grain"]];
        let error = truth
            .iter()
            .map(|t| (t.0 - x).hypot(t.1 - y))
            .fold(f64::INFINITY, f64::min);
        scored.push((spread, error));
    }
    scored.sort_by(|a, b| a.0.total_cmp(&b.0));
    let q = scored.len() / 4;
    let rms = |v: &[(f64, f64)]| (v.iter().map(|s| s.1 * s.1).sum::<f64>() / v.len() as f64).sqrt();
    let (low, high) = (rms(&scored[..q]), rms(&scored[scored.len() - q..]));
    eprintln!("averaged centre error RMS, lowest-spread quarter {low:.4} px, highest {high:.4} px");
    assert!(scored.len() > 150 && high > 2.5 * low, "{low} {high}");
}

/// The centres averaged over the three pictures lie nearer the truth than the first
/// picture's (measured 0.0595 against 0.0633 px RMS): the fits weighed by their centre
/// errors. The plain mean of the same fits is further off than the first picture alone
/// (0.0648 px), as one picture's poor fit of a boxed-in grain counts fully in it.
fn averaging_beats_one_picture(
    first: &[HashMap<String, String>],
    averaged: &HashMap<String, (f64, f64)>,
    truth: &[(f64, f64)],
) {
    let error_rms = |centres: &mut dyn Iterator<Item = (f64, f64)>| {
        let e: Vec<f64> = centres
            .map(|(x, y)| {
                truth
                    .iter()
                    .map(|t| (t.0 - x).hypot(t.1 - y))
                    .fold(f64::INFINITY, f64::min)
            })
            .collect();
        (e.iter().map(|x| x * x).sum::<f64>() / e.len() as f64).sqrt()
    };
    let one = error_rms(
        &mut first
            .iter()
            .filter(|r| r["state"] == "0")
            .map(|r| (r["x_px"].parse().unwrap(), r["y_px"].parse().unwrap())),
    );
    let mean = error_rms(&mut averaged.values().copied());
    eprintln!("centre error RMS: first picture {one:.4} px, averaged over 3 {mean:.4} px");
    assert!(mean < 0.97 * one, "{mean} against {one}");
}

/// The grain ids run.log's detection line lists after `label` (none: empty).
fn named_in(log: &str, label: &str) -> Vec<String> {
    let list = log
        .split(label)
        .nth(1)
        .unwrap_or_else(|| panic!("run.log has no {label}: {log}"))
        .split(';')
        .next()
        .unwrap()
        .lines()
        .next()
        .unwrap();
    if list == "none" {
        return Vec::new();
    }
    list.split(' ').map(String::from).collect()
}

/// The parts of the refitted pictures (headerless `grain,u,v,r` rows), in picture order.
fn parts(rims: &Path) -> Vec<std::path::PathBuf> {
    let mut parts: Vec<_> = std::fs::read_dir(rims)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|x| x == "csv"))
        .collect();
    parts.sort();
    parts
}

fn records(part: &Path) -> Vec<Vec<String>> {
    csv::ReaderBuilder::new()
        .has_headers(false)
        .from_path(part)
        .unwrap()
        .records()
        .map(|r| r.unwrap().iter().map(str::to_string).collect())
        .collect()
}

/// The weight of a fit of centre error `sigma` (px), as `detect::average` weighs it.
fn weight(sigma: f64) -> f64 {
    1.0 / sigma.max(0.01).powi(2)
}

/// Per grain, the sum of its fits' weights (the first picture's from `detection.csv`, then
/// the refits') and the weight of its refit in the last refitted picture.
fn weights_per_grain(rims: &Path, detection: &Path) -> HashMap<usize, (f64, f64)> {
    let mut w: HashMap<usize, (f64, f64)> = HashMap::new();
    let mut r = csv::Reader::from_path(detection).unwrap();
    let h = r.headers().unwrap().clone();
    let col = |name: &str| h.iter().position(|c| c == name).unwrap();
    let (g, s) = (col("grain"), col("centre_sigma_px"));
    for rec in r.records() {
        let rec = rec.unwrap();
        w.insert(
            rec[g].parse().unwrap(),
            (weight(rec[s].parse().unwrap()), 0.0),
        );
    }
    let all = parts(rims);
    for (k, p) in all.iter().enumerate() {
        for rec in records(p).iter().filter(|r| !r[1].is_empty()) {
            let e = w.get_mut(&rec[0].parse().unwrap()).unwrap();
            let x = weight(rec[4].parse().unwrap());
            e.0 += x;
            if k + 1 == all.len() {
                e.1 = x;
            }
        }
    }
    w
}

/// Shift by `du` px every refit of the last picture whose refits the ledger holds; the grains
/// it shifted.
fn shift_last_refits(rims: &Path, du: f64) -> Vec<usize> {
    let all = parts(rims);
    let last = all.last().expect("a refitted picture");
    let mut w = csv::Writer::from_writer(Vec::new());
    let mut shifted = Vec::new();
    for mut rec in records(last) {
        if let Ok(u) = rec[1].parse::<f64>() {
            rec[1] = (u + du).to_string();
            shifted.push(rec[0].parse().unwrap());
        }
        w.write_record(&rec).unwrap();
    }
    std::fs::write(last, w.into_inner().unwrap()).unwrap();
    shifted
}
