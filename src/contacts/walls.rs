//! The machine's walls against the grains: is machine.csv's zero registered to the pictures?
//!
//! machine.csv gives the walls' inner faces in the physical frame of the pictures (DATA.md). In
//! a laboratory they come from the machine's own transducers, whose zero has to be registered to
//! the camera's frame, and an error there of a millimetre is easy to make. A wall put beyond the
//! grains that touch it loses all its contacts (CDM then finds no static solution: the wall's
//! load has nothing to go through); a wall put inside them is overlapped by more than any
//! contact deforms. A wall that carries load is touched by grains, so the grains measure where
//! it is:
//! - in each state whose machine stress on the wall is over [`LOADED_SHARE`] of its largest,
//!   each half of the wall (below and above its middle, or left and right) has a closest
//!   approach: the median gap of its [`NEAREST`] closest rims (a median, so that one grain
//!   detected a few px off does not move it);
//! - the wall's offset is the mean of its two halves', its tilt their difference; each the
//!   median over those states. A registration error is the same in every state (the
//!   transducers' motion is trusted), so one number per wall;
//! - each state's offsets are kept too: a wall whose offsets span more than the contact
//!   threshold over the states drifts (the pictures and machine.csv move against each other
//!   during the test: a camera knocked or creeping, or a transducer), and two opposite walls
//!   whose offsets change by opposite amounts give how far the pictures moved as a whole
//!   ([`WallCheck::picture_shifts`]).
//!
//! The check: an offset above the contact threshold puts the wall beyond its grains (its
//! contacts are missed); one more than [`INSIDE_MARGIN_PX`] below the deepest overlaps of the
//! grains' own contacts (the median of their [`PAIRS_NEAREST`] smallest gaps) puts it inside
//! them. Halves that differ by more than the contact threshold put the wall askew of the
//! picture's axes: a camera rolled against the machine turns all four by the same angle
//! ([`WallOffset::angle_rad`]), which no offset corrects (the experiment's `camera_roll_deg`
//! turns the positions back, [`crate::frame::Roll`]; `"auto"` takes the turn the walls share
//! on the first picture, [`WallCheck::shared_turn_rad`]). Two opposite walls turned against
//! each other are a camera tilted against the plane of the grains
//! ([`WallCheck::converging_pair`]); `perspective = "auto"` undoes the projective map that
//! puts the walls the grains show onto machine.csv's ([`WallCheck::squaring`]). With `walls = "grains"` every wall
//! with an offset is moved by it in every state, so that its closest rims just touch it; with
//! `walls = "grains_per_state"` by each state's own offset ([`WallCheck::placed_in_state`]).
//!
//! Measured on the sample (docs/STAGES.md): with the walls right the offsets are -0.1 to
//! -0.3 px (the wall contacts' own overlaps, and detection's error).

use crate::frame::{Body, Contact, Grain, WallSide, Walls};

/// The rims whose median gap is a wall half's closest approach in a state: the second
/// closest, so that one grain detected a few px off does not move it.
pub const NEAREST: usize = 3;

/// The grain pairs whose median gap is their closest approach in a state (among hundreds).
pub const PAIRS_NEAREST: usize = 5;

/// A state loads a wall when its machine stress on it is over this share of the largest over
/// the states (and positive): an unloaded wall need not be touched.
pub const LOADED_SHARE: f64 = 0.25;

/// How far (px) a wall may be overlapped beyond the deepest overlaps of the grain pairs before
/// the check says it is inside the grains.
pub const INSIDE_MARGIN_PX: f64 = 0.5;

/// Where the walls are put (the experiment's `walls`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum WallPlacement {
    /// Where machine.csv says, checked against the grains (the run says where they disagree).
    #[default]
    Machine,
    /// machine.csv's walls moved by the offset the grains show (each wall's motion kept).
    Grains,
    /// Each state's walls moved by the offsets that state's grains show: for walls and
    /// pictures that move against each other during the test (a camera knocked or creeping).
    GrainsPerState,
}

/// What one state tells about its walls: the grains found in it (a lost grain's NaN centre is
/// left out), machine.csv's walls, which of them the state loads ([`loaded_walls`]) and its
/// contacts (the grain pairs' gaps; none needed for the offsets alone).
pub struct StateWalls<'a> {
    pub grains: &'a [Grain],
    pub walls: Walls,
    /// By [`WallSide`] (as usize).
    pub loaded: [bool; 4],
    pub contacts: &'a [Contact],
}

