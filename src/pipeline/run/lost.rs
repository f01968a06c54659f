//! Lost grains placed for the force stages. A grain tracking lost in a state (moved out of
//! the picture by a knocked camera, its speckle hidden or decorrelated) would leave a hole in
//! that state's contact network: its neighbours' contacts with it are missed, no static force
//! set balances them, and CDM fails on the whole state, not only about the hole (the sample
//! turned by 5 deg and moved 40 px puts two grains out of the picture: CDM r_n 0.75 over the
//! states, against 0.977).
//!
//! Its neighbours still show where it went: over a step of a quasi-static test a grain and the
//! grains about it move nearly as one rigid body. So a lost grain is placed where the rigid
//! motion (least squares, [`Rigid::fit`]) of its neighbours takes its last seen position: the
//! grains within 1, else 2, else 3 mean radii of its rim ([`REACH_RADII`]) in the state where
//! it was last seen (or, if it was never seen before, first seen), that are seen in both
//! states; at least [`MIN_NEIGHBOURS`] of them. A grain whose neighbours are lost too is
//! placed in a later pass, from those placed before it. Its rotation turns by that motion's
//! turn, its radius is kept.
//!
//! Its row in `grains.csv` says `placed` (not seen; the position is an estimate) and gives the
//! estimate's error, `placed_sigma_px` ([`Rigid::prediction_sigma`]: the neighbours' spread
//! about their rigid motion, which the grain shares, plus the fitted motion's own error; the
//! force spread re-draws the grain within it), the state's `placed_grains` in `states.csv`
//! counts them, and the contact threshold is widened about it
//! as about a grain detection flags (`contacts.flagged_margin_px`), since its gaps are only as
//! good as the estimate. Where more than [`MAX_LOST_SHARE`] of a state's grains are lost, the
//! state's network is too broken for local guesses and nothing is placed in it.
//! `contacts.place_lost = false` turns placing off (lost grains are then left out).

use crate::contacts::NeighbourGrid;
use crate::io::tables::{GrainRow, PLACED};
use crate::track::rigid::{PointPair, Rigid};
use std::collections::{BTreeMap, BTreeSet, HashMap};

/// Fewest neighbours, seen in both states, whose rigid motion places a lost grain.
const MIN_NEIGHBOURS: usize = 3;

/// How far from a lost grain's rim (in mean radii) its neighbours are taken: the first reach
/// that holds [`MIN_NEIGHBOURS`] of them.
const REACH_RADII: [f64; 3] = [1.0, 2.0, 3.0];

/// Largest share of a state's grains lost for its lost grains to be placed.
const MAX_LOST_SHARE: f64 = 0.1;

/// What placing did, for run.log.
#[derive(Debug, Default, Clone, PartialEq)]
pub(super) struct Placed {
    /// The placed rows' `placed_sigma_px`, one per row placed, in the order placed.
    pub sigma_px: Vec<f64>,
    /// Lost rows left lost (too few neighbours seen, or never seen).
    pub left: usize,
    /// States with too many grains lost to place any.
    pub broken_states: Vec<usize>,
}

impl Placed {
    /// run.log's line, or None when nothing was lost.
    pub(super) fn line(&self) -> Option<String> {
        if self.placed() + self.left == 0 {
            return None;
        }
        let mut line = format!(
            "lost grains: {} rows placed by the rigid motion of their neighbours (status \
             `placed`; the contact threshold widened about them{}), {} left out",
            self.placed(),
            self.sigma_line(),
            self.left
        );
        if !self.broken_states.is_empty() {
            let states: Vec<String> = self.broken_states.iter().map(|s| s.to_string()).collect();
            line += &format!(
                "; states {} lose over {:.0} % of their grains, so none is placed there",
                states.join(" "),
                100.0 * MAX_LOST_SHARE
            );
        }
        Some(line)
    }

    /// Rows placed.
    pub(super) fn placed(&self) -> usize {
        self.sigma_px.len()
    }

