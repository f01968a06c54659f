//! Per-contact CDM force uncertainty (beyond the paper): Monte-Carlo propagation of the
//! geometry's measurement error.
//!
//! What makes a CDM force from pictures wrong is mostly the geometry it was solved on: a gap
//! measured to about `gap_sigma_px` decides whether a near pair is a contact, and the normals
//! and lever arms come from measured centres. A spread over random Gauss-Seidel orders on the
//! one measured network sees none of that (on a network with no static solution the
//! associated law ends at nearly the same forces from any order: 100x below the actual error
//! on the 1852-grain pictures). So each member here re-draws the geometry within its error
//! and solves it again as the main solve did:
//! - every found grain's centre moves by N(0, s_c) along x and along y and its radius by
//!   N(0, s_r) (`cdm.radius_sigma_px`, the centres taking the rest; by default both
//!   gap_sigma / 2), so that a gap (two centres along the normal, two radii) scatters by
//!   gap_sigma, the measured gap uncertainty of detection;
//! - a grain placed by its neighbours' motion (lost in the state, `placed_sigma_px` in
//!   grains.csv) moves further by its own placement error, N(0, placed_sigma) per axis;
//! - contacts are detected again with the experiment's threshold, so pairs near it come and go;
//! - the member starts as the main solve does (a CEM start, whose forces belong to the main
//!   network, starts from zero; an overlap start takes its own re-drawn overlaps with the main
//!   solve's shrinkage) and sweeps in a random order of its own;
//! - its forces are mapped back to the main network by pair (a contact the member did not
//!   find carries 0 there), and the spread is their standard deviation per contact.
//!
//! The same members give the spread of the state's fabric and force anisotropies
//! ([`crate::mechanics::fabric`], over each member's own load-bearing grain-grain contacts): the
//! RMS distance of each member's a_c, a_n, a_t (as doubled-angle vectors) from their mean; and
//! that of its strong and weak force networks ([`crate::mechanics::force_networks`]: the strong
//! network's share of the contacts and of p, the weak network's q / p), and that of each
//! grain's mean stress ([`crate::mechanics::grain_stress`], on the member's own radii and
//! contacts), and that of the state's Weber stress ([`crate::mechanics::weber_stress`]): where
//! CDM holds walls fixed, the spread of the stress it infers on them.
//!
//! With `gap_sigma_px = 0` the geometry is not moved and only the sweep order varies, which
//! samples the indeterminacy of a hyperstatic network from a zero start.

use super::run::{PipelineError, contacts_of_found, stage_error, warm_start};
use crate::config::Experiment;
use crate::forces::cdm::overlaps::redraw;
use crate::forces::cdm::{self, CdmOptions, CdmProblem, SweepOrder};
use crate::frame::{Body, Contact, ContactForce, Grain};
use crate::mechanics::fabric::{Anisotropies, Harmonic, anisotropies, grain_grain, load_bearing};
use crate::mechanics::force_networks::{ForceNetworks, force_networks};
use crate::mechanics::grain_stress::grain_stresses;
use crate::mechanics::weber_stress;
use rand::SeedableRng;
use rand_distr::{Distribution, StandardNormal};
use rand_pcg::Pcg64;
use rayon::prelude::*;
use std::collections::HashMap;

/// What the members of a state's uncertainty ensemble spread over.
#[derive(Debug, Clone, PartialEq)]
pub struct Spread {
    /// Standard deviation of fn and ft per contact of the main network.
    pub forces: Vec<ContactForce>,
    /// RMS deviation of a_c, a_n, a_t from the members' mean (None if a member had none).
    pub anisotropies: Option<[f64; 3]>,
    /// RMS deviation of the strong network's share of the contacts and of p, and of the weak
    /// network's q / p (None if a member had none).
    pub networks: Option<[f64; 3]>,
    /// Standard deviation of each grain's mean stress p (Pa, `mechanics::grain_stress`) over
    /// the members, each on its own geometry and contacts; by grain index (None for fewer
    /// than two members).
    pub grain_p: Option<Vec<f64>>,
    /// Standard deviation of the Weber sigma_xx and sigma_yy (Pa) over the members (None for
    /// fewer than two).
    pub weber: Option<[f64; 2]>,
}

