//! Recording a synthetic experiment: per snapshot, the rows of `machine.csv`,
//! `truth/grains.csv`, `truth/contacts.csv` and `truth/states.csv`, then a checkpoint.
//!
//! The tables grow by appending one snapshot's rows (rewriting them would cost O(states^2));
//! each checkpoint records the tables' lengths, so a resumed run first cuts them back to the
//! last checkpoint and nothing half-written or duplicated survives an interruption. The
//! checkpoint itself is written atomically ([`crate::io::atomic_write`]) after the rows are
//! synced. It holds the config text, the full MD state (tangential springs included), the
//! loading's progress, the camera and the recorder's references, in a small little-endian
//! binary format.
//!
//! `truth/states.csv` is ours (DESIGN.md leaves the synthetic states open): per snapshot the
//! strains, the inertial number of the wall strain rates, the distance from equilibrium of
//! the true forces, machine and Weber stresses (Pa), and the network statistics.

use serde::{Deserialize, Serialize};
use std::fs::OpenOptions;
use std::path::{Path, PathBuf};

use super::config::{CameraConfig, SynthConfig};
use super::dem::{Dem, DemState, Wall, WallControl};
use super::protocols::{Loading, Test};
use crate::frame::{Body, Contact, ContactForce, Grain, PixelFrame, Vec2, WallSide, Walls};
use crate::io::IoError;
use crate::io::tables::{GrainRow, MachineRow, TruthContactRow};
use crate::mechanics::{self, network};

/// The fixed camera: the pixel frame and the picture size.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Camera {
    pub frame: PixelFrame,
    pub width_px: usize,
    pub height_px: usize,
    pub margin_px: usize,
}

impl Camera {
    /// The camera framing `walls` with the configured margin, and the translation that puts
    /// the box's lower-left corner `margin_px` pixels inside the picture's lower-left corner.
    pub fn fit(walls: &Walls, cfg: &CameraConfig) -> (Camera, Vec2) {
        let margin = cfg.margin_px as usize;
        let s = match (cfg.pixel_size_m, cfg.width_px) {
            (Some(s), _) => s,
            (None, Some(w)) => walls.width() / (w as f64 - 2.0 * margin as f64).max(1.0),
            (None, None) => unreachable!("validated: one of pixel_size_m, width_px"),
        };
        let width_px = (walls.width() / s - 1e-9).ceil() as usize + 2 * margin;
        let height_px = (walls.height() / s - 1e-9).ceil() as usize + 2 * margin;
        let camera = Camera {
            frame: PixelFrame {
                pixel_size_m: s,
                height_px: height_px as f64,
                lens: None,
                roll: None,
                perspective: None,
            },
            width_px,
            height_px,
            margin_px: margin,
        };
        let offset = margin as f64 * s;
        (
            camera.with_lens(cfg),
            [offset - walls.x_left, offset - walls.y_bottom],
        )
    }

    /// This camera seen through the configured lens (on its picture size), if any.
    pub fn with_lens(mut self, cfg: &CameraConfig) -> Camera {
        let size = (self.width_px as f64, self.height_px as f64);
        self.frame.lens = cfg.lens.map(|l| l.on_picture(size));
        self
    }

    /// Check that the lens maps the whole picture one to one, and write it as the campaign's
    /// `lens` line to `<dir>/lens.toml` (nothing without a lens).
    pub fn write_lens(&self, dir: &Path) -> Result<(), super::SynthError> {
        let Some(lens) = &self.frame.lens else {
            return Ok(());
        };
        let size = (self.width_px as f64, self.height_px as f64);
        lens.check_picture(size)
            .map_err(|err| super::SynthError::Lens {
                message: format!("[camera] {err}"),
            })?;
        let line = format!(
            "# The lens the pictures were rendered through, as a campaign's `lens` key reads it\n\
             # (OpenCV's camera matrix and distortion coefficients, px).\n\
             lens = {{ fx = {}, fy = {}, cx = {}, cy = {}, k1 = {}, k2 = {}, k3 = {}, p1 = {}, \
             p2 = {} }}\n",
            lens.fx, lens.fy, lens.cx, lens.cy, lens.k1, lens.k2, lens.k3, lens.p1, lens.p2
        );
        let path = dir.join("lens.toml");
        crate::io::atomic_write(&path, |w| w.write_all(line.as_bytes()))?;
        Ok(())
    }
}

