//! Where the first picture's grains put the walls and the camera, before tracking.
//!
//! machine.csv's walls are checked against the grains nearest them ([`crate::contacts::walls`]).
//! Three settings act on that check before any grain is tracked:
//! - `walls = "grains"` moves each wall the first state loads by its offset;
//! - `camera_roll_deg = "auto"` measures the camera's roll: when the walls the first picture's
//!   grains show run askew of machine.csv's all the same way
//!   ([`crate::contacts::walls::WallCheck::shared_turn_rad`]), their turn is added to the roll
//!   that positions are turned back by. Walls square with the grains (within the contact
//!   threshold over half a wall), or askew in different ways (a bent or misplaced wall, which
//!   no roll corrects), leave the roll at 0;
//! - `perspective = "auto"` measures the projective map that puts the walls the grains show
//!   onto machine.csv's ([`crate::contacts::walls::WallCheck::squaring`]: a camera tilted
//!   against the plane of the grains, or rolled) and undoes it, where it moves the walls'
//!   corners by over [`PLACED_WITHIN_PX`].
//!
//! Each changes the region detection fits rims in, so the first picture is detected again
//! until neither the walls (by [`PLACED_WITHIN_PX`]), the roll nor the map move, at most
//! [`PLACEMENT_PASSES`] times. A table of pixel positions (TRACKER's) is placed the same way,
//! with nothing to detect again. What is measured is finished through the ledger ([`ROLL`],
//! [`PERSPECTIVE`]), so a resumed run tracks in the same frame.

use super::{PipelineError, walls};
use crate::config::{CameraRoll, Experiment};
use crate::contacts::walls::WallCheck;
use crate::frame::{Grain, Perspective, WallSide, Walls};
use serde::{Deserialize, Serialize};

/// The ledger stage of the camera roll measured on the first picture (one part, the first
/// state's; only with `camera_roll_deg = "auto"`).
pub(super) const ROLL: &str = "camera_roll";

/// The ledger stage of the perspective measured on the first picture (one part, the first
/// state's; only with `perspective = "auto"`).
pub(super) const PERSPECTIVE: &str = "perspective";

/// Detection is run again on the first picture until the walls (and the map's corners) move
/// by no more than this (px) and the roll does not change ...
const PLACED_WITHIN_PX: f64 = 0.5;
/// ... or this many times.
const PLACEMENT_PASSES: usize = 3;

/// Where the walls and the camera stand for the first picture's detection.
#[derive(Debug, Clone, Copy)]
pub(super) struct Placement {
    /// The roll (deg) positions are turned back by.
    pub(super) roll_deg: f64,
    /// The walls detection fits rims inside.
    pub(super) walls: Walls,
    /// The projective map undone, if any.
    pub(super) perspective: Option<Perspective>,
}

impl Placement {
    /// The experiment in this placement's frame.
    pub(super) fn experiment(&self, e: &Experiment) -> Experiment {
        e.with_roll_deg(self.roll_deg)
            .with_perspective(self.perspective)
    }
}

/// What `camera_roll_deg = "auto"` measured on the first picture (the ledger's row).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub(super) struct MeasuredRoll {
    /// The roll (deg) positions are turned back by: the walls' shared turn, or 0.
    pub(super) camera_roll_deg: f64,
    /// The median turn (deg) of the walls the first picture showed with no roll turned
    /// back; None where the first state loads no wall.
    pub(super) shown_deg: Option<f64>,
    /// How many walls were checked, and how many of them ran askew, with no roll.
    pub(super) checked: usize,
    pub(super) askew: usize,
}

impl MeasuredRoll {
    /// What the first pass's check showed, before any roll was turned back.
    fn shown(check: &WallCheck) -> MeasuredRoll {
        MeasuredRoll {
            camera_roll_deg: 0.0,
            shown_deg: check.turn_rad().map(f64::to_degrees),
            checked: check.walls.len(),
            askew: check.walls.iter().filter(|w| w.tilted).count(),
        }
    }

    /// What index.md's walls row adds of the roll measured.
    pub(super) fn cell(&self) -> String {
        if self.camera_roll_deg != 0.0 {
            format!(
                "; camera roll {:+.3} deg measured on the first picture and turned back \
                 (`camera_roll_deg = \"auto\"`)",
                self.camera_roll_deg
            )
        } else {
            "; no camera roll measured on the first picture (`camera_roll_deg = \"auto\"`)".into()
        }
    }

