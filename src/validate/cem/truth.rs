//! The section's ground truth: one MD scene as CEM sees it (grains per state, detected
//! contacts, true forces, the machine), read once, and the true tangential memory of state 0.

use crate::contacts::detect_contacts;
use crate::forces::cem::{CemParams, NormalLaw};
use crate::frame::{Contact, ContactForce, Grain, Vec2, Walls};
use crate::io::tables::{GrainRow, MachineRow, TruthContactRow, read_csv};
use crate::score::{ScoredContact, pair_key};
use crate::synth::config::SynthConfig;
use crate::synth::snapshot::StateRow;
use rayon::prelude::*;
use std::collections::{BTreeMap, HashMap};
use std::path::Path;

/// One MD experiment as CEM sees it, read once.
pub(super) struct Scene {
    pub(super) kappa: f64,
    pub(super) grains: Vec<Vec<Grain>>,
    pub(super) walls: Vec<Walls>,
    /// Detected from the truth geometry (gap < 0).
    pub(super) contacts: Vec<Vec<Contact>>,
    pub(super) truth: Vec<Vec<ScoredContact>>,
    /// Per state, grain id -> (centre, radius), for the scoring.
    pub(super) centres: Vec<BTreeMap<usize, (Vec2, f64)>>,
    /// Vertical strain eps_yy (compression positive).
    pub(super) strain: Vec<f64>,
    /// The machine's mean stress (Pa).
    pub(super) pressure: Vec<f64>,
    /// The MD's own unbalance per state, mean and largest |F_i| / <f_n> of the true forces:
    /// how far the state is from static, hence how much viscous damping its forces hold.
    pub(super) unbalance: Vec<f64>,
    pub(super) max_unbalance: Vec<f64>,
    pub(super) pixel_m: f64,
    pub(super) rod_length_m: f64,
    /// The MD's contact law as CEM parameters (overlap normal law, window 1).
    pub(super) law: CemParams,
}

/// Grains per state, indexed by their stable id.
fn grains_by_state(rows: &[GrainRow], states: usize) -> anyhow::Result<Vec<Vec<Grain>>> {
    let mut grains: Vec<Vec<Grain>> = vec![Vec::new(); states];
    for g in rows {
        let s = grains.get_mut(g.state).ok_or_else(|| {
            anyhow::anyhow!("truth/grains.csv has state {} beyond machine.csv", g.state)
        })?;
        if s.len() <= g.grain {
            s.resize(
                g.grain + 1,
                Grain {
                    centre: [0.0; 2],
                    radius: 0.0,
                    theta: 0.0,
                },
            );
        }
        s[g.grain] = Grain {
            centre: [g.x_m, g.y_m],
            radius: g.radius_m,
            theta: g.theta_rad,
        };
    }
    Ok(grains)
}

/// Truth contacts per state.
fn truth_by_state(path: &Path, states: usize) -> anyhow::Result<Vec<Vec<ScoredContact>>> {
    let mut truth: Vec<Vec<ScoredContact>> = vec![Vec::new(); states];
    for r in read_csv::<TruthContactRow>(path)? {
        let j = r.j.parse().map_err(anyhow::Error::msg)?;
        let s = truth.get_mut(r.state).ok_or_else(|| {
            anyhow::anyhow!("{}: state {} beyond machine.csv", path.display(), r.state)
        })?;
        s.push(ScoredContact {
            i: r.i,
            j,
            point: [r.x_m, r.y_m],
            normal: [r.nx, r.ny],
            fn_: r.fn_n,
            ft: r.ft_n,
        });
    }
    Ok(truth)
}

pub(super) fn load(dir: &Path, kappa: f64) -> anyhow::Result<Scene> {
    let cfg = SynthConfig::load(&dir.join("synth.toml"))?;
    let machine: Vec<MachineRow> = read_csv(&dir.join("machine.csv"))?;
    let states: Vec<StateRow> = read_csv(&dir.join("truth/states.csv"))?;
    anyhow::ensure!(
        states.len() == machine.len() && !states.is_empty(),
        "{}: truth/states.csv and machine.csv differ in length",
        dir.display()
    );
    let rows: Vec<GrainRow> = read_csv(&dir.join("truth/grains.csv"))?;
    let first = rows
        .first()
        .ok_or_else(|| anyhow::anyhow!("{}: truth/grains.csv is empty", dir.display()))?;
    let pixel_m = first.radius_m / first.radius_px;
    let grains = grains_by_state(&rows, machine.len())?;
    drop(rows);
    let truth = truth_by_state(&dir.join("truth/contacts.csv"), machine.len())?;
    let walls: Vec<Walls> = machine.iter().map(MachineRow::walls).collect();
    let contacts: Vec<Vec<Contact>> = grains
        .par_iter()
        .zip(&walls)
        .map(|(g, w)| detect_contacts(g, w, 0.0))
        .collect();
    let centres = grains
        .iter()
        .map(|g| {
            g.iter()
                .enumerate()
                .map(|(k, g)| (k, (g.centre, g.radius)))
                .collect()
        })
        .collect();
    let c = &cfg.toml.contact;
    Ok(Scene {
        kappa,
        grains,
        walls,
        contacts,
        truth,
        centres,
        strain: states.iter().map(|s| s.eps_yy).collect(),
        pressure: machine
            .iter()
            .map(|m| 0.5 * (m.sigma_xx_pa + m.sigma_yy_pa))
            .collect(),
        unbalance: states.iter().map(|s| s.unbalanced_ratio).collect(),
        max_unbalance: states.iter().map(|s| s.max_unbalanced_ratio).collect(),
        pixel_m,
        rod_length_m: cfg.toml.packing.rod_length_m,
        law: CemParams {
            k_n: c.k_n_n_per_m,
            k_t: c.k_t_ratio * c.k_n_n_per_m,
            mu: c.mu,
            mu_wall: c.mu_wall,
            normal: NormalLaw::Overlap,
            window: 1,
        },
    })
}

/// The true forces on the detected contacts of state 0: the memory built before the loading
/// (zero on a detected contact the MD does not list).
pub(super) fn true_memory(scene: &Scene) -> Vec<ContactForce> {
    let map: HashMap<_, _> = scene.truth[0]
        .iter()
        .map(|t| {
            let f = ContactForce {
                fn_: t.fn_,
                ft: t.ft,
            };
            (pair_key(t.i, t.j), f)
        })
        .collect();
    scene.contacts[0]
        .iter()
        .map(|c| map.get(&pair_key(c.i, c.j)).copied().unwrap_or_default())
        .collect()
}
