//! CEM against MD ground truth (paper Figs. 2-3): on a synthetic experiment's truth geometry
//! (`grainforce synth`), contacts are detected from the grains (gap < 0), CEM forces computed
//! for strain windows of 1, 2, 5, 10, 20, 50 and 100 snapshots, and scored per state against
//! truth/contacts.csv (Pearson r for f_n and f_t). Also: k_n calibrated from a wrong guess
//! against machine.csv, h from eq. 3 and from the equilibrium matrix's rank, and the
//! `score` path on a written contacts.csv.
//!
//! Usage: `cargo run --release --example cem_validation -- EXPERIMENT_DIR [OUT_DIR]`
//! (EXPERIMENT_DIR holds machine.csv and truth/); writes OUT_DIR/cem_windows.csv.

use anyhow::{Context, Result};
use grainforce::contacts::{GapThreshold, detect_contacts, mean_radius};
use grainforce::forces::calibrate::{CalibrationTarget, calibrate_kn, weber_pressure};
use grainforce::forces::cem::{CemParams, CemState, NormalLaw, cem_sequence};
use grainforce::frame::{Body, Contact, ContactForce, Grain, Walls};
use grainforce::io::tables::{
    ContactRow, GrainRow, MachineRow, TruthContactRow, read_csv, write_csv,
};
use grainforce::mechanics::network::{equilibrium_rank, network_stats};
use grainforce::score::{ScoredContact, Side, StateScore, score, score_state};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

const K_N: f64 = 5e7;
const ROD_LENGTH_M: f64 = 0.06;

struct Experiment {
    machine: Vec<MachineRow>,
    grains: Vec<Vec<Grain>>,
    grain_rows: Vec<GrainRow>,
    truth: BTreeMap<usize, Vec<ScoredContact>>,
}

fn load(dir: &Path) -> Result<Experiment> {
    let machine: Vec<MachineRow> = read_csv(&dir.join("machine.csv"))?;
    let grain_rows: Vec<GrainRow> = read_csv(&dir.join("truth/grains.csv"))?;
    let mut grains: Vec<Vec<Grain>> = vec![Vec::new(); machine.len()];
    for g in &grain_rows {
        let s = &mut grains[g.state];
        if s.len() <= g.grain {
            s.resize(
                g.grain + 1,
                Grain {
                    centre: [0.0; 2],
                    radius: 0.0,
                    theta: 0.0,
                },
            );
        }
        s[g.grain] = Grain {
            centre: [g.x_m, g.y_m],
            radius: g.radius_m,
            theta: g.theta_rad,
        };
    }
    let mut truth: BTreeMap<usize, Vec<ScoredContact>> = BTreeMap::new();
    for r in read_csv::<TruthContactRow>(&dir.join("truth/contacts.csv"))? {
        let j: Body = r.j.parse().map_err(anyhow::Error::msg)?;
        truth.entry(r.state).or_default().push(ScoredContact {
            i: r.i,
            j,
            point: [r.x_m, r.y_m],
            normal: [r.nx, r.ny],
            fn_: r.fn_n,
            ft: r.ft_n,
        });
    }
    Ok(Experiment {
        machine,
        grains,
        grain_rows,
        truth,
    })
}

fn centres(grains: &[Grain]) -> BTreeMap<usize, ([f64; 2], f64)> {
    grains
        .iter()
        .enumerate()
        .map(|(k, g)| (k, (g.centre, g.radius)))
        .collect()
}

fn scored(contacts: &[Contact], forces: &[ContactForce]) -> Vec<ScoredContact> {
    contacts
        .iter()
        .zip(forces)
        .map(|(c, f)| ScoredContact {
            i: c.i,
            j: c.j,
            point: c.point,
            normal: c.normal,
            fn_: f.fn_,
            ft: f.ft,
        })
        .collect()
}

/// Truth forces on the detected contacts of state 0 (the tangential memory built before).
fn truth_memory(contacts: &[Contact], truth: &[ScoredContact]) -> Vec<ContactForce> {
    let key = grainforce::score::pair_key;
    let map: BTreeMap<(usize, Body), ContactForce> = truth
        .iter()
        .map(|t| {
            (
                key(t.i, t.j),
                ContactForce {
                    fn_: t.fn_,
                    ft: t.ft,
                },
            )
        })
        .collect();
    contacts
        .iter()
        .map(|c| map.get(&key(c.i, c.j)).copied().unwrap_or_default())
        .collect()
}

fn params(window: usize) -> CemParams {
    CemParams {
        k_n: K_N,
        k_t: K_N,
        mu: 0.5,
        mu_wall: 0.0,
        normal: NormalLaw::Overlap,
        window,
    }
}

fn strain(m: &[MachineRow], s: usize) -> f64 {
    let h0 = m[0].y_top_m - m[0].y_bottom_m;
    1.0 - (m[s].y_top_m - m[s].y_bottom_m) / h0
}

