//! Frames and the small shared types every stage speaks: grains, walls, contacts.
//!
//! Image coordinates are (u right, v down) in pixels, pixel (c, r) covering [c, c+1) x [r, r+1);
//! the physical frame is x = u s, y = (H - v) s in metres (DESIGN.md section 3). Angles are
//! radians, counter-clockwise positive in the physical frame (which is clockwise on screen
//! because v points down). Where a lens is calibrated ([`lens`]), picture points are first
//! brought to the ideal (undistorted) pinhole picture, and the scale applies there. Where the
//! camera is rolled against the machine ([`Roll`]), the scaled picture is then turned back
//! about its centre, and where its axis is tilted against the plane of the grains
//! ([`Perspective`]), the projective map it sees through is undone, so that the physical frame
//! is the machine's.

use std::fmt;

pub mod lens;
pub use lens::Lens;

/// A 2D vector in metres (or pixels where a name says so).
pub type Vec2 = [f64; 2];

/// The mapping between the picture and the physical frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PixelFrame {
    /// Pixel size s in metres per pixel (of the ideal picture, where a lens is given).
    pub pixel_size_m: f64,
    /// Picture height H in pixels.
    pub height_px: f64,
    /// The camera's lens distortion, if calibrated; None reads the picture as a uniform grid.
    pub lens: Option<Lens>,
    /// The camera's roll against the machine, if any.
    pub roll: Option<Roll>,
    /// The camera's tilt against the plane of the grains (a perspective view), if measured.
    pub perspective: Option<Perspective>,
}

/// A camera whose axis is tilted against the plane of the grains sees it through a projective
/// map (a homography): `h` takes a point of the scaled (and turned back) picture, in metres,
/// to the machine's frame, x' = (h00 x + h01 y + h02) / (h20 x + h21 y + h22), y' likewise.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Perspective {
    pub h: [[f64; 3]; 3],
}

impl Perspective {
    /// The homography's image of p.
    pub fn map(&self, p: Vec2) -> Vec2 {
        let h = &self.h;
        let w = h[2][0] * p[0] + h[2][1] * p[1] + h[2][2];
        [
            (h[0][0] * p[0] + h[0][1] * p[1] + h[0][2]) / w,
            (h[1][0] * p[0] + h[1][1] * p[1] + h[1][2]) / w,
        ]
    }

    /// The inverse map.
    pub fn inverse(&self) -> Perspective {
        let m = nalgebra::Matrix3::from_fn(|r, c| self.h[r][c]);
        let inv = m.try_inverse().expect("a homography is invertible");
        Perspective {
            h: std::array::from_fn(|r| std::array::from_fn(|c| inv[(r, c)])),
        }
    }

    /// The map's local change of length at p (the square root of its Jacobian's determinant).
    pub fn local_scale(&self, p: Vec2) -> f64 {
        let h = &self.h;
        let w = h[2][0] * p[0] + h[2][1] * p[1] + h[2][2];
        let [x, y] = self.map(p);
        let j = [
            [(h[0][0] - x * h[2][0]) / w, (h[0][1] - x * h[2][1]) / w],
            [(h[1][0] - y * h[2][0]) / w, (h[1][1] - y * h[2][1]) / w],
        ];
        (j[0][0] * j[1][1] - j[0][1] * j[1][0]).abs().sqrt()
    }

    /// The homography taking the four points `from` to the four points `to` (no three on a
    /// line); None where they do not determine one.
    pub fn through(from: [Vec2; 4], to: [Vec2; 4]) -> Option<Perspective> {
        let mut a = nalgebra::SMatrix::<f64, 8, 8>::zeros();
        let mut b = nalgebra::SVector::<f64, 8>::zeros();
        for (k, ([x, y], [u, v])) in from.into_iter().zip(to).enumerate() {
            let rows = [
                [x, y, 1.0, 0.0, 0.0, 0.0, -u * x, -u * y],
                [0.0, 0.0, 0.0, x, y, 1.0, -v * x, -v * y],
            ];
            for (i, row) in rows.into_iter().enumerate() {
                for (c, value) in row.into_iter().enumerate() {
                    a[(2 * k + i, c)] = value;
                }
            }
            b[2 * k] = u;
            b[2 * k + 1] = v;
        }
        let x = a.lu().solve(&b)?;
        let h = [[x[0], x[1], x[2]], [x[3], x[4], x[5]], [x[6], x[7], 1.0]];
        h.iter()
            .flatten()
            .all(|v| v.is_finite())
            .then_some(Perspective { h })
    }

