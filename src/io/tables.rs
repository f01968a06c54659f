//! The CSV tables of the data contract (DESIGN.md sections 4-5), as serde rows.
//!
//! One struct per file so that every writer and reader agrees on the columns; optional
//! numbers are written as empty cells ("a force column is empty where that method did not
//! run"). Readers use the headers, so extra columns are ignored.

use super::{IoError, atomic_write};
use crate::frame::{Contact, ContactForce};
use serde::{Deserialize, Serialize, de::DeserializeOwned};
use std::path::Path;

/// A row of `grains.csv` (and of `truth/grains.csv`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct GrainRow {
    pub state: usize,
    pub image: String,
    pub grain: usize,
    pub x_m: f64,
    pub y_m: f64,
    pub radius_m: f64,
    pub theta_rad: f64,
    pub dx_m: f64,
    pub dy_m: f64,
    pub dtheta_rad: f64,
    pub x_px: f64,
    pub y_px: f64,
    pub radius_px: f64,
    pub zncc: Option<f64>,
    /// `ok`, `rescued`, `lost`, or [`PLACED`].
    pub status: String,
    /// A [`PLACED`] row's position error (px, standard deviation per axis) as the spread of
    /// its neighbours about their rigid motion predicts it; empty for every other row (and
    /// absent from files written before 2026-12-25).
    #[serde(default)]
    pub placed_sigma_px: Option<f64>,
}

/// The status of a grain not seen in its state but placed where its neighbours' motion takes
/// it, for the force stages (`grainforce run`'s lost grains).
pub const PLACED: &str = "placed";

impl GrainRow {
    /// Whether the grain was seen in its state: any status but `lost` and [`PLACED`].
    pub fn seen(&self) -> bool {
        self.status != "lost" && self.status != PLACED
    }
}

/// A row of `detection.csv` written by `run`: how each grain was found in the first picture
/// (image coordinates, px), so that the centres and radii resting on no refined rim are known.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DetectionRow {
    pub grain: usize,
    pub x_px: f64,
    pub y_px: f64,
    pub radius_px: f64,
    /// `refined` (a circle fitted to the rim's edge points) or `coarse` (no clean rim: the
    /// distance map's disk on coarse blocks, or the disk the neighbours box in; a few px off).
    pub rim: String,
    /// Edge points the refined rim rests on (0 if coarse) and their RMS distance to it.
    pub edge_points: usize,
    pub edge_rms_px: Option<f64>,
    /// Part of the disk lies beyond the walls (more than 1 px), or outside the picture.
    pub cut_by_wall: bool,
    pub cut_by_border: bool,
    /// The radius was snapped to a diameter class.
    pub snapped: bool,
    /// Refined and cut by neither: centre and radius measured on a fully visible rim.
    pub trusted: bool,
    /// With `detection.average_pictures`: the pictures whose refits the grain's centre and
    /// radius average (the first included), and the RMS distance of those fits' offsets from
    /// their mean (px; empty under two pictures). Empty without averaging.
    #[serde(default)]
    pub averaged_pictures: Option<usize>,
    #[serde(default)]
    pub rim_spread_px: Option<f64>,
    /// Standard error of the first picture's centre from its rim fit (px; empty if coarse).
    #[serde(default)]
    pub centre_sigma_px: Option<f64>,
    /// Rays the first picture's final rim fit cast, those not blocked by neighbours, walls or
    /// the border (0 if coarse): a fit on under a quarter of them is a sparse rim.
    #[serde(default)]
    pub rim_rays: usize,
    /// Any of the above: not trusted, a centre uncertain by over 0.1 px (`centre_sigma_px`
    /// or `rim_spread_px`) or a sparse rim. The disk may be a few px off, so `run` widens
    /// the contact threshold about it (`contacts.flagged_margin_px`).
    #[serde(default)]
    pub flagged: bool,
}

