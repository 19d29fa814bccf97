//! The forward pass and the parameter Jacobian over a batch of consecutive samples, layer
//! by layer: each layer's values are stored neuron-major (one contiguous row of samples
//! per neuron), so the affine maps and the activations run across samples and vectorize.
//!
//! Every value is computed with the same operations in the same order as the per-sample
//! [`Network::forward_with`] and [`Network::backprop`], so the results are bit for bit
//! the same; only the loop order differs. The kernels are compiled for AVX-512 and AVX2 and
//! picked at run time; the baseline build (SSE2) runs the same code.

use std::ops::Range;

use super::network::{Activation, Network, tanh_select, tanh_select_with};

/// Samples processed through all layers at a time, so that a sub-block's activations stay
/// in L1 cache.
const SUB: usize = 64;

/// Scratch for [`Network::forward_batch`] and [`Network::jacobian_batch`]: activations and
/// sensitivities of up to `capacity` samples, neuron-major.
#[derive(Debug, Clone)]
pub struct BatchWorkspace {
    pub(super) cap: usize,
    /// Samples of the last forward batch.
    pub(super) len: usize,
    /// Per layer (index 0 = transformed input): row i holds neuron i, `cap` entries.
    pub(super) acts: Vec<Vec<f64>>,
    /// Backpropagated sensitivities, same shapes as `acts`.
    pub(super) deltas: Vec<Vec<f64>>,
}

impl BatchWorkspace {
    /// Most samples a batch may have.
    pub fn capacity(&self) -> usize {
        self.cap
    }
}

/// Instruction set the kernels run with, detected once per call (the detection is cached
/// by std).
#[derive(Clone, Copy)]
enum Isa {
    #[cfg(target_arch = "x86_64")]
    Avx512,
    #[cfg(target_arch = "x86_64")]
    Avx2,
    Baseline,
}

fn isa() -> Isa {
    #[cfg(target_arch = "x86_64")]
    {
        if std::arch::is_x86_feature_detected!("avx512f") {
            return Isa::Avx512;
        }
        if std::arch::is_x86_feature_detected!("avx2") {
            return Isa::Avx2;
        }
    }
    Isa::Baseline
}

impl Network {
    /// Scratch buffers for batches of up to `capacity` samples.
    pub fn batch_workspace(&self, capacity: usize) -> BatchWorkspace {
        let mut rows = vec![self.lags + 1];
        rows.extend(self.layers.iter().map(|l| l.n_out));
        BatchWorkspace {
            cap: capacity,
            len: 0,
            acts: rows.iter().map(|&r| vec![0.0; r * capacity]).collect(),
            deltas: rows.iter().map(|&r| vec![0.0; r * capacity]).collect(),
        }
    }

    /// `out[s] = F(x(k))` for the samples `k = range.start + s` of `signal` (each
    /// `k >= lags`, at most the workspace's capacity of them), the same values as
    /// [`Network::forward_with`] on each delay line. Leaves the activations in `ws` for
    /// [`Network::jacobian_batch`].
    pub fn forward_batch(
        &self,
        params: &[f64],
        signal: &[f64],
        range: Range<usize>,
        ws: &mut BatchWorkspace,
        out: &mut [f64],
    ) {
        let b = range.len();
        assert!(b <= ws.cap, "batch of {b} exceeds capacity {}", ws.cap);
        assert!(range.start >= self.lags && range.end <= signal.len());
        assert_eq!(params.len(), self.n_params());
        assert!(out.len() >= b);
        ws.len = b;
        match isa() {
            #[cfg(target_arch = "x86_64")]
            // SAFETY: the CPU has AVX-512F (checked at run time).
            Isa::Avx512 => unsafe { self.forward_avx512(params, signal, range.start, ws, out) },
            #[cfg(target_arch = "x86_64")]
            // SAFETY: the CPU has AVX2 (checked at run time).
            Isa::Avx2 => unsafe { self.forward_avx2(params, signal, range.start, ws, out) },
            Isa::Baseline => self.forward_kernel(params, signal, range.start, ws, out),
        }
    }

