//! The LS and IV criteria of the paper's eq. (9) and (16)–(17) (docs/mathematics.md#criteria) over the samples
//! `k = p+1 .. N`, evaluated in chunks so that no `N x N_phi` matrix is ever held: memory
//! beyond the dataset stays the same whatever N is.
//!
//! Each pass walks the samples in chunks of [`CHUNK`]: the network's Jacobian for the chunk
//! (one column per sample) is formed and immediately folded into the small normal matrices
//! with faer's matrix product. With several threads, the samples are split into one
//! contiguous block per thread and the blocks' sums are added in block order, so a run is
//! bit-for-bit repeatable for a given seed and thread count.

use std::ops::Range;
use std::sync::Mutex;

use faer::linalg::matmul::matmul;
use faer::{Accum, Mat, MatRef, Par};
use serde::{Deserialize, Serialize};

use super::correlate::{CorrelationScratch, LagCorrelation, Spectra};
use super::lm::{LeastSquares, Linearization};
use super::normal::{
    CHUNK, STRIDE, add_layered_normal_equations, add_normal_equations, cholesky, col, col_mut,
    forward_subst,
};
#[cfg(test)]
use crate::nn::network::fill_window;
use crate::nn::{BatchWorkspace, GramAccumulator, Network};

/// Lag instruments from this many on form `Z^T J` by FFT correlation ([`LagCorrelation`])
/// instead of the dense product: below it the dense product is cheaper.
pub const FFT_MIN_LAGS: usize = 32;

/// Which instrumental variables z(k) to use (docs/mathematics.md).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum InstrumentKind {
    /// The paper's: `z(k) = [r(k), r(k-1), ..., r(k-L+1)]`.
    ReferenceLags,
    /// The same lags of the output y of another realization recorded with the same reference.
    DatasetOutputLags,
    /// `z(k) = dF/dphi` on the delay line of the noise-free reference at the initial
    /// parameters. Not in the paper.
    ReferenceJacobian,
    /// `z(k) = dF/dphi` on the leave-one-out mean of the *other* experiments' y (P >= 2
    /// repetitions of one reference), at the current parameters, recomputed in outer
    /// rounds and 2SLS-whitened (docs/estimators.md, section 1). Not in the paper.
    CrossExperiment,
}

/// The signal instruments are built from, with how many columns and whether a constant
/// column is added.
#[derive(Debug, Clone)]
pub enum InstrumentSource {
    /// Lags of a signal (the reference, or another realization's output), of the
    /// dataset's length. Before the start, values equal the first sample.
    Lags {
        /// The lagged signal.
        signal: Vec<f64>,
        /// Number of lags L (columns).
        count: usize,
    },
    /// Jacobian of the network at `params` on the delay line of `reference`.
    Jacobian {
        /// Noise-free reference, m.
        reference: Vec<f64>,
        /// Parameters at which the Jacobian is taken (the initial ones).
        params: Vec<f64>,
    },
}

/// Instruments Z ready to use: rows z(k) for the training samples.
#[derive(Debug, Clone)]
pub struct Instruments {
    /// Where z(k) comes from.
    pub source: InstrumentSource,
    /// Adds a column of ones (penalizes an output offset where the reference is constant).
    pub constant: bool,
}

impl Instruments {
    /// Number of instrument columns L (the IV residual's length).
    pub fn len(&self) -> usize {
        let base = match &self.source {
            InstrumentSource::Lags { count, .. } => *count,
            InstrumentSource::Jacobian { params, .. } => params.len(),
        };
        base + usize::from(self.constant)
    }

    /// Whether there are no columns (never true for a valid set).
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Checks the instruments against a dataset of `n` samples and the network they are
    /// used with.
    fn check(&self, n: usize, net: &Network) -> Result<(), CriterionError> {
        match &self.source {
            InstrumentSource::Lags { signal, count } => {
                if *count == 0 {
                    return Err(CriterionError::NoInstruments);
                }
                check_len("instruments", n, signal.len())?;
                check_finite("instruments", signal)
            }
            InstrumentSource::Jacobian { reference, params } => {
                check_len("r", n, reference.len())?;
                check_len("instrument parameters", net.n_params(), params.len())?;
                check_finite("r", reference)
            }
        }
    }

