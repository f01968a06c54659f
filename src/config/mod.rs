//! The campaign TOML: raw serde structs (`deny_unknown_fields`) -> a validated [`Campaign`].
//!
//! A campaign lists experiments (`[[experiment]]`) that share `[defaults]`; any key of
//! `[defaults]` can be overridden per experiment, section keys one by one (an experiment's
//! `[experiment.tracking] pattern_ratio = 0.7` keeps the other tracking defaults). Raw values
//! keep their place in the file ([`toml::Spanned`]), so every error, unknown key or bad value,
//! quotes the key and the line. Resolution fills the defaults we can guess, checks ranges and
//! turns units into SI (a contact gap threshold in pixels becomes metres through the pixel
//! size). Relative paths in the file are relative to the file's folder; the output folder
//! defaults to `out` in the current directory.
//!
//! The resolved [`Experiment`] serialises back to the same schema ([`Campaign::resolved_toml`]),
//! so the configuration written beside the results re-reads to exactly the same settings.
//!
//! This file holds the validated settings and [`Campaign`]; the file's raw schema and the
//! layering of overrides are in `raw`, and the resolution of one into the other in `resolve`.

mod raw;
mod resolve;

pub use crate::contacts::GapThreshold;
pub use crate::contacts::walls::WallPlacement;
pub use crate::forces::cem::NormalLaw;
use raw::RawCampaign;
use resolve::{Ctx, absolute, normalize};
use serde::{Deserialize, Serialize};
use std::ops::Range;
use std::path::{Path, PathBuf};

/// A campaign file that cannot be used; each names the file, the line and the key.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    #[error("{}: cannot read the campaign file ({source}); check the path", path.display())]
    Read {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("{}: {location}{message}", path.display())]
    Invalid {
        path: PathBuf,
        /// `line N: `<the line's text>`: ` or empty when the problem has no single place.
        location: String,
        message: String,
    },
}

/// The two force-inference methods of the paper.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Method {
    /// Contact elasticity (forces from measured relative displacements).
    Cem,
    /// Non-smooth contact dynamics (forces from the geometry and the machine's loads).
    Cdm,
}

/// Where an experiment's pipeline starts.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Input {
    /// From the pictures in `images/`: detection, tracking, then forces.
    Pictures,
    /// From kinematics already measured: a `grains.csv` in our columns.
    GrainsCsv(PathBuf),
    /// From kinematics already measured by TRACKER: a folder of `dic_out_N.txt` files.
    DicOut(PathBuf),
}

/// The range of states (picture indices, 0-based, both ends included) an experiment runs on.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct States {
    pub first: usize,
    /// `None`: up to the last picture.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub last: Option<usize>,
}

impl States {
    /// The state indices of a sequence of `n` pictures that this range selects.
    pub fn select(&self, n: usize) -> Range<usize> {
        let end = self.last.map_or(n, |l| (l + 1).min(n));
        self.first.min(end)..end
    }
}

/// Grain detection on the first picture.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Detection {
    /// Binarisation threshold as a fraction of full scale; `None` = Otsu on the full depth.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub fixed_threshold: Option<f64>,
    /// Smallest grain radius kept (px).
    pub min_radius_px: f64,
    /// Known rod diameters (m) to snap radii to; empty = keep the measured radii.
    pub diameter_classes_m: Vec<f64>,
    /// Pictures (spread over the sequence, the first included) in which every tracked grain's
    /// rim is fitted again, to average its detection (`detect::average`); 1 = the first
    /// picture's detection only.
    pub average_pictures: usize,
    /// Even out uneven lighting before the threshold (`detect::flat`).
    pub flat_field: bool,
}

impl Detection {
    /// The detector's options for pictures of this pixel size (m/px).
    pub fn options(&self, pixel_size_m: f64) -> crate::detect::DetectOptions {
        crate::detect::DetectOptions {
            threshold: self.fixed_threshold,
            flat_field: self.flat_field,
            min_radius_px: self.min_radius_px,
            diameter_classes_px: self
                .diameter_classes_m
                .iter()
                .map(|d| d / pixel_size_m)
                .collect(),
            ..crate::detect::DetectOptions::default()
        }
    }
}

/// Which picture a grain's correlation pattern is taken from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PatternReference {
    Previous,
    First,
}

/// Particle image tracking between consecutive pictures (the tracker's parameters, one to
/// one).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Tracking {
    /// Pattern radius as a fraction of the grain radius (paper: 0.8).
    pub pattern_ratio: f64,
    /// Width of the pattern's edge taper, as a fraction of the pattern radius.
    pub taper: f64,
    /// Half-width (px) of the pixel-level search window about the predicted position.
    pub search_px: usize,
    /// Half-width (px) of the rescue search window.
    pub rescue_px: usize,
    /// ZNCC below which a grain is searched again (rescue).
    pub rescue_below: f64,
    /// ZNCC below which a grain is `lost` after the rescue.
    pub lost_below: f64,
    /// Smallest fraction of the pattern that must stay inside the picture.
    pub min_visible: f64,
    /// Sub-pixel refinement stops below this step (px, and px at the pattern's rim).
    pub tolerance_px: f64,
    pub max_iterations: usize,
    pub reference: PatternReference,
}

impl Tracking {
    /// The tracker's parameters; `progress` says whether it may draw its own bar.
    pub fn params(&self, progress: bool) -> crate::track::TrackParams {
        crate::track::TrackParams {
            pattern_ratio: self.pattern_ratio,
            taper: self.taper,
            search_px: self.search_px,
            rescue_px: self.rescue_px,
            rescue_below: self.rescue_below,
            lost_below: self.lost_below,
            min_visible: self.min_visible,
            tolerance_px: self.tolerance_px,
            max_iterations: self.max_iterations,
            reference: match self.reference {
                PatternReference::Previous => crate::track::Reference::Previous,
                PatternReference::First => crate::track::Reference::First,
            },
            progress,
            ..crate::track::TrackParams::default()
        }
    }
}

/// The experiment's `camera_roll_deg`: the turn (degrees, counter-clockwise positive) by
/// which the pictures show the machine's axes, or `"auto"`: measured on the first picture,
/// where the walls its grains show run askew of machine.csv's all the same way
/// ([`crate::contacts::walls::WallCheck::shared_turn_rad`]).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
#[serde(untagged)]
pub enum CameraRoll {
    Degrees(f64),
    Measured(Auto),
}

