//! Grains boxed in by their refined neighbours: the second look at candidates whose rim could
//! not be refined.
//!
//! A small grain in a dense packing touches four or five neighbours, whose rims block most of
//! its rays, and its coarse estimate (the distance map's maximum, pulled off by the blocks of
//! its rim) is then a few pixels off and small: from there its rim shows too few clean edge
//! points, while from its true disk it shows enough. Once the neighbours are refined, that disk
//! is the largest one that fits between them (and the walls): a grain in contact with its
//! neighbours fills the gap they leave, to its contact overlaps. So a candidate left
//! unrefined is moved to the largest disk in the gap about it; if that disk is at least the
//! minimum radius, is held in place on all sides (its touching neighbours leave no opening of
//! half a turn or more) and the coarse grain mask covers it (a pore is void), it is a grain,
//! refined from there, and kept (flagged unrefined) if its rim still cannot be fitted.

use super::Region;
use super::refine::{Disk, EdgeFit, RayParams, refine};
use crate::io::image::Picture;

/// The coarse grain mask: row-major, `width` blocks a row, `factor` px a block.
pub struct CoarseMask<'a> {
    pub data: &'a [bool],
    pub width: usize,
    pub factor: usize,
}

impl CoarseMask<'_> {
    /// Fraction of the blocks whose centres lie within `r` px of (u, v) that are grain.
    fn cover(&self, u: f64, v: f64, r: f64) -> f64 {
        let f = self.factor as f64;
        let height = self.data.len() / self.width;
        let span = |c: f64, n: usize| {
            let lo = ((c - r) / f).floor().max(0.0) as usize;
            lo..(((c + r) / f).ceil().max(0.0) as usize).min(n)
        };
        let (mut n, mut grain) = (0usize, 0usize);
        for y in span(v, height) {
            for x in span(u, self.width) {
                let (bu, bv) = ((x as f64 + 0.5) * f, (y as f64 + 0.5) * f);
                if (bu - u).hypot(bv - v) <= r {
                    n += 1;
                    grain += usize::from(self.data[y * self.width + x]);
                }
            }
        }
        if n == 0 { 0.0 } else { grain as f64 / n as f64 }
    }
}

/// What bounds a disk centred at (u, v): each neighbour's rim and each wall, as the room left
/// before it (px) and the direction it lies in (rad).
fn bounds<'a>(
    u: f64,
    v: f64,
    others: &'a [Disk],
    region: Option<&Region>,
) -> impl Iterator<Item = (f64, f64)> + 'a {
    use std::f64::consts::{FRAC_PI_2, PI};
    let walls = region.map(|g| {
        [
            (u - g.u_min, PI),
            (g.u_max - u, 0.0),
            (v - g.v_min, -FRAC_PI_2),
            (g.v_max - v, FRAC_PI_2),
        ]
    });
    others
        .iter()
        .map(move |o| ((o.u - u).hypot(o.v - v) - o.r, (o.v - v).atan2(o.u - u)))
        .chain(walls.into_iter().flatten())
}

/// Radius of the largest disk centred at (u, v) that overlaps no neighbour and no wall.
fn room(u: f64, v: f64, others: &[Disk], region: Option<&Region>) -> f64 {
    bounds(u, v, others, region)
        .map(|(d, _)| d)
        .fold(f64::INFINITY, f64::min)
}

/// The largest disk among `others` and the walls whose centre lies within `shift` of `start`
/// (pattern search on 32 directions, step halved down to 0.001 px); None if the search ends
/// on that limit (nothing holds the disk there).
fn widest_gap(
    start: (f64, f64),
    others: &[Disk],
    region: Option<&Region>,
    shift: f64,
) -> Option<Disk> {
    const DIRECTIONS: usize = 32;
    let (mut u, mut v) = start;
    let mut r = room(u, v, others, region);
    let mut step = 0.25 * shift;
    while step > 1e-3 {
        let best = (0..DIRECTIONS)
            .map(|k| {
                let a = 2.0 * std::f64::consts::PI * k as f64 / DIRECTIONS as f64;
                (u + step * a.cos(), v + step * a.sin())
            })
            .filter(|&(x, y)| (x - start.0).hypot(y - start.1) <= shift)
            .map(|(x, y)| (x, y, room(x, y, others, region)))
            .max_by(|a, b| a.2.total_cmp(&b.2))
            .filter(|b| b.2 > r);
        match best {
            Some((x, y, m)) => (u, v, r) = (x, y, m),
            None => step *= 0.5,
        }
    }
    ((u - start.0).hypot(v - start.1) < shift - 0.01).then_some(Disk { u, v, r })
}

