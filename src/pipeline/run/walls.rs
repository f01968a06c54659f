//! machine.csv's walls checked against the grains nearest them in every state
//! ([`crate::contacts::walls`]); with `walls = "grains"` moved there: detection fits the first
//! picture's rims inside the walls its grains show (detected again until they stay within
//! half a pixel), the averaged refits inside the same, and every state's contacts are found
//! against the walls its own grains show; with `walls = "grains_per_state"` each state's walls
//! are moved by that state's own offsets (each averaged refit inside the walls its picture's
//! tracked grains show). run.log and index.md say where the walls stand and, where they
//! disagree with the grains, which column of machine.csv to check, and whether the walls'
//! offsets drift over the states (the pictures moving against the machine).

use super::kinematics::{contact_threshold, contacts_of_found};
use super::{PipelineError, StateGeometry};
use crate::config::{Experiment, Input, WallPlacement};
use crate::contacts::walls::{
    INSIDE_MARGIN_PX, NEAREST, StateWalls, Verdict, WallCheck, loaded_walls, nearest_state,
    stress_on,
};
use crate::frame::{Grain, WallSide, Walls};
use crate::io::tables::{GrainRow, MachineRow};
use crate::mechanics::overlap_stress::estimated_axis;
use rayon::prelude::*;
use std::collections::HashMap;

/// Which walls each of these states loads (by [`WallSide`]); a wall CDM holds fixed
/// (`cdm.fixed_walls`, no stress measured on it) counts as loaded in every state, so it is
/// checked against the grains pressed on it.
pub(in crate::pipeline) fn loaded<'a>(
    e: &Experiment,
    machine: impl Iterator<Item = &'a MachineRow>,
) -> Vec<[bool; 4]> {
    let sigma: Vec<[f64; 2]> = machine.map(|m| [m.sigma_xx_pa, m.sigma_yy_pa]).collect();
    let fixed = e.cdm.fixed();
    loaded_walls(&sigma)
        .into_iter()
        .map(|l| std::array::from_fn(|w| l[w] || fixed[w]))
        .collect()
}

/// The offsets of machine.csv's `walls` (the ones `loaded`) from one picture's `grains`: what
/// detection and the refits, with `walls = "grains"`, fit the rims inside
/// ([`WallCheck::placed`]).
pub(in crate::pipeline) fn picture_check(
    e: &Experiment,
    grains: &[Grain],
    walls: Walls,
    loaded: [bool; 4],
) -> Result<WallCheck, PipelineError> {
    let state = StateWalls {
        grains,
        walls,
        loaded,
        contacts: &[],
    };
    Ok(WallCheck::measure(
        &[state],
        contact_threshold(e, grains)?,
        INSIDE_MARGIN_PX * e.pixel_size_m,
    ))
}

/// What `walls = "grains_per_state"` took out of each state's positions: the turn (rad,
/// counter-clockwise) and the shift (m, x and y) of its pictures against the first state's.
pub(super) struct Registration {
    pub(super) turns_rad: Vec<f64>,
    pub(super) shifts_m: Vec<[f64; 2]>,
}

/// With `walls = "grains_per_state"`, each state's grains registered to machine.csv (`machine`,
/// one row per state), from the grains of `rows` against its walls:
/// - the turn its walls show against the first state's ([`WallCheck::state_turns`]) is turned
///   back about its box's centre, where the largest turn moves the box's corners by over
///   [`TURNED_BEYOND_PX`] (below that it is noise, and nothing is turned), and what is left
///   of it turned back again ([`TURN_SETTLED_PX`]);
/// - then the shift ([`WallCheck::picture_shifts`]) is taken out.
///
/// Both come out of the positions (`x_m`, `y_m`, `theta_rad`) and their change out of the
/// increments (`dx_m`, `dy_m`, `dtheta_rad`); the image columns stay as the pictures show
/// them. A state that shows no wall (or not both walls of a pair) takes the nearest state's
/// turn (shift) that does (the earlier of two; none: 0).
pub(super) fn registered(
    e: &Experiment,
    machine: &[&MachineRow],
    rows: Vec<GrainRow>,
) -> Result<(Vec<GrainRow>, Registration), PipelineError> {
    let mut check = state_check(e, machine, &rows)?;
    let mut rows = rows;
    let mut turns = vec![0.0; machine.len()];
    let mut residual = state_turns(&check, machine, e.pixel_size_m, TURNED_BEYOND_PX);
    for _ in 0..TURN_PASSES {
        if residual.iter().all(|&t| t == 0.0) {
            break;
        }
        rows = turned_back(rows, &residual, machine);
        for (t, r) in turns.iter_mut().zip(&residual) {
            *t += r;
        }
        // the walls' offsets again, of the turned grains, and what is left of the turn
        check = state_check(e, machine, &rows)?;
        residual = state_turns(&check, machine, e.pixel_size_m, TURN_SETTLED_PX);
    }
    let shifts = state_shifts(&check);
    let rows = moved(rows, None, |k, [x, y]| [x - shifts[k][0], y - shifts[k][1]]);
    let registration = Registration {
        turns_rad: turns,
        shifts_m: shifts,
    };
    Ok((rows, registration))
}

/// A turn that moves the box's corners by less than this (px) is not turned back.
const TURNED_BEYOND_PX: f64 = 0.5;

/// Once turning back, what is left of the turn is turned back again while it moves the
/// corners by over this (px), in at most [`TURN_PASSES`] passes: a wall's angle is measured
/// from the closest rims of its two halves, and which rims are closest changes with the
/// turn, so one pass is off by a few percent of a large turn (on the sample 3.104 deg for 3,
/// 1.570 for 1.5: enough to miss wall contacts at the ends) and the next measures the rest
/// on grains nearly square to the walls.
const TURN_SETTLED_PX: f64 = 0.05;

