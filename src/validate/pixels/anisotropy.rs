//! The fabric and force anisotropies from pixels (beyond the paper): the pipeline's
//! `fabric.csv` against the anisotropies of the truth's contacts ([`crate::mechanics::fabric`]),
//! state by state, with the figure of their evolution and the checks of their error.

use super::{Measured, Run};
use crate::frame::Vec2;
use crate::io::tables::{ContactRow, FabricRow, GrainRow, TruthContactRow, read_csv};
use crate::mechanics::fabric::{Anisotropies, Oriented, anisotropies, direction_bins};
use crate::report::plots::{self, LineChart, Series};
use crate::validate::{Check, Context, Limit};
use plotters::chart::SeriesLabelPosition;
use std::collections::{BTreeMap, HashMap};
use std::fmt::Write as _;
use std::path::Path;

/// The centres of a `grains.csv`'s grains, by state and grain id.
struct Centres(HashMap<(usize, usize), Vec2>);

impl Centres {
    fn read(path: &Path) -> anyhow::Result<Centres> {
        let rows: Vec<GrainRow> = read_csv(path)?;
        Ok(Centres(
            rows.iter()
                .map(|r| ((r.state, r.grain), [r.x_m, r.y_m]))
                .collect(),
        ))
    }

    /// The branch length of the contact of grains `i` and `j` (a grain id; None for a wall or a
    /// grain the file does not list) at `state`.
    fn branch(&self, state: usize, i: usize, j: &str) -> Option<f64> {
        let xj = self.0.get(&(state, j.parse().ok()?))?;
        let xi = self.0.get(&(state, i))?;
        Some((xj[0] - xi[0]).hypot(xj[1] - xi[1]))
    }
}

/// The truth's grain-grain contacts, per state.
fn truth_contacts(run: &Run) -> anyhow::Result<BTreeMap<usize, Vec<Oriented>>> {
    let rows: Vec<TruthContactRow> = read_csv(&run.scene.join("truth/contacts.csv"))?;
    let centres = Centres::read(&run.scene.join("truth/grains.csv"))?;
    let mut by_state: BTreeMap<usize, Vec<Oriented>> = BTreeMap::new();
    for r in rows.iter().filter(|r| r.fn_n > 0.0) {
        let Some(branch) = centres.branch(r.state, r.i, &r.j) else {
            continue;
        };
        by_state.entry(r.state).or_default().push(Oriented {
            normal: [r.nx, r.ny],
            fn_: r.fn_n,
            ft: r.ft_n,
            branch,
        });
    }
    Ok(by_state)
}

/// The anisotropies of every grain-grain contact CDM loads (f_n > 0, the weak ones included:
/// what `fabric.csv` would give without [`crate::mechanics::fabric::load_bearing`]), per state.
fn every_loaded_anisotropies(run: &Run) -> anyhow::Result<BTreeMap<usize, Anisotropies>> {
    let rows: Vec<ContactRow> = read_csv(&run.results.join("contacts.csv"))?;
    let centres = Centres::read(&run.results.join("grains.csv"))?;
    let mut by_state: BTreeMap<usize, Vec<Oriented>> = BTreeMap::new();
    for r in &rows {
        let (Some(f_n), Some(f_t), Some(branch)) =
            (r.fn_cdm_n, r.ft_cdm_n, centres.branch(r.state, r.i, &r.j))
        else {
            continue;
        };
        if f_n > 0.0 {
            by_state.entry(r.state).or_default().push(Oriented {
                normal: [r.nx, r.ny],
                fn_: f_n,
                ft: f_t,
                branch,
            });
        }
    }
    Ok(by_state
        .into_iter()
        .filter_map(|(k, c)| anisotropies(&c).map(|a| (k, a)))
        .collect())
}

/// One test's anisotropies: the truth's per state, the pipeline's rows, the strain per state,
/// and CDM's over every contact it loads.
pub(super) struct Evolution {
    pub(super) truth_contacts: BTreeMap<usize, Vec<Oriented>>,
    truth: BTreeMap<usize, Anisotropies>,
    fabric: Vec<FabricRow>,
    pub(super) strain: Vec<f64>,
    every_loaded: BTreeMap<usize, Anisotropies>,
}

impl Evolution {
    fn of(run: &Run, m: &Measured) -> anyhow::Result<Evolution> {
        let truth_contacts = truth_contacts(run)?;
        Ok(Evolution {
            truth: truth_contacts
                .iter()
                .filter_map(|(k, c)| anisotropies(c).map(|a| (*k, a)))
                .collect(),
            truth_contacts,
            fabric: read_csv(&run.results.join("fabric.csv"))?,
            strain: m.states.iter().map(|s| s.strain_yy).collect(),
            every_loaded: every_loaded_anisotropies(run)?,
        })
    }

