//! The batch pipeline's stage-independent machinery: progress displays ([`progress`]) and
//! resumable, loss-free runs ([`ledger`]). Stages run in the paper's order, pictures ->
//! grains -> kinematics -> contacts -> forces -> calibration -> tables and plots; each
//! finishes states through the ledger, so a killed run resumes from the last finished state.

pub mod ledger;
pub mod progress;