impl DetectionRow {
    /// The row of detected grain `grain`.
    pub fn of(grain: usize, g: &crate::detect::DetectedGrain) -> DetectionRow {
        DetectionRow {
            grain,
            x_px: g.u,
            y_px: g.v,
            radius_px: g.radius,
            rim: if g.flags.unrefined {
                "coarse"
            } else {
                "refined"
            }
            .into(),
            edge_points: g.edge_points,
            edge_rms_px: g.edge_rms_px.is_finite().then_some(g.edge_rms_px),
            cut_by_wall: g.flags.cut_by_wall,
            cut_by_border: g.flags.cut_by_border,
            snapped: g.flags.snapped,
            trusted: g.flags.trusted(),
            averaged_pictures: None,
            rim_spread_px: None,
            centre_sigma_px: g.centre_sigma_px.is_finite().then_some(g.centre_sigma_px),
            rim_rays: g.rim_rays,
            flagged: false,
        }
    }
}

/// A row of `fabric.csv` written by `run`: the fabric and force anisotropies of one state's
/// grain-grain contacts (`mechanics::fabric`), for the detected network (`network`: every
/// contact, fabric only) or for the contacts a method loads above 5 % of its mean f_n (`cem`,
/// `cdm`: `mechanics::fabric::load_bearing`).
/// Directions in degrees counter-clockwise from x, in [0, 180).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FabricRow {
    pub state: usize,
    pub method: String,
    pub contacts: usize,
    pub a_c: f64,
    pub a_c_deg: f64,
    pub a_n: Option<f64>,
    pub a_n_deg: Option<f64>,
    pub a_t: Option<f64>,
    pub a_t_deg: Option<f64>,
    /// q / p of the method's Weber stress (every contact, walls included).
    pub q_over_p_weber: Option<f64>,
    /// q / p the anisotropies give (stress-force-fabric, equal branch lengths).
    pub q_over_p_fabric: Option<f64>,
    /// CDM only, with `cdm.uncertainty_runs` >= 2: the RMS deviation of a_c, a_n, a_t (as
    /// doubled-angle vectors) over the solves on re-drawn geometry (`contacts.csv`'s spreads).
    #[serde(default)]
    pub a_c_spread: Option<f64>,
    #[serde(default)]
    pub a_n_spread: Option<f64>,
    #[serde(default)]
    pub a_t_spread: Option<f64>,
    /// `cem`, `cdm`: the strong force network (`mechanics::force_networks`: the contacts of the
    /// row above the row's mean f_n), its share of the contacts and of p; the weak network's q
    /// over the row's p (its deviator projected on the row's); a_c of the strong and of the
    /// weak network.
    #[serde(default)]
    pub strong_contacts: Option<f64>,
    #[serde(default)]
    pub strong_p_share: Option<f64>,
    #[serde(default)]
    pub weak_q_over_p: Option<f64>,
    #[serde(default)]
    pub a_c_strong: Option<f64>,
    #[serde(default)]
    pub a_c_strong_deg: Option<f64>,
    #[serde(default)]
    pub a_c_weak: Option<f64>,
    #[serde(default)]
    pub a_c_weak_deg: Option<f64>,
    /// CDM only, with `cdm.uncertainty_runs` >= 2: the standard deviation of
    /// `strong_contacts`, `strong_p_share` and `weak_q_over_p` over the same solves as the
    /// anisotropies' spreads.
    #[serde(default)]
    pub strong_contacts_spread: Option<f64>,
    #[serde(default)]
    pub strong_p_spread: Option<f64>,
    #[serde(default)]
    pub weak_q_spread: Option<f64>,
}

/// A row of `grain_stress.csv` written by `run`: a found grain's stress under each method's
/// forces (`mechanics::grain_stress`; Pa, compression positive), empty where the method did
/// not run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct GrainStressRow {
    pub state: usize,
    pub grain: usize,
    pub p_cem_pa: Option<f64>,
    pub q_cem_pa: Option<f64>,
    pub sxx_cem_pa: Option<f64>,
    pub syy_cem_pa: Option<f64>,
    pub sxy_cem_pa: Option<f64>,
    pub p_cdm_pa: Option<f64>,
    pub q_cdm_pa: Option<f64>,
    pub sxx_cdm_pa: Option<f64>,
    pub syy_cdm_pa: Option<f64>,
    pub sxy_cdm_pa: Option<f64>,
    /// Standard deviation of p_cdm over the `cdm.uncertainty_runs` solves on re-drawn
    /// geometry (those of `contacts.csv`'s `fn_spread_n`); empty without them.
    pub p_cdm_spread_pa: Option<f64>,
}