    /// The placed rows' position errors, median and largest, for run.log.
    fn sigma_line(&self) -> String {
        let mut sigma = self.sigma_px.clone();
        sigma.sort_by(f64::total_cmp);
        match sigma.last() {
            Some(max) => format!(
                "; their position error `placed_sigma_px` {:.3} px median, {max:.3} largest",
                sigma[sigma.len() / 2]
            ),
            None => String::new(),
        }
    }
}

/// The seen grains of one state, with a grid for their neighbours.
struct Seen {
    /// Row index of each seen grain, by grain id.
    by_grain: HashMap<usize, usize>,
    /// Row indices in the grid's order.
    rows: Vec<usize>,
    grid: NeighbourGrid,
    mean_radius: f64,
}

impl Seen {
    fn of(rows: &[GrainRow], at: &[usize]) -> Seen {
        let seen: Vec<usize> = at.iter().copied().filter(|&i| rows[i].seen()).collect();
        let points: Vec<[f64; 2]> = seen.iter().map(|&i| [rows[i].x_m, rows[i].y_m]).collect();
        let n = seen.len().max(1) as f64;
        let mean_radius = seen.iter().map(|&i| rows[i].radius_m).sum::<f64>() / n;
        let largest = at.iter().map(|&i| rows[i].radius_m).fold(0.0, f64::max);
        Seen {
            by_grain: seen.iter().map(|&i| (rows[i].grain, i)).collect(),
            grid: NeighbourGrid::new(&points, 2.0 * largest + REACH_RADII[2] * mean_radius),
            rows: seen,
            mean_radius,
        }
    }

    /// Row indices and gaps of the seen grains whose rim is within the largest of
    /// [`REACH_RADII`] mean radii of the disk (centre, radius).
    fn about(&self, rows: &[GrainRow], centre: [f64; 2], radius: f64) -> Vec<(usize, f64)> {
        let reach = REACH_RADII[2] * self.mean_radius;
        let mut out = Vec::new();
        self.grid.for_each_near(centre, |k| {
            let r = &rows[self.rows[k]];
            let gap = (r.x_m - centre[0]).hypot(r.y_m - centre[1]) - r.radius_m - radius;
            if gap < reach {
                out.push((self.rows[k], gap));
            }
        });
        out
    }
}

/// How a lost grain moves: its neighbours' rigid motion in metres and in px, and the error
/// of the position it gives (px, per axis).
struct Move {
    metres: Rigid,
    px: Rigid,
    sigma_px: f64,
}

/// The rigid motion of the grains about the grain's row `last` (seen in `from`) to their rows
/// `to` (row indices by grain id, in the state to place it in); None with fewer than
/// [`MIN_NEIGHBOURS`] of them in both. Its error is [`Rigid::prediction_sigma`] at `last`,
/// with the mean variance of the neighbours placed by an earlier pass added (their own errors
/// move the fit as a whole, which its residuals do not see).
fn motion_of_neighbours(
    rows: &[GrainRow],
    from: &Seen,
    to: &HashMap<usize, usize>,
    last: &GrainRow,
) -> Option<Move> {
    let near: Vec<(usize, usize, f64)> = from
        .about(rows, [last.x_m, last.y_m], last.radius_m)
        .into_iter()
        .filter(|&(i, _)| rows[i].grain != last.grain)
        .filter_map(|(i, gap)| Some((i, *to.get(&rows[i].grain)?, gap)))
        .collect();
    let reach = REACH_RADII
        .iter()
        .map(|f| f * from.mean_radius)
        .find(|&reach| near.iter().filter(|n| n.2 < reach).count() >= MIN_NEIGHBOURS)?;
    let near: Vec<(usize, usize)> = near
        .iter()
        .filter(|n| n.2 < reach)
        .map(|&(i, j, _)| (i, j))
        .collect();
    let (metres, px): (Vec<PointPair>, Vec<PointPair>) = near
        .iter()
        .map(|&(i, j)| {
            let (a, b) = (&rows[i], &rows[j]);
            (
                ([a.x_m, a.y_m], [b.x_m, b.y_m]),
                ([a.x_px, a.y_px], [b.x_px, b.y_px]),
            )
        })
        .unzip();
    let fit = Rigid::fit(&px)?;
    let placed_var = near
        .iter()
        .map(|&(_, j)| rows[j].placed_sigma_px.map_or(0.0, |s| s * s))
        .sum::<f64>()
        / near.len() as f64;
    let sigma = fit.prediction_sigma(&px, [last.x_px, last.y_px])?;
    Some(Move {
        metres: Rigid::fit(&metres)?,
        px: fit,
        sigma_px: (sigma * sigma + placed_var).sqrt(),
    })
}

