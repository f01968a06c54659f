//! The report's plots, after the paper's figures: force-chain maps (Fig. 12), stress
//! evolution of machine and Weber stresses (Fig. 10), CDF of the distance from equilibrium
//! (Fig. 11), Pearson r of fn and ft against strain (Figs. 2-5), a grain displacement /
//! rotation field, a per-grain stress map and rose diagrams of the contacts' directions and
//! forces (beyond the paper).
//!
//! Inputs are plain data in SI units and the physical frame; a non-finite number means
//! "missing" (a state a method did not solve, a lost grain) and is left out or drawn grey,
//! never plotted as a value. Maps keep the walls' aspect ratio: one scale in px per metre.
//!
//! Three files: `maps` (force chains, displacement fields and stress maps in the physical frame), `charts`
//! (curves) and `rose` (polar histograms), re-exported here.

mod charts;
mod maps;
mod rose;

pub use charts::{
    LineChart, MethodPearson, MethodStress, MethodValues, Series, empirical_cdf, equilibrium_cdf,
    force_distribution, line_chart, pearson_evolution, stress_evolution,
};
pub use maps::{
    Backdrop, ChainMap, Field, FieldGrain, MARKED, PLACED, STRESS_MAP_TOP, Segment, StressGrain,
    StressMap, branch_segments, displacement_field, force_chain_map, grain_stress_map,
};
use plotters::prelude::RGBColor;
pub use rose::{ROSE_BINS, Rose, rose_diagram};

/// Colours of the sources, shared by all plots so a method looks the same everywhere.
pub const MACHINE: [u8; 3] = [0, 0, 0];
pub const CEM: [u8; 3] = [31, 119, 180];
pub const CDM: [u8; 3] = [214, 39, 40];
/// The stress on fixed walls from the measured overlaps (`mechanics::overlap_stress`).
pub const OVERLAPS: [u8; 3] = [148, 103, 189];
pub const TRUTH: [u8; 3] = [44, 160, 44];

/// Size of the charts (px).
pub const CHART_SIZE: (u32, u32) = (1000, 700);

fn rgb(c: [u8; 3]) -> RGBColor {
    RGBColor(c[0], c[1], c[2])
}
