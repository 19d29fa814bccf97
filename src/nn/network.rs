//! The feedforward network `F_phi` of the paper's eq. (6)–(7) (docs/mathematics.md#network): a delay line of `p`
//! lags, a fixed input transform `T`, tanh hidden layers and a linear output neuron, with
//! its analytic parameter Jacobian by backpropagation.

use rand::SeedableRng;
use rand_chacha::ChaCha20Rng;
use rand_distr::{Distribution, Uniform};
use serde::{Deserialize, Serialize};

use super::basis::Physics;
use super::error::ModelError;

/// Element-wise activation of a layer.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Activation {
    /// Hyperbolic tangent, the paper's hidden-layer choice.
    Tanh,
    /// Identity, for the output neuron.
    Linear,
}

impl Activation {
    #[inline]
    fn apply(self, z: f64) -> f64 {
        match self {
            Activation::Tanh => tanh(z),
            Activation::Linear => z,
        }
    }

    /// Derivative expressed through the activation's output `a`.
    #[inline]
    fn slope_from_output(self, a: f64) -> f64 {
        match self {
            Activation::Tanh => 1.0 - a * a,
            Activation::Linear => 1.0,
        }
    }
}

/// Shape of one dense layer: `n_out x n_in` weights, `n_out` biases, where its parameters
/// start in the flat vector.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct LayerShape {
    /// Inputs to the layer.
    pub n_in: usize,
    /// Neurons in the layer.
    pub n_out: usize,
    /// Activation applied to `W h + b`.
    pub activation: Activation,
    /// Offset of `W[0][0]` in the parameter vector; the bias follows the weights.
    pub offset: usize,
}

impl LayerShape {
    /// Number of parameters (weights and biases); saturates, so that a requested
    /// architecture too large to count is refused by the [`MAX_PARAMS`] check instead of
    /// overflowing.
    pub fn n_params(&self) -> usize {
        self.n_out.saturating_mul(self.n_in.saturating_add(1))
    }
}

/// The fixed input transform applied to the delay line.
#[derive(Debug, Clone, PartialEq)]
pub enum InputTransform {
    /// Backward-difference basis `[x, dx, d2x, ...]`: row i is the i-th backward difference
    /// divided by `ts^i` (the paper's `T` for p = 2).
    Derivative,
    /// A given `(p+1) x (p+1)` matrix, row-major.
    Matrix(Vec<Vec<f64>>),
}

/// The derivative-basis matrix for `lags` lags at sample time `ts` (s), row-major.
pub fn derivative_basis(lags: usize, ts: f64) -> Vec<Vec<f64>> {
    let n = lags + 1;
    (0..n)
        .map(|i| {
            let scale = ts.powi(i as i32);
            let mut binom = 1.0;
            (0..n)
                .map(|j| {
                    if j > i {
                        return 0.0;
                    }
                    let c = if j % 2 == 0 { binom } else { -binom } / scale;
                    binom = binom * (i - j) as f64 / (j + 1) as f64;
                    c
                })
                .collect()
        })
        .collect()
}

/// The `(p+1) x (p+1)` input transform of `lags` = p lags, checked, flattened row-major.
fn flat_transform(lags: usize, rows: &[Vec<f64>]) -> Result<Vec<f64>, ModelError> {
    let n = lags + 1;
    if rows.len() != n {
        return Err(ModelError::new(
            "/input_transform",
            format!("must have lags + 1 = {n} rows, has {}", rows.len()),
        ));
    }
    let mut t = Vec::with_capacity(n * n);
    for (i, row) in rows.iter().enumerate() {
        if row.len() != n {
            return Err(ModelError::new(
                format!("/input_transform/{i}"),
                format!("must have {n} entries, has {}", row.len()),
            ));
        }
        if let Some(j) = row.iter().position(|v| !v.is_finite()) {
            return Err(ModelError::new(
                format!("/input_transform/{i}/{j}"),
                "must be finite",
            ));
        }
        t.extend_from_slice(row);
    }
    Ok(t)
}

