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

pub use crate::contacts::GapThreshold;
pub use crate::forces::cem::NormalLaw;
use serde::{Deserialize, Serialize};
use std::ops::Range;
use std::path::{Component, Path, PathBuf};
use toml::Spanned;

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
}

impl Detection {
    /// The detector's options for pictures of this pixel size (m/px).
    pub fn options(&self, pixel_size_m: f64) -> crate::detect::DetectOptions {
        crate::detect::DetectOptions {
            threshold: self.fixed_threshold,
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

/// Contact detection.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Contacts {
    /// Resolved to metres when given in pixels (`{ m = ... }`), or a fraction of the mean
    /// radius.
    pub gap_threshold: GapThreshold,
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
        #[derive(Serialize)]
        struct Kinematics<'a> {
            folder: &'a Path,
            input: &'a Input,
            pixel_size_m: f64,
            states: &'a States,
            detection: &'a Detection,
            tracking: &'a Tracking,
        }
        toml::to_string(&Kinematics {
            folder: &e.folder,
            input: &e.input,
            pixel_size_m: e.pixel_size_m,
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

// ---------------------------------------------------------------------------------------------
// Raw file schema: every leaf optional and spanned, so defaults and overrides can be layered and
// any value's line quoted.

type S<T> = Option<Spanned<T>>;

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawCampaign {
    campaign: Option<RawCampaignTable>,
    defaults: Option<RawSettings>,
    #[serde(default)]
    experiment: Vec<Spanned<RawSettings>>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawCampaignTable {
    out: S<PathBuf>,
    max_pictures_in_flight: S<usize>,
}

#[derive(Deserialize, Default, Clone)]
#[serde(deny_unknown_fields)]
struct RawSettings {
    name: S<String>,
    folder: S<PathBuf>,
    input: S<Input>,
    pixel_size_m: S<f64>,
    rod_length_m: S<f64>,
    density_kg_m3: S<f64>,
    friction: S<f64>,
    wall_friction: S<f64>,
    kn_guess_n_m: S<f64>,
    kt_ratio: S<f64>,
    methods: S<Vec<Method>>,
    states: S<RawStates>,
    detection: Option<RawDetection>,
    tracking: Option<RawTracking>,
    contacts: Option<RawContacts>,
    cem: Option<RawCem>,
    cdm: Option<RawCdm>,
    calibration: S<Calibration>,
    report: Option<RawReport>,
}

#[derive(Deserialize, Clone, Copy)]
#[serde(deny_unknown_fields)]
struct RawStates {
    first: Option<usize>,
    last: Option<usize>,
}

#[derive(Deserialize, Default, Clone)]
#[serde(deny_unknown_fields)]
struct RawDetection {
    fixed_threshold: S<f64>,
    min_radius_px: S<f64>,
    diameter_classes_m: S<Vec<f64>>,
    average_pictures: S<usize>,
}

#[derive(Deserialize, Default, Clone)]
#[serde(deny_unknown_fields)]
struct RawTracking {
    pattern_ratio: S<f64>,
    taper: S<f64>,
    search_px: S<usize>,
    rescue_px: S<usize>,
    rescue_below: S<f64>,
    lost_below: S<f64>,
    min_visible: S<f64>,
    tolerance_px: S<f64>,
    max_iterations: S<usize>,
    reference: S<PatternReference>,
}

#[derive(Deserialize, Default, Clone)]
#[serde(deny_unknown_fields)]
struct RawContacts {
    gap_threshold: S<GapThreshold>,
}

#[derive(Deserialize, Default, Clone)]
#[serde(deny_unknown_fields)]
struct RawCem {
    normal: S<NormalLaw>,
    strain_window: S<usize>,
}

#[derive(Deserialize, Default, Clone)]
#[serde(deny_unknown_fields)]
struct RawCdm {
    impulse_tolerance: S<f64>,
    equilibrium_tolerance: S<f64>,
    load_tolerance: S<f64>,
    max_sweeps: S<usize>,
    check_every: S<usize>,
    sweeps_per_step: S<usize>,
    order: S<SweepOrder>,
    threads: S<usize>,
    seed: S<u64>,
    relaxation: S<f64>,
    theta: S<f64>,
    flow: S<crate::forces::cdm::FlowRule>,
    wall_mass: S<WallMass>,
    warm_start: S<WarmStart>,
    gap_sigma_px: S<f64>,
    radius_sigma_px: S<f64>,
    uncertainty_runs: S<usize>,
    hold_unbalanced: S<f64>,
}

#[derive(Deserialize, Default, Clone)]
#[serde(deny_unknown_fields)]
struct RawReport {
    map_states: S<Vec<usize>>,
    background: S<Background>,
}

/// Layering of an experiment's settings over the defaults: a key set in `over` wins.
trait Overlay {
    fn overlay(self, over: Self) -> Self;
}

impl<T: Overlay> Overlay for Option<T> {
    fn overlay(self, over: Self) -> Self {
        match (self, over) {
            (Some(a), Some(b)) => Some(a.overlay(b)),
            (a, b) => b.or(a),
        }
    }
}

/// Implements [`Overlay`] for a raw struct: leaves replace, sub-tables layer key by key. The
/// struct literal makes the compiler check that every field is listed.
macro_rules! overlay {
    ($ty:ident { $($leaf:ident),* $(,)? } $(tables { $($sub:ident),* })?) => {
        impl Overlay for $ty {
            fn overlay(self, over: Self) -> Self {
                $ty {
                    $($leaf: over.$leaf.or(self.$leaf),)*
                    $($($sub: self.$sub.overlay(over.$sub),)*)?
                }
            }
        }
    };
}

overlay!(RawSettings {
    name, folder, input, pixel_size_m, rod_length_m, density_kg_m3, friction, wall_friction,
    kn_guess_n_m, kt_ratio, methods, states, calibration
} tables { detection, tracking, contacts, cem, cdm, report });
overlay!(RawDetection {
    fixed_threshold,
    min_radius_px,
    diameter_classes_m,
    average_pictures
});
overlay!(RawTracking {
    pattern_ratio,
    taper,
    search_px,
    rescue_px,
    rescue_below,
    lost_below,
    min_visible,
    tolerance_px,
    max_iterations,
    reference
});
overlay!(RawContacts { gap_threshold });
overlay!(RawCem {
    normal,
    strain_window
});
overlay!(RawCdm {
    impulse_tolerance,
    equilibrium_tolerance,
    load_tolerance,
    max_sweeps,
    check_every,
    sweeps_per_step,
    order,
    threads,
    seed,
    relaxation,
    theta,
    flow,
    wall_mass,
    warm_start,
    gap_sigma_px,
    radius_sigma_px,
    uncertainty_runs,
    hold_unbalanced
});
overlay!(RawReport {
    map_states,
    background
});

// ---------------------------------------------------------------------------------------------
// Resolution: defaults, ranges, units.

/// The file being resolved, for error messages.
struct Ctx<'a> {
    path: &'a Path,
    text: &'a str,
}

/// A numeric range check, with its wording for the error message.
#[derive(Clone, Copy)]
enum Check {
    Positive,
    NonNegative,
    /// 0 < x <= 1.
    Fraction,
    /// 0 <= x < 1.
    Unit,
    /// lo <= x <= hi.
    Between(f64, f64),
}

impl Check {
    fn holds(self, x: f64) -> bool {
        x.is_finite()
            && match self {
                Check::Positive => x > 0.0,
                Check::NonNegative => x >= 0.0,
                Check::Fraction => x > 0.0 && x <= 1.0,
                Check::Unit => (0.0..1.0).contains(&x),
                Check::Between(lo, hi) => (lo..=hi).contains(&x),
            }
    }
    fn wording(self) -> String {
        match self {
            Check::Positive => "a finite number > 0".into(),
            Check::NonNegative => "a finite number >= 0".into(),
            Check::Fraction => "a number in (0, 1]".into(),
            Check::Unit => "a number in [0, 1)".into(),
            Check::Between(lo, hi) => format!("a number in [{lo}, {hi}]"),
        }
    }
}

impl Ctx<'_> {
    fn error(&self, span: Option<Range<usize>>, message: String) -> ConfigError {
        let location = span.map_or_else(String::new, |s| {
            let line = line_of(self.text, s.start);
            let quote = self.text.lines().nth(line - 1).unwrap_or("").trim();
            format!("line {line}: `{quote}`: ")
        });
        ConfigError::Invalid {
            path: self.path.to_path_buf(),
            location,
            message,
        }
    }

    /// `cdm.radius_sigma_px`: at most gap / sqrt 2 (the radius errors alone then make the
    /// whole gap error); ignored when the gaps are exact.
    fn radius_sigma(&self, v: &S<f64>, gap_px: Option<f64>) -> Result<Option<f64>, ConfigError> {
        let Some(v) = v else {
            return Ok(None);
        };
        let limit = gap_px.unwrap_or(0.0) / std::f64::consts::SQRT_2;
        let px = *v.get_ref();
        if gap_px.is_some() && !Check::Between(0.0, limit).holds(px) {
            return Err(self.error(
                Some(v.span()),
                format!(
                    "`cdm.radius_sigma_px` = {px} must be in [0, {limit:.4}]: radius errors alone \
                     cannot scatter a gap by more than `cdm.gap_sigma_px` = {}",
                    gap_px.unwrap_or(0.0)
                ),
            ));
        }
        Ok(gap_px.map(|_| px))
    }

    fn num(&self, v: &S<f64>, key: &str, default: f64, check: Check) -> Result<f64, ConfigError> {
        match v {
            None => Ok(default),
            Some(s) if check.holds(*s.get_ref()) => Ok(*s.get_ref()),
            Some(s) => Err(self.error(
                Some(s.span()),
                format!("`{key}` = {} must be {}", s.get_ref(), check.wording()),
            )),
        }
    }

    fn count(
        &self,
        v: &S<usize>,
        key: &str,
        default: usize,
        min: usize,
    ) -> Result<usize, ConfigError> {
        match v {
            None => Ok(default),
            Some(s) if *s.get_ref() >= min => Ok(*s.get_ref()),
            Some(s) => Err(self.error(
                Some(s.span()),
                format!("`{key}` = {} must be at least {min}", s.get_ref()),
            )),
        }
    }

    fn required(
        &self,
        v: &S<f64>,
        key: &str,
        table: Range<usize>,
        check: Check,
    ) -> Result<f64, ConfigError> {
        if v.is_none() {
            return Err(self.error(
                Some(table),
                format!("`{key}` is missing; set it in this [[experiment]] or in [defaults]"),
            ));
        }
        self.num(v, key, f64::NAN, check)
    }

    fn resolve(&self, raw: RawCampaign, base: &Path) -> Result<Campaign, ConfigError> {
        let table = raw.campaign.unwrap_or(RawCampaignTable {
            out: None,
            max_pictures_in_flight: None,
        });
        let out = table.out.map_or_else(
            || normalize(&absolute(Path::new("out"))),
            |o| normalize(&base.join(o.get_ref())),
        );
        let max_pictures_in_flight = match table.max_pictures_in_flight {
            None => 2,
            Some(m) if *m.get_ref() >= 1 => *m.get_ref(),
            Some(m) => {
                return Err(self.error(
                    Some(m.span()),
                    "`max_pictures_in_flight` must be at least 1".into(),
                ));
            }
        };
        let defaults = raw.defaults.unwrap_or_default();
        for (key, span) in [
            ("name", defaults.name.as_ref().map(Spanned::span)),
            ("folder", defaults.folder.as_ref().map(Spanned::span)),
        ] {
            if let Some(span) = span {
                return Err(self.error(
                    Some(span),
                    format!("`{key}` belongs in an [[experiment]], not in [defaults]"),
                ));
            }
        }
        if raw.experiment.is_empty() {
            return Err(self.error(
                None,
                "no [[experiment]]; add one with `name` and `folder`".into(),
            ));
        }
        let mut experiments = Vec::with_capacity(raw.experiment.len());
        let defaults = Some(defaults);
        for spanned in raw.experiment {
            let span = spanned.span();
            let merged = defaults
                .clone()
                .overlay(Some(spanned.into_inner()))
                .expect("an experiment exists");
            let e = self.experiment(merged, span.clone(), base)?;
            if experiments.iter().any(|x: &Experiment| x.name == e.name) {
                return Err(self.error(
                    Some(span),
                    format!("two experiments are named `{}`; names must differ", e.name),
                ));
            }
            experiments.push(e);
        }
        Ok(Campaign {
            source: normalize(&absolute(self.path)),
            out,
            max_pictures_in_flight,
            experiments,
        })
    }

    fn experiment(
        &self,
        r: RawSettings,
        table: Range<usize>,
        base: &Path,
    ) -> Result<Experiment, ConfigError> {
        let name = self.name(&r.name, table.clone())?;
        let folder = match &r.folder {
            Some(f) => normalize(&base.join(f.get_ref())),
            None => {
                return Err(self.error(
                    Some(table),
                    "`folder` is missing: the experiment folder with images/ and machine.csv"
                        .into(),
                ));
            }
        };
        let input = match r.input.map(Spanned::into_inner) {
            None | Some(Input::Pictures) => Input::Pictures,
            Some(Input::GrainsCsv(p)) => Input::GrainsCsv(normalize(&base.join(p))),
            Some(Input::DicOut(p)) => Input::DicOut(normalize(&base.join(p))),
        };
        let methods = self.methods(&r.methods)?;
        let pixel_size_m = self.required(
            &r.pixel_size_m,
            "pixel_size_m",
            table.clone(),
            Check::Positive,
        )?;
        let kn_guess_n_m = if methods.contains(&Method::Cem) {
            self.required(&r.kn_guess_n_m, "kn_guess_n_m", table, Check::Positive)?
        } else {
            self.num(&r.kn_guess_n_m, "kn_guess_n_m", 0.0, Check::NonNegative)?
        };
        Ok(Experiment {
            name,
            folder,
            input,
            pixel_size_m,
            rod_length_m: self.num(&r.rod_length_m, "rod_length_m", 0.06, Check::Positive)?,
            density_kg_m3: self.num(&r.density_kg_m3, "density_kg_m3", 700.0, Check::Positive)?,
            friction: self.num(&r.friction, "friction", 0.5, Check::NonNegative)?,
            wall_friction: self.num(&r.wall_friction, "wall_friction", 0.0, Check::NonNegative)?,
            kn_guess_n_m,
            kt_ratio: self.num(&r.kt_ratio, "kt_ratio", 1.0, Check::Positive)?,
            methods,
            states: self.states(&r.states)?,
            detection: self.detection(r.detection.unwrap_or_default())?,
            tracking: self.tracking(r.tracking.unwrap_or_default())?,
            contacts: self.contacts(r.contacts.unwrap_or_default(), pixel_size_m)?,
            cem: self.cem(r.cem.unwrap_or_default())?,
            cdm: self.cdm(r.cdm.unwrap_or_default())?,
            calibration: r
                .calibration
                .map_or(Calibration::FirstCyclePeak, Spanned::into_inner),
            report: Report {
                map_states: r
                    .report
                    .as_ref()
                    .and_then(|x| x.map_states.clone())
                    .map(Spanned::into_inner),
                background: r
                    .report
                    .and_then(|x| x.background)
                    .map_or(Background::White, Spanned::into_inner),
            },
        })
    }

    fn name(&self, v: &S<String>, table: Range<usize>) -> Result<String, ConfigError> {
        let Some(n) = v else {
            return Err(self.error(
                Some(table),
                "`name` is missing: it names the results folder out/<name>/".into(),
            ));
        };
        let s = n.get_ref();
        let fine = !s.is_empty()
            && s != "."
            && s != ".."
            && s.chars().all(|c| c.is_alphanumeric() || "-_.".contains(c));
        if fine {
            Ok(s.clone())
        } else {
            Err(self.error(
                Some(n.span()),
                format!("`name` = {s:?} must be a folder name (letters, digits, - _ .)"),
            ))
        }
    }

    fn methods(&self, v: &S<Vec<Method>>) -> Result<Vec<Method>, ConfigError> {
        let Some(m) = v else {
            return Ok(vec![Method::Cem, Method::Cdm]);
        };
        let list = m.get_ref();
        let dup = list.iter().enumerate().any(|(k, x)| list[..k].contains(x));
        if list.is_empty() || dup {
            return Err(self.error(
                Some(m.span()),
                "`methods` must list \"cem\" and/or \"cdm\", each once".into(),
            ));
        }
        Ok(list.clone())
    }

    fn states(&self, v: &S<RawStates>) -> Result<States, ConfigError> {
        let Some(s) = v else {
            return Ok(States {
                first: 0,
                last: None,
            });
        };
        let r = *s.get_ref();
        let first = r.first.unwrap_or(0);
        if r.last.is_some_and(|l| l < first) {
            return Err(self.error(
                Some(s.span()),
                "`states`: `last` must not come before `first`".into(),
            ));
        }
        Ok(States {
            first,
            last: r.last,
        })
    }

    fn detection(&self, r: RawDetection) -> Result<Detection, ConfigError> {
        let fixed_threshold = match &r.fixed_threshold {
            None => None,
            t => Some(self.num(t, "detection.fixed_threshold", 0.0, Check::Unit)?),
        };
        let diameter_classes_m = match &r.diameter_classes_m {
            None => Vec::new(),
            Some(d) if d.get_ref().iter().all(|x| Check::Positive.holds(*x)) => d.get_ref().clone(),
            Some(d) => {
                return Err(self.error(
                    Some(d.span()),
                    "`detection.diameter_classes_m` must hold diameters > 0 (m)".into(),
                ));
            }
        };
        Ok(Detection {
            fixed_threshold,
            min_radius_px: self.num(
                &r.min_radius_px,
                "detection.min_radius_px",
                10.0,
                Check::Positive,
            )?,
            diameter_classes_m,
            average_pictures: self.count(
                &r.average_pictures,
                "detection.average_pictures",
                1,
                1,
            )?,
        })
    }

    fn tracking(&self, r: RawTracking) -> Result<Tracking, ConfigError> {
        let t = Tracking {
            pattern_ratio: self.num(
                &r.pattern_ratio,
                "tracking.pattern_ratio",
                0.8,
                Check::Between(0.2, 1.0),
            )?,
            taper: self.num(&r.taper, "tracking.taper", 0.1, Check::Between(0.0, 0.49))?,
            search_px: self.count(&r.search_px, "tracking.search_px", 12, 1)?,
            rescue_px: self.count(&r.rescue_px, "tracking.rescue_px", 40, 1)?,
            rescue_below: self.num(
                &r.rescue_below,
                "tracking.rescue_below",
                0.9,
                Check::Fraction,
            )?,
            lost_below: self.num(&r.lost_below, "tracking.lost_below", 0.75, Check::Fraction)?,
            min_visible: self.num(&r.min_visible, "tracking.min_visible", 0.7, Check::Fraction)?,
            tolerance_px: self.num(
                &r.tolerance_px,
                "tracking.tolerance_px",
                2e-5,
                Check::Positive,
            )?,
            max_iterations: self.count(&r.max_iterations, "tracking.max_iterations", 30, 1)?,
            reference: r
                .reference
                .map_or(PatternReference::Previous, Spanned::into_inner),
        };
        if t.lost_below > t.rescue_below {
            let span = r.lost_below.or(r.rescue_below).map(|s| s.span());
            return Err(self.error(
                span,
                format!(
                    "`tracking.lost_below` = {} must not exceed `tracking.rescue_below` = {}",
                    t.lost_below, t.rescue_below
                ),
            ));
        }
        if t.rescue_px < t.search_px {
            let span = r.rescue_px.or(r.search_px).map(|s| s.span());
            return Err(self.error(
                span,
                "`tracking.rescue_px` must be at least `tracking.search_px`".into(),
            ));
        }
        Ok(t)
    }

    fn contacts(&self, r: RawContacts, pixel_size_m: f64) -> Result<Contacts, ConfigError> {
        let Some(g) = r.gap_threshold else {
            return Ok(Contacts {
                gap_threshold: DEFAULT_GAP_THRESHOLD,
            });
        };
        let (value, gap_threshold) = match *g.get_ref() {
            GapThreshold::Px(p) => (p, GapThreshold::M(p * pixel_size_m)),
            GapThreshold::M(m) => (m, GapThreshold::M(m)),
            GapThreshold::RadiusFraction(f) => (f, GapThreshold::RadiusFraction(f)),
        };
        if !value.is_finite() {
            return Err(self.error(
                Some(g.span()),
                "`contacts.gap_threshold` must be finite (negative: only overlaps count)".into(),
            ));
        }
        Ok(Contacts { gap_threshold })
    }

    fn cem(&self, r: RawCem) -> Result<Cem, ConfigError> {
        Ok(Cem {
            normal: r.normal.map_or(NormalLaw::Incremental, Spanned::into_inner),
            strain_window: self.count(&r.strain_window, "cem.strain_window", 1, 1)?,
        })
    }

    fn cdm(&self, r: RawCdm) -> Result<Cdm, ConfigError> {
        let wall_mass = match r.wall_mass {
            None => WallMass::TouchingGrains(1.0),
            Some(w) => match *w.get_ref() {
                WallMass::TouchingGrains(x) | WallMass::Kg(x) if Check::Positive.holds(x) => {
                    *w.get_ref()
                }
                _ => {
                    return Err(self.error(Some(w.span()), "`cdm.wall_mass` must be > 0".into()));
                }
            },
        };
        let sweeps_per_step = match &r.sweeps_per_step {
            None => None,
            s => Some(self.count(s, "cdm.sweeps_per_step", 1, 1)?),
        };
        let gap_sigma_px = Some(self.num(
            &r.gap_sigma_px,
            "cdm.gap_sigma_px",
            DEFAULT_GAP_SIGMA_PX,
            Check::NonNegative,
        )?)
        .filter(|px| *px > 0.0);
        let radius_sigma_px = self.radius_sigma(&r.radius_sigma_px, gap_sigma_px)?;
        let hold_unbalanced = Some(
            self.num(
                &r.hold_unbalanced,
                "cdm.hold_unbalanced",
                crate::forces::cdm::CdmOptions::default()
                    .hold_unbalanced
                    .unwrap_or(0.0),
                Check::NonNegative,
            )?,
        )
        .filter(|h| *h > 0.0);
        Ok(Cdm {
            impulse_tolerance: self.num(
                &r.impulse_tolerance,
                "cdm.impulse_tolerance",
                1e-6,
                Check::Positive,
            )?,
            equilibrium_tolerance: self.num(
                &r.equilibrium_tolerance,
                "cdm.equilibrium_tolerance",
                1e-5,
                Check::Positive,
            )?,
            load_tolerance: self.num(
                &r.load_tolerance,
                "cdm.load_tolerance",
                1e-3,
                Check::Positive,
            )?,
            max_sweeps: self.count(&r.max_sweeps, "cdm.max_sweeps", 200_000, 1)?,
            check_every: self.count(&r.check_every, "cdm.check_every", 20, 1)?,
            sweeps_per_step,
            order: r.order.map_or(SweepOrder::Ordered, Spanned::into_inner),
            threads: self.count(&r.threads, "cdm.threads", 1, 1)?,
            seed: r.seed.map_or(1, Spanned::into_inner),
            relaxation: self.num(
                &r.relaxation,
                "cdm.relaxation",
                1.0,
                Check::Between(0.01, 1.99),
            )?,
            theta: self.num(&r.theta, "cdm.theta", 1.0, Check::Between(0.5, 1.0))?,
            flow: r.flow.map_or(
                crate::forces::cdm::FlowRule::Associated,
                Spanned::into_inner,
            ),
            wall_mass,
            warm_start: r
                .warm_start
                .map_or(WarmStart::Overlaps, Spanned::into_inner),
            gap_sigma_px,
            radius_sigma_px,
            uncertainty_runs: r.uncertainty_runs.map_or(0, Spanned::into_inner),
            hold_unbalanced,
        })
    }
}

/// The 1-based line of a byte offset.
fn line_of(text: &str, offset: usize) -> usize {
    let end = offset.min(text.len());
    1 + text.as_bytes()[..end]
        .iter()
        .filter(|&&b| b == b'\n')
        .count()
}

/// An absolute path (against the current directory), without touching the file system.
fn absolute(p: &Path) -> PathBuf {
    std::path::absolute(p).unwrap_or_else(|_| p.to_path_buf())
}

/// Remove `.` and `..` components lexically, so written paths read cleanly.
fn normalize(p: &Path) -> PathBuf {
    let mut out = PathBuf::new();
    for c in p.components() {
        match c {
            Component::CurDir => {}
            Component::ParentDir => {
                if !out.pop() {
                    out.push("..");
                }
            }
            other => out.push(other),
        }
    }
    out
}

#[cfg(test)]
mod tests {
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
