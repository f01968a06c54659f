//! The whole pipeline with a grain hidden from the fourth of the sample's pictures on: its
//! speckle covered by a flat grey, as glare or a cable in front of the rods would hide it.
//! Tracking loses it there. Left out (`contacts.place_lost = false`), it leaves a hole in the
//! network: its neighbours' contacts with it are missed and CDM finds no static solution in
//! those states (the grain hidden is the most loaded one: r_n 0.52-0.58 there). Placed where
//! the rigid motion of its neighbours takes it (the default), it lands within 0.12 px of
//! where it is, no true contact is missed and every state converges (r_n 0.976-0.979); its
//! `placed_sigma_px` says how far off it is likely to be.

use std::fs;
use std::path::Path;

use crate::pipeline_support::{
    cdm_score, column, column_where, mean, run_and_score, sample_seen_by,
};

const PIXEL_M: f64 = 1.6e-4;
/// The first picture (0-based) in which the grain is hidden.
const HIDDEN_FROM: usize = 3;

/// A truth grain's disk in the picture of a state: (u, v, radius) in px.
fn truth_disk(state: usize, grain: &str) -> [f64; 3] {
    let truth = Path::new("sample_images/truth/grains.csv");
    let keep = |r: &csv::StringRecord| r[0] == *state.to_string() && &r[2] == grain;
    let value = |name| column_where(truth, name, keep)[0].parse::<f64>().unwrap();
    [value("x_px"), value("y_px"), value("radius_px")]
}

/// The truth grain whose grain-grain contacts carry the largest total normal force in the
/// state [`HIDDEN_FROM`]: its hole costs the network most.
fn most_loaded_grain() -> String {
    let mut rdr = csv::Reader::from_path("sample_images/truth/contacts.csv").unwrap();
    let mut load: std::collections::BTreeMap<String, f64> = Default::default();
    for r in rdr.records().map(|r| r.unwrap()) {
        if r[0] != *HIDDEN_FROM.to_string() || r[2].starts_with("wall") {
            continue;
        }
        for grain in [&r[1], &r[2]] {
            *load.entry(grain.to_string()).or_default() += r[8].parse::<f64>().unwrap();
        }
    }
    let most = load.iter().max_by(|a, b| a.1.total_cmp(b.1)).unwrap();
    most.0.clone()
}

/// The disk `[u, v, r]` of `picture` painted its own mean grey (its rim's outer pixel kept).
fn hidden(picture: &image::GrayImage, [u, v, r]: [f64; 3]) -> image::GrayImage {
    let inside = |x: u32, y: u32| (x as f64 - u).hypot(y as f64 - v) < r - 1.0;
    let pixels: Vec<(u32, u32)> = (0..picture.height())
        .flat_map(|y| (0..picture.width()).map(move |x| (x, y)))
        .filter(|&(x, y)| inside(x, y))
        .collect();
    let sum: f64 = pixels
        .iter()
        .map(|&(x, y)| picture.get_pixel(x, y)[0] as f64)
        .sum();
    let grey = (sum / pixels.len() as f64).round() as u8;
    let mut out = picture.clone();
    for (x, y) in pixels {
        out.put_pixel(x, y, image::Luma([grey]));
    }
    out
}

/// The sample's folder with `grain` hidden from [`HIDDEN_FROM`] on.
fn sample_hiding(dir: &Path, grain: &str) {
    sample_seen_by(dir, |k, picture| {
        if k >= HIDDEN_FROM {
            hidden(picture, truth_disk(k, grain))
        } else {
            picture.clone()
        }
    });
}

