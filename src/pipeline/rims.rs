//! Each grain's detection averaged over the pictures of a tracked sequence
//! ([`crate::detect::average`]): the rims refitted, from where tracking put them, in
//! `detection.average_pictures` pictures spread over the sequence (the first included), and
//! every state's centres and radii corrected by the mean offset, each fit weighed by its
//! centre's error (the first picture's from detection). The refits of a picture are
//! finished through the ledger, so a re-run refits only the pictures it had not; the tracked
//! rows in the ledger stay as tracking wrote them.

use super::ledger::Ledger;
use super::run::{PipelineError, picture_size, walls};
use crate::config::{Experiment, WallPlacement};
use crate::contacts::walls::WallCheck;
use crate::detect::average::{Correction, Refit, chosen, corrections};
use crate::detect::refine::Disk;
use crate::detect::{Region, refit};
use crate::frame::{Grain, PixelFrame};
use crate::io::experiment::ExperimentFolder;
use crate::io::image::{check_size, read_picture};
use crate::io::tables::GrainRow;
use serde::{Deserialize, Serialize};

/// The ledger stage of the refits, one part per refitted picture.
pub(super) const RIMS: &str = "rims";

/// A grain's rim refitted in one picture (image px) and its centre's standard error; empty
/// where it gave no clean fit (the error also in a ledger written before it was kept).
#[derive(Debug, Clone, Serialize, Deserialize)]
struct RimRow {
    grain: usize,
    u: Option<f64>,
    v: Option<f64>,
    r: Option<f64>,
    #[serde(default)]
    centre_sigma_px: Option<f64>,
}

/// The tracked disk of each grain of state `k` (None where it is lost).
fn tracked(rows: &[GrainRow], k: usize, grains: usize) -> Vec<Option<Disk>> {
    let mut out = vec![None; grains];
    for r in rows.iter().filter(|r| r.state == k) {
        if r.status != "lost" && r.x_px.is_finite() && r.y_px.is_finite() && r.grain < grains {
            out[r.grain] = Some(Disk {
                u: r.x_px,
                v: r.y_px,
                r: r.radius_px,
            });
        }
    }
    out
}

/// What the refits of one sequence share.
struct Sequence<'a> {
    e: &'a Experiment,
    folder: &'a ExperimentFolder,
    states: &'a [usize],
    ledger: &'a Ledger,
    /// The first picture's size (w, h) and frame.
    size: (usize, usize),
    frame: PixelFrame,
}

/// Refit the rims of local state `k` (picture `states[k]`), through the ledger, inside its
/// machine.csv walls moved by `placement`'s offsets where there is one.
fn refits(
    q: &Sequence,
    k: usize,
    disks: &[Option<Disk>],
    placement: Option<&WallCheck>,
) -> Result<Vec<Option<Refit>>, PipelineError> {
    let (e, folder, states, ledger) = (q.e, q.folder, q.states, q.ledger);
    if !ledger.is_done(RIMS, states[k]) {
        let path = &folder.pictures[states[k]];
        let pic = read_picture(path)?;
        check_size(path, &pic, q.size)?;
        let machine = folder.machine[states[k]].walls();
        let walls = placement.map_or(machine, |c| c.placed(&machine));
        let region = Region::from_walls(&walls, &q.frame);
        // lost grains are left out, as neighbours too
        let present: Vec<usize> = (0..disks.len()).filter(|&g| disks[g].is_some()).collect();
        let known: Vec<Disk> = present.iter().filter_map(|&g| disks[g]).collect();
        let fits = refit(&pic, &known, Some(&region), &e.detect_options());
        let rows: Vec<RimRow> = present
            .iter()
            .zip(fits)
            .map(|(&grain, f)| RimRow {
                grain,
                u: f.map(|d| d.disk.u),
                v: f.map(|d| d.disk.v),
                r: f.map(|d| d.disk.r),
                centre_sigma_px: f.map(|d| d.centre_sigma),
            })
            .collect();
        ledger.finish_rows(RIMS, states[k], &rows)?;
    }
    let mut out = vec![None; disks.len()];
    for r in ledger.read_rows::<RimRow>(RIMS, states[k])? {
        if let (Some(u), Some(v), Some(radius), true) = (r.u, r.v, r.r, r.grain < out.len()) {
            out[r.grain] = Some(Refit {
                disk: Disk { u, v, r: radius },
                centre_sigma_px: r.centre_sigma_px.unwrap_or(f64::NAN),
            });
        }
    }
    Ok(out)
}

