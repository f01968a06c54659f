//! The synth TOML: serde tables (unknown keys are errors) validated into a [`SynthConfig`]
//! whose every value is in range, with the units resolved.
//!
//! Units convention (the paper's kappa = k_n / p): the MD is per rod, so k_n is in N/m and a
//! pressure on a wall is a 2D pressure p_2D, force per unit length of wall (N/m, unit depth):
//! k_n = 5e7 N/m with kappa = 100 means p_2D = 5e5 N/m. The files (machine.csv, the truth
//! stress columns) carry stresses in Pa with V = area x rod length, as DESIGN.md says:
//! sigma_file = p_2D / rod_length. Pressures in the TOML are therefore 2D pressures (N/m);
//! the isotropic one is given through kappa.

use rand::{Rng, SeedableRng};
use rand_distr::StandardNormal;
use rand_pcg::Pcg64;
use serde::Deserialize;
use std::path::Path;

use super::dem::{ContactLaw, Disk};
use super::render::RenderOptions;

/// A config that cannot be used; names the file or the key.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    #[error("{path}: {source}")]
    Read {
        path: String,
        #[source]
        source: std::io::Error,
    },
    #[error("{path}: {message}")]
    Parse { path: String, message: String },
    #[error("{path}: {key}: {message}")]
    Invalid {
        path: String,
        key: String,
        message: String,
    },
}

/// Mixed into the scene's seed for the rods' diameter scatter, a stream of its own.
const DIAMETER_STREAM: u64 = 0x6469_616d_6574_6572;

/// One size class of rods.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SizeClass {
    pub diameter_m: f64,
    pub count: i64,
    /// Standard deviation of the rods' diameters about `diameter_m` (m; default 0): real rods
    /// are made to a tolerance. Each rod's diameter is drawn from a normal law cut at 3
    /// deviations, seeded by the scene's seed.
    #[serde(default)]
    pub diameter_sd_m: f64,
}

/// `[packing]`: the assembly and its random initial placement.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PackingConfig {
    /// Default: the paper's 8, 12, 14, 20 mm rods, 797, 425, 406, 224 of them (1852).
    pub classes: Vec<SizeClass>,
    pub rod_length_m: f64,
    pub density_kg_m3: f64,
    /// Disk area over box area when the grains are placed (no overlap), before compression.
    pub initial_packing_fraction: f64,
    /// Height over width of the box when the grains are placed.
    pub aspect_ratio: f64,
}

impl Default for PackingConfig {
    fn default() -> Self {
        let class = |d: f64, count| SizeClass {
            diameter_m: d * 1e-3,
            count,
            diameter_sd_m: 0.0,
        };
        PackingConfig {
            classes: vec![
                class(8.0, 797),
                class(12.0, 425),
                class(14.0, 406),
                class(20.0, 224),
            ],
            rod_length_m: 0.06,
            density_kg_m3: 700.0,
            initial_packing_fraction: 0.45,
            aspect_ratio: 1.0,
        }
    }
}

/// `[contact]`: the contact law and the integration.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ContactConfig {
    /// Normal stiffness per rod (N/m).
    pub k_n_n_per_m: f64,
    /// k_t / k_n.
    pub k_t_ratio: f64,
    pub mu: f64,
    pub mu_wall: f64,
    /// Viscous normal damping, fraction of the critical damping of a contact.
    pub damping_ratio: f64,
    /// Time step as a fraction of the smallest sqrt(m / k_n).
    pub dt_fraction: f64,
    /// Verlet skin as a fraction of the smallest diameter.
    pub skin_fraction: f64,
}

impl Default for ContactConfig {
    fn default() -> Self {
        ContactConfig {
            k_n_n_per_m: 5e7,
            k_t_ratio: 1.0,
            mu: 0.5,
            mu_wall: 0.0,
            damping_ratio: 0.3,
            dt_fraction: 0.1,
            skin_fraction: 0.25,
        }
    }
}

