//! CEM against MD ground truth on a small quasi-static biaxial run (36 disks, 100 snapshots
//! at the paper's strain increment 2e-5): with overlaps the normal forces are recovered
//! (r_n >= 0.999 at every state), with the true initial tangential forces as memory the
//! tangential ones too, and without memory r_t is lower (the paper's Fig. 2b effect). Also
//! k_n calibration from a wrong guess against the machine's pressure, and the two definitions
//! of the degree of hyperstaticity on the MD networks: eq. 3 with rattlers as the only
//! mechanisms, and the rank of the equilibrium matrix, agree on these generic packings.

use grainforce::contacts::detect_contacts;
use grainforce::forces::calibrate::{CalibrationTarget, calibrate_kn, weber_pressure};
use grainforce::forces::cem::{CemParams, CemState, NormalLaw, cem_sequence};
use grainforce::frame::{Contact, ContactForce, Grain, Walls};
use grainforce::io::tables::{GrainRow, MachineRow, TruthContactRow, read_csv};
use grainforce::mechanics::network::{equilibrium_rank, network_stats};
use grainforce::score::{ScoredContact, Side, score_state};
use grainforce::synth::{SynthOptions, run_text};
use std::collections::BTreeMap;

const K_N: f64 = 5e7;

const BIAXIAL: &str = r#"
seed = 11
[packing]
classes = [{ diameter_m = 0.008, count = 20 }, { diameter_m = 0.012, count = 12 }, { diameter_m = 0.020, count = 4 }]
[contact]
k_n_n_per_m = 5e7
mu = 0.5
mu_wall = 0.0
[isotropic]
kappa = 1000.0
[biaxial]
total_strain = 2e-3
inertial_number = 1e-4
[snapshots]
strain_increment = 2e-5
every = 1
[camera]
width_px = 300
margin_px = 10
"#;

struct Md {
    machine: Vec<MachineRow>,
    grains: Vec<Vec<Grain>>,
    truth: BTreeMap<usize, Vec<ScoredContact>>,
    _dir: tempfile::TempDir,
}

fn md() -> Md {
    let dir = tempfile::tempdir().unwrap();
    let s = run_text(BIAXIAL, "cem_md", dir.path(), SynthOptions::default()).unwrap();
    assert!(s.finished);
    let machine: Vec<MachineRow> = read_csv(&dir.path().join("machine.csv")).unwrap();
    let mut grains = vec![Vec::new(); machine.len()];
    for g in read_csv::<GrainRow>(&dir.path().join("truth/grains.csv")).unwrap() {
        assert_eq!(g.grain, grains[g.state].len(), "grains listed by id");
        grains[g.state].push(Grain {
            centre: [g.x_m, g.y_m],
            radius: g.radius_m,
            theta: g.theta_rad,
        });
    }
    let mut truth: BTreeMap<usize, Vec<ScoredContact>> = BTreeMap::new();
    for r in read_csv::<TruthContactRow>(&dir.path().join("truth/contacts.csv")).unwrap() {
        truth.entry(r.state).or_default().push(ScoredContact {
            i: r.i,
            j: r.j.parse().unwrap(),
            point: [r.x_m, r.y_m],
            normal: [r.nx, r.ny],
            fn_: r.fn_n,
            ft: r.ft_n,
        });
    }
    Md {
        machine,
        grains,
        truth,
        _dir: dir,
    }
}

fn params(normal: NormalLaw) -> CemParams {
    CemParams {
        k_n: K_N,
        k_t: K_N,
        mu: 0.5,
        mu_wall: 0.0,
        normal,
        window: 1,
    }
}

/// Truth forces on the detected contacts of state 0.
fn memory(contacts: &[Contact], truth: &[ScoredContact]) -> Vec<ContactForce> {
    let key = grainforce::score::pair_key;
    let map: BTreeMap<_, _> = truth
        .iter()
        .map(|t| {
            (
                key(t.i, t.j),
                ContactForce {
                    fn_: t.fn_,
                    ft: t.ft,
                },
            )
        })
        .collect();
    contacts.iter().map(|c| map[&key(c.i, c.j)]).collect()
}

