//! The section's figures: the pipeline's own plots shown from its results, the force-chain
//! map over the picture, the grains' stress map beside the truth's, and the force spread
//! against the actual error.

use super::scoring::{error_by_spread, truth_stress_grains};
use super::{Measured, Run};
use crate::io::tables::{MachineRow, read_csv};
use crate::report::plots::{self, LineChart, Series};
use crate::score::pearson;
use crate::validate::{Check, Context, Limit, number};
use plotters::chart::SeriesLabelPosition;
use std::fmt::Write as _;
use std::path::Path;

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
fn show_map(ctx: &Context, source: &Path, file: &str, caption: &str) -> anyhow::Result<String> {
    let (path, md) = ctx.figure(file, caption)?;
    let map = image::open(source)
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

pub(super) fn figures(
    ctx: &Context,
    md: &mut String,
    runs: &[(Run, Measured)],
) -> anyhow::Result<()> {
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
    let plot = |name: &str| oedo.results.join("plots").join(name);
    md.push_str(&show_map(
        ctx,
        &plot(&format!("force_chains_cdm_state{peak:04}.png")),
        "pixels_oedometric_chains_cdm.png",
        &format!("Oedometric peak (state {peak}) from pixels (paper Fig. 12): CDM force chains"),
    )?);
    md.push('\n');
    md.push_str(&show_map(
        ctx,
        &plot(&format!("grain_stress_cdm_state{peak:04}.png")),
        "pixels_oedometric_grain_stress_cdm.png",
        &format!(
            "Oedometric peak (state {peak}) from pixels: CDM's mean stress per grain (grain_stress.csv; white 0, dark red 3x the grains' mean)"
        ),
    )?);
    md.push('\n');
    md.push_str(&truth_stress_map(ctx, oedo, peak)?);
    md.push('\n');
    Ok(())
}

/// The truth's stress map of a run's state, drawn as the pipeline draws its own.
fn truth_stress_map(ctx: &Context, run: &Run, state: usize) -> anyhow::Result<String> {
    let truth = run.scene.join("truth");
    let grains = truth_stress_grains(
        &read_csv(&truth.join("contacts.csv"))?,
        &read_csv(&truth.join("grains.csv"))?,
        state,
        run.experiment.rod_length_m,
    );
    let machine: Vec<MachineRow> = read_csv(&run.scene.join("machine.csv"))?;
    let walls = machine
        .get(state)
        .ok_or_else(|| anyhow::anyhow!("{}: no state {state}", run.scene.display()))?
        .walls();
    let title = format!(
        "{}, state {state}, the truth: mean stress per grain",
        run.experiment.name
    );
    // drawn full size beside the run's results folder, then scaled into the figures
    let source = run
        .results
        .with_file_name(format!("{}_truth_grain_stress.png", run.experiment.name));
    let map = plots::StressMap {
        title: &title,
        walls,
        grains: &grains,
        width_px: 900,
    };
    plots::grain_stress_map(&source, &map)?;
    show_map(
        ctx,
        &source,
        "pixels_oedometric_grain_stress_truth.png",
        "The same state's truth, drawn the same way from the MD's forces",
    )
}

/// The force-uncertainty part: does CDM's spread over re-drawn geometry rank its errors?
pub(super) fn spread(
    ctx: &Context,
    md: &mut String,
    checks: &mut Vec<Check>,
    runs: &[(Run, Measured)],
) -> anyhow::Result<()> {
    let series = spread_table(md, checks, runs);
    grain_spread_table(md, checks, runs);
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

/// The grains' table of errors by spread of p (`grain_stress.csv`), with its check.
fn grain_spread_table(md: &mut String, checks: &mut Vec<Check>, runs: &[(Run, Measured)]) {
    md.push_str(
        "\nThe same members give each grain's spread of p (`p_cdm_spread_pa` in \
         `grain_stress.csv`). The grains CDM loads (p above 5 % of the state's mean) ranked by \
         it, both normalised by the state's mean true p (for a normal error of that standard \
         deviation, the median error would be 0.67 spreads):\n\n\
         | test | grain-states | Pearson r (spread, error) | error, lowest-spread quarter | error, highest-spread quarter | mean spread | mean error | median error / spread |\n\
         |---|---|---|---|---|---|---|---|\n",
    );
    for (run, m) in runs.iter().filter(|(_, m)| !m.grain_spread.is_empty()) {
        let name = &run.experiment.name;
        let s: Vec<f64> = m.grain_spread.iter().map(|p| p.spread).collect();
        let e: Vec<f64> = m.grain_spread.iter().map(|p| p.error).collect();
        let q = error_by_spread(&m.grain_spread, 4);
        let (low, high) = (
            q.first().map_or(f64::NAN, |b| b.1),
            q.last().map_or(f64::NAN, |b| b.1),
        );
        let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len().max(1) as f64;
        let mut ratio: Vec<f64> = m
            .grain_spread
            .iter()
            .filter(|p| p.spread > 0.0)
            .map(|p| p.error / p.spread)
            .collect();
        ratio.sort_by(f64::total_cmp);
        let median = ratio.get(ratio.len() / 2).copied().unwrap_or(f64::NAN);
        let _ = writeln!(
            md,
            "| {name} | {} | {} | {} | {} | {} | {} | {} |",
            s.len(),
            number(pearson(&s, &e).unwrap_or(f64::NAN)),
            number(low),
            number(high),
            number(mean(&s)),
            number(mean(&e)),
            number(median)
        );
        checks.push(Check::target(
            format!("{name}: grains' p, error of the highest-spread quarter over the lowest's"),
            high / low,
            Limit::AtLeast(1.5),
        ));
    }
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
