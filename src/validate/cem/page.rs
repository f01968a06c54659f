//! The section's text and tables: the paper's figures (2a, 2b, 3) and the table of r at a few
//! strains, CEM against displacement noise and a wrong contact stiffness, and the paragraphs
//! that say what the numbers mean.

use super::checks::true_kt_index;
use super::figures::{Axes, Curve, breakdown, draw, kt_breakdown};
use super::studies::{
    FigureRuns, Run, Studies, argmin_finite, damping_link, end_mean, finite_min, mean_finite,
};
use super::truth::Scene;
use super::{
    BLACK, BREAK_RN, BREAK_RT, COLOURS, END_FRACTION, EXPERIMENT_NOISE_PX, FIG2, GREY, KT_FACTORS,
    NOISE_PX, PAPER_WINDOWS, RN_OVERLAPS, RT_LARGE_STRAIN, SCENES, SMOOTH_STATES, WINDOWS,
};
use crate::validate::{Context, number};
use plotters::chart::SeriesLabelPosition;
use std::fmt::Write as _;

fn kappa_label(kappa: f64) -> String {
    format!("kappa {kappa}")
}

/// A value for a table cell ("-" when undefined).
fn cell(v: f64) -> String {
    if v.is_finite() {
        format!("{v:.3}")
    } else {
        "-".into()
    }
}

/// An r close to 1, with the digits that tell it from 1.
fn fine(v: f64) -> String {
    format!("{v:.5}")
}

fn sigma_cell(v: Option<f64>) -> String {
    match v {
        None => format!("> {} px", NOISE_PX[NOISE_PX.len() - 1]),
        Some(v) => format!("{} px", number(v)),
    }
}

/// Mean overlap of the detected contacts of state 0, in px.
fn mean_overlap_px(s: &Scene) -> f64 {
    let o: Vec<f64> = s.contacts[0].iter().map(|c| -c.gap).collect();
    mean_finite(&o) / s.pixel_m
}

/// States of the Fig. 2 table: 1/5, 2/5 ... of the loading.
pub(super) fn table_states(states: usize) -> Vec<usize> {
    (1..=5).map(|k| k * (states - 1) / 5).collect()
}

/// The finite r of the state nearest `state` (the earlier one on a tie): a wide window's
/// value near a state it skipped.
pub(super) fn near(r: &[f64], state: usize) -> f64 {
    (0..r.len())
        .filter(|&s| r[s].is_finite())
        .min_by_key(|&s| s.abs_diff(state))
        .map_or(f64::NAN, |s| r[s])
}

/// Figs. 2a, 2b and 3: three charts and the table of r at a few strains.
pub(super) fn paper_figures(
    ctx: &Context,
    scenes: &[Scene],
    f: &FigureRuns,
) -> anyhow::Result<String> {
    let mut md = windows_figure(ctx, &scenes[FIG2], f)?;
    md += &memory_figure(ctx, &scenes[FIG2], f)?;
    md += &kappa_figure(ctx, scenes, f)?;
    md += &strain_table(scenes, f);
    Ok(md)
}

/// The axes of a chart of CEM's r_t against the strain.
fn strain_axes(title: &str, legend: SeriesLabelPosition) -> Axes<'_> {
    Axes {
        title,
        x_label: "vertical strain eps_yy (%)",
        y_label: "Pearson r of f_t",
        log_x: false,
        legend,
    }
}

/// Fig. 2a: r_t per strain window (the paper's windows solid, the wider ones dashed).
fn windows_figure(ctx: &Context, s: &Scene, f: &FigureRuns) -> anyhow::Result<String> {
    let windows: Vec<Curve> = WINDOWS
        .iter()
        .zip(&f.windows)
        .zip(COLOURS)
        .enumerate()
        .map(|(k, ((w, r), c))| {
            let curve = Curve::against_strain(format!("{w}x"), s, &r.r_t, c);
            if k < PAPER_WINDOWS {
                curve
            } else {
                curve.dashed()
            }
        })
        .collect();
    draw(
        ctx,
        "cem_windows.png",
        "CEM r_t against strain per strain window (paper Fig. 2a)",
        &strain_axes(
            "CEM r_t, kappa 1000, strain windows (Fig. 2a)",
            SeriesLabelPosition::LowerRight,
        ),
        &windows,
    )
}

