//! The grainforce command line: parse, call the library, map errors to exit codes.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Context;
use clap::{Parser, Subcommand};
use grainforce::config::Campaign;
use grainforce::pipeline::campaign::{closing_report, run_campaign};
use grainforce::pipeline::progress::{Progress, Verbosity};
use grainforce::pipeline::run::run_experiment;
use grainforce::validate::{ValidateOptions, ValidationConfig};

/// Contact forces from speckled photographs of 2D granular assemblies.
#[derive(Parser)]
#[command(version, about)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// A synthetic experiment: MD ground truth, machine.csv and pictures in DIR.
    Synth {
        /// The synth TOML (see config/synth_*.toml).
        config: PathBuf,
        /// Output folder; a run interrupted there resumes from its checkpoint.
        #[arg(long)]
        out: PathBuf,
        /// Stop after recording this many new snapshots (resume later with the same command).
        #[arg(long)]
        max_snapshots: Option<usize>,
    },
    /// The pipeline on a campaign: results in OUT/<experiment>/ (OUT from the TOML or --out).
    Run {
        /// The campaign TOML (see config/sample.toml).
        campaign: PathBuf,
        /// Output folder, instead of the campaign's `out`.
        #[arg(long)]
        out: Option<PathBuf>,
        /// No progress bars.
        #[arg(long, conflicts_with = "verbose")]
        quiet: bool,
        /// Stage timings as they finish.
        #[arg(long)]
        verbose: bool,
    },
    /// The validation report: writes the page and figures named in the config (issue 6).
    Validate {
        /// The validation TOML (config/validation.toml).
        config: PathBuf,
        /// Small scenes (CI's regression guard, a few minutes) instead of the paper's cases.
        #[arg(long)]
        quick: bool,
        /// Run only these sections (comma-separated; cached ones still appear on the page).
        #[arg(long, value_delimiter = ',')]
        only: Vec<String>,
        /// Recompute these sections even when cached (comma-separated).
        #[arg(long, value_delimiter = ',')]
        fresh: Vec<String>,
        /// Recompute every section.
        #[arg(long)]
        fresh_all: bool,
        /// Write the page, figures/ and work/ into this folder instead of the config's paths.
        #[arg(long)]
        out: Option<PathBuf>,
    },
    /// Score a result folder against a synthetic experiment's truth (writes score.csv).
    Score {
        /// An experiment's result folder (holds contacts.csv and grains.csv).
        result_dir: PathBuf,
        /// The truth folder (holds contacts.csv and grains.csv of the MD).
        #[arg(long)]
        truth: PathBuf,
    },
}

fn run(campaign: PathBuf, out: Option<PathBuf>, verbosity: Verbosity) -> anyhow::Result<ExitCode> {
    let mut c = Campaign::load(&campaign)?;
    if let Some(out) = out {
        c = c.with_out(&out);
    }
    let progress = Progress::new(verbosity);
    let outcomes = run_campaign(&c, |e, dir| run_experiment(&c, e, dir, &progress));
    let (report, code) = closing_report(&outcomes);
    print!("{report}");
    Ok(ExitCode::from(code as u8))
}

fn score(result_dir: PathBuf, truth: PathBuf) -> anyhow::Result<ExitCode> {
    let s = grainforce::score::score(&result_dir, &truth)
        .with_context(|| format!("score {} --truth {}", result_dir.display(), truth.display()))?;
    print!("{s}");
    println!("written {}", result_dir.join("score.csv").display());
    Ok(ExitCode::SUCCESS)
}

fn validate(config: PathBuf, opts: ValidateOptions) -> anyhow::Result<ExitCode> {
    let c = ValidationConfig::load(&config)?;
    let s = grainforce::validate::run(&c, &opts)?;
    println!(
        "written {} ({} sections, {} targets not met)",
        s.doc.display(),
        s.sections,
        s.unmet_targets
    );
    for f in &s.failed_sections {
        println!("section FAILED: {f} (see the page; run again to retry it)");
    }
    for f in &s.failed_required {
        println!("required check FAILED: {f}");
    }
    let ok = s.failed_sections.is_empty() && s.failed_required.is_empty();
    Ok(if ok {
        ExitCode::SUCCESS
    } else {
        ExitCode::from(1)
    })
}

fn synth(config: PathBuf, out: PathBuf, max_snapshots: Option<usize>) -> anyhow::Result<()> {
    let opts = grainforce::synth::SynthOptions { max_snapshots };
    let s = grainforce::synth::run(&config, &out, opts)
        .with_context(|| format!("synth {} --out {}", config.display(), out.display()))?;
    if let Some(iso) = s.isotropic {
        eprintln!(
            "isotropic state: {} steps in {:.1} s, unbalanced ratio {:.2e} (max {:.2e})",
            iso.steps, s.prepare_seconds, iso.unbalanced_ratio, iso.max_unbalanced_ratio
        );
    }
    eprintln!(
        "{} new snapshots ({} in all) in {:.1} s; {}",
        s.new_snapshots,
        s.states,
        s.loading_seconds,
        if s.finished {
            "finished"
        } else {
            "not finished: run again to resume"
        }
    );
    Ok(())
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Synth {
            config,
            out,
            max_snapshots,
        } => synth(config, out, max_snapshots).map(|()| ExitCode::SUCCESS),
        Command::Run {
            campaign,
            out,
            quiet,
            verbose,
        } => {
            let v = match (quiet, verbose) {
                (true, _) => Verbosity::Quiet,
                (_, true) => Verbosity::Verbose,
                _ => Verbosity::Normal,
            };
            run(campaign, out, v)
        }
        Command::Score { result_dir, truth } => score(result_dir, truth),
        Command::Validate {
            config,
            quick,
            only,
            fresh,
            fresh_all,
            out,
        } => validate(
            config,
            ValidateOptions {
                quick,
                fresh,
                fresh_all,
                only,
                out,
            },
        ),
    };
    match result {
        Ok(code) => code,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::FAILURE
        }
    }
}
