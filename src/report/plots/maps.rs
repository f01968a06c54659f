//! Maps in the physical frame: force-chain maps (the paper's Fig. 12), over the picture when
//! there is one, and the grains' displacement / rotation field. One scale in px per metre
//! keeps the walls' aspect ratio; y up becomes v down.

use super::rgb;
use crate::frame::{Contact, ContactForce, Grain, PixelFrame, Vec2, Walls};
use crate::mechanics::branch_vector;
use crate::report::{DrawResult, FAMILY, ReportError, render_png};
use plotters::coord::Shift;
use plotters::prelude::*;
use std::path::Path;

/// Margin around a map and the band above it for the title (px).
const MARGIN: f64 = 20.0;
const TITLE_BAND: f64 = 40.0;

/// The affine map from the physical frame (m) to a map's pixels: the walls' box fills the
/// width, y up becomes v down.
#[derive(Debug, Clone, Copy)]
struct BoxMap {
    /// px per metre.
    scale: f64,
    x_left: f64,
    y_top: f64,
}

impl BoxMap {
    /// The map and the picture size for a given width.
    fn new(walls: &Walls, width_px: u32) -> (BoxMap, (u32, u32)) {
        let scale = (width_px as f64 - 2.0 * MARGIN).max(1.0) / walls.width();
        let height = TITLE_BAND + 2.0 * MARGIN + scale * walls.height();
        let map = BoxMap {
            scale,
            x_left: walls.x_left,
            y_top: walls.y_top,
        };
        (map, (width_px, height.ceil() as u32))
    }

    fn px(&self, p: Vec2) -> (f64, f64) {
        (
            MARGIN + (p[0] - self.x_left) * self.scale,
            TITLE_BAND + MARGIN + (self.y_top - p[1]) * self.scale,
        )
    }

    fn metres(&self, (u, v): (f64, f64)) -> Vec2 {
        [
            self.x_left + (u - MARGIN) / self.scale,
            self.y_top - (v - TITLE_BAND - MARGIN) / self.scale,
        ]
    }
}

fn ipt((u, v): (f64, f64)) -> (i32, i32) {
    (u.round() as i32, v.round() as i32)
}

fn draw_title(root: &DrawingArea<BitMapBackend<'_>, Shift>, title: &str) -> DrawResult {
    root.draw(&Text::new(
        title.to_string(),
        (MARGIN as i32, 10),
        (FAMILY, 22).into_font(),
    ))?;
    Ok(())
}

fn draw_walls(root: &DrawingArea<BitMapBackend<'_>, Shift>, map: &BoxMap, w: &Walls) -> DrawResult {
    let a = ipt(map.px([w.x_left, w.y_top]));
    let b = ipt(map.px([w.x_right, w.y_bottom]));
    root.draw(&Rectangle::new([a, b], BLACK.stroke_width(2)))?;
    Ok(())
}

fn draw_outlines(
    root: &DrawingArea<BitMapBackend<'_>, Shift>,
    map: &BoxMap,
    grains: impl Iterator<Item = (Vec2, f64)>,
    style: ShapeStyle,
) -> DrawResult {
    for (c, r) in grains {
        let radius = (r * map.scale).round().max(1.0) as i32;
        root.draw(&Circle::new(ipt(map.px(c)), radius, style))?;
    }
    Ok(())
}

/// A branch vector carrying a normal force: drawn from `from` to `to` with a width
/// proportional to `fn_`, in [`MARKED`] grey when `marked` (a force that leaves its grains
/// out of balance, not part of a static solution).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Segment {
    pub from: Vec2,
    pub to: Vec2,
    pub fn_: f64,
    pub marked: bool,
}

/// Colour of the marked segments of a force-chain map.
pub const MARKED: [u8; 3] = [120, 120, 120];

/// Colour of the outlines of placed grains (not seen) on a force-chain map.
pub const PLACED: [u8; 3] = [230, 120, 0];

/// The segments of a state: each contact's branch vector (centre to centre, or centre to the
/// contact point for a wall) with its normal force.
pub fn branch_segments(
    grains: &[Grain],
    contacts: &[Contact],
    forces: &[ContactForce],
) -> Vec<Segment> {
    contacts
        .iter()
        .zip(forces)
        .map(|(c, f)| {
            let from = grains[c.i].centre;
            let l = branch_vector(grains, c);
            Segment {
                from,
                to: [from[0] + l[0], from[1] + l[1]],
                fn_: f.fn_,
                marked: false,
            }
        })
        .collect()
}

