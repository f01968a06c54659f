//! Pictures: read 8/16-bit gray or RGB PNG/TIFF and 8-bit JPEG into f32 luma, write 8/16-bit
//! gray PNG/TIFF or 8-bit gray JPEG. A file's orientation tag (EXIF) is applied on reading.
//!
//! Every stage after this one sees a [`Picture`]: row-major f32 luma in 0..1 with pixel
//! (c, r) covering [c, c+1) x [r, r+1) (DESIGN.md section 3). Reading lifts the image crate's
//! default 512 MiB decode cap, because 80-Mpixel 16-bit TIFFs are the normal input. Every error
//! names the file and what went wrong (missing, corrupt or truncated, unsupported, wrong size).
//! Writing goes through [`atomic_write`], so a killed run never leaves half a picture. JPEG is
//! lossy: it is there because cameras write it and labs shoot it, and synth writes it so that
//! what its 8 x 8 block quantisation costs can be measured (docs/STAGES.md).

use std::io::{BufRead, Cursor, Seek, Write};
use std::path::{Path, PathBuf};

use image::codecs::jpeg::JpegEncoder;
use image::codecs::png::{CompressionType, FilterType, PngEncoder};
use image::codecs::tiff::TiffEncoder;
use image::{DynamicImage, ExtendedColorType, ImageDecoder, ImageEncoder, ImageError, ImageReader};
use serde::Deserialize;

use super::{IoError, atomic_write};

/// A gray picture: f32 luma in 0..1, row-major, `width` x `height` pixels.
#[derive(Debug, Clone, PartialEq)]
pub struct Picture {
    pub width: usize,
    pub height: usize,
    pub data: Vec<f32>,
}

impl Picture {
    /// A picture filled with one gray level.
    pub fn filled(width: usize, height: usize, value: f32) -> Picture {
        Picture {
            width,
            height,
            data: vec![value; width * height],
        }
    }

    /// Gray level of pixel (column c, row r).
    #[inline]
    pub fn get(&self, c: usize, r: usize) -> f32 {
        self.data[r * self.width + c]
    }

    /// One row of pixels.
    pub fn row(&self, r: usize) -> &[f32] {
        &self.data[r * self.width..(r + 1) * self.width]
    }
}

/// Bits per sample of a written picture.
#[derive(Deserialize, Clone, Copy, Debug, PartialEq, Eq)]
#[serde(try_from = "u32")]
pub enum BitDepth {
    Eight,
    Sixteen,
}

impl BitDepth {
    /// The largest code value (255 or 65535).
    pub fn max_code(self) -> f32 {
        match self {
            BitDepth::Eight => 255.0,
            BitDepth::Sixteen => 65535.0,
        }
    }
}

impl TryFrom<u32> for BitDepth {
    type Error = String;
    fn try_from(bits: u32) -> Result<Self, String> {
        match bits {
            8 => Ok(BitDepth::Eight),
            16 => Ok(BitDepth::Sixteen),
            other => Err(format!("bit depth must be 8 or 16, not {other}")),
        }
    }
}

/// File format of a written picture.
#[derive(Deserialize, Clone, Copy, Debug, PartialEq, Eq)]
#[serde(rename_all = "lowercase")]
pub enum PictureFormat {
    Png,
    Tiff,
    /// Lossy, 8 bits per sample; written at [`Encoding::jpeg_quality`].
    Jpeg,
}

impl PictureFormat {
    /// The file name extension (without the dot).
    pub fn extension(self) -> &'static str {
        match self {
            PictureFormat::Png => "png",
            PictureFormat::Tiff => "tif",
            PictureFormat::Jpeg => "jpg",
        }
    }
}

/// How a picture is stored: its format, bits per sample and, for JPEG, the encoder's quality
/// (1..=100; ignored by the lossless formats).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Encoding {
    pub format: PictureFormat,
    pub depth: BitDepth,
    pub jpeg_quality: u8,
}

impl Encoding {
    /// A lossless encoding (PNG or TIFF) at the given depth.
    pub fn lossless(format: PictureFormat, depth: BitDepth) -> Encoding {
        debug_assert_ne!(format, PictureFormat::Jpeg, "JPEG is not lossless");
        Encoding {
            format,
            depth,
            jpeg_quality: 100,
        }
    }
}

/// Whether a picture file is stored lossy, by its name: JPEG (`.jpg`, `.jpeg`, any case).
pub fn is_lossy(path: &Path) -> bool {
    path.extension().is_some_and(|e| {
        ["jpg", "jpeg"].contains(&e.to_string_lossy().to_ascii_lowercase().as_str())
    })
}