/// The layer shapes for `n_in` inputs, `hidden` tanh layers and one linear output, with
/// the number of parameters (at most [`MAX_PARAMS`]).
fn layer_shapes(n_in: usize, hidden: &[usize]) -> Result<(Vec<LayerShape>, usize), ModelError> {
    let mut sizes = vec![n_in];
    for (i, &h) in hidden.iter().enumerate() {
        if h == 0 {
            return Err(ModelError::new(
                format!("/hidden/{i}"),
                "a layer needs at least one neuron",
            ));
        }
        sizes.push(h);
    }
    sizes.push(1);
    let mut layers = Vec::new();
    let mut offset = 0usize;
    for w in sizes.windows(2) {
        let activation = if layers.len() + 2 == sizes.len() {
            Activation::Linear
        } else {
            Activation::Tanh
        };
        let shape = LayerShape {
            n_in: w[0],
            n_out: w[1],
            activation,
            offset,
        };
        offset = offset.saturating_add(shape.n_params());
        layers.push(shape);
    }
    if offset > MAX_PARAMS {
        // A count that saturated is no number to quote back.
        let count = if offset == usize::MAX {
            "too many".to_string()
        } else {
            offset.to_string()
        };
        return Err(ModelError::new(
            "/hidden",
            format!("network has {count} parameters, at most {MAX_PARAMS} allowed"),
        ));
    }
    Ok((layers, offset))
}

/// Largest network accepted, in parameters; keeps a request from asking for gigabytes.
pub const MAX_PARAMS: usize = 100_000;

/// A feedforward network with its parameters. Input: delay line
/// `[x(k), x(k-1), ..., x(k-p)]` of a position signal (m); output: force (N).
#[derive(Debug, Clone, PartialEq)]
pub struct Network {
    /// Sample time the transform was built for, s.
    pub ts: f64,
    /// Number of lags p of the delay line.
    pub lags: usize,
    /// `(p+1) x (p+1)` input transform, row-major.
    pub transform: Vec<f64>,
    /// Layer shapes, input to output; the last has one linear neuron.
    pub layers: Vec<LayerShape>,
    /// Parameter vector phi: layer by layer, weights row-major, then the bias.
    pub params: Vec<f64>,
    /// The physical part `theta^T b(x)` added to the network's output, when the model is
    /// physics-guided (docs/mathematics.md); `None` keeps the plain network.
    pub physics: Option<Physics>,
    /// Input delay d, samples: the force to apply at k is explained by the position up
    /// to k + d (a log's computation, hold and drive latency; issue 23). 0 for the paper's
    /// loop; the training aligns the data by it (`pipeline::data::aligned`), and
    /// [`Network::feedforward`] reads the reference d samples ahead.
    pub delay: usize,
}

/// Largest input delay a job or a model document may carry, samples.
pub const MAX_DELAY: usize = 100;

/// Scratch space for one forward/backward pass, reused across samples.
#[derive(Debug, Clone)]
pub struct Workspace {
    /// Activations per layer, index 0 = transformed input.
    acts: Vec<Vec<f64>>,
    /// Backpropagated sensitivities per layer.
    deltas: Vec<Vec<f64>>,
}

impl Network {
    /// A network with zero parameters of the given architecture: `hidden` tanh layers
    /// sizes, one linear output.
    pub fn new(
        ts: f64,
        lags: usize,
        transform: &InputTransform,
        hidden: &[usize],
    ) -> Result<Self, ModelError> {
        let rows = match transform {
            InputTransform::Derivative => None,
            InputTransform::Matrix(m) => Some(m.as_slice()),
        };
        Self::from_architecture(ts, lags, rows, hidden)
    }