/// A row of `truth/states.csv`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StateRow {
    pub state: usize,
    pub image: String,
    pub time_s: f64,
    pub steps: u64,
    /// Strains since the isotropic state, compression positive.
    pub eps_xx: f64,
    pub eps_yy: f64,
    /// Inertial number of the walls' strain rate at the current mean pressure.
    pub inertial_number: f64,
    /// Mean and largest |F_i| / <f_n> of the true forces over non-rattlers.
    pub unbalanced_ratio: f64,
    pub max_unbalanced_ratio: f64,
    pub sigma_xx_pa: f64,
    pub sigma_yy_pa: f64,
    /// p = (s_xx + s_yy) / 2, q = s_yy - s_xx, from the walls.
    pub p_pa: f64,
    pub q_pa: f64,
    pub weber_xx_pa: f64,
    pub weber_yy_pa: f64,
    pub weber_xy_pa: f64,
    pub phi: f64,
    pub z: f64,
    pub rattler_fraction: f64,
    pub h_eq3: i64,
    pub contacts: usize,
    /// Oedometric cycles completed.
    pub cycle: u32,
}

/// The four tables, in the order their lengths are checkpointed.
const TABLES: [&str; 4] = [
    "machine.csv",
    "truth/grains.csv",
    "truth/contacts.csv",
    "truth/states.csv",
];

/// The picture name of a state (pictures are numbered from 1, as a camera does).
pub fn image_name(state: usize, extension: &str) -> String {
    format!("IMG_{:04}.{extension}", state + 1)
}

/// What a recorder remembers between snapshots.
#[derive(Debug, Clone, PartialEq)]
pub struct Recorder {
    pub dir: PathBuf,
    pub image_extension: String,
    /// The next state's index.
    pub next_state: usize,
    /// Rotation of each grain at state 0 (theta in files is the rotation since then).
    pub theta0: Vec<f64>,
    /// The previous snapshot's grains (theta since state 0), for the increments.
    pub previous: Vec<Grain>,
    /// Byte lengths of `TABLES` after the last snapshot.
    pub lengths: [u64; 4],
}

/// One recorded state: what the renderer needs.
#[derive(Debug, Clone)]
pub struct Recorded {
    pub state: usize,
    pub image: String,
    pub grains: Vec<Grain>,
    pub walls: Walls,
}

impl Recorder {
    pub fn new(dir: &Path, image_extension: &str) -> Recorder {
        Recorder {
            dir: dir.to_path_buf(),
            image_extension: image_extension.to_string(),
            next_state: 0,
            theta0: Vec::new(),
            previous: Vec::new(),
            lengths: [0; 4],
        }
    }

    /// Cut the tables back to the lengths of the last checkpoint.
    pub fn truncate_tables(&self) -> Result<(), IoError> {
        for (name, len) in TABLES.iter().zip(self.lengths) {
            let path = self.dir.join(name);
            let file = OpenOptions::new()
                .write(true)
                .create(true)
                .truncate(false)
                .open(&path)
                .map_err(|e| IoError::io(&path, e))?;
            file.set_len(len).map_err(|e| IoError::io(&path, e))?;
        }
        Ok(())
    }

    /// Record the current state of `dem`: append every table's rows.
    pub fn record(
        &mut self,
        dem: &Dem,
        cfg: &SynthConfig,
        loading: &Loading,
        camera: &Camera,
    ) -> Result<Recorded, IoError> {
        let state = self.next_state;
        let image = image_name(state, &self.image_extension);
        let mut grains = dem.grains();
        if self.theta0.is_empty() {
            self.theta0 = grains.iter().map(|g| g.theta).collect();
            self.previous = Vec::new();
        }
        for (g, t0) in grains.iter_mut().zip(&self.theta0) {
            g.theta -= t0;
        }
        let (contacts, forces) = dem.contacts();
        let walls = dem.walls();
        let machine = machine_row(cfg, &image, dem.time(), &walls, &contacts, &forces);
        let states = state_row(
            cfg, dem, loading, state, &image, &machine, &grains, &contacts, &forces,
        );
        let grain_rows = grain_rows(state, &image, &grains, &self.previous, camera);
        let contact_rows = contact_rows(state, &contacts, &forces);
        std::fs::create_dir_all(self.dir.join("truth")).map_err(|e| IoError::io(&self.dir, e))?;
        self.lengths[0] = append(&self.dir.join(TABLES[0]), &[machine])?;
        self.lengths[1] = append(&self.dir.join(TABLES[1]), &grain_rows)?;
        self.lengths[2] = append(&self.dir.join(TABLES[2]), &contact_rows)?;
        self.lengths[3] = append(&self.dir.join(TABLES[3]), &[states])?;
        self.previous.clone_from(&grains);
        self.next_state += 1;
        Ok(Recorded {
            state,
            image,
            grains,
            walls,
        })
    }
}

