//! Warm starts for CDM: the previous state's solution on persisting contacts (history), and
//! combinations of normal and tangential forces from different sources (e.g. CEM normals).
//!
//! Forces are carried as (fn, ft) in each contact's own frame, so they follow the contact as
//! it turns; a contact seen from the other side keeps the same (fn, ft) (both n and t flip,
//! and so does the force, which is now exerted by the other grain).

use crate::frame::{Body, Contact, ContactForce};
use std::collections::HashMap;

/// The body pair of a contact, independent of which side is called i.
fn pair(c: &Contact) -> (Body, Body) {
    let a = Body::Grain(c.i);
    if a <= c.j { (a, c.j) } else { (c.j, a) }
}

/// The previous state's forces on the contacts that persist (same two bodies); contacts that
/// are new in this state start at zero.
pub fn history(
    previous: &[Contact],
    previous_forces: &[ContactForce],
    contacts: &[Contact],
) -> Vec<ContactForce> {
    let known: HashMap<(Body, Body), ContactForce> = previous
        .iter()
        .zip(previous_forces)
        .map(|(c, f)| (pair(c), *f))
        .collect();
    contacts
        .iter()
        .map(|c| known.get(&pair(c)).copied().unwrap_or_default())
        .collect()
}

/// Normal forces from one start and tangential forces from another, contact by contact.
pub fn combine(normal: &[ContactForce], tangential: &[ContactForce]) -> Vec<ContactForce> {
    normal
        .iter()
        .zip(tangential)
        .map(|(n, t)| ContactForce {
            fn_: n.fn_,
            ft: t.ft,
        })
        .collect()
}

/// Forces of one source with their normal parts scaled so that the mean normal force over the
/// loaded contacts is `mean_fn` (e.g. CEM normals with a guessed k_n, put on the right scale).
pub fn rescaled(forces: &[ContactForce], mean_fn: f64) -> Vec<ContactForce> {
    let mean = crate::mechanics::mean_normal_force(forces);
    let s = if mean > 0.0 { mean_fn / mean } else { 0.0 };
    forces
        .iter()
        .map(|f| ContactForce {
            fn_: f.fn_.max(0.0) * s,
            ft: f.ft * s,
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::frame::{Grain, WallSide, Walls};

    fn grain(x: f64) -> Grain {
        Grain {
            centre: [x, 0.0],
            radius: 1.0,
            theta: 0.0,
        }
    }

    #[test]
    fn history_carries_persisting_contacts_and_zeroes_new_ones() {
        let g = [grain(0.0), grain(2.0), grain(4.0)];
        let walls = Walls {
            x_left: -1.0,
            x_right: 5.0,
            y_bottom: -3.0,
            y_top: 3.0,
        };
        let prev = [
            Contact::between_grains(0, &g[0], 1, &g[1]),
            Contact::with_wall(0, &g[0], WallSide::Left, &walls),
        ];
        let f = [
            ContactForce { fn_: 3.0, ft: 0.5 },
            ContactForce { fn_: 7.0, ft: 0.0 },
        ];
        // The same pair seen from the other side, the wall contact, and a new contact.
        let now = [
            Contact::between_grains(1, &g[1], 0, &g[0]),
            Contact::between_grains(1, &g[1], 2, &g[2]),
            Contact::with_wall(0, &g[0], WallSide::Left, &walls),
        ];
        let h = history(&prev, &f, &now);
        assert_eq!(h, vec![f[0], ContactForce::default(), f[1]]);
    }

    #[test]
    fn combine_and_rescale() {
        let a = [
            ContactForce { fn_: 2.0, ft: 1.0 },
            ContactForce { fn_: -1.0, ft: 0.0 },
        ];
        let b = [
            ContactForce { fn_: 9.0, ft: -3.0 },
            ContactForce { fn_: 9.0, ft: 4.0 },
        ];
        let c = combine(&a, &b);
        assert_eq!(c[0], ContactForce { fn_: 2.0, ft: -3.0 });
        let r = rescaled(&a, 10.0);
        assert_eq!(r[0], ContactForce { fn_: 10.0, ft: 5.0 });
        assert_eq!(r[1].fn_, 0.0);
    }
}
