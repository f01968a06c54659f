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
//!
//! Beyond the paper too: the fabric and force anisotropies of `fabric.csv` against the truth's,
//! the strong and weak force networks, the distribution of the normal forces, and the
//! oedometric test with its lateral walls held fixed (the lateral stress inferred).
//!
//! Files: `scoring` (grains and spreads against the truth), `thresholds` (CDM on the detected
//! geometry, the reference row and the gap-threshold study), `page` (text and tables),
//! `figures`, `anisotropy`, `force_networks`, `distribution`, `fixed_walls`; this one runs the
//! tests and assembles the section.

mod anisotropy;
mod distribution;
mod figures;
mod fixed_walls;
mod force_networks;
mod page;
mod scoring;
mod thresholds;

use super::{Context, Section};
use crate::config::{Campaign, Experiment};
use crate::io::tables::{ContactRow, GrainRow, MachineRow, TruthContactRow, read_csv};
use crate::pipeline::campaign::write_resolved_config;
use crate::pipeline::progress::{Progress, Verbosity};
use crate::pipeline::run::run_experiment;
use crate::score::ScoreSummary;
use crate::synth::config::SynthConfig;
use anisotropy::anisotropy;
use distribution::distribution;
use figures::{figures, spread};
use fixed_walls::{fixed_walls_study, fixed_walls_table};
use force_networks::force_networks;
use page::{contact_table, force_table, grain_table, intro, oedometric, reference_row};
use scoring::{GrainScore, SpreadError, grain_spread_errors, score_grains, spread_errors};
use std::path::{Path, PathBuf};
use thresholds::{md_geometry, threshold_study, threshold_table};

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

/// What one test measured.
struct Measured {
    grains: GrainScore,
    score: ScoreSummary,
    spread: Vec<SpreadError>,
    /// The same for each grain's p (`grain_stress.csv`).
    grain_spread: Vec<SpreadError>,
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
        grain_spread: grain_spread_errors(
            &read_csv(&run.results.join("grain_stress.csv"))?,
            &truth_contacts,
            &grains,
            &truth_grains,
            run.experiment.rod_length_m,
        ),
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
    fixed_walls_table(
        &mut md,
        &mut checks,
        &fixed_walls_study(&campaign, &runs[1].0)?,
    );
    let evolutions = anisotropy(ctx, &mut md, &mut checks, &runs)?;
    force_networks(ctx, &mut md, &mut checks, &runs, &evolutions)?;
    distribution(ctx, &mut md, &mut checks, &runs[0].0)?;
    spread(ctx, &mut md, &mut checks, &runs)?;
    Ok(Section {
        title: "4. End to end from pixels".into(),
        markdown: md,
        checks,
        seconds: 0.0,
    })
}
