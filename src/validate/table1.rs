//! Report section 1: the paper's Table 1 (packing fraction, coordination number, degree of
//! hyperstaticity, rattlers) of the three MD cases kappa = 100, 1000, 10000 in their isotropic
//! state (row 0 of `truth/states.csv`), beside the paper's values, with the Weber stress of the
//! true forces against the walls' as a check that the state is static.

use super::{Check, Context, Limit, Section, number};
use crate::io::tables::{GrainRow, read_csv};
use crate::synth::snapshot::StateRow;
use std::fmt::Write as _;

/// The paper's Table 1: (kappa, phi, z, h, rattler %).
const PAPER: [(f64, f64, f64, f64, f64); 3] = [
    (100.0, 0.848, 3.78, 1601.0, 4.2),
    (1000.0, 0.828, 2.81, 409.0, 15.5),
    (10000.0, 0.825, 2.56, 196.0, 19.7),
];

/// The scenes this section reads, one per kappa.
pub const SCENES: [&str; 3] = ["kappa100", "kappa1000", "kappa10000"];

/// The isotropic state of a scene and its number of grains.
fn isotropic(ctx: &Context, scene: &str) -> anyhow::Result<(StateRow, usize)> {
    let dir = ctx.scene(scene)?;
    let rows: Vec<StateRow> = read_csv(&dir.join("truth/states.csv"))?;
    let state = rows
        .into_iter()
        .next()
        .ok_or_else(|| anyhow::anyhow!("{scene}: truth/states.csv has no state"))?;
    let grains: Vec<GrainRow> = read_csv(&dir.join("truth/grains.csv"))?;
    Ok((state, grains.iter().filter(|r| r.state == 0).count()))
}

pub fn section(ctx: &Context) -> anyhow::Result<Section> {
    let mut md = String::from(
        "Isotropic state of each MD case (row 0 of `truth/states.csv`; `grainforce synth \
         config/synth_kappaK.toml`). z counts non-rattlers with wall contacts; h is eq. 3, \
         h = 2 N_c + 3 N_r - 3 N_p. Values in brackets are the paper's.\n\n\
         | kappa | grains | phi | z | h | rattlers % | Weber vs walls |\n|---|---|---|---|---|---|---|\n",
    );
    let mut checks = Vec::new();
    for (scene, &(kappa, phi, z, h, rattlers)) in SCENES.iter().zip(&PAPER) {
        let (s, grains) = isotropic(ctx, scene)?;
        let p_weber = 0.5 * (s.weber_xx_pa + s.weber_yy_pa);
        let weber_error = (p_weber - s.p_pa).abs() / s.p_pa;
        let _ = writeln!(
            md,
            "| {kappa} | {grains} | {:.3} ({phi}) | {:.2} ({z}) | {} ({h}) | {:.1} ({rattlers}) | {:.2} % |",
            s.phi,
            s.z,
            s.h_eq3,
            100.0 * s.rattler_fraction,
            100.0 * weber_error
        );
        checks.push(Check::required(
            format!("kappa {kappa}: Weber p against wall p, relative error (static state)"),
            weber_error,
            Limit::AtMost(0.01),
        ));
        checks.push(
            Check::target(
                format!("kappa {kappa}: phi, distance from the paper's"),
                (s.phi - phi).abs(),
                Limit::AtMost(0.01),
            )
            .paper(number(phi)),
        );
        checks.push(
            Check::target(
                format!("kappa {kappa}: rattlers %, distance from the paper's"),
                (100.0 * s.rattler_fraction - rattlers).abs(),
                Limit::AtMost(3.0),
            )
            .paper(format!("{rattlers} %")),
        );
    }
    md.push_str(
        "\nWhere we differ: phi is about 0.02 below the paper's (friction is active during the \
         isotropic compression, and the wall layers are looser); z and h are higher at large \
         kappa because wall contacts are counted. The trends with kappa are the paper's.\n",
    );
    Ok(Section {
        title: "1. The MD cases (paper Table 1)".into(),
        markdown: md,
        checks,
        seconds: 0.0,
    })
}
