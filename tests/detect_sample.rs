//! Detection on the shipped sample experiment (200 MD grains, radii 25-62 px, in contact along
//! many neighbours with tiny overlaps and small voids, one touching the top wall): every grain
//! found within 1 px and trusted, none spurious, and centres and radii to sub-pixel accuracy
//! against the truth (state 0), over all grains and over those of radius >= 30 px (the issue's
//! accuracy target).

use std::path::Path;

use grainforce::detect::{DetectOptions, DetectedGrain, Region, detect, sparse_rim};
use grainforce::frame::PixelFrame;
use grainforce::io::image::{BitDepth, Encoding, PictureFormat, read_picture, stored};
use grainforce::io::tables::{GrainRow, MachineRow, read_csv};

/// Truth disks of state 0 (x_px, y_px, radius_px).
fn truth(dir: &Path) -> Vec<[f64; 3]> {
    read_csv::<GrainRow>(&dir.join("truth/grains.csv"))
        .unwrap()
        .into_iter()
        .filter(|g| g.state == 0)
        .map(|g| [g.x_px, g.y_px, g.radius_px])
        .collect()
}

/// The detection nearest to a truth disk and its distance (px).
fn nearest<'a>(t: &[f64; 3], found: &'a [DetectedGrain]) -> Option<(&'a DetectedGrain, f64)> {
    found
        .iter()
        .map(|g| (g, (g.u - t[0]).hypot(g.v - t[1])))
        .min_by(|a, b| a.1.total_cmp(&b.1))
}

fn rms(v: &[f64]) -> f64 {
    (v.iter().map(|x| x * x).sum::<f64>() / v.len() as f64).sqrt()
}

#[test]
fn every_sample_grain_is_found_to_sub_pixel_accuracy() {
    // the sample campaign's smallest radius, then the campaign default: below twice the
    // smallest radius an unrefined candidate gets the second look of `detect::boxed`, above it
    // too (grain 53, r = 25 px, kept its coarse estimate 3.3 px off at 10 px before)
    for min_radius_px in [20.0, 10.0] {
        eprintln!("min_radius_px {min_radius_px}:");
        check_sample(min_radius_px);
    }
}

/// The sample's first picture detected with `min_radius_px`, and the truth of state 0.
fn detect_sample(min_radius_px: f64) -> (Vec<DetectedGrain>, Vec<[f64; 3]>) {
    detect_stored(min_radius_px, None)
}

/// The sample's first picture, stored as JPEG of the given quality if any, detected with
/// `min_radius_px`; and the truth of state 0.
fn detect_stored(min_radius_px: f64, jpeg: Option<u8>) -> (Vec<DetectedGrain>, Vec<[f64; 3]>) {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("sample_images");
    let mut pic = read_picture(&dir.join("images/IMG_0001.png")).unwrap();
    if let Some(quality) = jpeg {
        let encoding = Encoding {
            format: PictureFormat::Jpeg,
            depth: BitDepth::Eight,
            jpeg_quality: quality,
        };
        pic = stored(&pic, encoding).unwrap();
    }
    let machine: Vec<MachineRow> = read_csv(&dir.join("machine.csv")).unwrap();
    let frame = PixelFrame {
        pixel_size_m: 1.6e-4,
        height_px: pic.height as f64,
        lens: None,
        roll: None,
        perspective: None,
    };
    let region = Region::from_walls(&machine[0].walls(), &frame);
    let opts = DetectOptions {
        min_radius_px,
        ..DetectOptions::default()
    };
    let det = detect(&pic, Some(&region), &opts).unwrap();
    let truth = truth(&dir);
    assert_eq!(truth.len(), 200);
    (det.grains, truth)
}