/// Append rows to a CSV (with the header if the file is empty), sync, return its length.
fn append<T: Serialize>(path: &Path, rows: &[T]) -> Result<u64, IoError> {
    let file = OpenOptions::new()
        .append(true)
        .create(true)
        .open(path)
        .map_err(|e| IoError::io(path, e))?;
    let empty = file.metadata().map_err(|e| IoError::io(path, e))?.len() == 0;
    let mut w = csv::WriterBuilder::new()
        .has_headers(empty)
        .from_writer(std::io::BufWriter::new(file));
    for r in rows {
        w.serialize(r).map_err(|e| IoError::Csv {
            path: path.to_path_buf(),
            message: e.to_string(),
        })?;
    }
    let file = w
        .into_inner()
        .map_err(|e| IoError::io(path, std::io::Error::other(e.to_string())))?
        .into_inner()
        .map_err(|e| IoError::io(path, e.into_error()))?;
    file.sync_data().map_err(|e| IoError::io(path, e))?;
    Ok(file.metadata().map_err(|e| IoError::io(path, e))?.len())
}

/// Normal force (N per rod) on each wall from the contacts.
fn wall_loads(contacts: &[Contact], forces: &[ContactForce]) -> [f64; 4] {
    let mut load = [0.0; 4];
    for (c, f) in contacts.iter().zip(forces) {
        if let Body::Wall(side) = c.j {
            load[side as usize] += f.fn_;
        }
    }
    load
}

/// The machine's measurement: mean normal stress on the opposite walls (Pa).
fn machine_row(
    cfg: &SynthConfig,
    image: &str,
    time: f64,
    walls: &Walls,
    contacts: &[Contact],
    forces: &[ContactForce],
) -> MachineRow {
    let load = wall_loads(contacts, forces);
    let sxx = 0.5 * (load[0] + load[1]) / walls.height();
    let syy = 0.5 * (load[2] + load[3]) / walls.width();
    MachineRow {
        image: image.to_string(),
        time_s: time,
        sigma_xx_pa: cfg.to_pa(sxx),
        sigma_yy_pa: cfg.to_pa(syy),
        x_left_m: walls.x_left,
        x_right_m: walls.x_right,
        y_bottom_m: walls.y_bottom,
        y_top_m: walls.y_top,
    }
}

#[allow(clippy::too_many_arguments)]
fn state_row(
    cfg: &SynthConfig,
    dem: &Dem,
    loading: &Loading,
    state: usize,
    image: &str,
    machine: &MachineRow,
    grains: &[Grain],
    contacts: &[Contact],
    forces: &[ContactForce],
) -> StateRow {
    let walls = dem.walls();
    let active: Vec<bool> = forces.iter().map(|f| f.fn_ > 0.0).collect();
    let stats = network::network_stats(grains, contacts, &active, &walls);
    let rattler = network::rattlers(grains.len(), contacts, &active);
    let distance = mechanics::distance_from_equilibrium(grains, contacts, forces);
    let loaded: Vec<f64> = distance
        .iter()
        .zip(&rattler)
        .filter(|(_, r)| !**r)
        .map(|(d, _)| *d)
        .collect();
    let mean = |v: &[f64]| {
        if v.is_empty() {
            0.0
        } else {
            v.iter().sum::<f64>() / v.len() as f64
        }
    };
    let weber = mechanics::weber_stress(
        grains,
        contacts,
        forces,
        &walls,
        cfg.toml.packing.rod_length_m,
    );
    let (eps_xx, eps_yy) = loading.strains(dem);
    let rate_x =
        (dem.wall(WallSide::Left).velocity + dem.wall(WallSide::Right).velocity) / walls.width();
    let rate_y =
        (dem.wall(WallSide::Bottom).velocity + dem.wall(WallSide::Top).velocity) / walls.height();
    let p_pa = 0.5 * (machine.sigma_xx_pa + machine.sigma_yy_pa);
    let p_2d = p_pa * cfg.toml.packing.rod_length_m;
    StateRow {
        state,
        image: image.to_string(),
        time_s: dem.time(),
        steps: dem.steps(),
        eps_xx,
        eps_yy,
        inertial_number: cfg.inertial_number(rate_x.abs().max(rate_y.abs()), p_2d),
        unbalanced_ratio: mean(&loaded),
        max_unbalanced_ratio: loaded.iter().cloned().fold(0.0, f64::max),
        sigma_xx_pa: machine.sigma_xx_pa,
        sigma_yy_pa: machine.sigma_yy_pa,
        p_pa,
        q_pa: machine.sigma_yy_pa - machine.sigma_xx_pa,
        weber_xx_pa: weber[0][0],
        weber_yy_pa: weber[1][1],
        weber_xy_pa: 0.5 * (weber[0][1] + weber[1][0]),
        phi: stats.phi,
        z: stats.z,
        rattler_fraction: stats.rattler_fraction(),
        h_eq3: stats.h_eq3,
        contacts: stats.contacts,
        cycle: loading.cycles_done,
    }
}

