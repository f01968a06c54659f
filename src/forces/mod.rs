//! Contact-force inference (paper section 2): [`cem`] from contact elasticity and the measured
//! kinematics; [`calibrate`] scales the stiffness so the forces carry the machine's load.

pub mod calibrate;
pub mod cem;