/// How a wall of machine.csv sits against the grains nearest it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Verdict {
    /// Within the contact threshold outside and the grain pairs' overlaps inside.
    Agrees,
    /// Beyond the grains by more than the contact threshold: its contacts are missed.
    Beyond,
    /// Inside the grains, overlapped far deeper than the grain pairs overlap each other.
    Inside,
}

/// One wall's offset: the grains' closest approach to it (m; positive: a gap, the wall beyond
/// them) at its middle, the mean of its two halves' (left and right, or bottom and top), and
/// how much the second half's exceeds the first's (`tilt_m`, over a lever of half the wall's
/// `length_m`); each the median over the states that load it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct WallOffset {
    pub side: WallSide,
    pub offset_m: f64,
    pub tilt_m: f64,
    pub length_m: f64,
    pub verdict: Verdict,
    /// The halves differ by more than the contact threshold: the wall runs askew of the
    /// picture's axes (a camera rolled against the machine), which no offset corrects.
    pub tilted: bool,
    /// The least and the largest of its offsets over the states that load it (m).
    pub range_m: [f64; 2],
    /// They differ by more than the contact threshold: the wall and the pictures move against
    /// each other during the test (a camera knocked or creeping, a transducer drifting),
    /// which no one offset corrects ([`WallCheck::placed_in_state`] does).
    pub drifting: bool,
}

impl WallOffset {
    /// The angle (rad) between the wall the grains show and machine.csv's, counter-clockwise
    /// in the physical frame.
    pub fn angle_rad(&self) -> f64 {
        angle_of(self.side, self.tilt_m, self.length_m)
    }
}

/// The angle (rad, counter-clockwise) of a wall of `length_m` whose second half's gap exceeds
/// its first's by `tilt_m`.
fn angle_of(side: WallSide, tilt_m: f64, length_m: f64) -> f64 {
    let slope = tilt_m / (0.5 * length_m);
    // a gap growing along +y at the left wall, or along +x at the top, is a wall turned
    // clockwise; at the right and bottom walls, counter-clockwise
    match side {
        WallSide::Left | WallSide::Top => -slope.atan(),
        WallSide::Right | WallSide::Bottom => slope.atan(),
    }
}

/// The walls' offsets (the walls that some state loads) and what they were judged against.
#[derive(Debug, Clone, PartialEq)]
pub struct WallCheck {
    pub walls: Vec<WallOffset>,
    /// The grain pairs' closest approach (m; negative: their deepest overlaps), the median
    /// over the states; NaN without grain contacts.
    pub pairs_m: f64,
    /// Each state's offset of each wall (m, by [`WallSide`]; None where the state does not
    /// load the wall or one of its halves has no rim).
    pub per_state: Vec<[Option<f64>; 4]>,
    /// Each state's tilt of each wall (m, as [`WallOffset::tilt_m`]; None as above).
    pub per_state_tilt: Vec<[Option<f64>; 4]>,
    /// The contact threshold (m) the walls were judged against.
    pub threshold_m: f64,
}

/// The median of the `nearest` smallest finite values (all of them if fewer); None if none.
fn closest_approach(values: impl Iterator<Item = f64>, nearest: usize) -> Option<f64> {
    let mut v: Vec<f64> = values.filter(|x| x.is_finite()).collect();
    if v.is_empty() {
        return None;
    }
    let k = nearest.min(v.len());
    if k < v.len() {
        v.select_nth_unstable_by(k - 1, f64::total_cmp);
    }
    median(&mut v[..k])
}

/// The median of the values (the mean of the middle two for an even count); None if empty.
pub(crate) fn median(v: &mut [f64]) -> Option<f64> {
    if v.is_empty() {
        return None;
    }
    v.sort_by(f64::total_cmp);
    let n = v.len();
    Some(if n % 2 == 1 {
        v[n / 2]
    } else {
        0.5 * (v[n / 2 - 1] + v[n / 2])
    })
}

/// The machine stress of a state on one wall (Pa), from its stresses on the lateral walls and
/// on the bottom and top.
pub fn stress_on(side: WallSide, sigma_pa: [f64; 2]) -> f64 {
    match side {
        WallSide::Left | WallSide::Right => sigma_pa[0],
        WallSide::Bottom | WallSide::Top => sigma_pa[1],
    }
}

