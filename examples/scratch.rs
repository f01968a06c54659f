use grainforce::detect::{DetectOptions, Region, detect};
use grainforce::frame::{PixelFrame, Walls};
use grainforce::io::image::read_picture;
use std::path::Path;

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().collect();
    let cf: usize = args[1].parse()?;
    let minr: f64 = args[2].parse()?;
    let scene = Path::new("out/validation/full/scenes/pixels_kappa1000");
    let pic = read_picture(&scene.join("images/IMG_0001.png"))?;
    let frame = PixelFrame {
        pixel_size_m: 1.5e-4,
        height_px: pic.height as f64,
    };
    let mut rdr = csv::Reader::from_path(scene.join("machine.csv"))?;
    let rec = rdr.records().next().unwrap()?;
    let f = |i: usize| rec[i].parse::<f64>().unwrap();
    let walls = Walls {
        x_left: f(4),
        x_right: f(5),
        y_bottom: f(6),
        y_top: f(7),
    };
    let region = Region::from_walls(&walls, &frame);
    let opts = DetectOptions {
        coarse_factor: cf,
        min_radius_px: minr,
        ..Default::default()
    };
    let t = std::time::Instant::now();
    let det = detect(&pic, Some(&region), &opts)?;
    let secs = t.elapsed().as_secs_f64();
    let mut truth = vec![];
    for r in csv::Reader::from_path(scene.join("truth/grains.csv"))?.records() {
        let r = r?;
        if &r[0] != "0" {
            break;
        }
        truth.push((
            r[10].parse::<f64>()?,
            r[11].parse::<f64>()?,
            r[12].parse::<f64>()?,
        ));
    }
    let mut missed = 0;
    let mut sq = 0.0;
    let mut n = 0;
    for &(x, y, rad) in &truth {
        let best = det
            .grains
            .iter()
            .map(|g| ((g.u - x).hypot(g.v - y), g.radius))
            .fold((f64::MAX, 0.0), |a, b| if b.0 < a.0 { b } else { a });
        if best.0 > 1.0 {
            missed += 1;
            println!(
                "missed at ({x:.0},{y:.0}) R {rad:.1}: nearest {:.1} px R {:.1}",
                best.0, best.1
            );
        } else {
            sq += best.0 * best.0;
            n += 1;
        }
    }
    println!(
        "cf {cf} minr {minr}: {} detections, {} truth, {missed} missed, centre RMS {:.4} px, {secs:.2} s",
        det.grains.len(),
        truth.len(),
        (sq / n as f64).sqrt()
    );
    Ok(())
}
