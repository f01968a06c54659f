//! CDM on hand-built scenes whose static solution is known (a column of disks) or checkable
//! (hexagonal packings in a box loaded by wall stresses), and on the regimes where it must
//! flag its result.

use crate::cdm_support::{column, hexagonal, pyramid};
use grainforce::forces::cdm::ensemble::sample;
use grainforce::forces::cdm::*;
use grainforce::frame::ContactForce;
use grainforce::mechanics::{distance_from_equilibrium, weber_stress};

fn zero(n: usize) -> Seed {
    Seed::zero(n)
}

fn admissible(forces: &[ContactForce], mu: f64) {
    for f in forces {
        assert!(f.fn_ >= 0.0, "Signorini violated: {f:?}");
        assert!(
            f.ft.abs() <= mu * f.fn_ * (1.0 + 1e-12),
            "Coulomb violated: {f:?}"
        );
    }
}

#[test]
fn a_column_carries_the_wall_load_through_every_contact() {
    let s = column(6, 0.01, 1e4);
    let r = solve(
        &s.problem(),
        &zero(s.contacts.len()),
        &CdmOptions::default(),
    )
    .unwrap();
    assert_eq!(r.status, CdmStatus::Converged);
    let want = 1e4 * s.walls.width() * s.material.rod_length_m;
    assert_eq!(r.forces.len(), 7);
    for f in &r.forces {
        assert!((f.fn_ - want).abs() < 1e-4 * want, "{} vs {want}", f.fn_);
        assert_eq!(f.ft, 0.0);
    }
}

#[test]
fn fixed_lateral_walls_take_the_thrust_of_a_pyramid_loaded_from_above() {
    use grainforce::forces::cdm::compatible::{CompatibleOptions, compatible_forces};
    use grainforce::forces::cdm::elastic::{ElasticOptions, elastic_network};
    use grainforce::frame::{Body, WallSide};
    let alpha = 0.6f64;
    let s = pyramid(0.01, alpha, 1e5);
    let p = CdmProblem {
        fixed_walls: [true, true, false, false],
        ..s.problem()
    };
    let load = 1e5 * s.walls.width() * s.material.rod_length_m;
    let want = |j: Body| match j {
        Body::Grain(_) => load / (2.0 * alpha.cos()),
        Body::Wall(WallSide::Left | WallSide::Right) => 0.5 * load * alpha.tan(),
        Body::Wall(WallSide::Bottom) => 0.5 * load,
        Body::Wall(WallSide::Top) => load,
    };
    let solved = solve(&p, &zero(s.contacts.len()), &CdmOptions::default()).unwrap();
    assert_eq!(solved.status, CdmStatus::Converged);
    assert_eq!(
        solved.residuals.weber_error[0], 0.0,
        "the lateral stress is not measured"
    );
    let elastic = elastic_network(&p, &ElasticOptions::default())
        .unwrap()
        .forces;
    let compatible = compatible_forces(&p, &CompatibleOptions::default())
        .unwrap()
        .forces;
    assert_eq!(s.contacts.len(), 7);
    for forces in [&solved.forces, &elastic, &compatible] {
        for (c, f) in s.contacts.iter().zip(forces.iter()) {
            let w = want(c.j);
            assert!((f.fn_ - w).abs() < 1e-4 * w, "{:?}: {} vs {w}", c.j, f.fn_);
        }
        // the inferred lateral stress: the thrust over the wall's height
        let sigma = weber_stress(&s.grains, &s.contacts, forces, &s.walls, 0.06);
        let lateral = 0.5 * load * alpha.tan() / (s.walls.height() * 0.06);
        assert!(
            (sigma[0][0] / lateral - 1.0).abs() < 1e-3,
            "{sigma:?} vs {lateral}"
        );
    }
    // loaded instead by the stress they are given (none), the lateral walls cannot hold the
    // thrust: no static solution
    let free = solve(
        &s.problem(),
        &zero(s.contacts.len()),
        &CdmOptions {
            max_sweeps: 20_000,
            ..Default::default()
        },
    )
    .unwrap();
    assert_ne!(free.status, CdmStatus::Converged);
    // with every wall fixed nothing loads the packing
    let all = CdmProblem {
        fixed_walls: [true; 4],
        ..s.problem()
    };
    let err = solve(&all, &zero(s.contacts.len()), &CdmOptions::default()).unwrap_err();
    assert!(err.to_string().contains("every wall is fixed"), "{err}");
}