/// Per state (its machine stresses on the lateral walls and on the bottom and top, Pa), the
/// walls it loads: a positive stress over [`LOADED_SHARE`] of the wall's largest.
pub fn loaded_walls(sigma_pa: &[[f64; 2]]) -> Vec<[bool; 4]> {
    let largest = WallSide::ALL.map(|side| {
        sigma_pa
            .iter()
            .map(|&s| stress_on(side, s))
            .fold(f64::NEG_INFINITY, f64::max)
    });
    sigma_pa
        .iter()
        .map(|&s| {
            WallSide::ALL.map(|side| {
                let (sigma, top) = (stress_on(side, s), largest[side as usize]);
                top > 0.0 && sigma > LOADED_SHARE * top
            })
        })
        .collect()
}

/// Where a grain lies along a wall (m: y along the lateral walls, x along the others) and the
/// wall's middle.
fn along(side: WallSide, walls: &Walls, g: &Grain) -> (f64, f64) {
    match side {
        WallSide::Left | WallSide::Right => (g.centre[1], 0.5 * (walls.y_bottom + walls.y_top)),
        WallSide::Bottom | WallSide::Top => (g.centre[0], 0.5 * (walls.x_left + walls.x_right)),
    }
}

/// The grains' closest approach to a wall in one state, in each half of it (first half: below
/// or left of its middle).
fn halves(s: &StateWalls, side: WallSide) -> Option<[f64; 2]> {
    let in_half = |second: bool| {
        closest_approach(
            s.grains.iter().filter_map(|g| {
                let (at, middle) = along(side, &s.walls, g);
                (at.is_finite() && (at >= middle) == second)
                    .then(|| s.walls.gap(side, g.centre, g.radius))
            }),
            NEAREST,
        )
    };
    Some([in_half(false)?, in_half(true)?])
}

/// Each state's closest approach to each wall it loads, in each half (by [`WallSide`]).
fn state_halves(s: &StateWalls) -> [Option<[f64; 2]>; 4] {
    WallSide::ALL.map(|side| s.loaded[side as usize].then(|| halves(s, side)).flatten())
}

/// A wall's offset and tilt (m), the medians over the states that load it, and the least
/// and largest of its offsets, from each state's halves ([`state_halves`]).
fn wall_offset(halves: &[[Option<[f64; 2]>; 4]], side: WallSide) -> Option<(f64, f64, [f64; 2])> {
    let (mut mid, mut tilt): (Vec<f64>, Vec<f64>) = halves
        .iter()
        .filter_map(|h| h[side as usize])
        .map(|[a, b]| (0.5 * (a + b), b - a))
        .unzip();
    let range = mid
        .iter()
        .fold([f64::INFINITY, f64::NEG_INFINITY], |[lo, hi], &m| {
            [lo.min(m), hi.max(m)]
        });
    Some((median(&mut mid)?, median(&mut tilt)?, range))
}

/// The grain pairs' closest approach (m), the median over the states.
fn pairs_approach(states: &[StateWalls]) -> f64 {
    let mut per_state: Vec<f64> = states
        .iter()
        .filter_map(|s| {
            closest_approach(
                s.contacts
                    .iter()
                    .filter(|c| matches!(c.j, Body::Grain(_)))
                    .map(|c| c.gap),
                PAIRS_NEAREST,
            )
        })
        .collect();
    median(&mut per_state).unwrap_or(f64::NAN)
}

impl WallCheck {
    /// Measure every loaded wall's offset and judge it: beyond the grains over
    /// `threshold_m` (the contact threshold), inside them more than `inside_margin_m` deeper
    /// than the grain pairs' closest approach.
    pub fn measure(states: &[StateWalls], threshold_m: f64, inside_margin_m: f64) -> WallCheck {
        let pairs_m = pairs_approach(states);
        let inside_below = pairs_m.min(0.0) - inside_margin_m;
        let halves: Vec<_> = states.iter().map(state_halves).collect();
        let walls = WallSide::ALL
            .into_iter()
            .filter_map(|side| {
                let (offset_m, tilt_m, range_m) = wall_offset(&halves, side)?;
                let length_m = states.first().map_or(f64::NAN, |s| s.walls.length(side));
                let verdict = if offset_m > threshold_m {
                    Verdict::Beyond
                } else if offset_m < inside_below {
                    Verdict::Inside
                } else {
                    Verdict::Agrees
                };
                Some(WallOffset {
                    side,
                    offset_m,
                    tilt_m,
                    length_m,
                    tilted: tilt_m.abs() > threshold_m,
                    verdict,
                    range_m,
                    drifting: range_m[1] - range_m[0] > threshold_m,
                })
            })
            .collect();
        let per_state = halves
            .iter()
            .map(|h| h.map(|h| h.map(|[a, b]| 0.5 * (a + b))))
            .collect();
        let per_state_tilt = halves
            .iter()
            .map(|h| h.map(|h| h.map(|[a, b]| b - a)))
            .collect();
        WallCheck {
            walls,
            pairs_m,
            per_state,
            per_state_tilt,
            threshold_m,
        }
    }

