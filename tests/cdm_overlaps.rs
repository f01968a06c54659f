//! The overlap start (`forces::cdm::overlaps`) against MD ground truth, on the isotropic state
//! of a small soft packing (80 disks, kappa 100, hyperstatic): with exact gaps it recovers the
//! true forces far better than the compatible forces it shrinks toward; with gaps re-drawn
//! within a picture-like error it still beats them, trusting the overlaps less; with an error
//! far above the overlaps it returns the compatible forces themselves. Its forces are always static
//! admissible, and k_n is calibrated from the overlaps without being given.

use crate::cdm_support::{Scene, md_state};
use grainforce::forces::cdm::compatible::{CompatibleOptions, compatible_forces};
use grainforce::forces::cdm::overlaps::{
    DAMPING, GeometryNoise, OverlapForces, OverlapOptions, overlap_forces, rebuild, redraw,
};
use grainforce::frame::ContactForce;
use grainforce::synth::{SynthOptions, run_text};

const K_N: f64 = 5e7;

const ISOTROPIC: &str = r#"
seed = 5
[packing]
classes = [{ diameter_m = 0.008, count = 40 }, { diameter_m = 0.012, count = 24 }, { diameter_m = 0.016, count = 16 }]
[contact]
k_n_n_per_m = 5e7
mu = 0.5
mu_wall = 0.0
[isotropic]
kappa = 100.0
[biaxial]
total_strain = 2e-5
inertial_number = 1e-4
[snapshots]
strain_increment = 2e-5
every = 1
[camera]
width_px = 200
margin_px = 10
"#;

fn scene() -> (Scene, Vec<ContactForce>) {
    let dir = tempfile::tempdir().unwrap();
    let s = run_text(ISOTROPIC, "overlaps", dir.path(), SynthOptions::default()).unwrap();
    assert!(s.finished);
    let scene = md_state(dir.path(), 0).unwrap();
    let truth = grainforce::io::tables::read_csv::<grainforce::io::tables::TruthContactRow>(
        &dir.path().join("truth/contacts.csv"),
    )
    .unwrap()
    .into_iter()
    .filter(|r| r.state == 0)
    .map(|r| ContactForce {
        fn_: r.fn_n,
        ft: r.ft_n,
    })
    .collect();
    (scene, truth)
}

/// The same network on centres and radii moved by N(0, sigma / 2): gaps off by sigma.
fn measured(scene: &Scene, sigma: f64, seed: u64) -> Scene {
    measured_with(scene, GeometryNoise::even(sigma), seed)
}

fn measured_with(scene: &Scene, noise: GeometryNoise, seed: u64) -> Scene {
    let grains = redraw(&scene.grains, noise, seed);
    Scene {
        contacts: rebuild(&scene.contacts, &grains, &scene.walls),
        grains,
        walls: scene.walls,
        stress: scene.stress,
        material: scene.material,
    }
}

fn estimate(scene: &Scene, sigma: f64) -> OverlapForces {
    estimate_with(scene, GeometryNoise::even(sigma))
}

fn estimate_with(scene: &Scene, noise: GeometryNoise) -> OverlapForces {
    let o = OverlapOptions {
        compatible: CompatibleOptions::default(),
        noise,
        noise_draws: grainforce::forces::cdm::overlaps::NOISE_DRAWS,
        seed: 1,
        beta: None,
    };
    overlap_forces(&scene.problem(), &o).unwrap()
}

/// Mean abs(fn - fn_true) / <fn_true>.
fn error(forces: &[ContactForce], truth: &[ContactForce]) -> f64 {
    let mean = truth.iter().map(|t| t.fn_).sum::<f64>() / truth.len() as f64;
    forces
        .iter()
        .zip(truth)
        .map(|(f, t)| (f.fn_ - t.fn_).abs())
        .sum::<f64>()
        / (truth.len() as f64 * mean)
}

fn assert_admissible(f: &OverlapForces, mu: f64) {
    assert!(f.relative_residual < 1e-5, "{}", f.relative_residual);
    let scale = f.forces.iter().map(|c| c.fn_).fold(0.0, f64::max);
    for c in &f.forces {
        assert!(c.fn_ >= -1e-9 * scale, "{c:?}");
        assert!(c.ft.abs() <= mu * c.fn_ + 1e-9 * scale, "{c:?}");
    }
}

#[test]
fn measured_overlaps_select_the_true_forces_as_far_as_their_noise_allows() {
    let (scene, truth) = scene();
    assert!(scene.contacts.len() > 120, "{}", scene.contacts.len());
    let compatible = compatible_forces(&scene.problem(), &CompatibleOptions::default()).unwrap();
    let e_compatible = error(&compatible.forces, &truth);
    let mean_overlap = scene.contacts.iter().map(|c| -c.gap).sum::<f64>() / truth.len() as f64;

    // exact gaps: fully trusted, k_n found, close to the truth
    let exact = estimate(&scene, 0.0);
    assert_eq!(exact.beta, 1.0);
    assert!((exact.kn_n_m / K_N - 1.0).abs() < 0.05, "{}", exact.kn_n_m);
    assert_admissible(&exact, scene.material.mu);
    let e_exact = error(&exact.forces, &truth);
    assert!(
        e_exact < 0.1 && e_exact < 0.4 * e_compatible,
        "{e_exact} {e_compatible}"
    );

    // gaps off by half the mean overlap: trusted less, still far better than compatible
    let sigma = 0.5 * mean_overlap;
    let noisy = estimate(&measured(&scene, sigma, 2), sigma);
    assert!(noisy.beta > 0.5 && noisy.beta < 0.95, "{}", noisy.beta);
    assert_admissible(&noisy, scene.material.mu);
    let e_noisy = error(&noisy.forces, &truth);
    assert!(
        e_noisy > e_exact && e_noisy < 0.6 * e_compatible,
        "{e_noisy} {e_compatible}"
    );

    // gaps off by ten times the mean overlap: they say nothing, back to the compatible forces
    let sigma = 10.0 * mean_overlap;
    let blind_scene = measured(&scene, sigma, 3);
    let blind = estimate(&blind_scene, sigma);
    assert_eq!(blind.beta, 0.0);
    // (solved as the overlap start solves them, damped)
    let damped = CompatibleOptions {
        damping: DAMPING,
        ..CompatibleOptions::default()
    };
    let on_blind = compatible_forces(&blind_scene.problem(), &damped).unwrap();
    assert_eq!(blind.forces, on_blind.forces);
}

#[test]
fn gap_noise_from_centres_is_trusted_further_than_the_same_from_radii() {
    // Centre errors move a grain as a whole, which the preloaded network's displacements
    // absorb; radius errors change all of a grain's overlaps at once and cannot be absorbed.
    let (scene, truth) = scene();
    let mean_overlap = scene.contacts.iter().map(|c| -c.gap).sum::<f64>() / truth.len() as f64;
    let sigma = 0.5 * mean_overlap;
    let centres = GeometryNoise::split(sigma, 0.0).unwrap();
    let radii = GeometryNoise::split(sigma, sigma / 2f64.sqrt()).unwrap();
    let run = |noise: GeometryNoise| {
        let m = measured_with(&scene, noise, 2);
        let f = estimate_with(&m, noise);
        assert_admissible(&f, scene.material.mu);
        (f.beta, error(&f.forces, &truth))
    };
    let ((beta_c, e_c), (beta_r, e_r)) = (run(centres), run(radii));
    assert!(beta_c > beta_r + 0.05, "{beta_c} {beta_r}");
    assert!(e_c < e_r, "{e_c} {e_r}");
}
