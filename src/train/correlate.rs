//! Products with lag instruments by FFT correlation.
//!
//! With the paper's instruments `z(k) = [r(k), r(k-1), ..., r(k-L+1)]`, row `l` of `Z^T x`
//! is `sum_k r(k - l) x(k)`: the cross-correlation of the lagged signal with `x` at lag `l`.
//! For the `L x N_phi` matrix `Z^T J` the dense product costs `2 L N_phi N` flops; correlating
//! each Jacobian column with `r` by FFT costs about `N_phi (N / b) 2.5 M log2 M` with blocks of
//! `b` samples and transforms of length `M >= b + L - 1`, a fifth of the dense flops for the
//! default network. Each block's correlations are accumulated in the frequency domain (one
//! forward transform per column and block, one inverse per column and pass), so the memory is
//! `N_phi (M / 2 + 1)` complex numbers whatever N is. The lagged signal's spectrum is taken per
//! block when the block is added (one transform in `N_phi + 1`), not kept for the whole job.

use std::sync::Arc;

use faer::{MatMut, MatRef};
use realfft::num_complex::Complex;
use realfft::{ComplexToReal, RealFftPlanner, RealToComplex};

/// The transforms for correlating blocks of at most `block` samples with `lags` lags.
pub struct LagCorrelation {
    lags: usize,
    block: usize,
    len: usize,
    forward: Arc<dyn RealToComplex<f64>>,
    inverse: Arc<dyn ComplexToReal<f64>>,
}

/// Accumulated cross-spectra, one row of `M / 2 + 1` bins per correlated column.
#[derive(Clone)]
pub struct Spectra {
    cols: usize,
    bins: usize,
    acc: Vec<Complex<f64>>,
}

impl Spectra {
    /// Adds another accumulation of the same shape (the blocks of a parallel pass).
    pub fn add(&mut self, other: &Spectra) {
        assert_eq!((self.cols, self.bins), (other.cols, other.bins));
        for (a, b) in self.acc.iter_mut().zip(&other.acc) {
            *a += b;
        }
    }

    /// Back to zero, for the next pass.
    pub fn clear(&mut self) {
        self.acc.fill(Complex::new(0.0, 0.0));
    }
}

/// Work buffers of one thread (a transform's input, output and scratch).
pub struct CorrelationScratch {
    time: Vec<f64>,
    window: Vec<Complex<f64>>,
    freq: Vec<Complex<f64>>,
    scratch: Vec<Complex<f64>>,
}

/// The smallest `2^a` or `3 * 2^a` at least `n`: lengths the FFT handles fastest (radix 2,
/// with one radix-3 pass), never more than 4/3 of the shortest possible.
fn smooth_len(n: usize) -> usize {
    let two = n.next_power_of_two();
    let three = 3 * n.div_ceil(3).next_power_of_two();
    two.min(three)
}

impl LagCorrelation {
    /// Transforms for blocks of at most `block` samples and `lags >= 1` lags.
    pub fn new(lags: usize, block: usize) -> Self {
        assert!(lags >= 1 && block >= 1);
        let len = smooth_len(block + lags - 1);
        let mut planner = RealFftPlanner::<f64>::new();
        LagCorrelation {
            lags,
            block,
            len,
            forward: planner.plan_fft_forward(len),
            inverse: planner.plan_fft_inverse(len),
        }
    }

    /// Lags L (rows of the result).
    pub fn lags(&self) -> usize {
        self.lags
    }

    /// Transform length M.
    pub fn fft_len(&self) -> usize {
        self.len
    }

    /// An empty accumulation for `cols` correlated columns.
    pub fn spectra(&self, cols: usize) -> Spectra {
        let bins = self.len / 2 + 1;
        Spectra {
            cols,
            bins,
            acc: vec![Complex::new(0.0, 0.0); cols * bins],
        }
    }

    /// Buffers for one thread.
    pub fn scratch(&self) -> CorrelationScratch {
        let bins = self.len / 2 + 1;
        let n = self
            .forward
            .get_scratch_len()
            .max(self.inverse.get_scratch_len());
        CorrelationScratch {
            time: vec![0.0; self.len],
            window: vec![Complex::new(0.0, 0.0); bins],
            freq: vec![Complex::new(0.0, 0.0); bins],
            scratch: vec![Complex::new(0.0, 0.0); n],
        }
    }

    /// Adds one block: `rows` is `cols x b` (row `p` = column `p` of J over the block's
    /// samples, `b <= block`), `window` the lagged signal around it, `window[i] =
    /// signal(start - L + 1 + i)` for `i < b + L - 1`. After [`LagCorrelation::finish`], entry
    /// `(l, p)` is `sum_k signal(start + k - l) rows[p][k]`, summed over every block added.
    pub fn add(
        &self,
        acc: &mut Spectra,
        window: &[f64],
        rows: MatRef<'_, f64>,
        ws: &mut CorrelationScratch,
    ) {
        let b = rows.ncols();
        assert!(b <= self.block && window.len() == b + self.lags - 1);
        assert_eq!(rows.nrows(), acc.cols);
        let CorrelationScratch {
            time,
            window: wf,
            freq,
            scratch,
        } = ws;
        time[..window.len()].copy_from_slice(window);
        time[window.len()..].fill(0.0);
        self.forward
            .process_with_scratch(time, wf, scratch)
            .expect("buffer lengths fixed at construction");
        for (p, acc) in acc.acc.chunks_exact_mut(acc.bins).enumerate() {
            // A row-major block's rows are slices: copied as such, not element by element
            // through the strided view (which was a sixth of an IV iteration).
            match rows.row(p).try_as_row_major() {
                Some(row) => time[..b].copy_from_slice(row.as_slice()),
                None => {
                    for (t, x) in time.iter_mut().zip(rows.row(p).iter()) {
                        *t = *x;
                    }
                }
            }
            time[b..].fill(0.0);
            self.forward
                .process_with_scratch(time, freq, scratch)
                .expect("buffer lengths fixed at construction");
            for ((a, w), x) in acc.iter_mut().zip(wf.iter()).zip(freq.iter()) {
                *a += w * x.conj();
            }
        }
    }

