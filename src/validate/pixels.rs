//! Report section 4: end to end from pixels. The MD ground truth is photographed (speckle
//! pictures rendered by [`crate::synth::render`], one per state), the whole pipeline
//! ([`crate::pipeline::run::run_experiment`]: detection, tracking, contacts, CEM, k_n
//! calibration, CDM) runs on the pictures alone, and its output is scored against the truth:
//! grains (position and rotation error in px and rad), contacts (found / missed / spurious)
//! and forces (Pearson r_n, r_t and the normalised normal-force error), for a kappa = 1000
//! biaxial test and an oedometric cycle, whose stress curves, equilibrium-distance CDF and
//! force-chain map are the paper's Figs. 10-12 (drawn by the pipeline in its `plots/`).
//!
//! Beyond the paper: whether the CDM per-contact force uncertainty (the spread over solves on
//! geometries re-drawn within the measurement error, `fn_spread_n` of `contacts.csv`,
//! [`crate::pipeline::uncertainty`]) predicts the actual error: the
//! contacts are ranked by spread and the error of each spread quartile is compared.
//!
//! The pipeline's settings are `pixels_campaign.toml` beside the scene TOMLs; the section
//! points each experiment at its scene and takes the pixel size from the scene's camera.

use super::{Check, Context, Limit, Section, number};
use crate::config::{Campaign, DEFAULT_GAP_THRESHOLD, Experiment, Input, Method, WarmStart};
use crate::contacts::GapThreshold;
use crate::frame::{Body, Vec2};
use crate::io::tables::{ContactRow, GrainRow, MachineRow, TruthContactRow, read_csv};
use crate::pipeline::campaign::write_resolved_config;
use crate::pipeline::progress::{Progress, Verbosity};
use crate::pipeline::run::run_experiment;
use crate::report::plots::{self, LineChart, Series};
use crate::score::{ScoreSummary, match_grains, pair_key, pearson};
use crate::synth::config::SynthConfig;
use plotters::chart::SeriesLabelPosition;
use std::collections::{BTreeMap, HashMap};
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

/// Wall seconds of the first complete pipeline run, kept beside its results (a finished run
/// found again is only re-read).
const WALL_TIME: &str = "wall_seconds.txt";

/// The two tests: (experiment of the campaign, scene of the profile).
pub const TESTS: [(&str, &str); 2] = [
    ("biaxial", "pixels_kappa1000"),
    ("oedometric", "pixels_oedometric"),
];

/// The campaign file of each profile, beside the scene TOMLs.
const CAMPAIGN: &str = "pixels_campaign.toml";
const QUICK_CAMPAIGN: &str = "quick_pixels_campaign.toml";

/// One test run through the pipeline: where its scene and results are, its experiment.
struct Run {
    scene: PathBuf,
    results: PathBuf,
    experiment: Experiment,
    /// Wall seconds of the pipeline's first complete run (a resumed one counts only its
    /// last invocation).
    seconds: f64,
}

/// Detection and tracking against the truth. Grain ids are stable through a sequence on both
/// sides, so each detected grain is matched once, in the first picture, to the truth grain
/// nearest its centre.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GrainScore {
    /// Truth grains, and those detected in the first picture (matched to a truth grain).
    pub truth_grains: usize,
    pub detected: usize,
    /// Grain-state rows `lost` by tracking.
    pub lost_rows: usize,
    /// Detections more than [`OUTLIER_PX`] from their truth grain (a grain placed between
    /// two, say), and the RMS centre error (px) of the others, first picture.
    pub detection_outliers: usize,
    pub detection_rms_px: f64,
    /// Mean |radius - true radius| (px), first picture.
    pub radius_mean_px: f64,
    /// RMS and largest error (px) of the displacement since the first picture, every found
    /// grain in every later state (what tracking measures).
    pub displacement_rms_px: f64,
    pub displacement_max_px: f64,
    /// RMS and largest error of the rotation since the first picture (rad).
    pub rotation_rms_rad: f64,
    pub rotation_max_rad: f64,
}

/// One CDM contact matched to the truth: its spread and its error, both normalised by the
/// state's mean true normal force.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SpreadError {
    pub spread: f64,
    pub error: f64,
}

type Centres = BTreeMap<usize, (Vec2, f64)>;

/// Per state: grain id -> (centre, radius) of the found grains (lost ones have no centre).
fn centres(rows: &[GrainRow]) -> BTreeMap<usize, Centres> {
    let mut out: BTreeMap<usize, Centres> = BTreeMap::new();
    for r in rows
        .iter()
        .filter(|r| r.x_m.is_finite() && r.y_m.is_finite())
    {
        out.entry(r.state)
            .or_default()
            .insert(r.grain, ([r.x_m, r.y_m], r.radius_m));
    }
    out
}

/// A detection this far (px) from its truth grain is counted apart from the RMS.
pub const OUTLIER_PX: f64 = 1.0;

