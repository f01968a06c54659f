//! Resolution of the raw file into a validated [`super::Campaign`]: defaults filled, ranges
//! checked, units turned into SI (a gap threshold in pixels becomes metres through the pixel
//! size), relative paths anchored at the file's folder; every error quotes the key and line.

use super::raw::{
    Overlay, RawCampaign, RawCampaignTable, RawCdm, RawCem, RawContacts, RawDetection, RawReport,
    RawSettings, RawStates, RawTracking, S,
};
use super::{
    Auto, Background, Calibration, CameraRoll, Campaign, Cdm, Cem, ConfigError, Contacts,
    DEFAULT_FLAGGED_MARGIN_PX, DEFAULT_GAP_SIGMA_PX, DEFAULT_GAP_THRESHOLD, Detection, Experiment,
    GapThreshold, Input, Method, NormalLaw, PatternReference, Report, States, SweepOrder, Tracking,
    WallMass, WarmStart,
};
use crate::frame::WallSide;
use std::ops::Range;
use std::path::{Component, Path, PathBuf};
use toml::Spanned;

/// The file being resolved, for error messages.
pub(super) struct Ctx<'a> {
    pub(super) path: &'a Path,
    pub(super) text: &'a str,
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
    pub(super) fn holds(self, x: f64) -> bool {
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
    pub(super) fn error(&self, span: Option<Range<usize>>, message: String) -> ConfigError {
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

    /// The lens table, checked: finite coefficients and positive focal lengths (whether it
    /// maps the pictures one to one is checked on the first picture, whose size it needs).
    /// `camera_roll_deg`: within +-10 deg, or `"auto"`; neither applies to a grains.csv
    /// (its positions are in metres already, in no picture's frame).
    fn camera_roll(&self, v: &S<CameraRoll>, input: &Input) -> Result<CameraRoll, ConfigError> {
        let Some(s) = v else {
            return Ok(CameraRoll::default());
        };
        let roll = *s.get_ref();
        if let (Input::GrainsCsv(_), false) = (input, roll == CameraRoll::default()) {
            return Err(self.error(
                Some(s.span()),
                "`camera_roll_deg` turns positions measured on pictures; a grains_csv gives \
                 them in metres already: turn them there, or leave the key out"
                    .into(),
            ));
        }
        match roll {
            CameraRoll::Degrees(d) if !Check::Between(-10.0, 10.0).holds(d) => Err(self.error(
                Some(s.span()),
                format!(
                    "`camera_roll_deg` = {d} must be {}, or \"auto\"",
                    Check::Between(-10.0, 10.0).wording()
                ),
            )),
            _ => Ok(roll),
        }
    }

    /// `perspective = "auto"`: measured on pictures (or TRACKER's positions), and with no
    /// roll measured beside it (the map holds the roll).
    fn perspective(
        &self,
        v: &S<Auto>,
        input: &Input,
        roll: CameraRoll,
    ) -> Result<Option<Auto>, ConfigError> {
        let Some(s) = v else {
            return Ok(None);
        };
        let fail = |message: &str| Err(self.error(Some(s.span()), message.into()));
        if let Input::GrainsCsv(_) = input {
            return fail(
                "`perspective` maps positions measured on pictures; a grains_csv gives them in \
                 metres already: leave the key out",
            );
        }
        if let CameraRoll::Measured(_) = roll {
            return fail(
                "`perspective = \"auto\"` measures the camera's roll as well: leave \
                 `camera_roll_deg` out (or give the roll, and the map measures what is left)",
            );
        }
        Ok(Some(*s.get_ref()))
    }

    fn lens(&self, v: &S<crate::frame::Lens>) -> Result<Option<crate::frame::Lens>, ConfigError> {
        let Some(l) = v else {
            return Ok(None);
        };
        l.get_ref().validate().map_err(|err| {
            self.error(
                Some(l.span()),
                format!("{err} (the camera matrix and distortion coefficients OpenCV's calibration gives)"),
            )
        })?;
        Ok(Some(*l.get_ref()))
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

    pub(super) fn resolve(&self, raw: RawCampaign, base: &Path) -> Result<Campaign, ConfigError> {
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

    pub(super) fn experiment(
        &self,
        r: RawSettings,
        table: Range<usize>,
        base: &Path,
    ) -> Result<Experiment, ConfigError> {
        let name = self.name(&r.name, table.clone())?;
        let folder = self.folder(&r.folder, table.clone(), base)?;
        let input = input(r.input, base);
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
        let lens = self.lens(&r.lens)?;
        let camera_roll_deg = self.camera_roll(&r.camera_roll_deg, &input)?;
        let perspective = self.perspective(&r.perspective, &input, camera_roll_deg)?;
        Ok(Experiment {
            name,
            folder,
            input,
            pixel_size_m,
            lens,
            walls: r.walls.map_or(Default::default(), Spanned::into_inner),
            camera_roll_deg,
            perspective,
            measured_perspective: None,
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
            report: report(r.report),
        })
    }

    /// `folder`, required, anchored at the file's folder.
    fn folder(
        &self,
        f: &S<PathBuf>,
        table: Range<usize>,
        base: &Path,
    ) -> Result<PathBuf, ConfigError> {
        match f {
            Some(f) => Ok(normalize(&base.join(f.get_ref()))),
            None => Err(self.error(
                Some(table),
                "`folder` is missing: the experiment folder with images/ and machine.csv".into(),
            )),
        }
    }

    pub(super) fn name(&self, v: &S<String>, table: Range<usize>) -> Result<String, ConfigError> {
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

    pub(super) fn methods(&self, v: &S<Vec<Method>>) -> Result<Vec<Method>, ConfigError> {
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

    pub(super) fn states(&self, v: &S<RawStates>) -> Result<States, ConfigError> {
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

    pub(super) fn detection(&self, r: RawDetection) -> Result<Detection, ConfigError> {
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
            flat_field: r.flat_field.is_none_or(|f| *f.get_ref()),
        })
    }

    pub(super) fn tracking(&self, r: RawTracking) -> Result<Tracking, ConfigError> {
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
                1e-2,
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

    pub(super) fn contacts(
        &self,
        r: RawContacts,
        pixel_size_m: f64,
    ) -> Result<Contacts, ConfigError> {
        let flagged_margin_px = self.num(
            &r.flagged_margin_px,
            "contacts.flagged_margin_px",
            DEFAULT_FLAGGED_MARGIN_PX,
            Check::NonNegative,
        )?;
        let place_lost = r.place_lost.is_none_or(Spanned::into_inner);
        let Some(g) = r.gap_threshold else {
            return Ok(Contacts {
                gap_threshold: DEFAULT_GAP_THRESHOLD,
                flagged_margin_px,
                place_lost,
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
        Ok(Contacts {
            gap_threshold,
            flagged_margin_px,
            place_lost,
        })
    }

    pub(super) fn cem(&self, r: RawCem) -> Result<Cem, ConfigError> {
        Ok(Cem {
            normal: r.normal.map_or(NormalLaw::Incremental, Spanned::into_inner),
            strain_window: self.count(&r.strain_window, "cem.strain_window", 1, 1)?,
        })
    }

    pub(super) fn cdm(&self, r: RawCdm) -> Result<Cdm, ConfigError> {
        let sweeps_per_step = match &r.sweeps_per_step {
            None => None,
            s => Some(self.count(s, "cdm.sweeps_per_step", 1, 1)?),
        };
        let gap_sigma_px =
            self.zero_is_none(&r.gap_sigma_px, "cdm.gap_sigma_px", DEFAULT_GAP_SIGMA_PX)?;
        let radius_sigma_px = self.radius_sigma(&r.radius_sigma_px, gap_sigma_px)?;
        let default_hold = crate::forces::cdm::CdmOptions::default().hold_unbalanced;
        let hold_unbalanced = self.zero_is_none(
            &r.hold_unbalanced,
            "cdm.hold_unbalanced",
            default_hold.unwrap_or(0.0),
        )?;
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
            wall_mass: self.wall_mass(&r.wall_mass)?,
            warm_start: r
                .warm_start
                .map_or(WarmStart::Overlaps, Spanned::into_inner),
            gap_sigma_px,
            radius_sigma_px,
            uncertainty_runs: r.uncertainty_runs.map_or(0, Spanned::into_inner),
            hold_unbalanced,
            fixed_walls: self.fixed_walls(&r.fixed_walls)?,
        })
    }

    /// `cdm.fixed_walls`, ascending without repeats; not every wall (default: none).
    fn fixed_walls(&self, w: &S<Vec<WallSide>>) -> Result<Vec<WallSide>, ConfigError> {
        let Some(w) = w else {
            return Ok(Vec::new());
        };
        let mut walls = w.get_ref().clone();
        walls.sort();
        walls.dedup();
        if walls.len() == WallSide::ALL.len() {
            return Err(self.error(
                Some(w.span()),
                "`cdm.fixed_walls` names every wall, so nothing would load the packing: leave \
                 at least one wall loaded by its measured stress"
                    .into(),
            ));
        }
        Ok(walls)
    }

    /// A number that is 0 or more (`default` when absent), None for 0 (off).
    fn zero_is_none(
        &self,
        v: &S<f64>,
        key: &str,
        default: f64,
    ) -> Result<Option<f64>, ConfigError> {
        Ok(Some(self.num(v, key, default, Check::NonNegative)?).filter(|x| *x > 0.0))
    }

    /// `cdm.wall_mass`, positive (default: the mass of the grains touching the wall).
    fn wall_mass(&self, w: &S<WallMass>) -> Result<WallMass, ConfigError> {
        let Some(w) = w else {
            return Ok(WallMass::TouchingGrains(1.0));
        };
        match *w.get_ref() {
            WallMass::TouchingGrains(x) | WallMass::Kg(x) if Check::Positive.holds(x) => {
                Ok(*w.get_ref())
            }
            _ => Err(self.error(Some(w.span()), "`cdm.wall_mass` must be > 0".into())),
        }
    }
}

/// `input` (default: the pictures), a file or folder anchored at the file's folder.
fn input(input: S<Input>, base: &Path) -> Input {
    match input.map(Spanned::into_inner) {
        None | Some(Input::Pictures) => Input::Pictures,
        Some(Input::GrainsCsv(p)) => Input::GrainsCsv(normalize(&base.join(p))),
        Some(Input::DicOut(p)) => Input::DicOut(normalize(&base.join(p))),
    }
}

/// The `[report]` table, defaults filled.
fn report(r: Option<RawReport>) -> Report {
    Report {
        map_states: r
            .as_ref()
            .and_then(|x| x.map_states.clone())
            .map(Spanned::into_inner),
        background: r
            .and_then(|x| x.background)
            .map_or(Background::White, Spanned::into_inner),
    }
}

/// The 1-based line of a byte offset.
pub(super) fn line_of(text: &str, offset: usize) -> usize {
    let end = offset.min(text.len());
    1 + text.as_bytes()[..end]
        .iter()
        .filter(|&&b| b == b'\n')
        .count()
}

/// An absolute path (against the current directory), without touching the file system.
pub(super) fn absolute(p: &Path) -> PathBuf {
    std::path::absolute(p).unwrap_or_else(|_| p.to_path_buf())
}

/// Remove `.` and `..` components lexically, so written paths read cleanly.
pub(super) fn normalize(p: &Path) -> PathBuf {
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