/// What one member gives.
struct Member {
    /// Its forces on the main network.
    forces: Vec<ContactForce>,
    /// The anisotropies and force networks of its own load-bearing grain-grain contacts.
    anisotropies: Option<Anisotropies>,
    networks: Option<ForceNetworks>,
    /// Its grains' mean stresses (Pa, by grain index).
    grain_p: Vec<f64>,
    /// Its Weber sigma_xx and sigma_yy (Pa).
    weber: [f64; 2],
}

/// What the main network knows of some grains beyond the measurement error they all share.
#[derive(Debug, Clone, Copy, Default)]
pub struct GrainErrors<'a> {
    /// The contact threshold's widening (m, by grain id; empty for none).
    pub margin_m: &'a [f64],
    /// The placed grains' own position errors: (grain id, m per axis).
    pub placed_m: &'a [(usize, f64)],
}

/// The spread over `runs` members, each solved on a geometry re-drawn within the measurement
/// error and the placed grains' own (state `state`, for the seeds), its contacts detected
/// again with the main network's widening; an overlap start keeps the main solve's
/// shrinkage `overlap_beta`.
pub fn force_spread(
    e: &Experiment,
    problem: &CdmProblem,
    errors: GrainErrors,
    options: &CdmOptions,
    runs: usize,
    state: usize,
    overlap_beta: Option<f64>,
) -> Result<Spread, PipelineError> {
    let noise = e.cdm.geometry_noise(e.pixel_size_m);
    let members: Vec<Member> = (0..runs)
        .into_par_iter()
        .map(|m| {
            let seed = member_seed(e.cdm.seed, state, m);
            let grains = moved_further(redraw(problem.grains, noise, seed), errors.placed_m, seed);
            let contacts = contacts_of_found(&grains, &problem.walls, e, errors.margin_m)?;
            let member = CdmProblem {
                grains: &grains,
                contacts: &contacts,
                ..*problem
            };
            let o = CdmOptions {
                order: SweepOrder::Random { seed },
                ..*options
            };
            let fail = |err: cdm::CdmError| stage_error("cdm")(format!("state {state}: {err}"));
            let (start, _) = warm_start(e, &member, None, overlap_beta).map_err(fail)?;
            let result = cdm::solve(&member, &start, &o).map_err(fail)?;
            let loaded = load_bearing(&grain_grain(&grains, &contacts, &result.forces));
            let stresses = grain_stresses(&grains, &contacts, &result.forces, e.rod_length_m);
            let s = weber_stress(
                &grains,
                &contacts,
                &result.forces,
                &problem.walls,
                e.rod_length_m,
            );
            Ok(Member {
                forces: on_network(problem.contacts, &contacts, &result.forces),
                anisotropies: anisotropies(&loaded),
                networks: force_networks(&loaded),
                grain_p: stresses.iter().map(|s| s.p()).collect(),
                weber: [s[0][0], s[1][1]],
            })
        })
        .collect::<Result<_, PipelineError>>()?;
    let solutions: Vec<&[ContactForce]> = members.iter().map(|m| m.forces.as_slice()).collect();
    let anisotropies: Option<Vec<Anisotropies>> = members.iter().map(|m| m.anisotropies).collect();
    let networks: Option<Vec<ForceNetworks>> = members.iter().map(|m| m.networks).collect();
    Ok(Spread {
        forces: cdm::ensemble::moments(&solutions, problem.contacts.len()).1,
        anisotropies: anisotropies.as_deref().and_then(anisotropy_spread),
        networks: networks.as_deref().and_then(network_spread),
        grain_p: grain_spread(&members, problem.grains.len()),
        weber: weber_spread(&members),
    })
}

/// `grains` with each of `placed` (grain id, m per axis) moved by N(0, its error) along x and
/// y, drawn from a stream of `seed`'s own (the others' draws stay as without them).
fn moved_further(mut grains: Vec<Grain>, placed: &[(usize, f64)], seed: u64) -> Vec<Grain> {
    let mut rng = Pcg64::seed_from_u64(seed ^ 0x5EED_7A1D_0F9A_CE01);
    for &(g, sigma) in placed {
        let mut z = || -> f64 { sigma * Distribution::<f64>::sample(&StandardNormal, &mut rng) };
        let (dx, dy) = (z(), z());
        grains[g].centre = [grains[g].centre[0] + dx, grains[g].centre[1] + dy];
    }
    grains
}