/// Score detected and tracked grains against the truth's (pixel size `s`, m/px).
pub fn score_grains(result: &[GrainRow], truth: &[GrainRow], s: f64) -> GrainScore {
    let (res, tru) = (centres(result), centres(truth));
    let empty = Centres::new();
    let map = match_grains(res.get(&0).unwrap_or(&empty), tru.get(&0).unwrap_or(&empty));
    let row = |rows: &[GrainRow]| -> HashMap<(usize, usize), (Vec2, f64, f64)> {
        rows.iter()
            .map(|r| {
                (
                    (r.state, r.grain),
                    ([r.x_m, r.y_m], r.radius_m, r.theta_rad),
                )
            })
            .collect()
    };
    let (rr, tr) = (row(result), row(truth));
    let (mut detection, mut radius, mut displacement, mut rotation) =
        (Vec::new(), Vec::new(), Vec::new(), Vec::new());
    for (&g, &t) in &map {
        let (r0, t0) = (rr[&(0, g)], tr[&(0, t)]);
        detection.push((r0.0[0] - t0.0[0]).hypot(r0.0[1] - t0.0[1]) / s);
        radius.push((r0.1 - t0.1).abs() / s);
        for state in res.keys().filter(|&&k| k > 0) {
            let (Some(rk), Some(tk)) = (rr.get(&(*state, g)), tr.get(&(*state, t))) else {
                continue;
            };
            if !rk.0[0].is_finite() {
                continue;
            }
            let d = [
                (rk.0[0] - r0.0[0]) - (tk.0[0] - t0.0[0]),
                (rk.0[1] - r0.0[1]) - (tk.0[1] - t0.0[1]),
            ];
            displacement.push(d[0].hypot(d[1]) / s);
            rotation.push((rk.2 - tk.2).abs());
        }
    }
    let rms = |v: &[f64]| (v.iter().map(|x| x * x).sum::<f64>() / v.len().max(1) as f64).sqrt();
    let max = |v: &[f64]| v.iter().copied().fold(0.0, f64::max);
    GrainScore {
        truth_grains: tru.get(&0).map_or(0, BTreeMap::len),
        detected: map.len(),
        lost_rows: result.iter().filter(|r| r.status == "lost").count(),
        detection_outliers: detection.iter().filter(|&&d| d > OUTLIER_PX).count(),
        detection_rms_px: rms(&detection
            .iter()
            .copied()
            .filter(|&d| d <= OUTLIER_PX)
            .collect::<Vec<_>>()),
        radius_mean_px: radius.iter().sum::<f64>() / radius.len().max(1) as f64,
        displacement_rms_px: rms(&displacement),
        displacement_max_px: max(&displacement),
        rotation_rms_rad: rms(&rotation),
        rotation_max_rad: max(&rotation),
    }
}

/// The CDM contacts that carry a spread, matched to the truth's (grains mapped per state as
/// [`crate::score`] does), with their normalised spread and error.
pub fn spread_errors(
    contacts: &[ContactRow],
    truth_contacts: &[TruthContactRow],
    grains: &[GrainRow],
    truth_grains: &[GrainRow],
) -> Vec<SpreadError> {
    let (res, tru) = (centres(grains), centres(truth_grains));
    let mut truth_by_state: BTreeMap<usize, HashMap<(usize, Body), f64>> = BTreeMap::new();
    let mut mean_true: BTreeMap<usize, (f64, usize)> = BTreeMap::new();
    for t in truth_contacts {
        let Ok(j) = t.j.parse::<Body>() else { continue };
        truth_by_state
            .entry(t.state)
            .or_default()
            .insert(pair_key(t.i, j), t.fn_n);
        let m = mean_true.entry(t.state).or_default();
        m.0 += t.fn_n;
        m.1 += 1;
    }
    let maps: BTreeMap<usize, HashMap<usize, usize>> = res
        .iter()
        .filter_map(|(s, g)| tru.get(s).map(|t| (*s, match_grains(g, t))))
        .collect();
    let mut out = Vec::new();
    for c in contacts {
        let (Some(f), Some(spread)) = (c.fn_cdm_n, c.fn_spread_n) else {
            continue;
        };
        let (Some(map), Some(truth), Some(&(sum, n))) = (
            maps.get(&c.state),
            truth_by_state.get(&c.state),
            mean_true.get(&c.state),
        ) else {
            continue;
        };
        let Ok(j) = c.j.parse::<Body>() else { continue };
        let j = match j {
            Body::Grain(j) => map.get(&j).map(|&j| Body::Grain(j)),
            wall => Some(wall),
        };
        let Some(i) = map.get(&c.i) else { continue };
        let Some(&f_true) = j.and_then(|j| truth.get(&pair_key(*i, j))) else {
            continue;
        };
        let mean = sum / n as f64;
        out.push(SpreadError {
            spread: spread / mean,
            error: (f - f_true).abs() / mean,
        });
    }
    out
}

/// Mean error and mean spread of the contacts in each of `bins` equal-count spread classes,
/// lowest spread first.
pub fn error_by_spread(v: &[SpreadError], bins: usize) -> Vec<(f64, f64)> {
    let mut sorted = v.to_vec();
    sorted.sort_by(|a, b| a.spread.total_cmp(&b.spread));
    let bins = bins.min(sorted.len()).max(1);
    (0..bins)
        .filter_map(|b| {
            let part = &sorted[b * sorted.len() / bins..(b + 1) * sorted.len() / bins];
            (!part.is_empty()).then(|| {
                let n = part.len() as f64;
                (
                    part.iter().map(|p| p.spread).sum::<f64>() / n,
                    part.iter().map(|p| p.error).sum::<f64>() / n,
                )
            })
        })
        .collect()
}

/// The campaign of this section, read from beside the scene TOMLs of the profile.
fn campaign(ctx: &Context) -> anyhow::Result<Campaign> {
    let scene = ctx
        .profile
        .scenes
        .get(TESTS[0].1)
        .ok_or_else(|| anyhow::anyhow!("the profile has no scene `{}`", TESTS[0].1))?;
    let file = if ctx.quick { QUICK_CAMPAIGN } else { CAMPAIGN };
    let path = scene.parent().unwrap_or(Path::new(".")).join(file);
    Ok(Campaign::load(&path)?.with_out(&ctx.scratch("pixels")?))
}