    /// This map followed by `then`.
    pub fn then(&self, then: &Perspective) -> Perspective {
        let a = nalgebra::Matrix3::from_fn(|r, c| self.h[r][c]);
        let b = nalgebra::Matrix3::from_fn(|r, c| then.h[r][c]);
        let m = b * a;
        let k = m[(2, 2)];
        Perspective {
            h: std::array::from_fn(|r| std::array::from_fn(|c| m[(r, c)] / k)),
        }
    }
}

/// A camera rolled against the machine: its pictures show the machine's axes turned by
/// `angle_rad` (counter-clockwise positive in the physical frame) about the picture's centre
/// `centre_px` (image px, of the ideal picture).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Roll {
    pub angle_rad: f64,
    pub centre_px: Vec2,
}

impl Roll {
    /// The point p (m, the scaled picture's frame of `frame`) turned by `angle` about the
    /// centre.
    fn turn(&self, p: Vec2, angle: f64, frame: &PixelFrame) -> Vec2 {
        let s = frame.pixel_size_m;
        let c = [
            self.centre_px[0] * s,
            (frame.height_px - self.centre_px[1]) * s,
        ];
        let (sin, cos) = angle.sin_cos();
        let [dx, dy] = [p[0] - c[0], p[1] - c[1]];
        [c[0] + cos * dx - sin * dy, c[1] + sin * dx + cos * dy]
    }
}

impl PixelFrame {
    /// Physical position (m) of the image point (u, v) (px).
    pub fn to_metres(&self, u: f64, v: f64) -> Vec2 {
        let [u, v] = match &self.lens {
            Some(lens) => lens.undistort([u, v]),
            None => [u, v],
        };
        let p = [
            u * self.pixel_size_m,
            (self.height_px - v) * self.pixel_size_m,
        ];
        let p = match &self.roll {
            Some(roll) => roll.turn(p, -roll.angle_rad, self),
            None => p,
        };
        match &self.perspective {
            Some(tilt) => tilt.map(p),
            None => p,
        }
    }

    /// Image point (u, v) (px) of the physical position (x, y) (m).
    pub fn to_pixels(&self, p: Vec2) -> Vec2 {
        let p = match &self.perspective {
            Some(tilt) => tilt.inverse().map(p),
            None => p,
        };
        let p = match &self.roll {
            Some(roll) => roll.turn(p, roll.angle_rad, self),
            None => p,
        };
        let ideal = [
            p[0] / self.pixel_size_m,
            self.height_px - p[1] / self.pixel_size_m,
        ];
        match &self.lens {
            Some(lens) => lens.distort(ideal),
            None => ideal,
        }
    }

    /// Physical length (m) of a short length `len` (px) seen at image point (u, v): the lens's
    /// local scale there undone (its mean over directions), and the perspective's applied.
    pub fn length_to_metres(&self, u: f64, v: f64, len: f64) -> f64 {
        let scaled = match &self.lens {
            Some(lens) => len * self.pixel_size_m / lens.local_scale(lens.undistort([u, v])),
            None => len * self.pixel_size_m,
        };
        match &self.perspective {
            Some(tilt) => scaled * tilt.local_scale(self.before_perspective(u, v)),
            None => scaled,
        }
    }

    /// The point of image point (u, v) in the scaled (and turned back) picture, before the
    /// perspective.
    fn before_perspective(&self, u: f64, v: f64) -> Vec2 {
        PixelFrame {
            perspective: None,
            ..*self
        }
        .to_metres(u, v)
    }

    /// Physical displacement (m) of a point now at image point (u, v) that moved by (du, dv)
    /// (px) in the picture: the difference of the two positions' physical points.
    pub fn displacement_to_metres(&self, u: f64, v: f64, du: f64, dv: f64) -> Vec2 {
        if self.is_uniform() {
            return [du * self.pixel_size_m, -dv * self.pixel_size_m];
        }
        let [x1, y1] = self.to_metres(u, v);
        let [x0, y0] = self.to_metres(u - du, v - dv);
        [x1 - x0, y1 - y0]
    }

