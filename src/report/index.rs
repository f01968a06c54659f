//! `index.md` of an experiment: the headline numbers and the plots, readable on any forge or
//! editor without a server. Built from a [`Summary`] the pipeline fills in; the same summary
//! gives the one line the command prints per experiment.

use crate::io::{IoError, atomic_write};
use std::fmt::Write as _;
use std::path::Path;

/// Headline numbers of one force-inference method over the run.
#[derive(Debug, Clone, PartialEq)]
pub struct MethodSummary {
    pub method: String,
    /// Mean over the states of |p_Weber - p_machine| / p_machine.
    pub stress_error: f64,
    /// Mean over grains and states of |F_i| / <f_n>.
    pub mean_equilibrium_distance: f64,
    /// States the method did not solve to its criteria (flagged in states.csv).
    pub non_converged_states: Vec<usize>,
    /// (state, grains) where CDM held grains no static force set balanced (states.csv
    /// `cdm_held_grains`); empty for CEM.
    pub held_grains: Vec<(usize, usize)>,
    /// Mean Pearson r against truth, where truth exists.
    pub pearson_fn: Option<f64>,
    pub pearson_ft: Option<f64>,
    /// Mean Pearson r of the grains' mean stress p against truth (`grain_stress.csv`).
    pub pearson_grain_p: Option<f64>,
    /// The last state's a_c, a_n, a_t over the contacts the method loads (`fabric.csv`).
    pub anisotropies: Option<(usize, [f64; 3])>,
    /// The last state's strong force network: its share of the load-bearing contacts and of p
    /// (`fabric.csv`).
    pub strong_network: Option<(usize, [f64; 2])>,
}

/// A plot of the experiment, relative to the experiment's folder.
#[derive(Debug, Clone, PartialEq)]
pub struct PlotEntry {
    pub file: String,
    pub caption: String,
}

/// How many grains of the first picture detection flagged (`detection.csv`).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct DetectionCounts {
    /// Centre and radius on no refined, fully visible rim.
    pub untrusted: usize,
    /// Centre uncertain by more than 0.1 px: `centre_sigma_px`, or `rim_spread_px` when the
    /// detection was averaged.
    pub uncertain: usize,
    /// Rims fitted on under a quarter of their unblocked rays (`edge_points` / `rim_rays`).
    pub sparse: usize,
    /// Any of the above (`flagged` in `detection.csv`): the contact threshold is widened
    /// about them.
    pub flagged: usize,
    /// Of the selected states' pictures, how many are stored lossy (JPEG), and how many in all.
    pub lossy_pictures: (usize, usize),
}

/// What one experiment's run produced.
#[derive(Debug, Clone, PartialEq)]
pub struct Summary {
    pub experiment: String,
    pub states: usize,
    pub grains: usize,
    /// Grains `lost` by tracking in at least one state.
    pub lost_grains: usize,
    /// Of the lost grains' states, those where the grain was placed by its neighbours' motion
    /// (`placed` in grains.csv) instead of left out.
    pub placed_rows: usize,
    /// What detection flagged in the first picture (`detection.csv`); None where no
    /// detection ran (kinematics read from a table).
    pub detections: Option<DetectionCounts>,
    /// machine.csv's walls against the grains nearest them (px, each wall's offset and any
    /// disagreement, `crate::contacts::walls`); None where no state loads a wall.
    pub walls: Option<String>,
    pub mean_contacts: f64,
    /// k_n used by CEM after calibration (N/m).
    pub kn_n_m: Option<f64>,
    pub methods: Vec<MethodSummary>,
    /// Wall time per stage (s), in stage order.
    pub stage_seconds: Vec<(String, f64)>,
    pub plots: Vec<PlotEntry>,
}

impl Summary {
    /// The line printed for this experiment at the end of a run.
    pub fn line(&self) -> String {
        let non_converged: usize = self
            .methods
            .iter()
            .map(|m| m.non_converged_states.len())
            .sum();
        let seconds: f64 = self.stage_seconds.iter().map(|(_, s)| s).sum();
        format!(
            "{}: {} states, {} grains ({} lost), {:.1} contacts per state, {non_converged} non-converged method-states, {seconds:.1} s",
            self.experiment, self.states, self.grains, self.lost_grains, self.mean_contacts
        )
    }
}

fn optional(v: Option<f64>, digits: usize) -> String {
    v.map_or_else(|| "-".to_string(), |x| format!("{x:.digits$}"))
}

/// The anisotropies of a method's last state, or a dash.
fn anisotropy_cell(a: Option<(usize, [f64; 3])>) -> String {
    a.map_or_else(
        || "-".to_string(),
        |(k, [c, n, t])| format!("{c:.3} / {n:.3} / {t:.3} ({k})"),
    )
}