/// Render (the scene), then run the pipeline on the pictures of one test.
fn run_test(ctx: &Context, campaign: &Campaign, name: &str, scene: &str) -> anyhow::Result<Run> {
    let dir = ctx.scene(scene)?;
    let synth = SynthConfig::load(&dir.join("synth.toml"))?;
    let pixel = synth.toml.camera.pixel_size_m.ok_or_else(|| {
        anyhow::anyhow!("scene `{scene}`: give its camera a pixel_size_m (the campaign needs it)")
    })?;
    anyhow::ensure!(
        synth.toml.render.is_some(),
        "scene `{scene}` has no [render] table: no pictures to run the pipeline on"
    );
    let mut e = campaign
        .experiments
        .iter()
        .find(|e| e.name == name)
        .cloned()
        .ok_or_else(|| anyhow::anyhow!("{CAMPAIGN} has no experiment `{name}`"))?;
    e.folder = dir.clone();
    e.pixel_size_m = pixel;
    if name == "oedometric" {
        e.report.map_states = Some(vec![peak_state(&dir)?]);
    }
    let mut c = campaign.clone();
    c.experiments = vec![e.clone()];
    write_resolved_config(&c, &e)?;
    let results = c.experiment_dir(&e);
    let timing = results.join(WALL_TIME);
    let earlier = std::fs::read_to_string(&timing)
        .ok()
        .and_then(|t| t.trim().parse::<f64>().ok())
        .filter(|_| results.join("index.md").is_file());
    let started = std::time::Instant::now();
    run_experiment(&c, &e, &results, &Progress::new(Verbosity::Quiet))?;
    let seconds = match earlier {
        Some(s) => s,
        None => {
            let s = started.elapsed().as_secs_f64();
            crate::io::atomic_write(&timing, |w| w.write_all(format!("{s}\n").as_bytes()))?;
            s
        }
    };
    Ok(Run {
        scene: dir,
        results,
        experiment: e,
        seconds,
    })
}

/// The reference of the biaxial test: the same CDM settings on the MD truth's own geometry
/// (`truth/grains.csv` as input, no detection or tracking), so the table can tell what the
/// pictures cost from what the solver costs.
fn md_geometry(campaign: &Campaign, biaxial: &Run) -> anyhow::Result<ScoreSummary> {
    let truth = biaxial.scene.join("truth/grains.csv");
    cdm_variant(campaign, biaxial, "md_geometry", truth, |_| {})
}

/// Contact gap thresholds of the threshold study, fractions of the mean radius.
const THRESHOLDS: [f64; 5] = [0.0025, 0.005, 0.01, 0.02, 0.04];

/// CDM alone on the biaxial test's detected and tracked grains (its own `grains.csv` as
/// input) with each gap threshold of [`THRESHOLDS`]: how contact detection trades missed
/// contacts for spurious ones, and what CDM makes of either.
fn threshold_study(campaign: &Campaign, biaxial: &Run) -> anyhow::Result<Vec<ScoreSummary>> {
    let grains = biaxial.results.join("grains.csv");
    THRESHOLDS
        .iter()
        .map(|&f| {
            cdm_variant(
                campaign,
                biaxial,
                &format!("threshold_{f}"),
                grains.clone(),
                |e| {
                    e.contacts.gap_threshold = GapThreshold::RadiusFraction(f);
                },
            )
        })
        .collect()
}

/// CDM alone on the biaxial test from a grains.csv, with a setting changed, scored against
/// the truth (results next to the test's, resumed like any run).
fn cdm_variant(
    campaign: &Campaign,
    biaxial: &Run,
    suffix: &str,
    grains: PathBuf,
    change: impl FnOnce(&mut Experiment),
) -> anyhow::Result<ScoreSummary> {
    let mut e = biaxial.experiment.clone();
    e.name = format!("{}_{suffix}", e.name);
    e.input = Input::GrainsCsv(grains);
    e.methods = vec![Method::Cdm];
    e.cdm.uncertainty_runs = 0;
    e.report.map_states = Some(Vec::new());
    change(&mut e);
    let mut c = campaign.clone();
    c.experiments = vec![e.clone()];
    write_resolved_config(&c, &e)?;
    let results = c.experiment_dir(&e);
    run_experiment(&c, &e, &results, &Progress::new(Verbosity::Quiet))?;
    Ok(crate::score::score(&results, &biaxial.scene.join("truth"))?)
}

/// A gap threshold as the report states it.
fn threshold_text(t: GapThreshold) -> String {
    match t {
        GapThreshold::RadiusFraction(f) => format!("{} % of the mean radius", number(100.0 * f)),
        GapThreshold::Px(px) => format!("{} px", number(px)),
        GapThreshold::M(m) => format!("{} m", number(m)),
    }
}