    /// A network with zero parameters as a job or a model document describes it: sample
    /// time `ts` (s), `lags` p, the rows of the input transform (`(p+1) x (p+1)`, row-major;
    /// the derivative basis when `None`) and the hidden layer sizes. Errors are JSON
    /// pointers into a model document (`/ts`, `/lags`, `/input_transform/...`, `/hidden/...`).
    pub fn from_architecture(
        ts: f64,
        lags: usize,
        input_transform: Option<&[Vec<f64>]>,
        hidden: &[usize],
    ) -> Result<Self, ModelError> {
        if !(ts.is_finite() && ts > 0.0) {
            return Err(ModelError::new("/ts", "must be positive and finite (s)"));
        }
        if lags > 64 {
            return Err(ModelError::new("/lags", "at most 64 lags"));
        }
        let transform = match input_transform {
            Some(rows) => flat_transform(lags, rows)?,
            None => flat_transform(lags, &derivative_basis(lags, ts))?,
        };
        let (layers, n_params) = layer_shapes(lags + 1, hidden)?;
        Ok(Self {
            ts,
            lags,
            transform,
            layers,
            params: vec![0.0; n_params],
            physics: None,
            delay: 0,
        })
    }

    /// Number of parameters N_phi (161 for the paper's network).
    pub fn n_params(&self) -> usize {
        self.params.len()
    }

    /// Glorot-uniform weights (limit `sqrt(6/(n_in+n_out))`), zero biases, from a ChaCha20
    /// stream seeded with `seed`: the same seed gives the same network everywhere.
    pub fn randomize(&mut self, seed: u64) {
        let mut rng = ChaCha20Rng::seed_from_u64(seed);
        for layer in &self.layers {
            let lim = (6.0 / (layer.n_in + layer.n_out) as f64).sqrt();
            let dist = Uniform::new_inclusive(-lim, lim).expect("finite positive limit");
            let nw = layer.n_in * layer.n_out;
            for w in &mut self.params[layer.offset..layer.offset + nw] {
                *w = dist.sample(&mut rng);
            }
            for b in &mut self.params[layer.offset + nw..layer.offset + layer.n_params()] {
                *b = 0.0;
            }
        }
    }

    /// Scratch buffers sized for this architecture.
    pub fn workspace(&self) -> Workspace {
        let mut acts = vec![vec![0.0; self.lags + 1]];
        let mut deltas = vec![vec![0.0; self.lags + 1]];
        for l in &self.layers {
            acts.push(vec![0.0; l.n_out]);
            deltas.push(vec![0.0; l.n_out]);
        }
        Workspace { acts, deltas }
    }

    /// Index of a first-layer weight `W0(i, j)` (0-based row = neuron, column = input) in
    /// the parameter vector. The paper's Fig. 5 tracks W0(3,1) (1-based) = `w0_index(2, 0)`.
    pub fn w0_index(&self, i: usize, j: usize) -> usize {
        self.layers[0].offset + i * self.layers[0].n_in + j
    }

    /// The paper's Fig. 5 coefficient W0(3,1) (1-based: from the first input to the third
    /// neuron of the first layer), when that layer has at least three neurons. A job's
    /// metrics and the study's rows report it as `w0_31`.
    pub fn w0_31(&self) -> Option<f64> {
        (self.layers[0].n_out >= 3).then(|| self.params[self.w0_index(2, 0)])
    }

    /// Forward pass on one delay line `window = [x(k), x(k-1), ..., x(k-p)]` (m) with the
    /// given parameters; leaves the activations in `ws` for [`Network::backprop`].
    #[inline]
    pub fn forward_with(&self, params: &[f64], window: &[f64], ws: &mut Workspace) -> f64 {
        let n = self.lags + 1;
        {
            let a0 = &mut ws.acts[0];
            for (i, a) in a0.iter_mut().enumerate() {
                let row = &self.transform[i * n..(i + 1) * n];
                *a = row.iter().zip(window).map(|(t, x)| t * x).sum();
            }
        }
        for (l, layer) in self.layers.iter().enumerate() {
            let (prev, next) = ws.acts.split_at_mut(l + 1);
            let input = &prev[l];
            let out = &mut next[0];
            let w = &params[layer.offset..layer.offset + layer.n_in * layer.n_out];
            let b =
                &params[layer.offset + layer.n_in * layer.n_out..layer.offset + layer.n_params()];
            for i in 0..layer.n_out {
                let row = &w[i * layer.n_in..(i + 1) * layer.n_in];
                let z = b[i] + dot(row, input);
                out[i] = layer.activation.apply(z);
            }
        }
        ws.acts[self.layers.len()][0]
    }