    /// Each state's turn (rad, counter-clockwise): the median of the angles of the walls it
    /// shows (None where it shows none).
    pub fn state_turns(&self) -> Vec<Option<f64>> {
        let length = |side: WallSide| {
            self.walls
                .iter()
                .find(|w| w.side == side)
                .map_or(f64::NAN, |w| w.length_m)
        };
        self.per_state_tilt
            .iter()
            .map(|tilts| {
                let mut angles: Vec<f64> = WallSide::ALL
                    .into_iter()
                    .filter_map(|side| Some(angle_of(side, tilts[side as usize]?, length(side))))
                    .filter(|a| a.is_finite())
                    .collect();
                median(&mut angles)
            })
            .collect()
    }

    /// The median of every checked wall's angle (rad, counter-clockwise); None without one.
    pub fn turn_rad(&self) -> Option<f64> {
        let mut angles: Vec<f64> = self.walls.iter().map(WallOffset::angle_rad).collect();
        median(&mut angles)
    }

    /// The turn (rad, counter-clockwise) that the walls share when they run askew of
    /// machine.csv's as a camera rolled against the machine turns them: at least two walls
    /// askew, at least half of those checked, all turning the way of the median of every
    /// checked wall's angle (the turn); None otherwise (walls square, or one wall bent).
    pub fn shared_turn_rad(&self) -> Option<f64> {
        let turn = self.turn_rad()?;
        let askew: Vec<f64> = self
            .walls
            .iter()
            .filter(|w| w.tilted)
            .map(WallOffset::angle_rad)
            .collect();
        let shared = askew.len() >= 2
            && 2 * askew.len() >= self.walls.len()
            && askew.iter().all(|a| a.signum() == turn.signum());
        shared.then_some(turn)
    }

    /// Two opposite walls (left and right, or bottom and top) both askew and turned against
    /// each other, so that they lean together: the box seen as a trapezoid, as a camera whose
    /// axis is tilted against the plane of the grains sees it (a perspective view), which no
    /// roll or offset corrects. None when no such pair is askew.
    pub fn converging_pair(&self) -> Option<[WallOffset; 2]> {
        let by = |side| self.walls.iter().find(|w| w.side == side && w.tilted);
        [
            [WallSide::Left, WallSide::Right],
            [WallSide::Bottom, WallSide::Top],
        ]
        .into_iter()
        .find_map(|[a, b]| {
            let (a, b) = (by(a)?, by(b)?);
            (a.angle_rad().signum() != b.angle_rad().signum()).then_some([*a, *b])
        })
    }

    /// The projective map that puts the walls the grains show onto `walls` (machine.csv's):
    /// each checked wall's line, at its offset from machine.csv's at the middle and with the
    /// slope its halves give (a wall not checked is taken as machine.csv's), meets its
    /// neighbours at four corners, which the map takes to machine.csv's. Like
    /// [`Self::placed`], it leaves the closest rims just touching each wall. None where no
    /// wall is checked.
    pub fn squaring(&self, walls: &Walls) -> Option<crate::frame::Perspective> {
        if self.walls.is_empty() {
            return None;
        }
        let of = |side| self.walls.iter().find(|w| w.side == side);
        let slope = |side| of(side).map_or(0.0, |w| w.tilt_m / (0.5 * w.length_m));
        let offset = |side| of(side).map_or(0.0, |w| w.offset_m);
        let (xm, ym) = (
            0.5 * (walls.x_left + walls.x_right),
            0.5 * (walls.y_bottom + walls.y_top),
        );
        // each line as a x + b y = c, the gap growing along the wall by its slope
        let line = |side| {
            let (k, o) = (slope(side), offset(side));
            match side {
                WallSide::Left => [1.0, -k, walls.x_left + o - k * ym],
                WallSide::Right => [1.0, k, walls.x_right - o + k * ym],
                WallSide::Bottom => [-k, 1.0, walls.y_bottom + o - k * xm],
                WallSide::Top => [k, 1.0, walls.y_top - o + k * xm],
            }
        };
        let meet = |p: [f64; 3], q: [f64; 3]| {
            let det = p[0] * q[1] - p[1] * q[0];
            [
                (p[2] * q[1] - p[1] * q[2]) / det,
                (p[0] * q[2] - p[2] * q[0]) / det,
            ]
        };
        use WallSide::{Bottom, Left, Right, Top};
        let corners = [[Left, Bottom], [Right, Bottom], [Right, Top], [Left, Top]];
        let seen = corners.map(|[a, b]| meet(line(a), line(b)));
        let machine = [
            [walls.x_left, walls.y_bottom],
            [walls.x_right, walls.y_bottom],
            [walls.x_right, walls.y_top],
            [walls.x_left, walls.y_top],
        ];
        crate::frame::Perspective::through(seen, machine)
    }

