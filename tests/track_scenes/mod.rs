//! Rendered test scenes for the tracking tests: one grain (and optional neighbours) moved by a
//! known sub-pixel step and rotation, drawn by the speckle renderer (never by warping a
//! picture), so every error is measured against exact ground truth.

use grainforce::frame::PixelFrame;
use grainforce::io::image::Picture;
use grainforce::synth::render::{RenderOptions, Scene, SceneGrain, render};
use grainforce::track::GrainPx;

/// Pixel size of the test scenes (m/px); any value works, the tracker sees pixels.
pub const PIXEL_M: f64 = 1e-4;

/// A grain's pose in pixels: centre (u, v), radius, rotation (rad, CCW physical).
#[derive(Debug, Clone, Copy)]
pub struct Pose {
    pub id: u64,
    pub u: f64,
    pub v: f64,
    pub radius: f64,
    pub theta: f64,
}

impl Pose {
    pub fn grain(&self) -> GrainPx {
        GrainPx {
            u: self.u,
            v: self.v,
            radius: self.radius,
        }
    }
}

/// Render a `width` x `height` picture of the poses with the renderer's default speckle and
/// camera (noise sigma 2/255, 8-bit) unless `opts` says otherwise.
pub fn picture(
    width: usize,
    height: usize,
    poses: &[Pose],
    index: u64,
    opts: &RenderOptions,
) -> Picture {
    let frame = PixelFrame {
        pixel_size_m: PIXEL_M,
        height_px: height as f64,
        lens: None,
        roll: None,
        perspective: None,
    };
    let grains = poses
        .iter()
        .map(|p| SceneGrain {
            id: p.id,
            centre: frame.to_metres(p.u, p.v),
            radius: p.radius * PIXEL_M,
            theta: p.theta,
        })
        .collect();
    let scene = Scene {
        grains,
        walls: None,
        frame,
        width_px: width,
        height_px: height,
        picture_index: index,
    };
    render(&scene, opts)
}

/// Mean and standard deviation.
pub fn mean_std(x: &[f64]) -> (f64, f64) {
    let n = x.len() as f64;
    let mean = x.iter().sum::<f64>() / n;
    let var = x.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / (n - 1.0).max(1.0);
    (mean, var.sqrt())
}
