//! The grainforce command line: parse, call the library, map errors to exit codes.

use clap::Parser;

/// Contact forces from speckled photographs of 2D granular assemblies.
#[derive(Parser)]
#[command(version, about)]
struct Cli {}

fn main() {
    let _cli = Cli::parse();
}