    /// The walls moved by their offsets, so that each one's closest rims just touch it (a wall
    /// with no offset stays where it is).
    pub fn placed(&self, walls: &Walls) -> Walls {
        let mut out = *walls;
        for w in &self.walls {
            moved(&mut out, w.side, w.offset_m);
        }
        out
    }

    /// State `k`'s walls moved by that state's own offsets, so that each one's closest rims
    /// in that state just touch it: a wall the state does not load by the offset of the
    /// nearest state that does (the earlier of two as near), one no state loads not at all.
    pub fn placed_in_state(&self, k: usize, walls: &Walls) -> Walls {
        let mut out = *walls;
        for w in &self.walls {
            let d = self.offset_near(k, w.side).unwrap_or(w.offset_m);
            moved(&mut out, w.side, d);
        }
        out
    }

    /// The offset of a wall in the state nearest `k` that has one (the earlier of two).
    fn offset_near(&self, k: usize, side: WallSide) -> Option<f64> {
        nearest_state(self.per_state.len(), k, |j| {
            self.per_state[j][side as usize]
        })
    }

    /// How far (m) the pictures move against machine.csv, along x and y, from the first state
    /// that shows both walls of the pair to each state: half the difference of the two walls'
    /// offset changes (a rigid shift of the pictures opens one wall's gap as much as it closes
    /// the opposite one's); with half their sum, how much the box the grains show widens (m).
    /// None where the state does not show both.
    pub fn picture_shifts(&self) -> Vec<[Option<PairChange>; 2]> {
        use WallSide::{Bottom, Left, Right, Top};
        let pair = |a: WallSide, b: WallSide| {
            let both = move |o: &[Option<f64>; 4]| Some([o[a as usize]?, o[b as usize]?]);
            let first = self.per_state.iter().find_map(both);
            move |o: &[Option<f64>; 4]| {
                let ([a0, b0], [a1, b1]) = (first?, both(o)?);
                let (da, db) = (a1 - a0, b1 - b0);
                Some(PairChange {
                    shift_m: 0.5 * (da - db),
                    widening_m: 0.5 * (da + db),
                })
            }
        };
        let (along_x, along_y) = (pair(Left, Right), pair(Bottom, Top));
        self.per_state
            .iter()
            .map(|o| [along_x(o), along_y(o)])
            .collect()
    }
}

/// How a pair of opposite walls' offsets changed from a first state (m,
/// [`WallCheck::picture_shifts`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PairChange {
    /// The pictures' move against machine.csv along the pair's axis (+x or +y).
    pub shift_m: f64,
    /// How much wider the gap between the walls the grains show grew than machine.csv's.
    pub widening_m: f64,
}

/// The value of the state nearest `k` (of `n`) that has one (the earlier of two as near).
pub(crate) fn nearest_state(
    n: usize,
    k: usize,
    value: impl Fn(usize) -> Option<f64>,
) -> Option<f64> {
    (0..n)
        .filter_map(|j| value(j).map(|v| (k.abs_diff(j), j, v)))
        .min_by_key(|&(distance, j, _)| (distance, j))
        .map(|(_, _, v)| v)
}