    /// Writes z(k) for k in `range` as the columns of `zt` (L x range.len(), column-major):
    /// the reference for [`Instruments::fill_rows`].
    #[cfg(test)]
    fn fill(
        &self,
        net: &Network,
        range: Range<usize>,
        origin: usize,
        zt: &mut [f64],
        ws: &mut crate::nn::Workspace,
    ) {
        let l = self.len();
        match &self.source {
            InstrumentSource::Lags { signal, count } => {
                for (col, k) in zt.chunks_exact_mut(l).zip(range) {
                    // Values before the experiment's start equal its first sample.
                    let direct = (k - origin + 1).min(*count);
                    for (j, z) in col[..direct].iter_mut().enumerate() {
                        *z = signal[k - j];
                    }
                    col[direct..*count].fill(signal[origin]);
                }
            }
            InstrumentSource::Jacobian { reference, params } => {
                let mut window = vec![0.0; net.lags + 1];
                let p = params.len();
                for (col, k) in zt.chunks_exact_mut(l).zip(range) {
                    fill_window(reference, k, &mut window);
                    net.forward_with(params, &window, ws);
                    net.backprop(params, ws, &mut col[..p]);
                }
            }
        }
        if self.constant {
            for col in zt.chunks_exact_mut(l) {
                col[l - 1] = 1.0;
            }
        }
    }

    /// The lagged signal around the samples `range` as [`LagCorrelation::add`] takes it:
    /// `window[i] = signal(range.start - L + 1 + i)` for `i < range.len() + L - 1`, the first
    /// sample of the experiment (starting at `origin`) before its start, as in
    /// [`Instruments::fill_rows`]. Lag sources only.
    fn lag_window(&self, range: Range<usize>, origin: usize, window: &mut [f64]) {
        if let InstrumentSource::Lags { signal, count } = &self.source {
            for (i, w) in window[..range.len() + count - 1].iter_mut().enumerate() {
                *w = signal[(range.start + i).saturating_sub(count - 1).max(origin)];
            }
        }
    }

    /// The lag rows of Z for the samples `range` (`count x range.len()`, entry (j, s) =
    /// `signal[range.start + s - j]`) as a view into the signal itself, when no sample in
    /// the range reaches before the start `origin` of its experiment; `None` otherwise and
    /// for other sources. The constant row, if any, is not part of the view.
    fn lag_view(&self, range: Range<usize>, origin: usize) -> Option<MatRef<'_, f64>> {
        match &self.source {
            InstrumentSource::Lags { signal, count }
                if range.start + 1 >= *count + origin && range.end <= signal.len() =>
            {
                // SAFETY: entry (j, s) is at offset range.start + s - j from the start of
                // `signal`, within 0 ..= range.end - 1 < signal.len() for j < count,
                // s < range.len(); the view only reads, and borrows `signal` (overlapping
                // entries are fine for a shared view).
                Some(unsafe {
                    MatRef::from_raw_parts(
                        signal.as_ptr().add(range.start),
                        *count,
                        range.len(),
                        -1,
                        1,
                    )
                })
            }
            _ => None,
        }
    }

    /// Writes z(k) for k in `range` as the columns of a row-major `L x range.len()`
    /// matrix with row stride `stride`: instrument j of sample `range.start + s` goes to
    /// `zt[j * stride + s]`; lags before `origin` (the start of the samples' experiment)
    /// take the experiment's first sample. The same values as [`Instruments::fill`].
    fn fill_rows(
        &self,
        net: &Network,
        range: Range<usize>,
        origin: usize,
        zt: &mut [f64],
        stride: usize,
        ws: &mut BatchWorkspace,
    ) {
        let l = self.len();
        let b = range.len();
        match &self.source {
            InstrumentSource::Lags { signal, count } => {
                for j in 0..*count {
                    let row = &mut zt[j * stride..j * stride + b];
                    // z_j(k) = signal[k - j], the experiment's first sample before its start.
                    let pad = j.saturating_sub(range.start - origin).min(b);
                    row[..pad].fill(signal[origin]);
                    if pad < b {
                        row[pad..].copy_from_slice(&signal[range.start + pad - j..range.end - j]);
                    }
                }
            }
            InstrumentSource::Jacobian { reference, params } => {
                let mut f = vec![0.0; b];
                net.forward_batch(params, reference, range, ws, &mut f);
                net.jacobian_batch(params, ws, zt, stride);
            }
        }
        if self.constant {
            zt[(l - 1) * stride..(l - 1) * stride + b].fill(1.0);
        }
    }

    /// The rows of Z for the chunk `range` (at most [`CHUNK`] samples): read in place from
    /// the lagged signal where they can be (the constant row, if any, is then left out),
    /// filled into `zt` (row stride [`STRIDE`]) otherwise.
    fn chunk_rows<'z>(
        &'z self,
        net: &Network,
        range: Range<usize>,
        origin: usize,
        zt: &'z mut [f64],
        ws: &mut BatchWorkspace,
    ) -> MatRef<'z, f64> {
        if let Some(z) = self.lag_view(range.clone(), origin) {
            return z;
        }
        let (l, b) = (self.len(), range.len());
        self.fill_rows(net, range, origin, zt, STRIDE, ws);
        MatRef::from_row_major_slice_with_stride(&zt[..(l - 1) * STRIDE + b], l, b, STRIDE)
    }
}

