//! The section's text: the isotropic state against the paper and the standard solver
//! (Fig. 4), fixed components (Fig. 5b), our starts against the zero start, speed and a wrong
//! friction coefficient, each with its checks.

use super::figures::{
    column, error_cdf_figure, fixed_figure, friction_figure, speed_figure, strain_figure,
};
use super::runs::{MEASURED_DEFAULT, Run, Start, score_forces, score_grains};
use super::truth::{Case, TruthState};
use super::{
    DEFAULT_RATIO, MIDDLE, PAPER_ERROR, Plan, Results, SPEED_TARGET_MS, STANDARD, TARGET_ERROR,
};
use crate::validate::{Check, Context, Limit, number};
use std::fmt::Write as _;

/// Fig. 4: r_n against strain, the isotropic state's numbers and the error CDF.
pub(super) fn isotropic_part(
    ctx: &Context,
    r: &Results,
    md: &mut String,
    checks: &mut Vec<Check>,
) -> anyhow::Result<()> {
    md.push_str("### r_n against strain and the error near the isotropic state (Fig. 4)\n\n");
    md.push_str(&strain_figure(ctx, &r.cases, &r.strain)?);
    md.push_str(&error_cdf_figure(ctx, &r.cases, &r.strain)?);
    md.push_str(
        "\nIsotropic state (state 0), zero start against the paper and a standard solver \
         (Siconos NSGS, issue 4), and the elastic start, both with the paper's Coulomb flow \
         rule; then the zero start with the associated flow rule (grainforce's default: the \
         local solve projects onto the Coulomb cone, which converges to a static solution \
         whenever one exists):\n\n\
         | kappa | contacts | start | r_n | r_t | error mean | error var | sweeps | status | equilibrium mean / max | paper error mean (var) | standard r_n / r_t / error |\n\
         |---|---|---|---|---|---|---|---|---|---|---|---|\n",
    );
    for (k, (case, runs)) in r.cases.iter().zip(&r.strain.runs).enumerate() {
        let st = case.isotropic();
        let (zero, elastic) = &runs[0];
        let associated = &r.strain.associated[k][0];
        for (label, run) in [
            ("zero", zero),
            ("elastic", elastic),
            ("zero, associated", associated),
        ] {
            let s = score_forces(&run.forces, &st.truth);
            let _ = writeln!(
                md,
                "| {} | {} | {label} | {:.3} | {:.3} | {:.3} | {:.3} | {} | {} | {:.1e} / {:.1e} | {} ({}) | {} / {} / {} |",
                number(case.kappa),
                st.contacts.len(),
                s.r_n,
                s.r_t,
                s.error_mean,
                s.error_var,
                run.sweeps,
                run.status(),
                run.residuals.equilibrium_mean,
                run.residuals.equilibrium_max,
                PAPER_ERROR[k].0,
                PAPER_ERROR[k].1,
                STANDARD[k].0,
                STANDARD[k].1,
                STANDARD[k].2
            );
        }
        isotropic_checks(case, k, zero, elastic, checks);
        converged_checks(case, k, "zero start, associated flow", associated, checks);
    }
    md.push_str("\nConvergence over the strain series (zero start):\n\n");
    md.push_str("| kappa | states | MD unbalance, mean over states | converged | mean r_n | mean r_t | mean sweeps | elastic start: converged | elastic start: mean r_n | associated flow: converged | associated flow: mean r_n | associated flow: mean sweeps |\n|---|---|---|---|---|---|---|---|---|---|---|---|\n");
    for ((case, runs), associated) in r.cases.iter().zip(&r.strain.runs).zip(&r.strain.associated) {
        series_row(case, runs, associated, md, checks);
    }
    md.push_str(
        "\nA zero start that does not converge ends with the mean residual small but a few \
         grains far from balance (the max column above): Gauss-Seidel from zero slides into a \
         local mechanism of the frozen packing and stalls there; the elastic start, nearer a \
         static solution, converges on more states. After state 0 the MD states are themselves \
         not static (their unbalance, mean |F_i| / <fn> of the true forces, is in the table), \
         and some admit no static solution on their network: those stall from any start.\n\n",
    );
    Ok(())
}