/// The state where a grain lost in `state` was last seen before it, else first seen after it.
fn nearest_seen(seen_in: &BTreeSet<usize>, state: usize) -> Option<usize> {
    let before = seen_in.range(..state).next_back();
    before.or_else(|| seen_in.range(state..).next()).copied()
}

/// The rows by state, and what placing a state's lost grains reads of the others.
struct Sequence {
    rows: Vec<GrainRow>,
    /// Row indices of each state.
    of_state: BTreeMap<usize, Vec<usize>>,
    /// The states where each grain is seen.
    seen_in: HashMap<usize, BTreeSet<usize>>,
    /// Each state's seen grains, made when first needed.
    seen: HashMap<usize, Seen>,
}

impl Sequence {
    fn new(rows: Vec<GrainRow>) -> Sequence {
        let mut of_state: BTreeMap<usize, Vec<usize>> = BTreeMap::new();
        let mut seen_in: HashMap<usize, BTreeSet<usize>> = HashMap::new();
        for (i, r) in rows.iter().enumerate() {
            of_state.entry(r.state).or_default().push(i);
            if r.seen() {
                seen_in.entry(r.grain).or_default().insert(r.state);
            }
        }
        Sequence {
            rows,
            of_state,
            seen_in,
            seen: HashMap::new(),
        }
    }

    fn seen_of(&mut self, state: usize) -> &Seen {
        let (rows, at) = (&self.rows, &self.of_state[&state]);
        self.seen.entry(state).or_insert_with(|| Seen::of(rows, at))
    }

    /// Place the lost grains of `state`, in passes: a pass moves each grain by the grains
    /// about it that are seen in this state or were placed by an earlier pass (a grain whose
    /// neighbours are lost too waits for them). `previous` gives each grain's row in the state
    /// before. Returns the placed rows' errors (px) and how many were left lost.
    fn place_state(&mut self, state: usize, previous: &HashMap<usize, usize>) -> (Vec<f64>, usize) {
        let at = self.of_state[&state].clone();
        let mut lost: Vec<usize> = at
            .iter()
            .copied()
            .filter(|&i| self.rows[i].status == "lost")
            .collect();
        let mut to: HashMap<usize, usize> = self.seen_of(state).by_grain.clone();
        let mut placed = Vec::new();
        loop {
            let moves: Vec<(usize, GrainRow, Move)> = lost
                .iter()
                .filter_map(|&i| {
                    let grain = self.rows[i].grain;
                    let from = nearest_seen(self.seen_in.get(&grain)?, state)?;
                    self.seen_of(from);
                    let a = &self.seen[&from];
                    let last = self.rows[a.by_grain[&grain]].clone();
                    let motion = motion_of_neighbours(&self.rows, a, &to, &last)?;
                    Some((i, last, motion))
                })
                .collect();
            if moves.is_empty() {
                return (placed, lost.len());
            }
            for (i, last, motion) in moves {
                let grain = self.rows[i].grain;
                let before = previous.get(&grain).map(|&p| self.rows[p].clone());
                placed.push(motion.sigma_px);
                place(&mut self.rows[i], &last, motion, before.as_ref());
                to.insert(grain, i);
                lost.retain(|&k| k != i);
            }
        }
    }
}

