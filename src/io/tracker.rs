//! TRACKER / p-tracker `dic_out_N.txt` files: import and export of grain kinematics, so that
//! labs can bring kinematics they already measured with TRACKER and compare.
//!
//! The file is whitespace-separated text: the grain count on the first line, then one line per
//! grain: `refcoord_xpix refcoord_ypix refrot radius_pix dx dy drot upix vpix rot_inc NCC
//! NCC_rescue NCC_subpix`. The reference coordinates are those of the first picture, the
//! current position is `refcoord + d`, `(upix, vpix, rot_inc)` is the increment of the last
//! correlation, and the three NCCs are those of the pixel search, the rescue (0 if none ran)
//! and the sub-pixel refinement.
//!
//! Conventions (DESIGN.md section 3): TRACKER puts pixel centres at integer coordinates
//! (x_tracker = u - 0.5, y_tracker = v - 0.5, y down) and counts rotation counter-clockwise as
//! seen on screen, the sense of our physical frame, in radians. The reference coordinates are
//! written as integers (some TRACKER readers parse them as `int`); the sub-pixel remainder goes
//! into `dx, dy`. A lost grain keeps its last known position and gets all NCCs 0, which is
//! how TRACKER marks a failure; on import a grain whose best NCC is below a threshold is lost.

use super::{IoError, atomic_write};
use crate::track::{GrainState, Kinematics, Status};
use std::path::Path;

/// One line of a `dic_out` file.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DicGrain {
    pub refcoord_xpix: f64,
    pub refcoord_ypix: f64,
    pub refrot: f64,
    pub radius_pix: f64,
    pub dx: f64,
    pub dy: f64,
    pub drot: f64,
    pub upix: f64,
    pub vpix: f64,
    pub rot_inc: f64,
    pub ncc: f64,
    pub ncc_rescue: f64,
    pub ncc_subpix: f64,
}

/// Read a `dic_out` file; an error names the file and the line.
pub fn read_dic_out(path: &Path) -> Result<Vec<DicGrain>, IoError> {
    let text = std::fs::read_to_string(path).map_err(|e| IoError::io(path, e))?;
    let bad = |message: String| IoError::Csv {
        path: path.to_path_buf(),
        message,
    };
    let mut lines = text
        .lines()
        .enumerate()
        .filter(|(_, l)| !l.trim().is_empty());
    let (_, first) = lines
        .next()
        .ok_or_else(|| bad("empty file; a dic_out file starts with the grain count".into()))?;
    let count: usize = first.trim().parse().map_err(|_| {
        bad(format!(
            "line 1: '{}' is not a grain count; is this a TRACKER dic_out file?",
            first.trim()
        ))
    })?;
    let mut grains = Vec::with_capacity(count);
    for (n, line) in lines.by_ref().take(count) {
        let v: Vec<f64> = line
            .split_whitespace()
            .map(|t| t.parse::<f64>())
            .collect::<Result<_, _>>()
            .map_err(|e| bad(format!("line {}: {e}", n + 1)))?;
        if v.len() < 13 {
            return Err(bad(format!(
                "line {}: {} numbers, a grain line has 13 (refcoord_xpix ... NCC_subpix)",
                n + 1,
                v.len()
            )));
        }
        grains.push(DicGrain {
            refcoord_xpix: v[0],
            refcoord_ypix: v[1],
            refrot: v[2],
            radius_pix: v[3],
            dx: v[4],
            dy: v[5],
            drot: v[6],
            upix: v[7],
            vpix: v[8],
            rot_inc: v[9],
            ncc: v[10],
            ncc_rescue: v[11],
            ncc_subpix: v[12],
        });
    }
    if grains.len() != count {
        return Err(bad(format!(
            "the first line announces {count} grains but {} grain lines follow; the file is truncated",
            grains.len()
        )));
    }
    Ok(grains)
}

/// Write a `dic_out` file atomically.
pub fn write_dic_out(path: &Path, grains: &[DicGrain]) -> Result<(), IoError> {
    atomic_write(path, |w| {
        writeln!(w, "{}", grains.len())?;
        for g in grains {
            writeln!(
                w,
                "{} {} {} {} {} {} {} {} {} {} {} {} {}",
                g.refcoord_xpix,
                g.refcoord_ypix,
                g.refrot,
                g.radius_pix,
                g.dx,
                g.dy,
                g.drot,
                g.upix,
                g.vpix,
                g.rot_inc,
                g.ncc,
                g.ncc_rescue,
                g.ncc_subpix
            )?;
        }
        Ok(())
    })
}

/// The `dic_out` lines of state `state` of a tracked sequence.
pub fn dic_from_state(kin: &Kinematics, state: usize) -> Vec<DicGrain> {
    let first = &kin.states[0];
    first
        .iter()
        .enumerate()
        .map(|(i, g0)| {
            let (ref_x, ref_y) = ((g0.u - 0.5).round(), (g0.v - 0.5).round());
            // The last state in which the grain was found, up to `state`.
            let known = (0..=state)
                .rev()
                .map(|k| kin.states[k][i])
                .find(|g| g.status.is_found())
                .unwrap_or(*g0);
            let now = kin.states[state][i];
            let found = now.status.is_found();
            let inc = |x: f64| if found && x.is_finite() { x } else { 0.0 };
            DicGrain {
                refcoord_xpix: ref_x,
                refcoord_ypix: ref_y,
                refrot: 0.0,
                radius_pix: g0.radius,
                dx: known.u - 0.5 - ref_x,
                dy: known.v - 0.5 - ref_y,
                drot: known.theta,
                upix: inc(now.du),
                vpix: inc(now.dv),
                rot_inc: inc(now.dtheta),
                ncc: if found { now.zncc.unwrap_or(1.0) } else { 0.0 },
                ncc_rescue: if found {
                    now.zncc_rescue.unwrap_or(0.0)
                } else {
                    0.0
                },
                ncc_subpix: if found {
                    now.best_zncc().unwrap_or(1.0)
                } else {
                    0.0
                },
            }
        })
        .collect()
}

