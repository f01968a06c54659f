//! After isotropic compression a small packing is static: per-grain force balance of the true
//! forces below 1e-3 <f_n> for non-rattlers, and their Weber stress equals the walls' stresses
//! within 1 %.

use grainforce::frame::{Body, WallSide};
use grainforce::mechanics::{self, network};
use grainforce::synth::config::SynthConfig;
use grainforce::synth::dem::Dem;
use grainforce::synth::{packing, protocols};

const SMALL: &str = r#"
seed = 11
[packing]
classes = [
  { diameter_m = 0.008, count = 17 },
  { diameter_m = 0.012, count = 9 },
  { diameter_m = 0.014, count = 9 },
  { diameter_m = 0.020, count = 5 },
]
[isotropic]
kappa = 1000.0
[camera]
width_px = 300
"#;

#[test]
fn isotropic_compression_ends_static_and_weber_matches_the_walls() {
    let cfg = SynthConfig::parse(SMALL, "small").unwrap();
    let disks = cfg.disks();
    let walls = packing::initial_box(&disks, 0.45, 1.0);
    let centres = packing::place(&disks, &walls, 11).unwrap();
    let dt = 0.1 * grainforce::synth::dem::critical_time(&disks, 5e7);
    let mut dem = Dem::new(&disks, &centres, walls, cfg.law(), dt, 0.002);
    let report = protocols::isotropic(&mut dem, &cfg, &mut |_, _| {}).unwrap();
    assert!(report.unbalanced_ratio < 1e-4);

    let grains = dem.grains();
    let (contacts, forces) = dem.contacts();
    let walls = dem.walls();
    let active: Vec<bool> = forces.iter().map(|f| f.fn_ > 0.0).collect();
    let rattler = network::rattlers(grains.len(), &contacts, &active);
    assert!(
        rattler.iter().filter(|r| !**r).count() >= 25,
        "most grains carry load"
    );
    let distance = mechanics::distance_from_equilibrium(&grains, &contacts, &forces);
    for (g, (d, r)) in distance.iter().zip(&rattler).enumerate() {
        if !r {
            assert!(*d < 1e-3, "grain {g}: |F|/<fn> = {d}");
        }
    }
    let weber = mechanics::weber_stress(&grains, &contacts, &forces, &walls, 0.06);
    let mut load = [0.0; 4];
    for (c, f) in contacts.iter().zip(&forces) {
        if let Body::Wall(w) = c.j {
            load[w as usize] += f.fn_;
        }
    }
    let sxx = 0.5 * (load[0] + load[1]) / (walls.height() * 0.06);
    let syy = 0.5 * (load[2] + load[3]) / (walls.width() * 0.06);
    assert!(
        (weber[0][0] / sxx - 1.0).abs() < 0.01,
        "{} vs {sxx}",
        weber[0][0]
    );
    assert!(
        (weber[1][1] / syy - 1.0).abs() < 0.01,
        "{} vs {syy}",
        weber[1][1]
    );
    // and the walls hold the target 2D pressure
    for side in WallSide::ALL {
        let p = load[side as usize] / walls.length(side);
        assert!((p / cfg.pressure_2d - 1.0).abs() < 2e-3, "{side:?}: {p}");
    }
}
