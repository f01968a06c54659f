//! CEM, the contact elasticity method (paper section 2.1, eq. 1): contact forces from the
//! measured kinematics through the linear spring-and-slider law of molecular dynamics.
//!
//! - Normal force from the overlap, f_n = k_n max(0, -gap), when overlaps are observable (as in
//!   simulations), or incrementally from the normal relative displacement,
//!   delta f_n = -k_n delta u_n, clamped at 0 (as in experiments, where a measured overlap is
//!   noise).
//! - Tangential force incremental, delta f_t = -k_t delta u_t, capped to [-mu f_n, mu f_n].
//! - delta u is the relative displacement at the contact point of j's material point with
//!   respect to i's, from both grains' displacements and rotations (a wall translates as
//!   machine.csv says). The geometry of the increment (contact point, normal, lever arms) is
//!   the midpoint configuration, so a rigid rotation of a pair makes no relative displacement
//!   to second order.
//! - Forces are kept as components in the contact's own frame (f = f_n n + f_t t): a stored
//!   tangential force turns with the contact frame as the pair rolls around each other.
//! - A contact new at a state starts from zero at the moment it closed: only the part of the
//!   increment after closure (linear interpolation of the gap) is loaded onto it. Optional
//!   initial forces give the tangential memory built before the first state.
//! - The strain window: CEM runs on every k-th state (0, k, 2k, ...), so the increments are k
//!   times wider (paper Fig. 2).
//!
//! Sign conventions are DESIGN.md's: n from i toward j, t = n rotated +90 degrees, the force
//! is the one i exerts on j, f_n >= 0 in compression. So j moving toward i (delta u_n < 0)
//! loads the contact, and j sliding along +t relative to i is resisted by f_t < 0.

use crate::frame::{Body, Contact, ContactForce, Grain, Vec2, WallSide, Walls};
use serde::{Deserialize, Serialize};
use std::collections::HashMap;

/// How the normal force is obtained.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum NormalLaw {
    /// f_n = k_n max(0, -gap): needs observable overlaps.
    Overlap,
    /// delta f_n = -k_n delta u_n from the measured kinematics, clamped at 0.
    Incremental,
}

/// Parameters of the CEM contact law.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CemParams {
    /// Normal stiffness k_n (N/m per rod).
    pub k_n: f64,
    /// Tangential stiffness k_t (N/m per rod).
    pub k_t: f64,
    /// Grain-grain friction coefficient.
    pub mu: f64,
    /// Grain-wall friction coefficient.
    pub mu_wall: f64,
    pub normal: NormalLaw,
    /// Strain window: use every `window`-th state (1 = every state).
    pub window: usize,
}

/// Errors of CEM; each says what is wrong with the input.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum CemError {
    #[error(
        "state {state} has {got} grains but state 0 has {expected}: CEM needs the same grains \
         (stable ids = indices) in every state"
    )]
    GrainCount {
        state: usize,
        got: usize,
        expected: usize,
    },
    #[error("contact {contact} of state {state} names grain {grain}, which does not exist")]
    BadGrain {
        state: usize,
        contact: usize,
        grain: usize,
    },
    #[error(
        "{got} initial forces for {expected} contacts of the first state; give one per contact"
    )]
    InitialForces { got: usize, expected: usize },
    #[error("the strain window must be at least 1 state")]
    ZeroWindow,
    #[error("k_n, k_t, mu and mu_wall must be finite and non-negative")]
    BadParams,
}

/// One state as CEM sees it: grains indexed by their stable id, walls, detected contacts.
#[derive(Debug, Clone, Copy)]
pub struct CemState<'a> {
    pub grains: &'a [Grain],
    pub walls: Walls,
    pub contacts: &'a [Contact],
}

/// The identity of a contact across states.
fn key(c: &Contact) -> (usize, Body) {
    (c.i, c.j)
}