    /// Whether the picture is the physical frame scaled (no lens, no roll): its walls are
    /// straight and square with the picture's axes.
    pub fn is_uniform(&self) -> bool {
        self.lens.is_none() && self.roll.is_none() && self.perspective.is_none()
    }

    /// The same frame seen through an ideal (distortion-free) lens.
    pub fn ideal(&self) -> PixelFrame {
        PixelFrame {
            lens: None,
            roll: None,
            perspective: None,
            ..*self
        }
    }
}

/// One of the four rigid walls of the apparatus (`left`, ... in the TOML).
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, serde::Serialize, serde::Deserialize,
)]
#[serde(rename_all = "snake_case")]
pub enum WallSide {
    Left,
    Right,
    Bottom,
    Top,
}

impl WallSide {
    pub const ALL: [WallSide; 4] = [
        WallSide::Left,
        WallSide::Right,
        WallSide::Bottom,
        WallSide::Top,
    ];

    /// The name used in CSV files (`wall_left`, ...).
    pub fn name(self) -> &'static str {
        match self {
            WallSide::Left => "wall_left",
            WallSide::Right => "wall_right",
            WallSide::Bottom => "wall_bottom",
            WallSide::Top => "wall_top",
        }
    }

    /// Outward unit normal of the wall as seen from a grain inside the box (grain toward wall).
    pub fn normal(self) -> Vec2 {
        match self {
            WallSide::Left => [-1.0, 0.0],
            WallSide::Right => [1.0, 0.0],
            WallSide::Bottom => [0.0, -1.0],
            WallSide::Top => [0.0, 1.0],
        }
    }

    pub fn from_name(s: &str) -> Option<WallSide> {
        WallSide::ALL.into_iter().find(|w| w.name() == s)
    }
}

/// The walls' inner faces in the physical frame (m), as machine.csv gives them.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Walls {
    pub x_left: f64,
    pub x_right: f64,
    pub y_bottom: f64,
    pub y_top: f64,
}

impl Walls {
    pub fn width(&self) -> f64 {
        self.x_right - self.x_left
    }
    pub fn height(&self) -> f64 {
        self.y_top - self.y_bottom
    }
    /// Area inside the walls (m^2).
    pub fn area(&self) -> f64 {
        self.width() * self.height()
    }
    /// Signed distance from a disk's surface to a wall's face (negative = overlap).
    pub fn gap(&self, side: WallSide, centre: Vec2, radius: f64) -> f64 {
        match side {
            WallSide::Left => centre[0] - radius - self.x_left,
            WallSide::Right => self.x_right - centre[0] - radius,
            WallSide::Bottom => centre[1] - radius - self.y_bottom,
            WallSide::Top => self.y_top - centre[1] - radius,
        }
    }
    /// Length of a wall's face (m): the lateral walls span the height, the others the width.
    pub fn length(&self, side: WallSide) -> f64 {
        match side {
            WallSide::Left | WallSide::Right => self.height(),
            WallSide::Bottom | WallSide::Top => self.width(),
        }
    }
}

/// A disk in the physical frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Grain {
    /// Centre (m).
    pub centre: Vec2,
    /// Radius (m).
    pub radius: f64,
    /// Rotation since the first state (rad, counter-clockwise).
    pub theta: f64,
}

/// The second body of a contact: another grain (by index) or a wall.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Body {
    Grain(usize),
    Wall(WallSide),
}

impl fmt::Display for Body {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Body::Grain(j) => write!(f, "{j}"),
            Body::Wall(w) => f.write_str(w.name()),
        }
    }
}

impl std::str::FromStr for Body {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        if let Some(w) = WallSide::from_name(s) {
            return Ok(Body::Wall(w));
        }
        s.parse::<usize>().map(Body::Grain).map_err(|_| {
            format!("'{s}' is neither a grain id nor one of wall_left, wall_right, wall_bottom, wall_top")
        })
    }
}

/// A contact (i, j): unit normal n from the centre of i toward j (toward the wall for a wall),
/// tangent t = n rotated +90 degrees. Forces on it are fn n + ft t, exerted by i on j.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Contact {
    pub i: usize,
    pub j: Body,
    /// Contact point (m): the middle of the overlap or gap along the normal.
    pub point: Vec2,
    /// Unit normal from i toward j.
    pub normal: Vec2,
    /// Surface gap (m); negative is an overlap.
    pub gap: f64,
}

