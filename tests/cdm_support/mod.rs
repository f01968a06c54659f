//! Hand-built scenes for the CDM tests and benchmark: a column of disks between walls, a
//! pyramid of three against its walls and hexagonal packings in a box, with an O(N^2)
//! gap-threshold contact detection.
// `benches/cdm.rs` includes this file too and uses only some of it.
#![allow(dead_code)]

use grainforce::forces::cdm::{CdmProblem, Material, WallStress};
use grainforce::frame::{Contact, Grain, WallSide, Walls};
use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64;

pub const MATERIAL: Material = Material {
    density_kg_m3: 700.0,
    rod_length_m: 0.06,
    mu: 0.5,
    mu_wall: 0.0,
};

/// A scene: grains, walls, detected contacts and the measured wall stress.
pub struct Scene {
    pub grains: Vec<Grain>,
    pub walls: Walls,
    pub contacts: Vec<Contact>,
    pub stress: WallStress,
    pub material: Material,
}

impl Scene {
    pub fn problem(&self) -> CdmProblem<'_> {
        CdmProblem {
            grains: &self.grains,
            contacts: &self.contacts,
            walls: self.walls,
            stress: self.stress,
            material: self.material,
            fixed_walls: [false; 4],
        }
    }
}

fn disk(x: f64, y: f64, r: f64) -> Grain {
    Grain {
        centre: [x, y],
        radius: r,
        theta: 0.0,
    }
}

/// Every grain-grain and grain-wall pair with a gap below `threshold` (m).
pub fn detect(grains: &[Grain], walls: &Walls, threshold: f64) -> Vec<Contact> {
    let mut out = Vec::new();
    for i in 0..grains.len() {
        for j in i + 1..grains.len() {
            let c = Contact::between_grains(i, &grains[i], j, &grains[j]);
            if c.gap < threshold {
                out.push(c);
            }
        }
        for w in WallSide::ALL {
            let c = Contact::with_wall(i, &grains[i], w, walls);
            if c.gap < threshold {
                out.push(c);
            }
        }
    }
    out
}

/// A vertical column of `n` disks of radius `r` from the bottom wall to the top wall; the
/// lateral walls are a radius away from the column, unloaded.
pub fn column(n: usize, r: f64, sigma_yy: f64) -> Scene {
    let grains: Vec<Grain> = (0..n)
        .map(|k| disk(0.0, r + 2.0 * r * k as f64, r))
        .collect();
    let walls = Walls {
        x_left: -2.0 * r,
        x_right: 2.0 * r,
        y_bottom: 0.0,
        y_top: 2.0 * r * n as f64,
    };
    loaded_from_above(grains, walls, sigma_yy, MATERIAL)
}

/// A scene of exactly touching grains (contacts detected to 1e-9 of the first radius) loaded
/// by `sigma_yy` on the bottom and top walls, none on the lateral ones.
fn loaded_from_above(grains: Vec<Grain>, walls: Walls, sigma_yy: f64, material: Material) -> Scene {
    Scene {
        contacts: detect(&grains, &walls, 1e-9 * grains[0].radius),
        grains,
        walls,
        stress: WallStress {
            sigma_xx_pa: 0.0,
            sigma_yy_pa: sigma_yy,
        },
        material,
    }
}

/// Three frictionless disks of radius `r` stacked in a pyramid: two on the bottom wall, each
/// against a lateral wall, and one on them whose contacts lie `alpha` (rad) off the vertical,
/// under the top wall; loaded by `sigma_yy` on the bottom and top (none on the lateral walls).
/// Statically determinate: the top contact carries F = sigma_yy x width x rod, the grain
/// pairs F / (2 cos alpha), the bottom wall F / 2 under each disk, each lateral wall the
/// thrust F tan(alpha) / 2.
pub fn pyramid(r: f64, alpha: f64, sigma_yy: f64) -> Scene {
    let width = 2.0 * r * (1.0 + 2.0 * alpha.sin());
    let top = r + 2.0 * r * alpha.cos();
    let grains = vec![
        disk(r, r, r),
        disk(width - r, r, r),
        disk(0.5 * width, top, r),
    ];
    let walls = Walls {
        x_left: 0.0,
        x_right: width,
        y_bottom: 0.0,
        y_top: top + r,
    };
    let frictionless = Material {
        mu: 0.0,
        ..MATERIAL
    };
    loaded_from_above(grains, walls, sigma_yy, frictionless)
}

/// A hexagonal packing of `nx` x `ny` disks of radius `r` touching a fitted box, radii
/// shrunk by a random fraction up to `jitter` (the contacts are still detected), loaded
/// isotropically by `sigma`.
pub fn hexagonal(nx: usize, ny: usize, r: f64, jitter: f64, sigma: f64, seed: u64) -> Scene {
    let mut rng = Pcg64::seed_from_u64(seed);
    let h = 3f64.sqrt() * r;
    let mut grains = Vec::with_capacity(nx * ny);
    for row in 0..ny {
        let shift = if row % 2 == 1 { r } else { 0.0 };
        for col in 0..nx {
            let shrink = 1.0 - jitter * rng.random::<f64>();
            grains.push(disk(
                r + shift + 2.0 * r * col as f64,
                r + h * row as f64,
                r * shrink,
            ));
        }
    }
    let walls = Walls {
        x_left: 0.0,
        x_right: (2 * nx + 1) as f64 * r,
        y_bottom: 0.0,
        y_top: 2.0 * r + h * (ny - 1) as f64,
    };
    Scene {
        contacts: detect(&grains, &walls, 2.0 * jitter * r + 1e-9 * r),
        grains,
        walls,
        stress: WallStress {
            sigma_xx_pa: sigma,
            sigma_yy_pa: sigma,
        },
        material: MATERIAL,
    }
}

/// State `state` of an MD experiment folder (machine.csv, truth/*.csv): the true contact list
/// as the detected network, the machine's stress, the synth material (density 700, rod
/// 0.06 m, mu 0.5, frictionless walls).
pub fn md_state(dir: &std::path::Path, state: usize) -> Result<Scene, Box<dyn std::error::Error>> {
    use grainforce::io::tables::{GrainRow, MachineRow, TruthContactRow, read_csv};
    let machine: Vec<MachineRow> = read_csv(&dir.join("machine.csv"))?;
    let m = machine.get(state).ok_or("no such state in machine.csv")?;
    let mut rows: Vec<GrainRow> = read_csv::<GrainRow>(&dir.join("truth/grains.csv"))?
        .into_iter()
        .filter(|r| r.state == state)
        .collect();
    rows.sort_by_key(|r| r.grain);
    let grains = rows
        .iter()
        .map(|r| disk(r.x_m, r.y_m, r.radius_m))
        .collect();
    let contacts = read_csv::<TruthContactRow>(&dir.join("truth/contacts.csv"))?
        .into_iter()
        .filter(|r| r.state == state)
        .map(|r| {
            Ok(Contact {
                i: r.i,
                j: r.j.parse::<grainforce::frame::Body>()?,
                point: [r.x_m, r.y_m],
                normal: [r.nx, r.ny],
                gap: r.gap_m,
            })
        })
        .collect::<Result<Vec<_>, String>>()?;
    Ok(Scene {
        grains,
        walls: m.walls(),
        contacts,
        stress: WallStress {
            sigma_xx_pa: m.sigma_xx_pa,
            sigma_yy_pa: m.sigma_yy_pa,
        },
        material: MATERIAL,
    })
}