    /// Writes dF/dphi at the sample last passed to [`Network::forward_with`] into `grad`
    /// (length N_phi, same order as the parameters).
    #[inline]
    pub fn backprop(&self, params: &[f64], ws: &mut Workspace, grad: &mut [f64]) {
        let nl = self.layers.len();
        {
            let last = &self.layers[nl - 1];
            for (d, &a) in ws.deltas[nl].iter_mut().zip(&ws.acts[nl]) {
                *d = last.activation.slope_from_output(a);
            }
        }
        for l in (0..nl).rev() {
            let layer = &self.layers[l];
            let nw = layer.n_in * layer.n_out;
            let (dprev, dnext) = ws.deltas.split_at_mut(l + 1);
            let delta = &dnext[0];
            let input = &ws.acts[l];
            let g = &mut grad[layer.offset..layer.offset + layer.n_params()];
            let (gw, gb) = g.split_at_mut(nw);
            for i in 0..layer.n_out {
                let di = delta[i];
                let row = &mut gw[i * layer.n_in..(i + 1) * layer.n_in];
                for (r, &x) in row.iter_mut().zip(input) {
                    *r = di * x;
                }
                gb[i] = di;
            }
            if l > 0 {
                let below = &self.layers[l - 1];
                let w = &params[layer.offset..layer.offset + nw];
                let dp = &mut dprev[l];
                dp.iter_mut().for_each(|v| *v = 0.0);
                for i in 0..layer.n_out {
                    let di = delta[i];
                    let row = &w[i * layer.n_in..(i + 1) * layer.n_in];
                    for (d, &wij) in dp.iter_mut().zip(row) {
                        *d += wij * di;
                    }
                }
                for (d, &a) in dp.iter_mut().zip(&ws.acts[l]) {
                    *d *= below.activation.slope_from_output(a);
                }
            }
        }
    }

    /// The whole feedforward at one delay line: the network with its own parameters plus
    /// the physical part when there is one, N.
    #[inline]
    pub fn output_at(&self, window: &[f64], ws: &mut Workspace) -> f64 {
        let nn = self.forward_with(&self.params, window, ws);
        match &self.physics {
            Some(ph) => nn + ph.apply(window, self.ts),
            None => nn,
        }
    }

    /// Number of trained parameters: the network's plus the physical part's weights.
    pub fn n_trainable(&self) -> usize {
        self.params.len() + self.physics.as_ref().map_or(0, |p| p.len())
    }

    /// F(x(k)) for each k in `range` (0-based sample indices, each `>= lags`) of `signal`,
    /// written to `out` in order.
    pub fn outputs_into(
        &self,
        params: &[f64],
        signal: &[f64],
        range: std::ops::Range<usize>,
        ws: &mut Workspace,
        out: &mut [f64],
    ) {
        let mut window = vec![0.0; self.lags + 1];
        for (o, k) in out.iter_mut().zip(range) {
            fill_window(signal, k, &mut window);
            *o = self.forward_with(params, &window, ws);
        }
    }

    /// The feedforward the network gives on a whole signal, of the signal's length: values
    /// before the start are padded with the first sample (how a reference is evaluated).
    pub fn evaluate(&self, signal: &[f64]) -> Vec<f64> {
        if signal.is_empty() {
            return Vec::new();
        }
        let p = self.lags;
        let mut padded = vec![signal[0]; p];
        padded.extend_from_slice(signal);
        let mut out = vec![0.0; signal.len()];
        let mut ws = self.workspace();
        self.outputs_into(&self.params, &padded, p..padded.len(), &mut ws, &mut out);
        if let Some(ph) = &self.physics {
            let mut window = vec![0.0; p + 1];
            for (o, k) in out.iter_mut().zip(p..padded.len()) {
                fill_window(&padded, k, &mut window);
                *o += ph.apply(&window, self.ts);
            }
        }
        out
    }