/// The threshold study's table: per threshold, the contacts found and spurious (fractions of
/// the true ones, summed over states) and CDM's accuracy.
fn threshold_table(md: &mut String, biaxial: &Run, study: &[ScoreSummary]) {
    let campaign = threshold_text(biaxial.experiment.contacts.gap_threshold);
    let default = if biaxial.experiment.contacts.gap_threshold == DEFAULT_GAP_THRESHOLD {
        ", grainforce's default (the full campaign used 1 % until this study found 2 % better \
         on its pictures)"
    } else {
        ""
    };
    let _ = write!(
        md,
        "### Contact gap threshold: missed against spurious contacts\n\n\
         CDM alone on the biaxial test's detected and tracked grains (its `grains.csv` as \
         input), each row with another gap threshold. The measured gap of a true contact \
         scatters by about 0.07 px (the detection's centre and radius errors), so a threshold \
         near that misses a few true contacts while a larger one adds near neighbours as \
         spurious contacts. The campaign's own threshold is {campaign}{default}; the table is \
         how a lab can pick its own, on a synthetic test of its camera.\n\n\
         | gap threshold (% of mean radius) | contacts found | spurious | CDM r_n | CDM r_t | mean normalised fn error |\n|---|---|---|---|---|---|\n"
    );
    let show = |x: Option<f64>| x.map_or("-".into(), |v| format!("{v:.3}"));
    for (f, s) in THRESHOLDS.iter().zip(study) {
        let Some(m) = method(s, "cdm") else { continue };
        let truth = (m.found + m.missed).max(1) as f64;
        let _ = writeln!(
            md,
            "| {} | {:.1} % | {:.1} % | {} | {} | {} |",
            number(100.0 * f),
            100.0 * m.found as f64 / truth,
            100.0 * m.spurious as f64 / truth,
            show(m.r_fn),
            show(m.r_ft),
            show(m.fn_error_mean)
        );
    }
    md.push('\n');
}

/// The state of the largest vertical machine stress (the oedometric peak).
fn peak_state(scene: &Path) -> anyhow::Result<usize> {
    let machine: Vec<MachineRow> = read_csv(&scene.join("machine.csv"))?;
    machine
        .iter()
        .enumerate()
        .max_by(|a, b| a.1.sigma_yy_pa.total_cmp(&b.1.sigma_yy_pa))
        .map(|(k, _)| k)
        .ok_or_else(|| anyhow::anyhow!("{}: no machine rows", scene.display()))
}

/// Copy a plot of the pipeline into the report's figures; the markdown that shows it.
fn show(ctx: &Context, run: &Run, plot: &str, file: &str, caption: &str) -> anyhow::Result<String> {
    let (path, md) = ctx.figure(file, caption)?;
    std::fs::copy(run.results.join("plots").join(plot), &path)?;
    Ok(md)
}

/// A force-chain map of the pipeline in the report's figures, [`MAP_WIDTH`] wide (the
/// pipeline's 900 px map of 1852 grains is over 1 MB: nearest-pixel scaling adds no colours
/// and six levels per channel keep the antialiased edges from filling the palette, so the
/// copy stays small); the markdown that shows it.
fn show_map(
    ctx: &Context,
    run: &Run,
    plot: &str,
    file: &str,
    caption: &str,
) -> anyhow::Result<String> {
    let (path, md) = ctx.figure(file, caption)?;
    let source = run.results.join("plots").join(plot);
    let map = image::open(&source)
        .map_err(|e| anyhow::anyhow!("{}: {e}", source.display()))?
        .to_rgb8();
    let width = MAP_WIDTH.min(map.width());
    let height = map.height() * width / map.width();
    let mut small =
        image::imageops::resize(&map, width, height, image::imageops::FilterType::Nearest);
    for c in small.pixels_mut().flat_map(|p| p.0.iter_mut()) {
        *c = ((*c as u16 + 25) / 51 * 51) as u8;
    }
    small
        .save(&path)
        .map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?;
    Ok(md)
}

/// Width (px) of the report's force-chain map.
const MAP_WIDTH: u32 = 600;

/// Per method, the score's summary line (r_n, r_t, error), or None if it did not run.
fn method<'a>(s: &'a ScoreSummary, m: &str) -> Option<&'a crate::score::MethodSummary> {
    s.methods.iter().find(|x| x.method == m)
}

/// Mean over states of |sigma_yy(method) - sigma_yy(machine)| / sigma_yy(machine).
fn stress_curve_error(states: &[crate::report::states::StateRow], cdm: bool) -> f64 {
    let e: Vec<f64> = states
        .iter()
        .filter_map(|s| {
            let yy = if cdm {
                s.sigma_yy_cdm_pa
            } else {
                s.sigma_yy_cem_pa
            }?;
            Some((yy - s.sigma_yy_machine_pa).abs() / s.sigma_yy_machine_pa)
        })
        .collect();
    e.iter().sum::<f64>() / e.len().max(1) as f64
}

/// What one test measured.
struct Measured {
    grains: GrainScore,
    score: ScoreSummary,
    spread: Vec<SpreadError>,
    states: Vec<crate::report::states::StateRow>,
    /// The MD's k_n (N/m per rod), for the k_n the overlap start calibrates.
    md_kn: f64,
}

fn measure(run: &Run) -> anyhow::Result<Measured> {
    let truth = run.scene.join("truth");
    let grains: Vec<GrainRow> = read_csv(&run.results.join("grains.csv"))?;
    let truth_grains: Vec<GrainRow> = read_csv(&truth.join("grains.csv"))?;
    let contacts: Vec<ContactRow> = read_csv(&run.results.join("contacts.csv"))?;
    let truth_contacts: Vec<TruthContactRow> = read_csv(&truth.join("contacts.csv"))?;
    Ok(Measured {
        grains: score_grains(&grains, &truth_grains, run.experiment.pixel_size_m),
        score: crate::score::score(&run.results, &truth)?,
        spread: spread_errors(&contacts, &truth_contacts, &grains, &truth_grains),
        states: read_csv(&run.results.join("states.csv"))?,
        md_kn: SynthConfig::load(&run.scene.join("synth.toml"))?
            .toml
            .contact
            .k_n_n_per_m,
    })
}