/// A row of `contacts.csv` written by `run`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ContactRow {
    pub state: usize,
    pub i: usize,
    /// A grain id or `wall_left`, `wall_right`, `wall_bottom`, `wall_top`.
    pub j: String,
    pub x_m: f64,
    pub y_m: f64,
    pub nx: f64,
    pub ny: f64,
    pub gap_m: f64,
    pub fn_cem_n: Option<f64>,
    pub ft_cem_n: Option<f64>,
    pub fn_cdm_n: Option<f64>,
    pub ft_cdm_n: Option<f64>,
    /// Spread (standard deviation) of the CDM fn and ft over solves on geometry re-drawn within
    /// the measurement error: the force uncertainty of the contact; empty unless
    /// `cdm.uncertainty_runs` > 0.
    #[serde(default)]
    pub fn_spread_n: Option<f64>,
    #[serde(default)]
    pub ft_spread_n: Option<f64>,
    /// The larger distance from equilibrium |F| / <f_n> of the contact's grains under each
    /// method's forces of the state (a wall side counts 0): where those forces are not a
    /// static solution. Empty where the method did not run.
    #[serde(default)]
    pub equilibrium_cem: Option<f64>,
    #[serde(default)]
    pub equilibrium_cdm: Option<f64>,
}

impl ContactRow {
    /// The row of contact `c` at `state` with the forces of the methods that ran.
    pub fn new(
        state: usize,
        c: &Contact,
        cem: Option<ContactForce>,
        cdm: Option<ContactForce>,
    ) -> ContactRow {
        ContactRow {
            state,
            i: c.i,
            j: c.j.to_string(),
            x_m: c.point[0],
            y_m: c.point[1],
            nx: c.normal[0],
            ny: c.normal[1],
            gap_m: c.gap,
            fn_cem_n: cem.map(|f| f.fn_),
            ft_cem_n: cem.map(|f| f.ft),
            fn_cdm_n: cdm.map(|f| f.fn_),
            ft_cdm_n: cdm.map(|f| f.ft),
            fn_spread_n: None,
            ft_spread_n: None,
            equilibrium_cem: None,
            equilibrium_cdm: None,
        }
    }
}

/// A row of `truth/contacts.csv`: the same geometry, the true forces.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TruthContactRow {
    pub state: usize,
    pub i: usize,
    pub j: String,
    pub x_m: f64,
    pub y_m: f64,
    pub nx: f64,
    pub ny: f64,
    /// Negative: the overlap of the soft contact.
    pub gap_m: f64,
    pub fn_n: f64,
    pub ft_n: f64,
}

impl TruthContactRow {
    /// The row of contact `c` at `state` carrying the true force `f`.
    pub fn new(state: usize, c: &Contact, f: &ContactForce) -> TruthContactRow {
        TruthContactRow {
            state,
            i: c.i,
            j: c.j.to_string(),
            x_m: c.point[0],
            y_m: c.point[1],
            nx: c.normal[0],
            ny: c.normal[1],
            gap_m: c.gap,
            fn_n: f.fn_,
            ft_n: f.ft,
        }
    }
}

/// A row of `machine.csv`: what the apparatus measured when a picture was taken.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct MachineRow {
    pub image: String,
    pub time_s: f64,
    pub sigma_xx_pa: f64,
    pub sigma_yy_pa: f64,
    pub x_left_m: f64,
    pub x_right_m: f64,
    pub y_bottom_m: f64,
    pub y_top_m: f64,
}

impl MachineRow {
    pub fn walls(&self) -> crate::frame::Walls {
        crate::frame::Walls {
            x_left: self.x_left_m,
            x_right: self.x_right_m,
            y_bottom: self.y_bottom_m,
            y_top: self.y_top_m,
        }
    }
}