fn check_sample(min_radius_px: f64) {
    let (found, truth) = detect_sample(min_radius_px);
    let mut missed = Vec::new();
    let (mut centre, mut radius) = (Vec::new(), Vec::new());
    // the accuracy target is for radii >= 30 px
    let mut big = (Vec::new(), Vec::new());
    for t in &truth {
        match nearest(t, &found).filter(|(_, d)| *d <= 1.0) {
            Some((g, d)) if g.flags.trusted() => {
                centre.push(d);
                radius.push(g.radius - t[2]);
                if t[2] >= 30.0 {
                    big.0.push(d);
                    big.1.push(g.radius - t[2]);
                }
            }
            Some(_) => {}
            None => missed.push(*t),
        }
    }
    let spurious: Vec<&DetectedGrain> = found
        .iter()
        .filter(|g| !truth.iter().any(|t| (g.u - t[0]).hypot(g.v - t[1]) <= 1.0))
        .collect();
    let trusted = centre.len();
    let (big_centre, big_radius) = (rms(&big.0), rms(&big.1));
    let (centre, radius) = (rms(&centre), rms(&radius));
    eprintln!(
        "{} detections, {} missed, {} spurious, {} trusted: centre RMS {centre:.4} px, \
         radius RMS {radius:.4} px; the {} of radius >= 30 px: centre RMS {big_centre:.4} px, \
         radius RMS {big_radius:.4} px",
        found.len(),
        missed.len(),
        spurious.len(),
        trusted,
        big.0.len(),
    );
    // reached (smallest radius 20 px; 10 px): every grain found and trusted; centre RMS 0.056
    // px over all (0.063), 0.035 px for radii >= 30 px (the issue's <= 0.05); radius RMS 0.030
    // px (0.028), 0.020 px for radii >= 30 px;
    // the r = 25 px grains boxed in by neighbours show least rim and err most (up to 0.35 px):
    // at 10 px the one at (516, 719) fits its rim on 31 points and lies 0.33 px off, from a
    // coarse start that the dim-light void test of 2026-12-24 moved (0.05 px on 36 points
    // before; 0.059 px over all)
    assert!(missed.is_empty(), "missed {missed:?}");
    assert_eq!(trusted, truth.len(), "grains found but not trusted");
    assert!(spurious.is_empty(), "spurious {spurious:?}");
    assert!(
        big_centre <= 0.04,
        "centre RMS {big_centre} px (radii >= 30 px)"
    );
    assert!(
        big_radius <= 0.025,
        "radius RMS {big_radius} px (radii >= 30 px)"
    );
    assert!(centre <= 0.065, "centre RMS {centre} px");
    assert!(radius <= 0.035, "radius RMS {radius} px");
}

/// Each refined rim's `centre_sigma_px` (the arc jackknife of its fit) against the truth: it
/// ranks the centres' errors and is of their size. Measured: the highest-sigma quarter errs
/// 0.094 px RMS, 3.8x the lowest (0.0245 px); over all grains the error RMS is 1.24x the
/// sigma RMS (the least-squares formula, which takes the edge points as independent, gave
/// 3x).
#[test]
fn each_rims_centre_sigma_ranks_and_sizes_its_error() {
    let (found, truth) = detect_sample(20.0);
    let mut scored: Vec<(f64, f64)> = truth
        .iter()
        .map(|t| {
            let (g, error) = nearest(t, &found).unwrap();
            assert!(g.centre_sigma_px.is_finite(), "{g:?}");
            (g.centre_sigma_px, error)
        })
        .collect();
    scored.sort_by(|a, b| a.0.total_cmp(&b.0));
    let q = scored.len() / 4;
    let error_rms = |v: &[(f64, f64)]| rms(&v.iter().map(|s| s.1).collect::<Vec<_>>());
    let (low, high) = (
        error_rms(&scored[..q]),
        error_rms(&scored[scored.len() - q..]),
    );
    let size = error_rms(&scored) / rms(&scored.iter().map(|s| s.0).collect::<Vec<_>>());
    eprintln!(
        "centre error RMS, lowest-sigma quarter {low:.4} px, highest {high:.4} px; \
         error RMS over sigma RMS {size:.3}"
    );
    assert!(high > 3.0 * low, "{low} {high}");
    assert!((0.7..=2.0).contains(&size), "{size}");
}

/// A rim fitted on under a quarter of its unblocked rays is flagged (`detect::sparse_rim`):
/// a boxed grain's few edge points can agree with each other on a wrong circle, which its
/// centre sigma does not see. On the sample's first picture stored as JPEG 70, every centre
/// more than 0.3 px off is flagged by its rim (coarse, cut, centre sigma over 0.1 px, or
/// sparse), and at least one of them by the sparse rim alone.
#[test]
fn a_sparse_rim_flags_the_wrong_circle_its_centre_sigma_misses() {
    let (found, truth) = detect_stored(20.0, Some(70));
    let error = |g: &DetectedGrain| {
        truth
            .iter()
            .map(|t| (g.u - t[0]).hypot(g.v - t[1]))
            .fold(f64::INFINITY, f64::min)
    };
    let sure = |g: &DetectedGrain| g.flags.trusted() && g.centre_sigma_px <= 0.1;
    let sparse = |g: &DetectedGrain| sparse_rim(g.edge_points, g.rim_rays);
    let far: Vec<(f64, bool, bool)> = found
        .iter()
        .filter(|g| error(g) > 0.3)
        .map(|g| (error(g), sure(g), sparse(g)))
        .collect();
    let marked = found.iter().filter(|g| sparse(g)).count();
    eprintln!(
        "{} grains, {marked} sparse rims; over 0.3 px off (error, sure by the other flags, \
         sparse): {far:?}",
        found.len()
    );
    assert!(
        far.iter().all(|&(_, sure, sparse)| !sure || sparse),
        "{far:?}"
    );
    assert!(
        far.iter().any(|&(_, sure, sparse)| sure && sparse),
        "{far:?}"
    );
    // a few rims only: the flag is not a blanket over the boxed grains
    assert!(marked <= 10, "{marked} sparse rims");
}