pub fn section(ctx: &Context) -> anyhow::Result<Section> {
    let campaign = campaign(ctx)?;
    let mut md = String::new();
    let mut checks = Vec::new();
    let mut runs = Vec::new();
    for (name, scene) in TESTS {
        let run = run_test(ctx, &campaign, name, scene)?;
        let m = measure(&run)?;
        runs.push((run, m));
    }
    let reference = md_geometry(&campaign, &runs[0].0)?;
    let thresholds = threshold_study(&campaign, &runs[0].0)?;
    intro(&mut md, &runs);
    grain_table(&mut md, &mut checks, &runs);
    contact_table(&mut md, &mut checks, &runs);
    force_table(&mut md, &mut checks, &runs, ctx.quick);
    reference_row(&mut md, &mut checks, &runs[0].1, &reference);
    threshold_table(&mut md, &runs[0].0, &thresholds);
    figures(ctx, &mut md, &runs)?;
    oedometric(&mut md, &mut checks, &runs[1].1, ctx.quick);
    spread(ctx, &mut md, &mut checks, &runs)?;
    Ok(Section {
        title: "4. End to end from pixels".into(),
        markdown: md,
        checks,
        seconds: 0.0,
    })
}

/// The name of a CDM start as the report says it.
fn start_name(start: WarmStart) -> &'static str {
    match start {
        WarmStart::Zero => "zero (the paper's)",
        WarmStart::Cem => "CEM",
        WarmStart::Elastic => "elastic network",
        WarmStart::Compatible => "compatible (least complementary energy)",
        WarmStart::Overlaps => "measured overlaps, shrunk by their noise",
    }
}

fn intro(md: &mut String, runs: &[(Run, Measured)]) {
    let cdm = &runs[0].0.experiment.cdm;
    let _ = write!(
        md,
        "The MD truth photographed: one speckle picture per state (`[render]` of the scene \
         TOML, `config/validation/pixels_kappa1000.toml` and `pixels_oedometric.toml`), then \
         `grainforce run` on the pictures alone (settings: \
         `config/validation/pixels_campaign.toml`; contacts below a gap of {}; CEM \
         incremental from the measured displacements as in a real test, k_n calibrated on \
         the machine's peak pressure; CDM from the {} start{}, at most {} sweeps, with {} \
         extra solutions on re-drawn geometry for the force spread on the biaxial test), \
         scored against the truth.\n\n\
         | test | grains | pictures | pixel size | R_min | pipeline wall time |\n\
         |---|---|---|---|---|---|\n",
        threshold_text(runs[0].0.experiment.contacts.gap_threshold),
        start_name(cdm.warm_start),
        match (cdm.warm_start, cdm.gap_sigma_px) {
            (WarmStart::Compatible, Some(g)) => format!(
                " (contacts weighed by their measured gap, sigma {} px)",
                number(g)
            ),
            (WarmStart::Overlaps, Some(g)) => format!(
                " (gap error sigma {} px; the shrinkage per state is in `cdm_overlap_beta`)",
                number(g)
            ),
            _ => String::new(),
        },
        cdm.max_sweeps,
        cdm.uncertainty_runs
    );
    for (run, m) in runs {
        let _ = writeln!(
            md,
            "| {} | {} | {} | {} mm | {:.1} px | {:.0} s |",
            run.experiment.name,
            m.grains.truth_grains,
            m.states.len(),
            number(run.experiment.pixel_size_m * 1e3),
            0.004 / run.experiment.pixel_size_m,
            run.seconds
        );
    }
    md.push('\n');
}

fn grain_table(md: &mut String, checks: &mut Vec<Check>, runs: &[(Run, Measured)]) {
    let averaged = match runs[0].0.experiment.detection.average_pictures {
        1 => String::new(),
        n => format!(
            ", each grain's centre and radius then averaged over its rim refitted in up to {n} \
             pictures (`[detection] average_pictures`; the centre error is that of the first \
             picture's corrected centres)"
        ),
    };
    let _ = write!(
        md,
        "**Grains** (detection on the first picture{averaged}; tracking through the others, its \
         displacement and rotation since the first picture against the truth's, every found \
         grain and state):\n\n\
         | test | detected | off by > 1 px | lost grain-states | detection centre RMS, others (px) | radius mean error (px) | displacement RMS (px) | displacement max (px) | rotation RMS (rad) | rotation max (rad) |\n\
         |---|---|---|---|---|---|---|---|---|---|\n"
    );
    for (run, m) in runs {
        let g = &m.grains;
        let name = &run.experiment.name;
        let _ = writeln!(
            md,
            "| {name} | {} / {} | {} | {} | {} | {} | {} | {} | {} | {} |",
            g.detected,
            g.truth_grains,
            g.detection_outliers,
            g.lost_rows,
            number(g.detection_rms_px),
            number(g.radius_mean_px),
            number(g.displacement_rms_px),
            number(g.displacement_max_px),
            number(g.rotation_rms_rad),
            number(g.rotation_max_rad)
        );
        checks.push(Check::required(
            format!("{name}: grains detected in the first picture, fraction"),
            g.detected as f64 / g.truth_grains.max(1) as f64,
            Limit::AtLeast(0.98),
        ));
        checks.push(Check::required(
            format!("{name}: detections off by more than 1 px, fraction"),
            g.detection_outliers as f64 / g.detected.max(1) as f64,
            Limit::AtMost(0.005),
        ));
        checks.push(Check::target(
            format!("{name}: detection centre error, RMS of the others (px)"),
            g.detection_rms_px,
            Limit::AtMost(0.05),
        ));
        checks.push(Check::required(
            format!("{name}: tracked displacement error, RMS (px)"),
            g.displacement_rms_px,
            Limit::AtMost(0.05),
        ));
        checks.push(Check::target(
            format!("{name}: tracked displacement error, RMS (px), issue 3 (R = 40 px, per step)"),
            g.displacement_rms_px,
            Limit::AtMost(0.008),
        ));
        checks.push(Check::required(
            format!("{name}: tracked rotation error, RMS (rad)"),
            g.rotation_rms_rad,
            Limit::AtMost(2e-3),
        ));
    }
    md.push('\n');
}

