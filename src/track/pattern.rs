//! The correlation pattern of a grain: the pixels of the disk of radius `pattern_ratio * R`
//! about its centre in the reference picture, each with a weight that tapers smoothly to zero
//! at the disk's rim.
//!
//! The pattern stays inside the grain (0.8 R by default), so the neighbours' speckle, which
//! moves differently, never enters the correlation. The taper (a raised cosine over the outer
//! `taper` fraction of the radius) keeps the correlation smooth as the pattern slides over the
//! pixel grid: a hard-edged disk gains and loses whole pixels at its rim, which adds
//! pixel-periodic noise to both the FFT search and the refinement. Reference values are the
//! pixels (never interpolated, smoothed like the target): only the target is interpolated.

use super::Picture;
use super::interp::region;

/// Reference samples of one grain.
#[derive(Debug, Clone)]
pub struct Pattern {
    /// Grain centre (u, v) in the reference picture, px.
    pub centre: [f64; 2],
    /// Pattern radius, px.
    pub radius: f64,
    /// Pixel-centre offsets (du, dv) from the centre.
    pub offsets: Vec<[f64; 2]>,
    /// Gray levels at those pixels.
    pub values: Vec<f64>,
    /// Taper weights in (0, 1].
    pub weights: Vec<f64>,
    /// Weight the pattern would have if no pixel were cut by the picture's border.
    pub full_weight: f64,
}

impl Pattern {
    /// The pattern of radius `ratio * grain_radius` about `centre` in `pic`, smoothed by a
    /// Gaussian of `smoothing` px (see [`super::interp::region`]).
    pub fn new(
        pic: &Picture,
        centre: [f64; 2],
        grain_radius: f64,
        ratio: f64,
        taper: f64,
        smoothing: f64,
    ) -> Self {
        let radius = ratio * grain_radius;
        let (c_min, c_max) = pixel_span(centre[0], radius);
        let (r_min, r_max) = pixel_span(centre[1], radius);
        let span = (c_max - c_min + 1) as usize;
        let values = region(
            pic,
            c_min,
            r_min,
            span,
            (r_max - r_min + 1) as usize,
            smoothing,
        );
        let mut pattern = Pattern {
            centre,
            radius,
            offsets: Vec::new(),
            values: Vec::new(),
            weights: Vec::new(),
            full_weight: 0.0,
        };
        for r in r_min..=r_max {
            for c in c_min..=c_max {
                let d = [c as f64 + 0.5 - centre[0], r as f64 + 0.5 - centre[1]];
                let w = taper_weight((d[0] * d[0] + d[1] * d[1]).sqrt(), radius, taper);
                if w <= 0.0 {
                    continue;
                }
                pattern.full_weight += w;
                let inside =
                    c >= 0 && r >= 0 && (c as usize) < pic.width && (r as usize) < pic.height;
                if inside {
                    pattern.offsets.push(d);
                    let k = (r - r_min) as usize * span + (c - c_min) as usize;
                    pattern.values.push(values[k] as f64);
                    pattern.weights.push(w);
                }
            }
        }
        pattern
    }

    /// Fraction of the pattern's weight inside the reference picture.
    pub fn visible(&self) -> f64 {
        if self.full_weight > 0.0 {
            self.weights.iter().sum::<f64>() / self.full_weight
        } else {
            0.0
        }
    }
}

/// Pixel indices whose centres can lie within `radius` of `centre` along one axis.
fn pixel_span(centre: f64, radius: f64) -> (isize, isize) {
    (
        (centre - radius - 0.5).floor() as isize,
        (centre + radius - 0.5).ceil() as isize,
    )
}

/// Weight at distance `r` from the centre of a pattern of radius `radius`: 1 inside, a raised
/// cosine over the outer `taper` fraction, 0 beyond the rim.
pub fn taper_weight(r: f64, radius: f64, taper: f64) -> f64 {
    if r >= radius {
        return 0.0;
    }
    let band = taper * radius;
    let inner = radius - band;
    if r <= inner || band <= 0.0 {
        1.0
    } else {
        0.5 * (1.0 + (std::f64::consts::PI * (r - inner) / band).cos())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pattern_is_the_tapered_disk_and_knows_what_is_cut() {
        let pic = Picture {
            width: 100,
            height: 100,
            data: (0..10_000).map(|i| (i % 7) as f32).collect(),
        };
        let p = Pattern::new(&pic, [50.3, 49.8], 25.0, 0.8, 0.1, 0.0);
        assert!((p.radius - 20.0).abs() < 1e-12);
        assert!(p.offsets.iter().all(|d| d[0].hypot(d[1]) < 20.0));
        // Area of the tapered disk: pi (r_in^2 + r_out^2) / 2 to first order.
        let area = std::f64::consts::PI * (18.0f64.powi(2) + 20.0f64.powi(2)) / 2.0;
        assert!((p.full_weight - area).abs() / area < 0.01);
        assert!((p.visible() - 1.0).abs() < 1e-12);
        let (i, d) = p.offsets.iter().enumerate().next().unwrap();
        let (c, r) = ((50.3 + d[0] - 0.5) as usize, (49.8 + d[1] - 0.5) as usize);
        assert_eq!(p.values[i], pic.get(c, r) as f64);
        let cut = Pattern::new(&pic, [5.0, 50.0], 25.0, 0.8, 0.1, 0.0);
        // Centre 5 px from the border: the chord 5 px left of it cuts off a third of the disk.
        assert!(
            cut.visible() > 0.55 && cut.visible() < 0.75,
            "{}",
            cut.visible()
        );
    }

    #[test]
    fn taper_is_continuous_and_bounded() {
        assert_eq!(taper_weight(0.0, 10.0, 0.2), 1.0);
        assert_eq!(taper_weight(8.0, 10.0, 0.2), 1.0);
        assert!((taper_weight(9.0, 10.0, 0.2) - 0.5).abs() < 1e-12);
        assert!(taper_weight(9.999, 10.0, 0.2) < 1e-6);
        assert_eq!(taper_weight(10.0, 10.0, 0.2), 0.0);
        assert_eq!(taper_weight(9.5, 10.0, 0.0), 1.0);
    }
}