fn isotropic_checks(case: &Case, k: usize, zero: &Run, elastic: &Run, checks: &mut Vec<Check>) {
    let truth = &case.isotropic().truth;
    let z = score_forces(&zero.forces, truth);
    let e = score_forces(&elastic.forces, truth);
    let kappa = number(case.kappa);
    static_checks(case, k, "zero start", zero, checks);
    checks.push(Check::required(
        format!("kappa {kappa}: zero start, isotropic state, r_n"),
        z.r_n,
        Limit::AtLeast(0.7),
    ));
    checks.push(Check::required(
        format!("kappa {kappa}: elastic start converges on the isotropic state (1 = yes)"),
        f64::from(u8::from(elastic.all_converged())),
        Limit::AtLeast(1.0),
    ));
    checks.push(Check::required(
        format!("kappa {kappa}: elastic start error below zero start error (difference)"),
        e.error_mean - z.error_mean,
        Limit::AtMost(0.0),
    ));
}

/// One solve of the isotropic state against the standard solver (error, r_n) and the issue's
/// static criteria (distance from equilibrium, Weber stress).
fn static_checks(case: &Case, k: usize, start: &str, run: &Run, checks: &mut Vec<Check>) {
    let sc = score_forces(&run.forces, &case.isotropic().truth);
    let kappa = number(case.kappa);
    let what = |s: &str| format!("kappa {kappa}: {start}, isotropic state, {s}");
    checks.push(
        Check::target(
            what("mean normalised fn error (standard solver's)"),
            sc.error_mean,
            Limit::AtMost(STANDARD[k].2),
        )
        .paper(number(PAPER_ERROR[k].0)),
    );
    checks.push(Check::target(
        what("r_n (standard solver's)"),
        sc.r_n,
        Limit::AtLeast(STANDARD[k].0),
    ));
    checks.push(
        Check::target(
            what("mean distance from equilibrium"),
            run.residuals.equilibrium_mean,
            Limit::AtMost(1e-4),
        )
        .paper("0.003"),
    );
    checks.push(Check::target(
        what("Weber stress error against the machine's"),
        run.residuals.weber_error[0].max(run.residuals.weber_error[1]),
        Limit::AtMost(1e-3),
    ));
}

fn series_row(
    case: &Case,
    runs: &[(Run, Run)],
    associated: &[Run],
    md: &mut String,
    checks: &mut Vec<Check>,
) {
    let n = runs.len() as f64;
    let truth: Vec<&TruthState> = case.series.iter().map(|&s| case.state(s)).collect();
    let zero: Vec<&Run> = runs.iter().map(|r| &r.0).collect();
    let elastic: Vec<&Run> = runs.iter().map(|r| &r.1).collect();
    let assoc: Vec<&Run> = associated.iter().collect();
    let mean = |v: Vec<f64>| v.iter().sum::<f64>() / n;
    let converged = |v: &[&Run]| v.iter().filter(|r| r.all_converged()).count();
    let sweeps = |v: &[&Run]| mean(v.iter().map(|r| r.sweeps as f64).collect());
    let _ = writeln!(
        md,
        "| {} | {} | {:.1e} | {} | {:.3} | {:.3} | {:.0} | {} | {:.3} | {} | {:.3} | {:.0} |",
        number(case.kappa),
        runs.len(),
        mean(truth.iter().map(|s| s.unbalanced_ratio).collect()),
        converged(&zero),
        mean(column(&zero, &truth, |s| s.r_n)),
        mean(column(&zero, &truth, |s| s.r_t)),
        sweeps(&zero),
        converged(&elastic),
        mean(column(&elastic, &truth, |s| s.r_n)),
        converged(&assoc),
        mean(column(&assoc, &truth, |s| s.r_n)),
        sweeps(&assoc),
    );
    for (what, v) in [("", &zero), (", associated flow", &assoc)] {
        checks.push(Check::target(
            format!(
                "kappa {}: strain series, fraction of states converged from zero{what}",
                number(case.kappa)
            ),
            converged(v) as f64 / n,
            Limit::AtLeast(1.0),
        ));
    }
}