/// The picture of a state, to draw a map over (lightened so the chains read).
#[derive(Debug, Clone, Copy)]
pub struct Backdrop<'a> {
    pub picture: &'a image::GrayImage,
    pub frame: PixelFrame,
}

/// A force-chain map (paper Fig. 12).
#[derive(Debug, Clone, Copy)]
pub struct ChainMap<'a> {
    pub title: &'a str,
    pub walls: Walls,
    /// Grain outlines (may be empty).
    pub grains: &'a [Grain],
    /// Grains not seen in the state's picture but placed where their neighbours' motion takes
    /// them: outlined in [`PLACED`] (may be empty).
    pub placed: &'a [Grain],
    pub segments: &'a [Segment],
    /// `None`: on white.
    pub backdrop: Option<Backdrop<'a>>,
    pub width_px: u32,
    pub colour: [u8; 3],
}

/// Draw a force-chain map: the strongest chain is 0.6 mean radii wide (at least 3 px), the
/// others in proportion to fn; fn <= 0 or missing is not drawn.
pub fn force_chain_map(path: &Path, m: &ChainMap) -> Result<(), ReportError> {
    let (map, size) = BoxMap::new(&m.walls, m.width_px);
    let background = m.backdrop.map(|b| backdrop_pixels(&b, &map, size));
    let fn_max = m
        .segments
        .iter()
        .map(|s| s.fn_)
        .filter(|f| f.is_finite())
        .fold(0.0, f64::max);
    let mean_r = m.grains.iter().map(|g| g.radius).sum::<f64>() / m.grains.len().max(1) as f64;
    let max_width = (0.6 * mean_r * map.scale).max(3.0);
    render_png(path, size, background, |root| {
        draw_title(root, m.title)?;
        draw_outlines(
            root,
            &map,
            m.grains.iter().map(|g| (g.centre, g.radius)),
            RGBColor(190, 190, 190).stroke_width(1),
        )?;
        let placed = m.placed.iter().map(|g| (g.centre, g.radius));
        draw_outlines(root, &map, placed, rgb(PLACED).stroke_width(3))?;
        draw_walls(root, &map, &m.walls)?;
        for s in m
            .segments
            .iter()
            .filter(|s| s.fn_.is_finite() && s.fn_ > 0.0)
        {
            let width = max_width * s.fn_ / fn_max;
            let colour = if s.marked { MARKED } else { m.colour };
            draw_bar(root, map.px(s.from), map.px(s.to), width, rgb(colour))?;
        }
        Ok(())
    })
}

/// A straight bar of a given width (px) between two points: a 1-px line when thin.
fn draw_bar(
    root: &DrawingArea<BitMapBackend<'_>, Shift>,
    a: (f64, f64),
    b: (f64, f64),
    width: f64,
    colour: RGBColor,
) -> DrawResult {
    let (dx, dy) = (b.0 - a.0, b.1 - a.1);
    let len = dx.hypot(dy);
    if width < 1.5 || len == 0.0 {
        root.draw(&PathElement::new(
            vec![ipt(a), ipt(b)],
            colour.stroke_width(1),
        ))?;
        return Ok(());
    }
    let (nx, ny) = (-dy / len * width / 2.0, dx / len * width / 2.0);
    let corners = [
        (a.0 + nx, a.1 + ny),
        (b.0 + nx, b.1 + ny),
        (b.0 - nx, b.1 - ny),
        (a.0 - nx, a.1 - ny),
    ];
    root.draw(&Polygon::new(corners.map(ipt).to_vec(), colour.filled()))?;
    Ok(())
}

/// The state's picture resampled (nearest pixel) into the map's frame, blended halfway to
/// white; outside the picture stays white.
fn backdrop_pixels(b: &Backdrop, map: &BoxMap, (w, h): (u32, u32)) -> Vec<u8> {
    let mut out = vec![255u8; w as usize * h as usize * 3];
    let (pw, ph) = b.picture.dimensions();
    for v in 0..h {
        for u in 0..w {
            let p = map.metres((u as f64 + 0.5, v as f64 + 0.5));
            let [pu, pv] = b.frame.to_pixels(p);
            if pu < 0.0 || pv < 0.0 || pu >= pw as f64 || pv >= ph as f64 {
                continue;
            }
            let luma = b.picture.get_pixel(pu as u32, pv as u32).0[0];
            let k = 3 * (v as usize * w as usize + u as usize);
            out[k..k + 3].fill(255 - (255 - luma) / 2);
        }
    }
    out
}