    /// run.log's line on the roll measured.
    pub(super) fn line(&self) -> String {
        let head = "camera roll (`camera_roll_deg = \"auto\"`)";
        let Some(shown) = self.shown_deg else {
            return format!(
                "{head}: the first state's machine stress loads no wall, so the first picture \
                 measures no roll; none is turned back (give `camera_roll_deg` if the wall \
                 check below finds the walls askew)"
            );
        };
        let (checked, askew) = (self.checked, self.askew);
        if self.camera_roll_deg != 0.0 {
            format!(
                "{head}: on the first picture {askew} of {checked} walls ran askew of \
                 machine.csv's, together by {shown:+.3} deg; positions are turned back by \
                 {:+.3} deg about the picture's centre (as `camera_roll_deg = {:.3}` does)",
                self.camera_roll_deg, self.camera_roll_deg
            )
        } else if askew > 0 {
            format!(
                "{head}: on the first picture {askew} of {checked} walls ran askew of \
                 machine.csv's, not all the same way (a camera tilted against the plane of the \
                 grains, or a bent or misplaced wall, which a roll does not correct: the wall \
                 check says which; their median turn {shown:+.3} deg); none is turned back"
            )
        } else {
            format!(
                "{head}: the first picture's {checked} walls are square with machine.csv's \
                 (their median turn {shown:+.3} deg, within the contact threshold over half a \
                 wall); none is turned back"
            )
        }
    }
}

/// What the first picture's grains placed: the last placement's finding and what `"auto"`
/// settings measured.
pub(super) struct Placed<T> {
    pub(super) found: T,
    pub(super) roll: Option<MeasuredRoll>,
    pub(super) perspective: Option<MeasuredPerspective>,
}

/// What `perspective = "auto"` measured on the first picture (the ledger's row): the
/// projective map undone, if any, and the walls' angles it was measured from.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub(super) struct MeasuredPerspective {
    /// The map's coefficients row by row, the last (1) left out; all None where none is
    /// undone (the walls square with machine.csv's). Fields, as the ledger's rows are
    /// plain CSV.
    h0: Option<f64>,
    h1: Option<f64>,
    h2: Option<f64>,
    h3: Option<f64>,
    h4: Option<f64>,
    h5: Option<f64>,
    h6: Option<f64>,
    h7: Option<f64>,
    /// The largest move (px) of the walls' corners under the map (0 for none).
    pub(super) corners_px: f64,
    /// Each wall's angle (deg) on the first picture with no map undone (None for a wall not
    /// checked), and how many ran askew.
    left_deg: Option<f64>,
    right_deg: Option<f64>,
    bottom_deg: Option<f64>,
    top_deg: Option<f64>,
    askew: usize,
}

impl MeasuredPerspective {
    /// What the first pass's check showed, before any map was undone.
    fn shown(check: &WallCheck) -> MeasuredPerspective {
        let angle = |side| {
            check
                .walls
                .iter()
                .find(|w| w.side == side)
                .map(|w| w.angle_rad().to_degrees())
        };
        let askew = check.walls.iter().filter(|w| w.tilted).count();
        MeasuredPerspective::unmapped(WallSide::ALL.map(angle), askew)
    }

    /// No map undone, the walls' angles (deg; left, right, bottom, top) as shown.
    fn unmapped([left, right, bottom, top]: [Option<f64>; 4], askew: usize) -> Self {
        MeasuredPerspective {
            h0: None,
            h1: None,
            h2: None,
            h3: None,
            h4: None,
            h5: None,
            h6: None,
            h7: None,
            corners_px: 0.0,
            left_deg: left,
            right_deg: right,
            bottom_deg: bottom,
            top_deg: top,
            askew,
        }
    }

    /// The same, with the map measured (and how far it moves the corners, m).
    fn with(self, measured: Option<(Perspective, f64)>, pixel_size_m: f64) -> Self {
        let Some((map, corners_m)) = measured else {
            return self;
        };
        let h = map.h;
        MeasuredPerspective {
            h0: Some(h[0][0]),
            h1: Some(h[0][1]),
            h2: Some(h[0][2]),
            h3: Some(h[1][0]),
            h4: Some(h[1][1]),
            h5: Some(h[1][2]),
            h6: Some(h[2][0]),
            h7: Some(h[2][1]),
            corners_px: corners_m / pixel_size_m,
            ..self
        }
    }

