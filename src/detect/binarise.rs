//! Binarisation of a speckled picture into grains (foreground) and voids, on a coarse grid.
//!
//! A grain's face is black speckle on white, and the voids are dark too, so a pixel-level
//! threshold would punch the speckle out of the grains. We therefore threshold a *local
//! maximum*: the picture is reduced to the maximum of each coarse block (which also makes the
//! pass cheap on 80-Mpixel pictures): a block of a grain's face nearly always holds some white,
//! a block of void never does, so the reduced picture is sharply two-level. Otsu's threshold
//! (histogram at 16-bit resolution, so the full bit depth counts) or a fixed one cuts it; a
//! morphological closing fills blocks that speckle covered entirely (without growing the grains'
//! outline or filling pores between grains wider than the closing), and the holes left by
//! large speckle clusters are filled: enclosed background components that hold no void block
//! (a block mostly darker than the void level plus 3 noise sigma; the speckle is lighter than
//! the void), whatever their size, or, if the void level is unknown, small ones only (the
//! pores of a packing are enclosed too). In a dense packing the pores are smaller than a
//! closing or a block, so the void blocks are then cleared: the pores stay open.
//! A local mean (box smoothing) was tried first and rejected: it fills the pores of a dense
//! packing and merges grains. Coordinates: coarse pixel (cx, cy) covers full-resolution
//! pixels [cx f, (cx+1) f) x [cy f, (cy+1) f).

use rayon::prelude::*;

use crate::io::image::Picture;

/// A coarse single-channel grid (row-major).
#[derive(Debug, Clone)]
pub struct Grid<T> {
    pub width: usize,
    pub height: usize,
    pub data: Vec<T>,
}

impl<T: Copy> Grid<T> {
    #[inline]
    pub fn get(&self, x: usize, y: usize) -> T {
        self.data[y * self.width + x]
    }
}

/// Block maximum of `factor` x `factor` pixels: a block holding any white face pixel is bright,
/// so black speckle only darkens blocks it covers entirely, while a void stays dark (its noise
/// maximum is a few sigma above the void level).
pub fn block_max(pic: &Picture, factor: usize) -> Grid<f32> {
    let w = pic.width.div_ceil(factor);
    let h = pic.height.div_ceil(factor);
    let mut data = vec![f32::NEG_INFINITY; w * h];
    data.par_chunks_mut(w).enumerate().for_each(|(cy, out)| {
        let r0 = cy * factor;
        for r in r0..(r0 + factor).min(pic.height) {
            for (chunk, o) in pic.row(r).chunks(factor).zip(out.iter_mut()) {
                *o = chunk.iter().copied().fold(*o, f32::max);
            }
        }
    });
    Grid {
        width: w,
        height: h,
        data,
    }
}

/// Void level and noise (mean and sigma, from the lower quantiles) of the full-resolution
/// pixels of the coarse blocks that `dark` marks (blocks whose maximum is under the threshold:
/// void only). None if no block is dark. The quantiles are read off a 16-bit histogram (exact
/// for 8- and 16-bit pictures), built in parallel over bands of rows. With a `gain` (the flat
/// field, [`super::flat`]) each pixel is first multiplied by its block's.
pub fn void_level(
    pic: &Picture,
    factor: usize,
    dark: &[bool],
    width: usize,
    gain: Option<&Grid<f32>>,
) -> Option<(f32, f32)> {
    let hist = (0..pic.height.div_ceil(factor))
        .into_par_iter()
        .fold(
            || vec![0u64; LEVELS],
            |mut hist, cy| {
                let dark_row = &dark[cy * width..(cy + 1) * width];
                for r in cy * factor..((cy + 1) * factor).min(pic.height) {
                    for (cx, chunk) in pic.row(r).chunks(factor).enumerate() {
                        if !dark_row[cx] {
                            continue;
                        }
                        let g = gain.map_or(1.0, |g| g.get(cx, cy));
                        for &x in chunk {
                            hist[level_bin(x * g)] += 1;
                        }
                    }
                }
                hist
            },
        )
        .reduce(
            || vec![0u64; LEVELS],
            |mut a, b| {
                a.iter_mut().zip(b).for_each(|(x, y)| *x += y);
                a
            },
        );
    // speckle-covered blocks are dark too, so read the void's normal law off the lower tail
    // only: its 5 % and 25 % quantiles lie 1.645 and 0.674 sigma below its mean
    let (q05, q25) = (
        histogram_quantile(&hist, 0.05)?,
        histogram_quantile(&hist, 0.25)?,
    );
    let sigma = (q25 - q05) / (1.645 - 0.674);
    Some((q25 + 0.674 * sigma, sigma))
}

/// Gray levels of the void histogram: 16 bits over 0..1.
const LEVELS: usize = 65536;