/// (r_n, r_t) per state of a CEM run.
fn scores(
    md: &Md,
    contacts: &[Vec<Contact>],
    forces: &[Option<Vec<ContactForce>>],
) -> Vec<(Option<f64>, Option<f64>)> {
    forces
        .iter()
        .enumerate()
        .map(|(s, f)| {
            let f = f.as_ref().unwrap();
            let r: Vec<ScoredContact> = contacts[s]
                .iter()
                .zip(f)
                .map(|(c, f)| ScoredContact::new(c, f))
                .collect();
            let g: BTreeMap<usize, ([f64; 2], f64)> = md.grains[s]
                .iter()
                .enumerate()
                .map(|(k, g)| (k, (g.centre, g.radius)))
                .collect();
            let sc = score_state(
                s,
                "cem",
                &Side {
                    contacts: &r,
                    grains: &g,
                },
                &Side {
                    contacts: &md.truth[&s],
                    grains: &g,
                },
            );
            assert_eq!((sc.missed, sc.spurious), (0, 0), "state {s}");
            (sc.r_fn, sc.r_ft)
        })
        .collect()
}

#[test]
fn cem_recovers_md_forces_on_a_quasi_static_biaxial_run() {
    let md = md();
    let walls: Vec<Walls> = md.machine.iter().map(MachineRow::walls).collect();
    let contacts: Vec<Vec<Contact>> = md
        .grains
        .iter()
        .zip(&walls)
        .map(|(g, w)| detect_contacts(g, w, 0.0))
        .collect();
    let states: Vec<CemState> = md
        .grains
        .iter()
        .zip(&walls)
        .zip(&contacts)
        .map(|((g, w), c)| CemState {
            grains: g,
            walls: *w,
            contacts: c,
        })
        .collect();
    assert_eq!(states.len(), 101);

    let init = memory(&contacts[0], &md.truth[&0]);
    let with_memory = cem_sequence(&states, &params(NormalLaw::Overlap), Some(&init)).unwrap();
    let fresh = cem_sequence(&states, &params(NormalLaw::Overlap), None).unwrap();
    let incremental = cem_sequence(&states, &params(NormalLaw::Incremental), Some(&init)).unwrap();
    let (sm, sf, si) = (
        scores(&md, &contacts, &with_memory),
        scores(&md, &contacts, &fresh),
        scores(&md, &contacts, &incremental),
    );
    for (s, ((m, f), i)) in sm.iter().zip(&sf).zip(&si).enumerate() {
        assert!(m.0.unwrap() >= 0.999, "state {s}: r_n {:?}", m.0);
        assert!(m.1.unwrap() >= 0.99, "state {s}: r_t with memory {:?}", m.1);
        assert!(i.0.unwrap() >= 0.99, "state {s}: incremental r_n {:?}", i.0);
        if s > 0 {
            assert!(f.1.unwrap() < m.1.unwrap(), "state {s}: memory must help");
        }
    }

    for s in (0..states.len()).step_by(25) {
        let active = vec![true; contacts[s].len()];
        let eq3 = network_stats(&md.grains[s], &contacts[s], &active, &walls[s]).h_eq3;
        let rank = equilibrium_rank(&md.grains[s], &contacts[s], &active);
        assert_eq!(rank.h, eq3, "state {s}");
        assert!(rank.h > 0, "a frictional packing is hyperstatic");
    }

    let mut guess = params(NormalLaw::Overlap);
    guess.k_n = K_N / 3.0;
    guess.k_t = guess.k_n;
    let cem_p: Vec<Option<f64>> = cem_sequence(&states, &guess, None)
        .unwrap()
        .iter()
        .zip(&states)
        .map(|(f, s)| {
            f.as_ref()
                .map(|f| weber_pressure(s.grains, s.contacts, f, &s.walls, 0.06))
        })
        .collect();
    let machine_p: Vec<f64> = md
        .machine
        .iter()
        .map(|m| 0.5 * (m.sigma_xx_pa + m.sigma_yy_pa))
        .collect();
    for target in [
        CalibrationTarget::FirstCyclePeak,
        CalibrationTarget::LeastSquares,
    ] {
        let c = calibrate_kn(guess.k_n, 1.0, &cem_p, &machine_p, target).unwrap();
        assert!((c.k_n / K_N - 1.0).abs() < 0.01, "{target:?}: {c:?}");
    }
}
