//! Contact-force inference (paper section 2): [`cem`] from contact elasticity and the measured
//! kinematics; [`cdm`] by non-smooth contact dynamics from a state's geometry and the machine's
//! wall loads; [`calibrate`] scales the stiffness so the forces carry the machine's load.

pub mod calibrate;
pub mod cdm;
pub mod cem;
