//! Grain candidates from the Euclidean distance transform of the coarse grain mask.
//!
//! Every grain pixel gets its distance to the nearest void pixel (imageproc's exact EDT). A disk
//! has one maximum of this map at its centre, equal to its radius, and two disks in contact keep
//! their own maxima because the union's map dips at the contact: so one grain per maximum.
//! Maxima are the pixels not exceeded in their 3 x 3 neighbourhood with a value of at least the
//! minimum radius; non-maximum suppression takes them by decreasing value and drops any that
//! lies inside an already accepted disk (plateaus, ridges and the filled pockets between grains).

use image::{ImageBuffer, Luma};
use imageproc::distance_transform::euclidean_squared_distance_transform;
use rayon::prelude::*;

use super::binarise::Grid;

/// A grain candidate on the coarse grid: centre (coarse px, continuous) and EDT radius.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Candidate {
    pub x: f64,
    pub y: f64,
    pub radius: f64,
}

/// Squared distance of each foreground pixel to the nearest background pixel (0 on background).
pub fn distance_to_void(mask: &[bool], width: usize, height: usize) -> Grid<f64> {
    let void = ImageBuffer::<Luma<u8>, Vec<u8>>::from_fn(width as u32, height as u32, |x, y| {
        Luma([if mask[y as usize * width + x as usize] {
            0
        } else {
            255
        }])
    });
    let d2 = euclidean_squared_distance_transform(&void);
    Grid {
        width,
        height,
        data: d2.into_raw(),
    }
}

/// Local maxima of the distance map with value >= `min_radius` (coarse px).
fn local_maxima(d2: &Grid<f64>, min_radius: f64) -> Vec<Candidate> {
    let (w, h) = (d2.width, d2.height);
    let floor = min_radius * min_radius;
    (0..h)
        .into_par_iter()
        .flat_map_iter(|y| {
            (0..w).filter_map(move |x| {
                let v = d2.get(x, y);
                if v < floor {
                    return None;
                }
                for yy in y.saturating_sub(1)..(y + 2).min(h) {
                    for xx in x.saturating_sub(1)..(x + 2).min(w) {
                        if d2.get(xx, yy) > v {
                            return None;
                        }
                    }
                }
                Some(Candidate {
                    x: x as f64 + 0.5,
                    y: y as f64 + 0.5,
                    radius: v.sqrt(),
                })
            })
        })
        .collect()
}

/// Keep the maxima by decreasing radius, dropping any inside an accepted disk.
fn suppress(mut cands: Vec<Candidate>, width: usize, height: usize) -> Vec<Candidate> {
    cands.sort_by(|a, b| b.radius.total_cmp(&a.radius).then(a.y.total_cmp(&b.y)));
    let cell = cands.first().map_or(1.0, |c| c.radius.max(1.0));
    let nx = (width as f64 / cell).ceil() as usize + 1;
    let ny = (height as f64 / cell).ceil() as usize + 1;
    let mut grid: Vec<Vec<usize>> = vec![Vec::new(); nx * ny];
    let mut kept: Vec<Candidate> = Vec::new();
    for c in cands {
        let (gx, gy) = ((c.x / cell) as usize, (c.y / cell) as usize);
        // an accepted disk containing c has radius <= cell, so it sits in a neighbouring cell
        let inside = (gy.saturating_sub(1)..(gy + 2).min(ny)).any(|yy| {
            (gx.saturating_sub(1)..(gx + 2).min(nx)).any(|xx| {
                grid[yy * nx + xx].iter().any(|&k| {
                    let a: &Candidate = &kept[k];
                    (a.x - c.x).hypot(a.y - c.y) < a.radius
                })
            })
        });
        if !inside {
            grid[gy * nx + gx].push(kept.len());
            kept.push(c);
        }
    }
    kept
}

/// Move a candidate to the centroid of the mask within 0.8 of its radius, a few times: a disk's
/// neighbours in contact lie at least one radius from its centre, so the window sees this grain
/// alone and its centroid is the grain's centre, where the distance-map maximum may be pulled
/// off by the necks between grains in contact.
fn recentre(mask: &[bool], width: usize, height: usize, c: Candidate) -> Candidate {
    let reach = 0.8 * c.radius;
    let mut at = c;
    for _ in 0..5 {
        let (x0, x1) = (
            (at.x - reach).floor().max(0.0) as usize,
            ((at.x + reach).ceil() as usize).min(width),
        );
        let (y0, y1) = (
            (at.y - reach).floor().max(0.0) as usize,
            ((at.y + reach).ceil() as usize).min(height),
        );
        let (mut n, mut sx, mut sy) = (0.0, 0.0, 0.0);
        for y in y0..y1 {
            for x in x0..x1 {
                let (px, py) = (x as f64 + 0.5, y as f64 + 0.5);
                if mask[y * width + x] && (px - at.x).hypot(py - at.y) <= reach {
                    n += 1.0;
                    sx += px;
                    sy += py;
                }
            }
        }
        if n == 0.0 {
            break;
        }
        at = Candidate {
            x: sx / n,
            y: sy / n,
            radius: c.radius,
        };
    }
    at
}

/// One candidate per grain: distance-map maxima of at least `min_radius` (coarse px), moved to
/// the centroid of their own disk.
pub fn candidates(mask: &[bool], width: usize, height: usize, min_radius: f64) -> Vec<Candidate> {
    let d2 = distance_to_void(mask, width, height);
    suppress(local_maxima(&d2, min_radius), width, height)
        .into_par_iter()
        .map(|c| recentre(mask, width, height, c))
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn disks(w: usize, h: usize, list: &[(f64, f64, f64)]) -> Vec<bool> {
        (0..w * h)
            .map(|k| {
                let (x, y) = ((k % w) as f64 + 0.5, (k / w) as f64 + 0.5);
                list.iter().any(|&(cx, cy, r)| (x - cx).hypot(y - cy) < r)
            })
            .collect()
    }

    #[test]
    fn two_touching_disks_give_two_candidates_at_their_centres() {
        let list = [(30.0, 30.0, 15.0), (30.0 + 15.0 + 9.9, 31.0, 10.0)];
        let mask = disks(80, 60, &list);
        let c = candidates(&mask, 80, 60, 4.0);
        assert_eq!(c.len(), 2, "{c:?}");
        for &(x, y, r) in &list {
            let m = c
                .iter()
                .find(|k| (k.x - x).hypot(k.y - y) < 1.5)
                .unwrap_or_else(|| panic!("no candidate near ({x}, {y}): {c:?}"));
            assert!((m.radius - r).abs() < 1.5, "{m:?} vs r {r}");
        }
    }

    #[test]
    fn small_blobs_are_not_grains() {
        let mask = disks(40, 40, &[(20.0, 20.0, 3.0)]);
        assert!(candidates(&mask, 40, 40, 4.0).is_empty());
    }
}