/// `[isotropic]`: servo compression of the four walls to p_2D = k_n / kappa, then relaxation.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct IsotropicConfig {
    /// Stiffness level k_n / p_2D (required).
    pub kappa: f64,
    /// The walls' speed is capped so that the inertial number at p_2D stays below this.
    #[serde(default = "default_inertial_number")]
    pub inertial_number: f64,
    /// Fraction of a wall's load error corrected per step, as if its contacts were springs k_n
    /// fixed on the other side. Above about 0.05 the wall and its first layer of grains
    /// oscillate; the packing's own compliance makes the actual correction much slower.
    #[serde(default = "default_servo_gain")]
    pub servo_gain: f64,
    /// Static when mean |F_i| / <f_n> (grains with two or more contacts) is below this...
    #[serde(default = "default_unbalanced_ratio")]
    pub unbalanced_ratio: f64,
    /// ... and the largest |F_i| / <f_n> is below this...
    #[serde(default = "default_max_unbalanced_ratio")]
    pub max_unbalanced_ratio: f64,
    /// ... and every wall's stress is within this relative error of p_2D.
    #[serde(default = "default_stress_tolerance")]
    pub stress_tolerance: f64,
    /// Give up (an error) after this many steps.
    #[serde(default = "default_max_steps")]
    pub max_steps: u64,
}

fn default_inertial_number() -> f64 {
    1e-3
}
fn default_servo_gain() -> f64 {
    2e-2
}
fn default_unbalanced_ratio() -> f64 {
    1e-4
}
fn default_max_unbalanced_ratio() -> f64 {
    1e-3
}
fn default_stress_tolerance() -> f64 {
    1e-3
}
fn default_max_steps() -> u64 {
    50_000_000
}

/// `[biaxial]`: top wall at a constant strain rate, lateral walls servo-held at p_2D.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BiaxialConfig {
    /// Vertical strain at the end of the test (compression positive).
    pub total_strain: f64,
    /// The strain rate gives this inertial number at p_2D.
    #[serde(default = "default_inertial_number")]
    pub inertial_number: f64,
    /// As `isotropic.servo_gain`, for the lateral walls.
    #[serde(default = "default_biaxial_servo_gain")]
    pub servo_gain: f64,
}

fn default_biaxial_servo_gain() -> f64 {
    5e-2
}

/// `[oedometric]`: lateral walls fixed, the top wall strain driven to a peak vertical 2D
/// pressure, back to an unloading one, `cycles` times.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct OedometricConfig {
    pub cycles: i64,
    /// Vertical 2D pressure (N/m) at which loading turns to unloading.
    pub peak_pressure_n_per_m: f64,
    /// Vertical 2D pressure (N/m) at which unloading ends a cycle (default: the isotropic p_2D).
    pub unload_pressure_n_per_m: Option<f64>,
    /// The strain rate gives this inertial number at the isotropic p_2D.
    #[serde(default = "default_inertial_number")]
    pub inertial_number: f64,
}

/// `[snapshots]`: when a state is recorded during loading.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SnapshotConfig {
    /// Vertical strain between two snapshots (counted along the path in oedometric cycles).
    pub strain_increment: f64,
    /// Record only every K-th increment.
    pub every: i64,
}

impl Default for SnapshotConfig {
    fn default() -> Self {
        SnapshotConfig {
            strain_increment: 2e-5,
            every: 1,
        }
    }
}

/// `[camera]`: the fixed camera, set on the isotropic state. Give `pixel_size_m` or
/// `width_px` (the picture's width, walls and margins included), not both.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CameraConfig {
    pub pixel_size_m: Option<f64>,
    pub width_px: Option<i64>,
    /// Picture border around the isotropic box (px), room for the walls to move.
    #[serde(default = "default_margin")]
    pub margin_px: i64,
    /// The lens the pictures are taken through; None is an ideal (pinhole) lens.
    pub lens: Option<SynthLens>,
}

/// `[camera] lens`: lens distortion in OpenCV's model ([`crate::frame::Lens`]), the camera
/// matrix defaulting to the picture's (known only once the isotropic box is framed): principal
/// point at the picture's centre, focal length its half-diagonal in px (so k1 = -0.01 pulls
/// the corners in by 1 %). The run writes the lens it used to `lens.toml`, the campaign's
/// `lens` line.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SynthLens {
    pub fx: Option<f64>,
    pub fy: Option<f64>,
    pub cx: Option<f64>,
    pub cy: Option<f64>,
    #[serde(default)]
    pub k1: f64,
    #[serde(default)]
    pub k2: f64,
    #[serde(default)]
    pub k3: f64,
    #[serde(default)]
    pub p1: f64,
    #[serde(default)]
    pub p2: f64,
}

