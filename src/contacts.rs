//! Contact detection: which grains touch each other or a wall, from geometry alone.
//!
//! Two disks are in contact when their surface gap |x_i - x_j| - (R_i + R_j) is below a
//! threshold (given in px, m or as a fraction of the mean radius, [`GapThreshold`]); a disk
//! touches a wall when its gap to the wall's face is below the same threshold. Candidate pairs
//! come from a uniform neighbour grid ([`NeighbourGrid`]) whose cells are as wide as the
//! largest interaction distance, so detection is O(N) instead of the O(N^2) of all pairs.
//!
//! The perturbation tool of the paper's Fig. 6 ([`add_contacts`], [`remove_contacts`]) adds
//! the nearest non-contacts, removes the loosest contacts ([`remove_loosest_contacts`], as a
//! smaller threshold would) or random ones, to measure how inferred forces react
//! to a badly detected network.
//!
//! [`walls`] checks machine.csv's walls against the grains nearest them (a wall whose zero is
//! not registered to the pictures loses its contacts) and can place them there.

pub mod walls;

use crate::frame::{Body, Contact, Grain, WallSide, Walls};
use rand::SeedableRng;
use serde::{Deserialize, Serialize};

/// Errors of contact detection; each says what to change.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum ContactError {
    #[error(
        "the contact gap threshold is given in px but the pixel size is unknown; give it in m \
         (gap_threshold = {{ m = ... }}) or as a fraction of the mean radius"
    )]
    NoPixelSize,
    #[error("the contact gap threshold {0} is not a finite number; set a finite value")]
    NotFinite(f64),
    #[error("a perturbation of {0} % is outside [0, 100]; give a percentage in that range")]
    BadPercentage(f64),
}

/// The gap below which two surfaces are in contact, in the unit the user chose (TOML:
/// `gap_threshold = { px = 0.5 }`, `{ m = 2e-5 }` or `{ radius_fraction = 0.02 }`).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case", deny_unknown_fields)]
pub enum GapThreshold {
    /// Pixels of the pictures.
    Px(f64),
    /// Metres.
    M(f64),
    /// Fraction of the mean grain radius.
    RadiusFraction(f64),
}

impl GapThreshold {
    /// The threshold in metres, given the pixel size (if known) and the mean grain radius.
    pub fn metres(
        self,
        pixel_size_m: Option<f64>,
        mean_radius_m: f64,
    ) -> Result<f64, ContactError> {
        let m = match self {
            GapThreshold::Px(px) => px * pixel_size_m.ok_or(ContactError::NoPixelSize)?,
            GapThreshold::M(m) => m,
            GapThreshold::RadiusFraction(f) => f * mean_radius_m,
        };
        if m.is_finite() {
            Ok(m)
        } else {
            Err(ContactError::NotFinite(m))
        }
    }
}

/// Mean radius of a set of grains (0 for none).
pub fn mean_radius(grains: &[Grain]) -> f64 {
    if grains.is_empty() {
        return 0.0;
    }
    grains.iter().map(|g| g.radius).sum::<f64>() / grains.len() as f64
}

/// A uniform grid of points for fixed-radius neighbour queries: the points are bucketed by
/// cell (counting sort), and a query visits the 3 x 3 cells around a position.
#[derive(Debug, Clone)]
pub struct NeighbourGrid {
    origin: [f64; 2],
    cell: f64,
    nx: usize,
    ny: usize,
    /// `start[c]..start[c + 1]` indexes `items` for cell c.
    start: Vec<usize>,
    items: Vec<usize>,
}

impl NeighbourGrid {
    /// Bucket `points` into cells of side `cell` (> 0). The grid covers the points' bounding
    /// box; at most about one cell per point is allocated so sparse inputs stay cheap.
    pub fn new(points: &[[f64; 2]], cell: f64) -> NeighbourGrid {
        let (lo, hi) = bounding_box(points);
        let span = [(hi[0] - lo[0]).max(0.0), (hi[1] - lo[1]).max(0.0)];
        let max_cells = (points.len().max(1) * 4) as f64;
        let mut cell = cell.max(f64::MIN_POSITIVE);
        while (span[0] / cell + 1.0) * (span[1] / cell + 1.0) > max_cells {
            cell *= 2.0;
        }
        let nx = (span[0] / cell) as usize + 1;
        let ny = (span[1] / cell) as usize + 1;
        let mut grid = NeighbourGrid {
            origin: lo,
            cell,
            nx,
            ny,
            start: vec![0; nx * ny + 1],
            items: vec![0; points.len()],
        };
        let cells: Vec<usize> = points.iter().map(|p| grid.cell_of(*p)).collect();
        for &c in &cells {
            grid.start[c + 1] += 1;
        }
        for c in 0..nx * ny {
            grid.start[c + 1] += grid.start[c];
        }
        let mut fill = grid.start.clone();
        for (k, &c) in cells.iter().enumerate() {
            grid.items[fill[c]] = k;
            fill[c] += 1;
        }
        grid
    }

