//! Speckle photographs of a scene of disks: the pictures the detection and tracking stages judge.
//!
//! Each grain carries its own speckle pattern fixed in its body frame: a Poisson set of black
//! disks ("blobs") on a white face, seeded by the grain id, with a density chosen so that the
//! blobs cover `fill_fraction` of the face (coverage of a Boolean disk model is 1 - exp(-lambda
//! pi r^2)). Voids are dark and the walls (the region outside the walls' inner faces) are drawn
//! in their own gray or left as void.
//!
//! A pixel is the mean of `supersample` x `supersample` point evaluations of the continuous scene
//! at its sub-pixel points, each point mapped into the body frame of the grain under it, so any
//! sub-pixel translation and any rotation is rendered exactly, never by warping a picture. Each
//! point edge (grain rim, blob rim) is given the coverage of a sample cell across it (a linear
//! ramp one sample spacing wide), which makes the pixel values continuous in the grain's pose.
//! Optional uneven lighting (lens vignetting, a gradient from a lamp on one side, and exposure
//! flicker from picture to picture), optics (a Gaussian blur) and camera noise (Gaussian, then
//! quantisation to the bit depth) follow. Rows are rendered in parallel; a cell grid over the
//! picture lets each point test only nearby grains, and each grain's blobs are bucketed on a
//! small body-frame grid so a point tests only the few blobs near it.
//!
//! Files: `speckle` (the grains' patterns and edge coverage), `raster` (the supersampled
//! pixels), `camera` (lighting, blur, noise, quantisation); this one holds the options, the
//! scene and [`render`].

mod camera;
mod raster;
mod speckle;

use camera::{add_noise_and_quantise, gaussian_blur, illuminate};
use rand::{Rng, SeedableRng};
use raster::prepare;
use std::f64::consts::PI;
use std::path::Path;

use crate::frame::{PixelFrame, Vec2, Walls};
use crate::io::image::{BitDepth, Encoding, Picture, PictureError, PictureFormat, write_gray};
use rand_pcg::Pcg64;
use rayon::prelude::*;
use serde::Deserialize;

/// The `[render]` table of a synth TOML.
#[derive(Deserialize, Clone, Debug, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct RenderOptions {
    /// Point evaluations per pixel along each axis (>= 4).
    pub supersample: u32,
    /// Radius of a speckle blob (px).
    pub speckle_radius_px: f64,
    /// Fraction of a grain's face covered by black blobs (0 = plain face, about 0.5 normal).
    pub fill_fraction: f64,
    /// Standard deviation of the optical Gaussian blur (px); 0 = none.
    pub blur_sigma_px: f64,
    /// Standard deviation of the Gaussian camera noise, in gray levels of 255.
    pub noise_sigma: f64,
    /// Bits per sample of the written picture: 8 or 16 (JPEG: 8).
    pub bit_depth: BitDepth,
    /// File format: "png", "tiff" or "jpeg" (lossy, as cameras write it).
    pub format: PictureFormat,
    /// The JPEG encoder's quality, 1..=100 (read only with `format = "jpeg"`).
    pub jpeg_quality: u8,
    /// Gray level (0..1) of a grain's white face.
    pub grain_level: f64,
    /// Gray level (0..1) of the black speckle blobs.
    pub speckle_level: f64,
    /// Gray level (0..1) of the voids between grains.
    pub void_level: f64,
    /// Gray level (0..1) of the walls.
    pub wall_level: f64,
    /// Draw the walls (the region outside their inner faces); false leaves it as void.
    pub draw_walls: bool,
    /// Seed of the speckle patterns (mixed with each grain id) and of the camera noise.
    pub seed: u64,
    /// Light lost at the picture's corners to lens vignetting (0..0.9; 0 = none): the scene is
    /// lit by 1 - vignetting x (distance from the picture centre / half its diagonal)^2.
    pub vignetting: f64,
    /// Light lost across the picture from its left edge to its right (0..0.9; 0 = none), as
    /// under a lamp on one side: the scene is lit by 1 - light_gradient x u / width.
    pub light_gradient: f64,
    /// Standard deviation of each picture's exposure about 1 (0..0.2; 0 = none), as lamp
    /// flicker or auto-exposure would make it: one gain per picture, seeded by its index.
    pub exposure_jitter: f64,
}