fn grain_rows(
    state: usize,
    image: &str,
    grains: &[Grain],
    previous: &[Grain],
    camera: &Camera,
) -> Vec<GrainRow> {
    let s = camera.frame.pixel_size_m;
    grains
        .iter()
        .enumerate()
        .map(|(i, g)| {
            let before = previous.get(i).unwrap_or(g);
            let [u, v] = camera.frame.to_pixels(g.centre);
            GrainRow {
                state,
                image: image.to_string(),
                grain: i,
                x_m: g.centre[0],
                y_m: g.centre[1],
                radius_m: g.radius,
                theta_rad: g.theta,
                dx_m: g.centre[0] - before.centre[0],
                dy_m: g.centre[1] - before.centre[1],
                dtheta_rad: g.theta - before.theta,
                x_px: u,
                y_px: v,
                radius_px: g.radius / s,
                zncc: None,
                status: "ok".into(),
                placed_sigma_px: None,
            }
        })
        .collect()
}

fn contact_rows(
    state: usize,
    contacts: &[Contact],
    forces: &[ContactForce],
) -> Vec<TruthContactRow> {
    contacts
        .iter()
        .zip(forces)
        .map(|(c, f)| TruthContactRow::new(state, c, f))
        .collect()
}

/// Everything a resumed run needs.
#[derive(Debug, Clone, PartialEq)]
pub struct Checkpoint {
    /// The TOML text the run was started from.
    pub config_text: String,
    pub dem: DemState,
    pub loading: Loading,
    pub camera: Camera,
    pub recorder: Recorder,
}

/// A checkpoint file that cannot be read.
#[derive(Debug, thiserror::Error)]
pub enum CheckpointError {
    #[error(transparent)]
    Io(#[from] IoError),
    #[error(
        "{path}: not a grainforce synth checkpoint or truncated ({what}); delete it to start over"
    )]
    Corrupt { path: PathBuf, what: &'static str },
}

const MAGIC: &[u8; 8] = b"GFSYNTH1";

impl Checkpoint {
    pub fn path(dir: &Path) -> PathBuf {
        dir.join("checkpoint.bin")
    }

    /// Write atomically into the recorder's folder.
    pub fn save(&self) -> Result<(), IoError> {
        let mut e = Enc(Vec::new());
        e.0.extend_from_slice(MAGIC);
        e.bytes(self.config_text.as_bytes());
        encode_dem(&mut e, &self.dem);
        encode_loading(&mut e, &self.loading);
        e.f64(self.camera.frame.pixel_size_m);
        e.f64(self.camera.frame.height_px);
        e.u64(self.camera.width_px as u64);
        e.u64(self.camera.height_px as u64);
        e.u64(self.camera.margin_px as u64);
        let r = &self.recorder;
        e.bytes(r.image_extension.as_bytes());
        e.u64(r.next_state as u64);
        e.f64s(&r.theta0);
        e.f64s(&r.previous.iter().map(|g| g.centre[0]).collect::<Vec<_>>());
        e.f64s(&r.previous.iter().map(|g| g.centre[1]).collect::<Vec<_>>());
        e.f64s(&r.previous.iter().map(|g| g.radius).collect::<Vec<_>>());
        e.f64s(&r.previous.iter().map(|g| g.theta).collect::<Vec<_>>());
        for l in r.lengths {
            e.u64(l);
        }
        let path = Checkpoint::path(&r.dir);
        crate::io::atomic_write(&path, |w| w.write_all(&e.0))
    }