#[test]
fn a_hexagonal_box_reaches_a_static_admissible_state_with_the_machine_stress() {
    let s = hexagonal(12, 12, 0.005, 1e-3, 1e5, 3);
    let p = s.problem();
    for order in [
        SweepOrder::Ordered { threads: 1 },
        SweepOrder::Ordered { threads: 2 },
        SweepOrder::Random { seed: 9 },
    ] {
        let o = CdmOptions {
            order,
            relaxation: 1.5,
            ..Default::default()
        };
        let r = solve(&p, &zero(s.contacts.len()), &o).unwrap();
        assert_eq!(r.status, CdmStatus::Converged, "{order:?}");
        admissible(&r.forces, s.material.mu);
        // Judge independently with the mechanics module.
        let eq = distance_from_equilibrium(&s.grains, &s.contacts, &r.forces);
        assert!(eq.iter().sum::<f64>() / (eq.len() as f64) <= 1e-5);
        let w = weber_stress(
            &s.grains,
            &s.contacts,
            &r.forces,
            &s.walls,
            s.material.rod_length_m,
        );
        assert!(
            (w[0][0] / 1e5 - 1.0).abs() < 1e-3 && (w[1][1] / 1e5 - 1.0).abs() < 1e-3,
            "{w:?}"
        );
    }
}

#[test]
fn over_relaxation_needs_fewer_sweeps_than_plain_gauss_seidel() {
    let s = hexagonal(16, 16, 0.005, 1e-3, 1e5, 4);
    let run = |relaxation| {
        let o = CdmOptions {
            relaxation,
            ..Default::default()
        };
        solve(&s.problem(), &zero(s.contacts.len()), &o).unwrap()
    };
    let (plain, sor) = (run(1.0), run(1.7));
    assert_eq!(
        (plain.status, sor.status),
        (CdmStatus::Converged, CdmStatus::Converged)
    );
    assert!(
        2 * sor.sweeps < plain.sweeps,
        "{} vs {}",
        sor.sweeps,
        plain.sweeps
    );
}

#[test]
fn with_heavy_walls_the_impulse_criterion_alone_declares_a_state_that_is_not_loaded() {
    let s = hexagonal(12, 12, 0.005, 1e-3, 1e5, 5);
    let p = s.problem();
    let heavy = WallMass::TouchingGrains(1000.0);
    let impulse_only = StopCriteria {
        impulse: 1e-4,
        equilibrium: f64::INFINITY,
        load: f64::INFINITY,
    };
    let o = CdmOptions {
        wall_mass: heavy,
        stop: impulse_only,
        ..Default::default()
    };
    let lie = solve(&p, &zero(s.contacts.len()), &o).unwrap();
    assert_eq!(lie.status, CdmStatus::Converged);
    assert!(lie.residuals.wall_load_error > 0.05, "{:?}", lie.residuals);
    // With every criterion the same solver keeps going until the load is through.
    let o = CdmOptions {
        wall_mass: heavy,
        stop: StopCriteria {
            impulse: 1e-4,
            ..Default::default()
        },
        ..Default::default()
    };
    let honest = solve(&p, &zero(s.contacts.len()), &o).unwrap();
    assert_eq!(honest.status, CdmStatus::Converged);
    assert!(honest.sweeps > lie.sweeps && honest.residuals.wall_load_error <= 1e-3);
}

#[test]
fn a_state_out_of_sweeps_is_flagged_with_its_residuals() {
    let s = hexagonal(12, 12, 0.005, 1e-3, 1e5, 6);
    // without holding grains (holding after a failed solve is tested below)
    let o = CdmOptions {
        max_sweeps: 5,
        hold_unbalanced: None,
        ..Default::default()
    };
    let r = solve(&s.problem(), &zero(s.contacts.len()), &o).unwrap();
    assert_eq!(r.status, CdmStatus::NotConverged);
    assert_eq!(r.sweeps, 5);
    assert!(r.held.is_empty());
    assert!(r.residuals.wall_load_error > 1e-3 || r.residuals.equilibrium_mean > 1e-5);
    admissible(&r.forces, s.material.mu);
}

