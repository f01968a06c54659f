//! Flat field of the coarse pass: how brightly each part of the picture is lit, read off the
//! picture itself, so one threshold cuts grains from voids under uneven lighting.
//!
//! Photographs of a shear apparatus are rarely lit evenly: the lens darkens the corners
//! (vignetting) and lamps on one side leave a gradient across the rods. A grain's face on the
//! dark side can then be darker than the global threshold between faces and voids, and its
//! speckle darker than the void level measured on the bright side, so grains are lost or
//! split: the shipped sample's scene rendered with 50 % of the light lost from left to right
//! and 50 % vignetting keeps 176 of its 200 grains without this (`tests/pipeline_lighting.rs`).
//!
//! Light multiplies what the scene reflects, so dividing by the local face level undoes it.
//! The coarse picture (block maxima, [`super::binarise::block_max`]) is cut into square tiles
//! about two grain diameters wide, and each tile's face level is a high quantile of its blocks'
//! maxima (every tile of a packing holds some grain face). Tiles without face (voids, outside
//! the walls) take their neighbours' level, and the levels are interpolated bilinearly between
//! tile centres. Each block's gain, the median tile level over its own, brings every face to
//! the level of the typically lit ones, so thresholds keep their gray-level meaning. The rim
//! refinement reads the picture locally and needs no flat field.
//!
//! What no gain can undo is the dark side's lower signal-to-noise ratio. Down to about a fifth
//! of the light the speckle there, though within 3 noise sigma of the void, is still told
//! from the pores by how a block's pixels fall about the void level
//! ([`super::binarise::void_blocks`]); darker (the sample's scene with its darkest corner lit
//! at 0.15 loses 14 of its 200 grains) it is not. A lost grain leaves a hole in the network,
//! and CDM then reports that it found no static solution. So that the dark side's amplified
//! noise cannot spoil the bright side, the pores' void level is read off the blocks the flat
//! field does not brighten, and each block's noise is scaled by its gain.

use rayon::prelude::*;

use super::binarise::Grid;

/// Quantile of a tile's block maxima taken as its face level.
const FACE_QUANTILE: f64 = 0.95;

/// A tile whose level is under this share of the median tile level holds no grain face.
const NO_FACE: f32 = 0.25;

/// Per coarse block, the factor that brings its lighting to the median tile's.
#[derive(Debug, Clone)]
pub struct FlatField {
    pub gain: Grid<f32>,
}

impl FlatField {
    /// The flat field of the coarse picture `coarse` over the blocks `inside` marks, with
    /// square tiles of `tile` blocks; None if no tile holds grain face.
    pub fn estimate(coarse: &Grid<f32>, inside: &[bool], tile: usize) -> Option<FlatField> {
        let tile = tile.max(2);
        let (tw, th) = (coarse.width.div_ceil(tile), coarse.height.div_ceil(tile));
        let mut levels = tile_levels(coarse, inside, tile, (tw, th));
        let reference = median_level(&levels)?;
        for l in levels.iter_mut() {
            *l = l.filter(|&v| v >= NO_FACE * reference);
        }
        let levels = fill_from_neighbours(levels, tw, th)?;
        let at = |k: usize, n: usize| ((k as f64 + 0.5) / tile as f64 - 0.5, n);
        let mut data = vec![0f32; coarse.width * coarse.height];
        data.par_chunks_mut(coarse.width.max(1))
            .enumerate()
            .for_each(|(y, row)| {
                for (x, g) in row.iter_mut().enumerate() {
                    *g = reference / bilinear(&levels, tw, at(x, tw), at(y, th));
                }
            });
        Some(FlatField {
            gain: Grid {
                width: coarse.width,
                height: coarse.height,
                data,
            },
        })
    }

    /// The coarse picture with every block multiplied by its gain.
    pub fn apply(&self, coarse: &mut Grid<f32>) {
        for (x, g) in coarse.data.iter_mut().zip(&self.gain.data) {
            *x *= g;
        }
    }
}

/// Each tile's face level (the [`FACE_QUANTILE`] of its inside blocks), None for a tile with
/// fewer than a quarter of its blocks inside.
fn tile_levels(
    coarse: &Grid<f32>,
    inside: &[bool],
    tile: usize,
    (tw, th): (usize, usize),
) -> Vec<Option<f32>> {
    (0..th)
        .into_par_iter()
        .flat_map_iter(|ty| {
            let mut values: Vec<Vec<f32>> = vec![Vec::new(); tw];
            let mut blocks = vec![0usize; tw];
            for y in ty * tile..((ty + 1) * tile).min(coarse.height) {
                let row = y * coarse.width..(y + 1) * coarse.width;
                for (x, (&v, &keep)) in coarse.data[row.clone()]
                    .iter()
                    .zip(&inside[row])
                    .enumerate()
                {
                    blocks[x / tile] += 1;
                    if keep {
                        values[x / tile].push(v);
                    }
                }
            }
            values
                .into_iter()
                .zip(blocks)
                .map(|(v, n)| face_level(v, n))
        })
        .collect()
}

