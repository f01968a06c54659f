//! The campaign file's raw schema: every leaf optional and spanned, so `[defaults]` and an
//! experiment's overrides can be layered key by key ([`Overlay`]) and any value's line quoted in
//! an error. `deny_unknown_fields` everywhere: a misspelt key is an error, not a silent default.

use super::{
    Background, Calibration, GapThreshold, Input, Method, NormalLaw, PatternReference, SweepOrder,
    WallMass, WarmStart,
};
use serde::Deserialize;
use std::path::PathBuf;
use toml::Spanned;

pub(super) type S<T> = Option<Spanned<T>>;

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct RawCampaign {
    pub(super) campaign: Option<RawCampaignTable>,
    pub(super) defaults: Option<RawSettings>,
    #[serde(default)]
    pub(super) experiment: Vec<Spanned<RawSettings>>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct RawCampaignTable {
    pub(super) out: S<PathBuf>,
    pub(super) max_pictures_in_flight: S<usize>,
}

#[derive(Deserialize, Default, Clone)]
#[serde(deny_unknown_fields)]
pub(super) struct RawSettings {
    pub(super) name: S<String>,
    pub(super) folder: S<PathBuf>,
    pub(super) input: S<Input>,
    pub(super) pixel_size_m: S<f64>,
    pub(super) lens: S<crate::frame::Lens>,
    pub(super) walls: S<crate::contacts::walls::WallPlacement>,
    pub(super) camera_roll_deg: S<super::CameraRoll>,
    pub(super) perspective: S<super::Auto>,
    pub(super) rod_length_m: S<f64>,
    pub(super) density_kg_m3: S<f64>,
    pub(super) friction: S<f64>,
    pub(super) wall_friction: S<f64>,
    pub(super) kn_guess_n_m: S<f64>,
    pub(super) kt_ratio: S<f64>,
    pub(super) methods: S<Vec<Method>>,
    pub(super) states: S<RawStates>,
    pub(super) detection: Option<RawDetection>,
    pub(super) tracking: Option<RawTracking>,
    pub(super) contacts: Option<RawContacts>,
    pub(super) cem: Option<RawCem>,
    pub(super) cdm: Option<RawCdm>,
    pub(super) calibration: S<Calibration>,
    pub(super) report: Option<RawReport>,
}

#[derive(Deserialize, Clone, Copy)]
#[serde(deny_unknown_fields)]
pub(super) struct RawStates {
    pub(super) first: Option<usize>,
    pub(super) last: Option<usize>,
}

#[derive(Deserialize, Default, Clone)]
#[serde(deny_unknown_fields)]
pub(super) struct RawDetection {
    pub(super) fixed_threshold: S<f64>,
    pub(super) min_radius_px: S<f64>,
    pub(super) diameter_classes_m: S<Vec<f64>>,
    pub(super) average_pictures: S<usize>,
    pub(super) flat_field: S<bool>,
}

#[derive(Deserialize, Default, Clone)]
#[serde(deny_unknown_fields)]
pub(super) struct RawTracking {
    pub(super) pattern_ratio: S<f64>,
    pub(super) taper: S<f64>,
    pub(super) search_px: S<usize>,
    pub(super) rescue_px: S<usize>,
    pub(super) rescue_below: S<f64>,
    pub(super) lost_below: S<f64>,
    pub(super) min_visible: S<f64>,
    pub(super) tolerance_px: S<f64>,
    pub(super) max_iterations: S<usize>,
    pub(super) reference: S<PatternReference>,
}

#[derive(Deserialize, Default, Clone)]
#[serde(deny_unknown_fields)]
pub(super) struct RawContacts {
    pub(super) gap_threshold: S<GapThreshold>,
    pub(super) flagged_margin_px: S<f64>,
    pub(super) place_lost: S<bool>,
}

#[derive(Deserialize, Default, Clone)]
#[serde(deny_unknown_fields)]
pub(super) struct RawCem {
    pub(super) normal: S<NormalLaw>,
    pub(super) strain_window: S<usize>,
}

#[derive(Deserialize, Default, Clone)]
#[serde(deny_unknown_fields)]
pub(super) struct RawCdm {
    pub(super) impulse_tolerance: S<f64>,
    pub(super) equilibrium_tolerance: S<f64>,
    pub(super) load_tolerance: S<f64>,
    pub(super) max_sweeps: S<usize>,
    pub(super) check_every: S<usize>,
    pub(super) sweeps_per_step: S<usize>,
    pub(super) order: S<SweepOrder>,
    pub(super) threads: S<usize>,
    pub(super) seed: S<u64>,
    pub(super) relaxation: S<f64>,
    pub(super) theta: S<f64>,
    pub(super) flow: S<crate::forces::cdm::FlowRule>,
    pub(super) wall_mass: S<WallMass>,
    pub(super) warm_start: S<WarmStart>,
    pub(super) gap_sigma_px: S<f64>,
    pub(super) radius_sigma_px: S<f64>,
    pub(super) uncertainty_runs: S<usize>,
    pub(super) hold_unbalanced: S<f64>,
    pub(super) fixed_walls: S<Vec<crate::frame::WallSide>>,
}

#[derive(Deserialize, Default, Clone)]
#[serde(deny_unknown_fields)]
pub(super) struct RawReport {
    pub(super) map_states: S<Vec<usize>>,
    pub(super) background: S<Background>,
}

/// Layering of an experiment's settings over the defaults: a key set in `over` wins.
pub(super) trait Overlay {
    fn overlay(self, over: Self) -> Self;
}

impl<T: Overlay> Overlay for Option<T> {
    fn overlay(self, over: Self) -> Self {
        match (self, over) {
            (Some(a), Some(b)) => Some(a.overlay(b)),
            (a, b) => b.or(a),
        }
    }
}

/// Implements [`Overlay`] for a raw struct: leaves replace, sub-tables layer key by key. The
/// struct literal makes the compiler check that every field is listed.
macro_rules! overlay {
    ($ty:ident { $($leaf:ident),* $(,)? } $(tables { $($sub:ident),* })?) => {
        impl Overlay for $ty {
            fn overlay(self, over: Self) -> Self {
                $ty {
                    $($leaf: over.$leaf.or(self.$leaf),)*
                    $($($sub: self.$sub.overlay(over.$sub),)*)?
                }
            }
        }
    };
}

overlay!(RawSettings {
    name, folder, input, pixel_size_m, lens, walls, camera_roll_deg, perspective, rod_length_m,
    density_kg_m3, friction, wall_friction, kn_guess_n_m, kt_ratio, methods, states, calibration
} tables { detection, tracking, contacts, cem, cdm, report });
overlay!(RawDetection {
    fixed_threshold,
    min_radius_px,
    diameter_classes_m,
    average_pictures,
    flat_field
});
overlay!(RawTracking {
    pattern_ratio,
    taper,
    search_px,
    rescue_px,
    rescue_below,
    lost_below,
    min_visible,
    tolerance_px,
    max_iterations,
    reference
});
overlay!(RawContacts {
    gap_threshold,
    flagged_margin_px,
    place_lost
});
overlay!(RawCem {
    normal,
    strain_window
});
overlay!(RawCdm {
    impulse_tolerance,
    equilibrium_tolerance,
    load_tolerance,
    max_sweeps,
    check_every,
    sweeps_per_step,
    order,
    threads,
    seed,
    relaxation,
    theta,
    flow,
    wall_mass,
    warm_start,
    gap_sigma_px,
    radius_sigma_px,
    uncertainty_runs,
    hold_unbalanced,
    fixed_walls
});
overlay!(RawReport {
    map_states,
    background
});
