//! FFT sizes of the form 2^a 3^b and the square real 2D FFT the searches correlate with.

use realfft::{ComplexToReal, RealFftPlanner, RealToComplex};
use rustfft::num_complex::Complex32;
use rustfft::{Fft, FftPlanner};
use std::sync::Arc;

/// The smallest even 2^a 3^b that is >= n.
pub fn fft_size(n: usize) -> usize {
    let mut best = usize::MAX;
    let mut p2 = 2;
    loop {
        let mut m = p2;
        while m < n {
            m *= 3;
        }
        best = best.min(m);
        if p2 >= n {
            break;
        }
        p2 *= 2;
    }
    best
}

/// A square real 2D FFT of size n: rows with realfft, then columns with rustfft. The
/// spectrum is stored column-major: `n / 2 + 1` columns of `n` values.
pub(super) struct Fft2 {
    n: usize,
    r2c: Arc<dyn RealToComplex<f32>>,
    c2r: Arc<dyn ComplexToReal<f32>>,
    fwd: Arc<dyn Fft<f32>>,
    inv: Arc<dyn Fft<f32>>,
    rows: Vec<Complex32>,
    scratch: Vec<Complex32>,
}

impl Fft2 {
    pub(super) fn new(
        n: usize,
        real: &mut RealFftPlanner<f32>,
        complex: &mut FftPlanner<f32>,
    ) -> Fft2 {
        let r2c = real.plan_fft_forward(n);
        let c2r = real.plan_fft_inverse(n);
        let fwd = complex.plan_fft_forward(n);
        let inv = complex.plan_fft_inverse(n);
        let len = r2c
            .get_scratch_len()
            .max(c2r.get_scratch_len())
            .max(fwd.get_inplace_scratch_len())
            .max(inv.get_inplace_scratch_len());
        Fft2 {
            n,
            r2c,
            c2r,
            fwd,
            inv,
            rows: vec![Complex32::default(); n * (n / 2 + 1)],
            scratch: vec![Complex32::default(); len],
        }
    }

    pub(super) fn spectrum_len(&self) -> usize {
        self.n * (self.n / 2 + 1)
    }

    /// Forward transform of `input` (n x n, row-major; used as scratch) into `out`.
    pub(super) fn forward(&mut self, input: &mut [f32], out: &mut [Complex32]) {
        let (n, nc) = (self.n, self.n / 2 + 1);
        for (row_in, row_out) in input
            .chunks_exact_mut(n)
            .zip(self.rows.chunks_exact_mut(nc))
        {
            self.r2c
                .process_with_scratch(row_in, row_out, &mut self.scratch)
                .expect("buffer sizes match the plan");
        }
        for r in 0..n {
            for k in 0..nc {
                out[k * n + r] = self.rows[r * nc + k];
            }
        }
        self.fwd.process_with_scratch(out, &mut self.scratch);
    }

    /// Inverse transform (unnormalised: n^2 times the signal) of `spec` (used as scratch).
    pub(super) fn inverse(&mut self, spec: &mut [Complex32], out: &mut [f32]) {
        let (n, nc) = (self.n, self.n / 2 + 1);
        self.inv.process_with_scratch(spec, &mut self.scratch);
        for r in 0..n {
            for k in 0..nc {
                self.rows[r * nc + k] = spec[k * n + r];
            }
            // A real signal's DC and Nyquist bins are real; drop rounding residue.
            self.rows[r * nc].im = 0.0;
            self.rows[r * nc + nc - 1].im = 0.0;
        }
        for (row_in, row_out) in self.rows.chunks_exact_mut(nc).zip(out.chunks_exact_mut(n)) {
            // The DC/Nyquist imaginary parts were zeroed above, so this cannot fail.
            let _ = self
                .c2r
                .process_with_scratch(row_in, row_out, &mut self.scratch);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::super::Tracker;
    use super::*;
    use crate::track::TrackParams;
    use rand::{Rng, SeedableRng};
    use rand_pcg::Pcg64;

    #[test]
    fn fft_sizes_are_even_2a3b() {
        assert_eq!(fft_size(1), 2);
        assert_eq!(fft_size(100), 108);
        assert_eq!(fft_size(129), 144);
        assert_eq!(fft_size(145), 162);
        for n in 1..500 {
            let mut m = fft_size(n);
            assert!(m >= n && m.is_multiple_of(2));
            while m.is_multiple_of(2) {
                m /= 2;
            }
            while m.is_multiple_of(3) {
                m /= 3;
            }
            assert_eq!(m, 1);
        }
    }

    #[test]
    fn fft2_round_trip_and_correlation() {
        let mut tracker = Tracker::new(TrackParams::default());
        let n = 12;
        let mut rng = Pcg64::seed_from_u64(3);
        let a: Vec<f32> = (0..n * n).map(|_| rng.random()).collect();
        let b: Vec<f32> = (0..n * n).map(|_| rng.random()).collect();
        let fft = tracker.fft2(n);
        let (mut sa, mut sb) = (
            vec![Complex32::default(); fft.spectrum_len()],
            vec![Complex32::default(); fft.spectrum_len()],
        );
        fft.forward(&mut a.clone(), &mut sa);
        fft.forward(&mut b.clone(), &mut sb);
        let mut back = vec![0.0f32; n * n];
        fft.inverse(&mut sa.clone(), &mut back);
        for (x, y) in a.iter().zip(&back) {
            assert!((x - y / (n * n) as f32).abs() < 1e-5);
        }
        let mut prod: Vec<Complex32> = sa.iter().zip(&sb).map(|(x, y)| x.conj() * y).collect();
        fft.inverse(&mut prod, &mut back);
        for (sx, sy) in [(0, 0), (3, 5), (11, 1)] {
            let mut direct = 0.0f64;
            for y in 0..n {
                for x in 0..n {
                    direct += a[y * n + x] as f64 * b[((y + sy) % n) * n + (x + sx) % n] as f64;
                }
            }
            assert!((direct - back[sy * n + sx] as f64 / (n * n) as f64).abs() < 1e-3);
        }
    }
}