fn level_bin(x: f32) -> usize {
    (x.clamp(0.0, 1.0) * (LEVELS - 1) as f32).round() as usize
}

/// The q-quantile (the value of rank floor(n q), from 0) of a histogram; None if empty.
fn histogram_quantile(hist: &[u64], q: f64) -> Option<f32> {
    let n: u64 = hist.iter().sum();
    if n == 0 {
        return None;
    }
    let k = ((n as f64 * q) as u64).min(n - 1);
    let mut seen = 0u64;
    hist.iter()
        .position(|&c| {
            seen += c;
            seen > k
        })
        .map(|i| i as f32 / (LEVELS - 1) as f32)
}

/// Void blocks: at least half their pixels are below the void level `void` plus 3 noise sigma
/// `noise`, and at least half of those below the void level plus 1 sigma. Speckle is darker
/// than the face but lighter than the void, so this marks the pores between grains in contact,
/// however small, and never a speckle cluster; a block-maximum mask closes such pores. With a
/// `gain` each pixel is first multiplied by its block's, and so is the noise of a block the
/// gain amplifies (a dimly lit one). There the speckle can lie within 3 sigma of the void, but
/// the pixels still tell them apart by how they fall about it: 84 % of a void's pixels are
/// below its level plus 1 sigma, and of speckle 2 sigma above the void, which passes the first
/// test, about 15 % are (the second test). A pore block half covered by speckle still holds
/// more void than speckle under 1 sigma, and stays a pore.
pub fn void_blocks(
    pic: &Picture,
    factor: usize,
    (void, noise): (f32, f32),
    gain: Option<&Grid<f32>>,
) -> Grid<bool> {
    let w = pic.width.div_ceil(factor);
    let h = pic.height.div_ceil(factor);
    let mut data = vec![false; w * h];
    data.par_chunks_mut(w).enumerate().for_each(|(cy, out)| {
        let rows = cy * factor..((cy + 1) * factor).min(pic.height);
        let mut dark = vec![0usize; w];
        let mut clear = vec![0usize; w];
        let mut total = vec![0usize; w];
        for r in rows {
            for (cx, chunk) in pic.row(r).chunks(factor).enumerate() {
                let g = gain.map_or(1.0, |g| g.get(cx, cy));
                let sigma = noise * g.max(1.0);
                let (level, near) = (void + 3.0 * sigma, void + sigma);
                for x in chunk.iter().map(|&x| x * g) {
                    dark[cx] += usize::from(x < level);
                    clear[cx] += usize::from(x < near);
                }
                total[cx] += chunk.len();
            }
        }
        for (cx, o) in out.iter_mut().enumerate() {
            *o = 2 * dark[cx] >= total[cx] && 2 * clear[cx] >= dark[cx];
        }
    });
    Grid {
        width: w,
        height: h,
        data,
    }
}

/// Square structuring-element filter of half-width k on a mask: dilation (`grow`) sets a pixel
/// if any pixel within k (Chebyshev) is set, erosion clears it if any is clear. Separable.
fn square_filter(mask: &[bool], width: usize, height: usize, k: usize, grow: bool) -> Vec<bool> {
    let pass = |src: &[bool], w: usize, h: usize| -> Vec<bool> {
        // along rows of a w x h grid, writing the transpose (h x w)
        let mut out = vec![false; src.len()];
        for y in 0..h {
            let row = &src[y * w..(y + 1) * w];
            for x in 0..w {
                let win = &row[x.saturating_sub(k)..(x + k + 1).min(w)];
                out[x * h + y] = if grow {
                    win.iter().any(|&b| b)
                } else {
                    win.iter().all(|&b| b)
                };
            }
        }
        out
    };
    let t = pass(mask, width, height);
    pass(&t, height, width)
}

/// Morphological closing (dilate then erode) of half-width k: fills dark gaps narrower than
/// about 2k + 1 pixels (speckle covering whole blocks) without growing the grains' outline.
pub fn close(mask: &[bool], width: usize, height: usize, k: usize) -> Vec<bool> {
    if k == 0 {
        return mask.to_vec();
    }
    let grown = square_filter(mask, width, height, k, true);
    square_filter(&grown, width, height, k, false)
}