/// The grain rows with each grain's centre moved by its mean offset and its radius averaged
/// (kept when radii are snapped to diameter classes), and the per-grain corrections.
/// `first_sigma_px` is each grain's centre error in the first picture, by grain id (NaN or
/// missing where not known).
pub(super) fn average_rims(
    e: &Experiment,
    folder: &ExperimentFolder,
    states: &[usize],
    ledger: &Ledger,
    mut rows: Vec<GrainRow>,
    first_sigma_px: &[f64],
) -> Result<(Vec<GrainRow>, Vec<Correction>), PipelineError> {
    let grains = rows.iter().map(|r| r.grain + 1).max().unwrap_or(0);
    let size = picture_size(&folder.pictures[states[0]], "detection")?;
    let first_placement = match e.walls {
        WallPlacement::Grains => Some(picture_placement(e, folder, states, &rows, 0)?),
        _ => None,
    };
    let q = Sequence {
        e,
        folder,
        states,
        ledger,
        size,
        frame: e.pixel_frame(size),
    };
    let picked = chosen(states.len(), e.detection.average_pictures);
    let mut all_tracked = Vec::with_capacity(picked.len());
    let mut all_fits = Vec::with_capacity(picked.len());
    for &k in &picked {
        let t = tracked(&rows, k, grains);
        let f = if k == 0 {
            (0..grains)
                .map(|g| {
                    t[g].map(|disk| Refit {
                        disk,
                        centre_sigma_px: first_sigma_px.get(g).copied().unwrap_or(f64::NAN),
                    })
                })
                .collect()
        } else {
            let own = match e.walls {
                WallPlacement::GrainsPerState => {
                    Some(picture_placement(e, folder, states, &rows, k)?)
                }
                _ => None,
            };
            refits(&q, k, &t, own.as_ref().or(first_placement.as_ref()))?
        };
        all_tracked.push(t);
        all_fits.push(f);
    }
    let c = corrections(&all_tracked, &all_fits);
    let snapped = !e.detection.diameter_classes_m.is_empty();
    for r in rows.iter_mut() {
        let Some(g) = c.get(r.grain).filter(|g| g.pictures > 1) else {
            continue;
        };
        if !r.x_px.is_finite() {
            continue;
        }
        r.x_px += g.du;
        r.y_px += g.dv;
        [r.x_m, r.y_m] = q.frame.to_metres(r.x_px, r.y_px);
        if !snapped {
            r.radius_px = g.radius;
            r.radius_m = q.frame.length_to_metres(r.x_px, r.y_px, g.radius);
        }
    }
    Ok((rows, c))
}

/// The walls' offsets from the grains of local state `k` (its tracked rows; the first
/// picture's as detection found them, as detection placed its walls).
fn picture_placement(
    e: &Experiment,
    folder: &ExperimentFolder,
    states: &[usize],
    rows: &[GrainRow],
    k: usize,
) -> Result<WallCheck, PipelineError> {
    let grains: Vec<Grain> = rows
        .iter()
        .filter(|r| r.state == k && r.status != "lost" && r.x_m.is_finite())
        .map(|r| Grain {
            centre: [r.x_m, r.y_m],
            radius: r.radius_m,
            theta: 0.0,
        })
        .collect();
    let loaded = walls::loaded(e, states.iter().map(|&s| &folder.machine[s]))[k];
    walls::picture_check(e, &grains, folder.machine[states[k]].walls(), loaded)
}

/// The log line of an averaging: how many grains moved, and by how much.
pub(super) fn summary(c: &[Correction], pictures: usize) -> String {
    let moved: Vec<f64> = c
        .iter()
        .filter(|g| g.pictures > 1)
        .map(|g| g.du.hypot(g.dv))
        .collect();
    let rms = (moved.iter().map(|m| m * m).sum::<f64>() / moved.len().max(1) as f64).sqrt();
    format!(
        "detection averaged over up to {pictures} pictures: {} grains corrected, centres moved \
         by {rms:.4} px RMS",
        moved.len()
    )
}

#[cfg(test)]
mod tests {
    use super::RimRow;

    /// A ledger part written before the centre error was kept (four fields) reads with none,
    /// so its grain takes the plain mean; a part with it reads it back.
    #[test]
    fn a_refit_part_without_the_centre_error_still_reads() {
        let read = |text: &str| -> Vec<RimRow> {
            csv::ReaderBuilder::new()
                .has_headers(false)
                .from_reader(text.as_bytes())
                .deserialize()
                .collect::<Result<_, _>>()
                .unwrap()
        };
        let old = read("3,10.5,20.25,30.0\n4,,,\n");
        assert_eq!(
            (old[0].grain, old[0].u, old[0].centre_sigma_px),
            (3, Some(10.5), None)
        );
        assert_eq!((old[1].u, old[1].centre_sigma_px), (None, None));
        let new = read("3,10.5,20.25,30.0,0.02\n4,,,,\n");
        assert_eq!(new[0].centre_sigma_px, Some(0.02));
        assert_eq!(new[1].centre_sigma_px, None);
    }
}
