//! CDM on MD ground truth: per state, solve from several starts and score against the true
//! forces (Pearson r of fn and ft, mean |fn - fn_true| / <fn_true>), with sweeps and time.
//!
//! Usage: cargo run --release --example cdm_md -- EXPERIMENT_DIR [STATE ...]
//! (CDM_OMEGA_SWEEP=1 runs only zero starts over relaxation factors and block counts.)
//! EXPERIMENT_DIR holds machine.csv and truth/{grains,contacts}.csv (`grainforce synth`).
//! The detected network is the true contact list (geometry only: points, normals, gaps); the
//! true forces are used only to score, and by the runs labelled "truth-fixed" (paper Fig. 5b)
//! and "overlap seed" (k_n x overlap, which pictures cannot give), which are references.
//! Material: density 700 kg/m^3, rod 0.06 m, mu 0.5, wall friction 0 (the synth defaults).

use grainforce::forces::cdm::elastic::{ElasticOptions, elastic_network};
use grainforce::forces::cdm::ensemble::sample;
use grainforce::forces::cdm::start::history;
use grainforce::forces::cdm::*;
use grainforce::frame::{Contact, ContactForce, Grain};
use grainforce::io::tables::{GrainRow, MachineRow, TruthContactRow, read_csv};
use grainforce::mechanics::mean_normal_force;
use std::path::Path;
use std::time::Instant;

const MATERIAL: Material = Material {
    density_kg_m3: 700.0,
    rod_length_m: 0.06,
    mu: 0.5,
    mu_wall: 0.0,
};

struct State {
    grains: Vec<Grain>,
    contacts: Vec<Contact>,
    truth: Vec<ContactForce>,
    machine: MachineRow,
}

fn load(dir: &Path) -> anyhow::Result<Vec<State>> {
    let machine: Vec<MachineRow> = read_csv(&dir.join("machine.csv"))?;
    let grains: Vec<GrainRow> = read_csv(&dir.join("truth/grains.csv"))?;
    let contacts: Vec<TruthContactRow> = read_csv(&dir.join("truth/contacts.csv"))?;
    let mut out = Vec::new();
    for (s, m) in machine.into_iter().enumerate() {
        let mut g: Vec<&GrainRow> = grains.iter().filter(|r| r.state == s).collect();
        g.sort_by_key(|r| r.grain);
        let grains: Vec<Grain> = g
            .iter()
            .map(|r| Grain {
                centre: [r.x_m, r.y_m],
                radius: r.radius_m,
                theta: r.theta_rad,
            })
            .collect();
        let rows: Vec<&TruthContactRow> = contacts.iter().filter(|r| r.state == s).collect();
        let contacts = rows
            .iter()
            .map(|r| {
                Ok(Contact {
                    i: r.i,
                    j: r.j.parse().map_err(anyhow::Error::msg)?,
                    point: [r.x_m, r.y_m],
                    normal: [r.nx, r.ny],
                    gap: r.gap_m,
                })
            })
            .collect::<anyhow::Result<Vec<_>>>()?;
        let truth = rows
            .iter()
            .map(|r| ContactForce {
                fn_: r.fn_n,
                ft: r.ft_n,
            })
            .collect();
        out.push(State {
            grains,
            contacts,
            truth,
            machine: m,
        });
    }
    Ok(out)
}

fn pearson(a: &[f64], b: &[f64]) -> f64 {
    let n = a.len() as f64;
    let (ma, mb) = (a.iter().sum::<f64>() / n, b.iter().sum::<f64>() / n);
    let (mut sab, mut saa, mut sbb) = (0.0, 0.0, 0.0);
    for (x, y) in a.iter().zip(b) {
        sab += (x - ma) * (y - mb);
        saa += (x - ma) * (x - ma);
        sbb += (y - mb) * (y - mb);
    }
    sab / (saa * sbb).sqrt()
}

/// (r_n, r_t, mean normalised normal error).
fn score(f: &[ContactForce], truth: &[ContactForce]) -> (f64, f64, f64) {
    let fnv: Vec<f64> = f.iter().map(|x| x.fn_).collect();
    let ftv: Vec<f64> = f.iter().map(|x| x.ft).collect();
    let tn: Vec<f64> = truth.iter().map(|x| x.fn_).collect();
    let tt: Vec<f64> = truth.iter().map(|x| x.ft).collect();
    let mean = mean_normal_force(truth);
    let err =
        fnv.iter().zip(&tn).map(|(a, b)| (a - b).abs()).sum::<f64>() / (fnv.len() as f64 * mean);
    (pearson(&fnv, &tn), pearson(&ftv, &tt), err)
}

