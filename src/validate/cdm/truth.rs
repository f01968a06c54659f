//! The section's ground truth: the MD scenes' states (frozen geometry, true network and
//! forces, the machine's walls and stresses) as CDM is given them and as they score it.

use super::Plan;
use crate::forces::cdm::{CdmProblem, Material, WallStress};
use crate::frame::{Contact, ContactForce, Grain};
use crate::io::tables::{GrainRow, MachineRow, TruthContactRow, read_csv};
use crate::synth::config::SynthConfig;
use crate::synth::snapshot::StateRow;
use crate::validate::Context;
use anyhow::Context as _;
use serde::de::DeserializeOwned;
use std::collections::{BTreeMap, BTreeSet};
use std::path::Path;

/// One state of a ground-truth scene: the frozen geometry and the true network (what CDM is
/// given), the true forces (what scores it) and the machine's walls and stresses.
#[derive(Debug, Clone)]
pub(super) struct TruthState {
    /// Vertical strain since the isotropic state (compression positive).
    pub(super) eps_yy: f64,
    /// Mean per-grain unbalance of the true forces (the MD state is not exactly static).
    pub(super) unbalanced_ratio: f64,
    pub(super) grains: Vec<Grain>,
    pub(super) contacts: Vec<Contact>,
    pub(super) truth: Vec<ContactForce>,
    pub(super) machine: MachineRow,
}

impl TruthState {
    /// The CDM problem of this state on a given contact network (its own, or a perturbed one).
    pub(super) fn problem<'a>(
        &'a self,
        contacts: &'a [Contact],
        material: Material,
    ) -> CdmProblem<'a> {
        CdmProblem {
            grains: &self.grains,
            contacts,
            walls: self.machine.walls(),
            stress: WallStress {
                sigma_xx_pa: self.machine.sigma_xx_pa,
                sigma_yy_pa: self.machine.sigma_yy_pa,
            },
            material,
            fixed_walls: [false; 4],
        }
    }
}

/// One MD case as the section uses it.
pub(super) struct Case {
    pub(super) kappa: f64,
    pub(super) material: Material,
    /// Normal contact stiffness of the MD (N/m per rod), for the overlap reference start.
    pub(super) k_n: f64,
    pub(super) states: BTreeMap<usize, TruthState>,
    /// The strain series, in order.
    pub(super) series: Vec<usize>,
}

impl Case {
    pub(super) fn state(&self, s: usize) -> &TruthState {
        &self.states[&s]
    }

    pub(super) fn isotropic(&self) -> &TruthState {
        self.state(0)
    }
}

/// The CDM material of a scene, from the synth TOML it was made with.
fn scene_material(dir: &Path) -> anyhow::Result<(Material, f64)> {
    let cfg = SynthConfig::load(&dir.join("synth.toml"))?;
    let t = &cfg.toml;
    Ok((
        Material {
            density_kg_m3: t.packing.density_kg_m3,
            rod_length_m: t.packing.rod_length_m,
            mu: t.contact.mu,
            mu_wall: t.contact.mu_wall,
        },
        t.contact.k_n_n_per_m,
    ))
}

/// The rows of a per-state CSV (state in the first column, rows sorted by state) whose state
/// is wanted, grouped by state; reading stops after the last wanted state.
pub fn rows_of_states<T: DeserializeOwned>(
    path: &Path,
    wanted: &BTreeSet<usize>,
) -> anyhow::Result<BTreeMap<usize, Vec<T>>> {
    let unreadable = || format!("{}: unreadable; regenerate the scene", path.display());
    let mut rdr = csv::Reader::from_path(path).with_context(unreadable)?;
    let headers = rdr.byte_headers().with_context(unreadable)?.clone();
    let last = wanted.last().copied().unwrap_or(0);
    let mut out: BTreeMap<usize, Vec<T>> = BTreeMap::new();
    let mut record = csv::ByteRecord::new();
    while rdr.read_byte_record(&mut record).with_context(unreadable)? {
        let state: usize = std::str::from_utf8(&record[0])
            .ok()
            .and_then(|s| s.parse().ok())
            .with_context(unreadable)?;
        if state > last {
            break;
        }
        if wanted.contains(&state) {
            let row: T = record
                .deserialize(Some(&headers))
                .with_context(unreadable)?;
            out.entry(state).or_default().push(row);
        }
    }
    Ok(out)
}