impl<'de> Deserialize<'de> for CameraRoll {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        struct Roll;
        impl serde::de::Visitor<'_> for Roll {
            type Value = CameraRoll;
            fn expecting(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
                f.write_str("a turn in degrees (a number), or \"auto\" to measure it")
            }
            fn visit_f64<E: serde::de::Error>(self, v: f64) -> Result<CameraRoll, E> {
                Ok(CameraRoll::Degrees(v))
            }
            fn visit_i64<E: serde::de::Error>(self, v: i64) -> Result<CameraRoll, E> {
                Ok(CameraRoll::Degrees(v as f64))
            }
            fn visit_str<E: serde::de::Error>(self, v: &str) -> Result<CameraRoll, E> {
                match v {
                    "auto" => Ok(CameraRoll::Measured(Auto::Auto)),
                    _ => Err(E::invalid_value(serde::de::Unexpected::Str(v), &self)),
                }
            }
        }
        d.deserialize_any(Roll)
    }
}

/// The word `"auto"`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Auto {
    Auto,
}

impl Default for CameraRoll {
    fn default() -> Self {
        CameraRoll::Degrees(0.0)
    }
}

impl CameraRoll {
    /// No roll (left out of the written settings).
    fn is_none(&self) -> bool {
        *self == CameraRoll::Degrees(0.0)
    }
}

/// Contact detection.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Contacts {
    /// Resolved to metres when given in pixels (`{ m = ... }`), or a fraction of the mean
    /// radius.
    pub gap_threshold: GapThreshold,
    /// The threshold is widened by this much (px) about each grain whose first-picture
    /// detection `detection.csv` flags (a coarse, cut or sparse rim, or a centre uncertain by
    /// over 0.1 px): such a disk can be a few px off, and a contact missed costs CDM far more
    /// than a spurious one. 0 turns it off; runs on a grain table have no flags.
    pub flagged_margin_px: f64,
    /// Place each lost grain where the rigid motion of its neighbours takes its last seen
    /// position (status `placed`, the threshold widened about it by `flagged_margin_px`), so
    /// that it leaves no hole in the network; false leaves lost grains out.
    pub place_lost: bool,
}

/// Contact elasticity method.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Cem {
    pub normal: NormalLaw,
    /// Use every k-th state (the paper's strain window, Fig. 2).
    pub strain_window: usize,
}

/// Order of the Gauss-Seidel sweep over contacts.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SweepOrder {
    /// Grains by increasing x; with `threads` > 1, strips of contacts swept in parallel.
    Ordered,
    /// A fresh random permutation every sweep, from `seed`.
    Random,
}

/// Mass of each wall body in CDM.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case", deny_unknown_fields)]
pub enum WallMass {
    /// This multiple of the total mass of the grains touching that wall.
    TouchingGrains(f64),
    /// This mass (kg) for every wall.
    Kg(f64),
}

/// The gap uncertainty of grainforce's detection on rendered pictures (px): centre RMS 0.056 px
/// and radius RMS 0.03 px give sqrt(0.056^2 + 2 x 0.03^2) along a contact normal.
pub const DEFAULT_GAP_SIGMA_PX: f64 = 0.07;

/// `contacts.gap_threshold` when the TOML gives none: 2 % of the mean radius (report section
/// 4's threshold study: better than 1 % on the rendered 1852-grain pictures).
pub const DEFAULT_GAP_THRESHOLD: GapThreshold = GapThreshold::RadiusFraction(0.02);

/// `contacts.flagged_margin_px` when the TOML gives none: on the report's 1852-grain pictures
/// stored as JPEG 90 and 80 it finds every contact the flagged grains' errors (up to 3.7 px)
/// hid, for 5-4 % more spurious contacts (docs/STAGES.md).
pub const DEFAULT_FLAGGED_MARGIN_PX: f64 = 3.0;

/// Start of the CDM solution (default: overlaps).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum WarmStart {
    /// All forces zero (the paper).
    Zero,
    /// The state's CEM forces (the paper's suggestion); zero where CEM was not run.
    Cem,
    /// The linear elastic network on the detected contacts (geometry and wall loads only).
    Elastic,
    /// The static admissible forces of least complementary energy
    /// ([`crate::forces::cdm::compatible`]).
    Compatible,
    /// The admissible forces closest to k_n x the measured overlaps, shrunk toward the
    /// compatible forces as far as the gaps are noisy (`gap_sigma_px`;
    /// [`crate::forces::cdm::overlaps`]).
    Overlaps,
}

/// Non-smooth contact dynamics solver. A state is converged when all three tolerances hold.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Cdm {
    /// Relative quadratic change of impulses over one sweep.
    pub impulse_tolerance: f64,
    /// Mean per-grain equilibrium residual |F_i| / <f_n>.
    pub equilibrium_tolerance: f64,
    /// Relative error of the wall loads and Weber stress against the machine's.
    pub load_tolerance: f64,
    pub max_sweeps: usize,
    /// Sweeps between evaluations of the equilibrium and load criteria.
    pub check_every: usize,
    /// Sweeps per time step; `None` = a step ends only on the impulse criterion.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub sweeps_per_step: Option<usize>,
    pub order: SweepOrder,
    /// Threads of an ordered sweep.
    pub threads: usize,
    /// Seed of a random sweep order (and of the uncertainty runs).
    pub seed: u64,
    /// Over-relaxation factor of the local updates (1 = plain Gauss-Seidel).
    pub relaxation: f64,
    /// Theta of the Moreau-Jean scheme, in [0.5, 1].
    pub theta: f64,
    /// Flow rule of the local law while iterating (same static solutions either way).
    pub flow: crate::forces::cdm::FlowRule,
    pub wall_mass: WallMass,
    pub warm_start: WarmStart,
    /// Standard deviation of the measured contact gaps (px). The overlap start shrinks the
    /// measured overlaps toward the compatible forces by how much of them this noise explains
    /// (`forces::cdm::overlaps`); the compatible start softens a detected contact whose gap is
    /// positive by the probability that it is closed (`forces::cdm::compatible`). Default
    /// [`DEFAULT_GAP_SIGMA_PX`]; 0 in the TOML gives None: the gaps are taken as exact (the
    /// overlaps fully trusted, every detected contact counting fully).
    pub gap_sigma_px: Option<f64>,
    /// Standard deviation of a detected radius (px), the part of `gap_sigma_px` that radius
    /// errors take (each centre coordinate takes the rest: sqrt(gap^2 / 2 - radius^2)). None:
    /// shared evenly, centres and radii both off by gap / 2. Centre errors move a grain as a
    /// whole, which the overlap start's network mostly absorbs; radius errors it cannot, so
    /// the split sets how far the overlaps are trusted.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub radius_sigma_px: Option<f64>,
    /// Extra solutions per state on geometry re-drawn within `gap_sigma_px`, for the
    /// force-uncertainty estimate (0 = none; `pipeline::uncertainty`).
    pub uncertainty_runs: usize,
    /// An unconverged solve that leaves a grain further than this from equilibrium
    /// (|F_i| / <f_n>) holds every grain further than a tenth of it in place and solves the
    /// state again (`forces::cdm`, module doc); None (0 in the TOML) never holds.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub hold_unbalanced: Option<f64>,
    /// Walls held in place, for walls the machine measures no stress on (ascending, at most
    /// three): CDM does not load them, they take what their contacts push them with, and the
    /// stress on them is an output (the CDM Weber stress). Where both walls of an axis are
    /// fixed, machine.csv's stress on that axis is not used, by CDM or by the k_n calibration.
    pub fixed_walls: Vec<crate::frame::WallSide>,
}

