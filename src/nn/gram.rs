//! `J_F^T J_F` over a batch from the layer structure of the network's Jacobian.
//!
//! Within layer `l`, the derivative of the output with respect to weight `W_ij` is
//! `delta_i x_j` (`delta` the backpropagated sensitivity of neuron i, `x` the layer's input,
//! `x_{n_in} = 1` for the bias), so the layer's diagonal block of the Gauss–Newton matrix is
//! a sum of Kronecker products,
//!
//! `G[(i,j),(i',j')] = sum_k (delta_i delta_i')(k) (x_j x_j')(k)`.
//!
//! Both factors are symmetric, so the block is one product of the packed pair products,
//! `D^T X` with `n_out (n_out+1)/2` and `(n_in+1)(n_in+2)/2` columns: about half the flops of
//! the block's symmetric rank-k update (the paper's [10, 10] network: the 110 x 110 block
//! costs 7 260 instead of 12 210 flops per sample, the whole matrix 20 592 instead of
//! 26 082). Blocks between layers keep the plain product of the Jacobian's rows, which the
//! structure does not make cheaper. The result equals the dense product up to rounding
//! (test: 1e-13 of the largest entry).

use faer::linalg::matmul::matmul;
use faer::linalg::matmul::triangular::{BlockStructure, matmul as tri_matmul};
use faer::{Accum, Mat, MatMut, MatRef, Par};

use super::batch::BatchWorkspace;
use super::network::{LayerShape, Network};

/// A layer's diagonal block is formed from packed pair products when that costs at most
/// this fraction of the block's symmetric rank-k update (a layer of one neuron, the linear
/// output, gains nothing and keeps the plain product).
const STRUCTURED_BELOW: f64 = 0.85;

/// Index of the unordered pair `{a, b}` in a packed lower triangle.
fn pair(a: usize, b: usize) -> usize {
    let (hi, lo) = if a >= b { (a, b) } else { (b, a) };
    hi * (hi + 1) / 2 + lo
}

/// Accumulated sums of [`Network::add_gram_batch`] between passes, and the scratch of the
/// pair products of one batch (row-major, one row of `stride` samples per pair).
#[derive(Debug, Clone, Default)]
pub struct GramAccumulator {
    /// Per layer: the accumulated `D^T X` (pairs of neurons x pairs of inputs) when the
    /// layer's block is structured, `None` when it is the plain product.
    sums: Vec<Option<Mat<f64>>>,
    /// Pair products of the sensitivities.
    d: Vec<f64>,
    /// Pair products of the inputs (with the constant 1 of the bias).
    x: Vec<f64>,
    /// Row stride of `d` and `x`, at least the batch length.
    stride: usize,
}

impl Network {
    /// The accumulator for batches of up to `stride` samples, choosing per layer whether its
    /// diagonal block is formed from pair products (see the module's notes).
    pub fn gram_accumulator(&self, stride: usize) -> GramAccumulator {
        let mut rows_d = 0;
        let mut rows_x = 0;
        let sums = self
            .layers
            .iter()
            .map(|l| {
                let (nd, nx) = (pair(l.n_out, 0), pair(l.n_in + 1, 0));
                let p = l.n_params() as f64;
                let structured = 2.0 * (nd * nx) as f64 <= STRUCTURED_BELOW * p * (p + 1.0);
                structured.then(|| {
                    rows_d = rows_d.max(nd);
                    rows_x = rows_x.max(nx);
                    Mat::zeros(nd, nx)
                })
            })
            .collect();
        GramAccumulator {
            sums,
            d: vec![0.0; rows_d * stride],
            x: vec![0.0; rows_x * stride],
            stride,
        }
    }