impl SynthLens {
    /// The lens on a picture of `(width, height)` px.
    pub fn on_picture(&self, (width, height): (f64, f64)) -> crate::frame::Lens {
        let centred =
            crate::frame::Lens::radial(self.k1, width.hypot(height) / 2.0, (width, height));
        let f = self.fx.unwrap_or(centred.fx);
        crate::frame::Lens {
            fx: f,
            fy: self.fy.unwrap_or(f),
            cx: self.cx.unwrap_or(centred.cx),
            cy: self.cy.unwrap_or(centred.cy),
            k1: self.k1,
            k2: self.k2,
            k3: self.k3,
            p1: self.p1,
            p2: self.p2,
        }
    }
}

fn default_margin() -> i64 {
    40
}

/// The whole synth TOML as written.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SynthToml {
    /// Seed of the random placement.
    pub seed: u64,
    #[serde(default)]
    pub packing: PackingConfig,
    #[serde(default)]
    pub contact: ContactConfig,
    pub isotropic: IsotropicConfig,
    pub biaxial: Option<BiaxialConfig>,
    pub oedometric: Option<OedometricConfig>,
    #[serde(default)]
    pub snapshots: SnapshotConfig,
    pub camera: CameraConfig,
    /// The pictures, one per snapshot in `images/`; without this table none are rendered.
    pub render: Option<RenderOptions>,
}

/// A validated synth configuration with its units resolved.
#[derive(Debug, Clone, PartialEq)]
pub struct SynthConfig {
    pub toml: SynthToml,
    /// The isotropic 2D pressure p_2D = k_n / kappa (N/m).
    pub pressure_2d: f64,
}

impl SynthConfig {
    /// Read and validate a synth TOML file.
    pub fn load(path: &Path) -> Result<SynthConfig, ConfigError> {
        let name = path.display().to_string();
        let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Read {
            path: name.clone(),
            source,
        })?;
        SynthConfig::parse(&text, &name)
    }

    /// Parse and validate TOML text; `name` is the file name errors carry.
    pub fn parse(text: &str, name: &str) -> Result<SynthConfig, ConfigError> {
        let toml: SynthToml = toml::from_str(text).map_err(|e| ConfigError::Parse {
            path: name.to_string(),
            message: e.to_string(),
        })?;
        validate(&toml).map_err(|(key, message)| ConfigError::Invalid {
            path: name.to_string(),
            key,
            message,
        })?;
        let pressure_2d = toml.contact.k_n_n_per_m / toml.isotropic.kappa;
        Ok(SynthConfig { toml, pressure_2d })
    }

    /// The disks, class by class: grain ids follow this order. A class with a diameter
    /// deviation draws each rod's diameter (its own random stream, so a class without one
    /// leaves every other draw of the scene as it was).
    pub fn disks(&self) -> Vec<Disk> {
        let p = &self.toml.packing;
        let mut rng = Pcg64::seed_from_u64(self.toml.seed ^ DIAMETER_STREAM);
        let mut disks = Vec::new();
        for c in &p.classes {
            for _ in 0..c.count {
                let scatter = if c.diameter_sd_m > 0.0 {
                    let z: f64 = rng.sample(StandardNormal);
                    z.clamp(-3.0, 3.0) * c.diameter_sd_m
                } else {
                    0.0
                };
                let radius = 0.5 * (c.diameter_m + scatter);
                let mass =
                    p.density_kg_m3 * std::f64::consts::PI * radius * radius * p.rod_length_m;
                disks.push(Disk { radius, mass });
            }
        }
        disks
    }

    pub fn law(&self) -> ContactLaw {
        let c = &self.toml.contact;
        ContactLaw {
            k_n: c.k_n_n_per_m,
            k_t: c.k_t_ratio * c.k_n_n_per_m,
            mu: c.mu,
            mu_wall: c.mu_wall,
            damping_ratio: c.damping_ratio,
        }
    }

    /// A stress in the files' units (Pa, V = area x rod length) from a 2D pressure (N/m).
    pub fn to_pa(&self, pressure_2d: f64) -> f64 {
        pressure_2d / self.toml.packing.rod_length_m
    }

    /// Mean diameter of the grains (m).
    pub fn mean_diameter(&self) -> f64 {
        let d = self.disks();
        d.iter().map(|d| 2.0 * d.radius).sum::<f64>() / d.len() as f64
    }

    /// Strain rate giving inertial number `i` at 2D pressure `p`:
    /// I = rate d_mean sqrt(rho L / p_2D), the 2D form of I = rate d sqrt(rho / P).
    pub fn strain_rate(&self, i: f64, p: f64) -> f64 {
        let rho_2d = self.toml.packing.density_kg_m3 * self.toml.packing.rod_length_m;
        i / (self.mean_diameter() * (rho_2d / p).sqrt())
    }

    /// Inertial number of a strain rate at 2D pressure p (inverse of [`Self::strain_rate`]).
    pub fn inertial_number(&self, rate: f64, p: f64) -> f64 {
        let rho_2d = self.toml.packing.density_kg_m3 * self.toml.packing.rod_length_m;
        rate.abs() * self.mean_diameter() * (rho_2d / p.max(f64::MIN_POSITIVE)).sqrt()
    }
}