impl Cdm {
    /// The measurement error of centres and radii in metres, at `pixel_size_m` (zero when
    /// the gaps are taken as exact).
    pub fn geometry_noise(&self, pixel_size_m: f64) -> crate::forces::cdm::overlaps::GeometryNoise {
        use crate::forces::cdm::overlaps::GeometryNoise;
        let Some(gap) = self.gap_sigma_px.map(|px| px * pixel_size_m) else {
            return GeometryNoise::default();
        };
        self.radius_sigma_px
            .and_then(|px| GeometryNoise::split(gap, px * pixel_size_m))
            .unwrap_or_else(|| GeometryNoise::even(gap))
    }

    /// Whether each wall (`WallSide as usize`) is held fixed.
    pub fn fixed(&self) -> [bool; 4] {
        crate::frame::WallSide::ALL.map(|w| self.fixed_walls.contains(&w))
    }

    /// The solver's options.
    pub fn options(&self) -> crate::forces::cdm::CdmOptions {
        use crate::forces::cdm as solver;
        solver::CdmOptions {
            order: match self.order {
                SweepOrder::Ordered => solver::SweepOrder::Ordered {
                    threads: self.threads,
                },
                SweepOrder::Random => solver::SweepOrder::Random { seed: self.seed },
            },
            relaxation: self.relaxation,
            theta: self.theta,
            flow: self.flow,
            sweeps_per_step: self.sweeps_per_step.unwrap_or(usize::MAX),
            max_sweeps: self.max_sweeps,
            check_every: self.check_every,
            wall_mass: match self.wall_mass {
                WallMass::TouchingGrains(x) => solver::WallMass::TouchingGrains(x),
                WallMass::Kg(kg) => solver::WallMass::Kilograms(kg),
            },
            stop: solver::StopCriteria {
                impulse: self.impulse_tolerance,
                equilibrium: self.equilibrium_tolerance,
                load: self.load_tolerance,
            },
            hold_unbalanced: self.hold_unbalanced,
            ..solver::CdmOptions::default()
        }
    }
}

/// Which measured pressure k_n is scaled to.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Calibration {
    /// Keep `kn_guess_n_m`.
    None,
    /// The peak of the first loading cycle.
    FirstCyclePeak,
    /// Least squares over all states.
    LeastSquares,
    /// A given state.
    State(usize),
}

/// What the pictures background is in force-chain maps.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Background {
    White,
    Picture,
}

/// Plots and the index page.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Report {
    /// States with a force-chain map and a displacement field; `None` = the first and last.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub map_states: Option<Vec<usize>>,
    pub background: Background,
}

impl Report {
    /// The states that get a force-chain map and a field, among the states `run` of a run.
    pub fn map_states_in(&self, run: Range<usize>) -> Vec<usize> {
        match &self.map_states {
            Some(list) => list.iter().copied().filter(|s| run.contains(s)).collect(),
            None if run.is_empty() => Vec::new(),
            None if run.len() == 1 => vec![run.start],
            None => vec![run.start, run.end - 1],
        }
    }
}

/// One experiment, every setting resolved (SI units, absolute paths).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Experiment {
    pub name: String,
    /// The folder holding `images/` and `machine.csv`.
    pub folder: PathBuf,
    pub input: Input,
    pub pixel_size_m: f64,
    /// The camera's calibrated lens distortion (OpenCV's model), if given.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub lens: Option<crate::frame::Lens>,
    /// Where the walls are: machine.csv's, checked against the grains nearest them, or moved
    /// against those grains before detection and contacts ([`crate::contacts::walls`]).
    #[serde(default)]
    pub walls: WallPlacement,
    /// The turn by which the pictures show the machine's axes: a camera rolled against the
    /// machine (run.log's wall check measures it), given or measured on the first picture.
    /// Positions are turned back about the picture's centre; none by default.
    #[serde(default, skip_serializing_if = "CameraRoll::is_none")]
    pub camera_roll_deg: CameraRoll,
    /// `perspective = "auto"`: the projective map that squares the walls the first picture's
    /// grains show with machine.csv's (a camera tilted against the plane of the grains, or
    /// rolled) is measured and undone; none by default.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub perspective: Option<Auto>,
    /// The map measured with `perspective = "auto"`, once the first picture gave it.
    #[serde(skip)]
    pub measured_perspective: Option<crate::frame::Perspective>,
    pub rod_length_m: f64,
    pub density_kg_m3: f64,
    /// Grain-grain friction coefficient.
    pub friction: f64,
    pub wall_friction: f64,
    pub kn_guess_n_m: f64,
    /// k_t = kt_ratio x k_n.
    pub kt_ratio: f64,
    pub methods: Vec<Method>,
    pub states: States,
    pub detection: Detection,
    pub tracking: Tracking,
    pub contacts: Contacts,
    pub cem: Cem,
    pub cdm: Cdm,
    pub calibration: Calibration,
    pub report: Report,
}