/// Move one wall of `walls` by an offset (m) toward the grains.
fn moved(walls: &mut Walls, side: WallSide, d: f64) {
    match side {
        WallSide::Left => walls.x_left += d,
        WallSide::Right => walls.x_right -= d,
        WallSide::Bottom => walls.y_bottom += d,
        WallSide::Top => walls.y_top -= d,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::contacts::detect_contacts;
    use proptest::prelude::*;

    const BOX: Walls = Walls {
        x_left: 0.0,
        x_right: 10.0,
        y_bottom: 0.0,
        y_top: 10.0,
    };

    /// A square lattice of unit disks filling the box, touching each other and the walls.
    fn lattice() -> Vec<Grain> {
        (0..5)
            .flat_map(|i| {
                (0..5).map(move |j| Grain {
                    centre: [1.0 + 2.0 * i as f64, 1.0 + 2.0 * j as f64],
                    radius: 1.0,
                    theta: 0.0,
                })
            })
            .collect()
    }

    /// The lattice turned counter-clockwise by `phi` (rad) about the box's centre.
    fn turned_lattice(phi: f64) -> Vec<Grain> {
        lattice()
            .into_iter()
            .map(|g| {
                let [x, y] = [g.centre[0] - 5.0, g.centre[1] - 5.0];
                Grain {
                    centre: [
                        5.0 + x * phi.cos() - y * phi.sin(),
                        5.0 + x * phi.sin() + y * phi.cos(),
                    ],
                    ..g
                }
            })
            .collect()
    }

    /// The lattice as a picture whose scale shrinks upward shows it (by `narrowing` per unit
    /// of height; a camera tilted down at the box): its lateral walls lean together.
    fn leaning_lattice(narrowing: f64) -> Vec<Grain> {
        lattice()
            .into_iter()
            .map(|g| {
                let [x, y] = g.centre;
                Grain {
                    centre: [5.0 + (x - 5.0) * (1.0 - narrowing * y), y],
                    ..g
                }
            })
            .collect()
    }

    /// Whether some wall disagrees with the grains (off them, or askew).
    fn disagrees(c: &WallCheck) -> bool {
        c.walls
            .iter()
            .any(|w| w.verdict != Verdict::Agrees || w.tilted)
    }

    fn check(grains: &[Grain], walls: Walls, sigma_pa: [f64; 2]) -> WallCheck {
        let contacts = detect_contacts(grains, &walls, 0.05);
        let states = [StateWalls {
            grains,
            walls,
            loaded: loaded_walls(&[sigma_pa])[0],
            contacts: &contacts,
        }];
        WallCheck::measure(&states, 0.05, 0.1)
    }

    #[test]
    fn right_walls_agree_and_stay_where_they_are() {
        let c = check(&lattice(), BOX, [1.0, 1.0]);
        assert_eq!(c.walls.len(), 4);
        assert!(!disagrees(&c), "{c:?}");
        assert!(c.walls.iter().all(|w| w.offset_m.abs() < 1e-12));
        assert_eq!(c.placed(&BOX), BOX);
    }

    #[test]
    fn an_unloaded_wall_is_not_judged() {
        let c = check(&lattice(), BOX, [1.0, 0.0]);
        let sides: Vec<WallSide> = c.walls.iter().map(|w| w.side).collect();
        assert_eq!(sides, vec![WallSide::Left, WallSide::Right]);
    }

    #[test]
    fn a_wall_is_loaded_in_the_states_that_press_it_hard() {
        let loaded = loaded_walls(&[[0.0, 1.5], [2.0, 4.0], [4.0, 0.5], [-1.0, 0.0]]);
        let lateral: Vec<bool> = loaded.iter().map(|l| l[WallSide::Left as usize]).collect();
        let top: Vec<bool> = loaded.iter().map(|l| l[WallSide::Top as usize]).collect();
        assert_eq!(lateral, vec![false, true, true, false]);
        assert_eq!(top, vec![true, true, false, false]);
        assert_eq!(loaded_walls(&[[0.0, 0.0]]), vec![[false; 4]]);
    }

    #[test]
    fn one_grain_far_off_does_not_move_the_wall() {
        let mut grains = lattice();
        grains[0].centre[0] -= 0.5; // into the left wall by half a radius
        let c = check(&grains, BOX, [1.0, 1.0]);
        assert!(!disagrees(&c), "{c:?}");
    }

    #[test]
    fn a_wall_beyond_the_grains_and_one_inside_are_found() {
        let walls = Walls {
            x_left: -0.5,
            y_top: 9.7,
            ..BOX
        };
        let c = check(&lattice(), walls, [1.0, 1.0]);
        let by = |s| *c.walls.iter().find(|w| w.side == s).unwrap();
        assert_eq!(by(WallSide::Left).verdict, Verdict::Beyond);
        assert!((by(WallSide::Left).offset_m - 0.5).abs() < 1e-12);
        assert_eq!(by(WallSide::Top).verdict, Verdict::Inside);
        assert!((by(WallSide::Top).offset_m + 0.3).abs() < 1e-12);
        assert_eq!(by(WallSide::Right).verdict, Verdict::Agrees);
        assert_eq!(c.placed(&walls), BOX);
    }

    #[test]
    fn a_packing_turned_against_the_walls_is_askew_and_its_turn_is_measured() {
        let phi: f64 = 0.02;
        let turned = turned_lattice(phi);
        let c = check(&turned, BOX, [1.0, 1.0]);
        assert!(disagrees(&c));
        let shared = c.shared_turn_rad().expect("a roll");
        assert!((shared - phi).abs() < 0.3 * phi, "{shared} rad");
        for w in &c.walls {
            assert!(w.tilted, "{w:?}");
            let err = (w.angle_rad() - phi).abs();
            // the lattice's halves hold only two or three rims each
            assert!(err < 0.3 * phi, "{:?}: {} rad", w.side, w.angle_rad());
        }
        assert!(
            check(&lattice(), BOX, [1.0, 1.0])
                .walls
                .iter()
                .all(|w| !w.tilted)
        );
    }

    #[test]
    fn walls_askew_in_different_ways_share_no_turn() {
        let c = check(&lattice(), BOX, [1.0, 1.0]);
        assert_eq!(c.shared_turn_rad(), None, "square walls");
        let lean = |c: &WallCheck, tilts: [f64; 4]| WallCheck {
            walls: c
                .walls
                .iter()
                .zip(tilts)
                .map(|(w, t)| WallOffset {
                    tilt_m: t,
                    tilted: t.abs() > 0.05,
                    ..*w
                })
                .collect(),
            ..c.clone()
        };
        // one bent wall: no roll
        assert_eq!(lean(&c, [0.2, 0.0, 0.0, 0.0]).shared_turn_rad(), None);
        // two walls askew against each other: no roll
        assert_eq!(lean(&c, [0.2, 0.2, 0.0, 0.0]).shared_turn_rad(), None);
        // two walls turned the same way (left and top growing along their axes: clockwise)
        let two = lean(&c, [0.2, 0.0, 0.0, 0.2])
            .shared_turn_rad()
            .expect("a roll");
        assert!(two < 0.0, "{two}");
    }

    #[test]
    fn a_packing_seen_as_a_trapezoid_has_its_lateral_walls_leaning_together() {
        // the picture's scale shrinks upward, as a camera tilted down at the box sees it: the
        // grains' lateral walls lean toward each other
        let seen = leaning_lattice(0.02);
        let c = check(&seen, BOX, [1.0, 1.0]);
        let [l, r] = c.converging_pair().expect("leaning walls");
        assert_eq!([l.side, r.side], [WallSide::Left, WallSide::Right]);
        assert!(l.angle_rad() < 0.0 && r.angle_rad() > 0.0, "{l:?} {r:?}");
        assert_eq!(c.shared_turn_rad(), None);
        assert_eq!(check(&lattice(), BOX, [1.0, 1.0]).converging_pair(), None);
    }

    #[test]
    fn the_squaring_map_makes_leaning_and_turned_walls_square() {
        for seen in [turned_lattice(0.02), leaning_lattice(0.02)] {
            let c = check(&seen, BOX, [1.0, 1.0]);
            assert!(c.walls.iter().any(|w| w.tilted));
            let before = c.walls.iter().fold(0.0f64, |m, w| m.max(w.tilt_m.abs()));
            // the lattice's halves hold two or three rims each, so one map leaves up to a
            // fifth of the tilt; mapped again as the pipeline does, a fiftieth
            let mut squared = seen.clone();
            for _ in 0..3 {
                let map = check(&squared, BOX, [1.0, 1.0]).squaring(&BOX).unwrap();
                for g in squared.iter_mut() {
                    g.centre = map.map(g.centre);
                }
            }
            let again = check(&squared, BOX, [1.0, 1.0]);
            for w in &again.walls {
                assert!(w.tilt_m.abs() < 0.02 * before, "{w:?} against {before}");
                assert!(w.offset_m.abs() < 0.01, "{w:?}");
            }
        }
        let square = check(&lattice(), BOX, [1.0, 1.0]).squaring(&BOX).unwrap();
        let p = square.map([3.0, 7.0]);
        assert!((p[0] - 3.0).abs() < 1e-12 && (p[1] - 7.0).abs() < 1e-12);
    }

    /// The lattice moved by `by` (m), as a camera knocked between two pictures shows it.
    fn moved_lattice(by: [f64; 2]) -> Vec<Grain> {
        lattice()
            .into_iter()
            .map(|g| Grain {
                centre: [g.centre[0] + by[0], g.centre[1] + by[1]],
                ..g
            })
            .collect()
    }

    /// The walls checked over states (each its grains and machine stresses), `BOX` in each.
    fn check_states(states: &[(Vec<Grain>, [f64; 2])]) -> WallCheck {
        let sigma: Vec<[f64; 2]> = states.iter().map(|s| s.1).collect();
        let loaded = loaded_walls(&sigma);
        let states: Vec<StateWalls> = states
            .iter()
            .zip(loaded)
            .map(|((grains, _), loaded)| StateWalls {
                grains,
                walls: BOX,
                loaded,
                contacts: &[],
            })
            .collect();
        WallCheck::measure(&states, 0.05, 0.1)
    }

    #[test]
    fn pictures_moved_during_the_test_drift_and_each_state_is_placed_against_its_grains() {
        let same = check_states(&[(lattice(), [1.0, 1.0]), (lattice(), [1.0, 1.0])]);
        assert!(same.walls.iter().all(|w| !w.drifting), "{same:?}");
        let by = [0.3, -0.2];
        // the third state loads only the lateral walls
        let c = check_states(&[
            (lattice(), [1.0, 1.0]),
            (moved_lattice(by), [1.0, 1.0]),
            (moved_lattice(by), [1.0, 0.0]),
        ]);
        assert!(c.walls.iter().all(|w| w.drifting), "{c:?}");
        let left = c.walls.iter().find(|w| w.side == WallSide::Left).unwrap();
        assert!((left.range_m[0] - 0.0).abs() < 1e-12 && (left.range_m[1] - 0.3).abs() < 1e-12);
        assert_eq!(c.per_state[2][WallSide::Top as usize], None);
        let shifts = c.picture_shifts();
        assert_eq!(shifts[0][0].unwrap().shift_m, 0.0);
        for (axis, want) in [(0, by[0]), (1, by[1])] {
            let moved = shifts[1][axis].unwrap();
            assert!((moved.shift_m - want).abs() < 1e-12, "{moved:?}");
            assert!(moved.widening_m.abs() < 1e-12, "{moved:?}");
        }
        assert_eq!(shifts[2][1], None);
        assert_eq!(c.placed_in_state(0, &BOX), BOX);
        // the unloaded bottom and top walls of the third state follow the second's
        for k in [1, 2] {
            let w = c.placed_in_state(k, &BOX);
            let want = [by[0], 10.0 + by[0], by[1], 10.0 + by[1]];
            for (a, b) in [w.x_left, w.x_right, w.y_bottom, w.y_top]
                .into_iter()
                .zip(want)
            {
                assert!((a - b).abs() < 1e-12, "state {k}: {w:?}");
            }
        }
    }

    proptest! {
        /// Against a naive reference: the closest approach is the median of the few
        /// smallest values, found by sorting everything.
        #[test]
        fn closest_approach_is_the_median_of_the_nearest(
            v in prop::collection::vec(-10.0f64..10.0, 1..40)
        ) {
            let mut sorted = v.clone();
            sorted.sort_by(f64::total_cmp);
            let k = PAIRS_NEAREST.min(sorted.len());
            let near = &sorted[..k];
            let want = if k % 2 == 1 { near[k / 2] } else { 0.5 * (near[k / 2 - 1] + near[k / 2]) };
            prop_assert_eq!(closest_approach(v.into_iter(), PAIRS_NEAREST), Some(want));
        }

        /// Walls shifted by any offsets are put back where the grains touch them.
        #[test]
        fn shifted_walls_are_placed_back(d in prop::array::uniform4(-0.8f64..0.8)) {
            let walls = Walls {
                x_left: -d[0],
                x_right: 10.0 + d[1],
                y_bottom: -d[2],
                y_top: 10.0 + d[3],
            };
            let c = check(&lattice(), walls, [1.0, 1.0]);
            let placed = c.placed(&walls);
            for (a, b) in [
                (placed.x_left, 0.0),
                (placed.x_right, 10.0),
                (placed.y_bottom, 0.0),
                (placed.y_top, 10.0),
            ] {
                prop_assert!((a - b).abs() < 1e-9, "{placed:?}");
            }
        }
    }
}