type Invalid = (String, String);

fn bad(key: &str, message: String) -> Result<(), Invalid> {
    Err((key.to_string(), message))
}

/// `v` must be finite and in (lo, hi] (or [lo, hi] when `closed`).
fn check(key: &str, v: f64, lo: f64, hi: f64, closed: bool) -> Result<(), Invalid> {
    let ok = v.is_finite() && v <= hi && (v > lo || (closed && v == lo));
    if ok {
        return Ok(());
    }
    let open = if closed { "[" } else { "(" };
    bad(key, format!("must be in {open}{lo}, {hi}], got {v}"))
}

/// Every table's values in their ranges, one table at a time.
fn validate(t: &SynthToml) -> Result<(), Invalid> {
    validate_packing(&t.packing)?;
    validate_contact(&t.contact)?;
    validate_isotropic(&t.isotropic)?;
    validate_loading(t)?;
    validate_snapshots(&t.snapshots)?;
    validate_camera(&t.camera)?;
    validate_render(t.render.as_ref())
}

/// The `[render]` table's own ranges ([`RenderOptions::validate`]), keys named in full.
fn validate_render(render: Option<&RenderOptions>) -> Result<(), Invalid> {
    match render.map(RenderOptions::validate) {
        Some(Err(e)) => bad(&format!("render.{}", e.key), e.message),
        _ => Ok(()),
    }
}

fn validate_packing(p: &PackingConfig) -> Result<(), Invalid> {
    if p.classes.is_empty() {
        return bad("packing.classes", "needs at least one size class".into());
    }
    for (k, c) in p.classes.iter().enumerate() {
        check(
            &format!("packing.classes[{k}].diameter_m"),
            c.diameter_m,
            0.0,
            10.0,
            false,
        )?;
        check(
            &format!("packing.classes[{k}].diameter_sd_m"),
            c.diameter_sd_m,
            0.0,
            0.1 * c.diameter_m,
            true,
        )?;
        if c.count < 1 {
            return bad(
                &format!("packing.classes[{k}].count"),
                format!("must be a positive number of rods, got {}", c.count),
            );
        }
    }
    check("packing.rod_length_m", p.rod_length_m, 0.0, 100.0, false)?;
    check("packing.density_kg_m3", p.density_kg_m3, 0.0, 1e5, false)?;
    check(
        "packing.initial_packing_fraction",
        p.initial_packing_fraction,
        0.0,
        0.6,
        false,
    )?;
    check("packing.aspect_ratio", p.aspect_ratio, 0.05, 20.0, false)
}