impl Experiment {
    /// The pixel frame of this experiment's pictures, (`width_px`, `height_px`), through its
    /// lens and its camera's roll (about the picture's centre).
    pub fn pixel_frame(&self, (width_px, height_px): (usize, usize)) -> crate::frame::PixelFrame {
        let centre = [0.5 * width_px as f64, 0.5 * height_px as f64];
        crate::frame::PixelFrame {
            pixel_size_m: self.pixel_size_m,
            height_px: height_px as f64,
            lens: self.lens,
            roll: (self.roll_deg() != 0.0).then(|| crate::frame::Roll {
                angle_rad: self.roll_deg().to_radians(),
                centre_px: self.lens.map_or(centre, |l| l.undistort(centre)),
            }),
            perspective: self.measured_perspective,
        }
    }

    /// The camera's roll (deg) its frame turns back: the given one; 0 until a measured one is
    /// known ([`Experiment::with_roll_deg`]).
    pub fn roll_deg(&self) -> f64 {
        match self.camera_roll_deg {
            CameraRoll::Degrees(d) => d,
            CameraRoll::Measured(_) => 0.0,
        }
    }

    /// This experiment with its camera's roll known: `degrees` (the measured one, once the
    /// first picture gave it).
    pub fn with_roll_deg(&self, degrees: f64) -> Experiment {
        Experiment {
            camera_roll_deg: CameraRoll::Degrees(degrees),
            ..self.clone()
        }
    }

    /// This experiment with the perspective measured on its first picture (None: none).
    pub fn with_perspective(&self, map: Option<crate::frame::Perspective>) -> Experiment {
        Experiment {
            measured_perspective: map,
            ..self.clone()
        }
    }

    /// Detection's options for this experiment's pictures (its pixel size and lens).
    pub fn detect_options(&self) -> crate::detect::DetectOptions {
        crate::detect::DetectOptions {
            lens: self.lens,
            ..self.detection.options(self.pixel_size_m)
        }
    }

    pub fn runs(&self, m: Method) -> bool {
        self.methods.contains(&m)
    }

    /// CEM's contact law with normal stiffness `k_n` (the guess, or the calibrated value).
    pub fn cem_params(&self, k_n: f64) -> crate::forces::cem::CemParams {
        crate::forces::cem::CemParams {
            k_n,
            k_t: self.kt_ratio * k_n,
            mu: self.friction,
            mu_wall: self.wall_friction,
            normal: self.cem.normal,
            window: self.cem.strain_window,
        }
    }
}

impl Calibration {
    /// The calibration's target pressure; `None` keeps the guessed k_n.
    pub fn target(&self) -> Option<crate::forces::calibrate::CalibrationTarget> {
        use crate::forces::calibrate::CalibrationTarget as T;
        match *self {
            Calibration::None => None,
            Calibration::FirstCyclePeak => Some(T::FirstCyclePeak),
            Calibration::LeastSquares => Some(T::LeastSquares),
            Calibration::State(s) => Some(T::State(s)),
        }
    }
}

/// A validated campaign.
#[derive(Debug, Clone, PartialEq)]
pub struct Campaign {
    /// The file it was read from.
    pub source: PathBuf,
    /// Results go to `out/<experiment name>/`.
    pub out: PathBuf,
    /// At most this many pictures decoded at once (80-Mpixel pictures are large).
    pub max_pictures_in_flight: usize,
    pub experiments: Vec<Experiment>,
}

/// The `[campaign]` table, as written back.
#[derive(Serialize)]
struct CampaignTable<'a> {
    out: &'a Path,
    max_pictures_in_flight: usize,
}

#[derive(Serialize)]
struct Resolved<'a> {
    campaign: CampaignTable<'a>,
    experiment: [&'a Experiment; 1],
}

impl Campaign {
    /// Read and validate a campaign file.
    pub fn load(path: &Path) -> Result<Campaign, ConfigError> {
        let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Read {
            path: path.to_path_buf(),
            source,
        })?;
        Campaign::parse(&text, path)
    }

    /// Validate a campaign's text; `path` names it in errors and anchors relative paths.
    pub fn parse(text: &str, path: &Path) -> Result<Campaign, ConfigError> {
        let ctx = Ctx { path, text };
        let raw: RawCampaign = toml::from_str(text)
            .map_err(|e| ctx.error(e.span(), e.message().trim_end().to_string()))?;
        let dir = path.parent().filter(|d| !d.as_os_str().is_empty());
        let base = normalize(&absolute(dir.unwrap_or(Path::new("."))));
        ctx.resolve(raw, &base)
    }

    /// Send the results to `out` instead (the command line's `--out`).
    pub fn with_out(mut self, out: &Path) -> Campaign {
        self.out = normalize(&absolute(out));
        self
    }

    /// The results folder of an experiment.
    pub fn experiment_dir(&self, e: &Experiment) -> PathBuf {
        self.out.join(&e.name)
    }

    /// The settings detection and tracking read, as TOML: their finished states depend on
    /// these (and the pictures) alone, so a change of any other setting keeps them on resume.
    pub fn kinematics_toml(e: &Experiment) -> String {
        fn is_machine(w: &WallPlacement) -> bool {
            *w == WallPlacement::Machine
        }
        #[derive(Serialize)]
        struct Kinematics<'a> {
            folder: &'a Path,
            input: &'a Input,
            pixel_size_m: f64,
            #[serde(skip_serializing_if = "Option::is_none")]
            lens: Option<crate::frame::Lens>,
            #[serde(skip_serializing_if = "is_machine")]
            walls: WallPlacement,
            #[serde(skip_serializing_if = "CameraRoll::is_none")]
            camera_roll_deg: CameraRoll,
            #[serde(skip_serializing_if = "Option::is_none")]
            perspective: Option<Auto>,
            states: &'a States,
            detection: &'a Detection,
            tracking: &'a Tracking,
        }
        toml::to_string(&Kinematics {
            folder: &e.folder,
            input: &e.input,
            pixel_size_m: e.pixel_size_m,
            lens: e.lens,
            walls: e.walls,
            camera_roll_deg: e.camera_roll_deg,
            perspective: e.perspective,
            states: &e.states,
            detection: &e.detection,
            tracking: &e.tracking,
        })
        .expect("resolved settings are plain TOML values")
    }

    /// The resolved configuration of one experiment as a campaign file of its own, to be
    /// written beside its results; reading it back gives the same experiment.
    pub fn resolved_toml(&self, e: &Experiment) -> String {
        let doc = Resolved {
            campaign: CampaignTable {
                out: &self.out,
                max_pictures_in_flight: self.max_pictures_in_flight,
            },
            experiment: [e],
        };
        let body = toml::to_string(&doc).expect("resolved settings are plain TOML values");
        format!(
            "# Resolved configuration of experiment `{}`, read from {}.\n\
             # Every default filled in; `grainforce run` accepts this file as it is.\n\n{body}",
            e.name,
            self.source.display()
        )
    }
}