/// A grain of a displacement / rotation field: increments since the previous state (or the
/// first); non-finite increments mark a grain whose motion is unknown (lost).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FieldGrain {
    pub centre: Vec2,
    pub radius: f64,
    pub displacement: Vec2,
    pub rotation: f64,
}

/// A displacement / rotation field of one state.
#[derive(Debug, Clone, Copy)]
pub struct Field<'a> {
    pub title: &'a str,
    pub walls: Walls,
    pub grains: &'a [FieldGrain],
    pub width_px: u32,
}

/// Draw a field: disks coloured by rotation (blue clockwise, red counter-clockwise, white
/// none, symmetric about the largest |rotation|), arrows for displacements magnified so the
/// longest is 1.5 mean radii (the magnification is in the subtitle); unknown grains grey.
pub fn displacement_field(path: &Path, f: &Field) -> Result<(), ReportError> {
    let (map, size) = BoxMap::new(&f.walls, f.width_px);
    let known =
        |g: &&FieldGrain| g.rotation.is_finite() && g.displacement.iter().all(|d| d.is_finite());
    let rot_max = f
        .grains
        .iter()
        .filter(known)
        .map(|g| g.rotation.abs())
        .fold(0.0, f64::max);
    let d_max = f
        .grains
        .iter()
        .filter(known)
        .map(|g| g.displacement[0].hypot(g.displacement[1]))
        .fold(0.0, f64::max);
    let mean_r = f.grains.iter().map(|g| g.radius).sum::<f64>() / f.grains.len().max(1) as f64;
    let magnify = if d_max > 0.0 {
        1.5 * mean_r / d_max
    } else {
        1.0
    };
    let subtitle = format!(
        "arrows: displacement x{magnify:.3e}   colour: rotation, blue -{rot_max:.2e} rad to red +{rot_max:.2e} rad   grey: unknown"
    );
    render_png(path, size, None, |root| {
        draw_heading(root, f.title, &subtitle)?;
        let fill = |g: &FieldGrain| {
            if !known(&g) {
                UNKNOWN
            } else if rot_max > 0.0 {
                diverging(g.rotation / rot_max)
            } else {
                diverging(0.0)
            }
        };
        let disks = f.grains.iter().map(|g| (g.centre, g.radius, fill(g)));
        draw_disks(root, &map, disks, RGBColor(120, 120, 120))?;
        draw_walls(root, &map, &f.walls)?;
        for g in f.grains.iter().filter(known) {
            let d = g.displacement;
            let tip = [g.centre[0] + magnify * d[0], g.centre[1] + magnify * d[1]];
            draw_arrow(root, map.px(g.centre), map.px(tip))?;
        }
        Ok(())
    })
}

/// A grain of a stress map: its mean stress (Pa); non-finite where it is unknown (lost).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StressGrain {
    pub centre: Vec2,
    pub radius: f64,
    pub p: f64,
}

/// A per-grain stress map of one state.
#[derive(Debug, Clone, Copy)]
pub struct StressMap<'a> {
    pub title: &'a str,
    pub walls: Walls,
    pub grains: &'a [StressGrain],
    pub width_px: u32,
}

/// The top of a stress map's colour scale, in mean grain stresses: about the share of grains
/// a force-chain picture singles out.
pub const STRESS_MAP_TOP: f64 = 3.0;

