//! The batch pipeline's stage-independent machinery: the campaign loop that isolates failed
//! experiments ([`campaign`]), bounded memory over decoded pictures ([`budget`]), progress
//! displays ([`progress`]), the run log ([`log`]) and resumable, loss-free runs ([`ledger`]).
//! Stages run in the paper's order, pictures -> grains -> kinematics -> contacts -> forces ->
//! calibration -> tables and plots; each finishes states through the ledger, so a killed run
//! resumes from the last finished state.

pub mod budget;
pub mod campaign;
pub mod ledger;
pub mod log;
pub mod progress;
pub mod run;