#[test]
fn both_flow_rules_reach_static_admissible_solutions_of_the_same_problem() {
    // The column is determinate: both laws must give its one solution. The box is not: each
    // law reaches a static admissible set (not the same one), with the machine's stress.
    let c = column(6, 0.01, 1e4);
    let h = hexagonal(12, 12, 0.005, 1e-3, 1e5, 3);
    let solutions: Vec<Vec<CdmResult>> = [c.problem(), h.problem()]
        .iter()
        .map(|p| {
            [FlowRule::Coulomb, FlowRule::Associated]
                .map(|flow| {
                    let o = CdmOptions {
                        flow,
                        ..Default::default()
                    };
                    solve(p, &zero(p.contacts.len()), &o).unwrap()
                })
                .to_vec()
        })
        .collect();
    for (a, b) in solutions[0][0].forces.iter().zip(&solutions[0][1].forces) {
        assert!((a.fn_ - b.fn_).abs() < 1e-4 * a.fn_ && a.ft == 0.0 && b.ft == 0.0);
    }
    for r in &solutions[1] {
        assert_eq!(r.status, CdmStatus::Converged);
        admissible(&r.forces, h.material.mu);
        let eq = distance_from_equilibrium(&h.grains, &h.contacts, &r.forces);
        assert!(eq.iter().sum::<f64>() / eq.len() as f64 <= 1e-5);
    }
    assert_ne!(solutions[1][0].forces, solutions[1][1].forces);
}

#[test]
fn fixing_normal_forces_solves_the_tangential_ones_and_the_reverse() {
    let s = hexagonal(10, 10, 0.005, 2e-3, 1e5, 7);
    let p = s.problem();
    // Holding one part fixed needs the decoupled (Coulomb) local law.
    let o = CdmOptions {
        relaxation: 1.5,
        flow: FlowRule::Coulomb,
        ..Default::default()
    };
    let full = solve(&p, &zero(s.contacts.len()), &o).unwrap();
    assert_eq!(full.status, CdmStatus::Converged);
    for fixed in [Fixed::Normal, Fixed::Tangential] {
        let start: Vec<ContactForce> = full
            .forces
            .iter()
            .map(|f| match fixed {
                Fixed::Normal => ContactForce {
                    fn_: f.fn_,
                    ft: 0.0,
                },
                _ => ContactForce { fn_: 0.0, ft: f.ft },
            })
            .collect();
        let r = solve(
            &p,
            &Seed {
                forces: start,
                fixed,
            },
            &o,
        )
        .unwrap();
        assert_eq!(
            r.status,
            CdmStatus::Converged,
            "{fixed:?}: {:?}",
            r.residuals
        );
        for (a, b) in r.forces.iter().zip(&full.forces) {
            match fixed {
                Fixed::Normal => assert_eq!(a.fn_, b.fn_),
                _ => assert_eq!(a.ft, b.ft),
            }
        }
        admissible(&r.forces, s.material.mu);
    }
}

#[test]
fn a_converged_solution_as_warm_start_is_accepted_at_the_first_check() {
    let s = hexagonal(12, 12, 0.005, 1e-3, 1e5, 8);
    let o = CdmOptions {
        relaxation: 1.5,
        ..Default::default()
    };
    let first = solve(&s.problem(), &zero(s.contacts.len()), &o).unwrap();
    let seed = Seed {
        forces: first.forces.clone(),
        fixed: Fixed::Nothing,
    };
    let again = solve(&s.problem(), &seed, &o).unwrap();
    assert_eq!(again.status, CdmStatus::Converged);
    assert!(
        again.sweeps <= 2 && first.sweeps > 20,
        "{} then {}",
        first.sweeps,
        again.sweeps
    );
}

#[test]
fn the_spread_over_random_orders_vanishes_when_forces_are_determined() {
    let o = CdmOptions::default();
    let c = column(5, 0.01, 1e4);
    let e = sample(&c.problem(), &zero(c.contacts.len()), &o, 4, 1).unwrap();
    assert_eq!(e.converged(), 4);
    let want = 1e4 * c.walls.width() * c.material.rod_length_m;
    assert!(e.spread.iter().all(|s| s.fn_ < 1e-4 * want));
    // A hyperstatic hexagonal box has many admissible solutions: the orders disagree.
    let h = hexagonal(8, 8, 0.005, 1e-3, 1e5, 2);
    let e = sample(
        &h.problem(),
        &zero(h.contacts.len()),
        &CdmOptions {
            relaxation: 1.5,
            ..o
        },
        4,
        1,
    )
    .unwrap();
    assert_eq!(e.converged(), 4);
    let mean_fn = e.mean.iter().map(|f| f.fn_).sum::<f64>() / e.mean.len() as f64;
    assert!(e.spread.iter().any(|s| s.fn_ > 1e-3 * mean_fn));
    assert!(e.mean_residuals.equilibrium_mean <= 1e-5 && e.mean_residuals.wall_load_error <= 1e-3);
    admissible(&e.mean, h.material.mu);
}