/// Displacement of a wall's face between two machine readings (walls move normally only).
fn wall_displacement(side: WallSide, a: &Walls, b: &Walls) -> Vec2 {
    match side {
        WallSide::Left => [b.x_left - a.x_left, 0.0],
        WallSide::Right => [b.x_right - a.x_right, 0.0],
        WallSide::Bottom => [0.0, b.y_bottom - a.y_bottom],
        WallSide::Top => [0.0, b.y_top - a.y_top],
    }
}

/// Displacement of the material point of grain g at `point` (midpoint geometry), from the
/// centre's displacement and the rotation increment: du = dx + dtheta e_z x (point - x_mid).
fn material_displacement(a: &Grain, b: &Grain, point: Vec2) -> Vec2 {
    let mid = [
        0.5 * (a.centre[0] + b.centre[0]),
        0.5 * (a.centre[1] + b.centre[1]),
    ];
    let dth = b.theta - a.theta;
    let r = [point[0] - mid[0], point[1] - mid[1]];
    [
        b.centre[0] - a.centre[0] - dth * r[1],
        b.centre[1] - a.centre[1] + dth * r[0],
    ]
}

fn midpoint_grain(a: &Grain, b: &Grain) -> Grain {
    Grain {
        centre: [
            0.5 * (a.centre[0] + b.centre[0]),
            0.5 * (a.centre[1] + b.centre[1]),
        ],
        radius: 0.5 * (a.radius + b.radius),
        theta: 0.5 * (a.theta + b.theta),
    }
}

fn midpoint_walls(a: &Walls, b: &Walls) -> Walls {
    Walls {
        x_left: 0.5 * (a.x_left + b.x_left),
        x_right: 0.5 * (a.x_right + b.x_right),
        y_bottom: 0.5 * (a.y_bottom + b.y_bottom),
        y_top: 0.5 * (a.y_top + b.y_top),
    }
}

/// The relative displacement (normal, tangential) at contact `c` between two states:
/// j's material point with respect to i's, projected on the midpoint contact frame.
pub fn relative_displacement(c: &Contact, a: &CemState, b: &CemState) -> (f64, f64) {
    let (ia, ib) = (&a.grains[c.i], &b.grains[c.i]);
    let mi = midpoint_grain(ia, ib);
    let (mid, du_j) = match c.j {
        Body::Grain(j) => {
            let (ja, jb) = (&a.grains[j], &b.grains[j]);
            let mid = Contact::between_grains(c.i, &mi, j, &midpoint_grain(ja, jb));
            (mid, material_displacement(ja, jb, mid.point))
        }
        Body::Wall(side) => {
            let mid = Contact::with_wall(c.i, &mi, side, &midpoint_walls(&a.walls, &b.walls));
            (mid, wall_displacement(side, &a.walls, &b.walls))
        }
    };
    let du_i = material_displacement(ia, ib, mid.point);
    let du = [du_j[0] - du_i[0], du_j[1] - du_i[1]];
    let t = mid.tangent();
    (
        du[0] * mid.normal[0] + du[1] * mid.normal[1],
        du[0] * t[0] + du[1] * t[1],
    )
}

/// Fraction of the increment during which a contact absent from the previous state was
/// closed: 0 if it is still open, 1 if it was already closed, else from the gaps' linear
/// interpolation (gap_a > 0 > gap_b).
fn closed_fraction(gap_a: f64, gap_b: f64) -> f64 {
    if gap_b >= 0.0 {
        0.0
    } else if gap_a <= 0.0 {
        1.0
    } else {
        -gap_b / (gap_a - gap_b)
    }
}

/// Gap at state a of a contact of state b (the same pair in the previous geometry).
fn gap_before(c: &Contact, a: &CemState) -> f64 {
    match c.j {
        Body::Grain(j) => Contact::between_grains(c.i, &a.grains[c.i], j, &a.grains[j]).gap,
        Body::Wall(side) => a
            .walls
            .gap(side, a.grains[c.i].centre, a.grains[c.i].radius),
    }
}

