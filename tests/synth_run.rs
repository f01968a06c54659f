//! `synth` end to end on small scenes: the files of the data contract, an interrupted run that
//! resumes from its checkpoint to the same files, and oedometric cycles.

use std::fs;
use std::path::Path;

use grainforce::io::tables::{GrainRow, MachineRow, TruthContactRow, read_csv};
use grainforce::synth::{SynthOptions, run_text};

const BIAXIAL: &str = r#"
seed = 5
[packing]
classes = [{ diameter_m = 0.008, count = 20 }, { diameter_m = 0.012, count = 12 }, { diameter_m = 0.020, count = 4 }]
[isotropic]
kappa = 1000.0
[biaxial]
total_strain = 2e-3
[snapshots]
strain_increment = 2e-4
every = 2
[camera]
width_px = 300
margin_px = 10
[render]
speckle_radius_px = 2.0
"#;

fn read(dir: &Path, name: &str) -> String {
    fs::read_to_string(dir.join(name)).unwrap()
}

const TABLES: [&str; 4] = [
    "machine.csv",
    "truth/grains.csv",
    "truth/contacts.csv",
    "truth/states.csv",
];

#[test]
fn biaxial_run_writes_the_contract_and_resumes_identically() {
    let a = tempfile::tempdir().unwrap();
    let full = run_text(BIAXIAL, "b", a.path(), SynthOptions::default()).unwrap();
    // 10 increments recorded every 2nd: states 0..=5
    assert!(full.finished && full.states == 6 && full.new_snapshots == 6);

    let machine: Vec<MachineRow> = read_csv(&a.path().join("machine.csv")).unwrap();
    assert_eq!(machine.len(), 6);
    assert_eq!(machine[0].image, "IMG_0001.png");
    let h0 = machine[0].y_top_m - machine[0].y_bottom_m;
    let h5 = machine[5].y_top_m - machine[5].y_bottom_m;
    assert!(
        ((h0 - h5) / h0 - 2e-3).abs() < 1e-9,
        "vertical strain on the grid"
    );
    let grains: Vec<GrainRow> = read_csv(&a.path().join("truth/grains.csv")).unwrap();
    assert_eq!(grains.len(), 6 * 36);
    let contacts: Vec<TruthContactRow> = read_csv(&a.path().join("truth/contacts.csv")).unwrap();
    assert!(contacts.iter().all(|c| c.gap_m < 0.0 && c.fn_n >= 0.0));
    assert!(
        contacts
            .iter()
            .all(|c| c.ft_n.abs() <= 0.5 * c.fn_n * (1.0 + 1e-9))
    );
    // walls inside the picture, pixel columns consistent with the metres
    let g = &grains[40];
    let s = machine[0].x_left_m / 10.0;
    assert!((g.x_px * s - g.x_m).abs() < 1e-12 && (g.radius_px * s - g.radius_m).abs() < 1e-12);

    // interrupted after 2 snapshots, a half-written row, then resumed
    let b = tempfile::tempdir().unwrap();
    let first = run_text(
        BIAXIAL,
        "b",
        b.path(),
        SynthOptions {
            max_snapshots: Some(2),
        },
    )
    .unwrap();
    assert!(!first.finished && first.states == 2);
    let mut f = fs::OpenOptions::new()
        .append(true)
        .open(b.path().join("truth/grains.csv"))
        .unwrap();
    std::io::Write::write_all(&mut f, b"2,IMG_0003.png,0,0.1").unwrap();
    let rest = run_text(BIAXIAL, "b", b.path(), SynthOptions::default()).unwrap();
    assert!(
        rest.isotropic.is_none(),
        "the isotropic state is not redone"
    );
    assert_eq!(rest.new_snapshots, 4);
    for t in TABLES {
        assert!(
            read(a.path(), t) == read(b.path(), t),
            "{t} differs after resume"
        );
    }

    // a different config in the same folder is refused
    let other = BIAXIAL.replace("seed = 5", "seed = 6");
    let e = run_text(&other, "o", b.path(), SynthOptions::default()).unwrap_err();
    assert!(e.to_string().contains("different configuration"), "{e}");
}

#[test]
fn oedometric_cycles_turn_at_the_peak_and_unloading_pressures() {
    let text = BIAXIAL
        .replace(
            "[biaxial]\ntotal_strain = 2e-3",
            "[oedometric]\ncycles = 2\npeak_pressure_n_per_m = 1e5\nunload_pressure_n_per_m = 6e4",
        )
        .replace("every = 2", "every = 1")
        .replace("[render]\nspeckle_radius_px = 2.0\n", "");
    let dir = tempfile::tempdir().unwrap();
    let s = run_text(&text, "o", dir.path(), SynthOptions::default()).unwrap();
    assert!(s.finished);
    let machine: Vec<MachineRow> = read_csv(&dir.path().join("machine.csv")).unwrap();
    let syy: Vec<f64> = machine.iter().map(|m| m.sigma_yy_pa * 0.06).collect();
    let peak = syy.iter().cloned().fold(0.0, f64::max);
    assert!(peak > 0.9e5 && peak < 1.15e5, "peak 2D pressure {peak}");
    // lateral walls fixed
    assert!(
        machine
            .iter()
            .all(|m| m.x_left_m == machine[0].x_left_m && m.x_right_m == machine[0].x_right_m)
    );
    // two loading branches: the vertical stress rises, falls, rises and falls again
    let turns = syy
        .windows(3)
        .filter(|w| (w[1] - w[0]) * (w[2] - w[1]) < 0.0)
        .count();
    assert!(turns >= 3, "{syy:?}");
    let last = *syy.last().unwrap();
    assert!(last < 6.5e4, "ends unloaded: {last}");
}

#[test]
fn the_picture_shows_the_grains_where_the_truth_puts_them() {
    let dir = tempfile::tempdir().unwrap();
    let text = BIAXIAL
        .replace("total_strain = 2e-3", "total_strain = 2e-4")
        .replace("every = 2", "every = 1");
    run_text(&text, "p", dir.path(), SynthOptions::default()).unwrap();
    let img = image::open(dir.path().join("images/IMG_0001.png"))
        .unwrap()
        .to_luma8();
    let grains: Vec<GrainRow> = read_csv(&dir.path().join("truth/grains.csv")).unwrap();
    let machine: Vec<MachineRow> = read_csv(&dir.path().join("machine.csv")).unwrap();
    // mean gray inside the grains (white faces with black speckle) is far above the voids'
    let (mut inside, mut n_in, mut void, mut n_void) = (0.0, 0, 0.0, 0);
    let s = machine[0].x_left_m / 10.0;
    for (c, r, p) in img.enumerate_pixels() {
        let (u, v) = (c as f64 + 0.5, r as f64 + 0.5);
        let [x, y] = [u * s, (img.height() as f64 - v) * s];
        if x < machine[0].x_left_m
            || x > machine[0].x_right_m
            || y < machine[0].y_bottom_m
            || y > machine[0].y_top_m
        {
            continue;
        }
        let d = grains
            .iter()
            .filter(|g| g.state == 0)
            .map(|g| (g.x_px - u).hypot(g.y_px - v) - g.radius_px)
            .fold(f64::INFINITY, f64::min);
        if d < -2.0 {
            inside += p.0[0] as f64;
            n_in += 1;
        } else if d > 2.0 {
            void += p.0[0] as f64;
            n_void += 1;
        }
    }
    let (inside, void) = (inside / n_in as f64, void / n_void as f64);
    assert!(inside > 80.0 && void < 30.0, "inside {inside}, void {void}");
}