#[test]
fn bad_input_is_a_typed_error() {
    let s = column(3, 0.01, 1e4);
    let p = s.problem();
    let n = s.contacts.len();
    assert_eq!(
        solve(&p, &zero(n + 1), &CdmOptions::default()),
        Err(CdmError::SeedLength {
            expected: n,
            got: n + 1
        })
    );
    let bad = CdmOptions {
        relaxation: 2.5,
        ..Default::default()
    };
    assert!(
        matches!(solve(&p, &zero(n), &bad), Err(CdmError::Setting(m)) if m.contains("relaxation"))
    );
    let held = Seed {
        fixed: Fixed::Normal,
        ..zero(n)
    };
    assert!(
        matches!(solve(&p, &held, &CdmOptions::default()), Err(CdmError::Setting(m)) if m.contains("flow = coulomb")),
        "the associated law cannot hold a part fixed"
    );
    let grains = &s.grains[..2];
    let q = CdmProblem { grains, ..p };
    assert!(matches!(
        solve(&q, &zero(n), &CdmOptions::default()),
        Err(CdmError::GrainOutOfRange { grain: 2, .. })
    ));
}

#[test]
fn independent_states_solve_in_parallel_each_with_its_own_flag() {
    let a = hexagonal(8, 8, 0.005, 1e-3, 1e5, 21);
    let b = hexagonal(8, 8, 0.005, 1e-3, 2e5, 22);
    let problems = [a.problem(), b.problem()];
    let seeds = [zero(a.contacts.len()), zero(b.contacts.len())];
    let o = CdmOptions {
        relaxation: 1.5,
        ..Default::default()
    };
    let all = solve_all(&problems, &seeds, &o);
    for (p, r) in problems.iter().zip(&all) {
        let r = r.as_ref().unwrap();
        assert_eq!(r, &solve(p, &zero(p.contacts.len()), &o).unwrap());
    }
    let short = CdmOptions { max_sweeps: 3, ..o };
    assert!(
        solve_all(&problems, &seeds, &short)
            .iter()
            .all(|r| r.as_ref().unwrap().status == CdmStatus::NotConverged)
    );
}

#[test]
fn fixed_forces_that_cannot_carry_the_load_end_as_stalled_not_converged() {
    let s = column(4, 0.01, 1e4);
    let half = 0.5 * 1e4 * s.walls.width() * s.material.rod_length_m;
    let forces = vec![ContactForce { fn_: half, ft: 0.0 }; s.contacts.len()];
    let o = CdmOptions {
        stall_sweeps: 500,
        flow: FlowRule::Coulomb,
        ..Default::default()
    };
    let r = solve(
        &s.problem(),
        &Seed {
            forces,
            fixed: Fixed::Normal,
        },
        &o,
    )
    .unwrap();
    assert_eq!(r.status, CdmStatus::Stalled);
    assert!(
        r.sweeps < 1000 && (r.residuals.wall_load_error - 0.5).abs() < 1e-9,
        "{r:?}"
    );
}

/// The column with the contact between grains 2 and 3 missed: no static force set carries the
/// wall load across the gap.
fn broken_column() -> crate::cdm_support::Scene {
    let mut s = column(6, 0.01, 1e4);
    let missed =
        |c: &grainforce::frame::Contact| c.i == 2 && c.j == grainforce::frame::Body::Grain(3);
    assert_eq!(s.contacts.iter().filter(|c| missed(c)).count(), 1);
    s.contacts.retain(|c| !missed(c));
    s
}

/// An 8 x 8 box with 20 of its grain-grain contacts missed (drawn at random): a few grains
/// that no static force set balances, the rest of the box able to carry the load.
fn box_with_missed_contacts() -> crate::cdm_support::Scene {
    use rand::{Rng, SeedableRng};
    let mut s = hexagonal(8, 8, 0.005, 1e-3, 1e5, 4);
    let mut rng = rand_pcg::Pcg64::seed_from_u64(420);
    for _ in 0..20 {
        let between_grains: Vec<usize> = (0..s.contacts.len())
            .filter(|&c| matches!(s.contacts[c].j, grainforce::frame::Body::Grain(_)))
            .collect();
        let c = between_grains[rng.random_range(0..between_grains.len())];
        s.contacts.remove(c);
    }
    s
}

