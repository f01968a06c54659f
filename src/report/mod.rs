//! What a researcher reads: PNG plots (`plots`), `states.csv` and what derives from it
//! (`states`), and the per-experiment `index.md` (`index`).
//!
//! Plots are drawn with plotters into an in-memory RGB buffer, encoded as PNG and written with
//! [`crate::io::atomic_write`], so a killed run never leaves half a picture. Text uses DejaVu
//! Sans embedded in the binary (assets/fonts, Bitstream Vera licence), so nothing depends on
//! the system's fonts at build or run time. Plot functions take plain data (slices of numbers
//! and the shared frame types), never a stage's internals.

pub mod index;
pub mod plots;
pub mod states;

use crate::io::{IoError, atomic_write};
use plotters::coord::Shift;
use plotters::prelude::{BitMapBackend, DrawingArea, IntoDrawingArea};
use plotters::style::{FontStyle, register_font};
use std::path::{Path, PathBuf};
use std::sync::OnceLock;

/// DejaVu Sans 2.37 (Debian fonts-dejavu-core); licence in assets/fonts/DejaVuSans-LICENSE.txt.
const FONT: &[u8] = include_bytes!("../../assets/fonts/DejaVuSans.ttf");

/// The family name plots ask for; [`register_fonts`] binds it to the embedded font.
pub(crate) const FAMILY: &str = "sans-serif";

/// A plot that could not be made.
#[derive(Debug, thiserror::Error)]
pub enum ReportError {
    #[error("{}: drawing failed: {message}", path.display())]
    Draw { path: PathBuf, message: String },
    #[error("the embedded font could not be loaded; the build is broken, rebuild grainforce")]
    Font,
    #[error(transparent)]
    Io(#[from] IoError),
}

/// Bind [`FAMILY`] to the embedded font, once per process.
fn register_fonts() -> Result<(), ReportError> {
    static DONE: OnceLock<bool> = OnceLock::new();
    let ok = *DONE.get_or_init(|| register_font(FAMILY, FontStyle::Normal, FONT).is_ok());
    if ok { Ok(()) } else { Err(ReportError::Font) }
}

/// What a drawing closure returns; plotters' errors are boxed.
pub(crate) type DrawResult = Result<(), Box<dyn std::error::Error>>;

/// Render a `width` x `height` picture and write it as a PNG, atomically. `background` (RGB,
/// row-major, 3 bytes a pixel) is drawn over; `None` starts from white.
pub(crate) fn render_png<F>(
    path: &Path,
    (width, height): (u32, u32),
    background: Option<Vec<u8>>,
    draw: F,
) -> Result<(), ReportError>
where
    F: FnOnce(&DrawingArea<BitMapBackend<'_>, Shift>) -> DrawResult,
{
    register_fonts()?;
    let draw_error = |message: String| ReportError::Draw {
        path: path.to_path_buf(),
        message,
    };
    let n = width as usize * height as usize * 3;
    let mut buf = background.unwrap_or_else(|| vec![255; n]);
    if buf.len() != n {
        return Err(draw_error(format!(
            "background has {} bytes, a {width}x{height} RGB picture has {n}",
            buf.len()
        )));
    }
    {
        let root = BitMapBackend::with_buffer(&mut buf, (width, height)).into_drawing_area();
        draw(&root).map_err(|e| draw_error(e.to_string()))?;
        root.present().map_err(|e| draw_error(e.to_string()))?;
    }
    let png = encode_png(&buf, width, height).map_err(|e| draw_error(e.to_string()))?;
    atomic_write(path, |w| w.write_all(&png))?;
    Ok(())
}

fn encode_png(rgb: &[u8], width: u32, height: u32) -> image::ImageResult<Vec<u8>> {
    let mut out = std::io::Cursor::new(Vec::new());
    image::write_buffer_with_format(
        &mut out,
        rgb,
        width,
        height,
        image::ExtendedColorType::Rgb8,
        image::ImageFormat::Png,
    )?;
    Ok(out.into_inner())
}

#[cfg(test)]
pub(crate) mod testing {
    //! Checks shared by the plot tests: decode what was written and look at its pixels.

    use std::path::Path;

    /// Decode a PNG written by a plot; panics with the path if it is not one.
    pub fn read_png(path: &Path) -> image::RgbImage {
        image::open(path)
            .unwrap_or_else(|e| panic!("{}: {e}", path.display()))
            .to_rgb8()
    }

    /// Number of pixels in the rectangle [x0, x1) x [y0, y1) that are not white.
    pub fn ink(img: &image::RgbImage, (x0, y0): (u32, u32), (x1, y1): (u32, u32)) -> usize {
        let mut n = 0;
        for y in y0..y1.min(img.height()) {
            for x in x0..x1.min(img.width()) {
                if img.get_pixel(x, y).0 != [255, 255, 255] {
                    n += 1;
                }
            }
        }
        n
    }

    /// Number of pixels near the colour `c` (each channel within 40).
    pub fn count_colour(img: &image::RgbImage, c: [u8; 3]) -> usize {
        img.pixels()
            .filter(|p| (0..3).all(|k| (p.0[k] as i32 - c[k] as i32).abs() <= 40))
            .count()
    }
}

#[cfg(test)]
mod tests {
    use super::testing::*;
    use super::*;
    use plotters::prelude::*;

    #[test]
    fn text_renders_with_the_embedded_font_and_the_file_is_replaced_atomically() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("plots/t.png");
        render_png(&p, (200, 80), None, |root| {
            root.draw(&Text::new("Hello", (10, 20), (FAMILY, 30).into_font()))?;
            Ok(())
        })
        .unwrap();
        let img = read_png(&p);
        assert_eq!(img.dimensions(), (200, 80));
        assert!(ink(&img, (10, 20), (120, 60)) > 100, "text drawn");
        assert_eq!(
            ink(&img, (150, 0), (200, 80)),
            0,
            "nothing right of the text"
        );
        let failed = render_png(&p, (200, 80), None, |_| Err("no data".into()));
        assert!(failed.unwrap_err().to_string().contains("t.png"));
        assert_eq!(read_png(&p), img, "a failed plot leaves the old file");
        assert_eq!(
            std::fs::read_dir(dir.path().join("plots")).unwrap().count(),
            1
        );
        let wrong = render_png(&p, (200, 80), Some(vec![0; 5]), |_| Ok(()));
        assert!(wrong.is_err());
    }
}