/// The training criterion.
#[derive(Debug, Clone)]
pub enum Criterion {
    /// Least squares: residual `u - F(y)`, length N - p.
    Ls,
    /// Instrumental variables: residual `Z^T (u - F(y))`, length L.
    Iv(Instruments),
}

impl Criterion {
    /// Instrument columns L; 0 for LS.
    fn instrument_count(&self) -> usize {
        match self {
            Criterion::Ls => 0,
            Criterion::Iv(ins) => ins.len(),
        }
    }
}

/// Why a criterion cannot be set up on the given data.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum CriterionError {
    /// Two signals that must be aligned have different lengths.
    #[error("{field} has {got} samples, expected {expected}")]
    Length {
        /// The signal's name.
        field: &'static str,
        /// Length expected (the dataset's N).
        expected: usize,
        /// Its length.
        got: usize,
    },
    /// Fewer samples than the delay line needs.
    #[error("{n} samples is too few for {lags} lags: need at least {}", lags + 1)]
    TooFewSamples {
        /// N.
        n: usize,
        /// p.
        lags: usize,
    },
    /// A NaN or infinity in a signal.
    #[error("{field}[{index}] is not finite")]
    NonFinite {
        /// The signal's name.
        field: &'static str,
        /// 0-based sample index.
        index: usize,
    },
    /// An instrument set with no columns.
    #[error("instruments need at least one lag")]
    NoInstruments,
    /// The network has a physical part, which these criteria do not model (the
    /// physics-guided objective in `train::joint` does).
    #[error("the LS/IV criteria of the paper do not cover a physics-guided model")]
    Physics,
}

/// Checks that a signal is finite, naming the first bad sample.
pub fn check_finite(field: &'static str, x: &[f64]) -> Result<(), CriterionError> {
    match x.iter().position(|v| !v.is_finite()) {
        Some(index) => Err(CriterionError::NonFinite { field, index }),
        None => Ok(()),
    }
}

/// Checks that a signal has the `expected` length.
fn check_len(field: &'static str, expected: usize, got: usize) -> Result<(), CriterionError> {
    if got == expected {
        Ok(())
    } else {
        Err(CriterionError::Length {
            field,
            expected,
            got,
        })
    }
}