fn contact_table(md: &mut String, checks: &mut Vec<Check>, runs: &[(Run, Measured)]) {
    let _ = write!(
        md,
        "**Contacts** (gap below {}, against the truth's touching pairs, summed over \
         states; the last column is the share of CDM's total normal force, mean over states, that \
         lands on the spurious contacts, whose true force is zero):\n\n\
         | test | truth | found | missed | spurious | CDM fn on spurious |\n|---|---|---|---|---|---|\n",
        threshold_text(runs[0].0.experiment.contacts.gap_threshold)
    );
    for (run, m) in runs {
        let Some(s) = method(&m.score, "cdm").or(m.score.methods.first()) else {
            continue;
        };
        let truth = s.found + s.missed;
        let _ = writeln!(
            md,
            "| {} | {truth} | {} ({:.1} %) | {} ({:.1} %) | {} ({:.1} %) | {} |",
            run.experiment.name,
            s.found,
            100.0 * s.found as f64 / truth.max(1) as f64,
            s.missed,
            100.0 * s.missed as f64 / truth.max(1) as f64,
            s.spurious,
            100.0 * s.spurious as f64 / truth.max(1) as f64,
            s.spurious_fn_share
                .map_or("-".into(), |x| format!("{:.1} %", 100.0 * x))
        );
        checks.push(Check::required(
            format!("{}: true contacts found, fraction", run.experiment.name),
            s.found as f64 / truth.max(1) as f64,
            Limit::AtLeast(0.9),
        ));
        let spurious = s.spurious as f64 / truth.max(1) as f64;
        checks.push(Check::required(
            format!(
                "{}: spurious contacts, fraction of the true",
                run.experiment.name
            ),
            spurious,
            Limit::AtMost(0.25),
        ));
        // The paper's +-5 % tolerance on wrong contacts, on the load CDM puts on the
        // spurious ones rather than their count: a spurious contact left unloaded is harmless.
        if let (Some(share), "cdm") = (s.spurious_fn_share, s.method.as_str()) {
            checks.push(Check::target(
                format!(
                    "{}: spurious contacts, share of the CDM normal force they carry",
                    run.experiment.name
                ),
                share,
                Limit::AtMost(0.05),
            ));
        }
    }
    md.push('\n');
}

/// The regression guards of CDM from pixels: (r_n at least, sigma_yy error at most), per
/// profile. The 1852-grain scenes are far below the 200-grain ones: their CDM solutions stall
/// further from a static state (see the text).
fn cdm_limits(quick: bool) -> (f64, f64) {
    if quick { (0.8, 0.01) } else { (0.55, 0.15) }
}

fn force_table(md: &mut String, checks: &mut Vec<Check>, runs: &[(Run, Measured)], quick: bool) {
    md.push_str(
        "**Forces** on the matched contacts (means over states; error = the mean over contacts \
         of the absolute difference fn - fn_true over the state's mean true fn). For scale, CDM on the MD truth's own geometry (issue 4, kappa = 1000, a \
         standard solver): r_n 0.88, r_t 0.79, error 0.23.\n\n\
         | test | method | r_n | r_t | error | Weber stress error |\n|---|---|---|---|---|---|\n",
    );
    for (run, m) in runs {
        let name = &run.experiment.name;
        for s in &m.score.methods {
            let show = |x: Option<f64>| x.map_or("-".into(), number);
            let _ = writeln!(
                md,
                "| {name} | {} | {} | {} | {} | {} |",
                s.method.to_uppercase(),
                show(s.r_fn),
                show(s.r_ft),
                show(s.fn_error_mean),
                show(s.stress_error)
            );
        }
        if let Some(s) = method(&m.score, "cdm") {
            checks.push(Check::required(
                format!("{name}: CDM r_n from pixels"),
                s.r_fn.unwrap_or(f64::NAN),
                Limit::AtLeast(cdm_limits(quick).0),
            ));
            checks.push(
                Check::target(
                    format!("{name}: CDM r_n from pixels, as on MD geometry"),
                    s.r_fn.unwrap_or(f64::NAN),
                    Limit::AtLeast(0.88),
                )
                .paper("0.88 (MD geometry, kappa 1000)"),
            );
        }
    }
    md.push_str(
        "\nCEM from pixels is poor, as expected of incremental CEM on measured \
         displacements: a relative displacement error of a few 1e-3 px per picture is \
         k_n x 1e-7 m, tens of newtons per step against a mean fn of about 600 N, and it \
         accumulates from picture to picture; the k_n calibrated on those forces is off too. \
         It also starts from zero forces at the first picture (the incremental law knows no \
         force built before it), while both tests start under the isotropic pressure \
         (docs/STAGES.md, Forces: seeded with CDM's forces of the first picture, CEM still \
         loses them within a few pictures). CDM needs only the geometry and the loads.\n\n",
    );
}