    /// Read the checkpoint of `dir`, if there is one.
    pub fn load(dir: &Path) -> Result<Option<Checkpoint>, CheckpointError> {
        let path = Checkpoint::path(dir);
        if !path.exists() {
            return Ok(None);
        }
        let buf = std::fs::read(&path).map_err(|e| IoError::io(&path, e))?;
        let corrupt = |what| CheckpointError::Corrupt {
            path: path.clone(),
            what,
        };
        if buf.len() < 8 || &buf[..8] != MAGIC {
            return Err(corrupt("magic"));
        }
        let mut d = Dec { buf: &buf, pos: 8 };
        let cp = (|| {
            let config_text = String::from_utf8(d.bytes()?.to_vec()).ok()?;
            let dem = decode_dem(&mut d)?;
            let loading = decode_loading(&mut d)?;
            let camera = Camera {
                frame: PixelFrame {
                    pixel_size_m: d.f64()?,
                    height_px: d.f64()?,
                    lens: None,
                    roll: None,
                    perspective: None,
                },
                width_px: d.u64()? as usize,
                height_px: d.u64()? as usize,
                margin_px: d.u64()? as usize,
            };
            let image_extension = String::from_utf8(d.bytes()?.to_vec()).ok()?;
            let next_state = d.u64()? as usize;
            let theta0 = d.f64s()?;
            let (x, y, r, t) = (d.f64s()?, d.f64s()?, d.f64s()?, d.f64s()?);
            let previous = (0..x.len())
                .map(|k| {
                    Some(Grain {
                        centre: [x[k], y[k]],
                        radius: *r.get(k)?,
                        theta: *t.get(k)?,
                    })
                })
                .collect::<Option<Vec<_>>>()?;
            let mut lengths = [0; 4];
            for l in &mut lengths {
                *l = d.u64()?;
            }
            Some(Checkpoint {
                config_text,
                dem,
                loading,
                camera,
                recorder: Recorder {
                    dir: dir.to_path_buf(),
                    image_extension,
                    next_state,
                    theta0,
                    previous,
                    lengths,
                },
            })
        })();
        cp.map(Some).ok_or_else(|| corrupt("content"))
    }
}

/// Little-endian encoder.
struct Enc(Vec<u8>);

impl Enc {
    fn u64(&mut self, v: u64) {
        self.0.extend_from_slice(&v.to_le_bytes());
    }
    fn f64(&mut self, v: f64) {
        self.0.extend_from_slice(&v.to_le_bytes());
    }
    fn bytes(&mut self, b: &[u8]) {
        self.u64(b.len() as u64);
        self.0.extend_from_slice(b);
    }
    fn f64s(&mut self, v: &[f64]) {
        self.u64(v.len() as u64);
        for x in v {
            self.f64(*x);
        }
    }
}

/// Little-endian decoder; `None` when the buffer ends early.
struct Dec<'a> {
    buf: &'a [u8],
    pos: usize,
}

impl Dec<'_> {
    fn take(&mut self, n: usize) -> Option<&[u8]> {
        let end = self.pos.checked_add(n)?;
        let s = self.buf.get(self.pos..end)?;
        self.pos = end;
        Some(s)
    }
    fn u64(&mut self) -> Option<u64> {
        Some(u64::from_le_bytes(self.take(8)?.try_into().ok()?))
    }
    fn f64(&mut self) -> Option<f64> {
        Some(f64::from_le_bytes(self.take(8)?.try_into().ok()?))
    }
    fn bytes(&mut self) -> Option<&[u8]> {
        let n = self.u64()? as usize;
        self.take(n)
    }
    fn f64s(&mut self) -> Option<Vec<f64>> {
        let n = self.u64()? as usize;
        if n > self.buf.len() / 8 {
            return None;
        }
        (0..n).map(|_| self.f64()).collect()
    }
}