    /// Writes `dF/dphi` for the batch last passed to [`Network::forward_batch`] (with the
    /// same `params`): parameter m of sample s goes to `jt[m * stride + s]`, so `jt` holds
    /// the transposed Jacobian row-major with row stride `stride >= batch length`. The
    /// values equal [`Network::backprop`]'s.
    pub fn jacobian_batch(
        &self,
        params: &[f64],
        ws: &mut BatchWorkspace,
        jt: &mut [f64],
        stride: usize,
    ) {
        let b = ws.len;
        let p = self.n_params();
        assert!(stride >= b);
        assert_eq!(params.len(), p);
        if b == 0 {
            return;
        }
        assert!(jt.len() >= (p - 1) * stride + b);
        match isa() {
            #[cfg(target_arch = "x86_64")]
            // SAFETY: the CPU has AVX-512F (checked at run time).
            Isa::Avx512 => unsafe { self.jacobian_avx512(params, ws, jt, stride) },
            #[cfg(target_arch = "x86_64")]
            // SAFETY: the CPU has AVX2 (checked at run time).
            Isa::Avx2 => unsafe { self.jacobian_avx2(params, ws, jt, stride) },
            Isa::Baseline => self.jacobian_kernel(params, ws, jt, stride),
        }
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx512f")]
    fn forward_avx512(
        &self,
        params: &[f64],
        signal: &[f64],
        start: usize,
        ws: &mut BatchWorkspace,
        out: &mut [f64],
    ) {
        self.forward_kernel(params, signal, start, ws, out)
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    fn forward_avx2(
        &self,
        params: &[f64],
        signal: &[f64],
        start: usize,
        ws: &mut BatchWorkspace,
        out: &mut [f64],
    ) {
        self.forward_kernel(params, signal, start, ws, out)
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx512f")]
    fn jacobian_avx512(&self, params: &[f64], ws: &mut BatchWorkspace, jt: &mut [f64], st: usize) {
        self.jacobian_kernel(params, ws, jt, st)
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    fn jacobian_avx2(&self, params: &[f64], ws: &mut BatchWorkspace, jt: &mut [f64], st: usize) {
        self.jacobian_kernel(params, ws, jt, st)
    }

    #[inline(always)]
    fn forward_kernel(
        &self,
        params: &[f64],
        signal: &[f64],
        start: usize,
        ws: &mut BatchWorkspace,
        out: &mut [f64],
    ) {
        let n = self.lags + 1;
        let cap = ws.cap;
        let b = ws.len;
        let nl = self.layers.len();
        let mut s0 = 0;
        while s0 < b {
            let s1 = (s0 + SUB).min(b);
            let len = s1 - s0;
            // Transformed input: a0_i = sum_j T_ij x(k - j), summed from j = 0 up like
            // `Iterator::sum` (whose -0.0 start leaves the first term exact).
            for i in 0..n {
                let t = &self.transform[i * n..(i + 1) * n];
                let a = &mut ws.acts[0][i * cap + s0..i * cap + s1];
                let k0 = start + s0;
                let x = &signal[k0..k0 + len];
                for (a, &x) in a.iter_mut().zip(x) {
                    *a = t[0] * x;
                }
                for (j, &tj) in t.iter().enumerate().skip(1) {
                    let x = &signal[k0 - j..k0 - j + len];
                    for (a, &x) in a.iter_mut().zip(x) {
                        *a += tj * x;
                    }
                }
            }
            for (l, layer) in self.layers.iter().enumerate() {
                let (prev, next) = ws.acts.split_at_mut(l + 1);
                let input = &prev[l];
                let output = &mut next[0];
                let nw = layer.n_in * layer.n_out;
                let w = &params[layer.offset..layer.offset + nw];
                let bias = &params[layer.offset + nw..layer.offset + layer.n_params()];
                for i in 0..layer.n_out {
                    let row = &w[i * layer.n_in..(i + 1) * layer.n_in];
                    let o = &mut output[i * cap + s0..i * cap + s1];
                    let x = &input[s0..s1];
                    for (o, &x) in o.iter_mut().zip(x) {
                        *o = row[0] * x;
                    }
                    for (j, &wij) in row.iter().enumerate().skip(1) {
                        let x = &input[j * cap + s0..j * cap + s1];
                        for (o, &x) in o.iter_mut().zip(x) {
                            *o += wij * x;
                        }
                    }
                    let bi = bias[i];
                    match layer.activation {
                        Activation::Tanh => tanh_row(bi, o),
                        Activation::Linear => {
                            for o in o.iter_mut() {
                                *o += bi;
                            }
                        }
                    }
                }
            }
            out[s0..s1].copy_from_slice(&ws.acts[nl][s0..s1]);
            s0 = s1;
        }
    }

    #[inline(always)]
    fn jacobian_kernel(&self, params: &[f64], ws: &mut BatchWorkspace, jt: &mut [f64], st: usize) {
        let cap = ws.cap;
        let b = ws.len;
        let nl = self.layers.len();
        let mut s0 = 0;
        while s0 < b {
            let s1 = (s0 + SUB).min(b);
            {
                let last = &self.layers[nl - 1];
                for i in 0..last.n_out {
                    let a = &ws.acts[nl][i * cap + s0..i * cap + s1];
                    let d = &mut ws.deltas[nl][i * cap + s0..i * cap + s1];
                    slope_into(last.activation, a, d);
                }
            }
            for l in (0..nl).rev() {
                let layer = &self.layers[l];
                let nw = layer.n_in * layer.n_out;
                let (dprev, dnext) = ws.deltas.split_at_mut(l + 1);
                let delta = &dnext[0];
                let input = &ws.acts[l];
                for i in 0..layer.n_out {
                    let di = &delta[i * cap + s0..i * cap + s1];
                    for j in 0..layer.n_in {
                        let m = layer.offset + i * layer.n_in + j;
                        let g = &mut jt[m * st + s0..m * st + s1];
                        let x = &input[j * cap + s0..j * cap + s1];
                        for ((g, &d), &x) in g.iter_mut().zip(di).zip(x) {
                            *g = d * x;
                        }
                    }
                    let m = layer.offset + nw + i;
                    jt[m * st + s0..m * st + s1].copy_from_slice(di);
                }
                if l > 0 {
                    let below = &self.layers[l - 1];
                    let w = &params[layer.offset..layer.offset + nw];
                    let dp = &mut dprev[l];
                    for j in 0..layer.n_in {
                        let d = &mut dp[j * cap + s0..j * cap + s1];
                        d.fill(0.0);
                        for i in 0..layer.n_out {
                            let wij = w[i * layer.n_in + j];
                            let di = &delta[i * cap + s0..i * cap + s1];
                            for (d, &di) in d.iter_mut().zip(di) {
                                *d += wij * di;
                            }
                        }
                        let a = &ws.acts[l][j * cap + s0..j * cap + s1];
                        match below.activation {
                            Activation::Tanh => {
                                for (d, &a) in d.iter_mut().zip(a) {
                                    *d *= 1.0 - a * a;
                                }
                            }
                            Activation::Linear => {}
                        }
                    }
                }
            }
            s0 = s1;
        }
    }
}

/// `o = tanh(bias + o)`, bit for bit [`super::network::tanh`]. A row whose values all fall
/// in some of tanh's branches (typical, as consecutive samples are alike) skips the other
/// branch's work.
#[inline(always)]
fn tanh_row(bias: f64, o: &mut [f64]) {
    let (mut rational, mut exp) = (false, false);
    for v in o.iter_mut() {
        let z = bias + *v;
        *v = z;
        let (small, saturated) = (z.abs() < 0.625, z.abs() > 22.0);
        rational |= small;
        // NaN counts here: neither small nor saturated.
        exp |= !small & !saturated;
    }
    match (rational, exp) {
        (_, false) => o
            .iter_mut()
            .for_each(|v| *v = tanh_select_with::<true, false>(*v)),
        (false, true) => o
            .iter_mut()
            .for_each(|v| *v = tanh_select_with::<false, true>(*v)),
        (true, true) => o.iter_mut().for_each(|v| *v = tanh_select(*v)),
    }
}

/// `d = f'(z)` from the activation's output `a`.
#[inline(always)]
fn slope_into(act: Activation, a: &[f64], d: &mut [f64]) {
    match act {
        Activation::Tanh => {
            for (d, &a) in d.iter_mut().zip(a) {
                *d = 1.0 - a * a;
            }
        }
        Activation::Linear => d.fill(1.0),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::nn::InputTransform;
    use crate::nn::network::fill_window;

    fn check(net: &Network, signal: &[f64], range: Range<usize>, cap: usize) {
        let p = net.n_params();
        let mut ws = net.workspace();
        let mut bws = net.batch_workspace(cap);
        let b = range.len();
        let stride = cap + 3;
        let mut out = vec![f64::NAN; b];
        let mut jt = vec![f64::NAN; p * stride];
        net.forward_batch(&net.params, signal, range.clone(), &mut bws, &mut out);
        net.jacobian_batch(&net.params, &mut bws, &mut jt, stride);
        let mut window = vec![0.0; net.lags + 1];
        let mut grad = vec![0.0; p];
        for (s, k) in range.enumerate() {
            fill_window(signal, k, &mut window);
            let f = net.forward_with(&net.params, &window, &mut ws);
            net.backprop(&net.params, &mut ws, &mut grad);
            assert_eq!(out[s].to_bits(), f.to_bits(), "F at sample {k}");
            for (m, g) in grad.iter().enumerate() {
                assert_eq!(
                    jt[m * stride + s].to_bits(),
                    g.to_bits(),
                    "dF/dphi_{m} at {k}"
                );
            }
        }
    }

    fn signal(n: usize) -> Vec<f64> {
        // Large enough swings that tanh sees both its branches and saturation.
        (0..n)
            .map(|k| 0.3 * (k as f64 * 0.013).sin() + 0.01 * (k as f64 * 1.7).cos())
            .collect()
    }

    #[test]
    fn batch_equals_per_sample_bitwise() {
        let sig = signal(700);
        for hidden in [&[10, 10][..], &[6, 5, 4], &[3], &[]] {
            for lags in [0, 2, 4] {
                let mut net = Network::new(1e-3, lags, &InputTransform::Derivative, hidden)
                    .expect("valid network");
                net.randomize(11);
                for (i, p) in net.params.iter_mut().enumerate() {
                    *p += 0.05 * ((i as f64) * 0.37).sin();
                }
                check(&net, &sig, lags..lags + 1, 1);
                check(&net, &sig, 4..300, 300);
                check(&net, &sig, 5..700, 1000);
            }
        }
    }

    #[test]
    fn grouped_tanh_is_bitwise_tanh() {
        // Groups of one branch, of two, of all three, and a remainder.
        let mut vals = Vec::new();
        for pattern in [
            [0.1, -0.3, 0.6, 0.0, -0.0, 0.2, 0.4, -0.6],
            [0.7, -3.0, 21.0, -1.0, 5.0, 0.625, 2.0, -0.9],
            [30.0, -40.0, 1e300, 23.0, -22.5, 100.0, 25.0, -30.0],
            [0.1, 30.0, -0.2, 40.0, 0.3, -50.0, 0.0, 23.0],
            [1.0, 30.0, -2.0, 40.0, 3.0, -50.0, 4.0, 23.0],
            [0.1, 1.0, 30.0, -0.5, -2.0, -30.0, 0.62, 0.63],
        ] {
            vals.extend(pattern);
        }
        vals.extend([0.1, 2.0, 40.0]);
        for bias in [0.0, 0.3, -1.7] {
            let mut o = vals.clone();
            tanh_row(bias, &mut o);
            for (got, &v) in o.iter().zip(&vals) {
                let want = super::super::network::tanh(bias + v);
                assert_eq!(got.to_bits(), want.to_bits(), "tanh({bias} + {v})");
            }
        }
    }

    #[test]
    fn baseline_kernel_equals_dispatched() {
        let sig = signal(400);
        let mut net = Network::new(1e-3, 2, &InputTransform::Derivative, &[10, 10]).unwrap();
        net.randomize(3);
        let p = net.n_params();
        let mut a = net.batch_workspace(397);
        let mut b = net.batch_workspace(397);
        let (mut fa, mut fb) = (vec![0.0; 397], vec![0.0; 397]);
        let (mut ja, mut jb) = (vec![0.0; p * 397], vec![0.0; p * 397]);
        net.forward_batch(&net.params, &sig, 3..400, &mut a, &mut fa);
        net.jacobian_batch(&net.params, &mut a, &mut ja, 397);
        b.len = 397;
        net.forward_kernel(&net.params, &sig, 3, &mut b, &mut fb);
        net.jacobian_kernel(&net.params, &mut b, &mut jb, 397);
        assert!(fa.iter().zip(&fb).all(|(x, y)| x.to_bits() == y.to_bits()));
        assert!(ja.iter().zip(&jb).all(|(x, y)| x.to_bits() == y.to_bits()));
    }
}