/// A tile's face level from its inside blocks' maxima `v` among its `n` blocks.
fn face_level(mut v: Vec<f32>, n: usize) -> Option<f32> {
    if v.is_empty() || 4 * v.len() < n {
        return None;
    }
    let k = ((v.len() as f64 * FACE_QUANTILE) as usize).min(v.len() - 1);
    Some(*v.select_nth_unstable_by(k, f32::total_cmp).1)
}

/// Median of the known tile levels; None if none is known or the median is not positive.
fn median_level(levels: &[Option<f32>]) -> Option<f32> {
    let mut known: Vec<f32> = levels.iter().flatten().copied().collect();
    if known.is_empty() {
        return None;
    }
    let k = known.len() / 2;
    let m = *known.select_nth_unstable_by(k, f32::total_cmp).1;
    (m > 0.0).then_some(m)
}

/// Unknown tiles take the mean of their known 8-neighbours, repeatedly, until all are known;
/// None if no tile is known.
fn fill_from_neighbours(mut levels: Vec<Option<f32>>, tw: usize, th: usize) -> Option<Vec<f32>> {
    if levels.iter().all(Option::is_none) {
        return None;
    }
    while levels.iter().any(Option::is_none) {
        let before = levels.clone();
        for (i, l) in levels.iter_mut().enumerate().filter(|(_, l)| l.is_none()) {
            let (x, y) = ((i % tw) as isize, (i / tw) as isize);
            let near: Vec<f32> = (-1..=1)
                .flat_map(|dy| (-1..=1).map(move |dx| (x + dx, y + dy)))
                .filter(|&(a, b)| a >= 0 && b >= 0 && (a as usize) < tw && (b as usize) < th)
                .filter_map(|(a, b)| before[b as usize * tw + a as usize])
                .collect();
            if !near.is_empty() {
                *l = Some(near.iter().sum::<f32>() / near.len() as f32);
            }
        }
    }
    Some(levels.into_iter().flatten().collect())
}

/// Bilinear interpolation of the tile levels at tile coordinates (fx, fy) (tile centres at
/// integers), clamped to the outermost centres.
fn bilinear(levels: &[f32], tw: usize, (fx, nx): (f64, usize), (fy, ny): (f64, usize)) -> f32 {
    let axis = |f: f64, n: usize| {
        let f = f.clamp(0.0, (n - 1) as f64);
        let i0 = f.floor() as usize;
        (i0, (i0 + 1).min(n - 1), (f - i0 as f64) as f32)
    };
    let (x0, x1, tx) = axis(fx, nx);
    let (y0, y1, ty) = axis(fy, ny);
    let at = |x: usize, y: usize| levels[y * tw + x];
    let top = at(x0, y0) * (1.0 - tx) + at(x1, y0) * tx;
    let bottom = at(x0, y1) * (1.0 - tx) + at(x1, y1) * tx;
    top * (1.0 - ty) + bottom * ty
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A coarse picture of faces at `face` x light and voids at 0.02 x light (every fifth
    /// block), lit by 1 - 0.6 x / width.
    fn lit(w: usize, h: usize, face: f32) -> (Grid<f32>, Vec<f32>) {
        let light: Vec<f32> = (0..w * h)
            .map(|i| 1.0 - 0.6 * (i % w) as f32 / w as f32)
            .collect();
        let data = (0..w * h)
            .map(|i| if i % 5 == 0 { 0.02 } else { face } * light[i])
            .collect();
        (
            Grid {
                width: w,
                height: h,
                data,
            },
            light,
        )
    }

    #[test]
    fn a_gradient_is_flattened_to_within_a_few_percent_of_the_tiles() {
        let (w, h) = (200, 120);
        let (mut coarse, light) = lit(w, h, 0.9);
        let flat = FlatField::estimate(&coarse, &vec![true; w * h], 20).unwrap();
        flat.apply(&mut coarse);
        // the face blocks come out at one level within the light's change over half a tile
        // (the tile's level is its brighter side's, and the outer half tiles are not
        // extrapolated): 1.13 here, against 2.5 before
        let faces: Vec<f32> = (0..w * h)
            .filter(|i| i % 5 != 0)
            .map(|i| coarse.data[i])
            .collect();
        let (lo, hi) = faces
            .iter()
            .fold((f32::MAX, f32::MIN), |(a, b), &x| (a.min(x), b.max(x)));
        assert!(hi / lo < 1.15, "faces {lo}..{hi} after the flat field");
        // against 1 / 0.4 before it
        let before = light.iter().fold(0f32, |a, &x| a.max(x)) / light[w - 1];
        assert!(before > 2.4);
    }

    #[test]
    fn tiles_without_face_take_their_neighbours_level() {
        let (w, h) = (100, 100);
        let (mut coarse, _) = lit(w, h, 0.8);
        // the left third is outside the region, a block in the middle is one large void
        let inside: Vec<bool> = (0..w * h).map(|i| i % w >= 33).collect();
        for y in 40..60 {
            for x in 60..80 {
                coarse.data[y * w + x] = 0.01;
            }
        }
        let flat = FlatField::estimate(&coarse, &inside, 10).unwrap();
        assert!(
            flat.gain
                .data
                .iter()
                .all(|g| g.is_finite() && *g > 0.5 && *g < 2.0)
        );
        let none = FlatField::estimate(&coarse, &vec![false; w * h], 10);
        assert!(none.is_none());
    }
}