/// Sums that one pass over the samples accumulates.
struct Partial {
    /// `sum e^2` for LS; unused for IV (its cost is `|s|^2`, formed after the sum).
    sse: f64,
    /// LS: `J_F^T e` (N_phi); IV: `s = Z^T e` (L).
    vec: Vec<f64>,
    /// LS: lower triangle of `J_F^T J_F` (N_phi x N_phi); IV: `A = Z^T J_F` (L x N_phi).
    /// Empty when only the cost is asked for.
    mat: Mat<f64>,
}

impl Partial {
    /// Zero sums for `p` parameters and `l` instrument columns (0 for LS); the matrix only
    /// when the pass forms the Jacobian.
    fn zeros(p: usize, l: usize, jacobian: bool) -> Self {
        let rows = if l == 0 { p } else { l };
        Partial {
            sse: 0.0,
            vec: vec![0.0; if l == 0 && !jacobian { 0 } else { rows }],
            mat: if jacobian {
                Mat::zeros(rows, p)
            } else {
                Mat::zeros(0, 0)
            },
        }
    }

    /// Adds the sums of another block or experiment.
    fn add(&mut self, other: &Partial, jacobian: bool) {
        self.sse += other.sse;
        for (a, b) in self.vec.iter_mut().zip(&other.vec) {
            *a += b;
        }
        if jacobian {
            self.mat += &other.mat;
        }
    }

    /// Adds one chunk of LS: `sum e^2`, and with the chunk's Jacobian `jt` (N_phi x b) the
    /// lower triangle of `J_F^T J_F` (from the layer structure, [`Network::add_gram_batch`]:
    /// `gram` holds its diagonal blocks until the block of samples ends) and `J_F^T e`.
    fn add_ls(
        &mut self,
        e: &[f64],
        jt: Option<MatRef<'_, f64>>,
        net: &Network,
        ws: &BatchWorkspace,
        gram: &mut GramAccumulator,
    ) {
        self.sse += e.iter().map(|v| v * v).sum::<f64>();
        if let Some(j) = jt {
            add_layered_normal_equations(net, ws, gram, self.mat.as_mut(), &mut self.vec, j, e);
        }
    }

    /// Adds one chunk of IV: `s += Z^T e` and with the chunk's Jacobian `A += Z^T J_F`. `z`
    /// holds the first rows of Z (all `l` of them, or all but the constant one, which is
    /// then the row of `ones`).
    /// With `fft_rows = Some(count)` the first `count` rows of `A` (the lag rows) are left to
    /// the caller (see [`LagCorrelation`]); a constant row after them is added here.
    fn add_iv(
        &mut self,
        z: MatRef<'_, f64>,
        ones: &[f64],
        e: &[f64],
        jt: Option<MatRef<'_, f64>>,
        fft_rows: Option<usize>,
    ) {
        let rows = z.nrows();
        let constant = rows < self.vec.len();
        let ev = col(e);
        let ones = MatRef::from_row_major_slice(&ones[..e.len()], 1, e.len());
        let (s_lags, s_const) = self.vec.split_at_mut(rows);
        matmul(col_mut(s_lags), Accum::Add, z, ev, 1.0, Par::Seq);
        if constant {
            matmul(col_mut(s_const), Accum::Add, ones, ev, 1.0, Par::Seq);
        }
        let Some(j) = jt else { return };
        match fft_rows {
            None => {
                let (a_lags, a_const) = self.mat.as_mut().split_at_row_mut(rows);
                matmul(a_lags, Accum::Add, z, j.transpose(), 1.0, Par::Seq);
                if constant {
                    matmul(a_const, Accum::Add, ones, j.transpose(), 1.0, Par::Seq);
                }
            }
            Some(count) if count < self.mat.nrows() => {
                let a_const = self.mat.as_mut().subrows_mut(count, 1);
                matmul(a_const, Accum::Add, ones, j.transpose(), 1.0, Par::Seq);
            }
            Some(_) => {}
        }
    }
}