    /// The largest error of CDM's a_c and a_n over every contact it loads, against the truth.
    fn every_loaded_errors(&self) -> (f64, f64) {
        self.every_loaded
            .iter()
            .filter_map(|(k, a)| Some((a, self.truth.get(k)?)))
            .fold((f64::NAN, f64::NAN), |(c, n), (a, t)| {
                (
                    c.max(a.fabric.distance(t.fabric)),
                    n.max(a.normal.distance(t.normal)),
                )
            })
    }

    /// The pipeline's rows of `method`.
    pub(super) fn fabric_rows<'a>(
        &'a self,
        method: &'a str,
    ) -> impl Iterator<Item = &'a FabricRow> {
        self.fabric.iter().filter(move |r| r.method == method)
    }

    pub(super) fn row(&self, state: usize, method: &str) -> Option<&FabricRow> {
        self.fabric
            .iter()
            .find(|r| r.state == state && r.method == method)
    }

    /// A column of the pipeline's rows of `method`, per state (NaN where it has none).
    pub(super) fn column(&self, method: &str, f: fn(&FabricRow) -> Option<f64>) -> Vec<f64> {
        (0..self.strain.len())
            .map(|k| self.row(k, method).and_then(f).unwrap_or(f64::NAN))
            .collect()
    }

    /// A column of the truth's anisotropies, per state.
    fn truth_column(&self, f: fn(&Anisotropies) -> f64) -> Vec<f64> {
        (0..self.strain.len())
            .map(|k| self.truth.get(&k).map_or(f64::NAN, f))
            .collect()
    }
}

/// The median of the finite values (the upper one of an even count); None if there are none.
pub(super) fn median(values: impl Iterator<Item = f64>) -> Option<f64> {
    let mut v: Vec<f64> = values.filter(|x| x.is_finite()).collect();
    v.sort_by(f64::total_cmp);
    v.get(v.len() / 2).copied()
}

/// Median over the states of CDM's actual error over its spread (`fabric.csv`), for a_c, a_n,
/// a_t; None where the run had no spread.
fn error_over_spread(m: &Measured, ev: &Evolution) -> Option<[f64; 3]> {
    let ratio = |f: fn(&crate::score::StateScore) -> Option<f64>,
                 s: fn(&FabricRow) -> Option<f64>| {
        median(
            m.score
                .rows
                .iter()
                .filter(|r| r.method == "cdm")
                .filter_map(|r| Some(f(r)? / s(ev.row(r.state, "cdm")?)?)),
        )
    };
    Some([
        ratio(|r| r.a_c_error, |f| f.a_c_spread)?,
        ratio(|r| r.a_n_error, |f| f.a_n_spread)?,
        ratio(|r| r.a_t_error, |f| f.a_t_spread)?,
    ])
}

/// Median over the states of CDM's spreads of a_c, a_n, a_t.
fn median_spread(ev: &Evolution) -> [f64; 3] {
    let of = |s: fn(&FabricRow) -> Option<f64>| {
        median(ev.fabric_rows("cdm").filter_map(s)).unwrap_or(f64::NAN)
    };
    [
        of(|r| r.a_c_spread),
        of(|r| r.a_n_spread),
        of(|r| r.a_t_spread),
    ]
}

/// The largest of a score column over CDM's states (NaN where none has it).
fn worst_cdm(m: &Measured, f: fn(&crate::score::StateScore) -> Option<f64>) -> f64 {
    m.score
        .rows
        .iter()
        .filter(|r| r.method == "cdm")
        .filter_map(f)
        .fold(f64::NAN, f64::max)
}

/// The anisotropy part of the section; returns each test's [`Evolution`] for the force
/// networks that follow.
pub(super) fn anisotropy(
    ctx: &Context,
    md: &mut String,
    checks: &mut Vec<Check>,
    runs: &[(Run, Measured)],
) -> anyhow::Result<Vec<Evolution>> {
    md.push_str(
        "**Fabric and force anisotropies** (beyond the paper; `fabric.csv`, docs/DATA.md): the \
         second harmonics of the grain-grain contacts' directions (a_c), of their mean normal \
         force (a_n) and tangential force (a_t) per direction, the truth's over its contacts, \
         CDM's from pixels over the contacts it loads above 5 % of its mean normal force, and \
         the detected network's a_c over every detected contact. q / p is the Weber stress's \
         and what the anisotropies give (|A_c + A_n + A_t| / (1 + A_c . A_n / 2), equal branch \
         lengths).\n\n\
         | test | state | strain | a_c truth / CDM / network | a_n truth / CDM | a_t truth / CDM | q/p Weber / anisotropies (CDM) |\n\
         |---|---|---|---|---|---|---|\n",
    );
    let mut evolutions = Vec::new();
    let mut spread_note = None;
    for (run, m) in runs {
        let ev = Evolution::of(run, m)?;
        state_rows(md, &run.experiment.name, &ev);
        anisotropy_checks(checks, &run.experiment.name, m, &ev, ctx.quick);
        if let Some(ratio) = error_over_spread(m, &ev) {
            spread_note = Some((run.experiment.name.clone(), ratio, median_spread(&ev)));
        }
        evolutions.push(ev);
    }
    md.push('\n');
    loaded_note(md, runs, &evolutions);
    if let Some(note) = spread_note {
        spread_paragraph(md, checks, note);
    }
    figure(ctx, md, &runs[0].0.experiment.name, &evolutions[0])?;
    roses(ctx, md, &runs[0].0, &evolutions[0])?;
    Ok(evolutions)
}

