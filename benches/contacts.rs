//! Speed of contact detection (neighbour grid against all pairs), of the rank of the
//! equilibrium matrix and of one CEM step, on a 1852-grain packing like the paper's.

use criterion::{Criterion, criterion_group, criterion_main};
use grainforce::contacts::detect_contacts;
use grainforce::forces::cem::{CemParams, CemState, NormalLaw, step};
use grainforce::frame::{ContactForce, Grain, Walls};
use grainforce::mechanics::network::equilibrium_rank;
use rand::{Rng, SeedableRng};
use std::hint::black_box;

/// 1852 disks on a triangular lattice (spacing 2 mm), radii shrunk by up to 0.6 %, so a gap
/// threshold of 7 um keeps about 3.8 contacts per grain.
fn packing() -> (Vec<Grain>, Walls) {
    let mut rng = rand_pcg::Pcg64::seed_from_u64(1);
    let a = 2e-3;
    let (cols, rows) = (43, 44);
    let mut grains = Vec::new();
    for r in 0..rows {
        for c in 0..cols {
            if grains.len() == 1852 {
                break;
            }
            let x = a * (c as f64 + 0.5 + 0.5 * (r % 2) as f64);
            let y = a * (0.5 + r as f64 * 3f64.sqrt() / 2.0);
            grains.push(Grain {
                centre: [x, y],
                radius: 0.5 * a * (1.0 - rng.random_range(0.0..0.006)),
                theta: 0.0,
            });
        }
    }
    let walls = Walls {
        x_left: 0.0,
        x_right: a * (cols as f64 + 0.5),
        y_bottom: 0.0,
        y_top: a * (rows as f64 * 3f64.sqrt() / 2.0 + 0.5),
    };
    (grains, walls)
}

fn all_pairs(grains: &[Grain], threshold: f64) -> usize {
    let mut n = 0;
    for i in 0..grains.len() {
        for j in i + 1..grains.len() {
            let (a, b) = (&grains[i], &grains[j]);
            let d = (b.centre[0] - a.centre[0]).hypot(b.centre[1] - a.centre[1]);
            n += usize::from(d - a.radius - b.radius < threshold);
        }
    }
    n
}

fn bench(c: &mut Criterion) {
    let (grains, walls) = packing();
    let threshold = 7e-6;
    let contacts = detect_contacts(&grains, &walls, threshold);
    let ind = equilibrium_rank(&grains, &contacts, &vec![true; contacts.len()]);
    eprintln!(
        "{} grains, {} contacts, rank {}, h {}, k {}",
        grains.len(),
        contacts.len(),
        ind.rank,
        ind.h,
        ind.k
    );
    let mut g = c.benchmark_group("contacts");
    g.sample_size(20);
    g.bench_function("detect_grid_1852", |b| {
        b.iter(|| detect_contacts(black_box(&grains), &walls, threshold))
    });
    g.bench_function("all_pairs_1852", |b| {
        b.iter(|| all_pairs(black_box(&grains), threshold))
    });
    g.bench_function("equilibrium_rank_1852", |b| {
        b.iter(|| equilibrium_rank(black_box(&grains), &contacts, &vec![true; contacts.len()]))
    });
    let mut rng = rand_pcg::Pcg64::seed_from_u64(2);
    let moved: Vec<Grain> = grains
        .iter()
        .map(|g| Grain {
            centre: [
                g.centre[0] + rng.random_range(-1e-7..1e-7),
                g.centre[1] + rng.random_range(-1e-7..1e-7),
            ],
            radius: g.radius,
            theta: g.theta + rng.random_range(-1e-4..1e-4),
        })
        .collect();
    let moved_contacts = detect_contacts(&moved, &walls, threshold);
    let a = CemState {
        grains: &grains,
        walls,
        contacts: &contacts,
    };
    let b = CemState {
        grains: &moved,
        walls,
        contacts: &moved_contacts,
    };
    let forces = vec![ContactForce { fn_: 10.0, ft: 1.0 }; contacts.len()];
    let p = CemParams {
        k_n: 5e7,
        k_t: 5e7,
        mu: 0.5,
        mu_wall: 0.0,
        normal: NormalLaw::Incremental,
        window: 1,
    };
    g.bench_function("cem_step_1852", |bch| {
        bch.iter(|| step(black_box(&a), &forces, &b, &p))
    });
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