/// Buffers one block of a pass works in, kept between passes (one set per block, so the
/// size does not depend on N).
struct Scratch {
    ws: BatchWorkspace,
    zws: BatchWorkspace,
    /// Network outputs of a chunk.
    f: Vec<f64>,
    /// Residuals `u - F` of a chunk.
    e: Vec<f64>,
    /// Transposed Jacobian of a chunk, row-major: row m = dF/dphi_m over the samples.
    jt: Vec<f64>,
    /// LS's structured `J_F^T J_F` blocks and their pair products (empty for IV).
    gram: GramAccumulator,
    /// Instruments of a chunk, row-major (IV only).
    zt: Vec<f64>,
    /// `CHUNK` ones (IV only), the constant instrument.
    ones: Vec<f64>,
    /// Lag instruments by FFT: the block's accumulated spectra, the transforms' buffers and
    /// the chunk's window of the lagged signal.
    fft: Option<(Spectra, CorrelationScratch, Vec<f64>)>,
}

impl Scratch {
    /// Buffers for one chunk of `net` with `l` instrument columns (0 for LS).
    fn new(net: &Network, l: usize, fft: Option<&LagCorrelation>) -> Self {
        Scratch {
            fft: fft.map(|c| {
                let window = vec![0.0; CHUNK + c.lags() - 1];
                (c.spectra(net.n_params()), c.scratch(), window)
            }),
            ws: net.batch_workspace(CHUNK),
            zws: net.batch_workspace(CHUNK),
            f: vec![0.0; CHUNK],
            e: vec![0.0; CHUNK],
            jt: vec![0.0; net.n_params() * STRIDE],
            gram: if l == 0 {
                net.gram_accumulator(STRIDE)
            } else {
                GramAccumulator::default()
            },
            zt: vec![0.0; l * STRIDE],
            ones: if l > 0 { vec![1.0; CHUNK] } else { Vec::new() },
        }
    }
}

/// The experiments of a dataset of `n` samples as contiguous ranges of its concatenated
/// columns, from their lengths (`DatasetMeta::experiment_samples`; empty = one experiment).
pub fn experiment_ranges(n: usize, lengths: &[usize]) -> Vec<Range<usize>> {
    if lengths.is_empty() {
        return std::iter::once(0..n).collect();
    }
    let mut start = 0;
    lengths
        .iter()
        .map(|&len| {
            let r = start..start + len;
            start += len;
            r
        })
        .collect()
}

/// One criterion on one dataset: the closed-loop signals u (N) and y (m), the network
/// architecture, and the thread count used for a pass. A dataset of several experiments
/// sums over them: each experiment's first `lags` samples only feed its delay line, and no
/// delay line or lag instrument reaches into the experiment before.
pub struct Objective<'a> {
    net: &'a Network,
    u: &'a [f64],
    y: &'a [f64],
    criterion: Criterion,
    pool: Option<rayon::ThreadPool>,
    threads: usize,
    /// One per block of [`split`].
    scratch: Vec<Mutex<Scratch>>,
    /// The experiments' sample ranges (one range for a single experiment).
    experiments: Vec<Range<usize>>,
    /// Lower Cholesky factor `L` of `Z^T Z` (IV only): the residual is `L^{-1} Z^T e`
    /// (2SLS weighting, [`Objective::whitened`]).
    whiten: Option<Vec<f64>>,
    /// The transforms that form `Z^T J` of many reference lags by FFT.
    correlation: Option<LagCorrelation>,
}

impl<'a> Objective<'a> {
    /// Sets up a criterion on one experiment; `threads` >= 1 worker threads split each pass.
    pub fn new(
        net: &'a Network,
        u: &'a [f64],
        y: &'a [f64],
        criterion: Criterion,
        threads: usize,
    ) -> Result<Self, CriterionError> {
        Self::with_experiments(net, u, y, criterion, threads, &[])
    }