    fn coords(&self, p: [f64; 2]) -> (usize, usize) {
        let cx = ((p[0] - self.origin[0]) / self.cell).floor();
        let cy = ((p[1] - self.origin[1]) / self.cell).floor();
        (
            cx.clamp(0.0, (self.nx - 1) as f64) as usize,
            cy.clamp(0.0, (self.ny - 1) as f64) as usize,
        )
    }

    fn cell_of(&self, p: [f64; 2]) -> usize {
        let (cx, cy) = self.coords(p);
        cy * self.nx + cx
    }

    /// Call `visit(k)` for every point k in the 3 x 3 cells around `p`: a superset of the
    /// points within one cell side of `p`.
    pub fn for_each_near(&self, p: [f64; 2], mut visit: impl FnMut(usize)) {
        let (cx, cy) = self.coords(p);
        for y in cy.saturating_sub(1)..(cy + 2).min(self.ny) {
            for x in cx.saturating_sub(1)..(cx + 2).min(self.nx) {
                let c = y * self.nx + x;
                self.items[self.start[c]..self.start[c + 1]]
                    .iter()
                    .for_each(|&k| visit(k));
            }
        }
    }
}

fn bounding_box(points: &[[f64; 2]]) -> ([f64; 2], [f64; 2]) {
    let mut lo = [f64::INFINITY; 2];
    let mut hi = [f64::NEG_INFINITY; 2];
    for p in points {
        for a in 0..2 {
            lo[a] = lo[a].min(p[a]);
            hi[a] = hi[a].max(p[a]);
        }
    }
    if points.is_empty() {
        ([0.0; 2], [0.0; 2])
    } else {
        (lo, hi)
    }
}

/// Grain-grain pairs (i < j) whose surface gap is below `threshold_m`, sorted by (i, j).
pub fn grain_pairs(grains: &[Grain], threshold_m: f64) -> Vec<(usize, usize)> {
    widened_pairs(grains, threshold_m, &[])
}

/// Grain `i`'s margin (m): `margin_m[i]`, 0 where the slice ends.
fn margin(margin_m: &[f64], i: usize) -> f64 {
    margin_m.get(i).copied().unwrap_or(0.0)
}

/// Grain-grain pairs (i < j) whose surface gap is below `threshold_m` plus the larger margin
/// of the two grains, sorted by (i, j).
fn widened_pairs(grains: &[Grain], threshold_m: f64, margin_m: &[f64]) -> Vec<(usize, usize)> {
    let r_max = grains.iter().map(|g| g.radius).fold(0.0, f64::max);
    let widest = margin_m.iter().copied().fold(0.0, f64::max);
    let reach = 2.0 * r_max + (threshold_m + widest).max(0.0);
    let centres: Vec<[f64; 2]> = grains.iter().map(|g| g.centre).collect();
    let grid = NeighbourGrid::new(&centres, reach);
    let mut pairs = Vec::new();
    for (i, gi) in grains.iter().enumerate() {
        grid.for_each_near(gi.centre, |j| {
            let below = threshold_m + margin(margin_m, i).max(margin(margin_m, j));
            if j > i && surface_gap(gi, &grains[j]) < below {
                pairs.push((i, j));
            }
        });
    }
    pairs.sort_unstable();
    pairs
}

fn surface_gap(a: &Grain, b: &Grain) -> f64 {
    (b.centre[0] - a.centre[0]).hypot(b.centre[1] - a.centre[1]) - a.radius - b.radius
}

/// Every contact of a state: grain-grain pairs (i < j) then, per grain, its wall contacts;
/// sorted by (i, j) with walls after grains.
pub fn detect_contacts(grains: &[Grain], walls: &Walls, threshold_m: f64) -> Vec<Contact> {
    detect_contacts_widened(grains, walls, threshold_m, &[])
}

