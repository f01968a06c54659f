//! grainforce: contact forces from speckled photographs of 2D granular assemblies.
//!
//! The stages run in the order of the method paper (Tolomeo et al., IJSS 2019):
//! 1. [`detect`]: binarisation and distance-transform grain detection (centre, radius);
//! 2. [`track`]: FFT particle image tracking, sub-pixel displacement and rotation per grain;
//! 3. [`contacts`]: contact detection with a gap threshold, grain-grain and grain-wall;
//! 4. [`forces`]: CEM (contact elasticity) and CDM (non-smooth contact dynamics);
//! 5. calibration of k_n against the machine's pressure ([`forces`]).
//!
//! [`mechanics`] judges any set of forces (Weber stress, equilibrium, network statistics);
//! [`synth`] makes ground truth (MD simulation and speckle rendering) and never calls the
//! methods it judges. [`frame`] holds the frames and small shared types, [`io`] the files.

pub mod config;
pub mod contacts;
pub mod detect;
pub mod forces;
pub mod frame;
pub mod io;
pub mod mechanics;
pub mod pipeline;
pub mod report;
pub mod score;
pub mod synth;
pub mod track;
pub mod validate;