    /// Sets up a criterion on the concatenated experiments of `lengths` samples each
    /// (empty = one experiment of all samples).
    pub fn with_experiments(
        net: &'a Network,
        u: &'a [f64],
        y: &'a [f64],
        criterion: Criterion,
        threads: usize,
        lengths: &[usize],
    ) -> Result<Self, CriterionError> {
        if net.physics.is_some() {
            return Err(CriterionError::Physics);
        }
        let n = u.len();
        check_len("y", n, y.len())?;
        let experiments = check_experiments(n, lengths, net.lags)?;
        check_finite("u", u)?;
        check_finite("y", y)?;
        if let Criterion::Iv(ins) = &criterion {
            ins.check(n, net)?;
        }
        let threads = threads.max(1);
        let pool = if threads > 1 {
            rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .thread_name(|i| format!("ivnn-pass-{i}"))
                .build()
                .ok()
        } else {
            None
        };
        let l = criterion.instrument_count();
        let correlation = match &criterion {
            Criterion::Iv(Instruments {
                source: InstrumentSource::Lags { count, .. },
                ..
            }) if *count >= FFT_MIN_LAGS => Some(LagCorrelation::new(*count, CHUNK)),
            _ => None,
        };
        let blocks = experiments
            .iter()
            .map(|e| split(e.start + net.lags..e.end, threads).len())
            .max()
            .unwrap_or(1);
        let scratch = (0..blocks)
            .map(|_| Mutex::new(Scratch::new(net, l, correlation.as_ref())))
            .collect();
        Ok(Self {
            net,
            u,
            y,
            criterion,
            pool,
            threads,
            scratch,
            experiments,
            whiten: None,
            correlation,
        })
    }

    /// Forms `Z^T J` of lag instruments by the dense product even where the FFT path would
    /// be taken: for comparing the two (tests, `cargo bench --bench lm`).
    pub fn dense_instruments(mut self) -> Self {
        if self.correlation.take().is_some() {
            for s in &mut self.scratch {
                s.get_mut().unwrap_or_else(|p| p.into_inner()).fft = None;
            }
        }
        self
    }

    /// The samples the criterion sums over: 0-based `p .. N` of each experiment.
    pub fn samples(&self) -> impl Iterator<Item = usize> + '_ {
        let lags = self.net.lags;
        self.experiments
            .iter()
            .flat_map(move |e| e.start + lags..e.end)
    }

    /// The start of the experiment sample `k` belongs to.
    pub fn origin(&self, k: usize) -> usize {
        self.experiments
            .iter()
            .find(|e| e.contains(&k))
            .map_or(0, |e| e.start)
    }

    /// Length of the residual vector: N - p per experiment for LS, L for IV.
    pub fn residual_len(&self) -> usize {
        match &self.criterion {
            Criterion::Ls => self.samples().count(),
            Criterion::Iv(ins) => ins.len(),
        }
    }
}

/// The experiments' ranges, each long enough for the delay line (`lags + 1` samples).
fn check_experiments(
    n: usize,
    lengths: &[usize],
    lags: usize,
) -> Result<Vec<Range<usize>>, CriterionError> {
    if !lengths.is_empty() {
        check_len("experiment_samples", n, lengths.iter().sum())?;
    }
    let experiments = experiment_ranges(n, lengths);
    for e in &experiments {
        if e.len() <= lags {
            return Err(CriterionError::TooFewSamples { n: e.len(), lags });
        }
    }
    Ok(experiments)
}

