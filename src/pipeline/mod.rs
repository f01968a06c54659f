//! The batch pipeline's stage-independent machinery: the campaign loop that isolates failed
//! experiments ([`campaign`]), progress displays ([`progress`]), the run log ([`log`]) and
//! resumable, loss-free runs ([`ledger`]); the CDM force spread over geometry re-drawn within
//! the measurement error ([`uncertainty`]).
//! Stages run in the paper's order, pictures -> grains -> kinematics -> contacts -> forces ->
//! calibration -> tables and plots; each finishes states through the ledger, so a killed run
//! resumes from the last finished state. Memory over decoded pictures is bounded inside the
//! tracker (`max_pictures_in_flight`, [`crate::track::sequence::track_sequence_from`]).

pub mod campaign;
pub mod ledger;
pub mod log;
pub mod progress;
mod rims;
pub mod run;
pub mod uncertainty;