/// The table's rows of one test: five states spread over its strain, truth against CDM (and
/// the detected network's a_c).
fn state_rows(md: &mut String, test: &str, ev: &Evolution) {
    let n = ev.strain.len();
    let mut shown: Vec<usize> = (0..5).map(|q| q * (n - 1) / 4).collect();
    shown.dedup();
    for k in shown {
        let (Some(t), Some(c), Some(net)) =
            (ev.truth.get(&k), ev.row(k, "cdm"), ev.row(k, "network"))
        else {
            continue;
        };
        let opt = |v: Option<f64>| v.map_or("-".into(), |v| format!("{v:.3}"));
        let _ = writeln!(
            md,
            "| {test} | {k} | {:.2} % | {:.3} / {:.3} / {:.3} | {:.3} / {} | {:.3} / {} | {} / {} |",
            100.0 * ev.strain[k],
            t.fabric.amplitude,
            c.a_c,
            net.a_c,
            t.normal.amplitude,
            opt(c.a_n),
            t.tangential.amplitude,
            opt(c.a_t),
            opt(c.q_over_p_weber),
            opt(c.q_over_p_fabric),
        );
    }
}

/// Why the detected network's a_c is low, with CDM's largest a_c / a_n errors over every
/// contact it loads, per test.
fn loaded_note(md: &mut String, runs: &[(Run, Measured)], evolutions: &[Evolution]) {
    let tests: Vec<String> = runs
        .iter()
        .zip(evolutions)
        .map(|((run, _), ev)| {
            let (c, n) = ev.every_loaded_errors();
            format!("{c:.3} / {n:.3} ({})", run.experiment.name)
        })
        .collect();
    let _ = write!(
        md,
        "The detected network's a_c is low because of its spurious contacts (near pairs within \
         the gap threshold), which count as much as a true one. CDM leaves most of them unloaded or \
         nearly so: over every contact it loads (f_n > 0), its largest a_c / a_n errors are {}, \
         against the checks' figures above for the load-bearing ones.\n\n",
        tests.join(", ")
    );
}

/// The anisotropies' spread over the uncertainty members of a test (its name, the median
/// state's error over the spread and the median spread, a_c / a_n / a_t), and its check.
fn spread_paragraph(
    md: &mut String,
    checks: &mut Vec<Check>,
    (test, [c, n, t], [sc, sn, st]): (String, [f64; 3], [f64; 3]),
) {
    let _ = write!(
        md,
        "The {test} test's `fabric.csv` also gives each anisotropy's spread over CDM's solves \
         on re-drawn geometry (`a_c_spread` etc., `cdm.uncertainty_runs`): median {sc:.4} / \
         {sn:.4} / {st:.4} for a_c / a_n / a_t, and the median state's actual error is \
         {c:.2} / {n:.2} / {t:.2} times its spread (about 0.8 for an error bar of one \
         standard deviation).\n\n"
    );
    checks.push(Check::target(
        format!("{test}: CDM a_n error over its spread (fabric.csv), median over the states"),
        n,
        Limit::AtMost(2.0),
    ));
}