impl LeastSquares for Objective<'_> {
    fn n_params(&self) -> usize {
        self.net.n_params()
    }

    fn cost(&self, params: &[f64]) -> f64 {
        let part = self.pass(params, false);
        match self.criterion {
            Criterion::Ls => part.sse,
            Criterion::Iv(_) => self.weighted(part.vec).iter().map(|s| s * s).sum(),
        }
    }

    fn linearize(&self, params: &[f64]) -> Linearization {
        let part = self.pass(params, true);
        let p = self.net.n_params();
        match self.criterion {
            Criterion::Ls => {
                // res = u - F: J = -J_F, so g = -J_F^T e and G = J_F^T J_F.
                let mut normal = part.mat;
                for j in 0..p {
                    for i in 0..j {
                        normal[(i, j)] = normal[(j, i)];
                    }
                }
                Linearization {
                    cost: part.sse,
                    gradient: part.vec.iter().map(|v| -v).collect(),
                    normal,
                }
            }
            Criterion::Iv(_) => {
                // res = s = W Z^T e, J = -A with A = W Z^T J_F: G = A^T A, g = -A^T s.
                let (svec, amat) = self.weighted_pair(part.vec, part.mat);
                let a = amat.as_ref();
                let s = MatRef::from_column_major_slice(&svec, svec.len(), 1);
                let mut normal = Mat::<f64>::zeros(p, p);
                matmul(
                    normal.as_mut(),
                    Accum::Replace,
                    a.transpose(),
                    a,
                    1.0,
                    Par::Seq,
                );
                let mut g = Mat::<f64>::zeros(p, 1);
                matmul(g.as_mut(), Accum::Replace, a.transpose(), s, -1.0, Par::Seq);
                Linearization {
                    cost: svec.iter().map(|v| v * v).sum(),
                    gradient: (0..p).map(|i| g[(i, 0)]).collect(),
                    normal,
                }
            }
        }
    }
}

