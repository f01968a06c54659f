//! The initial packing: polydisperse disks placed at random, without overlap, in a box whose
//! size gives the configured (loose) packing fraction. Compression by the walls comes after
//! ([`super::protocols`]).
//!
//! Placement is random sequential addition, largest disks first (the small ones fill the gaps
//! the large ones leave), each candidate position checked against the placed disks through a
//! cell grid, so the cost is O(N) per disk at worst and O(1) on average.

use rand::Rng;
use rand::SeedableRng;
use rand_pcg::Pcg64;

use super::dem::Disk;
use crate::frame::{Vec2, Walls};

/// Random placement attempts per disk before giving up.
const ATTEMPTS: usize = 100_000;

/// Why the disks could not be placed.
#[derive(Debug, thiserror::Error, PartialEq)]
#[error(
    "could not place disk {index} (radius {radius} m) without overlap after {ATTEMPTS} tries; \
     lower packing.initial_packing_fraction"
)]
pub struct PlacementError {
    pub index: usize,
    pub radius: f64,
}

/// The box (lower-left corner at the origin) holding `disks` at packing fraction `phi`, with
/// height / width = `aspect`.
pub fn initial_box(disks: &[Disk], phi: f64, aspect: f64) -> Walls {
    let area: f64 = disks
        .iter()
        .map(|d| std::f64::consts::PI * d.radius * d.radius)
        .sum::<f64>()
        / phi;
    let width = (area / aspect).sqrt();
    Walls {
        x_left: 0.0,
        x_right: width,
        y_bottom: 0.0,
        y_top: width * aspect,
    }
}

/// Random non-overlapping centres for `disks` inside `walls` (disks touch no wall either).
pub fn place(disks: &[Disk], walls: &Walls, seed: u64) -> Result<Vec<Vec2>, PlacementError> {
    let mut rng = Pcg64::seed_from_u64(seed);
    let r_max = disks.iter().map(|d| d.radius).fold(0.0, f64::max);
    let cell = 2.0 * r_max;
    let nx = ((walls.width() / cell).ceil() as usize).max(1);
    let ny = ((walls.height() / cell).ceil() as usize).max(1);
    let mut cells: Vec<Vec<usize>> = vec![Vec::new(); nx * ny];
    let cell_of = |p: Vec2| {
        let cx = (((p[0] - walls.x_left) / cell) as usize).min(nx - 1);
        let cy = (((p[1] - walls.y_bottom) / cell) as usize).min(ny - 1);
        (cx, cy)
    };
    let mut order: Vec<usize> = (0..disks.len()).collect();
    order.sort_by(|a, b| disks[*b].radius.total_cmp(&disks[*a].radius));
    let mut centre = vec![[f64::NAN; 2]; disks.len()];
    for &i in &order {
        let r = disks[i].radius;
        let free = |p: Vec2, cells: &[Vec<usize>], centre: &[Vec2]| {
            let (cx, cy) = cell_of(p);
            for gy in cy.saturating_sub(1)..(cy + 2).min(ny) {
                for gx in cx.saturating_sub(1)..(cx + 2).min(nx) {
                    for &k in &cells[gy * nx + gx] {
                        let d = [centre[k][0] - p[0], centre[k][1] - p[1]];
                        let s = r + disks[k].radius;
                        if d[0] * d[0] + d[1] * d[1] < s * s {
                            return false;
                        }
                    }
                }
            }
            true
        };
        let spot = (0..ATTEMPTS).find_map(|_| {
            let p = [
                rng.random_range(walls.x_left + r..walls.x_right - r),
                rng.random_range(walls.y_bottom + r..walls.y_top - r),
            ];
            free(p, &cells, &centre).then_some(p)
        });
        let p = spot.ok_or(PlacementError {
            index: i,
            radius: r,
        })?;
        centre[i] = p;
        let (cx, cy) = cell_of(p);
        cells[cy * nx + cx].push(i);
    }
    Ok(centre)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn disks() -> Vec<Disk> {
        [0.004, 0.006, 0.007, 0.01]
            .iter()
            .flat_map(|r| {
                std::iter::repeat_n(
                    Disk {
                        radius: *r,
                        mass: 1.0,
                    },
                    50,
                )
            })
            .collect()
    }

    #[test]
    fn placement_has_no_overlap_and_stays_inside() {
        let d = disks();
        let walls = initial_box(&d, 0.45, 1.3);
        assert!((walls.height() / walls.width() - 1.3).abs() < 1e-12);
        let p = place(&d, &walls, 7).unwrap();
        for i in 0..d.len() {
            for side in crate::frame::WallSide::ALL {
                assert!(walls.gap(side, p[i], d[i].radius) >= 0.0);
            }
            for j in 0..i {
                let dist = (p[i][0] - p[j][0]).hypot(p[i][1] - p[j][1]);
                assert!(dist >= d[i].radius + d[j].radius, "{i} and {j} overlap");
            }
        }
    }

    #[test]
    fn an_impossible_packing_fraction_fails() {
        let d = disks();
        let walls = initial_box(&d, 0.95, 1.0);
        assert!(place(&d, &walls, 1).is_err());
    }
}