#[test]
fn a_hidden_grain_is_placed_by_its_neighbours_and_leaves_no_hole() {
    let work = tempfile::tempdir().unwrap();
    let grain = most_loaded_grain();
    let folder = work.path().join("hidden");
    sample_hiding(&folder, &grain);
    let experiment = |name: &str, place: bool| {
        format!(
            "[[experiment]]\nname = \"{name}\"\nfolder = \"{}\"\npixel_size_m = {PIXEL_M}\n\
             methods = [\"cdm\"]\ndetection = {{ min_radius_px = 20.0 }}\n\
             contacts = {{ place_lost = {place} }}\n",
            folder.display()
        )
    };
    let toml = work.path().join("lost.toml");
    let text = [experiment("placed", true), experiment("left_out", false)].join("\n");
    fs::write(&toml, text).unwrap();
    let names = ["placed", "left_out"];
    let dirs = run_and_score(
        &toml,
        &work.path().join("out"),
        &names,
        Path::new("sample_images/truth"),
    );
    let states = |d: &Path, name| column(&d.join("states.csv"), name);
    let score = |d: &Path, name| cdm_score(&d.join("score.csv"), name);
    for (name, d) in names.iter().zip(&dirs) {
        eprintln!(
            "{name}: lost {:?}, placed {:?}, converged {:?}, missed {:?}, r_fn {:?}",
            states(d, "lost_grains"),
            states(d, "placed_grains"),
            states(d, "cdm_converged"),
            score(d, "missed"),
            score(d, "r_fn")
        );
    }
    let (placed, left) = (&dirs[0], &dirs[1]);
    let hidden_states = |d: &Path, name| states(d, name)[HIDDEN_FROM..].to_vec();
    // tracking loses the grain in both runs; one places it
    assert_eq!(hidden_states(left, "lost_grains"), vec!["1"; 3]);
    assert_eq!(hidden_states(left, "placed_grains"), vec!["0"; 3]);
    assert_eq!(hidden_states(placed, "lost_grains"), vec!["1"; 3]);
    assert_eq!(hidden_states(placed, "placed_grains"), vec!["1"; 3]);
    // left out, the hole costs the states it is in their contacts and their convergence
    let missed = |d: &Path| score(d, "missed")[HIDDEN_FROM..].to_vec();
    assert!(
        missed(left)
            .iter()
            .all(|m| m.parse::<usize>().unwrap() >= 3)
    );
    assert!(
        hidden_states(left, "cdm_converged")
            .iter()
            .all(|c| c == "false")
    );
    let r_left = mean(&score(left, "r_fn")[HIDDEN_FROM..]);
    assert!(
        r_left < 0.8,
        "left out: CDM r_fn {r_left} in the hidden states"
    );
    // placed, it is where the truth has it, and the states are as good as the others
    let placed_at = |state: usize| {
        let keep = move |r: &csv::StringRecord| r[0] == *state.to_string() && &r[14] == "placed";
        let path = placed.join("grains.csv");
        let px = |name| column_where(&path, name, keep)[0].parse::<f64>().unwrap();
        [px("x_px"), px("y_px"), px("placed_sigma_px")]
    };
    for state in HIDDEN_FROM..6 {
        let [u, v, sigma] = placed_at(state);
        let [tu, tv, _] = truth_disk(state, &grain);
        let off = (u - tu).hypot(v - tv);
        eprintln!("state {state}: placed {off:.3} px from the truth, sigma {sigma:.3} px per axis");
        assert!(off < 0.3, "state {state}: placed {off} px off");
        // its error is of the size its sigma says (a 2D distance: sqrt 2 sigma on average)
        let ratio = off / (std::f64::consts::SQRT_2 * sigma);
        assert!(
            (0.2..3.0).contains(&ratio),
            "state {state}: {off} px off, sigma {sigma}"
        );
    }
    assert!(
        missed(placed).iter().all(|m| m == "0"),
        "{:?}",
        missed(placed)
    );
    assert!(states(placed, "cdm_converged").iter().all(|c| c == "true"));
    let r_placed = mean(&score(placed, "r_fn")[HIDDEN_FROM..]);
    assert!(
        r_placed > 0.97,
        "placed: CDM r_fn {r_placed} in the hidden states"
    );
    let log = fs::read_to_string(placed.join("run.log")).unwrap();
    assert!(log.contains("lost grains: 3 rows placed"), "{log}");
}
