//! The Verlet list: a cell grid over the box, each grain's neighbours within r_i + r_j + skin
//! in rows of its space-ordered index, rebuilt when grains may have moved half the skin, with
//! the tangential springs carried over to the pairs that persist.

use super::kernel::PairForce;
use super::{Dem, Disk};
use crate::frame::Vec2;

/// The Verlet list. Each pair within the cutoff is stored once, in the row of its lower grain:
/// grain i's pairs are `pair_j[pair_start[i]..pair_start[i+1]]` (j > i, sorted), each with its
/// tangential spring `ft` and damping coefficient `cn`. Each grain's full row,
/// `row[start[i]..start[i+1]]`, lists all its pairs in the order of the other grain's id (its
/// index in the caller's order, not the internal one), a pair index with [`SECOND`] set where
/// the grain is the pair's j. All indices here are internal ([`Dem`] keeps grains in space
/// order).
#[derive(Debug, Clone, Default)]
pub(super) struct NeighbourList {
    pub(super) pair_start: Vec<usize>,
    pair_i: Vec<u32>,
    pub(super) pair_j: Vec<u32>,
    pub(super) ft: Vec<f64>,
    pub(super) cn: Vec<f64>,
    pub(super) start: Vec<usize>,
    pub(super) row: Vec<u32>,
}

impl NeighbourList {
    /// The grain at the other end of full-row entry `e` (internal index).
    pub(super) fn other(&self, e: u32) -> usize {
        let p = (e & !SECOND) as usize;
        let other = if e & SECOND == 0 {
            self.pair_j[p]
        } else {
            self.pair_i[p]
        };
        other as usize
    }
}

/// Marks a full-row entry whose grain is the pair's j (the higher index).
pub(super) const SECOND: u32 = 1 << 31;

/// Scratch of the cell grid, kept between rebuilds.
#[derive(Debug, Clone, Default)]
pub(super) struct CellGrid {
    count: Vec<usize>,
    fill: Vec<usize>,
    items: Vec<u32>,
    cell_of: Vec<usize>,
}

/// Grains in the order of a row-major grid of cells one largest diameter wide (ties by id).
pub(super) fn space_order(disks: &[Disk], positions: &[Vec2]) -> Vec<u32> {
    let size = 2.0 * disks.iter().map(|d| d.radius).fold(0.0, f64::max);
    let low = |k: usize| positions.iter().map(|p| p[k]).fold(f64::INFINITY, f64::min);
    let (x0, y0) = (low(0), low(1));
    let cell = |p: &Vec2| {
        let c = |v: f64, v0: f64| ((v - v0) / size.max(f64::MIN_POSITIVE)).floor() as i64;
        (c(p[1], y0), c(p[0], x0))
    };
    let mut order: Vec<u32> = (0..positions.len() as u32).collect();
    order.sort_by_key(|&i| cell(&positions[i as usize]));
    order
}