fn encode_wall(e: &mut Enc, w: &Wall) {
    e.f64(w.position);
    e.f64(w.velocity);
    let (tag, a, b, c) = match w.control {
        WallControl::Fixed => (0, 0.0, 0.0, 0.0),
        WallControl::Velocity(v) => (1, v, 0.0, 0.0),
        WallControl::Servo {
            force_per_length,
            gain,
            max_speed,
        } => (2, force_per_length, gain, max_speed),
    };
    e.u64(tag);
    e.f64(a);
    e.f64(b);
    e.f64(c);
}

fn decode_wall(d: &mut Dec<'_>) -> Option<Wall> {
    let (position, velocity) = (d.f64()?, d.f64()?);
    let (tag, a, b, c) = (d.u64()?, d.f64()?, d.f64()?, d.f64()?);
    let control = match tag {
        0 => WallControl::Fixed,
        1 => WallControl::Velocity(a),
        2 => WallControl::Servo {
            force_per_length: a,
            gain: b,
            max_speed: c,
        },
        _ => return None,
    };
    Some(Wall {
        position,
        velocity,
        control,
    })
}

fn encode_dem(e: &mut Enc, s: &DemState) {
    for v in [&s.x, &s.y, &s.vx, &s.vy, &s.w, &s.theta, &s.wall_springs] {
        e.f64s(v);
    }
    for w in &s.walls {
        encode_wall(e, w);
    }
    e.f64(s.time);
    e.u64(s.steps);
    e.u64(s.springs.len() as u64);
    for (i, j, ft) in &s.springs {
        e.u64(*i as u64);
        e.u64(*j as u64);
        e.f64(*ft);
    }
}

fn decode_dem(d: &mut Dec<'_>) -> Option<DemState> {
    let (x, y, vx, vy, w, theta, wall_springs) = (
        d.f64s()?,
        d.f64s()?,
        d.f64s()?,
        d.f64s()?,
        d.f64s()?,
        d.f64s()?,
        d.f64s()?,
    );
    let walls = [
        decode_wall(d)?,
        decode_wall(d)?,
        decode_wall(d)?,
        decode_wall(d)?,
    ];
    let (time, steps) = (d.f64()?, d.u64()?);
    let n = d.u64()? as usize;
    if n > d.buf.len() / 24 {
        return None;
    }
    let springs = (0..n)
        .map(|_| Some((d.u64()? as u32, d.u64()? as u32, d.f64()?)))
        .collect::<Option<Vec<_>>>()?;
    let len = x.len();
    let same = [&y, &vx, &vy, &w, &theta].iter().all(|v| v.len() == len)
        && wall_springs.len() == 4 * len
        && springs
            .iter()
            .all(|(i, j, _)| (*i as usize) < len && (*j as usize) < len);
    same.then_some(DemState {
        x,
        y,
        vx,
        vy,
        w,
        theta,
        walls,
        time,
        steps,
        springs,
        wall_springs,
    })
}

fn encode_loading(e: &mut Enc, l: &Loading) {
    let (tag, a, b, c) = match l.test {
        Test::Biaxial {
            increments,
            servo_gain,
            p,
        } => (1, increments as f64, servo_gain, p),
        Test::Oedometric {
            cycles,
            peak,
            unload,
        } => (2, cycles as f64, peak, unload),
        Test::None => (0, 0.0, 0.0, 0.0),
    };
    e.u64(tag);
    e.f64(a);
    e.f64(b);
    e.f64(c);
    e.f64(l.h0);
    e.f64(l.w0);
    e.u64(l.steps_per_increment);
    e.f64(l.speed);
    e.u64(l.increments);
    e.u64(l.cycles_done as u64);
    e.u64(l.compressing as u64);
    e.u64(l.finished as u64);
}

fn decode_loading(d: &mut Dec<'_>) -> Option<Loading> {
    let (tag, a, b, c) = (d.u64()?, d.f64()?, d.f64()?, d.f64()?);
    let test = match tag {
        0 => Test::None,
        1 => Test::Biaxial {
            increments: a as u64,
            servo_gain: b,
            p: c,
        },
        2 => Test::Oedometric {
            cycles: a as u32,
            peak: b,
            unload: c,
        },
        _ => return None,
    };
    Some(Loading {
        test,
        h0: d.f64()?,
        w0: d.f64()?,
        steps_per_increment: d.u64()?,
        speed: d.f64()?,
        increments: d.u64()?,
        cycles_done: d.u64()? as u32,
        compressing: d.u64()? != 0,
        finished: d.u64()? != 0,
    })
}
