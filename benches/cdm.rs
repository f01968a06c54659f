//! CDM speed: Gauss-Seidel contact updates per second (serial, random order, two-block
//! parallel) and the time to a converged state, on a 43 x 43 hexagonal box (1849 grains); with
//! an MD experiment folder, the time to a converged MD state and that of the default overlap
//! start (its Newton solves) on the state's geometry as pictures measure it.
//!
//! The machine is shared, so the serial groups are measured in the benchmark thread's own CPU
//! time (Linux /proc/thread-self/schedstat), which other processes do not inflate; the
//! parallel ones need wall time and are only meaningful on an idle machine.

#[path = "../tests/cdm_support/mod.rs"]
mod cdm_support;

use cdm_support::hexagonal;
use criterion::measurement::{Measurement, ValueFormatter};
use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use grainforce::forces::cdm::*;
use std::hint::black_box;

const SWEEPS: usize = 1000;

/// CPU time of the calling thread (ns).
struct ThreadCpu;

fn thread_cpu_ns() -> f64 {
    let s = std::fs::read_to_string("/proc/thread-self/schedstat").expect("Linux schedstat");
    s.split_whitespace()
        .next()
        .and_then(|v| v.parse().ok())
        .expect("schedstat: CPU ns first")
}

impl Measurement for ThreadCpu {
    type Intermediate = f64;
    type Value = f64;
    fn start(&self) -> f64 {
        thread_cpu_ns()
    }
    fn end(&self, start: f64) -> f64 {
        thread_cpu_ns() - start
    }
    fn add(&self, a: &f64, b: &f64) -> f64 {
        a + b
    }
    fn zero(&self) -> f64 {
        0.0
    }
    fn to_f64(&self, v: &f64) -> f64 {
        *v
    }
    fn formatter(&self) -> &dyn ValueFormatter {
        &CpuFormatter
    }
}

struct CpuFormatter;

impl ValueFormatter for CpuFormatter {
    fn scale_values(&self, ns: f64, values: &mut [f64]) -> &'static str {
        let (f, unit) = if ns < 1e6 {
            (1e-3, "us cpu")
        } else {
            (1e-6, "ms cpu")
        };
        values.iter_mut().for_each(|v| *v *= f);
        unit
    }
    fn scale_throughputs(&self, _typical: f64, t: &Throughput, values: &mut [f64]) -> &'static str {
        let n = match *t {
            Throughput::Elements(e) | Throughput::ElementsAndBytes { elements: e, .. } => e as f64,
            Throughput::Bytes(b) | Throughput::BytesDecimal(b) => b as f64,
            Throughput::Bits(b) => b as f64,
        };
        values.iter_mut().for_each(|v| *v = n * 1e3 / *v);
        "M/s cpu"
    }
    fn scale_for_machines(&self, _values: &mut [f64]) -> &'static str {
        "ns"
    }
}

fn options(order: SweepOrder) -> CdmOptions {
    let never = StopCriteria {
        impulse: 0.0,
        equilibrium: 0.0,
        load: 0.0,
    };
    CdmOptions {
        order,
        relaxation: 1.5,
        max_sweeps: SWEEPS,
        check_every: SWEEPS,
        stop: never,
        ..Default::default()
    }
}

fn serial_updates(c: &mut Criterion<ThreadCpu>) {
    let s = hexagonal(43, 43, 0.005, 1e-3, 1e5, 1);
    let p = s.problem();
    let seed = Seed::zero(s.contacts.len());
    let mut g = c.benchmark_group("cdm_contact_updates_cpu");
    g.throughput(Throughput::Elements((SWEEPS * s.contacts.len()) as u64));
    g.sample_size(20);
    for (name, order, flow) in [
        (
            "ordered",
            SweepOrder::Ordered { threads: 1 },
            FlowRule::Associated,
        ),
        (
            "ordered_coulomb",
            SweepOrder::Ordered { threads: 1 },
            FlowRule::Coulomb,
        ),
        (
            "random_order",
            SweepOrder::Random { seed: 1 },
            FlowRule::Associated,
        ),
    ] {
        let o = CdmOptions {
            flow,
            ..options(order)
        };
        g.bench_function(name, |b| {
            b.iter(|| black_box(solve(&p, &seed, &o).unwrap().sweeps))
        });
    }
    g.finish();
}

fn parallel_updates(c: &mut Criterion) {
    let s = hexagonal(43, 43, 0.005, 1e-3, 1e5, 1);
    let p = s.problem();
    let seed = Seed::zero(s.contacts.len());
    let mut g = c.benchmark_group("cdm_contact_updates_wall");
    g.throughput(Throughput::Elements((SWEEPS * s.contacts.len()) as u64));
    g.sample_size(20);
    for threads in [1, 2] {
        let o = options(SweepOrder::Ordered { threads });
        g.bench_function(format!("ordered_{threads}_blocks"), |b| {
            b.iter(|| black_box(solve(&p, &seed, &o).unwrap().sweeps))
        });
    }
    g.finish();
}