/// At most this many passes of turning back.
const TURN_PASSES: usize = 4;

/// The rows with each state's positions turned back by its turn (rad) about its box's centre.
fn turned_back(rows: Vec<GrainRow>, turns: &[f64], machine: &[&MachineRow]) -> Vec<GrainRow> {
    let centre = |k: usize| {
        let w = machine[k].walls();
        [0.5 * (w.x_left + w.x_right), 0.5 * (w.y_bottom + w.y_top)]
    };
    moved(rows, Some(turns), |k, [x, y]| {
        let [cx, cy] = centre(k);
        let (sin, cos) = (-turns[k]).sin_cos();
        let (dx, dy) = (x - cx, y - cy);
        [cx + cos * dx - sin * dy, cy + sin * dx + cos * dy]
    })
}

/// The walls of each state (`machine`, one row per state) checked against its grains in
/// `rows`.
fn state_check(
    e: &Experiment,
    machine: &[&MachineRow],
    rows: &[GrainRow],
) -> Result<WallCheck, PipelineError> {
    let mut grains: Vec<Vec<Grain>> = vec![Vec::new(); machine.len()];
    for r in rows.iter().filter(|r| r.status != "lost") {
        grains[r.state].push(Grain {
            centre: [r.x_m, r.y_m],
            radius: r.radius_m,
            theta: 0.0,
        });
    }
    let states: Vec<StateWalls> = grains
        .iter()
        .zip(machine)
        .zip(loaded(e, machine.iter().copied()))
        .map(|((grains, m), loaded)| StateWalls {
            grains,
            walls: m.walls(),
            loaded,
            contacts: &[],
        })
        .collect();
    let first = grains.first().map_or(&[][..], |g| &g[..]);
    Ok(WallCheck::measure(
        &states,
        contact_threshold(e, first)?,
        INSIDE_MARGIN_PX * e.pixel_size_m,
    ))
}

/// Per state, the value of the nearest state that has one (the earlier of two; none: 0).
fn nearest_filled(values: &[Option<f64>]) -> Vec<f64> {
    (0..values.len())
        .map(|k| nearest_state(values.len(), k, |j| values[j]).unwrap_or(0.0))
        .collect()
}

/// Each state's turn against the first state's (rad; all 0 where the largest moves the box's
/// corners by under `beyond_px`).
fn state_turns(
    check: &WallCheck,
    machine: &[&MachineRow],
    pixel_size_m: f64,
    beyond_px: f64,
) -> Vec<f64> {
    let turns = nearest_filled(&check.state_turns());
    let first = turns.first().copied().unwrap_or(0.0);
    let turns: Vec<f64> = turns.iter().map(|t| t - first).collect();
    let half_diagonal = machine.first().map_or(0.0, |m| {
        let w = m.walls();
        0.5 * (w.x_right - w.x_left).hypot(w.y_top - w.y_bottom)
    });
    let largest = turns.iter().fold(0.0f64, |m, t| m.max(t.abs()));
    if largest * half_diagonal < beyond_px * pixel_size_m {
        vec![0.0; turns.len()]
    } else {
        turns
    }
}

/// Each state's shift against the first state (m, x and y; [`WallCheck::picture_shifts`]).
fn state_shifts(check: &WallCheck) -> Vec<[f64; 2]> {
    let shifts = check.picture_shifts();
    let along = |axis: usize| {
        let values: Vec<Option<f64>> = shifts.iter().map(|s| s[axis].map(|c| c.shift_m)).collect();
        nearest_filled(&values)
    };
    let (x, y) = (along(0), along(1));
    x.into_iter().zip(y).map(|(x, y)| [x, y]).collect()
}

/// The rows with each state's positions mapped by `to` (state, position) and, with `turns`,
/// turned by them (rad, taken out of `theta_rad`); the increments lose the change of both
/// from the state before.
fn moved(
    mut rows: Vec<GrainRow>,
    turns: Option<&[f64]>,
    to: impl Fn(usize, [f64; 2]) -> [f64; 2],
) -> Vec<GrainRow> {
    let turn = |k: usize| turns.map_or(0.0, |t| t[k]);
    let mut moves: HashMap<(usize, usize), [f64; 2]> = HashMap::new();
    for r in rows.iter_mut() {
        let [x, y] = to(r.state, [r.x_m, r.y_m]);
        moves.insert((r.state, r.grain), [x - r.x_m, y - r.y_m]);
        [r.x_m, r.y_m] = [x, y];
        r.theta_rad -= turn(r.state);
    }
    for r in rows.iter_mut().filter(|r| r.state > 0) {
        let [mx, my] = moves[&(r.state, r.grain)];
        let [bx, by] = moves
            .get(&(r.state - 1, r.grain))
            .copied()
            .unwrap_or([f64::NAN; 2]);
        r.dx_m += mx - bx;
        r.dy_m += my - by;
        r.dtheta_rad -= turn(r.state) - turn(r.state - 1);
    }
    rows
}

/// The first state of the largest value in size, and the value ((0, 0) if none).
fn largest(values: impl Iterator<Item = f64>) -> (usize, f64) {
    values.enumerate().fold(
        (0, 0.0),
        |best, (k, v)| if v.abs() > best.1.abs() { (k, v) } else { best },
    )
}

