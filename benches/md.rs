//! MD throughput in particle-steps per second on the paper's 1852-grain packing, with one and
//! with two rayon threads (the ratio is the parallel speed-up).
//!
//! The packing is compressed at kappa = 1000 with fast walls (inertial number 5e-2) for at
//! most 30000 steps, so the set-up takes seconds: the contact density is that of a jammed
//! state, not yet fully relaxed (which does not change the cost of a step).

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use grainforce::synth::config::SynthConfig;
use grainforce::synth::dem::{Dem, critical_time};
use grainforce::synth::{packing, protocols};

const STEPS: u64 = 200;

fn jammed_packing() -> Dem {
    let text = "seed = 1\n[isotropic]\nkappa = 1000.0\ninertial_number = 5e-2\n\
                max_steps = 30000\n[camera]\nwidth_px = 1000\n";
    let cfg = SynthConfig::parse(text, "bench").expect("bench config");
    let disks = cfg.disks();
    let walls = packing::initial_box(&disks, 0.45, 1.0);
    let centres = packing::place(&disks, &walls, 1).expect("placement");
    let dt = 0.1 * critical_time(&disks, 5e7);
    let mut dem = Dem::new(&disks, &centres, walls, cfg.law(), dt, 0.002);
    if let Err(e) = protocols::isotropic(&mut dem, &cfg, &mut |_, _| {}) {
        eprintln!("bench packing: {e}");
    }
    let (contacts, _) = dem.contacts();
    eprintln!(
        "bench packing: {} grains, {} contacts",
        dem.len(),
        contacts.len()
    );
    dem
}

fn md_steps(c: &mut Criterion) {
    let dem = jammed_packing();
    let mut group = c.benchmark_group("md_1852_grains");
    group.throughput(Throughput::Elements(dem.len() as u64 * STEPS));
    group.sample_size(20);
    for threads in [1, 2] {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .expect("thread pool");
        let mut d = dem.clone();
        group.bench_function(format!("{threads}_threads_{STEPS}_steps"), |b| {
            b.iter(|| pool.install(|| d.run(STEPS)))
        });
    }
    group.finish();
}

criterion_group!(benches, md_steps);
criterion_main!(benches);