#[cfg(test)]
mod tests {
    use super::resolve::{line_of, normalize};
    use super::*;

    const BASE: &str = r#"
[defaults]
pixel_size_m = 1e-4
kn_guess_n_m = 5e7

[defaults.tracking]
pattern_ratio = 0.75
rescue_below = 0.85

[[experiment]]
name = "a"
folder = "data/a"

[[experiment]]
name = "b"
folder = "/abs/b"
friction = 0.3
contacts = { gap_threshold = { px = 2.0 } }

[experiment.tracking]
pattern_ratio = 0.6
"#;

    fn parse(text: &str) -> Result<Campaign, String> {
        Campaign::parse(text, Path::new("/campaigns/c.toml")).map_err(|e| e.to_string())
    }

    #[test]
    fn experiments_layer_over_defaults_key_by_key() {
        let c = parse(BASE).unwrap();
        let [a, b] = &c.experiments[..] else {
            panic!("two experiments")
        };
        assert_eq!(a.folder, Path::new("/campaigns/data/a"));
        assert_eq!(b.folder, Path::new("/abs/b"));
        assert_eq!((a.friction, b.friction), (0.5, 0.3));
        assert_eq!(a.tracking.pattern_ratio, 0.75);
        assert_eq!(b.tracking.pattern_ratio, 0.6);
        // A key b does not override keeps the defaults' value, not the built-in one.
        assert_eq!(b.tracking.rescue_below, 0.85);
        assert_eq!(b.tracking.search_px, 12);
        assert_eq!(a.contacts.gap_threshold, GapThreshold::RadiusFraction(0.02));
        // Pixels are resolved to metres through the pixel size.
        let GapThreshold::M(m) = b.contacts.gap_threshold else {
            panic!("px resolves to metres")
        };
        assert!((m - 2e-4).abs() < 1e-18);
        assert_eq!(a.methods, vec![Method::Cem, Method::Cdm]);
        assert!(c.out.is_absolute() && c.out.ends_with("out"));
        assert_eq!(c.experiment_dir(b), c.out.join("b"));
    }

    #[test]
    fn the_flagged_grains_margin_defaults_to_3_px_and_must_be_a_length() {
        let c = parse(BASE).unwrap();
        let [a, b] = &c.experiments[..] else {
            panic!("two experiments")
        };
        assert_eq!(a.contacts.flagged_margin_px, DEFAULT_FLAGGED_MARGIN_PX);
        // b's inline table sets the threshold only: the margin keeps its default
        assert_eq!(b.contacts.flagged_margin_px, 3.0);
        let off = format!("{BASE}\n[defaults.contacts]\nflagged_margin_px = 0.0\n");
        assert_eq!(
            parse(&off).unwrap().experiments[0]
                .contacts
                .flagged_margin_px,
            0.0
        );
        for bad in ["-1.0", "nan", "\"wide\""] {
            let text = format!(
                "{BASE}\n[[experiment]]\nname = \"c\"\nfolder = \"c\"\n\
                 contacts = {{ flagged_margin_px = {bad} }}\n"
            );
            let err = parse(&text).unwrap_err();
            assert!(err.contains("flagged_margin_px"), "{bad}: {err}");
        }
    }

    #[test]
    fn lost_grains_are_placed_unless_told_not_to() {
        let c = parse(BASE).unwrap();
        assert!(c.experiments.iter().all(|e| e.contacts.place_lost));
        let off = format!("{BASE}\n[defaults.contacts]\nplace_lost = false\n");
        assert!(!parse(&off).unwrap().experiments[0].contacts.place_lost);
        let bad = format!("{BASE}\n[defaults.contacts]\nplace_lost = 1\n");
        assert!(parse(&bad).unwrap_err().contains("place_lost"));
    }

    #[test]
    fn the_cdm_start_defaults_to_overlaps_and_its_gap_uncertainty_can_be_turned_off() {
        let c = parse(BASE).unwrap();
        let a = &c.experiments[0].cdm;
        assert_eq!(a.warm_start, WarmStart::Overlaps);
        assert_eq!(a.gap_sigma_px, Some(DEFAULT_GAP_SIGMA_PX));
        let off = format!("{BASE}\n[experiment.cdm]\nwarm_start = \"zero\"\ngap_sigma_px = 0.0\n");
        let b = &parse(&off).unwrap().experiments[1].cdm;
        assert_eq!((b.warm_start, b.gap_sigma_px), (WarmStart::Zero, None));
        let bad = format!("{BASE}\n[experiment.cdm]\ngap_sigma_px = -1.0\n");
        assert!(parse(&bad).unwrap_err().contains("cdm.gap_sigma_px"));
        assert_eq!(a.hold_unbalanced, Some(1e-2));
        let never = format!("{BASE}\n[experiment.cdm]\nhold_unbalanced = 0.0\n");
        assert_eq!(
            parse(&never).unwrap().experiments[1].cdm.hold_unbalanced,
            None
        );
        let bad = format!("{BASE}\n[experiment.cdm]\nhold_unbalanced = -1e-3\n");
        assert!(parse(&bad).unwrap_err().contains("cdm.hold_unbalanced"));
        assert_eq!(a.radius_sigma_px, None);
        let split = format!("{BASE}\n[experiment.cdm]\nradius_sigma_px = 0.021\n");
        let d = &parse(&split).unwrap().experiments[1].cdm;
        assert_eq!(d.radius_sigma_px, Some(0.021));
        let noise = d.geometry_noise(1.0);
        assert!((noise.gap_m() - DEFAULT_GAP_SIGMA_PX).abs() < 1e-12 && noise.radius_m == 0.021);
        let too_big = format!("{BASE}\n[experiment.cdm]\nradius_sigma_px = 0.06\n");
        assert!(parse(&too_big).unwrap_err().contains("cdm.radius_sigma_px"));
        let gone = format!("{BASE}\n[experiment.cdm]\nwarm_start = \"history\"\n");
        assert!(parse(&gone).unwrap_err().contains("history"));
    }