    /// The map undone, if any.
    pub(super) fn map(&self) -> Option<Perspective> {
        Some(Perspective {
            h: [
                [self.h0?, self.h1?, self.h2?],
                [self.h3?, self.h4?, self.h5?],
                [self.h6?, self.h7?, 1.0],
            ],
        })
    }

    /// What index.md's walls row adds of the perspective measured.
    pub(super) fn cell(&self) -> String {
        match self.map() {
            Some(_) => format!(
                "; a perspective measured on the first picture and undone (`perspective = \
                 \"auto\"`; the walls' corners moved by up to {:.2} px)",
                self.corners_px
            ),
            None => {
                "; no perspective measured on the first picture (`perspective = \"auto\"`)".into()
            }
        }
    }

    /// run.log's line on the perspective measured.
    pub(super) fn line(&self) -> String {
        let head = "perspective (`perspective = \"auto\"`)";
        let angles: Vec<String> = WallSide::ALL
            .into_iter()
            .zip([self.left_deg, self.right_deg, self.bottom_deg, self.top_deg])
            .filter_map(|(side, a)| Some(format!("{} {:+.3}", side_name(side), a?)))
            .collect();
        if angles.is_empty() {
            return format!(
                "{head}: the first state's machine stress loads no wall, so the first picture \
                 measures no perspective; none is undone"
            );
        }
        let angles = angles.join(", ");
        match self.map() {
            Some(_) => format!(
                "{head}: on the first picture {} walls ran askew of machine.csv's (deg: \
                 {angles}); positions are mapped through the projective map that squares them \
                 (it moves the walls' corners by up to {:.2} px)",
                self.askew, self.corners_px
            ),
            None => format!(
                "{head}: the first picture's walls are square with machine.csv's (deg: \
                 {angles}); no map is undone"
            ),
        }
    }
}

/// A wall's short name.
fn side_name(side: WallSide) -> &'static str {
    side.name().trim_start_matches("wall_")
}

/// Place the walls (when `move_walls`), the camera's roll (when `camera_roll_deg = "auto"`)
/// and its perspective (when `perspective = "auto"`) against the first picture's grains.
/// `find` gives, for a placement, what it found (detected grains, say) and those grains in
/// the physical frame it puts them in; `machine` is the first state's walls and `loaded` the
/// walls that state loads.
pub(super) fn place<T>(
    e: &Experiment,
    machine: Walls,
    loaded: [bool; 4],
    move_walls: bool,
    mut find: impl FnMut(&Placement) -> Result<(T, Vec<Grain>), PipelineError>,
) -> Result<Placed<T>, PipelineError> {
    let auto_roll = matches!(e.camera_roll_deg, CameraRoll::Measured(_));
    let auto_perspective = e.perspective.is_some();
    let mut at = Placement {
        roll_deg: e.roll_deg(),
        walls: machine,
        perspective: None,
    };
    let (mut found, mut grains) = find(&at)?;
    let (mut roll, mut perspective) = (None, None);
    if !(move_walls || auto_roll || auto_perspective) {
        return Ok(Placed {
            found,
            roll,
            perspective,
        });
    }
    let within = PLACED_WITHIN_PX * e.pixel_size_m;
    for _ in 0..PLACEMENT_PASSES {
        let check = walls::picture_check(e, &grains, machine, loaded)?;
        roll.get_or_insert(MeasuredRoll::shown(&check));
        perspective.get_or_insert(MeasuredPerspective::shown(&check));
        let turn = if !auto_roll {
            0.0
        } else if at.roll_deg == 0.0 {
            check.shared_turn_rad().map_or(0.0, f64::to_degrees)
        } else {
            refined(check.turn_rad(), &machine, e.pixel_size_m)
        };
        let squaring = check
            .squaring(&machine)
            .filter(|_| auto_perspective)
            .filter(|map| corner_move(map, &machine) > within);
        let next = Placement {
            roll_deg: at.roll_deg + turn,
            walls: if move_walls {
                check.placed(&machine)
            } else {
                machine
            },
            perspective: match (at.perspective, squaring) {
                (Some(p), Some(q)) => Some(p.then(&q)),
                (p, q) => q.or(p),
            },
        };
        let still = walls::largest_move(&next.walls, &at.walls) <= within;
        if turn == 0.0 && squaring.is_none() && still {
            break;
        }
        at = next;
        (found, grains) = find(&at)?;
    }
    Ok(Placed {
        found,
        roll: roll.filter(|_| auto_roll).map(|r| MeasuredRoll {
            camera_roll_deg: at.roll_deg,
            ..r
        }),
        perspective: perspective.filter(|_| auto_perspective).map(|p| {
            let measured = at.perspective.map(|map| (map, corner_move(&map, &machine)));
            p.with(measured, e.pixel_size_m)
        }),
    })
}