/// Write rows with a header, atomically.
pub fn write_csv<T: Serialize>(path: &Path, rows: &[T]) -> Result<(), IoError> {
    atomic_write(path, |w| {
        let mut out = csv::Writer::from_writer(w);
        for r in rows {
            out.serialize(r).map_err(std::io::Error::other)?;
        }
        out.flush()
    })
}

/// Read every row of a headed CSV; an error names the file and the line.
pub fn read_csv<T: DeserializeOwned>(path: &Path) -> Result<Vec<T>, IoError> {
    let mut rdr = csv::Reader::from_path(path).map_err(|e| csv_error(path, None, e))?;
    let headers = rdr.headers().map_err(|e| csv_error(path, None, e))?.clone();
    rdr.deserialize()
        .map(|r| r.map_err(|e| csv_error(path, Some(&headers), e)))
        .collect()
}

/// The error of a CSV file, naming the line and, for a bad cell, its column.
fn csv_error(path: &Path, headers: Option<&csv::StringRecord>, e: csv::Error) -> IoError {
    let column = match e.kind() {
        csv::ErrorKind::Deserialize { err, .. } => err
            .field()
            .and_then(|k| headers?.get(k as usize))
            .map(|name| format!("column `{name}`: {}", err.kind())),
        _ => None,
    };
    let message = match (e.position(), e.kind()) {
        (_, csv::ErrorKind::Io(io)) => io.to_string(),
        (Some(p), _) => format!(
            "line {}: {}; fix that row or regenerate the file",
            p.line(),
            column.unwrap_or_else(|| e.to_string())
        ),
        (None, _) => e.to_string(),
    };
    IoError::Csv {
        path: path.to_path_buf(),
        message,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn contact_rows_round_trip_with_empty_force_cells() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("contacts.csv");
        let row = ContactRow {
            state: 3,
            i: 1,
            j: "wall_top".into(),
            x_m: 0.1,
            y_m: 0.2,
            nx: 0.0,
            ny: 1.0,
            gap_m: -1e-6,
            fn_cem_n: Some(12.5),
            ft_cem_n: Some(-0.5),
            fn_cdm_n: None,
            ft_cdm_n: None,
            fn_spread_n: None,
            ft_spread_n: None,
            equilibrium_cem: Some(0.25),
            equilibrium_cdm: None,
        };
        write_csv(&p, std::slice::from_ref(&row)).unwrap();
        let text = std::fs::read_to_string(&p).unwrap();
        assert!(text.starts_with(
            "state,i,j,x_m,y_m,nx,ny,gap_m,fn_cem_n,ft_cem_n,fn_cdm_n,ft_cdm_n,fn_spread_n,ft_spread_n,equilibrium_cem,equilibrium_cdm\n"
        ));
        assert!(text.trim_end().ends_with(",,,,0.25,"));
        let back: Vec<ContactRow> = read_csv(&p).unwrap();
        assert_eq!(back, vec![row.clone()]);
        // A table written before the spread and equilibrium columns existed still reads.
        let old = text
            .replace(
                ",fn_spread_n,ft_spread_n,equilibrium_cem,equilibrium_cdm\n",
                "\n",
            )
            .replace(",,,,,0.25,\n", ",,\n");
        let row = ContactRow {
            equilibrium_cem: None,
            ..row
        };
        std::fs::write(&p, old).unwrap();
        let back: Vec<ContactRow> = read_csv(&p).unwrap();
        assert_eq!(back, vec![row]);
    }

    #[test]
    fn malformed_csv_names_file_and_line() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("machine.csv");
        std::fs::write(
            &p,
            "image,time_s,sigma_xx_pa,sigma_yy_pa,x_left_m,x_right_m,y_bottom_m,y_top_m\n\
             a.png,0,1,1,0,1,0,1\nb.png,zero,1,1,0,1,0,1\n",
        )
        .unwrap();
        let err = read_csv::<MachineRow>(&p).unwrap_err().to_string();
        assert!(
            err.contains("machine.csv") && err.contains("line 3") && err.contains("`time_s`"),
            "{err}"
        );
    }
}