fn main() -> Result<()> {
    let args: Vec<String> = std::env::args().collect();
    let dir = PathBuf::from(
        args.get(1)
            .context("usage: cem_validation EXPERIMENT_DIR [OUT_DIR]")?,
    );
    let out = args
        .get(2)
        .map(PathBuf::from)
        .unwrap_or_else(|| dir.join("cem_validation"));
    let t0 = std::time::Instant::now();
    let ex = load(&dir)?;
    let walls: Vec<Walls> = ex.machine.iter().map(MachineRow::walls).collect();
    let threshold = GapThreshold::M(0.0).metres(None, mean_radius(&ex.grains[0]))?;
    let contacts: Vec<Vec<Contact>> = ex
        .grains
        .iter()
        .zip(&walls)
        .map(|(g, w)| detect_contacts(g, w, threshold))
        .collect();
    let states: Vec<CemState> = ex
        .grains
        .iter()
        .zip(&walls)
        .zip(&contacts)
        .map(|((g, w), c)| CemState {
            grains: g,
            walls: *w,
            contacts: c,
        })
        .collect();
    eprintln!(
        "{} states, {} grains, loaded in {:.1} s",
        states.len(),
        ex.grains[0].len(),
        t0.elapsed().as_secs_f64()
    );

    let stats = network_stats(
        &ex.grains[0],
        &contacts[0],
        &vec![true; contacts[0].len()],
        &walls[0],
    );
    let t_rank = std::time::Instant::now();
    let ind = equilibrium_rank(&ex.grains[0], &contacts[0], &vec![true; contacts[0].len()]);
    eprintln!(
        "state 0: {} contacts, z {:.3}, rattlers {:.1} %, phi {:.3}, h_eq3 {}, h_rank {}, k_rank {} ({:.0} ms)",
        contacts[0].len(),
        stats.z,
        100.0 * stats.rattler_fraction(),
        stats.phi,
        stats.h_eq3,
        ind.h,
        ind.k,
        1e3 * t_rank.elapsed().as_secs_f64()
    );

    let memory = truth_memory(&contacts[0], &ex.truth[&0]);
    let runs: Vec<(String, usize, Option<&[ContactForce]>)> = vec![
        ("1x".into(), 1, None),
        ("2x".into(), 2, None),
        ("5x".into(), 5, None),
        ("10x".into(), 10, None),
        ("20x".into(), 20, None),
        ("50x".into(), 50, None),
        ("100x".into(), 100, None),
        ("1x_memory".into(), 1, Some(&memory[..])),
    ];
    let mut rows: Vec<(String, f64, StateScore)> = Vec::new();
    let mut window1: Vec<Option<Vec<ContactForce>>> = Vec::new();
    for (name, window, initial) in &runs {
        let t = std::time::Instant::now();
        let forces = cem_sequence(&states, &params(*window), *initial)?;
        let secs = t.elapsed().as_secs_f64();
        for (s, f) in forces.iter().enumerate() {
            let (Some(f), Some(truth)) = (f, ex.truth.get(&s)) else {
                continue;
            };
            let r = scored(&contacts[s], f);
            let g = centres(&ex.grains[s]);
            let side = Side {
                contacts: &r,
                grains: &g,
            };
            rows.push((
                name.clone(),
                strain(&ex.machine, s),
                score_state(
                    s,
                    "cem",
                    &side,
                    &Side {
                        contacts: truth,
                        grains: &g,
                    },
                ),
            ));
        }
        eprintln!("CEM {name}: {:.2} s", secs);
        if name == "1x" {
            window1 = forces;
        }
    }
    report(&rows);
    report_common(&rows);
    write_table(&out, &rows)?;
    calibration(&ex, &states, &walls)?;
    score_path(&dir, &out, &ex, &contacts, &window1)?;
    Ok(())
}

/// r_ft of every run at the states all runs share (multiples of the widest window).
fn report_common(rows: &[(String, f64, StateScore)]) {
    let widest = 100;
    let common: Vec<usize> = rows
        .iter()
        .filter(|r| r.0 == "1x" && r.2.state % widest == 0 && r.2.state > 0)
        .map(|r| r.2.state)
        .collect();
    let stride = common.len().div_ceil(10).max(1);
    let common: Vec<usize> = common.into_iter().rev().step_by(stride).rev().collect();
    let mut head = "run        r_ft at strain".to_string();
    for s in &common {
        let e = rows.iter().find(|r| r.2.state == *s).map_or(0.0, |r| r.1);
        head += &format!(" {:>6.2}%", 100.0 * e);
    }
    println!("{head}");
    for name in ["1x", "2x", "5x", "10x", "20x", "50x", "100x", "1x_memory"] {
        let mut line = format!("{name:<10}               ");
        for s in &common {
            let r = rows.iter().find(|r| r.0 == name && r.2.state == *s);
            line += &r
                .and_then(|r| r.2.r_ft)
                .map_or("    -  ".into(), |v| format!(" {v:>7.3}"));
        }
        println!("{line}");
    }
}