    /// The force to apply at each sample k of a reference `r` (N), read from r up to
    /// k + delay: `f[k] = evaluate(r)[k + delay]`, so `r.len() - delay` values (none when
    /// the reference is not longer than the delay). With delay 0, [`Network::evaluate`].
    pub fn feedforward(&self, r: &[f64]) -> Vec<f64> {
        let mut f = self.evaluate(r);
        f.drain(..self.delay.min(f.len()));
        f
    }

    /// [`Network::feedforward`] over the whole reference, as a loop applies it: the last
    /// `delay` samples, whose reference lies beyond its end, hold the last value (the
    /// force that holds the final position, offset and friction included, rather than a
    /// jump to 0).
    pub fn feedforward_held(&self, r: &[f64]) -> Vec<f64> {
        let mut f = self.feedforward(r);
        let last = f
            .last()
            .copied()
            .or_else(|| self.evaluate(r).last().copied());
        if let Some(v) = last {
            f.resize(r.len(), v);
        }
        f
    }
}

/// The constants of [`tanh`] and its `exp` (Cephes' rational form below 0.625, fdlibm's
/// Cody–Waite split of ln 2, the Taylor coefficients of `e^r`), in one place: the exported
/// C and Python feedforwards (the `export` module) print them, so that their hidden layers
/// compute the service's values bit for bit.
#[allow(clippy::excessive_precision)] // Cephes' and fdlibm's coefficients, as published.
pub mod tanh_constants {
    /// Numerator of Cephes' `tanh` rational form in `x^2`.
    pub const P: [f64; 3] = [
        -9.643_991_794_250_522_386_28e-1,
        -9.928_772_310_019_185_865_64e1,
        -1.614_687_684_417_084_479_52e3,
    ];
    /// Denominator (monic) of Cephes' `tanh` rational form in `x^2`.
    pub const Q: [f64; 3] = [
        1.128_116_784_916_329_314_02e2,
        2.235_488_390_601_004_485_83e3,
        4.844_063_053_251_254_860_48e3,
    ];
    /// High part of ln 2 (its low mantissa bits zero, so `k * LN2_HI` is exact).
    pub const LN2_HI: f64 = 6.931_471_803_691_238_164_9e-1;
    /// ln 2 - `LN2_HI`.
    pub const LN2_LO: f64 = 1.908_214_929_270_587_7e-10;
    /// `1/12!, 1/11!, ..., 1/2!, 1, 1`: Horner's coefficients of the Taylor polynomial.
    pub const TAYLOR: [f64; 13] = [
        1.0 / 479_001_600.0,
        1.0 / 39_916_800.0,
        1.0 / 3_628_800.0,
        1.0 / 362_880.0,
        1.0 / 40_320.0,
        1.0 / 5_040.0,
        1.0 / 720.0,
        1.0 / 120.0,
        1.0 / 24.0,
        1.0 / 6.0,
        0.5,
        1.0,
        1.0,
    ];
}

/// Hyperbolic tangent to within a few ulps of libm's, several times faster in the hot loop
/// (libm's `tanh` and `exp` dominated training time). Cephes' rational form
/// `x + x^3 P(x^2)/Q(x^2)` for |x| < 0.625, `1 - 2/(e^{2|x|} + 1)` above, with an inlined
/// `exp`.
#[inline]
#[allow(clippy::excessive_precision)] // Cephes' coefficients, as published.
pub fn tanh(x: f64) -> f64 {
    let ax = x.abs();
    if ax < 0.625 {
        use tanh_constants::{P, Q};
        let s = x * x;
        let p = (P[0] * s + P[1]) * s + P[2];
        let q = ((s + Q[0]) * s + Q[1]) * s + Q[2];
        x + x * s * (p / q)
    } else if ax > 22.0 {
        x.signum()
    } else {
        let e = exp_small(2.0 * ax);
        (1.0 - 2.0 / (e + 1.0)).copysign(x)
    }
}