/// Forces at the first state: from the overlaps (or zero for the incremental law) unless
/// initial forces are given; Coulomb cap applied.
fn first_forces(
    s: &CemState,
    p: &CemParams,
    initial: Option<&[ContactForce]>,
) -> Vec<ContactForce> {
    s.contacts
        .iter()
        .enumerate()
        .map(|(k, c)| {
            let given = initial.map(|f| f[k]).unwrap_or_default();
            let fn_ = match p.normal {
                NormalLaw::Overlap => p.k_n * (-c.gap).max(0.0),
                NormalLaw::Incremental => given.fn_.max(0.0),
            };
            coulomb(c, p, fn_, given.ft)
        })
        .collect()
}

fn coulomb(c: &Contact, p: &CemParams, fn_: f64, ft: f64) -> ContactForce {
    let mu = match c.j {
        Body::Grain(_) => p.mu,
        Body::Wall(_) => p.mu_wall,
    };
    let cap = mu * fn_;
    ContactForce {
        fn_,
        ft: ft.clamp(-cap, cap),
    }
}

/// One CEM step: the forces at state b from those at state a (`forces_a`, aligned with
/// a's contacts) and the kinematics between them. A contact with a grain that was not found
/// at state a (no finite position there: lost by tracking) has no measured increment: it
/// starts afresh, like a new contact, from zero (its overlap under the overlap law).
pub fn step(
    a: &CemState,
    forces_a: &[ContactForce],
    b: &CemState,
    p: &CemParams,
) -> Vec<ContactForce> {
    let memory: HashMap<(usize, Body), ContactForce> = a
        .contacts
        .iter()
        .zip(forces_a)
        .map(|(c, f)| (key(c), *f))
        .collect();
    b.contacts
        .iter()
        .map(|c| {
            let (du_n, du_t) = relative_displacement(c, a, b);
            let measured = du_n.is_finite() && du_t.is_finite();
            let (old, share) = match memory.get(&key(c)) {
                _ if !measured => (ContactForce::default(), 0.0),
                Some(f) => (*f, 1.0),
                None => (
                    ContactForce::default(),
                    closed_fraction(gap_before(c, a), c.gap),
                ),
            };
            let (du_n, du_t) = if measured { (du_n, du_t) } else { (0.0, 0.0) };
            let fn_ = match p.normal {
                NormalLaw::Overlap => p.k_n * (-c.gap).max(0.0),
                NormalLaw::Incremental => (old.fn_ - share * p.k_n * du_n).max(0.0),
            };
            coulomb(c, p, fn_, old.ft - share * p.k_t * du_t)
        })
        .collect()
}

fn validate(
    states: &[CemState],
    p: &CemParams,
    initial: Option<&[ContactForce]>,
) -> Result<(), CemError> {
    let ok = |x: f64| x.is_finite() && x >= 0.0;
    if !(ok(p.k_n) && ok(p.k_t) && ok(p.mu) && ok(p.mu_wall)) {
        return Err(CemError::BadParams);
    }
    if p.window == 0 {
        return Err(CemError::ZeroWindow);
    }
    let Some(first) = states.first() else {
        return Ok(());
    };
    if let Some(f) = initial
        && f.len() != first.contacts.len()
    {
        return Err(CemError::InitialForces {
            got: f.len(),
            expected: first.contacts.len(),
        });
    }
    let n = first.grains.len();
    for (state, s) in states.iter().enumerate() {
        if s.grains.len() != n {
            return Err(CemError::GrainCount {
                state,
                got: s.grains.len(),
                expected: n,
            });
        }
        for (contact, c) in s.contacts.iter().enumerate() {
            let j = match c.j {
                Body::Grain(j) => j,
                Body::Wall(_) => c.i,
            };
            if c.i.max(j) >= n {
                return Err(CemError::BadGrain {
                    state,
                    contact,
                    grain: c.i.max(j),
                });
            }
        }
    }
    Ok(())
}