impl Contact {
    /// Tangent t = n rotated by +90 degrees.
    pub fn tangent(&self) -> Vec2 {
        [-self.normal[1], self.normal[0]]
    }

    /// Build the contact between two disks from their geometry.
    pub fn between_grains(i: usize, gi: &Grain, j: usize, gj: &Grain) -> Contact {
        let d = [gj.centre[0] - gi.centre[0], gj.centre[1] - gi.centre[1]];
        let dist = d[0].hypot(d[1]);
        let normal = if dist > 0.0 {
            [d[0] / dist, d[1] / dist]
        } else {
            [1.0, 0.0]
        };
        let gap = dist - gi.radius - gj.radius;
        let s = gi.radius + 0.5 * gap;
        Contact {
            i,
            j: Body::Grain(j),
            point: [gi.centre[0] + s * normal[0], gi.centre[1] + s * normal[1]],
            normal,
            gap,
        }
    }

    /// Build the contact between a disk and a wall.
    pub fn with_wall(i: usize, gi: &Grain, side: WallSide, walls: &Walls) -> Contact {
        let normal = side.normal();
        let gap = walls.gap(side, gi.centre, gi.radius);
        let s = gi.radius + 0.5 * gap;
        Contact {
            i,
            j: Body::Wall(side),
            point: [gi.centre[0] + s * normal[0], gi.centre[1] + s * normal[1]],
            normal,
            gap,
        }
    }
}

/// The force a contact carries, in its own frame (N per rod): f = fn n + ft t, on j by i.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct ContactForce {
    pub fn_: f64,
    pub ft: f64,
}