impl Default for RenderOptions {
    fn default() -> Self {
        RenderOptions {
            supersample: 4,
            speckle_radius_px: 3.0,
            fill_fraction: 0.5,
            blur_sigma_px: 0.5,
            noise_sigma: 2.0,
            bit_depth: BitDepth::Eight,
            format: PictureFormat::Png,
            jpeg_quality: 95,
            grain_level: 0.9,
            speckle_level: 0.1,
            void_level: 0.03,
            wall_level: 0.5,
            draw_walls: true,
            seed: 1,
            vignetting: 0.0,
            light_gradient: 0.0,
            exposure_jitter: 0.0,
        }
    }
}

impl RenderOptions {
    /// The light on the scene at image point (u, v) of a picture of `(width, height)` px, from
    /// the vignetting and the gradient (the exposure aside): 1 where both are off.
    pub fn light_at(&self, u: f64, v: f64, (width, height): (f64, f64)) -> f64 {
        let (du, dv) = (u - width / 2.0, v - height / 2.0);
        let half_diagonal2 = (width * width + height * height) / 4.0;
        let vignette = 1.0 - self.vignetting * (du * du + dv * dv) / half_diagonal2;
        vignette * (1.0 - self.light_gradient * u / width)
    }
}

/// A `[render]` value out of range; names the key.
#[derive(Debug, thiserror::Error, PartialEq)]
#[error("[render] {key}: {message}")]
pub struct RenderOptionError {
    pub key: &'static str,
    pub message: String,
}

impl RenderOptions {
    /// Check every value's range; the error names the offending key.
    pub fn validate(&self) -> Result<(), RenderOptionError> {
        let bad = |key, message: String| Err(RenderOptionError { key, message });
        if self.format == PictureFormat::Jpeg && self.bit_depth != BitDepth::Eight {
            return bad(
                "bit_depth",
                "JPEG stores 8 bits per sample: set bit_depth = 8, or format = \"tiff\"".into(),
            );
        }
        if !(1..=100).contains(&self.jpeg_quality) {
            return bad(
                "jpeg_quality",
                format!("must be 1..=100, got {}", self.jpeg_quality),
            );
        }
        if self.supersample < 4 || self.supersample > 32 {
            return bad(
                "supersample",
                format!("must be 4..=32 per axis, got {}", self.supersample),
            );
        }
        if !(self.speckle_radius_px >= 0.5 && self.speckle_radius_px <= 1000.0) {
            return bad(
                "speckle_radius_px",
                format!("must be 0.5..=1000 px, got {}", self.speckle_radius_px),
            );
        }
        if !(0.0..=0.95).contains(&self.fill_fraction) {
            return bad(
                "fill_fraction",
                format!("must be 0..=0.95, got {}", self.fill_fraction),
            );
        }
        if !(0.0..=50.0).contains(&self.blur_sigma_px) {
            return bad(
                "blur_sigma_px",
                format!("must be 0..=50 px, got {}", self.blur_sigma_px),
            );
        }
        if !(0.0..=255.0).contains(&self.noise_sigma) {
            return bad(
                "noise_sigma",
                format!("must be 0..=255 gray levels, got {}", self.noise_sigma),
            );
        }
        let levels = [
            ("grain_level", self.grain_level),
            ("speckle_level", self.speckle_level),
            ("void_level", self.void_level),
            ("wall_level", self.wall_level),
        ];
        for (key, v) in levels {
            if !(0.0..=1.0).contains(&v) {
                return bad(key, format!("must be a gray level in 0..=1, got {v}"));
            }
        }
        let lighting = [
            ("vignetting", self.vignetting, 0.9),
            ("light_gradient", self.light_gradient, 0.9),
            ("exposure_jitter", self.exposure_jitter, 0.2),
        ];
        for (key, v, max) in lighting {
            if !(0.0..=max).contains(&v) {
                return bad(key, format!("must be a fraction in 0..={max}, got {v}"));
            }
        }
        Ok(())
    }
}