/// The standard deviation of each grain's p over the members; None for fewer than two.
fn grain_spread(members: &[Member], grains: usize) -> Option<Vec<f64>> {
    (members.len() >= 2).then(|| {
        (0..grains)
            .map(|g| std_dev(&members.iter().map(|m| m.grain_p[g]).collect::<Vec<_>>()))
            .collect()
    })
}

/// The standard deviation of the Weber sigma_xx and sigma_yy over the members; None for fewer
/// than two.
fn weber_spread(members: &[Member]) -> Option<[f64; 2]> {
    (members.len() >= 2)
        .then(|| [0, 1].map(|a| std_dev(&members.iter().map(|m| m.weber[a]).collect::<Vec<_>>())))
}

/// The sample standard deviation of `v` (at least two values).
fn std_dev(v: &[f64]) -> f64 {
    let n = v.len() as f64;
    let mean = v.iter().sum::<f64>() / n;
    (v.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / (n - 1.0)).sqrt()
}

/// The standard deviation over the members of the strong network's share of the contacts and
/// of p and of the weak network's q / p; None for fewer than two members or where a member
/// has no weak q / p.
fn network_spread(members: &[ForceNetworks]) -> Option<[f64; 3]> {
    if members.len() < 2 {
        return None;
    }
    let weak_q: Option<Vec<f64>> = members.iter().map(|m| m.weak_q_over_p).collect();
    let of = |f: fn(&ForceNetworks) -> f64| std_dev(&members.iter().map(f).collect::<Vec<_>>());
    Some([
        of(|m| m.strong_contacts),
        of(|m| m.strong_p),
        std_dev(&weak_q?),
    ])
}

/// RMS distance of the members' a_c, a_n, a_t (doubled-angle vectors) from their mean; None
/// for fewer than two members.
fn anisotropy_spread(members: &[Anisotropies]) -> Option<[f64; 3]> {
    if members.len() < 2 {
        return None;
    }
    // the RMS distance of 2-vectors from their mean: the two components' deviations combined
    let rms = |f: fn(&Anisotropies) -> Harmonic| {
        let component =
            |i: usize| std_dev(&members.iter().map(|a| f(a).vector()[i]).collect::<Vec<_>>());
        component(0).hypot(component(1))
    };
    Some([rms(|a| a.fabric), rms(|a| a.normal), rms(|a| a.tangential)])
}

/// A seed per (run seed, state, member), far apart for neighbouring states and members.
fn member_seed(seed: u64, state: usize, member: usize) -> u64 {
    seed.wrapping_add(1)
        .wrapping_add((state as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15))
        .wrapping_add((member as u64).wrapping_mul(0xD1B5_4A32_D192_ED03))
}

