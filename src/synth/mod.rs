//! Ground truth: synthetic experiments (MD simulation of rod assemblies, speckle rendering).
//! This stage never calls the methods it judges.

pub mod render;