/// Fig. 2b: r_t with and without the isotropic phase's tangential memory, and the difference.
fn memory_figure(ctx: &Context, s: &Scene, f: &FigureRuns) -> anyhow::Result<String> {
    let difference: Vec<f64> = f
        .memory
        .r_t
        .iter()
        .zip(&f.windows[0].r_t)
        .map(|(a, b)| a - b)
        .collect();
    let memory = [
        Curve::against_strain("1x, no memory", s, &f.windows[0].r_t, COLOURS[0]),
        Curve::against_strain("1x, true isotropic memory", s, &f.memory.r_t, COLOURS[1]),
        Curve::against_strain("difference", s, &difference, BLACK).dashed(),
    ];
    draw(
        ctx,
        "cem_memory.png",
        "CEM r_t with and without the isotropic phase's tangential memory (paper Fig. 2b)",
        &strain_axes(
            "CEM r_t, kappa 1000, tangential memory (Fig. 2b)",
            SeriesLabelPosition::MiddleRight,
        ),
        &memory,
    )
}

/// Fig. 3: r_t at the smallest window for the three kappa.
fn kappa_figure(ctx: &Context, scenes: &[Scene], f: &FigureRuns) -> anyhow::Result<String> {
    let kappa: Vec<Curve> = scenes
        .iter()
        .zip(&f.kappa)
        .zip(COLOURS)
        .map(|((sc, r), c)| Curve::against_strain(kappa_label(sc.kappa), sc, &r.r_t, c))
        .collect();
    draw(
        ctx,
        "cem_kappa.png",
        "CEM r_t against strain for the three kappa (paper Fig. 3)",
        &strain_axes(
            "CEM r_t, window 1x, three kappa (Fig. 3)",
            SeriesLabelPosition::LowerRight,
        ),
        &kappa,
    )
}

/// r_t at a few strains, r at the end and r_n over the run, per run, beside the paper's.
fn strain_table(scenes: &[Scene], f: &FigureRuns) -> String {
    let s = &scenes[FIG2];
    let at = table_states(s.strain.len());
    let mut t = String::from("\n| run |");
    for &k in &at {
        let _ = write!(t, " r_t at {:.2} % |", 100.0 * s.strain[k]);
    }
    t += " r_t end | r_n mean (min) | paper |\n|---|";
    t += &"---|".repeat(at.len() + 3);
    t.push('\n');
    let mut rows: Vec<(String, &Run, &str)> = WINDOWS
        .iter()
        .zip(&f.windows)
        .enumerate()
        .map(|(k, (w, r))| {
            let paper = match (w, k < PAPER_WINDOWS) {
                (1, _) => "about 0.9 at large strain (Fig. 3 text)",
                (_, true) => "lower as the window widens (Fig. 2a)",
                _ => "wider than the paper's windows",
            };
            (format!("kappa 1000, {w}x"), r, paper)
        })
        .collect();
    rows.push((
        "kappa 1000, 1x, true memory".into(),
        &f.memory,
        "above 1x until eps_yy about 10 % (Fig. 2b)",
    ));
    for (k, (sc, r)) in scenes.iter().zip(&f.kappa).enumerate() {
        if k != FIG2 {
            let paper = "about 0.9 at large strain; higher kappa better at first (Fig. 3)";
            rows.push((format!("{}, 1x", kappa_label(sc.kappa)), r, paper));
        }
    }
    for (name, r, paper) in rows {
        let _ = write!(t, "| {name} |");
        for &k in &at {
            let _ = write!(t, " {} |", cell(near(&r.r_t, k)));
        }
        let _ = writeln!(
            t,
            " {} | {} ({}) | r_t: {paper}; r_n: 1 |",
            cell(end_mean(&r.r_t)),
            fine(mean_finite(&r.r_n)),
            fine(finite_min(&r.r_n)),
        );
    }
    t += "\nA window wider than the columns' spacing shows r_t at the nearest state it computed.\n";
    t
}

