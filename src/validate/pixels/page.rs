//! The section's text and tables: the tests, grains, contacts, forces against the reference
//! row, and the oedometric cycle's stresses, each with its checks.

use super::thresholds::threshold_text;
use super::{Measured, Run};
use crate::config::WarmStart;
use crate::score::ScoreSummary;
use crate::validate::{Check, Limit, number};
use std::fmt::Write as _;

/// Per method, the score's summary line (r_n, r_t, error), or None if it did not run.
pub(super) fn method<'a>(s: &'a ScoreSummary, m: &str) -> Option<&'a crate::score::MethodSummary> {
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
            let machine = s.sigma_yy_machine_pa?;
            Some((yy - machine).abs() / machine)
        })
        .collect();
    e.iter().sum::<f64>() / e.len().max(1) as f64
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

pub(super) fn intro(md: &mut String, runs: &[(Run, Measured)]) {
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

pub(super) fn grain_table(md: &mut String, checks: &mut Vec<Check>, runs: &[(Run, Measured)]) {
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

/// How the threshold is widened about the grains detection flagged (`contacts.flagged_margin_px`).
fn widening_text(margin_px: f64) -> String {
    if margin_px > 0.0 {
        format!(
            ", widened by {margin_px} px about the grains `detection.csv` flags \
             (`contacts.flagged_margin_px`)"
        )
    } else {
        String::new()
    }
}

pub(super) fn contact_table(md: &mut String, checks: &mut Vec<Check>, runs: &[(Run, Measured)]) {
    let _ = write!(
        md,
        "**Contacts** (gap below {}{}, against the truth's touching pairs, summed over \
         states; the last column is the share of CDM's total normal force, mean over states, that \
         lands on the spurious contacts, whose true force is zero):\n\n\
         | test | truth | found | missed | spurious | CDM fn on spurious |\n|---|---|---|---|---|---|\n",
        threshold_text(runs[0].0.experiment.contacts.gap_threshold),
        widening_text(runs[0].0.experiment.contacts.flagged_margin_px)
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

/// Per-grain p from pixels: least Pearson r and largest mean error (the quick profile's
/// 200-grain scenes have fewer grains per state to average over).
fn grain_limits(quick: bool) -> (f64, f64) {
    if quick { (0.97, 0.12) } else { (0.98, 0.1) }
}

pub(super) fn force_table(
    md: &mut String,
    checks: &mut Vec<Check>,
    runs: &[(Run, Measured)],
    quick: bool,
) {
    md.push_str(
        "**Forces** on the matched contacts (means over states; error = the mean over contacts \
         of the absolute difference fn - fn_true over the state's mean true fn). For scale, CDM on the MD truth's own geometry (issue 4, kappa = 1000, a \
         standard solver): r_n 0.88, r_t 0.79, error 0.23. Per grain (beyond the paper, \
         `grain_stress.csv`): Pearson r of each matched grain's mean stress p (Love-Weber, \
         from its own contacts) against the truth's, and the mean of |p - p_true| over the \
         state's mean true p.\n\n\
         | test | method | r_n | r_t | error | Weber stress error | grain p: r | grain p: error |\n|---|---|---|---|---|---|---|---|\n",
    );
    for (run, m) in runs {
        let name = &run.experiment.name;
        for s in &m.score.methods {
            let show = |x: Option<f64>| x.map_or("-".into(), number);
            let _ = writeln!(
                md,
                "| {name} | {} | {} | {} | {} | {} | {} | {} |",
                s.method.to_uppercase(),
                show(s.r_fn),
                show(s.r_ft),
                show(s.fn_error_mean),
                show(s.stress_error),
                show(s.grain_p_r),
                show(s.grain_p_error)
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
            let (r_min, error_max) = grain_limits(quick);
            checks.push(Check::target(
                format!("{name}: CDM per-grain mean stress from pixels, Pearson r"),
                s.grain_p_r.unwrap_or(f64::NAN),
                Limit::AtLeast(r_min),
            ));
            checks.push(Check::target(
                format!(
                    "{name}: CDM per-grain mean stress from pixels, mean error over the mean p"
                ),
                s.grain_p_error.unwrap_or(f64::NAN),
                Limit::AtMost(error_max),
            ));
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
pub(super) fn reference_row(
    md: &mut String,
    checks: &mut Vec<Check>,
    biaxial: &Measured,
    r: &ScoreSummary,
) {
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

pub(super) fn oedometric(md: &mut String, checks: &mut Vec<Check>, m: &Measured, quick: bool) {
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