/// CEM over a sequence: forces (aligned with each state's contacts) at states 0, k, 2k, ...
/// for a window k, None at the states in between. `initial` forces on the first state's
/// contacts give the tangential memory (and the incremental law's normal forces) built before.
pub fn cem_sequence(
    states: &[CemState],
    p: &CemParams,
    initial: Option<&[ContactForce]>,
) -> Result<Vec<Option<Vec<ContactForce>>>, CemError> {
    validate(states, p, initial)?;
    let mut out: Vec<Option<Vec<ContactForce>>> = vec![None; states.len()];
    let Some(first) = states.first() else {
        return Ok(out);
    };
    let mut prev = 0;
    let mut forces = first_forces(first, p, initial);
    for s in (p.window..states.len()).step_by(p.window) {
        let next = step(&states[prev], &forces, &states[s], p);
        out[prev] = Some(std::mem::replace(&mut forces, next));
        prev = s;
    }
    out[prev] = Some(forces);
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    const R: f64 = 0.01;
    const WALLS: Walls = Walls {
        x_left: -1.0,
        x_right: 1.0,
        y_bottom: -1.0,
        y_top: 1.0,
    };

    fn params(normal: NormalLaw) -> CemParams {
        CemParams {
            k_n: 1e7,
            k_t: 5e6,
            mu: 0.5,
            mu_wall: 0.0,
            normal,
            window: 1,
        }
    }

    fn disk(x: f64, y: f64, theta: f64) -> Grain {
        Grain {
            centre: [x, y],
            radius: R,
            theta,
        }
    }

    /// Two disks, i at the origin, j to its right, with an overlap of `overlap`.
    fn pair(overlap: f64, dy_j: f64, th_i: f64, th_j: f64) -> Vec<Grain> {
        vec![disk(0.0, 0.0, th_i), disk(2.0 * R - overlap, dy_j, th_j)]
    }

    fn contacts_of(g: &[Grain]) -> Vec<Contact> {
        vec![Contact::between_grains(0, &g[0], 1, &g[1])]
    }

    fn run(seq: &[Vec<Grain>], p: &CemParams) -> Vec<Option<Vec<ContactForce>>> {
        let cs: Vec<Vec<Contact>> = seq.iter().map(|g| contacts_of(g)).collect();
        let states: Vec<CemState> = seq
            .iter()
            .zip(&cs)
            .map(|(g, c)| CemState {
                grains: g,
                walls: WALLS,
                contacts: c,
            })
            .collect();
        cem_sequence(&states, p, None).unwrap()
    }

    #[test]
    fn normal_force_from_overlap_and_from_increments_agree_on_a_closing_pair() {
        let seq: Vec<Vec<Grain>> = (0..5)
            .map(|k| pair(1e-6 * k as f64, 0.0, 0.0, 0.0))
            .collect();
        for law in [NormalLaw::Overlap, NormalLaw::Incremental] {
            let f = run(&seq, &params(law));
            let last = f[4].as_ref().unwrap()[0];
            assert!((last.fn_ - 1e7 * 4e-6).abs() < 1e-6, "{law:?}: {last:?}");
            assert!(last.ft.abs() < 1e-9);
        }
    }

    #[test]
    fn sliding_j_along_t_gives_negative_tangential_force_up_to_coulomb() {
        // j moves by +dy (= +t, since n = +x) each step, overlap fixed at 2 um: fn = 20 N
        let seq: Vec<Vec<Grain>> = (0..4)
            .map(|k| pair(2e-6, 1e-7 * k as f64, 0.0, 0.0))
            .collect();
        let f = run(&seq, &params(NormalLaw::Overlap));
        let ft: Vec<f64> = f.iter().map(|s| s.as_ref().unwrap()[0].ft).collect();
        // small tangential motion also turns the normal: tolerance covers that O(dy^2) effect
        for (k, v) in ft.iter().enumerate() {
            assert!((v + 5e6 * 1e-7 * k as f64).abs() < 1e-3, "{k}: {v}");
        }
        let far: Vec<Vec<Grain>> = (0..3)
            .map(|k| pair(2e-6, 1e-5 * k as f64, 0.0, 0.0))
            .collect();
        let f = run(&far, &params(NormalLaw::Overlap));
        let last = f[2].as_ref().unwrap()[0];
        assert!((last.ft + 0.5 * last.fn_).abs() < 1e-9, "{last:?}");
    }

    #[test]
    fn rolling_without_sliding_and_rigid_rotation_make_no_tangential_force() {
        // equal and opposite spins roll the surfaces: no slip; a rigid rotation of the
        // pair around its midpoint (centres and spins alike) is no relative motion either
        let roll: Vec<Vec<Grain>> = (0..3)
            .map(|k| pair(2e-6, 0.0, 1e-3 * k as f64, -1e-3 * k as f64))
            .collect();
        let f = run(&roll, &params(NormalLaw::Overlap));
        assert!(f[2].as_ref().unwrap()[0].ft.abs() < 1e-9);
        let d = 2.0 * R - 2e-6;
        let rigid: Vec<Vec<Grain>> = (0..3)
            .map(|k| {
                let a = 1e-3 * k as f64;
                let h = 0.5 * d;
                vec![
                    disk(-h * a.cos() + h, -h * a.sin(), a),
                    disk(h * a.cos() + h, h * a.sin(), a),
                ]
            })
            .collect();
        let f = run(&rigid, &params(NormalLaw::Overlap));
        let last = f[2].as_ref().unwrap()[0];
        // the midpoint geometry leaves an O(dtheta^3) slip, k_t d dtheta^3 / 12 ~ 1e-5 N per
        // step; ignoring the rotation of the lever arms would give k_t d dtheta / 2 ~ 50 N
        assert!((last.fn_ - 20.0).abs() < 1e-6, "{last:?}");
        assert!(last.ft.abs() < 1e-4, "{last:?}");
    }

    #[test]
    fn same_spin_slides_the_surfaces_with_the_right_sign() {
        // both spin +dth: i's right surface moves +y, j's left surface moves -y, so j slides
        // along -t relative to i by 2 R dth: ft = +k_t 2 R dth
        let seq = vec![pair(1e-5, 0.0, 0.0, 0.0), pair(1e-5, 0.0, 1e-5, 1e-5)];
        let f = run(&seq, &params(NormalLaw::Overlap));
        let ft = f[1].as_ref().unwrap()[0].ft;
        let expect = 5e6 * 2.0 * (R - 0.5e-5) * 1e-5;
        assert!((ft - expect).abs() < 1e-6 * expect, "{ft} vs {expect}");
    }

    #[test]
    fn a_new_contact_loads_only_after_it_closes() {
        // gap +1 um then -1 um while sliding 2e-7: half the increment happens in contact
        let (ga, gb) = (pair(-1e-6, 0.0, 0.0, 0.0), pair(1e-6, 2e-7, 0.0, 0.0));
        let cb = contacts_of(&gb);
        let states = [
            CemState {
                grains: &ga,
                walls: WALLS,
                contacts: &[],
            },
            CemState {
                grains: &gb,
                walls: WALLS,
                contacts: &cb,
            },
        ];
        let f = cem_sequence(&states, &params(NormalLaw::Incremental), None).unwrap();
        let b = f[1].as_ref().unwrap()[0];
        // the slide also opens the gap by dy^2 / 2d ~ 1e-12 m: 1e-4 N tolerance
        assert!((b.fn_ - 1e7 * 1e-6).abs() < 1e-4, "{b:?}");
        assert!((b.ft + 5e6 * 1e-7).abs() < 1e-4, "{b:?}");
    }

    #[test]
    fn a_contact_after_a_state_where_its_grain_was_lost_starts_afresh() {
        // grain j not found at the first state (NaN place, no contact), back at the second
        let mut ga = pair(1e-6, 0.0, 0.0, 0.0);
        ga[1] = Grain {
            centre: [f64::NAN, f64::NAN],
            radius: f64::NAN,
            theta: f64::NAN,
        };
        let gb = pair(1e-6, 2e-7, 0.0, 0.0);
        let cb = contacts_of(&gb);
        let state = |grains, contacts| CemState {
            grains,
            walls: WALLS,
            contacts,
        };
        let states = [state(&ga, &[]), state(&gb, &cb)];
        for (law, fn_) in [
            (NormalLaw::Incremental, 0.0),
            (NormalLaw::Overlap, 1e7 * 1e-6),
        ] {
            let f = cem_sequence(&states, &params(law), None).unwrap();
            let b = f[1].as_ref().unwrap()[0];
            assert_eq!(b.ft, 0.0, "{law:?}: {b:?}");
            // the slide opens the gap by dy^2 / 2d ~ 1e-12 m: 1e-4 N tolerance
            assert!((b.fn_ - fn_).abs() < 1e-4, "{law:?}: {b:?}");
        }
    }

    #[test]
    fn the_window_skips_states_and_widens_the_increments() {
        let seq: Vec<Vec<Grain>> = (0..7)
            .map(|k| pair(2e-6, 1e-8 * k as f64, 0.0, 0.0))
            .collect();
        let mut p = params(NormalLaw::Overlap);
        p.window = 3;
        let f = run(&seq, &p);
        let present: Vec<bool> = f.iter().map(|s| s.is_some()).collect();
        assert_eq!(present, [true, false, false, true, false, false, true]);
        assert!((f[6].as_ref().unwrap()[0].ft + 5e6 * 6e-8).abs() < 1e-6);
    }

    #[test]
    fn wall_contacts_follow_the_moving_wall_and_initial_memory_is_kept() {
        let g = vec![disk(-1.0 + R - 1e-6, 0.0, 0.0)];
        let mut walls_b = WALLS;
        walls_b.x_left += 1e-6;
        let ca = vec![Contact::with_wall(0, &g[0], WallSide::Left, &WALLS)];
        let cb = vec![Contact::with_wall(0, &g[0], WallSide::Left, &walls_b)];
        let states = [
            CemState {
                grains: &g,
                walls: WALLS,
                contacts: &ca,
            },
            CemState {
                grains: &g,
                walls: walls_b,
                contacts: &cb,
            },
        ];
        let mut p = params(NormalLaw::Incremental);
        p.mu_wall = 0.3;
        let init = [ContactForce { fn_: 10.0, ft: 2.0 }];
        let f = cem_sequence(&states, &p, Some(&init)).unwrap();
        let b = f[1].as_ref().unwrap()[0];
        // the wall pushed 1 um into the grain: +10 N; ft kept, capped at 0.3 * 20 = 6
        assert!(
            (b.fn_ - 20.0).abs() < 1e-6 && (b.ft - 2.0).abs() < 1e-9,
            "{b:?}"
        );
        assert_eq!(
            cem_sequence(&states, &p, Some(&[])),
            Err(CemError::InitialForces {
                got: 0,
                expected: 1
            })
        );
    }

    #[test]
    fn inconsistent_states_are_typed_errors() {
        let g1 = pair(1e-6, 0.0, 0.0, 0.0);
        let g2 = vec![g1[0]];
        let c = contacts_of(&g1);
        let states = [
            CemState {
                grains: &g1,
                walls: WALLS,
                contacts: &c,
            },
            CemState {
                grains: &g2,
                walls: WALLS,
                contacts: &[],
            },
        ];
        let p = params(NormalLaw::Overlap);
        assert!(matches!(
            cem_sequence(&states, &p, None),
            Err(CemError::GrainCount { state: 1, .. })
        ));
        let mut bad = p;
        bad.window = 0;
        assert_eq!(
            cem_sequence(&states[..1], &bad, None),
            Err(CemError::ZeroWindow)
        );
    }
}