/// Index of a noise level.
pub(super) fn noise_level(px: f64) -> usize {
    NOISE_PX
        .iter()
        .position(|&v| v == px)
        .expect("a level of NOISE_PX")
}

/// CEM against displacement noise: the chart with the breakdown points and the table.
pub(super) fn noise_part(
    ctx: &Context,
    scenes: &[Scene],
    noise: &[Vec<(f64, f64)>],
) -> anyhow::Result<String> {
    let x: Vec<f64> = NOISE_PX[1..].to_vec();
    let mut curves = Vec::new();
    let (mut at_t, mut at_n) = (Vec::new(), Vec::new());
    for ((s, r), c) in scenes.iter().zip(noise).zip(COLOURS) {
        let label = kappa_label(s.kappa);
        let y_t = r[1..].iter().map(|v| v.1).collect();
        let y_n = r[1..].iter().map(|v| v.0).collect();
        curves.push(Curve::line(format!("r_t, {label}"), x.clone(), y_t, c));
        curves.push(Curve::line(format!("r_n, {label}"), x.clone(), y_n, c).dashed());
        let (t, n) = breakdown(r);
        at_t.extend(t.filter(|&v| v > 0.0).map(|v| (v, BREAK_RT)));
        at_n.extend(n.filter(|&v| v > 0.0).map(|v| (v, BREAK_RN)));
    }
    let low = noise
        .iter()
        .flatten()
        .flat_map(|v| [v.0, v.1])
        .filter(|v| v.is_finite())
        .fold(0.0, f64::min);
    curves.push(Curve::points(
        format!("breakdown: r_t = {BREAK_RT}"),
        &at_t,
        BLACK,
    ));
    curves.push(Curve::points(
        format!("breakdown: r_n = {BREAK_RN}"),
        &at_n,
        GREY,
    ));
    let e = EXPERIMENT_NOISE_PX;
    curves.push(
        Curve::line(
            format!("experiments' DIC noise {e} px"),
            vec![e, e],
            vec![low, 1.0],
            GREY,
        )
        .dashed(),
    );
    let mut md = draw(
        ctx,
        "cem_noise.png",
        "CEM r_n and r_t at the end of loading against displacement noise, breakdown marked",
        &Axes {
            title: "CEM (incremental f_n) against displacement noise",
            x_label: "noise on each grain displacement, std (px)",
            y_label: "Pearson r at the end of loading",
            log_x: true,
            legend: SeriesLabelPosition::LowerLeft,
        },
        &curves,
    )?;
    md += &noise_table(scenes, noise);
    Ok(md)
}

fn noise_table(scenes: &[Scene], noise: &[Vec<(f64, f64)>]) -> String {
    let shown = [0.0, 0.01, EXPERIMENT_NOISE_PX];
    let mut t = String::from("\n| kappa | mean overlap, state 0 |");
    for v in shown {
        let _ = write!(t, " r_n, r_t at {v} px |");
    }
    t += &format!(
        " r_t < {BREAK_RT} from | r_n < {BREAK_RN} from | breakdown / mean overlap |\n|---|---|"
    );
    t += &"---|".repeat(shown.len() + 3);
    t.push('\n');
    for (s, r) in scenes.iter().zip(noise) {
        let overlap = mean_overlap_px(s);
        let _ = write!(t, "| {} | {} px |", s.kappa, number(overlap));
        for v in shown {
            let (n, tt) = r[noise_level(v)];
            let _ = write!(t, " {}, {} |", cell(n), cell(tt));
        }
        let (bt, bn) = breakdown(r);
        let first = [bt, bn].into_iter().flatten().fold(f64::NAN, f64::min);
        let _ = writeln!(
            t,
            " {} | {} | {} |",
            sigma_cell(bt),
            sigma_cell(bn),
            cell(first / overlap)
        );
    }
    t
}