/// Fig. 5: zero start and truth-fixed parts on kappa = 1000.
pub(super) fn fixed_part(
    ctx: &Context,
    r: &Results,
    md: &mut String,
    checks: &mut Vec<Check>,
) -> anyhow::Result<()> {
    let case = &r.cases[MIDDLE];
    md.push_str("### Normal or tangential forces fixed at the truth (Fig. 5)\n\n");
    md.push_str(&fixed_figure(ctx, case, &r.strain.runs[MIDDLE], &r.fixed)?);
    let truth: Vec<&TruthState> = case.series.iter().map(|&s| case.state(s)).collect();
    let fn_fixed: Vec<&Run> = r.fixed.iter().map(|x| &x.0).collect();
    let ft_fixed: Vec<&Run> = r.fixed.iter().map(|x| &x.1).collect();
    let rt = column(&fn_fixed, &truth, |s| s.r_t);
    let rn = column(&ft_fixed, &truth, |s| s.r_n);
    let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len().max(1) as f64;
    let conv = |v: &[&Run]| v.iter().filter(|x| x.all_converged()).count();
    let eq = |v: &[&Run]| {
        mean(
            &v.iter()
                .map(|x| x.residuals.equilibrium_mean)
                .collect::<Vec<_>>(),
        )
    };
    let unbalance = mean(&truth.iter().map(|t| t.unbalanced_ratio).collect::<Vec<_>>());
    let _ = write!(
        md,
        "\n| fixed at the truth | solved | mean r | min r | converged | mean equilibrium residual |\n|---|---|---|---|---|---|\n\
         | fn | ft | {:.4} | {:.4} | {}/{} | {:.1e} |\n| ft | fn | {:.4} | {:.4} | {}/{} | {:.1e} |\n\n\
         The paper finds r close to 1 for the solved part (Fig. 5b). A fixed part taken from the MD \
         does not balance the frozen geometry exactly (the MD states' own mean unbalance is {:.1e} \
         <fn>), so these solves stop on the stall rule rather than on the tolerances; their \
         residual is what is left of that unbalance.\n\n",
        mean(&rt),
        rt.iter().copied().fold(f64::INFINITY, f64::min),
        conv(&fn_fixed),
        fn_fixed.len(),
        eq(&fn_fixed),
        mean(&rn),
        rn.iter().copied().fold(f64::INFINITY, f64::min),
        conv(&ft_fixed),
        ft_fixed.len(),
        eq(&ft_fixed),
        unbalance
    );
    checks.push(
        Check::target(
            "kappa 1000: fn fixed at the truth, mean r_t",
            mean(&rt),
            Limit::AtLeast(0.99),
        )
        .paper("about 1"),
    );
    checks.push(
        Check::target(
            "kappa 1000: ft fixed at the truth, mean r_n",
            mean(&rn),
            Limit::AtLeast(0.99),
        )
        .paper("about 1"),
    );
    Ok(())
}

/// Item 4: the starts against the paper's zero start, and history starts.
pub(super) fn starts_part(r: &Results, md: &mut String, checks: &mut Vec<Check>) {
    md.push_str(
        "### Our starts and combinations against the paper's zero start\n\n\
         Isotropic state. Times are wall-clock with the section's other solves running on the \
         second core; the ensembles run their members on both cores. Sweeps are summed over an \
         ensemble's members. The compatible start is the static admissible force set of least \
         complementary energy sum fn^2 + ft^2 / (k_t/k_n) (Olsen & Kamrin's selection, solved \
         exactly as a no-tension elastic network with Coulomb sliding; default k_t/k_n 0.5, two \
         other ratios shown for sensitivity, not counted as our best); CDM then starts from it. \
         The grain columns score each grain's mean stress p (Love-Weber, `grain_stress.csv`) on \
         the same network: Pearson r and the mean abs(p - p_true) / <p_true> over every grain.\n\n\
         | kappa | start | r_n | r_t | error mean | grain p r | grain p error | sweeps | time (ms) | status |\n\
         |---|---|---|---|---|---|---|---|---|---|\n",
    );
    for (k, case) in r.cases.iter().enumerate() {
        let best = start_rows(case, &r.starts[k], md);
        history_row(case, &r.history[k], md);
        start_checks(case, k, &r.starts[k], best, checks);
    }
    md.push_str(
        "\nThe issue's targets (mean error 0.22 / 0.15 / 0.12 without truth) are in the checks \
         table. The reference start k_n x overlap uses the exact MD overlaps. The measured-overlap \
         rows (grainforce's default start) see the geometry as pictures do: every radius moved by \
         N(0, 0.021 px) and every centre coordinate by the rest of the gap error (both by \
         N(0, sigma / 2) in the row shared evenly), so each gap is off by sigma; k_n is \
         calibrated from \
         the overlaps on the machine's stress, and the overlaps' self-stress is shrunk toward \
         the compatible forces by the share of it that re-drawn gap noise explains \
         (docs/STAGES.md, Forces); CDM then finishes them with the default associated flow \
         (the other rows use the paper's Coulomb law unless said). At the rendered pictures' \
         pixel (the row that competes) the \
         gap error is what detection measures in section 4; at the 80-Mpixel camera's pixel the \
         same error in pixels is assumed, not measured.\n\n",
    );
}