/// Whether the disk's touching bounds (within 0.1 px) hold it on all sides: no opening
/// between consecutive ones of half a turn or more.
fn held(d: &Disk, others: &[Disk], region: Option<&Region>) -> bool {
    let mut dirs: Vec<f64> = bounds(d.u, d.v, others, region)
        .filter(|(room, _)| room - d.r < 0.1)
        .map(|(_, a)| a)
        .collect();
    dirs.sort_by(f64::total_cmp);
    let wrap = dirs
        .first()
        .zip(dirs.last())
        .map(|(a, b)| a + std::f64::consts::TAU - b);
    let widest = dirs
        .windows(2)
        .map(|w| w[1] - w[0])
        .chain(wrap)
        .fold(0.0, f64::max);
    dirs.len() >= 2 && widest < std::f64::consts::PI
}

/// The grain that the neighbours `others` (current disks) box in about the unrefined
/// candidate `seed`, and its refined rim if it shows one; None if no grain fits there.
pub fn boxed_grain(
    pic: &Picture,
    mask: &CoarseMask,
    seed: Disk,
    others: &[Disk],
    region: Option<&Region>,
    params: &RayParams,
    min_radius: f64,
) -> Option<(Disk, Option<EdgeFit>)> {
    let near: Vec<Disk> = others
        .iter()
        .filter(|o| (o.u - seed.u).hypot(o.v - seed.v) < o.r + 2.0 * seed.r)
        .copied()
        .collect();
    let disk = widest_gap((seed.u, seed.v), &near, region, 0.5 * seed.r)?;
    let block = mask.factor as f64;
    let grain = disk.r >= min_radius
        && held(&disk, &near, region)
        && mask.cover(disk.u, disk.v, disk.r - block) >= 0.9;
    grain.then(|| (disk, refine(pic, disk, &near, region, params)))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_widest_gap_between_three_touching_disks_is_their_inscribed_disk() {
        // three disks of radius 10 about the origin leave room for one of 2 / sqrt 3 - 1
        let ring: Vec<Disk> = (0..3)
            .map(|k| {
                let a = 2.0 * std::f64::consts::PI * k as f64 / 3.0 + 0.3;
                let d = 20.0 / 3f64.sqrt();
                Disk {
                    u: d * a.cos(),
                    v: d * a.sin(),
                    r: 10.0,
                }
            })
            .collect();
        let d = widest_gap((0.4, -0.3), &ring, None, 1.0).unwrap();
        let expected = 10.0 * (2.0 / 3f64.sqrt() - 1.0);
        assert!(
            d.u.hypot(d.v) < 0.01 && (d.r - expected).abs() < 0.01,
            "{d:?}"
        );
        assert!(held(&d, &ring, None));
        // two of them hold nothing: the search runs to its limit
        assert!(widest_gap((0.4, -0.3), &ring[..2], None, 1.0).is_none());
    }

    #[test]
    fn a_disk_is_held_only_if_no_opening_spans_half_a_turn() {
        let wall = Region {
            u_min: 0.0,
            u_max: 100.0,
            v_min: 0.0,
            v_max: 100.0,
            exact: None,
        };
        let d = Disk {
            u: 20.0,
            v: 50.0,
            r: 20.0,
        };
        // neighbours of radius 10 touching d in the direction a (rad)
        let at = |a: f64| Disk {
            u: d.u + 30.0 * a.cos(),
            v: d.v + 30.0 * a.sin(),
            r: 10.0,
        };
        let third = std::f64::consts::PI / 3.0;
        // the left wall and one neighbour opposite: d can slide up or down
        assert!(!held(&d, &[at(0.0)], Some(&wall)));
        assert!(held(&d, &[at(-third), at(third)], Some(&wall)));
        assert!(!held(&d, &[at(-third), at(third)], None));
    }
}