/// CEM against a wrong tangential stiffness: the chart (a wrong k_n changes no r).
pub(super) fn stiffness_part(
    ctx: &Context,
    scenes: &[Scene],
    kt: &[Vec<f64>],
) -> anyhow::Result<String> {
    let x = KT_FACTORS.to_vec();
    let mut curves: Vec<Curve> = scenes
        .iter()
        .zip(kt)
        .zip(COLOURS)
        .map(|((s, r), c)| Curve::line(kappa_label(s.kappa), x.clone(), r.clone(), c).markers())
        .collect();
    let true_at = true_kt_index();
    let md_kt: Vec<(f64, f64)> = kt.iter().map(|r| (1.0, r[true_at])).collect();
    curves.push(Curve::points("the MD's k_t / k_n", &md_kt, BLACK));
    let at: Vec<(f64, f64)> = kt
        .iter()
        .flat_map(|r| {
            let (low, high) = kt_breakdown(r);
            [low, high].into_iter().flatten().map(|f| (f, BREAK_RT))
        })
        .collect();
    curves.push(Curve::points(
        format!("breakdown: r_t = {BREAK_RT}"),
        &at,
        GREY,
    ));
    draw(
        ctx,
        "cem_kt.png",
        "CEM r_t at the end of loading against a wrong k_t / k_n, breakdown marked",
        &Axes {
            title: "CEM (overlaps, true memory) against a wrong k_t",
            x_label: "k_t / k_n used, relative to the MD's",
            y_label: "Pearson r of f_t at the end of loading",
            log_x: true,
            legend: SeriesLabelPosition::LowerLeft,
        },
        &curves,
    )
}

pub(super) fn intro(scenes: &[Scene]) -> String {
    let s = &scenes[FIG2];
    let states = s.strain.len();
    format!(
        "CEM (`forces::cem`) on the MD ground truth of each case ({} grains, {states} states to \
         eps_yy = {:.2} %, a snapshot every 2e-5 of strain): contacts detected from the truth \
         geometry of each state (gap < 0), the truth's kinematics, the MD's k_n, k_t and mu; \
         normal forces from the overlaps as the paper does on MD, tangential forces \
         incremental with the Coulomb cap. Every state where CEM ran is scored against \
         `truth/contacts.csv` with Pearson's r (eq. 2). \"End of loading\" is the mean over \
         the last {:.0} % of the states. Our copy of the paper is its text without the \
         figures' curves, so the paper's column quotes what the text says of them.\n\n",
        s.grains[0].len(),
        100.0 * s.strain[states - 1],
        100.0 * END_FRACTION
    )
}