/// run.log's line on the registration of `walls = "grains_per_state"`: the largest turn and
/// shift taken out of the positions, and where.
pub(super) fn registration_line(e: &Experiment, r: &Registration) -> String {
    let px = e.pixel_size_m;
    let (kt, turn) = largest(r.turns_rad.iter().copied());
    let (kx, x) = largest(r.shifts_m.iter().map(|s| s[0] / px));
    let (ky, y) = largest(r.shifts_m.iter().map(|s| s[1] / px));
    let turned = if turn == 0.0 {
        format!("no turn (none moves the box's corners by over {TURNED_BEYOND_PX} px)")
    } else {
        format!(
            "a turn of up to {:+.3} deg (state {kt}) turned back",
            turn.to_degrees()
        )
    };
    format!(
        "pictures registered to machine.csv state by state (`walls = \"grains_per_state\"`), \
         against the first state, from the walls its grains show: {turned}; then the shift \
         (half the difference of the changes of two opposite walls' offsets) taken out of the \
         positions and increments, up to {x:+.2} px along x (state {kx}) and {y:+.2} px along \
         y (state {ky}); then each state's walls moved by what is left of its own offsets"
    )
}

/// The largest distance (m) between the faces of two sets of walls.
pub(in crate::pipeline) fn largest_move(a: &Walls, b: &Walls) -> f64 {
    [
        a.x_left - b.x_left,
        a.x_right - b.x_right,
        a.y_bottom - b.y_bottom,
        a.y_top - b.y_top,
    ]
    .into_iter()
    .fold(0.0, |m, d| m.max(d.abs()))
}

/// Measure the walls' offsets over the states; with `walls = "grains"` move every state's
/// walls by them and detect its contacts again.
pub(super) fn place_walls(
    e: &Experiment,
    geometry: &mut [StateGeometry],
    machine: &[MachineRow],
) -> Result<WallCheck, PipelineError> {
    let check = measure(e, geometry, machine)?;
    if e.walls != WallPlacement::Machine && !check.walls.is_empty() {
        geometry.par_iter_mut().enumerate().try_for_each(|(k, g)| {
            g.walls = match e.walls {
                WallPlacement::GrainsPerState => check.placed_in_state(k, &g.walls),
                _ => check.placed(&g.walls),
            };
            g.contacts = contacts_of_found(&g.grains, &g.walls, e, &g.margin_m)?;
            Ok::<_, PipelineError>(())
        })?;
    }
    Ok(check)
}

fn measure(
    e: &Experiment,
    geometry: &[StateGeometry],
    machine: &[MachineRow],
) -> Result<WallCheck, PipelineError> {
    let first = geometry.first().map_or(&[][..], |g| &g.grains[..]);
    let states: Vec<StateWalls> = geometry
        .iter()
        .zip(loaded(e, machine.iter()))
        .map(|(g, loaded)| StateWalls {
            grains: &g.grains,
            walls: g.walls,
            loaded,
            contacts: &g.contacts,
        })
        .collect();
    Ok(WallCheck::measure(
        &states,
        contact_threshold(e, first)?,
        INSIDE_MARGIN_PX * e.pixel_size_m,
    ))
}

/// machine.csv's column of a wall.
fn column(side: WallSide) -> &'static str {
    match side {
        WallSide::Left => "x_left_m",
        WallSide::Right => "x_right_m",
        WallSide::Bottom => "y_bottom_m",
        WallSide::Top => "y_top_m",
    }
}

/// run.log's line on the walls that grains touch in states where machine.csv gives them no
/// stress (None where there are none). CDM loads the network by the wall stresses only, so a
/// touched wall without one cannot push back: no static force set balances the grains
/// against it, and those states do not converge.
pub(super) fn unloaded_line(
    geometry: &[StateGeometry],
    machine: &[MachineRow],
    fixed: [bool; 4],
) -> Option<String> {
    let touching = geometry.iter().map(|g| {
        WallSide::ALL.map(|side| {
            let on = |c: &&crate::frame::Contact| c.j == crate::frame::Body::Wall(side);
            g.contacts.iter().filter(on).count()
        })
    });
    let sigma = machine.iter().map(|m| [m.sigma_xx_pa, m.sigma_yy_pa]);
    let unloaded = unloaded_touched(touching.zip(sigma));
    let sentences: Vec<String> = WallSide::ALL
        .iter()
        .zip(unloaded)
        .filter(|(side, (states, _))| *states > 0 && !fixed[**side as usize])
        .map(|(&side, (states, contacts))| {
            let stress = match side {
                WallSide::Left | WallSide::Right => "sigma_xx_pa",
                WallSide::Bottom | WallSide::Top => "sigma_yy_pa",
            };
            format!(
                "{} has no stress ({stress} <= 0) in {states} of the {} states, where grains \
                 touch it ({contacts} contacts)",
                side.name(),
                machine.len()
            )
        })
        .collect();
    (!sentences.is_empty()).then(|| {
        format!(
            "walls: machine.csv's {}; CDM is loaded by the wall stresses only, so a touched \
             wall without one cannot push back and those states find no static solution: give \
             the measured stress there, or hold the wall fixed (`cdm.fixed_walls`) to have its \
             stress inferred",
            sentences.join("; ")
        )
    })
}

/// run.log's line on the walls `cdm.fixed_walls` holds: what is then not used of machine.csv
/// and where the stress on them is; None when none is fixed.
pub(super) fn fixed_line(e: &Experiment) -> Option<String> {
    if e.cdm.fixed_walls.is_empty() {
        return None;
    }
    let names: Vec<&str> = e.cdm.fixed_walls.iter().map(|w| w.name()).collect();
    let unused = unmeasured(e).map_or(String::new(), |(unused, _)| {
        format!(" machine.csv's sigma_{unused}_pa is not used (CDM, k_n calibration);")
    });
    let overlaps = overlaps_axis(e).map_or(String::new(), |a| {
        format!(
            "; the same stress from the measured overlaps in sigma_{a}_overlaps_pa, its \
             gap-noise sd in sigma_{a}_overlaps_sd_pa"
        )
    });
    let spread = if e.cdm.uncertainty_runs >= 2 {
        "; its spread over the solves on re-drawn geometry in sigma_*_cdm_spread_pa, a lower \
         bound on its error (docs/STAGES.md)"
    } else {
        "; cdm.uncertainty_runs = 8 gives its spread"
    };
    Some(format!(
        "walls: CDM holds {} fixed (cdm.fixed_walls):{unused} the stress on them is an output, \
         states.csv's sigma_xx_cdm_pa and sigma_yy_cdm_pa (the Weber stress of the CDM \
         forces){spread}{overlaps}",
        names.join(" and ")
    ))
}