/// A member's forces on the main network's contacts, matched by pair; 0 where the member
/// found no such contact.
fn on_network(main: &[Contact], member: &[Contact], forces: &[ContactForce]) -> Vec<ContactForce> {
    let index: HashMap<(usize, Body), usize> = member
        .iter()
        .enumerate()
        .map(|(k, c)| ((c.i, c.j), k))
        .collect();
    main.iter()
        .map(|c| {
            index
                .get(&(c.i, c.j))
                .map_or_else(ContactForce::default, |&k| forces[k])
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::forces::cdm::overlaps::GeometryNoise;
    use crate::frame::{Grain, Vec2, WallSide};

    fn disk(centre: Vec2, radius: f64) -> Grain {
        Grain {
            centre,
            radius,
            theta: 0.0,
        }
    }

    #[test]
    fn a_redrawn_gap_scatters_by_gap_sigma() {
        // two disks 1 mm apart: the gap of each redraw, over many draws
        let base = [disk([0.0, 0.0], 0.01), disk([0.021, 0.0], 0.01)];
        let sigma = 1e-5;
        let gaps: Vec<f64> = (0..4000)
            .map(|k| {
                let g = redraw(&base, GeometryNoise::even(sigma), k);
                Contact::between_grains(0, &g[0], 1, &g[1]).gap
            })
            .collect();
        let mean = gaps.iter().sum::<f64>() / gaps.len() as f64;
        let sd = (gaps.iter().map(|g| (g - mean).powi(2)).sum::<f64>() / gaps.len() as f64).sqrt();
        assert!((mean - 1e-3).abs() < 1e-6, "{mean}");
        assert!((sd / sigma - 1.0).abs() < 0.05, "{sd}");
        // nothing moves without an uncertainty, and a lost grain stays lost
        assert_eq!(redraw(&base, GeometryNoise::default(), 3), base.to_vec());
        let lost = [disk([f64::NAN, f64::NAN], f64::NAN)];
        assert!(
            redraw(&lost, GeometryNoise::even(1e-5), 3)[0]
                .radius
                .is_nan()
        );
    }

    #[test]
    fn a_placed_grain_scatters_by_its_own_error_too() {
        // grain 1 placed with 3e-5 m per axis on top of the shared 1e-5 m of each centre
        let base = [disk([0.0, 0.0], 0.01), disk([0.021, 0.0], 0.01)];
        let noise = GeometryNoise {
            centre_m: 1e-5,
            radius_m: 0.0,
        };
        let draws = 4000;
        let (mut shared, mut own) = (0.0, 0.0);
        for k in 0..draws {
            let plain = redraw(&base, noise, k);
            let g = moved_further(plain.clone(), &[(1, 3e-5)], k);
            assert_eq!(g[0], plain[0], "the others draw as without placed grains");
            shared += (g[0].centre[0] - base[0].centre[0]).powi(2);
            own += (g[1].centre[1] - base[1].centre[1]).powi(2);
        }
        let rms = |v: f64| (v / draws as f64).sqrt();
        assert!((rms(shared) / 1e-5 - 1.0).abs() < 0.05, "{}", rms(shared));
        let both = (1e-5f64.powi(2) + 3e-5f64.powi(2)).sqrt();
        assert!((rms(own) / both - 1.0).abs() < 0.05, "{}", rms(own));
        assert_eq!(moved_further(base.to_vec(), &[], 3), base.to_vec());
    }

    #[test]
    fn member_forces_map_by_pair_and_missing_contacts_carry_zero() {
        let g = [
            disk([0.0, 0.0], 0.01),
            disk([0.02, 0.0], 0.01),
            disk([0.0, 0.02], 0.01),
        ];
        let a = Contact::between_grains(0, &g[0], 1, &g[1]);
        let b = Contact::between_grains(0, &g[0], 2, &g[2]);
        let mut w = a;
        w.j = Body::Wall(WallSide::Left);
        let main = [a, b, w];
        let member = [w, a];
        let f = |x: f64| ContactForce { fn_: x, ft: -x };
        let mapped = on_network(&main, &member, &[f(3.0), f(5.0)]);
        assert_eq!(mapped, vec![f(5.0), ContactForce::default(), f(3.0)]);
    }

    #[test]
    fn the_weber_spread_is_the_members_sample_deviation_per_axis() {
        let member = |sxx: f64, syy: f64| Member {
            forces: Vec::new(),
            anisotropies: None,
            networks: None,
            grain_p: Vec::new(),
            weber: [sxx, syy],
        };
        // sxx 1, 3: mean 2, sample deviation sqrt(2); syy alike
        let spread = weber_spread(&[member(1.0, 5.0), member(3.0, 5.0)]).unwrap();
        assert!((spread[0] - 2f64.sqrt()).abs() < 1e-12, "{spread:?}");
        assert_eq!(spread[1], 0.0);
        assert_eq!(weber_spread(&[member(1.0, 5.0)]), None);
    }

    #[test]
    fn members_of_neighbouring_states_draw_apart() {
        assert_ne!(member_seed(1, 0, 1), member_seed(1, 1, 0));
        assert_ne!(
            redraw_first(member_seed(1, 0, 0)),
            redraw_first(member_seed(1, 0, 1))
        );
    }

    fn redraw_first(seed: u64) -> Vec2 {
        redraw(&[disk([0.0, 0.0], 0.01)], GeometryNoise::even(2e-5), seed)[0].centre
    }
}