/// Otsu's threshold of the values where `inside` holds, on a 65536-bin histogram of 0..1.
pub fn otsu(values: &[f32], inside: &[bool]) -> Option<f32> {
    const BINS: usize = 65536;
    let mut hist = vec![0u64; BINS];
    let bin = |v: f32| ((v.clamp(0.0, 1.0) * (BINS - 1) as f32).round()) as usize;
    for (v, _) in values.iter().zip(inside).filter(|(_, i)| **i) {
        hist[bin(*v)] += 1;
    }
    let total: u64 = hist.iter().sum();
    if total == 0 {
        return None;
    }
    let sum_all: f64 = hist
        .iter()
        .enumerate()
        .map(|(i, &n)| i as f64 * n as f64)
        .sum();
    let (mut w0, mut sum0) = (0.0f64, 0.0f64);
    let (mut best, mut best_t) = (-1.0f64, None);
    for (i, &n) in hist.iter().enumerate() {
        w0 += n as f64;
        sum0 += i as f64 * n as f64;
        let w1 = total as f64 - w0;
        if w0 == 0.0 || w1 == 0.0 {
            continue;
        }
        let m0 = sum0 / w0;
        let m1 = (sum_all - sum0) / w1;
        let between = w0 * w1 * (m0 - m1) * (m0 - m1);
        if between > best {
            best = between;
            best_t = Some((i as f32 + 0.5) / (BINS - 1) as f32);
        }
    }
    best_t
}