/// Errors reading or checking a picture; each names the file.
#[derive(Debug, thiserror::Error)]
pub enum PictureError {
    #[error("{path}: picture not found (check the images folder)")]
    Missing { path: PathBuf },
    #[error("{path}: cannot open the picture: {source}")]
    Open {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("{path}: corrupt or truncated picture ({message}); re-export or remove it")]
    Corrupt { path: PathBuf, message: String },
    #[error(
        "{path}: unsupported picture ({message}); use 8/16-bit gray or RGB PNG or TIFF, or 8-bit JPEG"
    )]
    Unsupported { path: PathBuf, message: String },
    #[error(
        "{path}: picture is {found_w} x {found_h} px but the first picture is {expected_w} x {expected_h} px; all pictures of an experiment must have one size (replace the odd one out, which may be the first)"
    )]
    SizeMismatch {
        path: PathBuf,
        expected_w: usize,
        expected_h: usize,
        found_w: usize,
        found_h: usize,
    },
    #[error("{path}: cannot encode the picture: {message}")]
    Encode { path: PathBuf, message: String },
    #[error(transparent)]
    Write(#[from] IoError),
}

/// Read a PNG or TIFF (8/16-bit, gray or RGB/RGBA) or a JPEG as f32 luma in 0..1, with no
/// decode cap.
pub fn read_picture(path: &Path) -> Result<Picture, PictureError> {
    if !path.exists() {
        return Err(PictureError::Missing {
            path: path.to_path_buf(),
        });
    }
    let open_err = |source| PictureError::Open {
        path: path.to_path_buf(),
        source,
    };
    let reader = ImageReader::open(path)
        .map_err(open_err)?
        .with_guessed_format()
        .map_err(open_err)?;
    let decoded = decode_upright(reader).map_err(|e| decode_error(path, e))?;
    Ok(luma_picture(decoded))
}

/// Decode with no size cap, turned as the file's orientation tag (EXIF, as cameras write it in
/// JPEG and TIFF) says, so grainforce sees the picture as a viewer shows it.
fn decode_upright<R: BufRead + Seek>(
    mut reader: ImageReader<R>,
) -> Result<DynamicImage, ImageError> {
    reader.no_limits();
    let mut decoder = reader.into_decoder()?;
    let orientation = decoder.orientation()?;
    let mut image = DynamicImage::from_decoder(decoder)?;
    image.apply_orientation(orientation);
    Ok(image)
}

/// A decoded image as f32 luma.
fn luma_picture(decoded: DynamicImage) -> Picture {
    let luma = decoded.to_luma32f();
    let (w, h) = luma.dimensions();
    Picture {
        width: w as usize,
        height: h as usize,
        data: luma.into_raw(),
    }
}

/// The picture as it reads back once stored in `encoding`, without touching the disk: what a
/// lossy format (JPEG) does to it, for the validation report and tests.
pub fn stored(picture: &Picture, encoding: Encoding) -> Result<Picture, ImageError> {
    let mut buf = Cursor::new(Vec::new());
    encode(&mut buf, picture, encoding)?;
    buf.set_position(0);
    let reader = ImageReader::new(buf).with_guessed_format()?;
    Ok(luma_picture(decode_upright(reader)?))
}

/// Sort an image-crate decode error into the kinds a user can act on.
fn decode_error(path: &Path, e: ImageError) -> PictureError {
    let path = path.to_path_buf();
    match e {
        ImageError::Unsupported(u) => PictureError::Unsupported {
            path,
            message: u.to_string(),
        },
        ImageError::IoError(io) => PictureError::Corrupt {
            path,
            message: io.to_string(),
        },
        other => PictureError::Corrupt {
            path,
            message: other.to_string(),
        },
    }
}

/// Check that a picture has the size of the first picture of its sequence.
pub fn check_size(
    path: &Path,
    picture: &Picture,
    expected: (usize, usize),
) -> Result<(), PictureError> {
    if (picture.width, picture.height) == expected {
        return Ok(());
    }
    Err(PictureError::SizeMismatch {
        path: path.to_path_buf(),
        expected_w: expected.0,
        expected_h: expected.1,
        found_w: picture.width,
        found_h: picture.height,
    })
}

/// Quantise luma (clamped to 0..1) to integer codes of the given depth, as f32 codes.
fn codes(picture: &Picture, depth: BitDepth) -> impl Iterator<Item = f32> + '_ {
    let max = depth.max_code();
    picture
        .data
        .iter()
        .map(move |&v| (v.clamp(0.0, 1.0) * max).round())
}

