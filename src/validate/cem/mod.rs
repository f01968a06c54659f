//! Report section 2: CEM, the contact elasticity method, against the MD ground truth (paper
//! Section 3.1, Figs. 2-3) and where it fails (issue 6, items 2 and 6).
//!
//! Contacts are detected from the truth geometry (gap < 0, `contacts::detect_contacts`), the
//! kinematics are the truth's, and every CEM run is scored per state against
//! `truth/contacts.csv` with Pearson's r (`score::score_state`). The studies:
//! - r_t against strain for strain windows 1x, 2x, 5x, 10x the snapshot increment (Fig. 2a),
//!   with and without the isotropic phase's tangential memory (Fig. 2b), and for the three
//!   kappa (Fig. 3), normal forces from the overlaps as the paper does;
//! - where CEM fails: Gaussian noise added to every measured grain displacement between
//!   consecutive pictures (what DIC measures, so the positions random-walk), with the normal
//!   forces incremental as in experiments; and a contact stiffness guessed wrong: a wrong k_n
//!   changes no r (CEM forces are homogeneous in k_n, and
//!   [`crate::forces::calibrate::calibrate_kn`] recovers it from the machine), a wrong
//!   k_t / k_n does.
//!
//! Each scene's truth tables are read once; runs are independent and go in parallel (rayon),
//! and so do the states of a run's scoring.
//!
//! This file holds the section's constants and puts the page together. Where the rest lives:
//! the scenes in `truth`, the runs and their statistics in `studies`, the charts and
//! breakdowns in `figures`, the text and tables in `page`, and the checks in `checks`.

mod checks;
mod figures;
mod page;
mod studies;
mod truth;

use super::{Context, Section};
use checks::checks;
use page::{
    damping_text, figures_text, intro, noise_intro, noise_part, noise_text, paper_figures,
    stiffness_part, stiffness_text,
};
use rayon::prelude::*;
use studies::Studies;
use truth::{Scene, load};

/// The three MD cases: scene name and kappa.
const SCENES: [(&str, f64); 3] = [
    ("kappa100", 100.0),
    ("kappa1000", 1000.0),
    ("kappa10000", 10000.0),
];
/// The case of Fig. 2.
const FIG2: usize = 1;
/// Strain windows, in snapshots: Fig. 2a's 1x to 10x, then wider ones where the loss shows.
const WINDOWS: [usize; 6] = [1, 2, 5, 10, 20, 50];
/// How many of [`WINDOWS`] are the paper's.
const PAPER_WINDOWS: usize = 4;
/// Standard deviations of the displacement noise (px of the scene's camera).
const NOISE_PX: [f64; 10] = [
    0.0, 0.0002, 0.0005, 0.001, 0.002, 0.005, 0.01, 0.02, 0.05, 0.1,
];
/// The experiments' DIC displacement error, 0.01 +- 0.05 px (paper Section 4.1): the 0.01
/// mean is common to all grains, a rigid translation that loads no contact; 0.05 is the noise.
const EXPERIMENT_NOISE_PX: f64 = 0.05;
/// k_t / k_n used by CEM, relative to the MD's.
const KT_FACTORS: [f64; 7] = [0.1, 0.2, 0.5, 1.0, 2.0, 5.0, 10.0];
/// The breakdown: r_t below this, or r_n below [`BREAK_RN`].
const BREAK_RT: f64 = 0.5;
const BREAK_RN: f64 = 0.9;
/// "The end of loading": the last tenth of the states.
const END_FRACTION: f64 = 0.1;
/// CEM with overlaps: the r_n the issue asks of every state.
const RN_OVERLAPS: f64 = 0.999;
/// The paper's r_t "about 0.9" at large strain (Fig. 3 text), and the states (0.1 % of
/// strain at the paper's snapshot spacing) r_t is averaged over to say where it gets there.
const RT_LARGE_STRAIN: f64 = 0.9;
const SMOOTH_STATES: usize = 50;
/// The least Pearson r of log(1 - r_n) and log(MD unbalance) that says CEM-with-overlaps'
/// shortfall follows the MD's damping (measured 0.75 / 0.96 / 0.98 on the full scenes).
const DAMPING_LINK: f64 = 0.5;
/// The k_n guess of the calibration study, relative to the MD's.
const KN_GUESS: f64 = 0.2;