/// Draw a stress map: disks filled from white (p <= 0, a rattler) through orange to dark red
/// at [`STRESS_MAP_TOP`] times the volume-weighted mean of the grains' p (the subtitle gives
/// it); unknown grains grey.
pub fn grain_stress_map(path: &Path, m: &StressMap) -> Result<(), ReportError> {
    let (map, size) = BoxMap::new(&m.walls, m.width_px);
    let (weighted, volume) = m
        .grains
        .iter()
        .filter(|g| g.p.is_finite())
        .fold((0.0, 0.0), |(s, v), g| {
            (s + g.p * g.radius * g.radius, v + g.radius * g.radius)
        });
    let mean = if volume > 0.0 { weighted / volume } else { 0.0 };
    let subtitle = format!(
        "colour: the grain's mean stress p, white 0 to dark red {STRESS_MAP_TOP} x the grains' mean {mean:.3e} Pa   grey: unknown"
    );
    render_png(path, size, None, |root| {
        draw_heading(root, m.title, &subtitle)?;
        let fill = |g: &StressGrain| {
            if !g.p.is_finite() {
                UNKNOWN
            } else if mean > 0.0 {
                sequential(g.p / (STRESS_MAP_TOP * mean))
            } else {
                sequential(0.0)
            }
        };
        let disks = m.grains.iter().map(|g| (g.centre, g.radius, fill(g)));
        draw_disks(root, &map, disks, RGBColor(150, 150, 150))?;
        draw_walls(root, &map, &m.walls)
    })
}

/// The fill of a grain whose value is unknown.
const UNKNOWN: RGBColor = RGBColor(160, 160, 160);

/// A map's title with a line of explanation under it.
fn draw_heading(
    root: &DrawingArea<BitMapBackend<'_>, Shift>,
    title: &str,
    subtitle: &str,
) -> DrawResult {
    draw_title(root, title)?;
    root.draw(&Text::new(
        subtitle.to_string(),
        (MARGIN as i32, 36),
        (FAMILY, 13).into_font(),
    ))?;
    Ok(())
}

/// Filled disks (centre, radius, fill), then their outlines over them.
fn draw_disks(
    root: &DrawingArea<BitMapBackend<'_>, Shift>,
    map: &BoxMap,
    disks: impl Iterator<Item = (Vec2, f64, RGBColor)> + Clone,
    outline: RGBColor,
) -> DrawResult {
    for (c, r, fill) in disks.clone() {
        let radius = (r * map.scale).round().max(1.0) as i32;
        root.draw(&Circle::new(ipt(map.px(c)), radius, fill.filled()))?;
    }
    draw_outlines(
        root,
        map,
        disks.map(|(c, r, _)| (c, r)),
        outline.stroke_width(1),
    )
}

/// The colour a share `s` of the way from `from` to `to`.
fn blend(from: [u8; 3], to: [u8; 3], s: f64) -> RGBColor {
    let lerp = |a: u8, b: u8| (a as f64 + (b as f64 - a as f64) * s).round() as u8;
    RGBColor(
        lerp(from[0], to[0]),
        lerp(from[1], to[1]),
        lerp(from[2], to[2]),
    )
}

/// White (0) through orange (0.5) to dark red (1).
fn sequential(t: f64) -> RGBColor {
    let t = t.clamp(0.0, 1.0);
    if t < 0.5 {
        blend([255, 255, 255], [253, 141, 60], 2.0 * t)
    } else {
        blend([253, 141, 60], [128, 0, 38], 2.0 * t - 1.0)
    }
}

/// Blue (-1) through white (0) to red (+1).
fn diverging(t: f64) -> RGBColor {
    let t = t.clamp(-1.0, 1.0);
    if t < 0.0 {
        blend([255, 255, 255], [33, 102, 172], -t)
    } else {
        blend([255, 255, 255], [178, 24, 43], t)
    }
}