    #[test]
    fn fixed_walls_are_read_sorted_and_never_all_four() {
        use crate::frame::WallSide;
        assert!(
            parse(BASE).unwrap().experiments[0]
                .cdm
                .fixed_walls
                .is_empty()
        );
        let lateral =
            format!("{BASE}\n[experiment.cdm]\nfixed_walls = [\"right\", \"left\", \"right\"]\n");
        let c = &parse(&lateral).unwrap().experiments[1].cdm;
        assert_eq!(c.fixed_walls, [WallSide::Left, WallSide::Right]);
        assert_eq!(c.fixed(), [true, true, false, false]);
        let all = format!(
            "{BASE}\n[experiment.cdm]\nfixed_walls = [\"left\", \"right\", \"bottom\", \"top\"]\n"
        );
        let err = parse(&all).unwrap_err();
        assert!(
            err.contains("cdm.fixed_walls") && err.contains("every wall"),
            "{err}"
        );
        let unknown = format!("{BASE}\n[experiment.cdm]\nfixed_walls = [\"front\"]\n");
        assert!(parse(&unknown).unwrap_err().contains("front"));
    }

    #[test]
    fn the_cdm_flow_rule_defaults_to_associated_and_names_a_bad_value() {
        use crate::forces::cdm::FlowRule;
        let c = parse(BASE).unwrap();
        assert_eq!(c.experiments[0].cdm.flow, FlowRule::Associated);
        assert_eq!(c.experiments[0].cdm.options().flow, FlowRule::Associated);
        let paper = format!("{BASE}\n[experiment.cdm]\nflow = \"coulomb\"\n");
        let b = &parse(&paper).unwrap().experiments[1].cdm;
        assert_eq!(b.options().flow, FlowRule::Coulomb);
        let bad = format!("{BASE}\n[experiment.cdm]\nflow = \"normal\"\n");
        let err = parse(&bad).unwrap_err();
        assert!(err.contains("normal") && err.contains("line "), "{err}");
    }

    #[test]
    fn unknown_key_names_the_key_and_its_line() {
        let text = BASE.replace("pattern_ratio = 0.6", "pattern_ratoi = 0.6");
        let err = parse(&text).unwrap_err();
        let line = 1 + text
            .lines()
            .position(|l| l.contains("pattern_ratoi"))
            .unwrap();
        assert!(err.contains("pattern_ratoi"), "{err}");
        assert!(err.contains(&format!("line {line}:")), "{err}");
        assert!(err.starts_with("/campaigns/c.toml"), "{err}");
    }

    #[test]
    fn bad_values_quote_key_and_line() {
        let cases = [
            ("friction = 0.3", "friction = -0.3", "`friction` = -0.3"),
            (
                "pattern_ratio = 0.6",
                "pattern_ratio = 1.5",
                "tracking.pattern_ratio",
            ),
            ("{ px = 2.0 }", "{ inch = 2.0 }", "inch"),
            ("friction = 0.3", "friction = \"high\"", "friction"),
            ("friction = 0.3", "methods = [\"cem\", \"cem\"]", "methods"),
            (
                "friction = 0.3",
                "states = { first = 4, last = 2 }",
                "states",
            ),
            ("friction = 0.3", "name = \"../x\"", "name"),
            (
                "pattern_ratio = 0.6",
                "search_px = 0",
                "`tracking.search_px` = 0",
            ),
            (
                "pattern_ratio = 0.6",
                "lost_below = 0.95",
                "tracking.lost_below",
            ),
            (
                "friction = 0.3",
                "cdm = { theta = 0.3 }",
                "`cdm.theta` = 0.3 must be a number in [0.5, 1]",
            ),
            (
                "friction = 0.3",
                "cdm = { wall_mass = { kg = -1.0 } }",
                "cdm.wall_mass",
            ),
            (
                "friction = 0.3",
                "cem = { strain_window = 0 }",
                "cem.strain_window",
            ),
        ];
        for (from, to, want) in cases {
            let text = BASE.replace(from, to);
            let err = parse(&text).unwrap_err();
            let line = 1 + text.lines().position(|l| l.contains(to)).unwrap();
            assert!(err.contains(want), "{to}: {err}");
            assert!(err.contains(&format!("line {line}:")), "{to}: {err}");
        }
    }

    #[test]
    fn walls_placed_against_the_grains_redo_detection_and_a_bad_value_is_named() {
        let head = "[[experiment]]\nname = \"a\"\nfolder = \"x\"\nmethods = [\"cdm\"]\n\
                    pixel_size_m = 1e-4\n";
        let plain = parse(head).unwrap();
        let e = &plain.experiments[0];
        assert_eq!(e.walls, WallPlacement::Machine);
        assert!(!Campaign::kinematics_toml(e).contains("walls"));
        let placed = parse(&format!("[defaults]\nwalls = \"grains\"\n{head}")).unwrap();
        let e = &placed.experiments[0];
        assert_eq!(e.walls, WallPlacement::Grains);
        assert!(Campaign::kinematics_toml(e).contains("walls = \"grains\""));
        let again = Campaign::parse(&placed.resolved_toml(e), Path::new("/c/r.toml")).unwrap();
        assert_eq!(again.experiments[0].walls, WallPlacement::Grains);
        let per_state = parse(&format!("{head}walls = \"grains_per_state\"\n")).unwrap();
        assert_eq!(
            per_state.experiments[0].walls,
            WallPlacement::GrainsPerState
        );
        let err = parse(&format!("{head}walls = \"camera\"\n")).unwrap_err();
        assert!(err.contains("line 6:") && err.contains("walls"), "{err}");
    }

