//! The elastically compatible starts: the linear elastic network on the detected contacts, and
//! the static admissible forces of least complementary energy (the unilateral network).

use crate::cdm_support::{column, hexagonal};
use grainforce::forces::cdm::compatible::{CompatibleOptions, compatible_forces};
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

/// Static admissibility of a force set on a scene: no tension, inside the Coulomb cone,
/// every grain balanced and every wall load carried.
/// `tolerance` bounds the mean equilibrium residual and the wall-load error.
fn assert_admissible(
    p: &CdmProblem,
    forces: &[grainforce::frame::ContactForce],
    mu: f64,
    tolerance: f64,
) {
    for f in forces {
        assert!(
            f.fn_ >= 0.0 && f.ft.abs() <= mu * f.fn_ * (1.0 + 1e-12),
            "{f:?}"
        );
    }
    let r = residuals(p, forces, 0.0);
    assert!(
        r.equilibrium_mean <= tolerance && r.wall_load_error <= tolerance,
        "{r:?}"
    );
}

#[test]
fn the_compatible_forces_of_a_column_are_its_only_solution() {
    let s = column(6, 0.01, 1e4);
    let c = compatible_forces(&s.problem(), &CompatibleOptions::default()).unwrap();
    let want = 1e4 * s.walls.width() * s.material.rod_length_m;
    assert!(
        c.relative_residual <= 1e-7 && c.open == 0 && c.sliding == 0,
        "{c:?}"
    );
    for f in &c.forces {
        assert!(
            (f.fn_ - want).abs() < 1e-6 * want && f.ft.abs() < 1e-6 * want,
            "{f:?}"
        );
    }
}

/// The deviatoric scene of the compatible-forces tests: friction and sigma_xx / sigma_yy.
const MU: f64 = 0.3;
const RATIO: f64 = 0.3;

/// A hexagonal box with friction `mu` under sigma_yy = 1e5 Pa and sigma_xx = `ratio` x that.
fn deviatoric_box(mu: f64, ratio: f64) -> crate::cdm_support::Scene {
    let mut s = hexagonal(12, 12, 0.005, 2e-3, 1e5, 21);
    s.stress.sigma_xx_pa = ratio * 1e5;
    s.material.mu = mu;
    s
}

#[test]
fn the_compatible_forces_are_admissible_where_the_linear_network_is_not() {
    // The linear network puts some contacts in tension or beyond Coulomb here.
    let s = deviatoric_box(MU, RATIO);
    let p = s.problem();
    let mu = s.material.mu;
    let linear = elastic_network(&p, &ElasticOptions::default()).unwrap();
    let violations = linear
        .forces
        .iter()
        .filter(|f| f.fn_ < 0.0 || f.ft.abs() > mu * f.fn_)
        .count();
    assert!(violations > 0, "the scene must strain the linear network");
    let c = compatible_forces(&p, &CompatibleOptions::default()).unwrap();
    assert!(
        c.relative_residual <= 1e-7,
        "residual {}",
        c.relative_residual
    );
    assert!(c.open + c.sliding > 0);
    assert_admissible(&p, &c.forces, mu, 1e-6);
    // Already a static solution: CDM started from it stops at its first check.
    let o = CdmOptions::default();
    let seeded = solve(
        &p,
        &Seed {
            forces: c.forces.clone(),
            fixed: Fixed::Nothing,
        },
        &o,
    )
    .unwrap();
    assert_eq!(seeded.status, CdmStatus::Converged);
    assert!(seeded.sweeps <= o.check_every, "{}", seeded.sweeps);
}

#[test]
fn no_admissible_solution_found_by_gauss_seidel_has_less_complementary_energy() {
    use grainforce::forces::cdm::compatible::complementary_energy;
    use grainforce::forces::cdm::ensemble::sample;
    let s = deviatoric_box(MU, RATIO);
    let p = s.problem();
    let c = compatible_forces(&p, &CompatibleOptions::default()).unwrap();
    let least = complementary_energy(&c.forces, 0.5);
    let o = CdmOptions {
        relaxation: 1.5,
        ..Default::default()
    };
    let mut others = sample(&p, &Seed::zero(s.contacts.len()), &o, 6, 5).unwrap();
    let linear = elastic_network(&p, &ElasticOptions::default()).unwrap();
    others.members.push(
        solve(
            &p,
            &Seed {
                forces: linear.forces,
                fixed: Fixed::Nothing,
            },
            &o,
        )
        .unwrap(),
    );
    for m in others
        .members
        .iter()
        .filter(|m| m.status == CdmStatus::Converged)
    {
        // Gauss-Seidel stops at its own tolerances (StopCriteria::default()).
        assert_admissible(&p, &m.forces, s.material.mu, 1e-3);
        let e = complementary_energy(&m.forces, 0.5);
        assert!(least <= e * (1.0 + 1e-6), "{least} > {e}");
    }
    assert!(others.converged() >= 4);
}