fn report(label: &str, r: &CdmResult, ms: f64, truth: &[ContactForce]) {
    let (rn, rt, err) = score(&r.forces, truth);
    let q = &r.residuals;
    println!(
        "  {label:<34} {:?} sweeps {:>6} ms {:>8.1}  r_n {rn:.3} r_t {rt:.3} err {err:.3}  eq {:.1e} (max {:.1e}) wall {:.1e} weber {:.1e}/{:.1e} impulse-met@{:?}",
        r.status,
        r.sweeps,
        ms,
        q.equilibrium_mean,
        q.equilibrium_max,
        q.wall_load_error,
        q.weber_error[0],
        q.weber_error[1],
        r.impulse_met_at
    );
}

fn timed(p: &CdmProblem, seed: &Seed, o: &CdmOptions) -> (CdmResult, f64) {
    let t = Instant::now();
    let r = solve(p, seed, o).expect("a valid state");
    (r, t.elapsed().as_secs_f64() * 1e3)
}

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let dir = Path::new(
        args.first()
            .ok_or_else(|| anyhow::anyhow!("usage: cdm_md EXPERIMENT_DIR [STATE ...]"))?,
    );
    let states = load(dir)?;
    let picked: Vec<usize> = if args.len() > 1 {
        args[1..]
            .iter()
            .map(|s| s.parse())
            .collect::<Result<_, _>>()?
    } else {
        vec![0]
    };
    let fast = CdmOptions {
        relaxation: 1.5,
        order: SweepOrder::Ordered { threads: 2 },
        ..Default::default()
    };
    let mut previous: Option<(usize, CdmResult)> = None;
    for &s in &picked {
        let st = &states[s];
        let p = CdmProblem {
            grains: &st.grains,
            contacts: &st.contacts,
            walls: st.machine.walls(),
            stress: WallStress {
                sigma_xx_pa: st.machine.sigma_xx_pa,
                sigma_yy_pa: st.machine.sigma_yy_pa,
            },
            material: MATERIAL,
        };
        let n = st.contacts.len();
        println!(
            "state {s}: {} grains, {} contacts, sigma {:.4e}/{:.4e} Pa",
            st.grains.len(),
            n,
            st.machine.sigma_xx_pa,
            st.machine.sigma_yy_pa
        );
        let zero = Seed::zero(n);
        if std::env::var_os("CDM_OMEGA_SWEEP").is_some() {
            for omega in [1.0, 1.1, 1.2, 1.3, 1.5] {
                for threads in [1, 2] {
                    let o = CdmOptions {
                        relaxation: omega,
                        order: SweepOrder::Ordered { threads },
                        ..Default::default()
                    };
                    let (r, ms) = timed(&p, &zero, &o);
                    report(
                        &format!("zero, omega {omega}, {threads} block(s)"),
                        &r,
                        ms,
                        &st.truth,
                    );
                }
            }
            continue;
        }
        let (r, ms) = timed(&p, &zero, &CdmOptions::default());
        report("zero, GS omega 1, 1 thread", &r, ms, &st.truth);
        let (r, ms) = timed(
            &p,
            &zero,
            &CdmOptions {
                relaxation: 1.5,
                ..Default::default()
            },
        );
        report("zero, SOR 1.5, 1 thread", &r, ms, &st.truth);
        let (zero_fast, ms) = timed(&p, &zero, &fast);
        report("zero, SOR 1.5, 2 blocks", &zero_fast, ms, &st.truth);
        for (label, wm) in [
            ("zero, SOR, walls x0.1", 0.1),
            ("zero, SOR, walls x10", 10.0),
            ("zero, SOR, walls x100", 100.0),
        ] {
            let (r, ms) = timed(
                &p,
                &zero,
                &CdmOptions {
                    wall_mass: WallMass::TouchingGrains(wm),
                    ..fast
                },
            );
            report(label, &r, ms, &st.truth);
        }
        let (r, ms) = timed(
            &p,
            &zero,
            &CdmOptions {
                sweeps_per_step: 20,
                ..fast
            },
        );
        report("zero, SOR, steps of 20 sweeps", &r, ms, &st.truth);
        let fixed_n: Vec<ContactForce> = st
            .truth
            .iter()
            .map(|f| ContactForce {
                fn_: f.fn_,
                ft: 0.0,
            })
            .collect();
        let (r, ms) = timed(
            &p,
            &Seed {
                forces: fixed_n,
                fixed: Fixed::Normal,
            },
            &fast,
        );
        report("truth-fixed fn, solve ft", &r, ms, &st.truth);
        let fixed_t: Vec<ContactForce> = st
            .truth
            .iter()
            .map(|f| ContactForce { fn_: 0.0, ft: f.ft })
            .collect();
        let (r, ms) = timed(
            &p,
            &Seed {
                forces: fixed_t,
                fixed: Fixed::Tangential,
            },
            &fast,
        );
        report("truth-fixed ft, solve fn", &r, ms, &st.truth);
        let overlap: Vec<ContactForce> = st
            .contacts
            .iter()
            .map(|c| ContactForce {
                fn_: (-c.gap).max(0.0),
                ft: 0.0,
            })
            .collect();
        let overlap = grainforce::forces::cdm::start::rescaled(
            &overlap,
            mean_normal_force(&zero_fast.forces),
        );
        let (r, ms) = timed(
            &p,
            &Seed {
                forces: overlap,
                fixed: Fixed::Nothing,
            },
            &fast,
        );
        report("overlap seed (reference)", &r, ms, &st.truth);
        for ratio in [0.5, 1.0] {
            let t = Instant::now();
            let e = elastic_network(
                &p,
                &ElasticOptions {
                    tangential_ratio: ratio,
                    ..Default::default()
                },
            )?;
            let ems = t.elapsed().as_secs_f64() * 1e3;
            let (rn, rt, err) = score(&e.forces, &st.truth);
            println!(
                "  elastic network kt/kn {ratio}: {} CG its, {ems:.1} ms, residual {:.1e}, r_n {rn:.3} r_t {rt:.3} err {err:.3}",
                e.iterations, e.relative_residual
            );
            let (r, ms) = timed(
                &p,
                &Seed {
                    forces: e.forces,
                    fixed: Fixed::Nothing,
                },
                &fast,
            );
            report(
                &format!("elastic seed kt/kn {ratio}"),
                &r,
                ms + ems,
                &st.truth,
            );
        }
        let elastic = elastic_network(&p, &ElasticOptions::default())?.forces;
        let steps = CdmOptions {
            sweeps_per_step: 20,
            ..fast
        };
        for (label, start, o) in [
            (
                "ensemble 8 orders, zero",
                &zero,
                CdmOptions {
                    relaxation: 1.5,
                    ..Default::default()
                },
            ),
            (
                "ensemble 8 orders, zero, 20-sweep steps",
                &zero,
                CdmOptions {
                    relaxation: 1.5,
                    sweeps_per_step: 20,
                    ..Default::default()
                },
            ),
            (
                "ensemble 8 orders, elastic seed",
                &Seed {
                    forces: elastic.clone(),
                    fixed: Fixed::Nothing,
                },
                CdmOptions {
                    relaxation: 1.5,
                    ..Default::default()
                },
            ),
        ] {
            let t = Instant::now();
            let e = sample(&p, start, &o, 8, 1)?;
            let ms = t.elapsed().as_secs_f64() * 1e3;
            let (rn, rt, err) = score(&e.mean, &st.truth);
            let spread = e.spread.iter().map(|s| s.fn_).sum::<f64>()
                / (n as f64 * mean_normal_force(&e.mean));
            let abs_err: Vec<f64> = e
                .mean
                .iter()
                .zip(&st.truth)
                .map(|(a, b)| (a.fn_ - b.fn_).abs())
                .collect();
            let sp: Vec<f64> = e.spread.iter().map(|s| s.fn_).collect();
            let sweeps: Vec<usize> = e.members.iter().map(|m| m.sweeps).collect();
            println!(
                "  {label:<34} {}/8 converged, {ms:.0} ms, sweeps {sweeps:?}; mean: r_n {rn:.3} r_t {rt:.3} err {err:.3} eq {:.1e} wall {:.1e}; spread/<fn> {spread:.3}; r(spread, |error|) {:.3}",
                e.converged(),
                e.mean_residuals.equilibrium_mean,
                e.mean_residuals.wall_load_error,
                pearson(&sp, &abs_err)
            );
        }
        let (r, ms) = timed(
            &p,
            &Seed {
                forces: elastic,
                fixed: Fixed::Nothing,
            },
            &steps,
        );
        report("elastic seed, 20-sweep steps", &r, ms, &st.truth);
        let t = Instant::now();
        let sel = grainforce::forces::cdm::ensemble::compatible_mean(
            &p,
            &CdmOptions {
                relaxation: 1.5,
                ..Default::default()
            },
            8,
            100,
            &ElasticOptions::default(),
        )?;
        let ms = t.elapsed().as_secs_f64() * 1e3;
        let (rn, rt, err) = score(&sel.mean, &st.truth);
        println!(
            "  compatible mean (selection rule)   {}/16 converged, {ms:.0} ms; r_n {rn:.3} r_t {rt:.3} err {err:.3} eq {:.1e} wall {:.1e} weber {:.1e}/{:.1e}",
            sel.converged(),
            sel.mean_residuals.equilibrium_mean,
            sel.mean_residuals.wall_load_error,
            sel.mean_residuals.weber_error[0],
            sel.mean_residuals.weber_error[1]
        );
        if let Some((ps, prev)) = previous.take().filter(|(ps, _)| *ps + 1 == s) {
            let h = history(&states[ps].contacts, &prev.forces, &st.contacts);
            let (r, ms) = timed(
                &p,
                &Seed {
                    forces: h,
                    fixed: Fixed::Nothing,
                },
                &fast,
            );
            report("history seed (previous state)", &r, ms, &st.truth);
        }
        previous = Some((s, zero_fast));
    }
    Ok(())
}