const COLOURS: [[u8; 3]; 6] = [
    [31, 119, 180],
    [255, 127, 14],
    [44, 160, 44],
    [148, 103, 189],
    [214, 39, 40],
    [140, 86, 75],
];
const BLACK: [u8; 3] = [0, 0, 0];
const GREY: [u8; 3] = [128, 128, 128];

pub fn section(ctx: &Context) -> anyhow::Result<Section> {
    let dirs: Vec<_> = SCENES
        .iter()
        .map(|(name, _)| ctx.scene(name))
        .collect::<anyhow::Result<_>>()?;
    let scenes: Vec<Scene> = dirs
        .par_iter()
        .zip(SCENES.par_iter())
        .map(|(d, (_, kappa))| load(d, *kappa))
        .collect::<anyhow::Result<_>>()?;
    let st = Studies::measure(&scenes)?;
    let mut md = intro(&scenes);
    md += &paper_figures(ctx, &scenes, &st.figures)?;
    md += &figures_text(&scenes, &st.figures);
    md += &damping_text(&scenes, &st.figures);
    md += "\n### Where CEM fails\n\n";
    md += &noise_intro(&scenes[FIG2]);
    md += &noise_part(ctx, &scenes, &st.noise)?;
    md += &noise_text(&scenes, &st.noise);
    md += &stiffness_part(ctx, &scenes, &st.kt)?;
    md += &stiffness_text(&scenes, &st);
    Ok(Section {
        title:
            "2. CEM against MD: strain window, memory, kappa (paper Figs. 2-3), and where it fails"
                .into(),
        markdown: md,
        checks: checks(ctx, &scenes, &st),
        seconds: 0.0,
    })
}
#[cfg(test)]
mod tests {
    use super::figures::{crossing, kt_breakdown};
    use super::page::{near, noise_level, strain_reaching, table_states};
    use super::studies::{argmin_finite, damping_link, end_mean, noisy_grains};
    use super::*;
    use crate::frame::Grain;

    #[test]
    fn the_strain_reaching_a_level_is_where_the_smoothed_r_gets_there() {
        // r rises by 0.01 per state from 0.5, one state unscored; strain 1e-4 per state
        let n = 200;
        let strain: Vec<f64> = (0..n).map(|k| 1e-4 * k as f64).collect();
        let mut r: Vec<f64> = (0..n).map(|k| 0.5 + 0.01 * k as f64).collect();
        r[60] = f64::NAN;
        // the window of states 16..=65 (state 60 skipped) has mean index 40.1, r 0.901: the
        // first at or above 0.9 (states 15..=64: 39.08, r 0.891)
        let at = strain_reaching(&strain, &r, 0.9).expect("reached");
        assert!((at - strain[65]).abs() < 1e-12, "{at}");
        assert_eq!(strain_reaching(&strain, &r, 3.0), None);
        // too few states for one window
        assert_eq!(strain_reaching(&strain[..10], &r[..10], 0.0), None);
    }

    #[test]
    fn the_damping_link_is_one_when_the_shortfall_is_a_power_of_the_unbalance() {
        // 1 - r_n = 0.01 u^2 at every state, one state unscored (NaN) and one static (u = 0)
        let u = [1e-4, 3e-3, 2e-2, 0.06, 0.5, 0.01, 0.0];
        let mut r: Vec<f64> = u.iter().map(|u| 1.0 - 0.01 * u * u).collect();
        r[5] = f64::NAN;
        assert!((damping_link(&r, &u) - 1.0).abs() < 1e-9);
        // a shortfall that falls as the unbalance grows is the opposite of damping
        let back: Vec<f64> = u.iter().map(|u| 1.0 - 1e-6 / u.max(1e-9)).collect();
        assert!((damping_link(&back, &u) + 1.0).abs() < 1e-9);
        assert_eq!(argmin_finite(&r), Some(4));
    }