/// `e^x` for `0 <= x <= 44`: `x = k ln2 + r` with |r| <= ln2/2 (Cody–Waite split of ln2),
/// a degree-12 Taylor polynomial for `e^r` (truncation below 2e-16 relative), and `2^k`
/// put into the exponent bits.
#[inline]
#[allow(clippy::excessive_precision)] // fdlibm's ln2 split, as published.
fn exp_small(x: f64) -> f64 {
    use tanh_constants::{LN2_HI, LN2_LO, TAYLOR};
    // x >= 0, so truncating x log2(e) + 1/2 rounds to nearest without a libm call.
    let k = (x * std::f64::consts::LOG2_E + 0.5) as i64 as f64;
    let r = (x - k * LN2_HI) - k * LN2_LO;
    // Horner on 1 + r + r^2/2! + ... + r^12/12!.
    let mut p = TAYLOR[0];
    for &c in &TAYLOR[1..] {
        p = p * r + c;
    }
    let scale = f64::from_bits(((k as i64 + 1023) as u64) << 52);
    p * scale
}

/// [`tanh`] without branches, bit for bit the same: both branches are computed and one is
/// selected, so a loop over many values vectorizes. The two branches' divisions share one
/// division of selected operands.
#[inline(always)]
pub(crate) fn tanh_select(x: f64) -> f64 {
    tanh_select_with::<true, true>(x)
}

/// [`tanh_select`] restricted to some of [`tanh`]'s branches, for a group of values known
/// to need only those: `RATIONAL` for |x| < 0.625, `EXP` for 0.625 <= |x| <= 22 (and
/// NaN); |x| > 22 is always handled. With both, any x. On the values it is meant for, bit
/// for bit [`tanh`].
#[inline(always)]
#[allow(clippy::excessive_precision)] // Cephes' coefficients, as published.
pub(crate) fn tanh_select_with<const RATIONAL: bool, const EXP: bool>(x: f64) -> f64 {
    use tanh_constants::{P, Q};
    let ax = x.abs();
    let small = ax < 0.625;
    let saturated = ax > 22.0;
    let rational = |s: f64| {
        let p = (P[0] * s + P[1]) * s + P[2];
        let q = ((s + Q[0]) * s + Q[1]) * s + Q[2];
        (p, q)
    };
    // Lanes past 22 do not use the exp branch; clamping keeps them in exp_small's range.
    let exp = || exp_small_select(2.0 * if saturated { 22.0 } else { ax });
    let s = x * x;
    let sat = 1.0f64.copysign(x);
    match (RATIONAL, EXP) {
        (true, true) => {
            let (p, q) = rational(s);
            let e = exp();
            // Blended through the bits: as a `select`, LLVM would split the division in two.
            let mask = 0u64.wrapping_sub(u64::from(small));
            let blend =
                |a: f64, b: f64| f64::from_bits((a.to_bits() & mask) | (b.to_bits() & !mask));
            let ratio = blend(p, 2.0) / blend(q, e + 1.0);
            if small {
                x + x * s * ratio
            } else if saturated {
                sat
            } else {
                (1.0 - ratio).copysign(x)
            }
        }
        (true, false) => {
            let (p, q) = rational(s);
            if small { x + x * s * (p / q) } else { sat }
        }
        _ => {
            let e = exp();
            if saturated {
                sat
            } else {
                (1.0 - 2.0 / (e + 1.0)).copysign(x)
            }
        }
    }
}

/// [`exp_small`] with operations that vectorize: `floor` for the truncation (the same for
/// the non-negative argument) and `2^k` from the bits of `k + 2^52 + 1023`.
#[inline(always)]
#[allow(clippy::excessive_precision)] // fdlibm's ln2 split, as published.
fn exp_small_select(x: f64) -> f64 {
    use tanh_constants::{LN2_HI, LN2_LO, TAYLOR};
    // 2^52 + 1023: adding an integer k in 0..=64 leaves k + 1023 in the low mantissa bits.
    const BIAS: f64 = 4_503_599_627_371_519.0;
    let k = (x * std::f64::consts::LOG2_E + 0.5).floor();
    let r = (x - k * LN2_HI) - k * LN2_LO;
    let mut p = TAYLOR[0];
    for &c in &TAYLOR[1..] {
        p = p * r + c;
    }
    let scale = f64::from_bits((k + BIAS).to_bits() << 52);
    p * scale
}