/// The rose diagrams of the biaxial test's last state: the truth's, drawn here, and the
/// pipeline's own of CDM (where that state is mapped).
fn roses(ctx: &Context, md: &mut String, run: &Run, ev: &Evolution) -> anyhow::Result<()> {
    let last = ev.strain.len().saturating_sub(1);
    let test = &run.experiment.name;
    let (Some(contacts), Some(a)) = (ev.truth_contacts.get(&last), ev.truth.get(&last)) else {
        return Ok(());
    };
    let (path, figure) = ctx.figure(
        &format!("pixels_{test}_rose_truth.png"),
        &format!("{test} test, state {last}: rose diagram of the truth's contacts"),
    )?;
    let title = format!(
        "truth, state {last}: a_c {:.3} at {:.0}°, a_n {:.3} at {:.0}°",
        a.fabric.amplitude,
        a.fabric.angle_deg(),
        a.normal.amplitude,
        a.normal.angle_deg()
    );
    plots::rose_diagram(
        &path,
        &plots::Rose {
            title: &title,
            bins: &direction_bins(contacts, plots::ROSE_BINS),
            fabric: a.fabric,
            normal: a.normal,
            colour: plots::TRUTH,
        },
    )?;
    md.push_str(&figure);
    md.push('\n');
    let plot = run
        .results
        .join(format!("plots/rose_cdm_state{last:04}.png"));
    if plot.is_file() {
        let (path, figure) = ctx.figure(
            &format!("pixels_{test}_rose_cdm.png"),
            &format!(
                "{test} test, state {last}: the pipeline's rose diagram of CDM's load-bearing contacts from pixels"
            ),
        )?;
        std::fs::copy(&plot, &path)?;
        md.push_str(&figure);
        md.push('\n');
    }
    Ok(())
}

/// The largest errors of a_c, a_n and a_t the checks allow. The quick scenes' 200 grains (about
/// 260 contacts against 2600) leave a_c's estimate about three times noisier, so their limits
/// are twice and one and a half times the full scenes'.
fn limits(quick: bool) -> [f64; 3] {
    if quick {
        [0.08, 0.08, 0.03]
    } else {
        [0.04, 0.04, 0.02]
    }
}

fn anisotropy_checks(
    checks: &mut Vec<Check>,
    test: &str,
    m: &Measured,
    ev: &Evolution,
    quick: bool,
) {
    let [c, n, t] = limits(quick);
    for (name, worst, limit) in [
        ("a_c", worst_cdm(m, |r| r.a_c_error), c),
        ("a_n", worst_cdm(m, |r| r.a_n_error), n),
        ("a_t", worst_cdm(m, |r| r.a_t_error), t),
    ] {
        checks.push(Check::target(
            format!(
                "{test}: CDM {name} from pixels, largest error over the states (doubled-angle vector against the truth's)"
            ),
            worst,
            Limit::AtMost(limit),
        ));
    }
    let gap = ev
        .fabric_rows("cdm")
        .filter_map(|r| Some((r.q_over_p_fabric? - r.q_over_p_weber?).abs()))
        .fold(f64::NAN, f64::max);
    checks.push(Check::target(
        format!(
            "{test}: q/p of the CDM anisotropies against its Weber stress's, largest difference"
        ),
        gap,
        Limit::AtMost(0.05),
    ));
}

/// The biaxial test's anisotropies against strain: the truth's solid, CDM's from pixels
/// dashed, the detected network's a_c dotted grey.
fn figure(ctx: &Context, md: &mut String, test: &str, ev: &Evolution) -> anyhow::Result<()> {
    let x: Vec<f64> = ev.strain.iter().map(|e| 100.0 * e).collect();
    let curves = [
        (
            "a_c truth",
            plots::TRUTH,
            2,
            false,
            ev.truth_column(|a| a.fabric.amplitude),
        ),
        (
            "a_c CDM",
            plots::TRUTH,
            2,
            true,
            ev.column("cdm", |r| Some(r.a_c)),
        ),
        (
            "a_c network",
            plots::MACHINE,
            1,
            true,
            ev.column("network", |r| Some(r.a_c)),
        ),
        (
            "a_n truth",
            plots::CDM,
            3,
            false,
            ev.truth_column(|a| a.normal.amplitude),
        ),
        ("a_n CDM", plots::CDM, 3, true, ev.column("cdm", |r| r.a_n)),
        (
            "a_t truth",
            plots::CEM,
            2,
            false,
            ev.truth_column(|a| a.tangential.amplitude),
        ),
        ("a_t CDM", plots::CEM, 2, true, ev.column("cdm", |r| r.a_t)),
    ];
    let series = curves
        .iter()
        .map(|(label, colour, width, dashed, y)| Series {
            label: label.to_string(),
            x: &x,
            y,
            colour: *colour,
            width: *width,
            dashed: *dashed,
            markers: false,
        })
        .collect();
    let file = format!("pixels_{test}_anisotropy.png");
    let caption = format!(
        "{test} test: fabric and force anisotropies against strain, truth (solid) and CDM from pixels (dashed)"
    );
    let (path, figure) = ctx.figure(&file, &caption)?;
    plots::line_chart(
        &path,
        &LineChart {
            title: "Anisotropies: truth against CDM from pixels",
            x_label: "vertical strain ε_yy (%)",
            y_label: "anisotropy (second harmonic)",
            series,
            y_range: None,
            log_x: false,
            log_y: false,
            legend: SeriesLabelPosition::UpperLeft,
        },
    )?;
    md.push_str(&figure);
    md.push('\n');
    Ok(())
}