/// Mean of r_fn and r_ft per run and per strain band.
fn report(rows: &[(String, f64, StateScore)]) {
    let eps_max = rows.iter().map(|r| r.1).fold(0.0, f64::max);
    let bands = [0.0, 0.1, 0.2, 0.5, 1.0].map(|f| f * eps_max);
    println!("run        r_fn(min)  r_fn(mean)  r_ft per vertical strain band (mean)");
    for name in ["1x", "2x", "5x", "10x", "20x", "50x", "100x", "1x_memory"] {
        let of: Vec<&(String, f64, StateScore)> = rows.iter().filter(|r| r.0 == name).collect();
        let rn: Vec<f64> = of.iter().filter_map(|r| r.2.r_fn).collect();
        let mut line = format!(
            "{name:<10} {:<10.5} {:<11.5}",
            rn.iter().copied().fold(1.0, f64::min),
            rn.iter().sum::<f64>() / rn.len().max(1) as f64
        );
        for b in bands.windows(2) {
            let rt: Vec<f64> = of
                .iter()
                .filter(|r| r.1 > b[0] && r.1 <= b[1])
                .filter_map(|r| r.2.r_ft)
                .collect();
            let mean = if rt.is_empty() {
                "  -  ".to_string()
            } else {
                format!("{:.3}", rt.iter().sum::<f64>() / rt.len() as f64)
            };
            line += &format!(" ({:.2}%,{:.2}%] {mean}", 100.0 * b[0], 100.0 * b[1]);
        }
        println!("{line}");
    }
}

fn write_table(out: &Path, rows: &[(String, f64, StateScore)]) -> Result<()> {
    #[derive(serde::Serialize)]
    struct Row<'a> {
        run: &'a str,
        state: usize,
        strain_yy: f64,
        r_fn: Option<f64>,
        r_ft: Option<f64>,
        found: usize,
        missed: usize,
        spurious: usize,
    }
    let table: Vec<Row> = rows
        .iter()
        .map(|(run, e, s)| Row {
            run,
            state: s.state,
            strain_yy: *e,
            r_fn: s.r_fn,
            r_ft: s.r_ft,
            found: s.found,
            missed: s.missed,
            spurious: s.spurious,
        })
        .collect();
    write_csv(&out.join("cem_windows.csv"), &table)?;
    eprintln!("wrote {}", out.join("cem_windows.csv").display());
    Ok(())
}

/// k_n from a guess 5x too small, matched to the machine's pressure.
fn calibration(ex: &Experiment, states: &[CemState], walls: &[Walls]) -> Result<()> {
    let mut p = params(1);
    p.k_n = K_N / 5.0;
    p.k_t = p.k_n;
    let forces = cem_sequence(states, &p, None)?;
    let cem_p: Vec<Option<f64>> = forces
        .iter()
        .zip(states)
        .zip(walls)
        .map(|((f, s), w)| {
            f.as_ref()
                .map(|f| weber_pressure(s.grains, s.contacts, f, w, ROD_LENGTH_M))
        })
        .collect();
    let machine_p: Vec<f64> = ex
        .machine
        .iter()
        .map(|m| 0.5 * (m.sigma_xx_pa + m.sigma_yy_pa))
        .collect();
    for target in [
        CalibrationTarget::FirstCyclePeak,
        CalibrationTarget::State(0),
        CalibrationTarget::LeastSquares,
    ] {
        let c = calibrate_kn(p.k_n, 1.0, &cem_p, &machine_p, target)?;
        println!(
            "k_n calibrated from a guess of {:.2e} ({target:?}, state {:?}): {:.4e} (true {K_N:.1e}, error {:+.3} %)",
            p.k_n,
            c.state,
            c.k_n,
            100.0 * (c.k_n / K_N - 1.0)
        );
    }
    Ok(())
}

/// The `score` function on a contacts.csv written from the 1x run (with the truth grains).
fn score_path(
    dir: &Path,
    out: &Path,
    ex: &Experiment,
    contacts: &[Vec<Contact>],
    forces: &[Option<Vec<ContactForce>>],
) -> Result<()> {
    let mut rows = Vec::new();
    for (s, (cs, f)) in contacts.iter().zip(forces).enumerate() {
        let Some(f) = f else { continue };
        for (c, f) in cs.iter().zip(f) {
            rows.push(ContactRow::new(s, c, Some(*f), None));
        }
    }
    write_csv(&out.join("contacts.csv"), &rows)?;
    write_csv(&out.join("grains.csv"), &ex.grain_rows)?;
    let summary = score(out, &dir.join("truth"))?;
    print!("grainforce score on the 1x run:\n{summary}");
    Ok(())
}