/// Fills `window = [x(k), x(k-1), ..., x(k-p)]`.
#[inline]
pub fn fill_window(signal: &[f64], k: usize, window: &mut [f64]) {
    for (j, w) in window.iter_mut().enumerate() {
        *w = signal[k - j];
    }
}

#[inline]
fn dot(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Layer sizes whose product overflows usize are a field error, not a panic (found by
    /// the fuzzer through `POST /v1/studies`).
    #[test]
    fn an_architecture_too_large_to_count_is_refused() {
        let hidden = [7_798_449_812_216_901, 143_504, 75_624_887, 1307];
        let err = Network::from_architecture(1e-3, 2, None, &hidden).unwrap_err();
        assert_eq!(err.path, "/hidden");
        assert!(
            err.reason.contains("too many parameters, at most 100000"),
            "{}",
            err.reason
        );
        let err = Network::from_architecture(1e-3, 2, None, &[400, 400]).unwrap_err();
        assert!(
            err.reason.contains("has 162401 parameters"),
            "{}",
            err.reason
        );
    }

    fn paper_net(seed: u64) -> Network {
        let mut net = Network::new(1e-3, 2, &InputTransform::Derivative, &[10, 10]).unwrap();
        net.randomize(seed);
        net
    }

    #[test]
    fn fast_exp_matches_libm() {
        let mut worst = 0.0f64;
        for i in 0..=440_000 {
            let x = i as f64 * 1e-4;
            let (a, b) = (exp_small(x), x.exp());
            worst = worst.max(((a - b) / b).abs());
        }
        assert!(worst < 4.0 * f64::EPSILON, "worst relative error {worst:e}");
    }

    #[test]
    fn fast_tanh_matches_libm() {
        let mut worst = 0.0f64;
        for i in -300_000..=300_000 {
            let x = i as f64 * 1e-4;
            let (a, b) = (tanh(x), x.tanh());
            let rel = if b == 0.0 {
                a.abs()
            } else {
                ((a - b) / b).abs()
            };
            worst = worst.max(rel);
        }
        assert!(worst < 4.0 * f64::EPSILON, "worst relative error {worst:e}");
        assert_eq!(tanh(0.0), 0.0);
        assert_eq!(tanh(40.0), 1.0);
        assert_eq!(tanh(-40.0), -1.0);
    }

    #[test]
    fn branch_free_tanh_is_bitwise_the_same() {
        let special = [
            0.0,
            -0.0,
            0.625,
            -0.625,
            0.624_999_999_999_999_9,
            22.0,
            -22.0,
            22.000_000_000_000_004,
            1e300,
            -1e300,
            f64::INFINITY,
            f64::NEG_INFINITY,
            f64::MIN_POSITIVE,
            1e-310,
        ];
        let grid = (-300_000..=300_000).map(|i| i as f64 * 1e-4 + 1.3e-9);
        for x in special.into_iter().chain(grid) {
            assert_eq!(tanh_select(x).to_bits(), tanh(x).to_bits(), "x = {x:e}");
        }
        assert!(tanh_select(f64::NAN).is_nan());
        assert!(tanh_select_with::<false, true>(f64::NAN).is_nan());
        let grid = (-300_000..=300_000).map(|i| i as f64 * 1e-4 + 1.3e-9);
        for x in special.into_iter().chain(grid) {
            let t = tanh(x).to_bits();
            if !(x.abs() >= 0.625 && x.abs() <= 22.0) {
                assert_eq!(tanh_select_with::<true, false>(x).to_bits(), t, "x = {x:e}");
            }
            if x.abs() >= 0.625 {
                assert_eq!(tanh_select_with::<false, true>(x).to_bits(), t, "x = {x:e}");
            }
        }
        for i in 0..=440_000 {
            let x = i as f64 * 1e-4;
            assert_eq!(
                exp_small_select(x).to_bits(),
                exp_small(x).to_bits(),
                "x = {x}"
            );
        }
    }

    #[test]
    fn paper_network_has_161_parameters() {
        assert_eq!(paper_net(1).n_params(), 161);
    }

    #[test]
    fn derivative_basis_is_the_papers_t() {
        let t = derivative_basis(2, 1e-3);
        let expect = [[1.0, 0.0, 0.0], [1e3, -1e3, 0.0], [1e6, -2e6, 1e6]];
        for i in 0..3 {
            for j in 0..3 {
                assert!((t[i][j] - expect[i][j]).abs() <= 1e-9 * expect[i][j].abs().max(1.0));
            }
        }
        // Third order: binomial row [1, -3, 3, -1] / ts^3.
        let t3 = derivative_basis(3, 0.5);
        assert_eq!(t3[3], vec![8.0, -24.0, 24.0, -8.0]);
    }

    #[test]
    fn jacobian_matches_central_differences() {
        let mut net = paper_net(7);
        // Non-zero biases so every parameter path is exercised.
        for (i, p) in net.params.iter_mut().enumerate() {
            *p += 0.01 * ((i as f64) * 0.37).sin();
        }
        let mut ws = net.workspace();
        let mut grad = vec![0.0; net.n_params()];
        for window in [
            [0.1, 0.0999, 0.0997],
            [-0.05, -0.0502, -0.0501],
            [0.0, 0.0, 0.0],
        ] {
            net.forward_with(&net.params, &window, &mut ws);
            net.backprop(&net.params, &mut ws, &mut grad);
            for i in 0..net.n_params() {
                let h = 1e-6 * (1.0 + net.params[i].abs());
                let mut pp = net.params.clone();
                pp[i] += h;
                let fp = net.forward_with(&pp, &window, &mut ws);
                pp[i] -= 2.0 * h;
                let fm = net.forward_with(&pp, &window, &mut ws);
                let fd = (fp - fm) / (2.0 * h);
                let scale = grad[i].abs().max(1e-3);
                assert!(
                    (fd - grad[i]).abs() <= 1e-6 * scale,
                    "param {i}: analytic {} vs fd {fd}",
                    grad[i]
                );
            }
        }
    }

    #[test]
    fn linear_network_is_exactly_linear_map() {
        // No hidden layers: F = w . T window + b.
        let mut net = Network::new(1e-3, 2, &InputTransform::Derivative, &[]).unwrap();
        net.params = vec![2.0, 0.5, 5.0, 0.25];
        let window = [0.3, 0.2999, 0.2997];
        let mut ws = net.workspace();
        let x = 0.3;
        let dx = (0.3 - 0.2999) / 1e-3;
        let d2x = (0.3 - 2.0 * 0.2999 + 0.2997) / 1e-6;
        let expect = 2.0 * x + 0.5 * dx + 5.0 * d2x + 0.25;
        let got = net.forward_with(&net.params, &window, &mut ws);
        assert!((got - expect).abs() < 1e-9);
    }

    #[test]
    fn glorot_init_is_seeded_and_bounded() {
        let a = paper_net(42);
        let b = paper_net(42);
        let c = paper_net(43);
        assert_eq!(a.params, b.params);
        assert_ne!(a.params, c.params);
        let l0 = a.layers[0];
        let lim = (6.0f64 / 13.0).sqrt();
        assert!(a.params[..30].iter().all(|w| w.abs() <= lim));
        assert!(a.params[30..40].iter().all(|&b| b == 0.0));
        assert_eq!(l0.n_params(), 40);
    }

    #[test]
    fn evaluate_pads_with_first_sample() {
        let net = paper_net(3);
        let signal = [0.2, 0.21, 0.23, 0.26];
        let f = net.evaluate(&signal);
        assert_eq!(f.len(), 4);
        let mut ws = net.workspace();
        let first = net.forward_with(&net.params, &[0.2, 0.2, 0.2], &mut ws);
        let third = net.forward_with(&net.params, &[0.23, 0.21, 0.2], &mut ws);
        assert_eq!(f[0], first);
        assert_eq!(f[2], third);
    }
}