    #[test]
    fn crossings_interpolate_in_log_level_and_say_when_there_is_none() {
        // r falls from 1 at 0.001 px to 0 at 0.01 px: 0.5 is crossed at sqrt(1e-5) in log
        let mut r = vec![1.0; NOISE_PX.len()];
        let at = |px: f64| noise_level(px);
        for v in &mut r[at(0.01)..] {
            *v = 0.0;
        }
        let c = crossing(&NOISE_PX, &r, 0.5).unwrap();
        assert!((c / (0.005f64 * 0.01).sqrt() - 1.0).abs() < 1e-9, "{c}");
        assert_eq!(crossing(&NOISE_PX, &[1.0; 10], 0.5), None);
        assert_eq!(crossing(&NOISE_PX, &[0.1; 10], 0.5), Some(0.0));
        // an undefined r counts as broken down
        r[at(0.0005)] = f64::NAN;
        let c = crossing(&NOISE_PX, &r, 0.5).unwrap();
        assert!((c / 0.0005 - 1.0).abs() < 1e-12, "{c}");
    }

    #[test]
    fn the_kt_breakdown_looks_on_both_sides_of_the_true_ratio() {
        // r_t per KT_FACTORS [0.1, 0.2, 0.5, 1, 2, 5, 10]: below 0.5 at 0.1 and from 5 on
        let r = [0.4, 0.6, 0.9, 1.0, 0.8, 0.2, 0.1];
        let (low, high) = kt_breakdown(&r);
        let low = low.unwrap();
        let high = high.unwrap();
        assert!(low > 0.1 && low < 0.2, "{low}");
        assert!(high > 2.0 && high < 5.0, "{high}");
        assert_eq!(kt_breakdown(&[1.0; 7]), (None, None));
    }

    fn grain(x: f64) -> Grain {
        Grain {
            centre: [x, 0.0],
            radius: 1.0,
            theta: 0.1 * x,
        }
    }

    #[test]
    fn noise_goes_on_each_increment_and_leaves_the_first_state_exact() {
        let states: Vec<Vec<Grain>> = (0..201)
            .map(|s| (0..50).map(|g| grain(g as f64 + 1e-3 * s as f64)).collect())
            .collect();
        let sigma = 1e-4;
        let noisy = noisy_grains(&states, sigma, 7);
        assert_eq!(noisy[0], states[0]);
        let mut errors = Vec::new();
        for s in 1..states.len() {
            for g in 0..50 {
                let d = noisy[s][g].centre[0] - noisy[s - 1][g].centre[0];
                errors.push(d - 1e-3);
                assert_eq!(noisy[s][g].theta, states[s][g].theta);
                assert_eq!(noisy[s][g].radius, 1.0);
            }
        }
        let sd = (errors.iter().map(|e| e * e).sum::<f64>() / errors.len() as f64).sqrt();
        assert!((sd / sigma - 1.0).abs() < 0.05, "{sd}");
        assert_eq!(noisy_grains(&states, 0.0, 7), states);
    }

    #[test]
    fn the_end_of_loading_is_the_last_tenth_and_table_states_suit_every_window() {
        let mut r: Vec<f64> = (0..100).map(|k| k as f64).collect();
        r[95] = f64::NAN;
        assert!(
            (end_mean(&r) - (90..100).filter(|&k| k != 95).sum::<usize>() as f64 / 9.0).abs()
                < 1e-12
        );
        assert_eq!(table_states(501), [100, 200, 300, 400, 500]);
        assert_eq!(table_states(251), [50, 100, 150, 200, 250]);
        let wide = [1.0, f64::NAN, f64::NAN, 4.0, f64::NAN];
        assert_eq!(near(&wide, 1), 1.0);
        assert_eq!(near(&wide, 2), 4.0);
        assert_eq!(near(&wide, 4), 4.0);
        assert!(near(&[f64::NAN], 0).is_nan());
    }
}
