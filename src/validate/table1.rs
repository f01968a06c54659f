//! Report section 1: the paper's Table 1 (packing fraction, coordination number, degree of
//! hyperstaticity, rattlers) of the three MD cases kappa = 100, 1000, 10000 in their isotropic
//! state (row 0 of `truth/states.csv`), beside the paper's values, with the Weber stress of the
//! true forces against the walls' as a check that the state is static.
//!
//! The paper's z is contacts per particle over all particles, rattlers included: its own
//! Table 1 satisfies eq. 3 only that way (N_c = (3 (N_p - N_r) + h) / 2 from its h and
//! rattlers gives 2 N_c / N_p = 3.74 / 2.76 / 2.51 against its z 3.78 / 2.81 / 2.56, while
//! over non-rattlers it would be 3.90 / 3.26 / 3.13). So the table gives both counts.

use super::cdm::rows_of_states;
use super::{Check, Context, Limit, Section, number};
use crate::frame::Body;
use crate::io::tables::{GrainRow, TruthContactRow};
use crate::synth::snapshot::StateRow;
use std::collections::BTreeSet;
use std::fmt::Write as _;
use std::path::Path;

/// The paper's Table 1: (kappa, phi, z, h, rattler %).
const PAPER: [(f64, f64, f64, f64, f64); 3] = [
    (100.0, 0.848, 3.78, 1601.0, 4.2),
    (1000.0, 0.828, 2.81, 409.0, 15.5),
    (10000.0, 0.825, 2.56, 196.0, 19.7),
];

/// The scenes this section reads, one per kappa.
pub const SCENES: [&str; 3] = ["kappa100", "kappa1000", "kappa10000"];

/// The isotropic state of a scene: its row, its number of grains, and its coordination
/// number counted as the paper does, 2 N_c / N_p over all grains (a wall contact counts once).
fn isotropic(ctx: &Context, scene: &str) -> anyhow::Result<(StateRow, usize, f64)> {
    let dir = ctx.scene(scene)?;
    let state: StateRow = state_zero::<StateRow>(&dir, "truth/states.csv")?
        .into_iter()
        .next()
        .ok_or_else(|| anyhow::anyhow!("{scene}: truth/states.csv has no state"))?;
    let grains: Vec<GrainRow> = state_zero(&dir, "truth/grains.csv")?;
    let contacts: Vec<TruthContactRow> = state_zero(&dir, "truth/contacts.csv")?;
    let ends: usize = contacts
        .iter()
        .map(|c| match c.j.parse::<Body>() {
            Ok(Body::Grain(_)) => 2,
            _ => 1,
        })
        .sum();
    let z_all = ends as f64 / grains.len().max(1) as f64;
    Ok((state, grains.len(), z_all))
}

/// The rows of state 0 of a truth table (read up to state 1 only).
fn state_zero<T: serde::de::DeserializeOwned>(dir: &Path, file: &str) -> anyhow::Result<Vec<T>> {
    let mut rows = rows_of_states(&dir.join(file), &BTreeSet::from([0]))?;
    Ok(rows.remove(&0).unwrap_or_default())
}

pub fn section(ctx: &Context) -> anyhow::Result<Section> {
    let mut md = String::from(
        "Isotropic state of each MD case (row 0 of `truth/states.csv`; `grainforce synth \
         config/synth_kappaK.toml`). z is contacts per grain over all grains, as the paper counts \
         (its Table 1 satisfies eq. 3 only that way); z non-rattlers is over the grains that carry \
         load, grainforce's `states.csv` column. A wall contact counts once. h is eq. 3, \
         h = 2 N_c + 3 N_r - 3 N_p. Values in brackets are the paper's.\n\n\
         | kappa | grains | phi | z | z non-rattlers | h | rattlers % | Weber vs walls |\n\
         |---|---|---|---|---|---|---|---|\n",
    );
    let mut checks = Vec::new();
    for (scene, &(kappa, phi, z, h, rattlers)) in SCENES.iter().zip(&PAPER) {
        let (s, grains, z_all) = isotropic(ctx, scene)?;
        let p_weber = 0.5 * (s.weber_xx_pa + s.weber_yy_pa);
        let weber_error = (p_weber - s.p_pa).abs() / s.p_pa;
        let _ = writeln!(
            md,
            "| {kappa} | {grains} | {:.3} ({phi}) | {z_all:.2} ({z}) | {:.2} | {} ({h}) | {:.1} ({rattlers}) | {:.2} % |",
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
                format!(
                    "kappa {kappa}: z (contacts per grain, all grains), distance from the paper's"
                ),
                (z_all - z).abs(),
                Limit::AtMost(0.1),
            )
            .paper(number(z)),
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
        "\nWhere we differ: phi is about 0.02 below the paper's at every kappa (friction is \
         active during the isotropic compression; docs/STAGES.md). Counted as the paper \
         counts, z is the paper's at kappa 1000 and 10000; at kappa 100 the packing is looser \
         than the paper's (lower z, more rattlers, lower h). h is higher than the paper's at \
         large kappa, where its own h is 80-100 below what its z and rattlers give through \
         eq. 3 (z N_p - 3 (N_p - N_r)); ours counts each wall contact as two equations. The \
         trends with kappa are the paper's.\n",
    );
    Ok(Section {
        title: "1. The MD cases (paper Table 1)".into(),
        markdown: md,
        checks,
        seconds: 0.0,
    })
}
