//! The Gauss–Newton normal equations both objectives accumulate (the LS/IV criteria of
//! `train::criteria` and the physics-guided `train::joint`): the chunk a pass walks the
//! samples in, the chunk's `J^T J` / `J^T e` products, and the small dense solves
//! (Gaussian elimination, Cholesky) on `N_phi x N_phi` or `nb x nb` matrices.

use faer::linalg::matmul::matmul;
use faer::linalg::matmul::triangular::{BlockStructure, matmul as tri_matmul};
use faer::{Accum, MatMut, MatRef, Par};

use crate::nn::{BatchWorkspace, GramAccumulator, Network};

/// Samples per chunk: large enough for the matrix product to run near peak, small enough
/// that the chunk's Jacobian (N_phi x CHUNK doubles, 0.8 MB for 161 parameters) stays in
/// cache. 608 = 768 - 160: with the paper's 161 reference lags a chunk's correlation
/// fills the 768-point transform it needs anyway (512 samples paid for the same
/// transform; IV 7 % faster per iteration, LS unchanged, docs/side-by-side.md).
pub const CHUNK: usize = 608;

/// Row stride of the chunk's row-major Jacobian and instruments: padded past `CHUNK` so
/// that rows are not 4 KiB apart (which maps them all to the same cache sets).
pub(crate) const STRIDE: usize = CHUNK + 8;

/// Adds one chunk's Gauss–Newton terms: the lower triangle of `J^T J` to `mat` and `J^T e`
/// to `vec`, with `jt` the chunk's Jacobian (N_phi x b) and `e` its residuals (b): the plain
/// product, for matrices without the network's layer structure (the instruments' `Z^T Z`);
/// the network's Jacobian goes through [`add_layered_normal_equations`].
pub(crate) fn add_normal_equations(
    mat: MatMut<'_, f64>,
    vec: &mut [f64],
    jt: MatRef<'_, f64>,
    e: &[f64],
) {
    tri_matmul(
        mat,
        BlockStructure::TriangularLower,
        Accum::Add,
        jt,
        BlockStructure::Rectangular,
        jt.transpose(),
        BlockStructure::Rectangular,
        1.0,
        Par::Seq,
    );
    matmul(col_mut(vec), Accum::Add, jt, col(e), 1.0, Par::Seq);
}

/// As [`add_normal_equations`] for a Jacobian whose first rows are `net`'s parameters (the
/// batch last passed to [`Network::jacobian_batch`] with `ws`) and whose remaining rows, if
/// any, are other parameters (the physical part's theta): the network's block from its layer
/// structure ([`Network::add_gram_batch`], finished by [`Network::finish_gram`] on the
/// network's block when the pass ends), the rest as plain products. Shared by the LS
/// criterion and the physics-guided objective.
pub(crate) fn add_layered_normal_equations(
    net: &Network,
    ws: &BatchWorkspace,
    gram: &mut GramAccumulator,
    mut mat: MatMut<'_, f64>,
    vec: &mut [f64],
    jt: MatRef<'_, f64>,
    e: &[f64],
) {
    let (pn, p) = (net.n_params(), jt.nrows());
    let nn = jt.subrows(0, pn);
    net.add_gram_batch(ws, nn, gram, mat.as_mut().submatrix_mut(0, 0, pn, pn));
    if p > pn {
        let extra = jt.subrows(pn, p - pn);
        matmul(
            mat.as_mut().submatrix_mut(pn, 0, p - pn, pn),
            Accum::Add,
            extra,
            nn.transpose(),
            1.0,
            Par::Seq,
        );
        tri_matmul(
            mat.as_mut().submatrix_mut(pn, pn, p - pn, p - pn),
            BlockStructure::TriangularLower,
            Accum::Add,
            extra,
            BlockStructure::Rectangular,
            extra.transpose(),
            BlockStructure::Rectangular,
            1.0,
            Par::Seq,
        );
    }
    matmul(col_mut(vec), Accum::Add, jt, col(e), 1.0, Par::Seq);
}

pub(crate) fn col(v: &[f64]) -> MatRef<'_, f64> {
    MatRef::from_column_major_slice(v, v.len(), 1)
}

pub(crate) fn col_mut(v: &mut [f64]) -> MatMut<'_, f64> {
    let n = v.len();
    MatMut::from_column_major_slice_mut(v, n, 1)
}

/// Solves `A x = b` in place (x in `b`), `A` `n x n` row-major, by Gaussian elimination
/// with partial pivoting; a (numerically) singular pivot leaves that unknown at 0.
pub fn solve_dense(a: &mut [f64], b: &mut [f64], n: usize) {
    let scale = a.iter().fold(0.0f64, |m, v| m.max(v.abs())).max(1e-300);
    for c in 0..n {
        let piv = (c..n)
            .max_by(|&i, &j| a[i * n + c].abs().total_cmp(&a[j * n + c].abs()))
            .unwrap_or(c);
        if piv != c {
            for j in 0..n {
                a.swap(c * n + j, piv * n + j);
            }
            b.swap(c, piv);
        }
        let d = a[c * n + c];
        if d.abs() <= 1e-14 * scale {
            continue;
        }
        for i in c + 1..n {
            let f = a[i * n + c] / d;
            if f != 0.0 {
                for j in c..n {
                    a[i * n + j] -= f * a[c * n + j];
                }
                b[i] -= f * b[c];
            }
        }
    }
    for c in (0..n).rev() {
        let d = a[c * n + c];
        let s: f64 = (c + 1..n).map(|j| a[c * n + j] * b[j]).sum();
        b[c] = if d.abs() <= 1e-14 * scale {
            0.0
        } else {
            (b[c] - s) / d
        };
    }
}

/// Lower Cholesky factor of a symmetric positive semidefinite `n x n` row-major matrix,
/// with `ridge * max diag` added to the diagonal (so a rank-deficient basis still factors).
pub(crate) fn cholesky(a: &[f64], n: usize, ridge: f64) -> Vec<f64> {
    let dmax = (0..n)
        .map(|i| a[i * n + i])
        .fold(0.0f64, f64::max)
        .max(1e-300);
    let mut l = vec![0.0; n * n];
    for i in 0..n {
        for j in 0..=i {
            let mut s = a[i * n + j];
            if i == j {
                s += ridge * dmax;
            }
            for k in 0..j {
                s -= l[i * n + k] * l[j * n + k];
            }
            l[i * n + j] = if i == j {
                s.max(1e-300 * dmax).sqrt()
            } else {
                s / l[j * n + j]
            };
        }
    }
    l
}

/// Solves `L x = b` in place for a lower-triangular row-major `L`.
pub(crate) fn forward_subst(l: &[f64], b: &mut [f64], n: usize) {
    for i in 0..n {
        let s: f64 = (0..i).map(|k| l[i * n + k] * b[k]).sum();
        b[i] = (b[i] - s) / l[i * n + i];
    }
}