/// The starts table's rows of one case (isotropic state), and the start without truth of
/// least mean normalised fn error that converged, with that error.
fn start_rows(case: &Case, runs: &[Run], md: &mut String) -> Option<(f64, Start)> {
    let state = case.isotropic();
    let mut best: Option<(f64, Start)> = None;
    for (s, run) in Start::TABLE.iter().zip(runs) {
        let sc = score_forces(&run.forces, &state.truth);
        let cells = if run.has_forces() {
            let (grain_r, grain_error) = score_grains(state, &run.forces);
            format!(
                "{:.3} | {:.3} | {:.3} | {grain_r:.3} | {grain_error:.3}",
                sc.r_n, sc.r_t, sc.error_mean
            )
        } else {
            "- | - | - | - | -".into()
        };
        let _ = writeln!(
            md,
            "| {} | {} | {cells} | {} | {:.0} | {} |",
            number(case.kappa),
            s.label(),
            run.sweeps,
            run.ms,
            run.status()
        );
        let better = best.is_none_or(|b| sc.error_mean < b.0);
        if s.competes() && run.solved() && better {
            best = Some((sc.error_mean, *s));
        }
    }
    best
}

/// The run of `start` among a case's `runs` (in [`Start::TABLE`]'s order).
fn run_of(runs: &[Run], start: Start) -> Option<&Run> {
    Start::TABLE
        .iter()
        .position(|s| *s == start)
        .map(|i| &runs[i])
}

/// The starts' checks of case `k`: the compatible start converged, the zero and default
/// starts' speed, the default start's error and the best start's (`best`) against the
/// issue's targets.
fn start_checks(
    case: &Case,
    k: usize,
    runs: &[Run],
    best: Option<(f64, Start)>,
    checks: &mut Vec<Check>,
) {
    if let Some(run) = run_of(runs, Start::Compatible(DEFAULT_RATIO)) {
        converged_checks(case, k, "compatible start", run, checks);
    }
    if let Some(run) = run_of(runs, Start::ZeroAssociated) {
        checks.push(speed_check(case, "zero start, associated flow", run));
    }
    if let Some(run) = run_of(runs, MEASURED_DEFAULT) {
        let e = score_forces(&run.forces, &case.isotropic().truth).error_mean;
        checks.push(
            Check::target(
                format!(
                    "kappa {}: overlap start (the default), gaps off by the rendered pictures' error, mean normalised fn error",
                    number(case.kappa)
                ),
                if run.solved() { e } else { f64::INFINITY },
                Limit::AtMost(TARGET_ERROR[k]),
            )
            .paper(number(PAPER_ERROR[k].0)),
        );
        checks.push(speed_check(case, "overlap start (the default)", run));
    }
    if let Some((e, s)) = best {
        checks.push(
            Check::target(
                format!(
                    "kappa {}: best converged start without truth ({}), mean normalised fn error",
                    number(case.kappa),
                    s.label()
                ),
                e,
                Limit::AtMost(TARGET_ERROR[k]),
            )
            .paper(number(PAPER_ERROR[k].0)),
        );
    }
}

/// The speed target for a start's run on the isotropic state: wall time to a converged
/// state 10x under the standard solver's.
fn speed_check(case: &Case, start: &str, run: &Run) -> Check {
    Check::target(
        format!(
            "kappa {}: {start}, wall time to a converged state (ms; 10x under the standard solver's 15-40 s)",
            number(case.kappa)
        ),
        if run.all_converged() {
            run.ms
        } else {
            f64::INFINITY
        },
        Limit::AtMost(SPEED_TARGET_MS),
    )
}

/// A solve that must converge on the isotropic state (required), then [`static_checks`].
fn converged_checks(case: &Case, k: usize, start: &str, run: &Run, checks: &mut Vec<Check>) {
    checks.push(Check::required(
        format!(
            "kappa {}: {start}, isotropic state, converges (1 = yes)",
            number(case.kappa)
        ),
        f64::from(u8::from(run.all_converged())),
        Limit::AtLeast(1.0),
    ));
    static_checks(case, k, start, run, checks);
}