/// `rows` with each lost grain placed where its neighbours' rigid motion takes it (status
/// `placed`), in every state that loses at most [`MAX_LOST_SHARE`] of its grains.
pub(super) fn place_lost(rows: Vec<GrainRow>) -> (Vec<GrainRow>, Placed) {
    let mut seq = Sequence::new(rows);
    let mut report = Placed::default();
    let mut previous: HashMap<usize, usize> = HashMap::new();
    let states: Vec<usize> = seq.of_state.keys().copied().collect();
    for s in states {
        let at = &seq.of_state[&s];
        let lost = at.iter().filter(|&&i| seq.rows[i].status == "lost").count();
        if lost as f64 > MAX_LOST_SHARE * at.len() as f64 {
            report.broken_states.push(s);
            report.left += lost;
        } else if lost > 0 {
            let (placed, left) = seq.place_state(s, &previous);
            report.sigma_px.extend(placed);
            report.left += left;
        }
        for &i in &seq.of_state[&s] {
            previous.insert(seq.rows[i].grain, i);
        }
    }
    (seq.rows, report)
}

/// Row `r` (lost) placed where `motion` takes the grain's row `last`, with the motion's error;
/// its increments from the row `before` (the state before, seen or placed; NaN without one).
fn place(r: &mut GrainRow, last: &GrainRow, motion: Move, before: Option<&GrainRow>) {
    let m = motion.metres;
    let [x, y] = m.apply([last.x_m, last.y_m]);
    let [u, v] = motion.px.apply([last.x_px, last.y_px]);
    r.x_m = x;
    r.y_m = y;
    r.x_px = u;
    r.y_px = v;
    r.radius_m = last.radius_m;
    r.radius_px = last.radius_px;
    r.theta_rad = last.theta_rad + m.angle;
    let step = |now: f64, was: Option<f64>| was.map_or(f64::NAN, |w| now - w);
    r.dx_m = step(x, before.map(|b| b.x_m));
    r.dy_m = step(y, before.map(|b| b.y_m));
    r.dtheta_rad = step(r.theta_rad, before.map(|b| b.theta_rad));
    r.status = PLACED.into();
    r.placed_sigma_px = Some(motion.sigma_px);
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    /// The picture of a point (px): 10 px per unit, v down from 1000.
    fn px([x, y]: [f64; 2]) -> [f64; 2] {
        [10.0 * x, 1000.0 - 10.0 * y]
    }

    fn row(state: usize, grain: usize, at: [f64; 2], status: &str) -> GrainRow {
        let [u, v] = px(at);
        GrainRow {
            state,
            image: format!("{state}.png"),
            grain,
            x_m: at[0],
            y_m: at[1],
            radius_m: 1.0,
            theta_rad: 0.0,
            dx_m: 0.0,
            dy_m: 0.0,
            dtheta_rad: 0.0,
            x_px: u,
            y_px: v,
            radius_px: 10.0,
            zncc: Some(0.99),
            status: status.into(),
            placed_sigma_px: None,
        }
    }

    /// A square lattice of `n` x `n` touching unit disks (spacing 2), ids row by row.
    fn lattice(n: usize) -> Vec<[f64; 2]> {
        (0..n * n)
            .map(|g| [2.0 * (g % n) as f64, 2.0 * (g / n) as f64])
            .collect()
    }

    /// A turn by 0.03 rad about (3, 4) and a shift by (0.5, -0.2).
    fn motion() -> Rigid {
        Rigid {
            angle: 0.03,
            from: [3.0, 4.0],
            to: [3.5, 3.8],
        }
    }

    /// State 0 as `at`, state 1 moved by [`motion`], the grains `lost` lost in state 1.
    fn two_states(at: &[[f64; 2]], lost: &[usize]) -> Vec<GrainRow> {
        let mut rows: Vec<GrainRow> = (0..at.len()).map(|g| row(0, g, at[g], "ok")).collect();
        for (g, &p) in at.iter().enumerate() {
            let mut r = row(1, g, motion().apply(p), "ok");
            if lost.contains(&g) {
                (r.x_m, r.y_m, r.x_px, r.y_px) = (f64::NAN, f64::NAN, f64::NAN, f64::NAN);
                r.status = "lost".into();
            }
            rows.push(r);
        }
        rows
    }

    fn assert_placed_by_motion(r: &GrainRow, was: [f64; 2]) {
        let want = motion().apply(was);
        assert_eq!(r.status, PLACED);
        assert!(
            (r.x_m - want[0]).abs() < 1e-9 && (r.y_m - want[1]).abs() < 1e-9,
            "{r:?}"
        );
        let [u, v] = px(want);
        assert!(
            (r.x_px - u).abs() < 1e-8 && (r.y_px - v).abs() < 1e-8,
            "{r:?}"
        );
        assert!((r.theta_rad - 0.03).abs() < 1e-12);
        assert!(r.placed_sigma_px.unwrap() < 1e-6, "an exact motion: {r:?}");
        assert!((r.dx_m - (want[0] - was[0])).abs() < 1e-9);
        assert_eq!(r.radius_m, 1.0);
    }

    #[test]
    fn a_lost_grain_is_placed_by_the_rigid_motion_of_its_neighbours() {
        let at = lattice(6);
        let (rows, report) = place_lost(two_states(&at, &[14, 0]));
        assert_placed_by_motion(&rows[36 + 14], at[14]);
        assert_placed_by_motion(&rows[36], at[0]);
        assert_eq!(report.placed(), 2);
        assert_eq!(report.left, 0);
        let line = report.line().unwrap();
        assert!(line.contains("2 rows placed"), "{line}");
        assert!(
            line.contains("`placed_sigma_px` 0.000 px median, 0.000 largest"),
            "{line}"
        );
        let untouched = two_states(&at, &[]);
        assert_eq!(
            place_lost(untouched.clone()),
            (untouched, Placed::default())
        );
        assert_eq!(Placed::default().line(), None);
    }

    #[test]
    fn placed_grains_err_as_much_as_their_sigma_says() {
        // every grain of state 1 off the rigid motion by N(0, 0.1 px) per axis, the lost ones
        // too (40 of a 20 x 20 lattice, none next to another): the RMS of the placed
        // positions' errors is the RMS of their sigmas
        use rand::SeedableRng;
        use rand_distr::{Distribution, StandardNormal};
        let mut rng = rand_pcg::Pcg64::seed_from_u64(11);
        let mut z = || -> f64 { 0.01 * Distribution::<f64>::sample(&StandardNormal, &mut rng) };
        let at = lattice(20);
        let lost: Vec<usize> = (0..40)
            .map(|k| 20 * (2 + 4 * (k / 8)) + 1 + 2 * (k % 8))
            .collect();
        let mut rows = two_states(&at, &[]);
        for r in &mut rows[400..] {
            let (dx, dy) = (z(), z());
            (r.x_m, r.y_m) = (r.x_m + dx, r.y_m + dy);
            [r.x_px, r.y_px] = px([r.x_m, r.y_m]);
        }
        let truth: Vec<GrainRow> = rows.clone();
        for &g in &lost {
            let r = &mut rows[400 + g];
            (r.x_m, r.y_m, r.x_px, r.y_px) = (f64::NAN, f64::NAN, f64::NAN, f64::NAN);
            r.status = "lost".into();
        }
        let (rows, report) = place_lost(rows);
        assert_eq!((report.placed(), report.left), (40, 0));
        let mean = |f: &dyn Fn(&GrainRow, &GrainRow) -> f64| {
            let sum: f64 = lost
                .iter()
                .map(|&g| f(&rows[400 + g], &truth[400 + g]))
                .sum();
            (sum / lost.len() as f64).sqrt()
        };
        let err = mean(&|r, t| 0.5 * ((r.x_px - t.x_px).powi(2) + (r.y_px - t.y_px).powi(2)));
        let sigma = mean(&|r, _| r.placed_sigma_px.unwrap().powi(2));
        assert!(
            (sigma / err - 1.0).abs() < 0.3,
            "sigma {sigma} px, error {err} px"
        );
        assert!((sigma / 0.106 - 1.0).abs() < 0.15, "sigma {sigma} px");
        assert!(rows[..400].iter().all(|r| r.placed_sigma_px.is_none()));
    }

    #[test]
    fn grains_among_lost_neighbours_are_placed_once_their_neighbours_are() {
        // a 5 x 5 block of a 20 x 20 lattice: its middle is 3 spacings from any grain seen
        let at = lattice(20);
        let block: Vec<usize> = (0..25).map(|k| 20 * (5 + k / 5) + 5 + k % 5).collect();
        let (rows, report) = place_lost(two_states(&at, &block));
        for &g in &block {
            assert_placed_by_motion(&rows[400 + g], at[g]);
        }
        assert_eq!((report.placed(), report.left), (25, 0));
    }

    #[test]
    fn a_grain_lost_first_is_placed_from_where_it_is_first_seen() {
        let at = lattice(6);
        let mut rows = two_states(&at, &[]);
        rows[7].status = "lost".into();
        rows[7].x_m = f64::NAN;
        let (rows, _) = place_lost(rows);
        let back = motion().apply(at[7]);
        let undo = Rigid {
            angle: -0.03,
            from: motion().to,
            to: motion().from,
        };
        let want = undo.apply(back);
        assert_eq!(rows[7].status, PLACED);
        assert!((rows[7].x_m - want[0]).abs() < 1e-9 && (rows[7].y_m - want[1]).abs() < 1e-9);
        assert!(rows[7].dx_m.is_nan(), "no state before it");
    }

    #[test]
    fn a_grain_lost_again_steps_from_where_it_was_placed() {
        let at = lattice(6);
        let mut rows = two_states(&at, &[14]);
        let moved: Vec<GrainRow> = rows[36..]
            .iter()
            .map(|r| {
                let mut r = r.clone();
                r.state = 2;
                r.x_m += 0.25;
                r.x_px += 2.5;
                r
            })
            .collect();
        rows.extend(moved);
        let (rows, _) = place_lost(rows);
        let (one, two) = (&rows[36 + 14], &rows[72 + 14]);
        assert_eq!(two.status, PLACED);
        assert!((two.x_m - (one.x_m + 0.25)).abs() < 1e-9);
        assert!(
            (two.dx_m - 0.25).abs() < 1e-9 && two.dy_m.abs() < 1e-9,
            "{two:?}"
        );
    }

    #[test]
    fn nothing_is_placed_without_neighbours_seen_or_in_a_broken_state() {
        let mut at = lattice(6);
        at.push([100.0, 100.0]);
        // the far grain has no neighbour; grain 5 is never seen
        let mut rows = two_states(&at, &[36, 5]);
        rows[5].status = "lost".into();
        let (rows, report) = place_lost(rows);
        assert_eq!(rows[37 + 36].status, "lost");
        assert_eq!(rows[37 + 5].status, "lost");
        assert_eq!((report.placed(), report.left), (0, 3));
        // 4 of 36 lost is over a tenth
        let (rows, report) = place_lost(two_states(&lattice(6), &[1, 8, 20, 30]));
        assert!(rows.iter().all(|r| r.status != PLACED));
        assert_eq!(report.broken_states, vec![1]);
        assert!(report.line().unwrap().contains("states 1 lose over 10 %"));
    }

    proptest! {
        #[test]
        fn the_grid_finds_the_grains_a_naive_search_finds(
            disks in prop::collection::vec((0.0..30.0f64, 0.0..30.0f64, 0.5..2.0f64), 1..60),
            pick in 0usize..60,
        ) {
            // the query is one of the disks, as a lost grain is one of its state's rows
            let q = disks[pick % disks.len()];
            let rows: Vec<GrainRow> = disks
                .iter()
                .enumerate()
                .map(|(g, &(x, y, r))| GrainRow { radius_m: r, ..row(0, g, [x, y], "ok") })
                .collect();
            let all: Vec<usize> = (0..rows.len()).collect();
            let seen = Seen::of(&rows, &all);
            let mut found: Vec<usize> =
                seen.about(&rows, [q.0, q.1], q.2).into_iter().map(|(i, _)| i).collect();
            found.sort();
            let reach = REACH_RADII[2] * seen.mean_radius;
            let naive: Vec<usize> = all
                .into_iter()
                .filter(|&i| {
                    let r = &rows[i];
                    (r.x_m - q.0).hypot(r.y_m - q.1) - r.radius_m - q.2 < reach
                })
                .collect();
            prop_assert_eq!(found, naive);
        }
    }
}