fn converged_state(c: &mut Criterion<ThreadCpu>) {
    let s = hexagonal(43, 43, 0.005, 1e-3, 1e5, 1);
    let p = s.problem();
    let seed = Seed::zero(s.contacts.len());
    let mut g = c.benchmark_group("cdm_converged_state_cpu");
    g.sample_size(10);
    let o = CdmOptions {
        relaxation: 1.7,
        ..Default::default()
    };
    let r = solve(&p, &seed, &o).unwrap();
    assert_eq!(r.status, CdmStatus::Converged);
    eprintln!(
        "hexagonal 1849 grains, {} contacts: {} sweeps to convergence",
        s.contacts.len(),
        r.sweeps
    );
    g.bench_function("hexagonal_1849_sor_1.7", |b| {
        b.iter(|| black_box(solve(&p, &seed, &o).unwrap().sweeps))
    });
    g.finish();
}

/// Time to a converged MD state (set GRAINFORCE_MD_DIR to an experiment folder made by
/// `grainforce synth`; state 0), from zero and from the elastic network, SOR 1.5, serial.
fn md_state(c: &mut Criterion<ThreadCpu>) {
    let Some(dir) = std::env::var_os("GRAINFORCE_MD_DIR") else {
        eprintln!("GRAINFORCE_MD_DIR not set: skipping the MD-state benchmark");
        return;
    };
    let s = cdm_support::md_state(std::path::Path::new(&dir), 0).expect("an MD experiment folder");
    let p = s.problem();
    let o = CdmOptions {
        relaxation: 1.5,
        ..Default::default()
    };
    let elastic = elastic::elastic_network(&p, &elastic::ElasticOptions::default())
        .unwrap()
        .forces;
    let mut g = c.benchmark_group("cdm_md_state_cpu");
    g.sample_size(10);
    for (name, seed) in [
        ("zero", Seed::zero(s.contacts.len())),
        (
            "elastic_seed",
            Seed {
                forces: elastic,
                fixed: Fixed::Nothing,
            },
        ),
    ] {
        let r = solve(&p, &seed, &o).unwrap();
        eprintln!(
            "MD state, {} grains, {} contacts, {name}: {:?} after {} sweeps",
            s.grains.len(),
            s.contacts.len(),
            r.status,
            r.sweeps
        );
        g.bench_function(name, |b| {
            b.iter(|| black_box(solve(&p, &seed, &o).unwrap().sweeps))
        });
    }
    g.finish();
}

/// The default start on an MD state (set GRAINFORCE_MD_DIR as for [`md_state`]; state 0) on
/// its geometry re-drawn within the rendered pictures' gap error (0.07 px of 0.15 mm): two
/// compatible solves on both cores and three linear ones, so wall time.
fn overlap_start(c: &mut Criterion) {
    let Some(dir) = std::env::var_os("GRAINFORCE_MD_DIR") else {
        eprintln!("GRAINFORCE_MD_DIR not set: skipping the overlap-start benchmark");
        return;
    };
    let s = cdm_support::md_state(std::path::Path::new(&dir), 0).expect("an MD experiment folder");
    let sigma = 0.07 * 1.5e-4;
    let noise = overlaps::GeometryNoise::even(sigma);
    let grains = overlaps::redraw(&s.grains, noise, 7);
    let contacts = overlaps::rebuild(&s.contacts, &grains, &s.walls);
    let p = CdmProblem {
        grains: &grains,
        contacts: &contacts,
        ..s.problem()
    };
    let o = overlaps::OverlapOptions {
        compatible: compatible::CompatibleOptions::default(),
        noise,
        noise_draws: overlaps::NOISE_DRAWS,
        seed: 8,
        beta: None,
    };
    let r = overlaps::overlap_forces(&p, &o).unwrap();
    eprintln!(
        "MD state, {} contacts, overlap start: beta {:.3}, {} Newton steps, residual {:.1e}",
        contacts.len(),
        r.beta,
        r.newton_steps,
        r.relative_residual
    );
    let mut g = c.benchmark_group("cdm_overlap_start_wall");
    g.sample_size(10);
    g.bench_function("md_state_0", |b| {
        b.iter(|| black_box(overlaps::overlap_forces(&p, &o).unwrap().newton_steps))
    });
    g.finish();
}

criterion_group! {
    name = cpu;
    config = Criterion::default().with_measurement(ThreadCpu);
    targets = serial_updates, converged_state, md_state
}
criterion_group!(wall, parallel_updates, overlap_start);
criterion_main!(cpu, wall);