    /// Adds the batch last passed to [`Network::jacobian_batch`] to the lower triangle of
    /// `J_F^T J_F`: `jt` is that batch's transposed Jacobian (N_phi x b), `mat` the
    /// N_phi x N_phi sum. The structured diagonal blocks go to `acc` until
    /// [`Network::finish_gram`] adds them to `mat`.
    pub fn add_gram_batch(
        &self,
        ws: &BatchWorkspace,
        jt: MatRef<'_, f64>,
        acc: &mut GramAccumulator,
        mut mat: MatMut<'_, f64>,
    ) {
        let b = jt.ncols();
        assert_eq!(b, ws.len, "the Jacobian is of the workspace's batch");
        assert!(b <= acc.stride);
        let GramAccumulator {
            sums,
            d: dbuf,
            x: xbuf,
            stride: st,
        } = acc;
        let st = *st;
        for (l, layer) in self.layers.iter().enumerate() {
            let (off, pl) = (layer.offset, layer.n_params());
            let rows = jt.subrows(off, pl);
            if off > 0 {
                matmul(
                    mat.as_mut().submatrix_mut(off, 0, pl, off),
                    Accum::Add,
                    rows,
                    jt.subrows(0, off).transpose(),
                    1.0,
                    Par::Seq,
                );
            }
            let Some(sum) = sums[l].as_mut() else {
                tri_matmul(
                    mat.as_mut().submatrix_mut(off, off, pl, pl),
                    BlockStructure::TriangularLower,
                    Accum::Add,
                    rows,
                    BlockStructure::Rectangular,
                    rows.transpose(),
                    BlockStructure::Rectangular,
                    1.0,
                    Par::Seq,
                );
                continue;
            };
            let out = PairRows {
                d: &mut dbuf[..],
                x: &mut xbuf[..],
                stride: st,
                len: b,
            };
            // Element-wise products gain nothing from AVX-512 over AVX2.
            #[cfg(target_arch = "x86_64")]
            if std::arch::is_x86_feature_detected!("avx2") {
                // SAFETY: the CPU has AVX2 (checked at run time).
                unsafe { pair_products_avx2(ws, l, layer, out) };
            } else {
                pair_products(ws, l, layer, out);
            }
            #[cfg(not(target_arch = "x86_64"))]
            pair_products(ws, l, layer, out);
            let (nd, nx) = (sum.nrows(), sum.ncols());
            let d = MatRef::from_row_major_slice_with_stride(&dbuf[..(nd - 1) * st + b], nd, b, st);
            let x = MatRef::from_row_major_slice_with_stride(&xbuf[..(nx - 1) * st + b], nx, b, st);
            matmul(sum.as_mut(), Accum::Add, d, x.transpose(), 1.0, Par::Seq);
        }
    }