/// CDM on the biaxial test's MD geometry beside CDM from its pictures.
fn reference_row(md: &mut String, checks: &mut Vec<Check>, biaxial: &Measured, r: &ScoreSummary) {
    let (Some(md_geo), Some(px)) = (method(r, "cdm"), method(&biaxial.score, "cdm")) else {
        return;
    };
    let show = |x: Option<f64>| x.map_or("-".into(), number);
    let (r_md, r_px) = (md_geo.r_fn.unwrap_or(f64::NAN), px.r_fn.unwrap_or(f64::NAN));
    let converged = biaxial
        .states
        .iter()
        .filter(|s| s.cdm_converged == Some(true))
        .count();
    let states = biaxial.states.len();
    let verdict = if r_px >= r_md - 0.01 {
        "as good as on the MD geometry: here the solver, not the pictures, sets the \
         accuracy"
            .to_string()
    } else {
        format!(
            "the difference is what detection, tracking and contact detection cost (an \
             undetected grain leaves a hole in the force network and a misplaced one wrong \
             contacts; where no static solution exists on the detected network CDM stalls \
             short of one and says so: here it converged on {converged} of {states} states, \
             `cdm_converged` and the load error in `states.csv`)"
        )
    };
    let _ = writeln!(
        md,
        "Reference: the same CDM settings on the biaxial test's MD geometry (`truth/grains.csv` \
         as input, every grain at its true place): r_n {}, r_t {}, error {}, Weber stress \
         error {}. From the pictures CDM reaches r_n {}: {verdict}.\n",
        show(md_geo.r_fn),
        show(md_geo.r_ft),
        show(md_geo.fn_error_mean),
        show(md_geo.stress_error),
        show(px.r_fn)
    );
    let range = |f: fn(&crate::report::states::StateRow) -> Option<f64>| {
        let v: Vec<f64> = biaxial.states.iter().filter_map(f).collect();
        let lo = v.iter().copied().fold(f64::INFINITY, f64::min);
        let hi = v.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        (!v.is_empty()).then(|| (v.iter().sum::<f64>() / v.len() as f64, lo, hi))
    };
    if let (Some((beta, lo, hi)), Some((_, kn_lo, kn_hi))) = (
        range(|s| s.cdm_overlap_beta),
        range(|s| s.cdm_overlap_kn_n_m),
    ) {
        let _ = writeln!(
            md,
            "The overlap start trusted the overlaps measured on the pictures with a shrinkage \
             beta of {beta:.2} on average over the biaxial states ({lo:.2}-{hi:.2}; 0 would be \
             the compatible forces, 1 the overlaps fully), and calibrated k_n from them at \
             {kn_lo:.3e}-{kn_hi:.3e} N/m (`cdm_overlap_kn_n_m`; the MD's k_n is {:.3e}).\n",
            biaxial.md_kn
        );
    }
    checks.push(Check::target(
        "biaxial: CDM r_n from pixels within 0.05 of r_n on the MD geometry (difference)",
        r_md - r_px,
        Limit::AtMost(0.05),
    ));
}

fn figures(ctx: &Context, md: &mut String, runs: &[(Run, Measured)]) -> anyhow::Result<()> {
    let (biaxial, oedo) = (&runs[0].0, &runs[1].0);
    md.push_str(&show(
        ctx,
        biaxial,
        "pearson.png",
        "pixels_biaxial_pearson.png",
        "Biaxial test from pixels: Pearson r of fn (solid) and ft (dashed) against strain",
    )?);
    md.push('\n');
    let peak = oedo
        .experiment
        .report
        .map_states
        .as_ref()
        .map_or(0, |s| s[0]);
    md.push_str(&show(
        ctx,
        oedo,
        "stress_evolution.png",
        "pixels_oedometric_stress.png",
        "Oedometric cycle from pixels (paper Fig. 10): machine stresses and the Weber stresses of CEM and CDM",
    )?);
    md.push('\n');
    md.push_str(&show(
        ctx,
        oedo,
        "equilibrium_cdf.png",
        "pixels_oedometric_equilibrium_cdf.png",
        "Oedometric cycle from pixels (paper Fig. 11): CDF of the distance from equilibrium, last state",
    )?);
    md.push('\n');
    md.push_str(&show_map(
        ctx,
        oedo,
        &format!("force_chains_cdm_state{peak:04}.png"),
        "pixels_oedometric_chains_cdm.png",
        &format!("Oedometric peak (state {peak}) from pixels (paper Fig. 12): CDM force chains"),
    )?);
    md.push('\n');
    Ok(())
}

fn oedometric(md: &mut String, checks: &mut Vec<Check>, m: &Measured, quick: bool) {
    let cdm = stress_curve_error(&m.states, true);
    let cem = stress_curve_error(&m.states, false);
    let eq = |f: fn(&crate::report::states::StateRow) -> Option<f64>| {
        let v: Vec<f64> = m.states.iter().filter_map(f).collect();
        v.iter().sum::<f64>() / v.len().max(1) as f64
    };
    let (eq_cdm, eq_cem) = (
        eq(|s| s.equilibrium_mean_cdm),
        eq(|s| s.equilibrium_mean_cem),
    );
    let _ = writeln!(
        md,
        "Oedometric cycle: the mean relative error of sigma_yy against the machine's is {:.2} % for \
         CDM and {:.2} % for CEM (k_n calibrated at the peak); the mean distance from \
         equilibrium is {} for CDM and {} for CEM (paper: 0.003 +- 0.006 for CDM; CEM is not \
         in equilibrium by construction).\n",
        100.0 * cdm,
        100.0 * cem,
        number(eq_cdm),
        number(eq_cem)
    );
    checks.push(Check::required(
        "oedometric: CDM sigma_yy against the machine's, mean relative error",
        cdm,
        Limit::AtMost(cdm_limits(quick).1),
    ));
    checks.push(Check::target(
        "oedometric: CDM sigma_yy against the machine's, issue 4 (0.1 %)",
        cdm,
        Limit::AtMost(1e-3),
    ));
    checks.push(
        Check::target(
            "oedometric: CDM mean distance from equilibrium",
            eq_cdm,
            Limit::AtMost(1e-4),
        )
        .paper("0.003 +- 0.006"),
    );
}