impl Dem {
    /// Rebuild the Verlet list from a cell grid, carrying the tangential springs over.
    pub fn rebuild(&mut self) {
        std::mem::swap(&mut self.list, &mut self.old);
        let n = self.len();
        let r_max = self.radius.iter().cloned().fold(0.0, f64::max);
        let cell = 2.0 * r_max + self.skin;
        let walls = self.walls();
        let (x0, y0) = (
            walls.x_left.min(walls.x_right),
            walls.y_bottom.min(walls.y_top),
        );
        let nx = ((walls.width().abs() / cell).floor() as usize).clamp(1, 4096);
        let ny = ((walls.height().abs() / cell).floor() as usize).clamp(1, 4096);
        let cw = walls.width().abs().max(cell) / nx as f64;
        let ch = walls.height().abs().max(cell) / ny as f64;
        let cell_index = |x: f64, y: f64| -> (usize, usize) {
            let cx = ((x - x0) / cw).floor().clamp(0.0, (nx - 1) as f64) as usize;
            let cy = ((y - y0) / ch).floor().clamp(0.0, (ny - 1) as f64) as usize;
            (cx, cy)
        };
        let grid = &mut self.grid;
        grid.count.clear();
        grid.count.resize(nx * ny + 1, 0);
        grid.cell_of.clear();
        for i in 0..n {
            let (cx, cy) = cell_index(self.cur[i].x, self.cur[i].y);
            let c = cy * nx + cx;
            grid.cell_of.push(c);
            grid.count[c + 1] += 1;
        }
        for c in 0..nx * ny {
            grid.count[c + 1] += grid.count[c];
        }
        grid.items.clear();
        grid.items.resize(n, 0);
        grid.fill.clone_from(&grid.count);
        for i in 0..n {
            let c = grid.cell_of[i];
            grid.items[grid.fill[c]] = i as u32;
            grid.fill[c] += 1;
        }
        let list = &mut self.list;
        list.pair_start.clear();
        list.pair_i.clear();
        list.pair_j.clear();
        list.ft.clear();
        list.cn.clear();
        list.pair_start.push(0);
        for i in 0..n {
            let row = list.pair_j.len();
            let (cx, cy) = cell_index(self.cur[i].x, self.cur[i].y);
            for gy in cy.saturating_sub(1)..(cy + 2).min(ny) {
                for gx in cx.saturating_sub(1)..(cx + 2).min(nx) {
                    let c = gy * nx + gx;
                    for &k in &grid.items[grid.count[c]..grid.count[c + 1]] {
                        let k = k as usize;
                        if k <= i {
                            continue;
                        }
                        let dx = self.cur[k].x - self.cur[i].x;
                        let dy = self.cur[k].y - self.cur[i].y;
                        let cut = self.radius[i] + self.radius[k] + self.skin;
                        if dx * dx + dy * dy < cut * cut {
                            list.pair_j.push(k as u32);
                        }
                    }
                }
            }
            list.pair_j[row..].sort_unstable();
            for s in row..list.pair_j.len() {
                let k = list.pair_j[s] as usize;
                let m_eff = self.mass[i] * self.mass[k] / (self.mass[i] + self.mass[k]);
                list.cn
                    .push(2.0 * self.law.damping_ratio * (self.law.k_n * m_eff).sqrt());
            }
            list.ft.resize(list.pair_j.len(), 0.0);
            list.pair_i.resize(list.pair_j.len(), i as u32);
            carry_springs(&self.old, i, &list.pair_j[row..], &mut list.ft[row..]);
            list.pair_start.push(list.pair_j.len());
        }
        full_rows(list, &self.id);
        self.pair_force.clear();
        self.pair_force
            .resize(self.list.pair_j.len(), PairForce::default());
        self.drift = 0.0;
    }
}

/// Each grain's full row from the pairs, in the order of the other grain's id.
fn full_rows(list: &mut NeighbourList, id: &[u32]) {
    let n = id.len();
    // compressed rows built in place: count, prefix-sum, fill with start[k] as row k's cursor
    // (which leaves start[k] at row k's end), then shift back
    list.start.clear();
    list.start.resize(n + 1, 0);
    for (&i, &j) in list.pair_i.iter().zip(&list.pair_j) {
        list.start[i as usize + 1] += 1;
        list.start[j as usize + 1] += 1;
    }
    for k in 0..n {
        list.start[k + 1] += list.start[k];
    }
    list.row.clear();
    list.row.resize(list.pair_j.len() * 2, 0);
    for (p, (&i, &j)) in list.pair_i.iter().zip(&list.pair_j).enumerate() {
        for (g, entry) in [(i, p as u32), (j, p as u32 | SECOND)] {
            list.row[list.start[g as usize]] = entry;
            list.start[g as usize] += 1;
        }
    }
    list.start.copy_within(0..n, 1);
    if let Some(first) = list.start.first_mut() {
        *first = 0;
    }
    // sort each row by the other grain's id (the row is moved out while `list` is read)
    let mut row = std::mem::take(&mut list.row);
    for k in 0..n {
        row[list.start[k]..list.start[k + 1]].sort_unstable_by_key(|&e| id[list.other(e)]);
    }
    list.row = row;
}

/// Copy grain i's springs from the old list into its new pairs (both rows sorted by j).
fn carry_springs(old: &NeighbourList, i: usize, new_j: &[u32], new_ft: &mut [f64]) {
    if old.pair_start.len() <= i + 1 {
        return;
    }
    let (o_j, o_ft) = (
        &old.pair_j[old.pair_start[i]..old.pair_start[i + 1]],
        &old.ft[old.pair_start[i]..old.pair_start[i + 1]],
    );
    let mut a = 0;
    for (b, j) in new_j.iter().enumerate() {
        while a < o_j.len() && o_j[a] < *j {
            a += 1;
        }
        if a < o_j.len() && o_j[a] == *j {
            new_ft[b] = o_ft[a];
        }
    }
}