impl Objective<'_> {
    /// The IV criterion with the 2SLS weighting `W = L^{-1}`, `L L^T = Z^T Z`: the cost
    /// becomes `s^T (Z^T Z)^{-1} s` and the Gauss–Newton matrix `J^T P_Z J`, as well
    /// conditioned as LS when Z spans J (instead of `(J^T J)^2` for `Z ~ J` unweighted).
    /// A no-op for LS.
    pub fn whitened(mut self) -> Self {
        if let Criterion::Iv(ins) = &self.criterion {
            let l = ins.len();
            let mut gram = Mat::<f64>::zeros(l, l);
            let mut scratch = Scratch::new(self.net, l, None);
            let mut dummy = vec![0.0; l];
            for e in &self.experiments {
                let mut start = e.start + self.net.lags;
                while start < e.end {
                    let end = (start + CHUNK).min(e.end);
                    let b = end - start;
                    ins.fill_rows(
                        self.net,
                        start..end,
                        e.start,
                        &mut scratch.zt,
                        STRIDE,
                        &mut scratch.zws,
                    );
                    let z = MatRef::from_row_major_slice_with_stride(
                        &scratch.zt[..(l - 1) * STRIDE + b],
                        l,
                        b,
                        STRIDE,
                    );
                    add_normal_equations(gram.as_mut(), &mut dummy, z, &scratch.e[..b]);
                    start = end;
                }
            }
            // The lower triangle holds Z^T Z; read it symmetrically.
            let dense: Vec<f64> = (0..l * l)
                .map(|i| {
                    let (r, c) = (i / l, i % l);
                    gram[(r.max(c), r.min(c))]
                })
                .collect();
            self.whiten = Some(cholesky(&dense, l, 1e-12));
        }
        self
    }

    /// `W s` (the identity without whitening).
    fn weighted(&self, mut s: Vec<f64>) -> Vec<f64> {
        if let Some(lf) = &self.whiten {
            let l = s.len();
            forward_subst(lf, &mut s, l);
        }
        s
    }

    /// `(W s, W A)`.
    fn weighted_pair(&self, s: Vec<f64>, mut a: Mat<f64>) -> (Vec<f64>, Mat<f64>) {
        if let Some(lf) = &self.whiten {
            let l = s.len();
            let mut col = vec![0.0; l];
            for c in 0..a.ncols() {
                for (r, v) in col.iter_mut().enumerate() {
                    *v = a[(r, c)];
                }
                forward_subst(lf, &mut col, l);
                for (r, v) in col.iter().enumerate() {
                    a[(r, c)] = *v;
                }
            }
        }
        (self.weighted(s), a)
    }

    /// The sums of a pass over every experiment, added in experiment order.
    fn pass(&self, params: &[f64], jacobian: bool) -> Partial {
        let lags = self.net.lags;
        let mut total: Option<Partial> = None;
        for e in &self.experiments {
            let part = self.pass_range(e.start + lags..e.end, e.start, params, jacobian);
            match total.as_mut() {
                None => total = Some(part),
                Some(t) => t.add(&part, jacobian),
            }
        }
        total.expect("at least one experiment")
    }

    /// The sums over the samples `range` of the experiment starting at `origin`.
    fn pass_range(
        &self,
        range: Range<usize>,
        origin: usize,
        params: &[f64],
        jacobian: bool,
    ) -> Partial {
        let blocks = split(range, self.threads);
        let parts: Vec<Partial> = match &self.pool {
            Some(pool) => pool.install(|| {
                use rayon::prelude::*;
                blocks
                    .par_iter()
                    .enumerate()
                    .map(|(i, b)| self.block(i, params, b.clone(), origin, jacobian))
                    .collect()
            }),
            None => blocks
                .iter()
                .enumerate()
                .map(|(i, b)| self.block(i, params, b.clone(), origin, jacobian))
                .collect(),
        };
        let mut iter = parts.into_iter();
        let mut total = iter.next().expect("at least one block");
        for part in iter {
            total.add(&part, jacobian);
        }
        total
    }

    /// The sums of one block of samples (`index` into the scratch buffers), chunk by chunk.
    fn block(
        &self,
        index: usize,
        params: &[f64],
        range: Range<usize>,
        origin: usize,
        jacobian: bool,
    ) -> Partial {
        let net = self.net;
        let p = net.n_params();
        let mut guard = self.scratch[index]
            .lock()
            .unwrap_or_else(|poisoned| poisoned.into_inner());
        let Scratch {
            ws,
            zws,
            f,
            e,
            jt,
            gram,
            zt,
            ones,
            fft,
        } = &mut *guard;
        let mut fft = fft.as_mut().filter(|_| jacobian);
        let mut part = Partial::zeros(p, self.criterion.instrument_count(), jacobian);
        let mut start = range.start;
        while start < range.end {
            let end = (start + CHUNK).min(range.end);
            let b = end - start;
            net.forward_batch(params, self.y, start..end, ws, f);
            for ((e, f), u) in e.iter_mut().zip(&f[..b]).zip(&self.u[start..end]) {
                *e = u - f;
            }
            if jacobian {
                net.jacobian_batch(params, ws, jt, STRIDE);
            }
            let j = jacobian.then(|| {
                MatRef::from_row_major_slice_with_stride(&jt[..(p - 1) * STRIDE + b], p, b, STRIDE)
            });
            match &self.criterion {
                Criterion::Ls => part.add_ls(&e[..b], j, net, ws, gram),
                Criterion::Iv(ins) => {
                    if let (Some((spectra, cws, window)), Some(c), Some(j)) =
                        (fft.as_deref_mut(), &self.correlation, j)
                    {
                        ins.lag_window(start..end, origin, window);
                        c.add(spectra, &window[..b + c.lags() - 1], j, cws);
                    }
                    let z = ins.chunk_rows(net, start..end, origin, zt, zws);
                    part.add_iv(
                        z,
                        ones,
                        &e[..b],
                        j,
                        fft.is_some()
                            .then_some(ins.len() - usize::from(ins.constant)),
                    );
                }
            }
            start = end;
        }
        if jacobian && matches!(self.criterion, Criterion::Ls) {
            net.finish_gram(gram, part.mat.as_mut());
        }
        if let (Some((spectra, cws, _)), Some(c)) = (fft, &self.correlation) {
            let mut lags = Mat::<f64>::zeros(c.lags(), p);
            c.finish(spectra, lags.as_mut(), cws);
            spectra.clear();
            let mut top = part.mat.as_mut().subrows_mut(0, c.lags());
            top += &lags;
        }
        part
    }
}

/// Splits a range into `parts` contiguous blocks of nearly equal length (at least one).
fn split(range: Range<usize>, parts: usize) -> Vec<Range<usize>> {
    let n = range.len();
    let parts = parts.clamp(1, n.max(1));
    (0..parts)
        .map(|i| range.start + i * n / parts..range.start + (i + 1) * n / parts)
        .collect()
}

#[cfg(test)]
mod tests;