    #[test]
    fn a_camera_roll_turns_the_frame_about_the_picture_centre_and_is_range_checked() {
        let head = "[[experiment]]\nname = \"a\"\nfolder = \"x\"\nmethods = [\"cdm\"]\n\
                    pixel_size_m = 1e-4\n";
        let plain = parse(head).unwrap();
        let e = &plain.experiments[0];
        assert_eq!(e.pixel_frame((800, 600)).roll, None);
        assert!(!Campaign::kinematics_toml(e).contains("camera_roll_deg"));
        let rolled = parse(&format!("{head}camera_roll_deg = -0.3\n")).unwrap();
        let e = &rolled.experiments[0];
        let roll = e.pixel_frame((800, 600)).roll.unwrap();
        assert_eq!(roll.centre_px, [400.0, 300.0]);
        assert!((roll.angle_rad + 0.3f64.to_radians()).abs() < 1e-15);
        assert!(Campaign::kinematics_toml(e).contains("camera_roll_deg = -0.3"));
        let again = Campaign::parse(&rolled.resolved_toml(e), Path::new("/c/r.toml")).unwrap();
        assert_eq!(
            again.experiments[0].camera_roll_deg,
            CameraRoll::Degrees(-0.3)
        );
        let err = parse(&format!("{head}camera_roll_deg = 45.0\n")).unwrap_err();
        assert!(
            err.contains("line 6:") && err.contains("camera_roll_deg") && err.contains("auto"),
            "{err}"
        );
        // measured: no roll until the first picture gives one, and the setting is kept
        let auto = parse(&format!("{head}camera_roll_deg = \"auto\"\n")).unwrap();
        let e = &auto.experiments[0];
        assert_eq!(e.camera_roll_deg, CameraRoll::Measured(Auto::Auto));
        assert_eq!(e.pixel_frame((800, 600)).roll, None);
        assert!(Campaign::kinematics_toml(e).contains("camera_roll_deg = \"auto\""));
        let again = Campaign::parse(&auto.resolved_toml(e), Path::new("/c/r.toml")).unwrap();
        assert_eq!(again.experiments[0].camera_roll_deg, e.camera_roll_deg);
        let measured = e.with_roll_deg(-0.3).pixel_frame((800, 600)).roll.unwrap();
        assert!((measured.angle_rad + 0.3f64.to_radians()).abs() < 1e-15);
        for bad in ["\"yes\"", "true"] {
            let err = parse(&format!("{head}camera_roll_deg = {bad}\n")).unwrap_err();
            assert!(
                err.contains("camera_roll_deg") && err.contains("\"auto\""),
                "{err}"
            );
        }
        // a grains.csv is in metres already: no picture frame to turn
        let table = format!("{head}input = {{ grains_csv = \"g.csv\" }}\n");
        let err = parse(&format!("{table}camera_roll_deg = \"auto\"\n")).unwrap_err();
        assert!(err.contains("grains_csv"), "{err}");
        assert!(parse(&table).is_ok());
    }