/// The largest distance (m) a map moves a corner of the walls by.
fn corner_move(map: &Perspective, walls: &Walls) -> f64 {
    [
        [walls.x_left, walls.y_bottom],
        [walls.x_right, walls.y_bottom],
        [walls.x_right, walls.y_top],
        [walls.x_left, walls.y_top],
    ]
    .into_iter()
    .map(|c| {
        let m = map.map(c);
        (m[0] - c[0]).hypot(m[1] - c[1])
    })
    .fold(0.0, f64::max)
}

/// Once the walls showed a roll, what is left of it (deg): the walls' median turn, where it
/// moves the box's corners by over [`PLACED_WITHIN_PX`] about its middle; 0 otherwise.
fn refined(turn_rad: Option<f64>, walls: &Walls, pixel_size_m: f64) -> f64 {
    let half_diagonal = 0.5 * walls.width().hypot(walls.height());
    match turn_rad {
        Some(t) if t.abs() * half_diagonal > PLACED_WITHIN_PX * pixel_size_m => t.to_degrees(),
        _ => 0.0,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn roll(camera_roll_deg: f64, shown_deg: Option<f64>, askew: usize) -> MeasuredRoll {
        MeasuredRoll {
            camera_roll_deg,
            shown_deg,
            checked: 4,
            askew,
        }
    }

    #[test]
    fn run_log_says_whether_a_roll_was_turned_back_and_why_not() {
        let turned = roll(-0.3, Some(-0.29), 4).line();
        assert!(turned.contains("4 of 4 walls ran askew"), "{turned}");
        assert!(turned.contains("turned back by -0.300 deg"), "{turned}");
        let square = roll(0.0, Some(0.01), 0).line();
        assert!(square.contains("square with machine.csv's"), "{square}");
        let bent = roll(0.0, Some(0.01), 1).line();
        assert!(bent.contains("not all the same way"), "{bent}");
        let unloaded = roll(0.0, None, 0).line();
        assert!(unloaded.contains("loads no wall"), "{unloaded}");
        assert!(
            roll(-0.3, Some(-0.29), 4)
                .cell()
                .contains("camera roll -0.300 deg")
        );
        assert!(roll(0.0, Some(0.01), 0).cell().contains("no camera roll"));
    }

    #[test]
    fn a_measured_perspective_reads_back_its_map_and_says_what_it_did() {
        let none = MeasuredPerspective::unmapped([Some(-0.18), Some(0.17), None, Some(0.01)], 2);
        assert_eq!(none.map(), None);
        assert!(none.line().contains("no map is undone"), "{}", none.line());
        assert!(
            none.line()
                .contains("left -0.180, right +0.170, top +0.010")
        );
        let h = [[1.0, 0.01, 0.002], [0.0, 1.0, 0.0], [0.03, 0.0, 1.0]];
        let map = Perspective { h };
        let measured = none.with(Some((map, 4.8e-4)), 1.6e-4);
        assert_eq!(measured.map(), Some(map));
        assert!(
            measured.line().contains("up to 3.00 px"),
            "{}",
            measured.line()
        );
        assert!(measured.cell().contains("a perspective measured"));
        // the ledger's headerless row reads back to the same
        let mut w = csv::WriterBuilder::new()
            .has_headers(false)
            .from_writer(vec![]);
        w.serialize(measured).unwrap();
        let text = String::from_utf8(w.into_inner().unwrap()).unwrap();
        let mut r = csv::ReaderBuilder::new()
            .has_headers(false)
            .from_reader(text.as_bytes());
        let back: MeasuredPerspective = r.deserialize().next().unwrap().unwrap();
        assert_eq!(back, measured);
    }
}