fn validate_contact(c: &ContactConfig) -> Result<(), Invalid> {
    check("contact.k_n_n_per_m", c.k_n_n_per_m, 0.0, 1e15, false)?;
    check("contact.k_t_ratio", c.k_t_ratio, 0.0, 10.0, true)?;
    check("contact.mu", c.mu, 0.0, 10.0, true)?;
    check("contact.mu_wall", c.mu_wall, 0.0, 10.0, true)?;
    check("contact.damping_ratio", c.damping_ratio, 0.0, 1.0, true)?;
    check("contact.dt_fraction", c.dt_fraction, 0.0, 0.3, false)?;
    check("contact.skin_fraction", c.skin_fraction, 0.0, 2.0, false)
}

fn validate_isotropic(i: &IsotropicConfig) -> Result<(), Invalid> {
    check("isotropic.kappa", i.kappa, 0.0, 1e9, false)?;
    check(
        "isotropic.inertial_number",
        i.inertial_number,
        0.0,
        1.0,
        false,
    )?;
    check("isotropic.servo_gain", i.servo_gain, 0.0, 0.1, false)?;
    check(
        "isotropic.unbalanced_ratio",
        i.unbalanced_ratio,
        0.0,
        1.0,
        false,
    )?;
    check(
        "isotropic.max_unbalanced_ratio",
        i.max_unbalanced_ratio,
        0.0,
        10.0,
        false,
    )?;
    check(
        "isotropic.stress_tolerance",
        i.stress_tolerance,
        0.0,
        0.5,
        false,
    )
}

/// The loading after the isotropic state: biaxial or oedometric, not both.
fn validate_loading(t: &SynthToml) -> Result<(), Invalid> {
    if t.biaxial.is_some() && t.oedometric.is_some() {
        return bad(
            "biaxial",
            "give [biaxial] or [oedometric], not both (one loading per experiment)".into(),
        );
    }
    if let Some(b) = &t.biaxial {
        check("biaxial.total_strain", b.total_strain, 0.0, 0.5, false)?;
        check(
            "biaxial.inertial_number",
            b.inertial_number,
            0.0,
            1.0,
            false,
        )?;
        check("biaxial.servo_gain", b.servo_gain, 0.0, 0.1, false)?;
    }
    if let Some(o) = &t.oedometric {
        if o.cycles < 1 {
            return bad(
                "oedometric.cycles",
                format!("must be >= 1, got {}", o.cycles),
            );
        }
        let p_iso = t.contact.k_n_n_per_m / t.isotropic.kappa;
        let unload = o.unload_pressure_n_per_m.unwrap_or(p_iso);
        check(
            "oedometric.unload_pressure_n_per_m",
            unload,
            0.0,
            1e12,
            false,
        )?;
        check(
            "oedometric.peak_pressure_n_per_m",
            o.peak_pressure_n_per_m,
            unload,
            1e12,
            false,
        )?;
        check(
            "oedometric.inertial_number",
            o.inertial_number,
            0.0,
            1.0,
            false,
        )?;
    }
    Ok(())
}

fn validate_snapshots(s: &SnapshotConfig) -> Result<(), Invalid> {
    check(
        "snapshots.strain_increment",
        s.strain_increment,
        0.0,
        0.5,
        false,
    )?;
    if s.every < 1 {
        return bad("snapshots.every", format!("must be >= 1, got {}", s.every));
    }
    Ok(())
}

fn validate_camera(cam: &CameraConfig) -> Result<(), Invalid> {
    match (cam.pixel_size_m, cam.width_px) {
        (Some(s), None) => check("camera.pixel_size_m", s, 0.0, 1.0, false)?,
        (None, Some(w)) if !(16..=200_000).contains(&w) => {
            return bad("camera.width_px", format!("must be 16..=200000, got {w}"));
        }
        (None, Some(_)) => {}
        _ => {
            return bad(
                "camera",
                "give exactly one of pixel_size_m and width_px".into(),
            );
        }
    }
    if !(0..=100_000).contains(&cam.margin_px) {
        return bad(
            "camera.margin_px",
            format!("must be 0..=100000, got {}", cam.margin_px),
        );
    }
    if let Some(lens) = &cam.lens {
        // any picture size will do for the values' own checks
        if let Err(err) = lens.on_picture((1000.0, 1000.0)).validate() {
            return bad(&format!("camera.lens.{}", err.key), err.message);
        }
    }
    Ok(())
}
