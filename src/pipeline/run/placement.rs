//! Where the first picture's grains put the walls and the camera, before tracking.
//!
//! machine.csv's walls are checked against the grains nearest them ([`crate::contacts::walls`]).
//! Two settings act on that check before any grain is tracked:
//! - `walls = "grains"` moves each wall the first state loads by its offset;
//! - `camera_roll_deg = "auto"` measures the camera's roll: when the walls the first picture's
//!   grains show run askew of machine.csv's all the same way
//!   ([`crate::contacts::walls::WallCheck::shared_turn_rad`]), their turn is added to the roll
//!   that positions are turned back by. Walls square with the grains (within the contact
//!   threshold over half a wall), or askew in different ways (a bent or misplaced wall, which
//!   no roll corrects), leave the roll at 0.
//!
//! Either changes the region detection fits rims in, so the first picture is detected again
//! until neither the walls (by [`PLACED_WITHIN_PX`]) nor the roll move, at most
//! [`PLACEMENT_PASSES`] times. A table of pixel positions (TRACKER's) is placed the same way,
//! with nothing to detect again. The roll measured is finished through the ledger
//! ([`ROLL`]), so a resumed run tracks in the same frame.

use super::{PipelineError, walls};
use crate::config::{CameraRoll, Experiment};
use crate::frame::{Grain, Walls};
use serde::{Deserialize, Serialize};

/// The ledger stage of the camera roll measured on the first picture (one part, the first
/// state's; only with `camera_roll_deg = "auto"`).
pub(super) const ROLL: &str = "camera_roll";

/// Detection is run again on the first picture until the walls move by no more than this
/// (px) and the roll does not change ...
const PLACED_WITHIN_PX: f64 = 0.5;
/// ... or this many times.
const PLACEMENT_PASSES: usize = 3;

/// Where the walls and the camera stand for the first picture's detection.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) struct Placement {
    /// The roll (deg) positions are turned back by.
    pub(super) roll_deg: f64,
    /// The walls detection fits rims inside.
    pub(super) walls: Walls,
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

/// Place the walls (when `move_walls`) and the camera's roll (when `camera_roll_deg =
/// "auto"`) against the first picture's grains. `find` gives, for a placement, what it found
/// (detected grains, say) and those grains in the physical frame it puts them in; `machine`
/// is the first state's walls and `loaded` the walls that state loads. Returns the last
/// placement's finding, the placement, and the roll measured (only with `"auto"`).
pub(super) fn place<T>(
    e: &Experiment,
    machine: Walls,
    loaded: [bool; 4],
    move_walls: bool,
    mut find: impl FnMut(&Placement) -> Result<(T, Vec<Grain>), PipelineError>,
) -> Result<(T, Placement, Option<MeasuredRoll>), PipelineError> {
    let auto = matches!(e.camera_roll_deg, CameraRoll::Measured(_));
    let mut at = Placement {
        roll_deg: e.roll_deg(),
        walls: machine,
    };
    let (mut found, mut grains) = find(&at)?;
    let mut measured = None;
    if !(move_walls || auto) {
        return Ok((found, at, None));
    }
    for _ in 0..PLACEMENT_PASSES {
        let check = walls::picture_check(e, &grains, machine, loaded)?;
        measured.get_or_insert(MeasuredRoll {
            camera_roll_deg: 0.0,
            shown_deg: check.turn_rad().map(f64::to_degrees),
            checked: check.walls.len(),
            askew: check.walls.iter().filter(|w| w.tilted).count(),
        });
        let turn = if !auto {
            0.0
        } else if at.roll_deg == 0.0 {
            check.shared_turn_rad().map_or(0.0, f64::to_degrees)
        } else {
            refined(check.turn_rad(), &machine, e.pixel_size_m)
        };
        let next = Placement {
            roll_deg: at.roll_deg + turn,
            walls: if move_walls {
                check.placed(&machine)
            } else {
                machine
            },
        };
        let still =
            walls::largest_move(&next.walls, &at.walls) <= PLACED_WITHIN_PX * e.pixel_size_m;
        if turn == 0.0 && still {
            break;
        }
        at = next;
        (found, grains) = find(&at)?;
    }
    let roll = auto.then(|| MeasuredRoll {
        camera_roll_deg: at.roll_deg,
        ..measured.expect("measured on the first pass")
    });
    Ok((found, at, roll))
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
}