pub(super) fn figures_text(scenes: &[Scene], f: &FigureRuns) -> String {
    let s = &scenes[FIG2];
    let ends: Vec<String> = WINDOWS
        .iter()
        .zip(&f.windows)
        .map(|(w, r)| format!("{} ({w}x)", cell(end_mean(&r.r_t))))
        .collect();
    let kappa: Vec<String> = SCENES
        .iter()
        .zip(&f.kappa)
        .map(|((_, k), r)| format!("{} (kappa {k})", cell(end_mean(&r.r_t))))
        .collect();
    let one = end_mean(&f.windows[0].r_t);
    let reaching: Vec<String> = scenes
        .iter()
        .zip(&f.kappa)
        .map(|(sc, r)| {
            let at = strain_reaching(&sc.strain, &r.r_t, RT_LARGE_STRAIN).map_or_else(
                || format!("not within {:.2} %", 100.0 * sc.strain[sc.strain.len() - 1]),
                |e| format!("eps_yy = {:.2} %", 100.0 * e),
            );
            format!("{at} (kappa {})", sc.kappa)
        })
        .collect();
    format!(
        "\nMeasured: with overlaps r_n is at least {} at every state of every case (the MD's \
         viscous damping, absent from CEM, is the difference: see below). r_t at the end of loading falls \
         as the window widens: {}; the paper's 1x to 10x differ by {} here (the paper \
         reports \"a clear decrease\" without numbers in its text); the loss grows with wider \
         windows. With the true isotropic memory r_t is {} at the end, {} \
         above the run without it: at our strain the memory still matters, as the paper finds \
         up to eps_yy about 10 %. For the three kappa r_t ends at {}. Against the paper's r_t of \
         about 0.9 at large strain: the 1x window's r_t, averaged over {:.2} % of strain, first \
         reaches {RT_LARGE_STRAIN} at {}.\n",
        number(
            f.kappa
                .iter()
                .map(|r| finite_min(&r.r_n))
                .fold(f64::NAN, f64::min)
        ),
        ends.join(", "),
        cell(one - end_mean(&f.windows[PAPER_WINDOWS - 1].r_t)),
        cell(end_mean(&f.memory.r_t)),
        cell(end_mean(&f.memory.r_t) - one),
        kappa.join(", "),
        100.0 * SMOOTH_STATES as f64 * strain_step(s),
        reaching.join(", ")
    )
}

/// Strain between two snapshots of a scene.
fn strain_step(s: &Scene) -> f64 {
    let n = s.strain.len();
    (s.strain[n - 1] - s.strain[0]) / (n - 1).max(1) as f64
}

/// The first strain at which the mean of `r` over the last [`SMOOTH_STATES`] states reaches
/// `level` (states where r is undefined skipped), if any.
pub(super) fn strain_reaching(strain: &[f64], r: &[f64], level: f64) -> Option<f64> {
    (SMOOTH_STATES..=r.len())
        .find(|&end| mean_finite(&r[end - SMOOTH_STATES..end]) >= level)
        .map(|end| strain[end - 1])
}

/// Where CEM with overlaps falls short, and the evidence that the MD's damping is why.
pub(super) fn damping_text(scenes: &[Scene], f: &FigureRuns) -> String {
    let mut t = format!(
        "\nCEM with overlaps computes k_n delta; the MD's normal force is k_n delta - c_n v_n, so \
         the two differ by the viscous term, which matters where grains move, i.e. where the \
         MD state is not static. Per case, how many states fall short, the worst state, how far the MD was from static \
         there (mean and largest |F_i| / <fn> of the true forces), and the Pearson r over all \
         states of log(1 - r_n) against log(MD unbalance):\n\n\
         | kappa | states with r_n < {RN_OVERLAPS} | worst state | r_n there | MD unbalance there, \
         mean (max) | states with MD unbalance > 1e-2 | r of log(1 - r_n), log(unbalance) \
         |\n|---|---|---|---|---|---|---|\n",
    );
    for (s, r) in scenes.iter().zip(&f.kappa) {
        let Some(w) = argmin_finite(&r.r_n) else {
            continue;
        };
        let dynamic = s.unbalance.iter().filter(|&&u| u > 1e-2).count();
        let short = r.r_n.iter().filter(|&&v| v < RN_OVERLAPS).count();
        let _ = writeln!(
            t,
            "| {} | {short} | {w} | {} | {} ({}) | {dynamic} of {} | {} |",
            s.kappa,
            number(r.r_n[w]),
            number(s.unbalance[w]),
            number(s.max_unbalance[w]),
            s.unbalance.len(),
            cell(damping_link(&r.r_n, &s.unbalance))
        );
    }
    t.push_str(
        "\nThe MD's dynamic states are the packing's own rearrangements (stick-slip), not a \
         loading too fast: a slower biaxial loading leaves fewer of them but more violent \
         ones (measured at kappa 10000 in docs/STAGES.md, Forces).\n",
    );
    t
}