/// Per wall, over the states (grain contacts on each wall, machine stresses on the lateral
/// walls and on the bottom and top, Pa): how many states touch it with no positive stress on
/// it, and their contacts with it.
fn unloaded_touched(states: impl Iterator<Item = ([usize; 4], [f64; 2])>) -> [(usize, usize); 4] {
    let mut out = [(0, 0); 4];
    for (touching, sigma_pa) in states {
        for side in WallSide::ALL {
            let sigma = stress_on(side, sigma_pa);
            let n = touching[side as usize];
            if n > 0 && sigma.is_finite() && sigma <= 0.0 {
                out[side as usize].0 += 1;
                out[side as usize].1 += n;
            }
        }
    }
    out
}

/// The axis whose walls are both fixed, so machine.csv's stress on it is not used, and the
/// one that is ("xx", "yy"); None when both are measured.
fn unmeasured(e: &Experiment) -> Option<(&'static str, &'static str)> {
    match crate::forces::cdm::measured_axes(e.cdm.fixed()) {
        [false, _] => Some(("xx", "yy")),
        [_, false] => Some(("yy", "xx")),
        _ => None,
    }
}

/// The name of the axis whose stress states.csv's overlaps columns estimate
/// ([`estimated_axis`]); None for none.
fn overlaps_axis(e: &Experiment) -> Option<&'static str> {
    estimated_axis(crate::forces::cdm::measured_axes(e.cdm.fixed())).map(|a| ["xx", "yy"][a])
}

/// index.md's note on the walls CDM holds fixed, to follow the offsets cell ("" for none).
pub(super) fn fixed_cell(e: &Experiment) -> String {
    if e.cdm.fixed_walls.is_empty() {
        return String::new();
    }
    let names: Vec<&str> = e.cdm.fixed_walls.iter().map(|&w| name(w)).collect();
    let error = unmeasured(e).map_or(String::new(), |(_, used)| {
        format!("; the pressure error below is sigma_{used}'s")
    });
    let spread = if e.cdm.uncertainty_runs >= 2 {
        ", its spread sigma_*_cdm_spread_pa"
    } else {
        ""
    };
    let overlaps = overlaps_axis(e).map_or(String::new(), |a| {
        format!(", from the overlaps sigma_{a}_overlaps_pa ± sigma_{a}_overlaps_sd_pa")
    });
    format!(
        "; held fixed by CDM: {} (their stress inferred, states.csv's \
         sigma_*_cdm_pa{spread}{overlaps}{error})",
        names.join(", ")
    )
}

/// A wall's short name.
fn name(side: WallSide) -> &'static str {
    side.name().trim_start_matches("wall_")
}

/// Each checked wall's offset in px (+ beyond the grains, - inside), as index.md shows them;
/// None where no state loads a wall.
pub(super) fn offsets_cell(e: &Experiment, check: &WallCheck) -> Option<String> {
    if check.walls.is_empty() {
        return None;
    }
    let walls: Vec<String> = check
        .walls
        .iter()
        .map(|w| {
            let mark = match w.verdict {
                Verdict::Agrees => String::new(),
                Verdict::Beyond => format!(" (beyond the grains: check `{}`)", column(w.side)),
                Verdict::Inside => format!(" (inside the grains: check `{}`)", column(w.side)),
            };
            let askew = if w.tilted {
                format!(" (askew by {:+.2} deg)", w.angle_rad().to_degrees())
            } else {
                String::new()
            };
            let px = e.pixel_size_m;
            let drift = if w.drifting {
                format!(
                    " (drifting: {:+.2} to {:+.2} over the states)",
                    w.range_m[0] / px,
                    w.range_m[1] / px
                )
            } else {
                String::new()
            };
            format!(
                "{} {:+.2}{mark}{askew}{drift}",
                name(w.side),
                w.offset_m / px
            )
        })
        .collect();
    let placed = match (e.walls, &e.input) {
        (WallPlacement::Machine, _) => "",
        (WallPlacement::Grains, Input::Pictures) => {
            "; each loaded wall moved by its offset (`walls = \"grains\"`; detection fitted the \
             first picture's rims inside the walls its grains show)"
        }
        (WallPlacement::Grains, _) => {
            "; each loaded wall moved by its offset (`walls = \"grains\"`)"
        }
        (WallPlacement::GrainsPerState, _) => {
            "; each state's positions registered to machine.csv by the shift its walls show, \
             and its loaded walls moved by what is left of its own offsets (`walls = \
             \"grains_per_state\"`)"
        }
    };
    Some(format!("{}{placed}", walls.join(", ")))
}

/// run.log's line on the walls: their offsets, and what to do where one disagrees.
pub(super) fn walls_line(e: &Experiment, check: &WallCheck) -> String {
    let Some(cell) = offsets_cell(e, check) else {
        return "walls: no state's machine stress loads a wall, so none is checked against \
                the grains"
            .into();
    };
    let px = e.pixel_size_m;
    let mut line = format!(
        "walls against the grains nearest them (at each wall's middle: the mean over its two \
         halves of the median gap of their {NEAREST} closest rims, median over the states that \
         load the wall; px, + beyond the grains, - inside; the grain pairs' own closest \
         approach {:+.2} px): {cell}",
        check.pairs_m / px
    );
    for sentence in [
        offset_sentence(e, check),
        scale_sentence(check),
        askew_sentence(e, check),
        drift_sentence(e, check),
    ]
    .into_iter()
    .flatten()
    {
        line.push_str(&sentence);
    }
    line
}

