//! The elastically compatible start: a linear elastic network on the detected contacts.

mod cdm_support;

use cdm_support::{column, hexagonal};
use grainforce::forces::cdm::elastic::{ElasticOptions, elastic_network};
use grainforce::forces::cdm::*;
use grainforce::mechanics::distance_from_equilibrium;

#[test]
fn the_elastic_network_of_a_column_carries_the_load_through_every_contact() {
    let s = column(6, 0.01, 1e4);
    let e = elastic_network(&s.problem(), &ElasticOptions::default()).unwrap();
    let want = 1e4 * s.walls.width() * s.material.rod_length_m;
    assert!(e.relative_residual <= 1e-10);
    for f in &e.forces {
        assert!(
            (f.fn_ - want).abs() < 1e-8 * want && f.ft.abs() < 1e-8 * want,
            "{f:?}"
        );
    }
}

#[test]
fn the_elastic_network_balances_every_grain_and_seeds_cdm_close_to_a_solution() {
    let s = hexagonal(16, 16, 0.005, 2e-3, 1e5, 11);
    let p = s.problem();
    let e = elastic_network(&p, &ElasticOptions::default()).unwrap();
    let eq = distance_from_equilibrium(&s.grains, &s.contacts, &e.forces);
    assert!(eq.iter().cloned().fold(0.0, f64::max) < 1e-7);
    let r = residuals(&p, &e.forces, 0.0);
    assert!(r.wall_load_error < 1e-8, "{r:?}");
    let o = CdmOptions {
        relaxation: 1.5,
        ..Default::default()
    };
    let from_zero = solve(&p, &Seed::zero(s.contacts.len()), &o).unwrap();
    let seeded = solve(
        &p,
        &Seed {
            forces: e.forces.clone(),
            fixed: Fixed::Nothing,
        },
        &o,
    )
    .unwrap();
    assert_eq!(
        (from_zero.status, seeded.status),
        (CdmStatus::Converged, CdmStatus::Converged)
    );
    assert!(
        seeded.sweeps < from_zero.sweeps,
        "{} vs {}",
        seeded.sweeps,
        from_zero.sweeps
    );
    // The admissible solution stays near the compatible one.
    let mean = e.forces.iter().map(|f| f.fn_.max(0.0)).sum::<f64>() / e.forces.len() as f64;
    let moved = seeded
        .forces
        .iter()
        .zip(&e.forces)
        .map(|(a, b)| (a.fn_ - b.fn_).abs())
        .sum::<f64>()
        / e.forces.len() as f64;
    assert!(moved < 0.05 * mean, "moved {moved} of {mean}");
}

#[test]
fn bad_elastic_settings_are_rejected() {
    let s = column(3, 0.01, 1e4);
    let o = ElasticOptions {
        tangential_ratio: -1.0,
        ..Default::default()
    };
    assert!(matches!(
        elastic_network(&s.problem(), &o),
        Err(CdmError::Setting(_))
    ));
}

#[test]
fn the_compatible_mean_is_admissible_and_no_more_strained_than_its_members() {
    use grainforce::forces::cdm::ensemble::{compatible_mean, complementary_energy};
    let s = hexagonal(10, 10, 0.005, 2e-3, 1e5, 12);
    let p = s.problem();
    let o = CdmOptions {
        relaxation: 1.5,
        ..Default::default()
    };
    let e = compatible_mean(&p, &o, 4, 3, &ElasticOptions::default()).unwrap();
    assert_eq!((e.members.len(), e.converged()), (8, 8));
    assert!(
        e.mean_residuals.equilibrium_mean <= 1e-5 && e.mean_residuals.wall_load_error <= 1e-3,
        "{:?}",
        e.mean_residuals
    );
    for f in &e.mean {
        assert!(f.fn_ >= 0.0 && f.ft.abs() <= s.material.mu * f.fn_ * (1.0 + 1e-12));
    }
    let energies: Vec<f64> = e
        .members
        .iter()
        .map(|m| complementary_energy(&m.forces, 0.5))
        .collect();
    let mut sorted = energies.clone();
    sorted.sort_by(f64::total_cmp);
    let kept_mean = sorted[..4].iter().sum::<f64>() / 4.0;
    assert!(complementary_energy(&e.mean, 0.5) <= kept_mean * (1.0 + 1e-12));
}