pub(super) fn noise_intro(s: &Scene) -> String {
    format!(
        "Displacement noise: Gaussian, of standard deviation sigma in px of the scene's camera \
         ({} m per px), added to each grain's x and y displacement between consecutive \
         pictures (what DIC measures, so the positions random-walk); rotations and the contact \
         network are exact. Normal forces are incremental (delta f_n = -k_n delta u_n, as in \
         experiments, where a measured overlap is noise), and both components start from the \
         true forces of the first state, so without noise CEM is near exact and every loss is \
         the noise's. The experiments' DIC error is 0.01 +- 0.05 px (paper Section 4.1): the \
         0.01 mean is common to all grains, a rigid translation that loads no contact, so the \
         experiments' noise is sigma = {EXPERIMENT_NOISE_PX} px (marked). One seed per level; \
         r at the end of loading. Breakdown: r_t below {BREAK_RT} or r_n below {BREAK_RN}, \
         interpolated between levels.\n\n",
        number(s.pixel_m)
    )
}

pub(super) fn noise_text(scenes: &[Scene], noise: &[Vec<(f64, f64)>]) -> String {
    let per: Vec<String> = scenes
        .iter()
        .zip(noise)
        .map(|(s, r)| {
            let (t, n) = breakdown(r);
            format!(
                "kappa {}: r_t < {BREAK_RT} from {}, r_n < {BREAK_RN} from {}",
                s.kappa,
                sigma_cell(t),
                sigma_cell(n)
            )
        })
        .collect();
    let (n, t) = noise[FIG2][noise_level(EXPERIMENT_NOISE_PX)];
    format!(
        "\nBreakdown points: {}. At the experiments' {EXPERIMENT_NOISE_PX} px, kappa 1000 \
         ends at r_n = {}, r_t = {}: with today's DIC accuracy CEM forces cannot be trusted, as \
         the paper found on its experiments (Section 4.2). Each increment's error k_n sigma \
         accumulates over the states, so the tolerable noise is a small fraction of the mean \
         overlap: stiffer contacts (higher kappa, smaller overlaps at the same k_n) break down \
         at smaller noise, which is CEM's dependence on contact stiffness.\n\n",
        per.join("; "),
        cell(n),
        cell(t)
    )
}

pub(super) fn stiffness_text(scenes: &[Scene], st: &Studies) -> String {
    let cal = &st.calibration;
    let i = true_kt_index();
    let per: Vec<String> = scenes
        .iter()
        .zip(&st.kt)
        .map(|(s, r)| {
            let (low, high) = kt_breakdown(r);
            let last = KT_FACTORS[KT_FACTORS.len() - 1];
            let low = low.map_or(format!("not down to {}x", KT_FACTORS[0]), |f| {
                format!("below {}x", number(f))
            });
            let high = high.map_or(format!("not up to {last}x"), |f| {
                format!("above {}x", number(f))
            });
            format!(
                "kappa {}: {} with the MD's, {} at {}x, {} at {last}x; r_t < {BREAK_RT} {low} \
                 and {high}",
                s.kappa,
                cell(r[i]),
                cell(r[0]),
                KT_FACTORS[0],
                cell(r[r.len() - 1]),
            )
        })
        .collect();
    format!(
        "\nContact stiffness guessed wrong. A wrong k_n (with k_t / k_n kept) changes no r: CEM \
         forces are homogeneous of degree 1 in the stiffness (largest change of r_t at any \
         state with k_n guessed 5x too small: {}), and `forces::calibrate` recovers k_n from \
         the machine's pressure: from that guess the first-cycle peak gives k_n with an error \
         of {} %, least squares {} %. A wrong k_t / k_n does change r_t (overlaps, true \
         initial forces, end of loading; the factor is k_t / k_n over the MD's): {}. The ratio \
         is not calibrated by the machine's pressure, so it must come from a contact test.\n",
        number(cal.r_t_change),
        number(100.0 * cal.first_peak),
        number(100.0 * cal.least_squares),
        per.join("; ")
    )
}