#[test]
fn a_load_the_network_cannot_carry_leaves_a_large_residual_not_a_clean_answer() {
    // Low friction and a strongly deviatoric load: the hexagonal box has no static
    // admissible solution (CDM does not converge on it either).
    let s = deviatoric_box(0.1, 0.1);
    let c = compatible_forces(&s.problem(), &CompatibleOptions::default()).unwrap();
    // The least residual of all the Newton iterates is returned: still 5 orders of magnitude
    // above the tolerance (1e-7).
    assert!(
        c.relative_residual > 1e-2,
        "residual {}",
        c.relative_residual
    );
    let r = solve(
        &s.problem(),
        &Seed::zero(s.contacts.len()),
        &CdmOptions::default(),
    )
    .unwrap();
    assert_ne!(r.status, CdmStatus::Converged);
}

#[test]
fn weighing_by_the_measured_gap_unloads_the_contacts_that_look_open() {
    // The jittered hexagonal box: every detected contact has a small positive gap (the radii
    // are shrunk by up to 0.2 %, 10 um here), the largest ones the least likely closed.
    let s = hexagonal(12, 12, 0.005, 2e-3, 1e5, 21);
    let p = s.problem();
    let plain = compatible_forces(&p, &CompatibleOptions::default()).unwrap();
    let o = CompatibleOptions {
        gap_sigma_m: Some(2e-6),
        ..Default::default()
    };
    let weighed = compatible_forces(&p, &o).unwrap();
    assert!(
        weighed.relative_residual <= 1e-6,
        "residual {}",
        weighed.relative_residual
    );
    assert_admissible(&p, &weighed.forces, s.material.mu, 1e-6);
    let mut by_gap: Vec<usize> = (0..s.contacts.len()).collect();
    by_gap.sort_by(|&a, &b| s.contacts[a].gap.total_cmp(&s.contacts[b].gap));
    let widest = &by_gap[by_gap.len() * 3 / 4..];
    let share = |f: &[grainforce::frame::ContactForce]| {
        widest.iter().map(|&k| f[k].fn_).sum::<f64>() / f.iter().map(|f| f.fn_).sum::<f64>()
    };
    let (a, b) = (share(&plain.forces), share(&weighed.forces));
    assert!(
        b < 0.8 * a,
        "widest quarter carries {b} of the load, {a} unweighed"
    );
    // Still the least weighted energy over the admissible solutions Gauss-Seidel finds.
    use grainforce::forces::cdm::compatible::gap_weight;
    let energy = |f: &[grainforce::frame::ContactForce]| {
        f.iter()
            .zip(&s.contacts)
            .map(|(f, c)| (f.fn_ * f.fn_ + f.ft * f.ft / 0.5) / gap_weight(c.gap, 2e-6))
            .sum::<f64>()
    };
    let least = energy(&weighed.forces);
    let o = CdmOptions {
        relaxation: 1.5,
        ..Default::default()
    };
    let others =
        grainforce::forces::cdm::ensemble::sample(&p, &Seed::zero(s.contacts.len()), &o, 4, 9)
            .unwrap();
    for m in others
        .members
        .iter()
        .filter(|m| m.status == CdmStatus::Converged)
    {
        assert!(least <= energy(&m.forces) * (1.0 + 1e-6));
    }
    assert!(others.converged() >= 2);
    let bad = CompatibleOptions {
        gap_sigma_m: Some(0.0),
        ..Default::default()
    };
    assert!(matches!(
        compatible_forces(&p, &bad),
        Err(CdmError::Setting(_))
    ));
}

#[test]
fn bad_compatible_settings_are_rejected() {
    let s = column(3, 0.01, 1e4);
    for o in [
        CompatibleOptions {
            tangential_ratio: 0.0,
            ..Default::default()
        },
        CompatibleOptions {
            damping: 0.0,
            ..Default::default()
        },
        CompatibleOptions {
            damping: f64::NAN,
            ..Default::default()
        },
    ] {
        assert!(matches!(
            compatible_forces(&s.problem(), &o),
            Err(CdmError::Setting(_))
        ));
    }
    // a damped solve of the same column is still a valid one
    let damped = CompatibleOptions {
        damping: 1e-2,
        ..Default::default()
    };
    assert!(compatible_forces(&s.problem(), &damped).is_ok());
}

#[test]
fn a_state_without_contacts_gives_no_forces_and_a_full_residual_not_a_panic() {
    let mut s = column(3, 0.01, 1e4);
    s.contacts.clear();
    let c = compatible_forces(&s.problem(), &CompatibleOptions::default()).unwrap();
    assert!(c.forces.is_empty());
    assert!(
        (c.relative_residual - 1.0).abs() < 1e-12,
        "{}",
        c.relative_residual
    );
}