/// Encode the picture as gray samples in the given encoding into `w`.
fn encode<W: Write + std::io::Seek>(
    w: W,
    picture: &Picture,
    encoding: Encoding,
) -> Result<(), ImageError> {
    let (pw, ph) = (picture.width as u32, picture.height as u32);
    let depth = encoding.depth;
    let (bytes, color): (Vec<u8>, ExtendedColorType) = match depth {
        BitDepth::Eight => (
            codes(picture, depth).map(|c| c as u8).collect(),
            ExtendedColorType::L8,
        ),
        BitDepth::Sixteen => (
            codes(picture, depth)
                .flat_map(|c| (c as u16).to_ne_bytes())
                .collect(),
            ExtendedColorType::L16,
        ),
    };
    match encoding.format {
        PictureFormat::Png => {
            PngEncoder::new_with_quality(w, CompressionType::Fast, FilterType::Adaptive)
                .write_image(&bytes, pw, ph, color)
        }
        PictureFormat::Tiff => TiffEncoder::new(w).write_image(&bytes, pw, ph, color),
        PictureFormat::Jpeg => JpegEncoder::new_with_quality(w, encoding.jpeg_quality)
            .write_image(&bytes, pw, ph, color),
    }
}

/// Write the picture as an 8- or 16-bit gray PNG or TIFF, or an 8-bit gray JPEG, atomically.
pub fn write_gray(path: &Path, picture: &Picture, encoding: Encoding) -> Result<(), PictureError> {
    let mut buf = Cursor::new(Vec::new());
    encode(&mut buf, picture, encoding).map_err(|e| PictureError::Encode {
        path: path.to_path_buf(),
        message: e.to_string(),
    })?;
    atomic_write(path, |w| w.write_all(buf.get_ref()))?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ramp(w: usize, h: usize) -> Picture {
        let data = (0..w * h)
            .map(|i| ((i * 37) % 1000) as f32 / 999.0)
            .collect();
        Picture {
            width: w,
            height: h,
            data,
        }
    }

    #[test]
    fn round_trip_8_and_16_bit_png_and_tiff() {
        let dir = tempfile::tempdir().unwrap();
        let pic = ramp(37, 23);
        for depth in [BitDepth::Eight, BitDepth::Sixteen] {
            for format in [PictureFormat::Png, PictureFormat::Tiff] {
                let path = dir
                    .path()
                    .join(format!("a{:?}.{}", depth, format.extension()));
                write_gray(&path, &pic, Encoding::lossless(format, depth)).unwrap();
                let back = read_picture(&path).unwrap();
                assert_eq!((back.width, back.height), (37, 23));
                let tol = 0.5 / depth.max_code() + 1e-6;
                let worst = pic
                    .data
                    .iter()
                    .zip(&back.data)
                    .map(|(a, b)| (a - b).abs())
                    .fold(0.0f32, f32::max);
                assert!(worst <= tol, "{depth:?} {format:?}: worst {worst}");
            }
        }
    }

    /// RMS difference of two pictures of one size, in 8-bit codes.
    fn rms_codes(a: &Picture, b: &Picture) -> f32 {
        let sq: f32 = a
            .data
            .iter()
            .zip(&b.data)
            .map(|(x, y)| (x - y).powi(2))
            .sum();
        (sq / a.data.len() as f32).sqrt() * 255.0
    }

    #[test]
    fn jpeg_round_trip_loses_more_as_the_quality_falls() {
        let dir = tempfile::tempdir().unwrap();
        let pic = ramp(40, 24);
        let mut errors = Vec::new();
        for quality in [100, 90, 50] {
            let path = dir.path().join(format!("q{quality}.jpg"));
            let jpeg = Encoding {
                format: PictureFormat::Jpeg,
                depth: BitDepth::Eight,
                jpeg_quality: quality,
            };
            write_gray(&path, &pic, jpeg).unwrap();
            let back = read_picture(&path).unwrap();
            assert_eq!((back.width, back.height), (40, 24));
            errors.push(rms_codes(&pic, &back));
        }
        // the ramp's codes jump by 9 from pixel to pixel: the blocks' high frequencies
        assert!(errors[0] < 3.0, "quality 100: RMS {} codes", errors[0]);
        assert!(
            errors[0] < errors[1] && errors[1] < errors[2],
            "RMS codes at quality 100 / 90 / 50: {errors:?}"
        );
    }

    #[test]
    fn stored_reads_back_what_the_file_would_hold() {
        let dir = tempfile::tempdir().unwrap();
        let pic = ramp(30, 20);
        for (format, depth) in [
            (PictureFormat::Jpeg, BitDepth::Eight),
            (PictureFormat::Png, BitDepth::Sixteen),
        ] {
            let encoding = Encoding {
                format,
                depth,
                jpeg_quality: 80,
            };
            let path = dir.path().join(format!("s.{}", format.extension()));
            write_gray(&path, &pic, encoding).unwrap();
            assert_eq!(
                stored(&pic, encoding).unwrap(),
                read_picture(&path).unwrap()
            );
        }
    }

    /// A minimal little-endian EXIF chunk holding only the orientation tag.
    fn exif_orientation(value: u16) -> Vec<u8> {
        let mut exif = b"II*\0".to_vec();
        exif.extend_from_slice(&8u32.to_le_bytes());
        exif.extend_from_slice(&1u16.to_le_bytes());
        for field in [0x0112u16, 3] {
            exif.extend_from_slice(&field.to_le_bytes());
        }
        exif.extend_from_slice(&1u32.to_le_bytes());
        exif.extend_from_slice(&value.to_le_bytes());
        exif.extend_from_slice(&[0, 0, 0, 0, 0, 0]);
        exif
    }

    #[test]
    fn a_cameras_orientation_tag_turns_the_picture_as_viewers_show_it() {
        let dir = tempfile::tempdir().unwrap();
        // 16 x 8, dark left half, light right half; tagged "rotate 90 clockwise to view"
        let (w, h) = (16u32, 8u32);
        let bytes: Vec<u8> = (0..w * h)
            .map(|i| if i % w < w / 2 { 30 } else { 220 })
            .collect();
        let path = dir.path().join("IMG_0001.JPG");
        let mut file = std::fs::File::create(&path).unwrap();
        let mut encoder = JpegEncoder::new_with_quality(&mut file, 100);
        encoder.set_exif_metadata(exif_orientation(6)).unwrap();
        encoder
            .write_image(&bytes, w, h, ExtendedColorType::L8)
            .unwrap();
        drop(file);
        let pic = read_picture(&path).unwrap();
        assert_eq!((pic.width, pic.height), (8, 16));
        // the left edge is now on top: dark above, light below
        let mean = |rows: std::ops::Range<usize>| {
            let n = rows.len() * pic.width;
            rows.flat_map(|r| pic.row(r).to_vec()).sum::<f32>() / n as f32 * 255.0
        };
        let (top, bottom) = (mean(0..8), mean(8..16));
        assert!(
            (top - 30.0).abs() < 4.0 && (bottom - 220.0).abs() < 4.0,
            "top {top}, bottom {bottom}"
        );
    }

    #[test]
    fn sixteen_bit_jpeg_is_refused_naming_the_file() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("deep.jpg");
        let jpeg16 = Encoding {
            format: PictureFormat::Jpeg,
            depth: BitDepth::Sixteen,
            jpeg_quality: 95,
        };
        let e = write_gray(&path, &ramp(8, 8), jpeg16).unwrap_err();
        assert!(matches!(e, PictureError::Encode { .. }), "{e}");
        assert!(e.to_string().contains("deep.jpg"), "{e}");
        assert!(!path.exists());
    }

    #[test]
    fn rgb_is_read_as_luma() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("rgb.png");
        let img = image::RgbImage::from_fn(4, 3, |c, _| {
            if c < 2 {
                image::Rgb([255, 255, 255])
            } else {
                image::Rgb([0, 255, 0])
            }
        });
        img.save(&path).unwrap();
        let pic = read_picture(&path).unwrap();
        assert!((pic.get(0, 0) - 1.0).abs() < 1e-6);
        let g = pic.get(3, 2);
        assert!(g > 0.5 && g < 0.9, "green luma {g}");
    }

    #[test]
    fn bad_files_give_errors_naming_the_file() {
        let dir = tempfile::tempdir().unwrap();
        let missing = dir.path().join("nope.png");
        let e = read_picture(&missing).unwrap_err();
        assert!(matches!(e, PictureError::Missing { .. }));
        assert!(e.to_string().contains("nope.png"));

        let good = dir.path().join("good.png");
        let png = Encoding::lossless(PictureFormat::Png, BitDepth::Eight);
        write_gray(&good, &ramp(64, 64), png).unwrap();
        let bytes = std::fs::read(&good).unwrap();
        let cut = dir.path().join("cut.png");
        std::fs::write(&cut, &bytes[..bytes.len() / 2]).unwrap();
        let e = read_picture(&cut).unwrap_err();
        assert!(matches!(e, PictureError::Corrupt { .. }), "{e}");
        assert!(e.to_string().contains("cut.png"));

        let text = dir.path().join("notes.tif");
        std::fs::write(&text, b"this is not a picture at all").unwrap();
        let e = read_picture(&text).unwrap_err();
        assert!(
            matches!(
                e,
                PictureError::Unsupported { .. } | PictureError::Corrupt { .. }
            ),
            "{e}"
        );
        assert!(e.to_string().contains("notes.tif"));
    }

    #[test]
    fn size_mismatch_names_the_file() {
        let pic = ramp(10, 8);
        let p = Path::new("imgs/IMG_10.tif");
        assert!(check_size(p, &pic, (10, 8)).is_ok());
        let e = check_size(p, &pic, (10, 9)).unwrap_err();
        let msg = e.to_string();
        assert!(msg.contains("IMG_10.tif") && msg.contains("10 x 8") && msg.contains("10 x 9"));
    }
}