/// One disk of a scene in the physical frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SceneGrain {
    /// Stable grain id: seeds the grain's speckle pattern.
    pub id: u64,
    /// Centre (m).
    pub centre: Vec2,
    /// Radius (m).
    pub radius: f64,
    /// Rotation (rad, counter-clockwise in the physical frame) of the body frame.
    pub theta: f64,
}

/// What a picture shows: grains, optional walls, the pixel frame and the picture size.
#[derive(Debug, Clone)]
pub struct Scene {
    pub grains: Vec<SceneGrain>,
    pub walls: Option<Walls>,
    pub frame: PixelFrame,
    pub width_px: usize,
    pub height_px: usize,
    /// Index of the picture in its sequence: seeds this picture's camera noise.
    pub picture_index: u64,
}

/// Render the scene: supersampled speckle, lit by the lighting options, then blur, camera
/// noise and quantisation to the bit depth (so the picture equals what [`write_picture`]
/// stores, but for JPEG's own losses). `opts` must be valid.
pub fn render(scene: &Scene, opts: &RenderOptions) -> Picture {
    let prepared = prepare(scene, opts);
    let (w, h) = (scene.width_px, scene.height_px);
    let mut pic = Picture::filled(w, h, 0.0);
    pic.data
        .par_chunks_mut(w.max(1))
        .enumerate()
        .for_each(|(r, row)| prepared.row(r, row));
    illuminate(&mut pic, opts, scene.picture_index);
    if opts.blur_sigma_px > 0.0 {
        gaussian_blur(&mut pic, opts.blur_sigma_px);
    }
    add_noise_and_quantise(&mut pic, opts, scene.picture_index);
    pic
}

/// Write a rendered picture in the options' bit depth and format, atomically.
pub fn write_picture(
    path: &Path,
    picture: &Picture,
    opts: &RenderOptions,
) -> Result<(), PictureError> {
    let encoding = Encoding {
        format: opts.format,
        depth: opts.bit_depth,
        jpeg_quality: opts.jpeg_quality,
    };
    write_gray(path, picture, encoding)
}

/// A random cluster of touching disks `[u, v, r]` (px) for tests and benches of the stages that
/// read pictures: each disk is placed tangent to a random earlier one (overlapping it by
/// `overlap` px), and kept if it overlaps no other by more and stays `margin` px inside the
/// picture. Stops at `count` disks or after 200 attempts per disk.
pub fn touching_disks(
    width: f64,
    height: f64,
    radii: (f64, f64),
    count: usize,
    overlap: f64,
    margin: f64,
    seed: u64,
) -> Vec<[f64; 3]> {
    let mut rng = Pcg64::seed_from_u64(seed);
    let mut disks: Vec<[f64; 3]> = Vec::with_capacity(count);
    let first = rng.random_range(radii.0..=radii.1);
    disks.push([width / 2.0, height / 2.0, first]);
    let mut attempts = 0;
    while disks.len() < count && attempts < 200 * count {
        attempts += 1;
        let a = disks[rng.random_range(0..disks.len())];
        let r = rng.random_range(radii.0..=radii.1);
        let phi = rng.random_range(0.0..2.0 * PI);
        let d = a[2] + r - overlap;
        let (u, v) = (a[0] + d * phi.cos(), a[1] + d * phi.sin());
        let inside = u - r >= margin
            && v - r >= margin
            && u + r <= width - margin
            && v + r <= height - margin;
        let free = disks
            .iter()
            .all(|o| (o[0] - u).hypot(o[1] - v) >= o[2] + r - overlap - 1e-9);
        if inside && free {
            disks.push([u, v, r]);
        }
    }
    disks
}