fn unheld() -> CdmOptions {
    CdmOptions {
        max_sweeps: 20_000,
        stall_sweeps: 2_000,
        hold_unbalanced: None,
        ..Default::default()
    }
}

#[test]
fn grains_no_force_set_balances_are_held_and_the_rest_converges_around_them() {
    let s = box_with_missed_contacts();
    let p = s.problem();
    let plain = solve(&p, &zero(s.contacts.len()), &unheld()).unwrap();
    assert_ne!(plain.status, CdmStatus::Converged);
    let before = distance_from_equilibrium(&s.grains, &s.contacts, &plain.forces);
    assert!(
        before.iter().any(|&e| e > 1e-2),
        "a grain clearly out of balance"
    );
    let holding = CdmOptions {
        hold_unbalanced: Some(1e-2),
        ..unheld()
    };
    let r = solve(&p, &zero(s.contacts.len()), &holding).unwrap();
    assert_eq!(r.status, CdmStatus::Held);
    assert!(
        !r.held.is_empty() && r.held.len() as f64 <= HOLD_AT_MOST * s.grains.len() as f64,
        "{:?}",
        r.held
    );
    assert!(
        r.held.iter().all(|&g| before[g] > 1e-3),
        "only grains far from balance"
    );
    assert!(r.sweeps > plain.sweeps, "the sweeps of both solves add up");
    admissible(&r.forces, s.material.mu);
    // Judged independently: every grain not held is balanced, and the walls' loads reach
    // the network.
    let eq = distance_from_equilibrium(&s.grains, &s.contacts, &r.forces);
    let free: Vec<f64> = (0..s.grains.len())
        .filter(|g| !r.held.contains(g))
        .map(|g| eq[g])
        .collect();
    assert!(free.iter().sum::<f64>() / free.len() as f64 <= 1e-5);
    assert!(r.residuals.wall_load_error <= 1e-3, "{:?}", r.residuals);
}

#[test]
fn a_mechanism_of_the_whole_packing_is_flagged_not_held() {
    // Both halves of the broken column slide, every grain of it far from balance: holding
    // them all would be no local repair, so the failed solve is reported as it is.
    let s = broken_column();
    let p = s.problem();
    let holding = CdmOptions {
        hold_unbalanced: Some(1e-3),
        ..unheld()
    };
    let r = solve(&p, &zero(s.contacts.len()), &holding).unwrap();
    let plain = solve(&p, &zero(s.contacts.len()), &unheld()).unwrap();
    assert!(
        matches!(r.status, CdmStatus::Stalled | CdmStatus::NotConverged),
        "{:?}",
        r.status
    );
    assert!(r.held.is_empty());
    assert_eq!((&r.forces, r.sweeps), (&plain.forces, plain.sweeps));
}

proptest::proptest! {
    #![proptest_config(proptest::prelude::ProptestConfig::with_cases(16))]
    /// Holding acts only after a failed solve: on boxes that converge it changes nothing.
    #[test]
    fn holding_never_touches_a_state_that_converges(
        nx in 3usize..9,
        ny in 3usize..9,
        jitter in 0.0..2e-3,
        seed in 0u64..1000,
    ) {
        let s = hexagonal(nx, ny, 0.005, jitter, 1e5, seed);
        let p = s.problem();
        let never = CdmOptions {
            hold_unbalanced: None,
            ..Default::default()
        };
        let a = solve(&p, &zero(s.contacts.len()), &never).unwrap();
        let b = solve(&p, &zero(s.contacts.len()), &CdmOptions::default()).unwrap();
        proptest::prop_assert_eq!(a.status, CdmStatus::Converged);
        proptest::prop_assert_eq!(a, b);
    }
}

#[test]
fn a_hold_limit_that_is_not_a_positive_distance_is_rejected() {
    let s = column(3, 0.01, 1e4);
    for bad in [0.0, -1e-3, f64::NAN, f64::INFINITY] {
        let o = CdmOptions {
            hold_unbalanced: Some(bad),
            ..Default::default()
        };
        let e = solve(&s.problem(), &zero(s.contacts.len()), &o).unwrap_err();
        assert!(e.to_string().contains("hold_unbalanced"), "{bad}: {e}");
    }
}
