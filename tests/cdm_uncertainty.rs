//! The per-contact force spread of the pipeline (`pipeline::uncertainty`): solves on geometry
//! re-drawn within the measurement error. On a hexagonal box: no spread without an error and
//! with a determinate start, a spread that grows with the error (of the forces, of the
//! anisotropies, force networks and grains' stresses), and contacts near the detection threshold that come and go.

use crate::cdm_support::hexagonal;
use grainforce::config::Campaign;
use grainforce::forces::cdm::CdmProblem;
use grainforce::frame::ContactForce;
use grainforce::pipeline::uncertainty::{GrainErrors, Spread, force_spread};
use std::path::Path;

const R: f64 = 0.005;
/// 1e-5 m per px: R = 500 px.
const PIXEL_M: f64 = 1e-5;

fn experiment(gap_sigma_px: f64) -> grainforce::config::Experiment {
    let text = format!(
        "[[experiment]]\nname = \"a\"\nfolder = \"b\"\nmethods = [\"cdm\"]\n\
         pixel_size_m = {PIXEL_M}\ncontacts = {{ gap_threshold = {{ px = 2.0 }} }}\n\
         [experiment.cdm]\ngap_sigma_px = {gap_sigma_px}\n"
    );
    let c = Campaign::parse(&text, Path::new("t.toml")).unwrap();
    c.experiments[0].clone()
}

fn mean_fn(spread: &[ContactForce]) -> f64 {
    spread.iter().map(|s| s.fn_).sum::<f64>() / spread.len() as f64
}

fn ensemble(gap_sigma_px: f64, problem: &CdmProblem) -> Spread {
    let e = experiment(gap_sigma_px);
    force_spread(
        &e,
        problem,
        GrainErrors::default(),
        &e.cdm.options(),
        4,
        0,
        None,
    )
    .unwrap()
}

fn spread(gap_sigma_px: f64, problem: &CdmProblem) -> Vec<ContactForce> {
    ensemble(gap_sigma_px, problem).forces
}

#[test]
fn the_spread_follows_the_geometry_error() {
    // radii shrunk by up to 1e-3 R = 0.5 px: every contact gap within the 2 px threshold
    let h = hexagonal(6, 6, R, 1e-3, 1e5, 3);
    let p = h.problem();
    let load = 1e5 * 2.0 * R * p.material.rod_length_m;
    // the compatible start is unique on a fixed geometry: no error, no spread
    let none = spread(0.0, &p);
    assert_eq!(none.len(), h.contacts.len());
    assert!(
        none.iter().all(|s| s.fn_ < 1e-6 * load),
        "{}",
        mean_fn(&none)
    );
    // 0.07 px moves the normals a little; 3 px moves pairs across the 2 px threshold
    let small = mean_fn(&spread(0.07, &p));
    let large = mean_fn(&spread(3.0, &p));
    assert!(small > 1e-6 * load && small < large, "{small} {large}");
    assert!(large > 1e-2 * load, "{large}");
    // the anisotropies spread the same way: not beyond the solver tolerance without an
    // error, more with more
    let a_n = |g: f64| ensemble(g, &p).anisotropies.expect("members' anisotropies")[1];
    let (none, small, large) = (a_n(0.0), a_n(0.07), a_n(3.0));
    assert!(
        none < 1e-6 && small > 1e-3 && large > small,
        "{none} {small} {large}"
    );
    // and the force networks: the strong network's share of p has no spread without an error.
    // With one it is large on this lattice (measured 0.12 at 0.07 px, 0.045 at 3 px): its
    // forces are nearly equal, so the split at the mean moves many contacts between the
    // networks, and the spread says the split is not to be trusted there.
    // each grain's mean stress: no spread without an error, more with more (relative to the
    // walls' 1e5 Pa, about the grains' mean p; measured 5e-9, 0.30 and 0.96: on this lattice
    // the grains' load sharing is as unstable as the networks' split below)
    let grain_p = |g: f64| {
        let s = ensemble(g, &p).grain_p.expect("four members' spread");
        assert_eq!(s.len(), p.grains.len());
        s.iter().sum::<f64>() / s.len() as f64
    };
    let mean_p = 1e5;
    let (none, small, large) = (grain_p(0.0), grain_p(0.07), grain_p(3.0));
    assert!(
        none < 1e-6 * mean_p && small > 1e-2 * mean_p && large > small,
        "{none} {small} {large}"
    );
    let p_share = |g: f64| ensemble(g, &p).networks.expect("members' networks")[1];
    let (none, small, large) = (p_share(0.0), p_share(0.07), p_share(3.0));
    assert!(
        none < 1e-6 && small > 1e-2 && large > 1e-2,
        "{none} {small} {large}"
    );
}