fn draw_arrow(
    root: &DrawingArea<BitMapBackend<'_>, Shift>,
    a: (f64, f64),
    b: (f64, f64),
) -> DrawResult {
    let (dx, dy) = (b.0 - a.0, b.1 - a.1);
    let len = dx.hypot(dy);
    if len < 1.0 {
        return Ok(());
    }
    root.draw(&PathElement::new(
        vec![ipt(a), ipt(b)],
        BLACK.stroke_width(1),
    ))?;
    let head = (0.3 * len).min(8.0);
    let (ux, uy) = (dx / len, dy / len);
    let back = (b.0 - head * ux, b.1 - head * uy);
    let side = (-uy * head * 0.5, ux * head * 0.5);
    let tri = vec![
        ipt(b),
        ipt((back.0 + side.0, back.1 + side.1)),
        ipt((back.0 - side.0, back.1 - side.1)),
    ];
    root.draw(&Polygon::new(tri, BLACK.filled()))?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::super::CDM;
    use super::*;
    use crate::frame::{Body, WallSide};
    use crate::report::testing::*;

    const WALLS: Walls = Walls {
        x_left: 0.0,
        x_right: 0.2,
        y_bottom: 0.0,
        y_top: 0.1,
    };

    fn grain(x: f64, y: f64) -> Grain {
        Grain {
            centre: [x, y],
            radius: 0.01,
            theta: 0.0,
        }
    }

    /// A force-chain map of these segments in [`WALLS`], 840 px wide, read back.
    fn chains_on_white(grains: &[Grain], segments: &[Segment], colour: [u8; 3]) -> image::RgbImage {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("chains.png");
        let m = ChainMap {
            title: "state 0, CDM",
            walls: WALLS,
            grains,
            placed: &grains[..1],
            segments,
            backdrop: None,
            width_px: 840,
            colour,
        };
        force_chain_map(&p, &m).unwrap();
        read_png(&p)
    }

    #[test]
    fn chain_map_draws_strong_chains_wide_and_skips_tensile_ones() {
        let grains = [grain(0.05, 0.05), grain(0.07, 0.05), grain(0.15, 0.05)];
        let c01 = Contact::between_grains(0, &grains[0], 1, &grains[1]);
        let c2w = Contact::with_wall(2, &grains[2], WallSide::Right, &WALLS);
        let forces = [
            ContactForce {
                fn_: 100.0,
                ft: 0.0,
            },
            ContactForce { fn_: -5.0, ft: 0.0 },
        ];
        let segments = branch_segments(&grains, &[c01, c2w], &forces);
        assert_eq!(segments[1].to, c2w.point);
        assert_eq!(c2w.j, Body::Wall(WallSide::Right));
        let img = chains_on_white(&grains, &segments, [0, 0, 0]);
        // 800 px over 0.2 m: 4000 px/m; the box is 400 px high under the title band.
        assert_eq!(img.dimensions(), (840, 40 + 40 + 400));
        let (map, _) = BoxMap::new(&WALLS, 840);
        let (u, v) = map.px([0.06, 0.05]);
        // The chain is 0.6 mean radii = 24 px wide: black 10 px off its axis.
        assert_eq!(img.get_pixel(u as u32, v as u32 - 10).0, [0, 0, 0]);
        assert_ne!(img.get_pixel(u as u32, v as u32 - 14).0, [0, 0, 0]);
        // The tensile wall contact is not drawn: no black between grain 2 and the wall.
        let (u2, v2) = map.px([0.165, 0.05]);
        assert_eq!(
            ink(
                &img,
                (u2 as u32 - 5, v2 as u32 - 2),
                (u2 as u32 + 5, v2 as u32 + 2)
            ),
            0
        );
        assert!(ink(&img, (0, 0), (840, 40)) > 200, "title drawn");
    }

    #[test]
    fn marked_chains_are_drawn_grey() {
        let grains = [grain(0.05, 0.05), grain(0.07, 0.05), grain(0.15, 0.05)];
        let contacts = [
            Contact::between_grains(0, &grains[0], 1, &grains[1]),
            Contact::with_wall(2, &grains[2], WallSide::Right, &WALLS),
        ];
        let f = ContactForce {
            fn_: 100.0,
            ft: 0.0,
        };
        let mut segments = branch_segments(&grains, &contacts, &[f, f]);
        segments[1].marked = true;
        let img = chains_on_white(&grains, &segments, CDM);
        let (map, _) = BoxMap::new(&WALLS, 840);
        let at = |x: f64| {
            let (u, v) = map.px([x, 0.05]);
            img.get_pixel(u as u32, v as u32).0
        };
        assert_eq!(at(0.06), CDM);
        assert_eq!(at(0.165), MARKED);
        // grain 0 is drawn placed: its outline (r 0.01 m, 40 px) is orange where no chain is
        let (u, v) = map.px([0.05, 0.06]);
        let outline = (v as u32 - 2..v as u32 + 3).map(|v| img.get_pixel(u as u32, v).0);
        assert!(
            outline.clone().any(|p| p == PLACED),
            "{:?}",
            outline.collect::<Vec<_>>()
        );
        let (u, v) = map.px([0.15, 0.06]);
        let outline: Vec<_> = (v as u32 - 2..v as u32 + 3)
            .map(|v| img.get_pixel(u as u32, v).0)
            .collect();
        assert!(!outline.contains(&PLACED), "grain 2 is not placed");
    }

    #[test]
    fn chain_map_over_the_picture_shows_the_picture() {
        let frame = PixelFrame {
            pixel_size_m: 5e-4,
            height_px: 200.0,
            lens: None,
            roll: None,
            perspective: None,
        };
        let picture = image::GrayImage::from_fn(400, 200, |u, _| {
            image::Luma([if u < 200 { 0 } else { 255 }])
        });
        let grains = [grain(0.05, 0.05)];
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("over.png");
        let m = ChainMap {
            title: "over the picture",
            walls: WALLS,
            grains: &grains,
            placed: &[],
            segments: &[],
            backdrop: Some(Backdrop {
                picture: &picture,
                frame,
            }),
            width_px: 420,
            colour: CDM,
        };
        force_chain_map(&p, &m).unwrap();
        let img = read_png(&p);
        let (map, _) = BoxMap::new(&WALLS, 420);
        let (ul, v) = map.px([0.03, 0.08]);
        let (ur, _) = map.px([0.17, 0.08]);
        assert_eq!(
            img.get_pixel(ul as u32, v as u32).0,
            [128, 128, 128],
            "dark half, lightened"
        );
        assert_eq!(
            img.get_pixel(ur as u32, v as u32).0,
            [255, 255, 255],
            "white half"
        );
    }

    #[test]
    fn field_colours_rotation_and_greys_lost_grains() {
        let grains = [
            FieldGrain {
                centre: [0.05, 0.05],
                radius: 0.01,
                displacement: [1e-4, 0.0],
                rotation: 0.01,
            },
            FieldGrain {
                centre: [0.1, 0.05],
                radius: 0.01,
                displacement: [0.0, 0.0],
                rotation: -0.01,
            },
            FieldGrain {
                centre: [0.15, 0.05],
                radius: 0.01,
                displacement: [f64::NAN, 0.0],
                rotation: 0.0,
            },
        ];
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("field.png");
        displacement_field(
            &p,
            &Field {
                title: "field",
                walls: WALLS,
                grains: &grains,
                width_px: 820,
            },
        )
        .unwrap();
        let img = read_png(&p);
        let (map, _) = BoxMap::new(&WALLS, 820);
        let at = |x: f64, y: f64| {
            let (u, v) = map.px([x, y]);
            img.get_pixel(u as u32, v as u32).0
        };
        assert_eq!(at(0.05, 0.055), [178, 24, 43], "counter-clockwise: red");
        assert_eq!(at(0.1, 0.055), [33, 102, 172], "clockwise: blue");
        assert_eq!(at(0.15, 0.055), [160, 160, 160], "unknown: grey");
        // The arrow of grain 0 points +x, 1.5 mean radii long: black on its axis.
        assert_eq!(at(0.058, 0.05), [0, 0, 0]);
    }

    #[test]
    fn stress_map_colours_grains_by_their_share_of_the_mean_stress() {
        let grain = |x: f64, p: f64| StressGrain {
            centre: [x, 0.05],
            radius: 0.01,
            p,
        };
        // Equal disks: the mean of the known p is 1, so 3 is the top of the scale.
        let grains = [
            grain(0.05, 3.0),
            grain(0.1, 0.0),
            grain(0.15, f64::NAN),
            grain(0.2, 0.0),
        ];
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("stress.png");
        let m = StressMap {
            title: "stress",
            walls: WALLS,
            grains: &grains,
            width_px: 820,
        };
        grain_stress_map(&p, &m).unwrap();
        let img = read_png(&p);
        let (map, _) = BoxMap::new(&WALLS, 820);
        let at = |x: f64| {
            let (u, v) = map.px([x, 0.05]);
            img.get_pixel(u as u32, v as u32).0
        };
        assert_eq!(at(0.05), [128, 0, 38], "three times the mean: dark red");
        assert_eq!(at(0.1), [255, 255, 255], "unloaded: white");
        assert_eq!(at(0.15), [160, 160, 160], "unknown: grey");
        assert_eq!(sequential(0.5), RGBColor(253, 141, 60));
    }
}