    /// Adds the structured diagonal blocks accumulated in `acc` to the lower triangle of
    /// `mat` and clears them for the next pass.
    pub fn finish_gram(&self, acc: &mut GramAccumulator, mut mat: MatMut<'_, f64>) {
        for (layer, sum) in self.layers.iter().zip(acc.sums.iter_mut()) {
            let Some(sum) = sum.as_mut() else { continue };
            let (off, ni, nw) = (layer.offset, layer.n_in, layer.n_in * layer.n_out);
            // Parameter m of the layer is weight (i, j) or, past the weights, bias i (j = n_in).
            let neuron_input = |m: usize| {
                if m < nw {
                    (m / ni, m % ni)
                } else {
                    (m - nw, ni)
                }
            };
            for m in 0..layer.n_params() {
                let (i, j) = neuron_input(m);
                for m2 in 0..=m {
                    let (i2, j2) = neuron_input(m2);
                    mat[(off + m, off + m2)] += sum[(pair(i, i2), pair(j, j2))];
                }
            }
            sum.fill(0.0);
        }
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn pair_products_avx2(ws: &BatchWorkspace, l: usize, layer: &LayerShape, out: PairRows<'_>) {
    pair_products(ws, l, layer, out)
}

/// Where [`pair_products`] writes: rows of `stride`, `len` samples each.
struct PairRows<'a> {
    d: &'a mut [f64],
    x: &'a mut [f64],
    stride: usize,
    len: usize,
}

/// Fills `out.d` with the pair products of layer `l`'s sensitivities and `out.x` with those
/// of its inputs (the bias's constant 1 included).
#[inline(always)]
fn pair_products(ws: &BatchWorkspace, l: usize, layer: &LayerShape, out: PairRows<'_>) {
    let PairRows {
        d: dbuf,
        x: xbuf,
        stride: st,
        len: b,
    } = out;
    let cap = ws.cap;
    let delta = &ws.deltas[l + 1];
    for i in 0..layer.n_out {
        let di = &delta[i * cap..i * cap + b];
        for i2 in 0..=i {
            let d2 = &delta[i2 * cap..i2 * cap + b];
            let row = &mut dbuf[pair(i, i2) * st..pair(i, i2) * st + b];
            for ((o, &a), &c) in row.iter_mut().zip(di).zip(d2) {
                *o = a * c;
            }
        }
    }
    let input = &ws.acts[l];
    let ni = layer.n_in;
    for j in 0..=ni {
        for j2 in 0..=j {
            let row = &mut xbuf[pair(j, j2) * st..pair(j, j2) * st + b];
            match (j == ni, j2 == ni) {
                (true, true) => row.fill(1.0),
                (true, false) => row.copy_from_slice(&input[j2 * cap..j2 * cap + b]),
                _ => {
                    let xa = &input[j * cap..j * cap + b];
                    let xb = &input[j2 * cap..j2 * cap + b];
                    for ((o, &a), &c) in row.iter_mut().zip(xa).zip(xb) {
                        *o = a * c;
                    }
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::nn::InputTransform;

    /// The structured sum over two batches equals the plain lower-triangular `J^T J`.
    #[test]
    fn structured_gram_equals_the_dense_product() {
        let signal: Vec<f64> = (0..900)
            .map(|k| 0.3 * (k as f64 * 0.011).sin() + 0.02 * (k as f64 * 1.3).cos())
            .collect();
        for hidden in [&[10, 10][..], &[6, 5, 4], &[3], &[1, 7], &[]] {
            let mut net = Network::new(1e-3, 2, &InputTransform::Derivative, hidden).unwrap();
            net.randomize(9);
            for (i, p) in net.params.iter_mut().enumerate() {
                *p += 0.1 * ((i as f64) * 0.77).cos();
            }
            let p = net.n_params();
            let cap = 500;
            let stride = cap + 8;
            let mut ws = net.batch_workspace(cap);
            let mut acc = net.gram_accumulator(stride);
            let mut jt = vec![0.0; p * stride];
            let mut out = vec![0.0; cap];
            let mut got = Mat::<f64>::zeros(p, p);
            let mut want = Mat::<f64>::zeros(p, p);
            for range in [2..502, 502..900] {
                let b = range.len();
                net.forward_batch(&net.params, &signal, range, &mut ws, &mut out);
                net.jacobian_batch(&net.params, &mut ws, &mut jt, stride);
                let j = MatRef::from_row_major_slice_with_stride(
                    &jt[..(p - 1) * stride + b],
                    p,
                    b,
                    stride,
                );
                net.add_gram_batch(&ws, j, &mut acc, got.as_mut());
                matmul(want.as_mut(), Accum::Add, j, j.transpose(), 1.0, Par::Seq);
            }
            net.finish_gram(&mut acc, got.as_mut());
            let scale = (0..p).map(|i| want[(i, i)]).fold(0.0f64, f64::max);
            for r in 0..p {
                for c in 0..=r {
                    let (g, w) = (got[(r, c)], want[(r, c)]);
                    assert!(
                        (g - w).abs() <= 1e-13 * scale,
                        "{hidden:?} G[{r},{c}] {g} vs {w}"
                    );
                }
            }
            // Cleared for the next pass: a second finish adds nothing.
            let before = got.clone();
            net.finish_gram(&mut acc, got.as_mut());
            assert_eq!(got, before);
        }
    }

    /// The paper's network takes the structured path for both hidden layers and the plain
    /// product for its single linear output neuron.
    #[test]
    fn the_hidden_layers_are_structured() {
        let net = Network::new(1e-3, 2, &InputTransform::Derivative, &[10, 10]).unwrap();
        let acc = net.gram_accumulator(616);
        let shapes: Vec<Option<(usize, usize)>> = acc
            .sums
            .iter()
            .map(|s| s.as_ref().map(|m| (m.nrows(), m.ncols())))
            .collect();
        assert_eq!(shapes, vec![Some((55, 10)), Some((55, 66)), None]);
    }
}