    /// Writes the correlations accumulated in `acc` to `out` (`L x cols`): see
    /// [`LagCorrelation::add`].
    pub fn finish(&self, acc: &Spectra, mut out: MatMut<'_, f64>, ws: &mut CorrelationScratch) {
        assert_eq!((out.nrows(), out.ncols()), (self.lags, acc.cols));
        let scale = 1.0 / self.len as f64;
        for (p, spectrum) in acc.acc.chunks_exact(acc.bins).enumerate() {
            ws.freq.copy_from_slice(spectrum);
            // A real signal's spectrum is real at DC and at Nyquist; rounding is not.
            ws.freq[0].im = 0.0;
            if self.len.is_multiple_of(2) {
                ws.freq[acc.bins - 1].im = 0.0;
            }
            self.inverse
                .process_with_scratch(&mut ws.freq, &mut ws.time, &mut ws.scratch)
                .expect("buffer lengths fixed at construction");
            for l in 0..self.lags {
                out[(l, p)] = ws.time[self.lags - 1 - l] * scale;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use faer::Mat;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha20Rng;

    /// Direct sums `sum_k signal(k - l) x_p(k)` over `range`, the signal padded with its
    /// first sample before the start.
    fn direct(signal: &[f64], xs: &Mat<f64>, start: usize, lags: usize) -> Mat<f64> {
        let at = |i: isize| signal[i.max(0) as usize];
        Mat::from_fn(lags, xs.nrows(), |l, p| {
            (0..xs.ncols())
                .map(|k| at((start + k) as isize - l as isize) * xs[(p, k)])
                .sum()
        })
    }

    /// The window of `signal` for a block starting at `start`, padded as [`direct`] does.
    fn window(signal: &[f64], start: usize, b: usize, lags: usize) -> Vec<f64> {
        (0..b + lags - 1)
            .map(|i| signal[(start + i).saturating_sub(lags - 1)])
            .collect()
    }

    fn rel(a: &Mat<f64>, b: &Mat<f64>) -> f64 {
        (a - b).norm_l2() / b.norm_l2()
    }

    #[test]
    fn smooth_lengths_are_the_smallest_powers_of_two_or_three_times_them() {
        assert_eq!(smooth_len(672), 768);
        assert_eq!(smooth_len(512), 512);
        assert_eq!(smooth_len(513), 768);
        assert_eq!(smooth_len(769), 1024);
        assert_eq!(smooth_len(1), 1);
        let smooth =
            |m: usize| m.is_power_of_two() || (m.is_multiple_of(3) && (m / 3).is_power_of_two());
        for n in 1..5000 {
            let m = smooth_len(n);
            assert!(m >= n && smooth(m), "{n} -> {m}");
            assert!((n..m).all(|k| !smooth(k)), "{n} -> {m}");
        }
    }

    #[test]
    fn blocked_correlation_equals_the_direct_sums() {
        let mut rng = ChaCha20Rng::seed_from_u64(7);
        for (n, lags, block, cols) in [(2000, 161, 512, 5), (1300, 1, 100, 3), (700, 40, 64, 2)] {
            let signal: Vec<f64> = (0..n).map(|_| rng.random_range(-1.0..1.0)).collect();
            let xs = Mat::from_fn(cols, n, |_, _| rng.random_range(-1.0..1.0));
            let c = LagCorrelation::new(lags, block);
            let mut acc = c.spectra(cols);
            let mut ws = c.scratch();
            let mut start = 0;
            while start < n {
                let b = block.min(n - start);
                let w = window(&signal, start, b, lags);
                c.add(&mut acc, &w, xs.as_ref().subcols(start, b), &mut ws);
                start += b;
            }
            let mut out = Mat::zeros(lags, cols);
            c.finish(&acc, out.as_mut(), &mut ws);
            let want = direct(&signal, &xs, 0, lags);
            assert!(rel(&out, &want) < 1e-13, "{}", rel(&out, &want));
        }
    }

    #[test]
    fn spectra_of_two_halves_add_up_to_the_whole() {
        let mut rng = ChaCha20Rng::seed_from_u64(8);
        let (n, lags, block) = (1024, 30, 256);
        let signal: Vec<f64> = (0..n).map(|_| rng.random_range(-1.0..1.0)).collect();
        let xs = Mat::from_fn(2, n, |_, _| rng.random_range(-1.0..1.0));
        let c = LagCorrelation::new(lags, block);
        let mut ws = c.scratch();
        let mut halves = [c.spectra(2), c.spectra(2)];
        for (i, start) in (0..n).step_by(block).enumerate() {
            let w = window(&signal, start, block, lags);
            c.add(
                &mut halves[i % 2],
                &w,
                xs.as_ref().subcols(start, block),
                &mut ws,
            );
        }
        let [mut a, b] = halves;
        a.add(&b);
        let mut out = Mat::zeros(lags, 2);
        c.finish(&a, out.as_mut(), &mut ws);
        assert!(rel(&out, &direct(&signal, &xs, 0, lags)) < 1e-13);
        a.clear();
        c.finish(&a, out.as_mut(), &mut ws);
        assert_eq!(out.norm_l2(), 0.0);
    }
}
