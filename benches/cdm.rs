//! CDM speed: Gauss-Seidel contact updates per second (serial, random order, two-block
//! parallel) and the time to a converged state, on a 43 x 43 hexagonal box (1849 grains).

#[path = "../tests/cdm_support/mod.rs"]
mod cdm_support;

use cdm_support::hexagonal;
use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use grainforce::forces::cdm::*;
use std::hint::black_box;

const SWEEPS: usize = 200;

fn sweeps(c: &mut Criterion) {
    let s = hexagonal(43, 43, 0.005, 1e-3, 1e5, 1);
    let p = s.problem();
    let seed = Seed::zero(s.contacts.len());
    let mut g = c.benchmark_group("cdm_contact_updates");
    g.throughput(Throughput::Elements((SWEEPS * s.contacts.len()) as u64));
    g.sample_size(20);
    let never = StopCriteria {
        impulse: 0.0,
        equilibrium: 0.0,
        load: 0.0,
    };
    for (name, order) in [
        ("ordered_1_thread", SweepOrder::Ordered { threads: 1 }),
        ("ordered_2_blocks", SweepOrder::Ordered { threads: 2 }),
        ("random_order", SweepOrder::Random { seed: 1 }),
    ] {
        let o = CdmOptions {
            order,
            relaxation: 1.5,
            max_sweeps: SWEEPS,
            check_every: SWEEPS,
            stop: never,
            ..Default::default()
        };
        g.bench_function(name, |b| {
            b.iter(|| black_box(solve(&p, &seed, &o).unwrap().sweeps))
        });
    }
    g.finish();
}

fn converged_state(c: &mut Criterion) {
    let s = hexagonal(43, 43, 0.005, 1e-3, 1e5, 1);
    let p = s.problem();
    let seed = Seed::zero(s.contacts.len());
    let mut g = c.benchmark_group("cdm_converged_state");
    g.sample_size(10);
    for threads in [1, 2] {
        let o = CdmOptions {
            order: SweepOrder::Ordered { threads },
            relaxation: 1.7,
            ..Default::default()
        };
        let r = solve(&p, &seed, &o).unwrap();
        assert_eq!(r.status, CdmStatus::Converged);
        eprintln!(
            "hexagonal 1849 grains, {threads} thread(s): {} sweeps",
            r.sweeps
        );
        g.bench_function(format!("hexagonal_1849_{threads}_threads"), |b| {
            b.iter(|| black_box(solve(&p, &seed, &o).unwrap().sweeps))
        });
    }
    g.finish();
}

criterion_group!(benches, sweeps, converged_state);
criterion_main!(benches);