/// Fill the holes of the mask: 4-connected background components that touch neither the grid
/// border nor the outside of `inside`, and are either of at most `max_area` pixels or hold no
/// pixel that `voids` marks (void blocks, [`void_blocks`]). Grains in contact enclose the pores
/// of a packing, so these are holes of the union too: the area cap keeps the small ones open
/// when the void level is unknown, and a pore always holds void while a hole punched in a
/// grain's face by a speckle cluster, whatever its size, holds none.
pub fn fill_holes(
    mask: &mut [bool],
    inside: &[bool],
    (width, height): (usize, usize),
    max_area: usize,
    voids: Option<&[bool]>,
) {
    let mut seen = vec![false; mask.len()];
    let mut component: Vec<usize> = Vec::new();
    let mut stack: Vec<usize> = Vec::new();
    for start in 0..mask.len() {
        if mask[start] || seen[start] || !inside[start] {
            continue;
        }
        component.clear();
        let mut open = false;
        seen[start] = true;
        stack.push(start);
        while let Some(k) = stack.pop() {
            component.push(k);
            let (x, y) = (k % width, k / width);
            open |= x == 0 || y == 0 || x + 1 == width || y + 1 == height;
            let neighbours = [
                (x > 0).then(|| k - 1),
                (x + 1 < width).then(|| k + 1),
                (y > 0).then(|| k - width),
                (y + 1 < height).then(|| k + width),
            ];
            for n in neighbours.into_iter().flatten() {
                if !inside[n] {
                    open = true;
                } else if !mask[n] && !seen[n] {
                    seen[n] = true;
                    stack.push(n);
                }
            }
        }
        let speckle = || voids.is_some_and(|v| component.iter().all(|&k| !v[k]));
        if !open && (component.len() <= max_area || speckle()) {
            for &k in &component {
                mask[k] = true;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A mask drawn as text rows: `#` is grain.
    fn mask_of(rows: &[&str]) -> Vec<bool> {
        rows.iter()
            .flat_map(|r| r.chars().map(|c| c == '#'))
            .collect()
    }

    #[test]
    fn block_max_takes_the_brightest_pixel_including_partial_blocks() {
        let pic = Picture {
            width: 5,
            height: 3,
            data: (0..15).map(|i| ((i * 7) % 15) as f32).collect(),
        };
        let g = block_max(&pic, 2);
        assert_eq!((g.width, g.height), (3, 2));
        for cy in 0..2 {
            for cx in 0..3 {
                let mut m = f32::NEG_INFINITY;
                for r in 2 * cy..(2 * cy + 2).min(3) {
                    for c in 2 * cx..(2 * cx + 2).min(5) {
                        m = m.max(pic.get(c, r));
                    }
                }
                assert_eq!(g.get(cx, cy), m);
            }
        }
    }

    /// A picture of `blocks` (mean level of each 8 x 8 block, in a row) with normal noise of
    /// sigma `noise`, drawn from a fixed seed.
    fn noisy_blocks(blocks: &[f32], noise: f32) -> Picture {
        use rand::SeedableRng;
        use rand_distr::{Distribution, Normal};
        let mut rng = rand_pcg::Pcg64::seed_from_u64(7);
        let normal = Normal::new(0.0f32, noise).unwrap();
        let width = 8 * blocks.len();
        let data = (0..8 * width)
            .map(|i| blocks[(i % width) / 8] + normal.sample(&mut rng))
            .collect();
        Picture {
            width,
            height: 8,
            data,
        }
    }

    #[test]
    fn void_blocks_tell_dim_speckle_from_the_void_by_how_its_pixels_fall() {
        // void at 0.03, noise 0.01: a pore, speckle 2 sigma and 5 sigma above the void, a
        // pore block with a quarter of its pixels speckle 2 sigma above, and the face
        let (void, noise) = (0.03f32, 0.01f32);
        let mut pic = noisy_blocks(&[void, void + 0.02, void + 0.05, void, 0.9], noise);
        for r in 0..8 {
            for c in 24..26 {
                pic.data[r * pic.width + c] += 0.02;
            }
        }
        let found = void_blocks(&pic, 8, (void, noise), None);
        assert_eq!(found.data, [true, false, false, true, false]);
        // the same blocks lit at a quarter, on a sensor with a quarter of that noise: the
        // flat field's gain of 4 brings both back, and the test scales its levels with it
        let dim = Picture {
            data: pic.data.iter().map(|x| x / 4.0).collect(),
            ..pic
        };
        let gain = Grid {
            width: 5,
            height: 1,
            data: vec![4.0; 5],
        };
        let found = void_blocks(&dim, 8, (void, noise / 4.0), Some(&gain));
        assert_eq!(found.data, [true, false, false, true, false]);
    }

    #[test]
    fn closing_matches_a_naive_dilate_then_erode() {
        let (w, h, k) = (17usize, 11usize, 1usize);
        let mask: Vec<bool> = (0..w * h).map(|i| (i * 7919) % 5 < 3).collect();
        let naive = |m: &[bool], grow: bool| -> Vec<bool> {
            (0..w * h)
                .map(|i| {
                    let (x, y) = ((i % w) as isize, (i / w) as isize);
                    let mut win = (-(k as isize)..=k as isize).flat_map(|dy| {
                        (-(k as isize)..=k as isize).filter_map(move |dx| {
                            let (xx, yy) = (x + dx, y + dy);
                            (xx >= 0 && yy >= 0 && xx < w as isize && yy < h as isize)
                                .then(|| (yy as usize) * w + xx as usize)
                        })
                    });
                    if grow {
                        win.any(|j| m[j])
                    } else {
                        win.all(|j| m[j])
                    }
                })
                .collect()
        };
        let expected = naive(&naive(&mask, true), false);
        assert_eq!(close(&mask, w, h, k), expected);
    }

    #[test]
    fn otsu_splits_two_levels() {
        let values: Vec<f32> = (0..1000)
            .map(|i| if i % 3 == 0 { 0.8 } else { 0.1 } + (i % 7) as f32 * 0.003)
            .collect();
        let inside = vec![true; values.len()];
        let t = otsu(&values, &inside).unwrap();
        let split = values.iter().all(|&v| (v < 0.5) == (v <= t));
        assert!(split, "threshold {t} does not split the two levels");
        assert!(otsu(&values, &vec![false; values.len()]).is_none());
    }

    #[test]
    fn histogram_quantiles_match_sorting_for_16_bit_levels() {
        let values: Vec<f32> = (0..5000u32)
            .map(|i| ((i * 7919 + 13) % 4001) as f32 / (LEVELS - 1) as f32)
            .collect();
        let mut hist = vec![0u64; LEVELS];
        values.iter().for_each(|&x| hist[level_bin(x)] += 1);
        let mut sorted = values.clone();
        sorted.sort_by(f32::total_cmp);
        for q in [0.0, 0.05, 0.25, 0.5, 0.99] {
            let k = ((values.len() as f64 * q) as usize).min(values.len() - 1);
            assert_eq!(histogram_quantile(&hist, q), Some(sorted[k]), "q = {q}");
        }
        assert_eq!(histogram_quantile(&vec![0u64; LEVELS], 0.5), None);
    }

    #[test]
    fn holes_are_filled_but_open_bays_are_not() {
        // a ring with a hole (filled) and a U with an open bay (kept)
        let rows = [
            "..........",
            ".###..###.",
            ".#.#..#.#.",
            ".###..#.#.",
            "..........",
        ];
        let (w, h) = (10, 5);
        let mut mask = mask_of(&rows);
        let inside = vec![true; w * h];
        let before = mask.clone();
        fill_holes(&mut mask, &inside, (w, h), 0, None);
        assert_eq!(mask, before, "a hole larger than the cap was filled");
        fill_holes(&mut mask, &inside, (w, h), 1, None);
        assert!(mask[2 * w + 2], "hole not filled");
        assert!(!mask[3 * w + 7], "open bay filled");
    }

    #[test]
    fn holes_without_void_are_filled_whatever_their_size() {
        // two 2-pixel holes: the left one holds a void block (a pore), the right one none
        let rows = ["........", ".####...", ".#..####", ".####..#", "....####"];
        let (w, h) = (8, 5);
        let mut mask = mask_of(&rows);
        let inside = vec![true; w * h];
        let mut voids = vec![false; w * h];
        voids[2 * w + 2] = true;
        fill_holes(&mut mask, &inside, (w, h), 1, Some(&voids));
        assert!(!mask[2 * w + 2] && !mask[2 * w + 3], "pore filled");
        assert!(
            mask[3 * w + 5] && mask[3 * w + 6],
            "speckle hole not filled"
        );
    }
}