    #[test]
    fn a_perspective_is_measured_only_on_pictures_and_holds_the_roll() {
        let head = "[[experiment]]\nname = \"a\"\nfolder = \"x\"\nmethods = [\"cdm\"]\n\
                    pixel_size_m = 1e-4\n";
        let plain = parse(head).unwrap();
        assert_eq!(plain.experiments[0].perspective, None);
        assert!(!Campaign::kinematics_toml(&plain.experiments[0]).contains("perspective"));
        let auto = parse(&format!("{head}perspective = \"auto\"\n")).unwrap();
        let e = &auto.experiments[0];
        assert_eq!(e.perspective, Some(Auto::Auto));
        assert!(Campaign::kinematics_toml(e).contains("perspective = \"auto\""));
        let again = Campaign::parse(&auto.resolved_toml(e), Path::new("/c/r.toml")).unwrap();
        assert_eq!(again.experiments[0], *e);
        // the map measured is the frame's
        let map = crate::frame::Perspective {
            h: [[1.0, 0.0, 1e-3], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]],
        };
        let frame = e.with_perspective(Some(map)).pixel_frame((800, 600));
        assert_eq!(frame.perspective, Some(map));
        let both = format!("{head}perspective = \"auto\"\ncamera_roll_deg = \"auto\"\n");
        let err = parse(&both).unwrap_err();
        assert!(err.contains("measures the camera's roll as well"), "{err}");
        let table = format!("{head}input = {{ grains_csv = \"g.csv\" }}\n");
        let err = parse(&format!("{table}perspective = \"auto\"\n")).unwrap_err();
        assert!(err.contains("grains_csv"), "{err}");
        let err = parse(&format!("{head}perspective = \"on\"\n")).unwrap_err();
        assert!(err.contains("perspective"), "{err}");
    }

    #[test]
    fn a_lens_is_read_checked_and_kept_out_of_the_kinematics_key_when_absent() {
        let head = "[[experiment]]\nname = \"a\"\nfolder = \"x\"\nmethods = [\"cdm\"]\n\
                    pixel_size_m = 1e-4\n";
        let plain = parse(head).unwrap();
        let e = &plain.experiments[0];
        assert_eq!(e.lens, None);
        assert!(!Campaign::kinematics_toml(e).contains("lens"));
        let given = parse(&format!(
            "{head}lens = {{ fx = 900.0, fy = 900.0, cx = 500.0, cy = 400.0, k1 = -0.01 }}\n"
        ))
        .unwrap();
        let e = &given.experiments[0];
        assert_eq!(e.lens.map(|l| (l.k1, l.k2)), Some((-0.01, 0.0)));
        assert_eq!(e.detect_options().lens, e.lens);
        assert!(Campaign::kinematics_toml(e).contains("k1 = -0.01"));
        let err = parse(&format!(
            "{head}lens = {{ fx = 0.0, fy = 900.0, cx = 500.0, cy = 400.0 }}\n"
        ))
        .unwrap_err();
        assert!(err.contains("line 6:") && err.contains("lens.fx"), "{err}");
        let err = parse(&format!(
            "{head}lens = {{ fx = 900.0, fy = 900.0, cx = 5.0 }}\n"
        ))
        .unwrap_err();
        assert!(err.contains("cy"), "{err}");
    }

    #[test]
    fn malformed_toml_gives_the_line() {
        let text = "[defaults]\npixel_size_m = 1e-4\nfriction = = 2\n";
        let err = parse(text).unwrap_err();
        assert!(err.contains("line 3:"), "{err}");
    }

    #[test]
    fn missing_required_keys_and_campaign_level_mistakes() {
        let err = parse("[[experiment]]\nname = \"a\"\nfolder = \"x\"\nmethods = [\"cem\"]\npixel_size_m = 1e-4\n").unwrap_err();
        assert!(
            err.contains("kn_guess_n_m") && err.contains("line "),
            "{err}"
        );
        let cdm_only = parse("[[experiment]]\nname = \"a\"\nfolder = \"x\"\nmethods = [\"cdm\"]\npixel_size_m = 1e-4\n").unwrap();
        assert!(!cdm_only.experiments[0].runs(Method::Cem));
        let err = parse("[[experiment]]\nname = \"a\"\nfolder = \"x\"\nmethods = [\"cdm\"]\n")
            .unwrap_err();
        assert!(err.contains("pixel_size_m"), "{err}");
        let err = parse("[defaults]\npixel_size_m = 1e-4\n").unwrap_err();
        assert!(err.contains("no [[experiment]]"), "{err}");
        let err = parse(&format!(
            "{BASE}\n[[experiment]]\nname = \"a\"\nfolder = \"y\"\n"
        ))
        .unwrap_err();
        assert!(err.contains("two experiments are named `a`"), "{err}");
        let err = parse(&format!("{BASE}\n[campaign]\nmax_pictures_in_flight = 0\n")).unwrap_err();
        assert!(err.contains("max_pictures_in_flight"), "{err}");
        let err = parse(&BASE.replace("[defaults]\n", "[defaults]\nfolder = \"z\"\n")).unwrap_err();
        assert!(
            err.contains("belongs in an [[experiment]]") && err.contains("line 3:"),
            "{err}"
        );
    }

    #[test]
    fn resolved_toml_reads_back_to_the_same_experiment() {
        let text = BASE.replace(
            "friction = 0.3",
            "friction = 0.3\ncalibration = { state = 3 }\ninput = { grains_csv = \"g.csv\" }\n\
             states = { first = 1, last = 4 }\nreport = { map_states = [1, 4], background = \"picture\" }\n\
             detection = { fixed_threshold = 0.4, diameter_classes_m = [0.008, 0.02] }",
        );
        let c = parse(&text).unwrap();
        for e in &c.experiments {
            let written = c.resolved_toml(e);
            let back = Campaign::parse(&written, Path::new("/elsewhere/config.toml")).unwrap();
            assert_eq!(back.experiments, vec![e.clone()], "{written}");
            assert_eq!(back.out, c.out);
            assert_eq!(back.max_pictures_in_flight, c.max_pictures_in_flight);
        }
        assert_eq!(c.experiments[1].calibration, Calibration::State(3));
        assert_eq!(
            c.experiments[1].input,
            Input::GrainsCsv("/campaigns/g.csv".into())
        );
    }

    #[test]
    fn settings_map_onto_the_stages_parameters() {
        let c = parse(BASE).unwrap();
        let e = &c.experiments[1];
        let t = e.tracking.params(false);
        assert_eq!(
            (t.pattern_ratio, t.rescue_below, t.search_px),
            (0.6, 0.85, 12)
        );
        assert!(t.validate().is_ok());
        // The built-in tracking defaults are the tracker's own.
        let d = parse("[[experiment]]\nname = \"a\"\nfolder = \"b\"\nmethods = [\"cdm\"]\npixel_size_m = 1e-4\n").unwrap();
        let defaults = crate::track::TrackParams {
            progress: false,
            ..Default::default()
        };
        assert_eq!(d.experiments[0].tracking.params(false), defaults);
        assert_eq!(
            d.experiments[0].cdm.options(),
            crate::forces::cdm::CdmOptions::default()
        );
        let p = e.cem_params(2e7);
        assert_eq!(
            (p.k_n, p.k_t, p.mu, p.mu_wall, p.window),
            (2e7, 2e7, 0.3, 0.0, 1)
        );
        assert_eq!(Calibration::None.target(), None);
        assert_eq!(
            Calibration::State(4).target(),
            Some(crate::forces::calibrate::CalibrationTarget::State(4))
        );
    }

    #[test]
    fn the_shipped_sample_campaign_is_valid() {
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("config/sample.toml");
        let c = Campaign::load(&path).unwrap();
        assert_eq!(c.experiments.len(), 1);
        let e = &c.experiments[0];
        assert_eq!(e.name, "sample");
        assert!(
            e.folder.ends_with("sample_images"),
            "{}",
            e.folder.display()
        );
        assert_eq!(e.cem.normal, NormalLaw::Overlap);
        let bare = Campaign::parse(
            "[[experiment]]\nname = \"a\"\nfolder = \"b\"\nmethods = [\"cdm\"]\npixel_size_m = 1e-4\n",
            Path::new("bare.toml"),
        )
        .unwrap();
        assert!(bare.experiments[0].folder.is_absolute());
        let err = Campaign::load(Path::new("/no/such/campaign.toml")).unwrap_err();
        assert!(err.to_string().contains("/no/such/campaign.toml"), "{err}");
    }

    #[test]
    fn state_ranges_select_within_the_sequence() {
        let all = States {
            first: 0,
            last: None,
        };
        assert_eq!(all.select(5), 0..5);
        let some = States {
            first: 2,
            last: Some(3),
        };
        assert_eq!(some.select(5), 2..4);
        assert_eq!(some.select(3), 2..3);
        assert_eq!(
            States {
                first: 7,
                last: None
            }
            .select(5),
            5..5
        );
        let mut report = Report {
            map_states: None,
            background: Background::White,
        };
        assert_eq!(report.map_states_in(2..6), vec![2, 5]);
        assert_eq!(report.map_states_in(3..4), vec![3]);
        assert!(report.map_states_in(3..3).is_empty());
        report.map_states = Some(vec![0, 4, 9]);
        assert_eq!(report.map_states_in(2..6), vec![4]);
    }

    #[test]
    fn paths_normalize_lexically() {
        assert_eq!(normalize(Path::new("/a/b/../c/./d")), Path::new("/a/c/d"));
        assert_eq!(line_of("a\nb\nc", 2), 2);
        assert_eq!(line_of("a\nb\nc", 0), 1);
    }
}