/// The force-uncertainty part: does CDM's spread over re-drawn geometry rank its errors?
fn spread(
    ctx: &Context,
    md: &mut String,
    checks: &mut Vec<Check>,
    runs: &[(Run, Measured)],
) -> anyhow::Result<()> {
    let series = spread_table(md, checks, runs);
    md.push('\n');
    md.push_str(&spread_figure(ctx, &series)?);
    md.push('\n');
    Ok(())
}

/// The table of errors by spread, with its checks; returns each run's error per spread decile.
fn spread_table(
    md: &mut String,
    checks: &mut Vec<Check>,
    runs: &[(Run, Measured)],
) -> Vec<(String, Vec<(f64, f64)>)> {
    md.push_str(
        "**Force uncertainty (beyond the paper).** Each state is solved again \
         `cdm.uncertainty_runs` times, each time on a geometry re-drawn within the measurement \
         error (centres and radii moved so that a gap scatters by `gap_sigma_px`, contacts \
         detected again, the same start, a random sweep order; `pipeline::uncertainty`); the \
         standard deviation of fn over those solutions is `fn_spread_n` in `contacts.csv`. Does it say which forces to trust? Contacts ranked \
         by spread (both normalised by the state's mean true fn):\n\n\
         | test | contacts | Pearson r (spread, error) | error, lowest-spread quarter | error, highest-spread quarter | mean spread | mean error |\n\
         |---|---|---|---|---|---|---|\n",
    );
    let mut series = Vec::new();
    for (run, m) in runs.iter().filter(|(_, m)| !m.spread.is_empty()) {
        let name = &run.experiment.name;
        let s: Vec<f64> = m.spread.iter().map(|p| p.spread).collect();
        let e: Vec<f64> = m.spread.iter().map(|p| p.error).collect();
        let r = pearson(&s, &e).unwrap_or(f64::NAN);
        let q = error_by_spread(&m.spread, 4);
        let (low, high) = (
            q.first().map_or(f64::NAN, |b| b.1),
            q.last().map_or(f64::NAN, |b| b.1),
        );
        let _ = writeln!(
            md,
            "| {name} | {} | {} | {} | {} | {} | {} |",
            m.spread.len(),
            number(r),
            number(low),
            number(high),
            number(s.iter().sum::<f64>() / s.len().max(1) as f64),
            number(e.iter().sum::<f64>() / e.len().max(1) as f64)
        );
        checks.push(Check::target(
            format!("{name}: error of the highest-spread quarter over the lowest's"),
            high / low,
            Limit::AtLeast(1.5),
        ));
        series.push((name.clone(), error_by_spread(&m.spread, 10)));
    }
    md.push_str(
        "\nThe spread propagates the geometry's measurement error (which near pairs are \
         contacts, the normals, the lever arms) and the indeterminacy the sweep order samples; \
         it cannot see a grain detection missed or misplaced by more than the error, so it \
         ranks the errors only as far as they come from those, and it is a lower bound, not an \
         error bar (the mean spread against the mean error is in the table; docs/STAGES.md \
         compares it with the spread over random orders alone).\n",
    );
    series
}

/// The figure of error against spread per decile, with the diagonal error = spread.
fn spread_figure(ctx: &Context, series: &[(String, Vec<(f64, f64)>)]) -> anyhow::Result<String> {
    let (path, fig) = ctx.figure(
        "pixels_spread_error.png",
        "CDM force spread over re-drawn geometry against the actual error, per spread decile",
    )?;
    let xy: Vec<(Vec<f64>, Vec<f64>)> = series
        .iter()
        .map(|(_, b)| {
            (
                b.iter().map(|p| p.0).collect(),
                b.iter().map(|p| p.1).collect(),
            )
        })
        .collect();
    let top = xy
        .iter()
        .flat_map(|(x, _)| x.iter().copied())
        .fold(0.0, f64::max);
    let diagonal = [0.0, top];
    let colours = [plots::CDM, plots::CEM];
    let mut lines: Vec<Series> = series
        .iter()
        .zip(&xy)
        .zip(colours)
        .map(|(((name, _), (x, y)), colour)| Series {
            label: name.clone(),
            x,
            y,
            colour,
            width: 2,
            dashed: false,
            markers: true,
        })
        .collect();
    lines.push(Series {
        label: "error = spread".into(),
        x: &diagonal,
        y: &diagonal,
        colour: plots::MACHINE,
        width: 1,
        dashed: true,
        markers: false,
    });
    plots::line_chart(
        &path,
        &LineChart {
            title: "CDM from pixels: error against spread (deciles)",
            x_label: "spread of fn over re-drawn geometry / <fn_true>",
            y_label: "mean |fn - fn_true| / <fn_true>",
            series: lines,
            y_range: None,
            log_x: false,
            log_y: false,
            legend: SeriesLabelPosition::UpperLeft,
        },
    )?;
    Ok(fig)
}