/// States `wanted` of the ground-truth experiment in `dir` (machine.csv and truth/).
fn load_truth_states(
    dir: &Path,
    wanted: &BTreeSet<usize>,
) -> anyhow::Result<BTreeMap<usize, TruthState>> {
    let rows: Vec<StateRow> = read_csv(&dir.join("truth/states.csv"))?;
    let machine: Vec<MachineRow> = read_csv(&dir.join("machine.csv"))?;
    let mut grains = rows_of_states::<GrainRow>(&dir.join("truth/grains.csv"), wanted)?;
    let mut contacts = rows_of_states::<TruthContactRow>(&dir.join("truth/contacts.csv"), wanted)?;
    let mut out = BTreeMap::new();
    for &s in wanted {
        let (Some(row), Some(m)) = (rows.get(s), machine.get(s)) else {
            anyhow::bail!("{}: no state {s}; regenerate the scene", dir.display());
        };
        let g = grains.remove(&s).unwrap_or_default();
        let c = contacts.remove(&s).unwrap_or_default();
        out.insert(s, truth_state(row, m.clone(), g, c)?);
    }
    Ok(out)
}

fn truth_state(
    row: &StateRow,
    machine: MachineRow,
    mut grains: Vec<GrainRow>,
    contacts: Vec<TruthContactRow>,
) -> anyhow::Result<TruthState> {
    grains.sort_by_key(|g| g.grain);
    let contact = |r: &TruthContactRow| -> anyhow::Result<Contact> {
        Ok(Contact {
            i: r.i,
            j: r.j.parse().map_err(anyhow::Error::msg)?,
            point: [r.x_m, r.y_m],
            normal: [r.nx, r.ny],
            gap: r.gap_m,
        })
    };
    Ok(TruthState {
        eps_yy: row.eps_yy,
        unbalanced_ratio: row.unbalanced_ratio,
        grains: grains
            .iter()
            .map(|g| Grain {
                centre: [g.x_m, g.y_m],
                radius: g.radius_m,
                theta: g.theta_rad,
            })
            .collect(),
        contacts: contacts
            .iter()
            .map(contact)
            .collect::<anyhow::Result<_>>()?,
        truth: contacts
            .iter()
            .map(|r| ContactForce {
                fn_: r.fn_n,
                ft: r.ft_n,
            })
            .collect(),
        machine,
    })
}

/// `n` states evenly spaced over `0..count`, the first and last included.
pub(super) fn spaced(count: usize, n: usize) -> Vec<usize> {
    if count <= 1 || n <= 1 {
        return vec![0];
    }
    let mut v: Vec<usize> = (0..n).map(|k| k * (count - 1) / (n - 1)).collect();
    v.dedup();
    v
}

pub(super) fn load_case(
    ctx: &Context,
    name: &str,
    kappa: f64,
    plan: &Plan,
) -> anyhow::Result<Case> {
    let dir = ctx.scene(name)?;
    let count = read_csv::<MachineRow>(&dir.join("machine.csv"))?.len();
    let series = spaced(count, plan.strain_states);
    let mut wanted: BTreeSet<usize> = series.iter().copied().collect();
    wanted.extend(0..=plan.history_states.min(count.saturating_sub(1)));
    let (material, k_n) = scene_material(&dir)?;
    Ok(Case {
        kappa,
        material,
        k_n,
        states: load_truth_states(&dir, &wanted)?,
        series,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn spaced_states_cover_the_loading() {
        assert_eq!(spaced(251, 6), vec![0, 50, 100, 150, 200, 250]);
        assert_eq!(spaced(3, 10), vec![0, 1, 2]);
        assert_eq!(spaced(1, 10), vec![0]);
    }
}