/// Grain states (pixels, our conventions) from `dic_out` lines. A grain whose best NCC is
/// below `lost_below` is lost (no position); one with a rescue NCC is rescued. TRACKER
/// gives no uncertainty, so `sigma_px` is NaN.
pub fn states_from_dic(dic: &[DicGrain], lost_below: f64) -> Vec<GrainState> {
    dic.iter()
        .map(|d| {
            let best = d.ncc.max(d.ncc_rescue).max(d.ncc_subpix);
            let status = if best < lost_below {
                Status::Lost
            } else if d.ncc_rescue > 0.0 {
                Status::Rescued
            } else {
                Status::Ok
            };
            let known = |x: f64| if status.is_found() { x } else { f64::NAN };
            GrainState {
                u: known(d.refcoord_xpix + d.dx + 0.5),
                v: known(d.refcoord_ypix + d.dy + 0.5),
                radius: d.radius_pix,
                theta: known(d.refrot + d.drot),
                du: known(d.upix),
                dv: known(d.vpix),
                dtheta: known(d.rot_inc),
                zncc: Some(d.ncc),
                zncc_rescue: (d.ncc_rescue > 0.0).then_some(d.ncc_rescue),
                sigma_px: f64::NAN,
                status,
            }
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn state(u: f64, v: f64, theta: f64, du: f64, status: Status) -> GrainState {
        GrainState {
            u,
            v,
            radius: 40.0,
            theta,
            du,
            dv: -du,
            dtheta: 0.01,
            zncc: Some(0.99),
            zncc_rescue: (status == Status::Rescued).then_some(0.95),
            sigma_px: 0.001,
            status,
        }
    }

    #[test]
    fn export_then_import_round_trips_positions_rotations_and_statuses() {
        let first = vec![
            state(100.7, 50.2, 0.0, 0.0, Status::Ok),
            state(10.0, 20.0, 0.0, 0.0, Status::Ok),
            state(300.3, 200.9, 0.0, 0.0, Status::Ok),
        ];
        let second = vec![
            state(101.9, 49.1, 0.12, 1.2, Status::Ok),
            state(12.5, 18.5, -0.2, 2.5, Status::Rescued),
            GrainState {
                u: f64::NAN,
                v: f64::NAN,
                theta: f64::NAN,
                ..state(0.0, 0.0, 0.0, f64::NAN, Status::Lost)
            },
        ];
        let kin = Kinematics {
            states: vec![first, second.clone()],
        };
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("dic_out_1.txt");
        let dic = dic_from_state(&kin, 1);
        // TRACKER frame: the pixel centre at integer coordinates.
        assert_eq!(dic[0].refcoord_xpix, 100.0);
        assert!((dic[0].refcoord_xpix + dic[0].dx - (101.9 - 0.5)).abs() < 1e-12);
        write_dic_out(&path, &dic).unwrap();
        let text = std::fs::read_to_string(&path).unwrap();
        assert!(text.starts_with("3\n100 50 0 40 "), "{text}");
        let back = states_from_dic(&read_dic_out(&path).unwrap(), 0.75);
        for (b, s) in back.iter().zip(&second).take(2) {
            assert!((b.u - s.u).abs() < 1e-9 && (b.v - s.v).abs() < 1e-9);
            assert!((b.theta - s.theta).abs() < 1e-12 && (b.du - s.du).abs() < 1e-12);
            assert_eq!(b.status, s.status);
        }
        assert_eq!(back[2].status, Status::Lost);
        assert!(back[2].u.is_nan());
        // The lost grain's line keeps its last known position (state 0).
        assert!((dic[2].refcoord_xpix + dic[2].dx - (300.3 - 0.5)).abs() < 1e-9);
    }

    #[test]
    fn malformed_files_name_the_file_and_line() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("dic_out_3.txt");
        std::fs::write(&path, "2\n1 2 0 40 0 0 0 0 0 0 1 0 1\n1 2 0 40 0 0\n").unwrap();
        let err = read_dic_out(&path).unwrap_err().to_string();
        assert!(
            err.contains("dic_out_3.txt") && err.contains("line 3"),
            "{err}"
        );
        std::fs::write(&path, "3\n1 2 0 40 0 0 0 0 0 0 1 0 1\n").unwrap();
        let err = read_dic_out(&path).unwrap_err().to_string();
        assert!(err.contains("truncated"), "{err}");
        std::fs::write(&path, "grains\n").unwrap();
        assert!(
            read_dic_out(&path)
                .unwrap_err()
                .to_string()
                .contains("line 1")
        );
    }
}