impl Scene {
    /// A scene of disks given in pixels `[u, v, r]` (ids in order, no rotation, no walls).
    pub fn of_pixel_disks(
        disks: &[[f64; 3]],
        width: usize,
        height: usize,
        pixel_size_m: f64,
    ) -> Scene {
        let frame = PixelFrame {
            pixel_size_m,
            height_px: height as f64,
            lens: None,
            roll: None,
            perspective: None,
        };
        let grains = disks
            .iter()
            .enumerate()
            .map(|(i, d)| SceneGrain {
                id: i as u64,
                centre: frame.to_metres(d[0], d[1]),
                radius: d[2] * pixel_size_m,
                theta: 0.0,
            })
            .collect();
        Scene {
            grains,
            walls: None,
            frame,
            width_px: width,
            height_px: height,
            picture_index: 0,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const S: f64 = 1e-4;

    pub(super) fn scene(grains: Vec<SceneGrain>, w: usize, h: usize) -> Scene {
        Scene {
            grains,
            walls: None,
            frame: PixelFrame {
                pixel_size_m: S,
                height_px: h as f64,
                lens: None,
                roll: None,
                perspective: None,
            },
            width_px: w,
            height_px: h,
            picture_index: 0,
        }
    }

    pub(super) fn grain_px(id: u64, u: f64, v: f64, r: f64, theta: f64, h: usize) -> SceneGrain {
        SceneGrain {
            id,
            centre: [u * S, (h as f64 - v) * S],
            radius: r * S,
            theta,
        }
    }

    pub(super) fn quiet() -> RenderOptions {
        RenderOptions {
            noise_sigma: 0.0,
            blur_sigma_px: 0.0,
            bit_depth: BitDepth::Sixteen,
            ..RenderOptions::default()
        }
    }

    /// Intensity-weighted centroid of (pixel - void level).
    fn centroid(pic: &Picture, void: f32) -> (f64, f64) {
        let (mut m, mut mu, mut mv) = (0.0, 0.0, 0.0);
        for r in 0..pic.height {
            for c in 0..pic.width {
                let w = (pic.get(c, r) - void) as f64;
                m += w;
                mu += w * (c as f64 + 0.5);
                mv += w * (r as f64 + 0.5);
            }
        }
        (mu / m, mv / m)
    }

    #[test]
    fn plain_disk_centroid_matches_scene() {
        let opts = RenderOptions {
            fill_fraction: 0.0,
            ..quiet()
        };
        let mut worst: f64 = 0.0;
        for (k, (u, v)) in [(40.0, 41.0), (40.37, 41.81), (39.913, 40.052)]
            .into_iter()
            .enumerate()
        {
            let sc = scene(vec![grain_px(k as u64, u, v, 25.3, 0.0, 82)], 82, 82);
            let pic = render(&sc, &opts);
            let (cu, cv) = centroid(&pic, opts.void_level as f32);
            worst = worst.max((cu - u).abs()).max((cv - v).abs());
        }
        assert!(worst < 0.01, "centroid error {worst} px");
    }

    /// Complex moments c_m = sum darkness (z/radius)^m (1 - |z/radius|^2)^2 (m = 1..=orders) of
    /// the speckle about a known centre, z = x + i y in the physical sense (y up): smooth weights,
    /// so their pixel sums are accurate on a band-limited picture. A rotation by delta
    /// multiplies c_m by exp(i m delta).
    fn angular_harmonics(
        pic: &Picture,
        u0: f64,
        v0: f64,
        radius: f64,
        orders: usize,
    ) -> Vec<(f64, f64)> {
        let mut c = vec![(0.0, 0.0); orders];
        for r in 0..pic.height {
            for col in 0..pic.width {
                let x = col as f64 + 0.5 - u0;
                let y = -(r as f64 + 0.5 - v0);
                let d = x.hypot(y);
                if d > radius {
                    continue;
                }
                let w = (1.0 - pic.get(col, r) as f64) * (1.0 - (d / radius).powi(2)).powi(2);
                let (zx, zy) = (x / radius, y / radius);
                let (mut px, mut py) = (w, 0.0);
                for cm in c.iter_mut() {
                    (px, py) = (px * zx - py * zy, px * zy + py * zx);
                    cm.0 += px;
                    cm.1 += py;
                }
            }
        }
        c
    }

    /// Rotation between two pictures of one grain from the phase advance of its angular
    /// harmonics: low orders first (no wrapping), then a least-squares fit over all orders.
    fn measured_rotation(p0: &Picture, p1: &Picture, u0: f64, v0: f64, radius: f64) -> f64 {
        const ORDERS: usize = 24;
        let c0 = angular_harmonics(p0, u0, v0, radius, ORDERS);
        let c1 = angular_harmonics(p1, u0, v0, radius, ORDERS);
        let (mut num, mut den, mut delta) = (0.0, 0.0, 0.0);
        for (k, (a, b)) in c0.iter().zip(&c1).enumerate() {
            let m = (k + 1) as f64;
            // phase of c1 conj(c0), relative to the current prediction m delta
            let re = b.0 * a.0 + b.1 * a.1;
            let im = b.1 * a.0 - b.0 * a.1;
            let dphi = (im.atan2(re) - m * delta + PI).rem_euclid(2.0 * PI) - PI + m * delta;
            let w = re.hypot(im);
            num += w * m * dphi;
            den += w * m * m;
            delta = num / den;
        }
        delta
    }

    #[test]
    fn rotation_measured_on_pixels_matches_scene() {
        // A band-limiting optical blur makes the pixel sums of the moments accurate.
        let opts = RenderOptions {
            blur_sigma_px: 2.0,
            ..quiet()
        };
        let (u, v, r, h) = (60.25, 59.6, 50.0, 120);
        let render_at = |theta| render(&scene(vec![grain_px(7, u, v, r, theta, h)], 120, h), &opts);
        let p0 = render_at(0.1);
        for dtheta in [0.2f64, -0.002, 0.0003, 0.01, 0.26] {
            let p1 = render_at(0.1 + dtheta);
            let measured = measured_rotation(&p0, &p1, u, v, 0.95 * r);
            let err = (measured - dtheta).abs();
            assert!(
                err < 1e-4,
                "rotation {dtheta}: measured {measured}, error {err}"
            );
        }
    }

    #[test]
    fn sub_pixel_shift_changes_pixels_smoothly() {
        let opts = quiet();
        let at = |du: f64| {
            render(
                &scene(vec![grain_px(3, 30.0 + du, 30.0, 20.0, 0.0, 60)], 60, 60),
                &opts,
            )
        };
        let p0 = at(0.0);
        let diff = |a: &Picture, b: &Picture| -> f64 {
            a.data
                .iter()
                .zip(&b.data)
                .map(|(x, y)| (x - y).abs() as f64)
                .sum()
        };
        let d1 = diff(&p0, &at(0.01));
        let d2 = diff(&p0, &at(0.02));
        let d4 = diff(&p0, &at(0.04));
        assert!(d1 > 0.0, "a 0.01 px shift changed nothing");
        // Linear in the shift to within the sample-cell granularity.
        assert!((d2 / d1 - 2.0).abs() < 0.3, "d2/d1 = {}", d2 / d1);
        assert!((d4 / d2 - 2.0).abs() < 0.3, "d4/d2 = {}", d4 / d2);
    }

    #[test]
    fn pattern_is_fixed_in_the_body_frame_and_fills_about_half() {
        let opts = quiet();
        let a = render(
            &scene(vec![grain_px(11, 40.0, 40.0, 30.0, 0.0, 80)], 80, 80),
            &opts,
        );
        let b = render(
            &scene(vec![grain_px(11, 40.0, 40.0, 30.0, 0.0, 80)], 80, 80),
            &opts,
        );
        assert_eq!(a, b);
        let c = render(
            &scene(vec![grain_px(12, 40.0, 40.0, 30.0, 0.0, 80)], 80, 80),
            &opts,
        );
        assert_ne!(a, c, "different grains must carry different patterns");
        let mid = 0.5 * (opts.grain_level + opts.speckle_level) as f32;
        let (mut dark, mut all) = (0usize, 0usize);
        for r in 0..80 {
            for col in 0..80 {
                if (col as f64 + 0.5 - 40.0).hypot(r as f64 + 0.5 - 40.0) < 28.0 {
                    all += 1;
                    dark += (a.get(col, r) < mid) as usize;
                }
            }
        }
        let f = dark as f64 / all as f64;
        assert!((0.35..0.65).contains(&f), "dark fraction {f}");
    }

    #[test]
    fn noise_sigma_is_as_configured() {
        let opts = RenderOptions {
            noise_sigma: 2.0,
            blur_sigma_px: 0.0,
            bit_depth: BitDepth::Eight,
            ..RenderOptions::default()
        };
        let pic = render(&scene(vec![], 200, 200), &opts);
        let n = pic.data.len() as f64;
        let mean = pic.data.iter().map(|&x| x as f64).sum::<f64>() / n;
        let var = pic
            .data
            .iter()
            .map(|&x| (x as f64 - mean).powi(2))
            .sum::<f64>()
            / n;
        let sigma = var.sqrt() * 255.0;
        // Quantisation adds 1/12 level^2 in quadrature.
        let expected = (4.0f64 + 1.0 / 12.0).sqrt();
        assert!(
            (sigma - expected).abs() < 0.05 * expected,
            "noise sigma {sigma}"
        );
        let other = render(
            &Scene {
                picture_index: 1,
                ..scene(vec![], 200, 200)
            },
            &opts,
        );
        assert_ne!(pic, other, "noise must differ between pictures");
    }

    #[test]
    fn walls_are_drawn_outside_their_faces() {
        let mut sc = scene(vec![], 50, 40);
        sc.walls = Some(Walls {
            x_left: 10.0 * S,
            x_right: 40.0 * S,
            y_bottom: 5.0 * S,
            y_top: 35.0 * S,
        });
        let opts = quiet();
        let pic = render(&sc, &opts);
        let near = |a: f32, b: f64| (a as f64 - b).abs() < 1e-3;
        assert!(near(pic.get(5, 20), opts.wall_level));
        assert!(near(pic.get(45, 20), opts.wall_level));
        assert!(near(pic.get(20, 2), opts.wall_level));
        assert!(near(pic.get(20, 38), opts.wall_level));
        assert!(near(pic.get(20, 20), opts.void_level));
        let hidden = render(
            &sc,
            &RenderOptions {
                draw_walls: false,
                ..quiet()
            },
        );
        assert!(near(hidden.get(5, 20), opts.void_level));
    }

    #[test]
    fn blur_keeps_the_mean_and_smooths_an_edge() {
        let mut pic = Picture::filled(40, 10, 0.0);
        for r in 0..10 {
            for c in 20..40 {
                pic.data[r * 40 + c] = 1.0;
            }
        }
        let mut b = pic.clone();
        gaussian_blur(&mut b, 1.5);
        let mean = |p: &Picture| p.data.iter().sum::<f32>() / p.data.len() as f32;
        assert!((mean(&b) - mean(&pic)).abs() < 1e-4);
        assert!((b.get(19, 5) + b.get(20, 5) - 1.0).abs() < 1e-4);
        assert!(b.get(19, 5) > 0.2 && b.get(17, 5) > 0.0 && b.get(10, 5) < 1e-6);
    }

    #[test]
    fn touching_disks_touch_and_do_not_overlap() {
        let d = touching_disks(800.0, 600.0, (30.0, 60.0), 30, 0.2, 5.0, 4);
        assert_eq!(d.len(), 30);
        let mut contacts = 0;
        for (i, a) in d.iter().enumerate() {
            assert!(a[0] - a[2] >= 5.0 && a[1] + a[2] <= 595.0);
            for b in &d[i + 1..] {
                let gap = (a[0] - b[0]).hypot(a[1] - b[1]) - a[2] - b[2];
                assert!(gap >= -0.2 - 1e-6, "overlap {gap}");
                contacts += (gap < 0.0) as usize;
            }
        }
        assert!(contacts >= 29, "{contacts} contacts");
    }

    #[test]
    fn lighting_multiplies_the_scene_by_vignetting_gradient_and_exposure() {
        let (w, h) = (80usize, 60usize);
        let gray = RenderOptions {
            void_level: 0.5,
            ..quiet()
        };
        let plain = render(&scene(Vec::new(), w, h), &gray);
        assert!(plain.data.iter().all(|&x| (x - 0.5).abs() < 1e-4));
        let lit = |o: RenderOptions, index: u64| {
            let mut s = scene(Vec::new(), w, h);
            s.picture_index = index;
            render(&s, &o)
        };
        // vignetting: the corner pixel's centre is 0.987 of the half diagonal out
        let v = lit(
            RenderOptions {
                vignetting: 0.4,
                ..gray.clone()
            },
            0,
        );
        let rho2 = (39.5f64.powi(2) + 29.5f64.powi(2)) / (40f64.powi(2) + 30f64.powi(2));
        assert!((v.get(0, 0) as f64 - 0.5 * (1.0 - 0.4 * rho2)).abs() < 1e-4);
        assert!((v.get(40, 30) as f64 - 0.5 * (1.0 - 0.4 * 0.5 / 2500.0)).abs() < 1e-4);
        // the gradient: full light at the left edge, 1 - 0.6 at the right
        let g = lit(
            RenderOptions {
                light_gradient: 0.6,
                ..gray.clone()
            },
            0,
        );
        assert!((g.get(0, 10) as f64 - 0.5 * (1.0 - 0.6 * 0.5 / 80.0)).abs() < 1e-4);
        assert!((g.get(79, 10) as f64 - 0.5 * (1.0 - 0.6 * 79.5 / 80.0)).abs() < 1e-4);
        // exposure: one gain per picture, different between pictures, fixed by the index
        let jitter = RenderOptions {
            exposure_jitter: 0.05,
            ..gray.clone()
        };
        let gains: Vec<f32> = (0..6)
            .map(|k| lit(jitter.clone(), k).get(3, 3) / 0.5)
            .collect();
        assert!(gains.iter().all(|g| (g - 1.0).abs() < 0.25), "{gains:?}");
        assert!(gains.windows(2).all(|p| p[0] != p[1]), "{gains:?}");
        assert_eq!(lit(jitter.clone(), 4).data, lit(jitter, 4).data);
        let one = lit(
            RenderOptions {
                exposure_jitter: 0.05,
                ..gray.clone()
            },
            2,
        );
        assert!(one.data.iter().all(|&x| (x - one.data[0]).abs() < 1e-4));
    }

    #[test]
    fn bad_options_name_the_key() {
        let bad = RenderOptions {
            supersample: 2,
            ..RenderOptions::default()
        };
        assert_eq!(bad.validate().unwrap_err().key, "supersample");
        let bad = RenderOptions {
            void_level: 1.5,
            ..RenderOptions::default()
        };
        assert_eq!(bad.validate().unwrap_err().key, "void_level");
        let bad = RenderOptions {
            light_gradient: 1.0,
            ..RenderOptions::default()
        };
        assert_eq!(bad.validate().unwrap_err().key, "light_gradient");
        let bad = RenderOptions {
            exposure_jitter: f64::NAN,
            ..RenderOptions::default()
        };
        assert_eq!(bad.validate().unwrap_err().key, "exposure_jitter");
        assert!(RenderOptions::default().validate().is_ok());
        let parsed: Result<RenderOptions, _> = toml::from_str("bit_depth = 12");
        assert!(parsed.unwrap_err().to_string().contains("8 or 16"));
        let parsed: Result<RenderOptions, _> = toml::from_str("speckle_size = 3");
        assert!(parsed.unwrap_err().to_string().contains("speckle_size"));
        let parsed: RenderOptions = toml::from_str("format = \"tiff\"\nbit_depth = 16").unwrap();
        assert_eq!(parsed.format, PictureFormat::Tiff);
        assert_eq!(parsed.bit_depth, BitDepth::Sixteen);
        let parsed: RenderOptions = toml::from_str("format = \"jpeg\"\njpeg_quality = 80").unwrap();
        assert_eq!(
            (parsed.format, parsed.jpeg_quality),
            (PictureFormat::Jpeg, 80)
        );
        assert!(parsed.validate().is_ok());
        let deep = RenderOptions {
            bit_depth: BitDepth::Sixteen,
            ..parsed.clone()
        };
        let e = deep.validate().unwrap_err();
        assert_eq!(e.key, "bit_depth");
        assert!(e.message.contains("8 bits"), "{e}");
        let worthless = RenderOptions {
            jpeg_quality: 0,
            ..parsed
        };
        assert_eq!(worthless.validate().unwrap_err().key, "jpeg_quality");
    }
}