/// What run.log adds of the walls off their grains: each one's column and distance, and what
/// to do.
fn offset_sentence(e: &Experiment, check: &WallCheck) -> Option<String> {
    let px = e.pixel_size_m;
    let wrong: Vec<String> = check
        .walls
        .iter()
        .filter(|w| w.verdict != Verdict::Agrees)
        .map(|w| {
            let d = w.offset_m.abs();
            let (where_, cost) = match w.verdict {
                Verdict::Beyond => ("beyond", " (its contacts are missed)"),
                _ => (
                    "inside",
                    " (they overlap it far more than they overlap each other)",
                ),
            };
            let cost = if e.walls == WallPlacement::Machine {
                cost
            } else {
                ""
            };
            format!(
                "the {} wall (`{}`) stands {:.2} px ({:.3} mm) {where_} the grains that touch \
                 it{cost}",
                name(w.side),
                column(w.side),
                d / px,
                d * 1e3
            )
        })
        .collect();
    if wrong.is_empty() {
        return None;
    }
    let drifting = check.walls.iter().any(|w| w.drifting);
    let what = match e.walls {
        WallPlacement::Machine if drifting => {
            "Their offsets change over the states (below), so no one registration of their \
             zero puts them right"
        }
        WallPlacement::Machine => {
            "Register the walls' zero to the pictures' frame in machine.csv, or set \
             `walls = \"grains\"` to move each wall against its grains"
        }
        WallPlacement::Grains => "Each wall was moved against its grains",
        WallPlacement::GrainsPerState if drifting => "Their offsets change over the states (below)",
        WallPlacement::GrainsPerState => "Each state's walls were moved against its own grains",
    };
    Some(format!(
        ". machine.csv disagrees with the pictures: {}. {what}",
        wrong.join("; ")
    ))
}

/// What run.log adds when all four walls stand off the grains the same way: the share of the
/// walls' width and height the grains span, which a wrong pixel size or an uncalibrated lens
/// gives as well as four registration errors.
fn scale_sentence(check: &WallCheck) -> Option<String> {
    let by = |side| check.walls.iter().find(|w| w.side == side);
    let [l, r, b, t] = WallSide::ALL.map(by);
    let (l, r, b, t) = (l?, r?, b?, t?);
    let verdict = l.verdict;
    if verdict == Verdict::Agrees || [r, b, t].iter().any(|w| w.verdict != verdict) {
        return None;
    }
    // a lateral wall's length is the box's height, the bottom's its width
    let width = 1.0 - (l.offset_m + r.offset_m) / b.length_m;
    let height = 1.0 - (b.offset_m + t.offset_m) / l.length_m;
    Some(format!(
        ". All four walls stand {} the grains: the grains span {:.2} % of the walls' width and \
         {:.2} % of their height; a pixel size off by that much (`pixel_size_m`), or a lens not \
         calibrated (`lens`), does the same",
        if verdict == Verdict::Beyond {
            "beyond"
        } else {
            "inside"
        },
        100.0 * width,
        100.0 * height
    ))
}

/// What run.log says of walls the grains show askew of machine.csv's: each one's gaps over its
/// halves, and what they point to ([`askew_cause`]).
fn askew_sentence(e: &Experiment, check: &WallCheck) -> Option<String> {
    let px = e.pixel_size_m;
    let tilted: Vec<String> = check
        .walls
        .iter()
        .filter(|w| w.tilted)
        .map(|w| {
            let (first, second) = match w.side {
                WallSide::Left | WallSide::Right => ("bottom", "top"),
                _ => ("left", "right"),
            };
            format!(
                "the {} wall's gap changes by {:+.2} px from its {first} half to its {second} \
                 half ({:+.2} deg)",
                name(w.side),
                w.tilt_m / px,
                w.angle_rad().to_degrees()
            )
        })
        .collect();
    if tilted.is_empty() {
        return None;
    }
    Some(format!(
        ". The grains show walls askew of machine.csv's: {}. {}",
        tilted.join("; "),
        askew_cause(e, check)
    ))
}

/// What run.log says when the walls' turn changes over the states by more than moves the
/// box's corners by the contact threshold: the camera turned during the test, which no one
/// roll corrects; None otherwise.
fn turning_sentence(check: &WallCheck) -> Option<String> {
    let length = |sides: [WallSide; 2]| {
        check
            .walls
            .iter()
            .find(|w| sides.contains(&w.side))
            .map(|w| w.length_m)
    };
    // a lateral wall's length is the box's height, the bottom's its width
    let height = length([WallSide::Left, WallSide::Right]);
    let width = length([WallSide::Bottom, WallSide::Top]);
    let half_diagonal = 0.5 * width.or(height)?.hypot(height.or(width)?);
    let turns: Vec<(usize, f64)> = check
        .state_turns()
        .into_iter()
        .enumerate()
        .filter_map(|(k, t)| Some((k, t?)))
        .collect();
    let by = |a: &&(usize, f64), b: &&(usize, f64)| a.1.total_cmp(&b.1);
    let (least, most) = (turns.iter().min_by(by)?, turns.iter().max_by(by)?);
    ((most.1 - least.1) * half_diagonal > check.threshold_m).then(|| {
        format!(
            "The walls' turn changes over the states, from {:+.3} deg (state {}) to {:+.3} deg \
             (state {}): the camera turned during the test, which no one roll corrects; \
             `walls = \"grains_per_state\"` turns each state back against the first",
            least.1.to_degrees(),
            least.0,
            most.1.to_degrees(),
            most.0
        )
    })
}

