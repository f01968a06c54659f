//! The grainforce command line: parse, call the library, map errors to exit codes.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Context;
use clap::{Parser, Subcommand};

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
        } => synth(config, out, max_snapshots),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::FAILURE
        }
    }
}