/// The strong network's shares of a method's last state, or a dash.
fn strong_network_cell(a: Option<(usize, [f64; 2])>) -> String {
    a.map_or_else(
        || "-".to_string(),
        |(k, [c, p])| format!("{c:.2} / {p:.2} ({k})"),
    )
}

/// The states, each with the grains held there when there were.
fn state_list(states: &[usize], held: &[(usize, usize)]) -> String {
    if states.is_empty() {
        return "none".into();
    }
    let list: Vec<String> = states
        .iter()
        .map(|s| match held.iter().find(|(h, _)| h == s) {
            Some((_, n)) => format!("{s} ({n} grains held)"),
            None => s.to_string(),
        })
        .collect();
    list.join(", ")
}

/// The Markdown of an experiment's index page.
pub fn render_index(s: &Summary) -> String {
    let mut md = String::new();
    let _ = writeln!(md, "# {}\n", s.experiment);
    let _ = writeln!(md, "| | |\n|---|---|");
    let _ = writeln!(md, "| states | {} |", s.states);
    let placed = match s.placed_rows {
        0 => String::new(),
        n => format!("; placed by their neighbours' motion in {n} grain-states"),
    };
    let _ = writeln!(
        md,
        "| grains | {} ({} lost in some state{placed}) |",
        s.grains, s.lost_grains
    );
    if let Some(d) = s.detections {
        detection_rows(&mut md, &d);
    }
    if let Some(w) = &s.walls {
        let _ = writeln!(
            md,
            "| walls of machine.csv against the grains nearest them (px; + beyond the grains, - inside; run.log) | {w} |"
        );
    }
    let _ = writeln!(md, "| contacts per state (mean) | {:.1} |", s.mean_contacts);
    let kn = s
        .kn_n_m
        .map_or_else(|| "-".to_string(), |k| format!("{k:.4e}"));
    let _ = writeln!(md, "| k_n used (N/m) | {kn} |\n");
    forces_section(&mut md, &s.methods);
    let _ = writeln!(md, "## Wall time\n\n| stage | s |\n|---|---|");
    for (stage, t) in &s.stage_seconds {
        let _ = writeln!(md, "| {stage} | {t:.2} |");
    }
    md.push('\n');
    let _ = writeln!(
        md,
        "Tables: `grains.csv`, `detection.csv` (where detection ran), `contacts.csv`, `fabric.csv`, `grain_stress.csv`, `states.csv`; settings: `config.toml`.\n"
    );
    if !s.plots.is_empty() {
        let _ = writeln!(md, "## Plots\n");
        for p in &s.plots {
            let _ = writeln!(md, "### {}\n\n![{}]({})\n", p.caption, p.caption, p.file);
        }
    }
    md
}

/// The index's rows on the first picture's detection.
fn detection_rows(md: &mut String, d: &DetectionCounts) {
    let _ = writeln!(
        md,
        "| grains on no refined, fully visible rim in the first picture | {} (see detection.csv) |",
        d.untrusted
    );
    let _ = writeln!(
        md,
        "| grains whose centre is uncertain by over 0.1 px (`centre_sigma_px`, `rim_spread_px`) | {} (named in run.log) |",
        d.uncertain
    );
    let _ = writeln!(
        md,
        "| sparse rims, fitted on under a quarter of their unblocked rays (`edge_points` / `rim_rays`: the centre may be a wrong circle) | {} (named in run.log) |",
        d.sparse
    );
    let _ = writeln!(
        md,
        "| grains flagged by any of the above (`flagged`: the contact threshold widened about them by `contacts.flagged_margin_px`) | {} |",
        d.flagged
    );
    if d.lossy_pictures.0 > 0 {
        let _ = writeln!(
            md,
            "| pictures stored as JPEG (lossy: less accurate rims on small boxed grains, flagged above; docs/STAGES.md) | {} of {} |",
            d.lossy_pictures.0, d.lossy_pictures.1
        );
    }
}

/// The index's forces section: one row per method (nothing without a method).
fn forces_section(md: &mut String, methods: &[MethodSummary]) {
    if methods.is_empty() {
        return;
    }
    let _ = writeln!(md, "## Forces\n");
    let _ = writeln!(
        md,
        "| method | pressure error vs machine | mean distance from equilibrium | Pearson r fn | Pearson r ft | Pearson r grain p | a_c / a_n / a_t (state) | strong network: share of contacts / of p (state) | non-converged states |\n|---|---|---|---|---|---|---|---|---|"
    );
    for m in methods {
        let _ = writeln!(
            md,
            "| {} | {:.2} % | {:.3e} | {} | {} | {} | {} | {} | {} |",
            m.method,
            100.0 * m.stress_error,
            m.mean_equilibrium_distance,
            optional(m.pearson_fn, 4),
            optional(m.pearson_ft, 4),
            optional(m.pearson_grain_p, 4),
            anisotropy_cell(m.anisotropies),
            strong_network_cell(m.strong_network),
            state_list(&m.non_converged_states, &m.held_grains)
        );
    }
    md.push('\n');
}