/// What walls askew of machine.csv's point to: a camera rolled against the machine (they turn
/// together), one tilted against the plane of the grains (two opposite walls turn against
/// each other), or walls that machine.csv misplaces one by one.
fn askew_cause(e: &Experiment, check: &WallCheck) -> String {
    if let Some(turning) = turning_sentence(check) {
        return turning;
    }
    if let Some(turn) = check.shared_turn_rad() {
        let turn = turn.to_degrees();
        return format!(
            "Together the walls turn by about {turn:+.2} deg (counter-clockwise positive): a \
             camera rolled against the machine? No offset corrects that; set \
             `camera_roll_deg = {:.2}` (positions are turned back about the picture's centre; \
             `\"auto\"` measures it on the first picture), or align the camera with the \
             machine's axes",
            e.roll_deg() + turn
        );
    }
    if let Some([a, b]) = check.converging_pair() {
        return format!(
            "The {} and {} walls turn against each other: the pictures show the box as a \
             trapezoid, as a camera whose axis is tilted against the plane of the grains sees \
             it (a perspective view). Neither a roll nor an offset corrects that: square the \
             camera with the machine's face, or rectify the pictures before the run",
            name(a.side),
            name(b.side)
        );
    }
    "The walls do not turn together, so no camera roll explains them (a bent wall, or one \
     misplaced at one end): check those walls in machine.csv"
        .into()
}

/// What run.log says of walls whose offsets change over the states: each one's range, and
/// whether the pictures move against machine.csv as a whole ([`shift_cause`]).
fn drift_sentence(e: &Experiment, check: &WallCheck) -> Option<String> {
    let px = e.pixel_size_m;
    let drifting: Vec<String> = check
        .walls
        .iter()
        .filter(|w| w.drifting)
        .map(|w| {
            let at = |d: f64| {
                let k = check
                    .per_state
                    .iter()
                    .position(|o| o[w.side as usize] == Some(d));
                k.map_or(String::new(), |k| format!(" (state {k})"))
            };
            format!(
                "the {} wall's from {:+.2} px{} to {:+.2} px{}",
                name(w.side),
                w.range_m[0] / px,
                at(w.range_m[0]),
                w.range_m[1] / px,
                at(w.range_m[1])
            )
        })
        .collect();
    if drifting.is_empty() {
        return None;
    }
    let what = match e.walls {
        WallPlacement::GrainsPerState => {
            "Each state's positions were registered to machine.csv and its walls moved against \
             its own grains"
        }
        _ => {
            "One offset per wall cannot follow that: set `walls = \"grains_per_state\"` to \
             register each state's positions to machine.csv and move its walls against its own \
             grains"
        }
    };
    Some(format!(
        ". The walls' offsets change over the states by more than the contact threshold \
         ({:.2} px): {}. {}{what}",
        check.threshold_m / px,
        drifting.join("; "),
        shift_cause(e, check)
    ))
}

