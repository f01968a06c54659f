//! The section's checks: every number the section compares with the paper or a threshold.

use super::page::noise_level;
use super::studies::{Studies, damping_link, end_mean, finite_min, mean_finite};
use super::truth::Scene;
use super::{
    BREAK_RN, DAMPING_LINK, EXPERIMENT_NOISE_PX, FIG2, KT_FACTORS, PAPER_WINDOWS, RN_OVERLAPS,
    RT_LARGE_STRAIN, WINDOWS,
};
use crate::validate::{Check, Context, Limit};

/// Index of the MD's own k_t in [`KT_FACTORS`].
pub(super) fn true_kt_index() -> usize {
    KT_FACTORS
        .iter()
        .position(|&f| f == 1.0)
        .expect("KT_FACTORS holds 1")
}

/// The floor of r_t at the smallest window at the end of loading (kappa 1000): the measured
/// value minus a margin, per profile (the quick scene reaches 0.5 % strain, the full 1 %).
fn rt_floor(quick: bool) -> f64 {
    if quick { 0.68 } else { 0.8 }
}

/// The floor of the r_t loss from window 1x to the widest (kappa 1000, end of loading):
/// measured minus a margin, per profile.
fn wide_drop_floor(quick: bool) -> f64 {
    if quick { 0.05 } else { 0.02 }
}

pub(super) fn checks(ctx: &Context, scenes: &[Scene], st: &Studies) -> Vec<Check> {
    let mut c = kappa_checks(scenes, st);
    c.extend(window_checks(ctx, st));
    c.extend(noise_checks(scenes, st));
    c.extend(stiffness_checks(st));
    c
}

/// Per kappa: CEM with overlaps (r_n, and its shortfall against the MD's damping) and r_t
/// at the end of loading (paper Fig. 3).
fn kappa_checks(scenes: &[Scene], st: &Studies) -> Vec<Check> {
    let mut c = Vec::new();
    for (s, r) in scenes.iter().zip(&st.figures.kappa) {
        let k = s.kappa;
        c.push(
            Check::required(
                format!("kappa {k}: CEM with overlaps, r_n mean over the states"),
                mean_finite(&r.r_n),
                Limit::AtLeast(RN_OVERLAPS),
            )
            .paper("1 (perfectly retrieved)"),
        );
        c.push(Check::target(
            format!("kappa {k}: CEM with overlaps, r_n at the worst state"),
            finite_min(&r.r_n),
            Limit::AtLeast(RN_OVERLAPS),
        ));
        c.push(Check::target(
            format!(
                "kappa {k}: CEM with overlaps, Pearson r over the states of log(1 - r_n) and \
                 log(MD unbalance) (the shortfall is the MD's damping)"
            ),
            damping_link(&r.r_n, &s.unbalance),
            Limit::AtLeast(DAMPING_LINK),
        ));
        c.push(
            Check::target(
                format!("kappa {k}: CEM r_t, window 1x, end of loading"),
                end_mean(&r.r_t),
                Limit::AtLeast(RT_LARGE_STRAIN),
            )
            .paper("about 0.9 at large strain"),
        );
    }
    c
}

/// kappa 1000: r_t against the strain window and the tangential memory (paper Fig. 2).
fn window_checks(ctx: &Context, st: &Studies) -> Vec<Check> {
    let f = &st.figures;
    let one = end_mean(&f.windows[0].r_t);
    let ends: Vec<f64> = f.windows.iter().map(|r| end_mean(&r.r_t)).collect();
    let least_drop = ends[..PAPER_WINDOWS]
        .windows(2)
        .map(|w| w[0] - w[1])
        .fold(f64::INFINITY, f64::min);
    vec![
        Check::required(
            "kappa 1000: CEM r_t, window 1x, end of loading (measured minus a margin)",
            one,
            Limit::AtLeast(rt_floor(ctx.quick)),
        ),
        Check::required(
            "kappa 1000: r_t end of loading, smallest drop from a window to the next (1x to 10x)",
            least_drop,
            Limit::AtLeast(0.0),
        )
        .paper("positive: r_t falls as the window widens (Fig. 2a)"),
        Check::required(
            format!(
                "kappa 1000: r_t end of loading, window 1x minus {}x",
                WINDOWS[WINDOWS.len() - 1]
            ),
            ends[0] - ends[ends.len() - 1],
            Limit::AtLeast(wide_drop_floor(ctx.quick)),
        ),
        Check::required(
            "kappa 1000: r_t end of loading, true memory minus none",
            end_mean(&f.memory.r_t) - one,
            Limit::AtLeast(0.05),
        )
        .paper("positive until eps_yy about 10 % (Fig. 2b)"),
    ]
}

/// Per kappa: CEM incremental f_n without and with the experiments' displacement noise.
fn noise_checks(scenes: &[Scene], st: &Studies) -> Vec<Check> {
    let mut c = Vec::new();
    for (s, r) in scenes.iter().zip(&st.noise) {
        let k = s.kappa;
        c.push(Check::required(
            format!("kappa {k}: CEM incremental f_n, no noise, r_n end of loading"),
            r[0].0,
            Limit::AtLeast(0.99),
        ));
        c.push(
            Check::target(
                format!("kappa {k}: CEM incremental f_n, experiments' 0.05 px noise, r_n end"),
                r[noise_level(EXPERIMENT_NOISE_PX)].0,
                Limit::AtLeast(BREAK_RN),
            )
            .paper("fails: the error is of the order of the mean force (Section 4.2)"),
        );
    }
    c
}

/// kappa 1000: the contact stiffnesses, k_t / k_n and the calibration of a wrong k_n guess.
fn stiffness_checks(st: &Studies) -> Vec<Check> {
    let kt = &st.kt[FIG2];
    let i = true_kt_index();
    let best_wrong = kt
        .iter()
        .enumerate()
        .filter(|&(k, _)| k != i)
        .map(|(_, v)| *v)
        .fold(f64::NEG_INFINITY, f64::max);
    let cal = &st.calibration;
    vec![
        Check::required(
            "kappa 1000: r_t end, the MD's k_t / k_n minus the best wrong one",
            kt[i] - best_wrong,
            Limit::AtLeast(0.0),
        ),
        Check::required(
            "kappa 1000: k_n calibrated from a guess 5x too small (first-cycle peak), relative \
             error",
            cal.first_peak.abs(),
            Limit::AtMost(0.01),
        ),
        Check::required(
            "kappa 1000: largest change of r_t with k_n guessed 5x too small",
            cal.r_t_change,
            Limit::AtMost(1e-9),
        ),
    ]
}