/// Every contact of a state, as [`detect_contacts`], where grain `i`'s gaps are tested
/// against `threshold_m + margin_m[i]` (a pair against the larger margin of its two grains;
/// grains past the slice's end have none). The pipeline widens the threshold about the
/// grains whose detected disk may be a few px off (`contacts.flagged_margin_px`): a contact
/// missed costs CDM far more than a spurious one, whose open gap carries little.
pub fn detect_contacts_widened(
    grains: &[Grain],
    walls: &Walls,
    threshold_m: f64,
    margin_m: &[f64],
) -> Vec<Contact> {
    let mut contacts: Vec<Contact> = widened_pairs(grains, threshold_m, margin_m)
        .into_iter()
        .map(|(i, j)| Contact::between_grains(i, &grains[i], j, &grains[j]))
        .collect();
    for (i, g) in grains.iter().enumerate() {
        let below = threshold_m + margin(margin_m, i);
        for side in WallSide::ALL {
            if walls.gap(side, g.centre, g.radius) < below {
                contacts.push(Contact::with_wall(i, g, side, walls));
            }
        }
    }
    contacts.sort_by_key(|c| (c.i, c.j));
    contacts
}

/// A perturbed network: the contacts and, for each, its index in the original list (None for
/// an added contact), so forces on the common contacts can be compared.
#[derive(Debug, Clone, PartialEq)]
pub struct Perturbed {
    pub contacts: Vec<Contact>,
    pub origin: Vec<Option<usize>>,
}

/// Number of contacts a perturbation of `percent` % of `n` contacts changes.
fn perturbation_count(n: usize, percent: f64) -> Result<usize, ContactError> {
    if !(0.0..=100.0).contains(&percent) {
        return Err(ContactError::BadPercentage(percent));
    }
    Ok((n as f64 * percent / 100.0).round() as usize)
}

/// Add `percent` % more contacts: the nearest non-contacts first (smallest surface gap,
/// grain-grain and grain-wall alike), as a larger detection threshold would. The original
/// contacts come first, in their order; fewer are added if the packing has too few
/// candidates within four largest radii.
pub fn add_contacts(
    grains: &[Grain],
    walls: &Walls,
    contacts: &[Contact],
    percent: f64,
) -> Result<Perturbed, ContactError> {
    let wanted = perturbation_count(contacts.len(), percent)?;
    let existing: std::collections::HashSet<(usize, Body)> =
        contacts.iter().map(|c| (c.i, c.j)).collect();
    let r_max = grains.iter().map(|g| g.radius).fold(0.0, f64::max);
    let max_gap = contacts.iter().map(|c| c.gap).fold(0.0, f64::max);
    let mut extra = 0.05 * r_max;
    let mut candidates = Vec::new();
    if wanted > 0 {
        loop {
            candidates = detect_contacts(grains, walls, max_gap + extra)
                .into_iter()
                .filter(|c| !existing.contains(&(c.i, c.j)))
                .collect::<Vec<_>>();
            if candidates.len() >= wanted || extra > 4.0 * r_max {
                break;
            }
            extra *= 2.0;
        }
    }
    candidates.sort_by(|a, b| a.gap.total_cmp(&b.gap).then((a.i, a.j).cmp(&(b.i, b.j))));
    candidates.truncate(wanted);
    let mut out = Perturbed {
        contacts: contacts.to_vec(),
        origin: (0..contacts.len()).map(Some).collect(),
    };
    out.origin.extend(candidates.iter().map(|_| None));
    out.contacts.extend(candidates);
    Ok(out)
}

/// Remove `percent` % of the contacts, chosen at random (seeded, reproducible); the kept
/// contacts stay in their original order.
pub fn remove_contacts(
    contacts: &[Contact],
    percent: f64,
    seed: u64,
) -> Result<Perturbed, ContactError> {
    let n_remove = perturbation_count(contacts.len(), percent)?;
    let mut rng = rand_pcg::Pcg64::seed_from_u64(seed);
    let mut removed = vec![false; contacts.len()];
    for k in rand::seq::index::sample(&mut rng, contacts.len(), n_remove) {
        removed[k] = true;
    }
    let kept: Vec<usize> = (0..contacts.len()).filter(|k| !removed[*k]).collect();
    Ok(Perturbed {
        contacts: kept.iter().map(|&k| contacts[k]).collect(),
        origin: kept.into_iter().map(Some).collect(),
    })
}