/// What walls drifting over the states point to: the pictures moving as a whole against
/// machine.csv (two opposite walls' offsets changing by opposite amounts: a camera knocked or
/// creeping during the test), or machine.csv's walls drifting one by one.
fn shift_cause(e: &Experiment, check: &WallCheck) -> String {
    let px = e.pixel_size_m;
    let shifts = check.picture_shifts();
    let moved: Vec<String> = [(0, "x"), (1, "y")]
        .into_iter()
        .filter_map(|(axis, name)| {
            let along = || shifts.iter().filter_map(|s| s[axis]);
            let c = along().max_by(|a, b| a.shift_m.abs().total_cmp(&b.shift_m.abs()))?;
            let from = shifts
                .iter()
                .position(|s| s[axis].is_some_and(|c| c.shift_m.abs() > check.threshold_m))?;
            (c.widening_m.abs() < 0.5 * c.shift_m.abs()).then(|| {
                format!(
                    "up to {:+.2} px along {name} (beyond the threshold from state {from} on; \
                     the walls they show {:+.2} px further apart there)",
                    c.shift_m / px,
                    c.widening_m / px
                )
            })
        })
        .collect();
    if moved.is_empty() {
        return "No pair of opposite walls moves together, so the pictures do not move as a \
                whole: check those walls' columns in machine.csv (a transducer drifting?). "
            .into();
    }
    format!(
        "Opposite walls' offsets change by opposite amounts: the pictures move against \
         machine.csv by {}, as a camera knocked or creeping during the test moves them. ",
        moved.join(" and ")
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::Campaign;
    use crate::contacts::walls::WallOffset;
    use std::path::Path;

    /// A check of the lateral walls (1 m pixels) with these per-state offsets (left, right).
    fn lateral(per_state: &[[f64; 2]]) -> WallCheck {
        let wall = |side: WallSide, i: usize| {
            let values = per_state.iter().map(|o| o[i]);
            let range_m = [
                values.clone().fold(f64::INFINITY, f64::min),
                values.fold(f64::NEG_INFINITY, f64::max),
            ];
            WallOffset {
                side,
                offset_m: 0.0,
                tilt_m: 0.0,
                length_m: 100.0,
                verdict: Verdict::Agrees,
                tilted: false,
                range_m,
                drifting: range_m[1] - range_m[0] > 0.5,
            }
        };
        WallCheck {
            walls: vec![wall(WallSide::Left, 0), wall(WallSide::Right, 1)],
            pairs_m: -0.1,
            per_state: per_state
                .iter()
                .map(|&[l, r]| [Some(l), Some(r), None, None])
                .collect(),
            per_state_tilt: vec![[None; 4]; per_state.len()],
            threshold_m: 0.5,
        }
    }

    /// grains.csv rows of a 5 x 5 lattice of unit disks filling a 10 m box, moved by `by`
    /// (m) in state `state`.
    fn lattice_rows(state: usize, by: [f64; 2]) -> Vec<GrainRow> {
        (0..25)
            .map(|g| GrainRow {
                state,
                image: format!("{state}.png"),
                grain: g,
                x_m: 1.0 + 2.0 * (g / 5) as f64 + by[0],
                y_m: 1.0 + 2.0 * (g % 5) as f64 + by[1],
                radius_m: 1.0,
                theta_rad: 0.0,
                dx_m: by[0],
                dy_m: by[1],
                dtheta_rad: 0.0,
                x_px: f64::NAN,
                y_px: f64::NAN,
                radius_px: 1.0,
                zncc: None,
                status: "ok".into(),
                placed_sigma_px: None,
            })
            .collect()
    }

    /// A campaign of one CDM experiment with pixels of `pixel_size_m`.
    fn campaign_of(pixel_size_m: f64) -> Campaign {
        let toml = format!(
            "[[experiment]]\nname = \"a\"\nfolder = \"x\"\nmethods = [\"cdm\"]\n\
             pixel_size_m = {pixel_size_m:?}\n"
        );
        Campaign::parse(&toml, Path::new("/c/r.toml")).unwrap()
    }

    /// machine.csv's row of state k: walls of a `side_m` square box at the origin, sigma_xx 1.
    fn machine_row(k: usize, sigma_yy_pa: f64, side_m: f64) -> MachineRow {
        MachineRow {
            image: format!("{k}.png"),
            time_s: k as f64,
            sigma_xx_pa: 1.0,
            sigma_yy_pa,
            x_left_m: 0.0,
            x_right_m: side_m,
            y_bottom_m: 0.0,
            y_top_m: side_m,
        }
    }

    #[test]
    fn touched_walls_without_stress_are_counted() {
        // walls left, right, bottom, top: the lateral ones unloaded in the first state, the
        // others in the second (the top is touched in the second only); a NaN is no zero
        let states = [
            ([2, 3, 4, 0], [0.0, 1e5]),
            ([1, 1, 4, 5], [2e5, -0.0]),
            ([1, 1, 1, 1], [f64::NAN, 1e5]),
        ];
        let got = unloaded_touched(states.into_iter());
        assert_eq!(got, [(1, 2), (1, 3), (1, 4), (1, 5)]);
        // run.log's line: a grain on the bottom wall of a state given no vertical stress
        let walls = machine_row(0, 0.0, 1.0).walls();
        let grain = Grain {
            centre: [0.5, 0.1],
            radius: 0.1,
            theta: 0.0,
        };
        let state = || StateGeometry {
            grains: vec![grain],
            walls,
            contacts: vec![crate::frame::Contact::with_wall(
                0,
                &grain,
                WallSide::Bottom,
                &walls,
            )],
            margin_m: Vec::new().into(),
            placed: Vec::new(),
        };
        let geometry = [state(), state()];
        let machine = [machine_row(0, 0.0, 1.0), machine_row(1, 1e5, 1.0)];
        let line = unloaded_line(&geometry, &machine, [false; 4]).unwrap();
        assert!(
            line.contains("wall_bottom has no stress (sigma_yy_pa <= 0) in 1 of the 2 states"),
            "{line}"
        );
        assert!(!line.contains("wall_top") && line.contains("give the measured stress"));
        assert_eq!(
            unloaded_line(&geometry[1..], &machine[1..], [false; 4]),
            None
        );
        // a fixed wall needs no stress
        let bottom = [false, false, true, false];
        assert_eq!(unloaded_line(&geometry, &machine, bottom), None);
        assert_eq!(unloaded_touched(std::iter::empty()), [(0, 0); 4]);
    }

    #[test]
    fn the_fixed_walls_line_says_which_stress_is_not_used_and_where_its_spread_is() {
        let mut e = campaign_of(0.01).experiments[0].clone();
        assert_eq!((fixed_line(&e), fixed_cell(&e)), (None, String::new()));
        e.cdm.fixed_walls = vec![WallSide::Left, WallSide::Right];
        let line = fixed_line(&e).unwrap();
        assert!(
            line.contains("wall_left and wall_right fixed") && line.contains("sigma_xx_pa is not"),
            "{line}"
        );
        assert!(line.contains("sigma_xx_overlaps_sd_pa"), "{line}");
        assert!(fixed_cell(&e).contains("sigma_xx_overlaps_pa ± sigma_xx_overlaps_sd_pa"));
        e.cdm.fixed_walls = vec![WallSide::Bottom];
        let line = fixed_line(&e).unwrap();
        assert!(
            line.contains("wall_bottom")
                && !line.contains("not used")
                && !line.contains("overlaps"),
            "{line}"
        );
        assert!(!fixed_cell(&e).contains("overlaps"));
        // the stress's spread, where the members give one
        assert!(line.contains("uncertainty_runs = 8 gives"), "{line}");
        assert!(!fixed_cell(&e).contains("spread"));
        e.cdm.uncertainty_runs = 2;
        let line = fixed_line(&e).unwrap();
        assert!(line.contains("sigma_*_cdm_spread_pa"), "{line}");
        assert!(fixed_cell(&e).contains("sigma_*_cdm_spread_pa"));
    }

    #[test]
    fn registration_takes_a_knocked_cameras_shift_out_of_the_positions() {
        let campaign = campaign_of(0.01);
        let e = &campaign.experiments[0];
        let machine = |k: usize, sigma_yy_pa: f64| machine_row(k, sigma_yy_pa, 10.0);
        // knocked by (0.3, -0.2) m before state 1; state 2 loads only the lateral walls
        let by = [0.3, -0.2];
        let mut rows = lattice_rows(0, [0.0, 0.0]);
        rows.extend(lattice_rows(1, by));
        rows.extend(lattice_rows(2, by).into_iter().map(|r| GrainRow {
            dx_m: 0.0,
            dy_m: 0.0,
            ..r
        }));
        let machine = [machine(0, 1.0), machine(1, 1.0), machine(2, 0.0)];
        let machine: Vec<&MachineRow> = machine.iter().collect();
        let (registered, r) = registered(e, &machine, rows).unwrap();
        let moves = &r.shifts_m;
        for (k, want) in [(0, [0.0, 0.0]), (1, by), (2, by)] {
            assert!((moves[k][0] - want[0]).abs() < 1e-12, "{moves:?}");
            assert!((moves[k][1] - want[1]).abs() < 1e-12, "{moves:?}");
        }
        assert_eq!(r.turns_rad, vec![0.0; 3]);
        let still = lattice_rows(0, [0.0, 0.0]);
        for r in &registered {
            let s = &still[r.grain];
            assert!(
                (r.x_m - s.x_m).abs() < 1e-12 && (r.y_m - s.y_m).abs() < 1e-12,
                "{r:?}"
            );
            assert!(r.dx_m.abs() < 1e-12 && r.dy_m.abs() < 1e-12, "{r:?}");
        }
        let line = registration_line(e, &r);
        assert!(
            line.contains("+30.00 px along x (state 1) and -20.00 px along y"),
            "{line}"
        );
    }

    #[test]
    fn a_turn_of_degrees_is_turned_back_to_where_the_walls_are_square() {
        let campaign = campaign_of(0.001);
        let e = &campaign.experiments[0];
        let machine = |k: usize| machine_row(k, 1.0, 1.0);
        // a 20 x 20 lattice of disks filling the 1 m box, turned by 3 deg about its centre in
        // state 1: positions and angles turned back
        let phi = 3f64.to_radians();
        let lattice = |state: usize, turn: f64| -> Vec<GrainRow> {
            let (sin, cos) = turn.sin_cos();
            (0..400)
                .map(|g| {
                    let (x, y) = (
                        0.025 + 0.05 * (g / 20) as f64,
                        0.025 + 0.05 * (g % 20) as f64,
                    );
                    let (dx, dy) = (x - 0.5, y - 0.5);
                    GrainRow {
                        state,
                        image: format!("{state}.png"),
                        grain: g,
                        x_m: 0.5 + cos * dx - sin * dy,
                        y_m: 0.5 + sin * dx + cos * dy,
                        radius_m: 0.025,
                        theta_rad: turn,
                        dx_m: 0.0,
                        dy_m: 0.0,
                        dtheta_rad: turn,
                        x_px: f64::NAN,
                        y_px: f64::NAN,
                        radius_px: 25.0,
                        zncc: None,
                        status: "ok".into(),
                        placed_sigma_px: None,
                    }
                })
                .collect()
        };
        let mut rows = lattice(0, 0.0);
        rows.extend(lattice(1, phi));
        let machine = [machine(0), machine(1)];
        let machine: Vec<&MachineRow> = machine.iter().collect();
        let (registered, r) = registered(e, &machine, rows).unwrap();
        assert!(
            (r.turns_rad[1] - phi).abs() < 0.01 * phi,
            "{:?}",
            r.turns_rad
        );
        let still = lattice(0, 0.0);
        for row in registered.iter().filter(|r| r.state == 1) {
            let s = &still[row.grain];
            let off = (row.x_m - s.x_m).hypot(row.y_m - s.y_m);
            assert!(off < 2e-4, "{off} m: {row:?}");
            assert!(row.theta_rad.abs() < 0.01 * phi, "{row:?}");
        }
    }

    #[test]
    fn run_log_tells_pictures_moving_as_a_whole_from_one_wall_drifting() {
        let campaign = campaign_of(1.0);
        let e = &campaign.experiments[0];
        let knocked = lateral(&[[0.0, 0.0], [0.1, -0.1], [2.0, -2.0]]);
        let line = walls_line(e, &knocked);
        assert!(line.contains("the left wall's from +0.00 px (state 0) to +2.00 px (state 2)"));
        assert!(
            line.contains("by up to +2.00 px along x (beyond the threshold from state 2 on"),
            "{line}"
        );
        assert!(
            line.contains("set `walls = \"grains_per_state\"`"),
            "{line}"
        );
        assert!(
            offsets_cell(e, &knocked)
                .unwrap()
                .contains("(drifting: +0.00 to +2.00")
        );
        let one = lateral(&[[0.0, 0.0], [1.0, 0.0], [2.0, 0.0]]);
        let line = walls_line(e, &one);
        assert!(
            line.contains("No pair of opposite walls moves together"),
            "{line}"
        );
        assert!(!line.contains("right wall's from"), "{line}");
        // the walls turned by 0.02 rad in the second state: the camera turned
        let mut turned = lateral(&[[0.0, 0.0], [0.0, 0.0]]);
        assert_eq!(turning_sentence(&turned), None);
        turned.per_state_tilt = vec![
            [Some(0.0), Some(0.0), None, None],
            [Some(-1.0), Some(1.0), None, None],
        ];
        let line = turning_sentence(&turned).unwrap();
        assert!(
            line.contains("from +0.000 deg (state 0) to +1.146 deg (state 1)"),
            "{line}"
        );
        let still = lateral(&[[0.0, 0.0], [0.2, -0.2]]);
        assert!(!walls_line(e, &still).contains("change over the states"));
    }
}