impl ContactForce {
    /// The force vector exerted by i on j.
    pub fn vector(&self, c: &Contact) -> Vec2 {
        let t = c.tangent();
        [
            self.fn_ * c.normal[0] + self.ft * t[0],
            self.fn_ * c.normal[1] + self.ft * t[1],
        ]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pixel_frame_round_trip_and_orientation() {
        let f = PixelFrame {
            pixel_size_m: 1e-4,
            height_px: 1000.0,
            lens: None,
            roll: None,
            perspective: None,
        };
        let p = f.to_metres(10.5, 990.5);
        assert!((p[0] - 1.05e-3).abs() < 1e-15 && (p[1] - 0.95e-3).abs() < 1e-15);
        let q = f.to_pixels(p);
        assert!((q[0] - 10.5).abs() < 1e-9 && (q[1] - 990.5).abs() < 1e-9);
    }

    #[test]
    fn a_rolled_frame_turns_the_picture_back_about_its_centre() {
        let angle: f64 = 0.3_f64.to_radians();
        let f = PixelFrame {
            pixel_size_m: 1e-4,
            height_px: 1000.0,
            lens: None,
            roll: Some(Roll {
                angle_rad: angle,
                centre_px: [600.0, 500.0],
            }),
            perspective: None,
        };
        // the centre stays; a point right of it, turned counter-clockwise by the roll in the
        // picture (up on screen), is back on the centre's row in the physical frame
        let c = f.to_metres(600.0, 500.0);
        assert!((c[0] - 0.06).abs() < 1e-15 && (c[1] - 0.05).abs() < 1e-15);
        let (sin, cos) = angle.sin_cos();
        let p = f.to_metres(600.0 + 400.0 * cos, 500.0 - 400.0 * sin);
        assert!(
            (p[0] - 0.1).abs() < 1e-12 && (p[1] - 0.05).abs() < 1e-12,
            "{p:?}"
        );
        let q = f.to_pixels(p);
        assert!((q[0] - 600.0 - 400.0 * cos).abs() < 1e-9);
        assert!((q[1] - 500.0 + 400.0 * sin).abs() < 1e-9);
        // displacements turn with it, lengths keep
        let d = f.displacement_to_metres(700.0, 500.0, cos, -sin);
        assert!((d[0] - 1e-4).abs() < 1e-15 && d[1].abs() < 1e-15, "{d:?}");
        assert_eq!(f.length_to_metres(700.0, 500.0, 10.0), 1e-3);
    }

    #[test]
    fn body_names_round_trip() {
        for b in [
            Body::Grain(17),
            Body::Wall(WallSide::Top),
            Body::Wall(WallSide::Left),
        ] {
            assert_eq!(b.to_string().parse::<Body>().unwrap(), b);
        }
        assert!("wall_middle".parse::<Body>().is_err());
    }

    #[test]
    fn contact_geometry_between_grains_and_with_walls() {
        let a = Grain {
            centre: [0.0, 0.0],
            radius: 1.0,
            theta: 0.0,
        };
        let b = Grain {
            centre: [0.0, 1.9],
            radius: 1.0,
            theta: 0.0,
        };
        let c = Contact::between_grains(0, &a, 1, &b);
        assert!((c.gap + 0.1).abs() < 1e-12);
        assert_eq!(c.normal, [0.0, 1.0]);
        assert_eq!(c.tangent(), [-1.0, 0.0]);
        assert!((c.point[1] - 0.95).abs() < 1e-12);
        let walls = Walls {
            x_left: -1.05,
            x_right: 5.0,
            y_bottom: -5.0,
            y_top: 5.0,
        };
        let w = Contact::with_wall(0, &a, WallSide::Left, &walls);
        assert!((w.gap - 0.05).abs() < 1e-12);
        assert!((w.point[0] + 1.025).abs() < 1e-12);
    }

    #[test]
    fn a_perspective_through_four_points_maps_them_and_round_trips() {
        let from = [[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]];
        let to = [[0.01, 0.0], [0.99, 0.0], [1.0, 1.0], [0.0, 1.02]];
        let h = Perspective::through(from, to).unwrap();
        for (a, b) in from.iter().zip(&to) {
            let m = h.map(*a);
            assert!((m[0] - b[0]).abs() < 1e-12 && (m[1] - b[1]).abs() < 1e-12);
        }
        let back = h.inverse().map(h.map([0.3, 0.7]));
        assert!((back[0] - 0.3).abs() < 1e-12 && (back[1] - 0.7).abs() < 1e-12);
        let both = h.then(&h.inverse());
        let p = both.map([0.4, 0.2]);
        assert!((p[0] - 0.4).abs() < 1e-12 && (p[1] - 0.2).abs() < 1e-12);
        // the local scale against a finite difference of areas
        let (p, d) = ([0.5, 0.5], 1e-6);
        let [a, b, c] = [p, [p[0] + d, p[1]], [p[0], p[1] + d]].map(|q| h.map(q));
        let area = ((b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0])).abs();
        assert!((h.local_scale(p) - area.sqrt() / d).abs() < 1e-6);
        // a similarity's scale is its own
        let twice = Perspective::through(from, from.map(|[x, y]| [2.0 * x, 2.0 * y])).unwrap();
        assert!((twice.local_scale([0.2, 0.9]) - 2.0).abs() < 1e-12);
    }

    #[test]
    fn a_frame_with_a_perspective_maps_lengths_with_its_local_scale() {
        let plain = PixelFrame {
            pixel_size_m: 1e-4,
            height_px: 1000.0,
            lens: None,
            roll: None,
            perspective: None,
        };
        let square = [[0.0, 0.0], [0.1, 0.0], [0.1, 0.1], [0.0, 0.1]];
        let seen = [[0.0, 0.0], [0.1, 0.0], [0.099, 0.1], [0.001, 0.1]];
        let tilt = Perspective::through(seen, square).unwrap();
        let f = PixelFrame {
            perspective: Some(tilt),
            ..plain
        };
        assert!(!f.is_uniform());
        // the picture's top corner (0.099, 0.1) is the machine's (0.1, 0.1)
        let [u, v] = plain.to_pixels([0.099, 0.1]);
        let p = f.to_metres(u, v);
        assert!(
            (p[0] - 0.1).abs() < 1e-12 && (p[1] - 0.1).abs() < 1e-12,
            "{p:?}"
        );
        let q = f.to_pixels(p);
        assert!((q[0] - u).abs() < 1e-9 && (q[1] - v).abs() < 1e-9);
        let scale = tilt.local_scale(plain.to_metres(500.0, 100.0));
        assert!(scale > 1.0);
        let len = f.length_to_metres(500.0, 100.0, 20.0);
        assert!((len - 20.0 * 1e-4 * scale).abs() < 1e-15);
    }
}
