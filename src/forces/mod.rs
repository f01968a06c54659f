//! Contact-force inference from a state's geometry: CDM (non-smooth contact dynamics).

pub mod cdm;
