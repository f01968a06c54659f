//! Ground truth: synthetic experiments made by an MD simulation of rod assemblies.
//! This stage never calls the methods it judges.
//!
//! `grainforce synth SYNTH.toml --out DIR` ([`run`]): place the disks ([`packing`]), compress
//! them isotropically to a static state ([`protocols::isotropic`]), fix the camera on it, then
//! load (biaxial or oedometric, [`protocols::Loading`]) and record a snapshot every strain
//! increment ([`mod@snapshot`]): `machine.csv`, `truth/grains.csv`, `truth/contacts.csv`,
//! `truth/states.csv`, with a checkpoint after each so an interrupted run resumes where it
//! stopped.

pub mod config;
pub mod dem;
pub mod packing;
pub mod protocols;
pub mod render;
pub mod snapshot;

use std::path::Path;
use std::time::Instant;

use config::{ConfigError, SynthConfig};
use dem::Dem;
use protocols::{IsotropicReport, Loading, NotStatic};
use snapshot::{Camera, Checkpoint, CheckpointError, Recorder};

/// Steps between two progress lines of the isotropic preparation.
const LOG_EVERY: u64 = 50_000;

/// Why a synthetic experiment failed.
#[derive(Debug, thiserror::Error)]
pub enum SynthError {
    #[error(transparent)]
    Config(#[from] ConfigError),
    #[error(transparent)]
    Placement(#[from] packing::PlacementError),
    #[error(transparent)]
    NotStatic(#[from] NotStatic),
    #[error(transparent)]
    Io(#[from] crate::io::IoError),
    #[error(transparent)]
    Checkpoint(#[from] CheckpointError),
    #[error(transparent)]
    Picture(#[from] crate::io::image::PictureError),
    #[error("{message}")]
    Lens { message: String },
    #[error(
        "{dir}: holds a run of a different configuration; use another --out folder or delete \
         {dir}/checkpoint.bin to start over"
    )]
    OtherRun { dir: String },
}

/// Limits of one invocation.
#[derive(Debug, Clone, Copy, Default)]
pub struct SynthOptions {
    /// Stop after recording this many new snapshots (the run resumes later from its checkpoint).
    pub max_snapshots: Option<usize>,
}

/// What a run did.
#[derive(Debug, Clone, PartialEq)]
pub struct SynthSummary {
    /// The isotropic preparation, when this invocation did it.
    pub isotropic: Option<IsotropicReport>,
    /// Wall-clock seconds of the isotropic preparation and of the loading in this invocation.
    pub prepare_seconds: f64,
    pub loading_seconds: f64,
    /// Snapshots recorded by this invocation, and in all.
    pub new_snapshots: usize,
    pub states: usize,
    /// Whether the loading is complete.
    pub finished: bool,
}

/// The MD state, loading and recorder of a run in progress.
struct Run {
    dem: Dem,
    loading: Loading,
    camera: Camera,
    recorder: Recorder,
}

/// Time step and skin of a config.
fn integration(cfg: &SynthConfig, disks: &[dem::Disk]) -> (f64, f64) {
    let c = &cfg.toml.contact;
    let dt = c.dt_fraction * dem::critical_time(disks, c.k_n_n_per_m);
    let d_min = disks
        .iter()
        .map(|d| 2.0 * d.radius)
        .fold(f64::INFINITY, f64::min);
    (dt, c.skin_fraction * d_min)
}

/// Place, compress isotropically, fix the camera: the state 0 of a fresh run.
fn prepare(cfg: &SynthConfig, dir: &Path) -> Result<(Run, IsotropicReport), SynthError> {
    let disks = cfg.disks();
    let p = &cfg.toml.packing;
    let walls = packing::initial_box(&disks, p.initial_packing_fraction, p.aspect_ratio);
    let centres = packing::place(&disks, &walls, cfg.toml.seed)?;
    let (dt, skin) = integration(cfg, &disks);
    let mut dem = Dem::new(&disks, &centres, walls, cfg.law(), dt, skin);
    let area: f64 = disks
        .iter()
        .map(|d| std::f64::consts::PI * d.radius * d.radius)
        .sum();
    let mut log = |dem: &Dem, r: &IsotropicReport| {
        if r.steps.is_multiple_of(LOG_EVERY) {
            eprintln!(
                "isotropic: {} steps, phi {:.4}, unbalanced ratio {:.2e} (max {:.2e}), wall \
                 stress error {:.2e}",
                r.steps,
                area / dem.walls().area(),
                r.unbalanced_ratio,
                r.max_unbalanced_ratio,
                r.stress_error
            );
        }
    };
    let report = protocols::isotropic(&mut dem, cfg, &mut log)?;
    let (camera, shift) = Camera::fit(&dem.walls(), &cfg.toml.camera);
    camera.write_lens(dir)?;
    dem.translate(shift);
    let loading = Loading::new(&dem, cfg);
    let extension = cfg
        .toml
        .render
        .as_ref()
        .map_or("png", |r| r.format.extension());
    let recorder = Recorder::new(dir, extension);
    Ok((
        Run {
            dem,
            loading,
            camera,
            recorder,
        },
        report,
    ))
}

/// Continue the run checkpointed in `dir`, after checking it was made from the same config.
fn resume(cfg: &SynthConfig, cp: Checkpoint, dir: &Path) -> Result<Run, SynthError> {
    let stored = SynthConfig::parse(
        &cp.config_text,
        &Checkpoint::path(dir).display().to_string(),
    )?;
    if stored != *cfg {
        return Err(SynthError::OtherRun {
            dir: dir.display().to_string(),
        });
    }
    let disks = cfg.disks();
    let (dt, skin) = integration(cfg, &disks);
    cp.recorder.truncate_tables()?;
    Ok(Run {
        dem: Dem::from_state(&disks, cfg.law(), dt, skin, &cp.dem),
        loading: cp.loading,
        camera: cp.camera.with_lens(&cfg.toml.camera),
        recorder: cp.recorder,
    })
}

/// Render a recorded state's picture into `images/` (the renderer is parallel over rows).
fn picture(
    recorded: &snapshot::Recorded,
    camera: &Camera,
    opts: &render::RenderOptions,
    dir: &Path,
) -> Result<(), SynthError> {
    let scene = render::Scene {
        grains: recorded
            .grains
            .iter()
            .enumerate()
            .map(|(id, g)| render::SceneGrain {
                id: id as u64,
                centre: g.centre,
                radius: g.radius,
                theta: g.theta,
            })
            .collect(),
        walls: Some(recorded.walls),
        frame: camera.frame,
        width_px: camera.width_px,
        height_px: camera.height_px,
        picture_index: recorded.state as u64,
    };
    let pic = render::render(&scene, opts);
    render::write_picture(&dir.join("images").join(&recorded.image), &pic, opts)?;
    Ok(())
}

/// Record the current state (tables, picture), then checkpoint. The neighbour list is
/// rebuilt first so that a resumed run continues from exactly the state an uninterrupted one
/// does.
fn snapshot(run: &mut Run, cfg: &SynthConfig, text: &str) -> Result<(), SynthError> {
    run.dem.rebuild();
    let recorded = run
        .recorder
        .record(&run.dem, cfg, &run.loading, &run.camera)?;
    if let Some(opts) = &cfg.toml.render {
        picture(&recorded, &run.camera, opts, &run.recorder.dir)?;
    }
    Checkpoint {
        config_text: text.to_string(),
        dem: run.dem.state(),
        loading: run.loading,
        camera: run.camera,
        recorder: run.recorder.clone(),
    }
    .save()?;
    Ok(())
}

/// Make (or continue) the synthetic experiment of the TOML text `text` in `dir`.
pub fn run_text(
    text: &str,
    name: &str,
    dir: &Path,
    opts: SynthOptions,
) -> Result<SynthSummary, SynthError> {
    let cfg = SynthConfig::parse(text, name)?;
    let started = Instant::now();
    let (mut run, isotropic) = match Checkpoint::load(dir)? {
        Some(cp) => (resume(&cfg, cp, dir)?, None),
        None => {
            let (run, report) = prepare(&cfg, dir)?;
            (run, Some(report))
        }
    };
    let prepare_seconds = started.elapsed().as_secs_f64();
    let loading_started = Instant::now();
    let limit = opts.max_snapshots.unwrap_or(usize::MAX);
    let mut new_snapshots = 0;
    if isotropic.is_some() && new_snapshots < limit {
        crate::io::atomic_write(&dir.join("synth.toml"), |w| w.write_all(text.as_bytes()))?;
        snapshot(&mut run, &cfg, text)?;
        new_snapshots += 1;
    }
    let every = cfg.toml.snapshots.every as usize;
    while !run.loading.finished && new_snapshots < limit {
        for _ in 0..every {
            run.loading.advance(&mut run.dem);
            if run.loading.finished {
                break;
            }
        }
        snapshot(&mut run, &cfg, text)?;
        new_snapshots += 1;
    }
    Ok(SynthSummary {
        isotropic,
        prepare_seconds,
        loading_seconds: loading_started.elapsed().as_secs_f64(),
        new_snapshots,
        states: run.recorder.next_state,
        finished: run.loading.finished,
    })
}

/// Whether `dir` holds a finished run of the TOML file `config` (nothing is written: several
/// readers may share a finished experiment).
pub fn is_finished(config: &Path, dir: &Path) -> Result<bool, SynthError> {
    let name = config.display().to_string();
    let text = std::fs::read_to_string(config).map_err(|source| ConfigError::Read {
        path: name.clone(),
        source,
    })?;
    let cfg = SynthConfig::parse(&text, &name)?;
    Ok(match Checkpoint::load(dir)? {
        Some(cp) => {
            let stored = SynthConfig::parse(&cp.config_text, &name)?;
            cp.loading.finished && stored == cfg
        }
        None => false,
    })
}

/// [`run_text`] on a TOML file.
pub fn run(config: &Path, dir: &Path, opts: SynthOptions) -> Result<SynthSummary, SynthError> {
    let name = config.display().to_string();
    let text = std::fs::read_to_string(config).map_err(|source| ConfigError::Read {
        path: name.clone(),
        source,
    })?;
    run_text(&text, &name, dir, opts)
}