/// Remove `percent` % of the contacts, the loosest first (largest surface gap, i.e. smallest
/// overlap), as a smaller detection threshold would; the kept contacts stay in their order.
pub fn remove_loosest_contacts(
    contacts: &[Contact],
    percent: f64,
) -> Result<Perturbed, ContactError> {
    let n_remove = perturbation_count(contacts.len(), percent)?;
    let mut by_gap: Vec<usize> = (0..contacts.len()).collect();
    by_gap.sort_by(|&a, &b| contacts[b].gap.total_cmp(&contacts[a].gap).then(a.cmp(&b)));
    let mut removed = vec![false; contacts.len()];
    for &k in &by_gap[..n_remove] {
        removed[k] = true;
    }
    let kept: Vec<usize> = (0..contacts.len()).filter(|k| !removed[*k]).collect();
    Ok(Perturbed {
        contacts: kept.iter().map(|&k| contacts[k]).collect(),
        origin: kept.into_iter().map(Some).collect(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn naive(grains: &[Grain], walls: &Walls, threshold: f64) -> Vec<Contact> {
        naive_widened(grains, walls, threshold, &vec![0.0; grains.len()])
    }

    /// All pairs, each against the threshold plus the larger margin of its grains.
    fn naive_widened(
        grains: &[Grain],
        walls: &Walls,
        threshold: f64,
        margin: &[f64],
    ) -> Vec<Contact> {
        let mut out = Vec::new();
        for i in 0..grains.len() {
            for j in i + 1..grains.len() {
                if surface_gap(&grains[i], &grains[j]) < threshold + margin[i].max(margin[j]) {
                    out.push(Contact::between_grains(i, &grains[i], j, &grains[j]));
                }
            }
            for side in WallSide::ALL {
                if walls.gap(side, grains[i].centre, grains[i].radius) < threshold + margin[i] {
                    out.push(Contact::with_wall(i, &grains[i], side, walls));
                }
            }
        }
        out.sort_by_key(|c| (c.i, c.j));
        out
    }

    fn disk(x: f64, y: f64, r: f64) -> Grain {
        Grain {
            centre: [x, y],
            radius: r,
            theta: 0.0,
        }
    }

    const BOX: Walls = Walls {
        x_left: 0.0,
        x_right: 1.0,
        y_bottom: 0.0,
        y_top: 1.0,
    };

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(64))]
        #[test]
        fn grid_detection_equals_all_pairs(
            disks in prop::collection::vec((0.0..1.0f64, 0.0..1.0f64, 0.005..0.04f64), 0..300),
            threshold in -0.01..0.02f64,
        ) {
            let grains: Vec<Grain> = disks.iter().map(|&(x, y, r)| disk(x, y, r)).collect();
            prop_assert_eq!(detect_contacts(&grains, &BOX, threshold), naive(&grains, &BOX, threshold));
        }

        #[test]
        fn widened_grid_detection_equals_all_pairs_with_margins(
            disks in prop::collection::vec(
                (0.0..1.0f64, 0.0..1.0f64, 0.005..0.04f64, prop::option::of(0.0..0.03f64)),
                0..300,
            ),
            threshold in -0.01..0.02f64,
        ) {
            let grains: Vec<Grain> = disks.iter().map(|&(x, y, r, _)| disk(x, y, r)).collect();
            let margin: Vec<f64> = disks.iter().map(|d| d.3.unwrap_or(0.0)).collect();
            let widened = detect_contacts_widened(&grains, &BOX, threshold, &margin);
            prop_assert_eq!(&widened, &naive_widened(&grains, &BOX, threshold, &margin));
            // a margin only adds contacts, and only about its grains
            let plain = detect_contacts(&grains, &BOX, threshold);
            prop_assert!(plain.iter().all(|c| widened.contains(c)));
            for c in widened.iter().filter(|c| !plain.contains(c)) {
                let j = match c.j { Body::Grain(j) => margin[j], _ => 0.0 };
                prop_assert!(margin[c.i].max(j) > 0.0);
            }
        }
    }

    #[test]
    fn threshold_units_resolve_and_bad_ones_are_errors() {
        assert_eq!(GapThreshold::Px(2.0).metres(Some(1e-4), 0.01), Ok(2e-4));
        assert_eq!(GapThreshold::M(3e-5).metres(None, 0.01), Ok(3e-5));
        assert_eq!(
            GapThreshold::RadiusFraction(0.1).metres(None, 0.01),
            Ok(0.1 * 0.01)
        );
        assert_eq!(
            GapThreshold::Px(1.0).metres(None, 0.01),
            Err(ContactError::NoPixelSize)
        );
        assert!(GapThreshold::M(f64::NAN).metres(None, 0.01).is_err());
        #[derive(Deserialize)]
        struct Cfg {
            gap_threshold: GapThreshold,
        }
        let c: Cfg = toml::from_str("gap_threshold = { radius_fraction = 0.02 }").unwrap();
        assert_eq!(c.gap_threshold, GapThreshold::RadiusFraction(0.02));
        assert!(toml::from_str::<Cfg>("gap_threshold = { mm = 1 }").is_err());
    }

    #[test]
    fn touching_disks_and_walls_are_found_with_their_gaps() {
        let grains = vec![
            disk(0.1, 0.5, 0.1),
            disk(0.305, 0.5, 0.1),
            disk(0.7, 0.5, 0.1),
        ];
        let c = detect_contacts(&grains, &BOX, 0.01);
        let keys: Vec<(usize, Body)> = c.iter().map(|c| (c.i, c.j)).collect();
        assert_eq!(
            keys,
            vec![(0, Body::Grain(1)), (0, Body::Wall(WallSide::Left))]
        );
        assert!((c[0].gap - 0.005).abs() < 1e-12);
        assert!(detect_contacts(&grains, &BOX, 0.004).len() == 1);
    }

    fn lattice() -> (Vec<Grain>, Vec<Contact>) {
        // a 10 x 10 square lattice with a gap between neighbours growing along x
        let grains: Vec<Grain> = (0..100)
            .map(|k| {
                let (a, b) = ((k % 10) as f64, (k / 10) as f64);
                disk(0.05 + 0.1 * a + 0.0005 * a * a, 0.05 + 0.1 * b, 0.049)
            })
            .collect();
        let c = detect_contacts(&grains, &BOX, 0.0021);
        (grains, c)
    }

    #[test]
    fn adding_contacts_takes_the_nearest_non_contacts_first() {
        let (grains, c) = lattice();
        let p = add_contacts(&grains, &BOX, &c, 10.0).unwrap();
        let added = &p.contacts[c.len()..];
        assert_eq!(added.len(), (c.len() as f64 * 0.1).round() as usize);
        assert_eq!(&p.contacts[..c.len()], &c[..]);
        assert!(p.origin[c.len()..].iter().all(|o| o.is_none()));
        let worst_added = added.iter().map(|c| c.gap).fold(f64::MIN, f64::max);
        let all = detect_contacts(&grains, &BOX, 1.0);
        let skipped_nearer = all
            .iter()
            .filter(|a| !p.contacts.iter().any(|b| (b.i, b.j) == (a.i, a.j)))
            .any(|a| a.gap < worst_added);
        assert!(!skipped_nearer);
        assert!(add_contacts(&grains, &BOX, &c, 150.0).is_err());
    }

    #[test]
    fn removing_contacts_is_random_seeded_and_exact_in_count() {
        let (_, c) = lattice();
        let a = remove_contacts(&c, 20.0, 7).unwrap();
        let b = remove_contacts(&c, 20.0, 7).unwrap();
        let other = remove_contacts(&c, 20.0, 8).unwrap();
        assert_eq!(a, b);
        assert_ne!(a, other);
        assert_eq!(
            a.contacts.len(),
            c.len() - (c.len() as f64 * 0.2).round() as usize
        );
        for (k, o) in a.contacts.iter().zip(&a.origin) {
            assert_eq!(*k, c[o.unwrap()]);
        }
        assert!(a.origin.windows(2).all(|w| w[0] < w[1]));
    }

    #[test]
    fn removing_the_loosest_contacts_keeps_the_tightest() {
        let (_, c) = lattice();
        let p = remove_loosest_contacts(&c, 30.0).unwrap();
        assert_eq!(
            p.contacts.len(),
            c.len() - (c.len() as f64 * 0.3).round() as usize
        );
        let loosest_kept = p.contacts.iter().map(|c| c.gap).fold(f64::MIN, f64::max);
        let removed = c.iter().filter(|a| !p.contacts.contains(a));
        assert!(removed.into_iter().all(|r| r.gap >= loosest_kept));
        assert!(p.origin.windows(2).all(|w| w[0] < w[1]));
        assert!(remove_loosest_contacts(&c, -1.0).is_err());
    }
}