fn history_row(case: &Case, (zero, hist): &(Vec<Run>, Vec<Run>), md: &mut String) {
    let n = zero.len();
    if n == 0 {
        return;
    }
    let states: Vec<&TruthState> = (1..=n).map(|s| case.state(s)).collect();
    for (label, runs) in [
        ("zero, states 1-", zero),
        ("history (previous state), states 1-", hist),
    ] {
        let refs: Vec<&Run> = runs.iter().collect();
        let avg = |v: Vec<f64>| v.iter().sum::<f64>() / n as f64;
        let conv = runs.iter().filter(|r| r.all_converged()).count();
        let grains: Vec<(f64, f64)> = runs
            .iter()
            .zip(&states)
            .map(|(r, s)| score_grains(s, &r.forces))
            .collect();
        let _ = writeln!(
            md,
            "| {} | {label}{n} (mean) | {:.3} | {:.3} | {:.3} | {:.3} | {:.3} | {:.0} | {:.0} | {conv}/{n} converged |",
            number(case.kappa),
            avg(column(&refs, &states, |s| s.r_n)),
            avg(column(&refs, &states, |s| s.r_t)),
            avg(column(&refs, &states, |s| s.error_mean)),
            avg(grains.iter().map(|g| g.0).collect()),
            avg(grains.iter().map(|g| g.1).collect()),
            avg(runs.iter().map(|r| r.sweeps as f64).collect()),
            avg(runs.iter().map(|r| r.ms).collect()),
        );
    }
}

/// Item 5: speed against accuracy.
pub(super) fn speed_part(
    ctx: &Context,
    r: &Results,
    md: &mut String,
    checks: &mut Vec<Check>,
) -> anyhow::Result<()> {
    let case = &r.cases[MIDDLE];
    md.push_str("### Speed against accuracy\n\n");
    md.push_str(&speed_figure(ctx, case, &r.speed)?);
    md.push_str(
        "\nkappa = 1000, isotropic state, each setting solved alone (median of the repeats). \
         The tolerance and sweep-cap rows start from zero with the default (associated) flow \
         rule. Tolerances scale all three stop criteria together; a sweep cap stops the solve \
         whatever its residuals.\n\n\
         | setting | time (ms) | sweeps | error mean | r_n | equilibrium residual | status |\n|---|---|---|---|---|---|---|\n",
    );
    for p in &r.speed {
        let _ = writeln!(
            md,
            "| {}{} | {:.1} | {} | {:.3} | {:.3} | {:.1e} | {} |",
            p.setting.label,
            if p.setting.default { " (default)" } else { "" },
            p.ms,
            p.run.sweeps,
            p.score.error_mean,
            p.score.r_n,
            p.run.residuals.equilibrium_mean,
            p.run.status()
        );
    }
    if let Some(d) = r.speed.iter().find(|p| p.setting.default) {
        checks.push(Check::target(
            "kappa 1000: zero start, default settings (associated flow), converges on the isotropic state (1 = yes)",
            f64::from(u8::from(d.run.all_converged())),
            Limit::AtLeast(1.0),
        ));
    }
    md.push('\n');
    Ok(())
}

/// Item 6: a wrong friction coefficient.
pub(super) fn friction_part(
    ctx: &Context,
    r: &Results,
    plan: &Plan,
    md: &mut String,
) -> anyhow::Result<()> {
    md.push_str("### Where CDM fails: a wrong friction coefficient\n\n");
    md.push_str(&friction_figure(
        ctx,
        &r.cases,
        &plan.friction,
        &r.friction,
    )?);
    let head: Vec<String> = plan
        .friction
        .iter()
        .map(|f| format!("x {}", number(*f)))
        .collect();
    let _ = write!(
        md,
        "\nIsotropic state, zero start, mu assumed by CDM = factor x the MD's mu (0.5). r_n / r_t \
         per factor:\n\n| kappa | {} | not converged |\n|---|{}---|\n",
        head.join(" | "),
        "---|".repeat(head.len())
    );
    for (case, runs) in r.cases.iter().zip(&r.friction) {
        let cells: Vec<String> = runs
            .iter()
            .map(|(_, s)| format!("{:.3} / {:.3}", s.r_n, s.r_t))
            .collect();
        let failed = runs.iter().filter(|x| !x.0.all_converged()).count();
        let _ = writeln!(
            md,
            "| {} | {} | {failed}/{} |",
            number(case.kappa),
            cells.join(" | "),
            runs.len()
        );
    }
    md.push('\n');
    Ok(())
}