/// Write `dir/index.md` atomically.
pub fn write_index(dir: &Path, s: &Summary) -> Result<(), IoError> {
    let md = render_index(s);
    atomic_write(&dir.join("index.md"), |w| w.write_all(md.as_bytes()))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn summary() -> Summary {
        Summary {
            experiment: "sample".into(),
            states: 6,
            grains: 210,
            lost_grains: 1,
            placed_rows: 2,
            detections: Some(DetectionCounts {
                untrusted: 2,
                uncertain: 3,
                sparse: 4,
                flagged: 7,
                lossy_pictures: (0, 6),
            }),
            walls: Some("left +0.12, right -0.08 (inside the grains: check `x_right_m`)".into()),
            mean_contacts: 401.5,
            kn_n_m: Some(5.1e7),
            methods: vec![
                MethodSummary {
                    method: "CEM".into(),
                    stress_error: 0.0123,
                    mean_equilibrium_distance: 0.05,
                    non_converged_states: vec![],
                    held_grains: vec![],
                    pearson_fn: Some(0.9991),
                    pearson_ft: None,
                    pearson_grain_p: Some(0.9876),
                    anisotropies: None,
                    strong_network: None,
                },
                MethodSummary {
                    method: "CDM".into(),
                    stress_error: 0.0004,
                    mean_equilibrium_distance: 2e-5,
                    non_converged_states: vec![2, 5],
                    held_grains: vec![(5, 3)],
                    pearson_fn: None,
                    pearson_ft: None,
                    pearson_grain_p: None,
                    anisotropies: Some((5, [0.0752, 0.2848, 0.0371])),
                    strong_network: Some((5, [0.4226, 0.7346])),
                },
            ],
            stage_seconds: vec![("detect".into(), 1.25), ("cdm".into(), 3.0)],
            plots: vec![PlotEntry {
                file: "plots/stress.png".into(),
                caption: "Stress evolution".into(),
            }],
        }
    }

    #[test]
    fn index_shows_numbers_and_plots() {
        let md = render_index(&summary());
        assert!(md.starts_with("# sample\n"));
        assert!(md.contains(
            "| grains | 210 (1 lost in some state; placed by their neighbours' motion in 2 \
             grain-states) |"
        ));
        assert!(md.contains("visible rim in the first picture | 2 (see detection.csv) |"));
        assert!(md.contains("(`centre_sigma_px`, `rim_spread_px`) | 3 (named in run.log) |"));
        assert!(md.contains("may be a wrong circle) | 4 (named in run.log) |"));
        assert!(md.contains("by `contacts.flagged_margin_px`) | 7 |"));
        assert!(md.contains("inside; run.log) | left +0.12, right -0.08 (inside the grains"));
        assert!(
            !md.contains("JPEG"),
            "lossless pictures are not called lossy: {md}"
        );
        let mut jpeg = summary();
        jpeg.detections = jpeg.detections.map(|d| DetectionCounts {
            lossy_pictures: (6, 6),
            ..d
        });
        assert!(
            render_index(&jpeg).contains("| pictures stored as JPEG (lossy"),
            "{}",
            render_index(&jpeg)
        );
        assert!(render_index(&jpeg).contains("docs/STAGES.md) | 6 of 6 |"));
        assert!(
            md.contains("| CEM | 1.23 % | 5.000e-2 | 0.9991 | - | 0.9876 | - | - | none |"),
            "{md}"
        );
        assert!(
            md.contains(
                "| CDM | 0.04 % | 2.000e-5 | - | - | - | 0.075 / 0.285 / 0.037 (5) | 0.42 / 0.73 (5) | 2, 5 (3 grains held) |"
            ),
            "{md}"
        );
        assert!(md.contains("| detect | 1.25 |"));
        assert!(md.contains("![Stress evolution](plots/stress.png)"));
        let dir = tempfile::tempdir().unwrap();
        write_index(dir.path(), &summary()).unwrap();
        assert_eq!(
            std::fs::read_to_string(dir.path().join("index.md")).unwrap(),
            md
        );
    }

    #[test]
    fn summary_line_counts_failures() {
        let line = summary().line();
        assert_eq!(
            line,
            "sample: 6 states, 210 grains (1 lost), 401.5 contacts per state, 2 non-converged method-states, 4.2 s"
        );
    }
}
