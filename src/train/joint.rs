//! Training a physics-guided feedforward `F(x) = theta^T b(x) + NN(x)` on one experiment
//! (docs/mathematics.md, "Physics-guided models"; the reasoning in docs/estimators.md):
//!
//! * theta in closed form: linear LS of u on `b(y)`, or linear IV with instruments `b(r)`
//!   (r is exogenous, so the IV estimate of the linear part is consistent in closed loop);
//! * `eps` of `sign_dx` by a scan of the closed-form LS residual;
//! * the joint objective [`Joint`]: the LS data rows `u - F(y)`, the orthogonal-projection
//!   penalty `sqrt(lambda) L_b^{-1} B^T NN(y)` (nb rows, `B^T B = L_b L_b^T`, so its square is
//!   `lambda |P_B NN(y)|^2`) and the ridge `sqrt(mu) (phi - phi_ref)`, with an analytic
//!   Jacobian. Parameters are `[network..., theta...]`.

use std::ops::Range;
use std::sync::Mutex;

use faer::linalg::matmul::matmul;
use faer::{Accum, Mat, MatMut, MatRef, Par};

use super::lm::{LeastSquares, Linearization};
use super::normal::{
    CHUNK, STRIDE, add_layered_normal_equations, cholesky, forward_subst, solve_dense,
};
use crate::nn::{BatchWorkspace, GramAccumulator, Network, Physics};

/// The delay line `[x(k), x(k-1), x(k-2)]` (as far as `lags` reaches) of `signal`.
#[inline]
fn window(signal: &[f64], k: usize, lags: usize) -> [f64; 3] {
    let at = |j: usize| {
        if j <= lags && j <= k {
            signal[k - j]
        } else {
            signal[k]
        }
    };
    [at(0), at(1), at(2)]
}

/// Linear IV for theta: solves `sum_k b(z(k)) (u(k) - b(y(k))^T theta) = 0` over the
/// samples of each experiment (sample ranges of the concatenated signals; one experiment:
/// `&[0..N]`) past its first `lags`, which only feed its delay line; `z = y` is the LS
/// estimate, `z = r` the closed-loop-consistent IV estimate. A singular direction leaves
/// its weight at 0.
pub fn fit_theta(
    physics: &Physics,
    ts: f64,
    lags: usize,
    u: &[f64],
    y: &[f64],
    z: &[f64],
    experiments: &[Range<usize>],
) -> Vec<f64> {
    let nb = physics.len();
    let mut a = vec![0.0; nb * nb];
    let mut rhs = vec![0.0; nb];
    let (mut by, mut bz) = (vec![0.0; nb], vec![0.0; nb]);
    for e in experiments {
        let (ue, ye, ze) = (&u[e.clone()], &y[e.clone()], &z[e.clone()]);
        for (k, &uk) in ue.iter().enumerate().skip(lags) {
            physics.eval(&window(ye, k, lags), ts, &mut by);
            physics.eval(&window(ze, k, lags), ts, &mut bz);
            for i in 0..nb {
                rhs[i] += bz[i] * uk;
                for j in 0..nb {
                    a[i * nb + j] += bz[i] * by[j];
                }
            }
        }
    }
    solve_dense(&mut a, &mut rhs, nb);
    rhs
}

/// `sum_k (u(k) - theta^T b(y(k)))^2` over the samples of each experiment past its first
/// `lags` (one experiment: `&[0..N]`; no delay line across a boundary), N^2.
pub fn physics_sse(
    physics: &Physics,
    ts: f64,
    lags: usize,
    u: &[f64],
    y: &[f64],
    experiments: &[Range<usize>],
) -> f64 {
    experiments
        .iter()
        .map(|e| {
            let (ue, ye) = (&u[e.clone()], &y[e.clone()]);
            (lags..ue.len())
                .map(|k| (ue[k] - physics.apply(&window(ye, k, lags), ts)).powi(2))
                .sum::<f64>()
        })
        .sum()
}

/// The `eps` candidates of the scan, m/s: fractions of the largest |dy| within an experiment
/// of the data (docs/estimators.md, section 5: {0.05 .. 0.5} m/s at a peak speed of 0.5 m/s).
pub fn eps_candidates(y: &[f64], ts: f64, experiments: &[Range<usize>]) -> Vec<f64> {
    let vmax = experiments
        .iter()
        .flat_map(|e| y[e.clone()].windows(2))
        .map(|w| ((w[1] - w[0]) / ts).abs())
        .fold(0.0f64, f64::max);
    let scale = if vmax.is_finite() && vmax > 0.0 {
        vmax / 0.5
    } else {
        1.0
    };
    [0.05, 0.1, 0.2, 0.3, 0.35, 0.4, 0.45, 0.5]
        .iter()
        .map(|f| f * scale)
        .collect()
}

/// The joint objective of a physics-guided model on one experiment: LS data rows, the
/// orthogonal-projection penalty and a ridge (see the module documentation).
pub struct Joint<'a> {
    net: &'a Network,
    physics: &'a Physics,
    u: &'a [f64],
    y: &'a [f64],
    /// `(lambda, L_b)`.
    ortho: Option<(f64, Vec<f64>)>,
    /// `(mu, phi_ref)`.
    ridge: Option<(f64, Vec<f64>)>,
    scratch: Mutex<Scratch>,
    /// The experiments' sample ranges; the data rows are summed over them, no delay line
    /// across a boundary.
    experiments: Vec<Range<usize>>,
}

struct Scratch {
    ws: BatchWorkspace,
    nn: Vec<f64>,
    e: Vec<f64>,
    jt: Vec<f64>,
    /// The network block's structured `J^T J` sums (`Network::add_gram_batch`).
    gram: GramAccumulator,
}

/// What one pass over the samples accumulates.
struct Sums {
    sse: f64,
    /// `J_F^T e`.
    v: Vec<f64>,
    /// Lower triangle of `J_F^T J_F`.
    m: Mat<f64>,
    /// `B^T NN`.
    bnn: Vec<f64>,
    /// `B^T J_NN`, nb x P row-major.
    bj: Vec<f64>,
}

impl<'a> Joint<'a> {
    /// The objective for `net` (whose `physics` must be set: its basis, not its weights, is
    /// used) on `(u, y)`; `lambda > 0` adds the orthogonal penalty, `ridge = (mu, phi_ref)`
    /// with `mu > 0` the pull toward `phi_ref`. None when the network has no physical part.
    pub fn new(
        net: &'a Network,
        u: &'a [f64],
        y: &'a [f64],
        lambda: f64,
        ridge: Option<(f64, Vec<f64>)>,
    ) -> Option<Self> {
        let n = u.len().min(y.len());
        Self::with_experiments(net, u, y, lambda, ridge, std::iter::once(0..n).collect())
    }

    /// [`Joint::new`] on concatenated experiments (sample ranges of `u` and `y`).
    pub fn with_experiments(
        net: &'a Network,
        u: &'a [f64],
        y: &'a [f64],
        lambda: f64,
        ridge: Option<(f64, Vec<f64>)>,
        experiments: Vec<Range<usize>>,
    ) -> Option<Self> {
        let physics = net.physics.as_ref()?;
        let nb = physics.len();
        let ortho = (lambda > 0.0).then(|| {
            let mut g = vec![0.0; nb * nb];
            let mut b = vec![0.0; nb];
            for k in experiments.iter().flat_map(|e| e.start + net.lags..e.end) {
                physics.eval(&window(y, k, net.lags), net.ts, &mut b);
                for i in 0..nb {
                    for j in 0..nb {
                        g[i * nb + j] += b[i] * b[j];
                    }
                }
            }
            (lambda, cholesky(&g, nb, 1e-12))
        });
        let p = net.n_params() + nb;
        Some(Self {
            net,
            physics,
            u,
            y,
            ortho,
            ridge: ridge.filter(|(mu, _)| *mu > 0.0),
            scratch: Mutex::new(Scratch {
                ws: net.batch_workspace(CHUNK),
                nn: vec![0.0; CHUNK],
                e: vec![0.0; CHUNK],
                jt: vec![0.0; p * STRIDE],
                gram: net.gram_accumulator(STRIDE),
            }),
            experiments,
        })
    }

    fn pass(&self, params: &[f64], jac: bool) -> Sums {
        let net = self.net;
        let pn = net.n_params();
        let nb = self.physics.len();
        let p = pn + nb;
        let mut sums = Sums {
            sse: 0.0,
            v: vec![0.0; p],
            m: if jac {
                Mat::zeros(p, p)
            } else {
                Mat::zeros(0, 0)
            },
            bnn: vec![0.0; nb],
            bj: vec![0.0; if jac { nb * p } else { 0 }],
        };
        let mut guard = self.scratch.lock().unwrap_or_else(|e| e.into_inner());
        let mut bv = vec![0.0; nb];
        for range in &self.experiments {
            self.pass_range(range.clone(), params, jac, &mut sums, &mut guard, &mut bv);
        }
        if jac {
            let block = sums.m.as_mut().submatrix_mut(0, 0, pn, pn);
            net.finish_gram(&mut guard.gram, block);
        }
        sums
    }

    /// Adds the data rows of one experiment (samples `range`) to `sums`.
    fn pass_range(
        &self,
        range: Range<usize>,
        params: &[f64],
        jac: bool,
        sums: &mut Sums,
        scratch: &mut Scratch,
        bv: &mut [f64],
    ) {
        let net = self.net;
        let pn = net.n_params();
        let p = pn + self.physics.len();
        let (phi, theta) = params.split_at(pn);
        let Scratch {
            ws,
            nn,
            e,
            jt,
            gram,
        } = scratch;
        let n = range.end;
        let mut start = range.start + net.lags;
        while start < n {
            let end = (start + CHUNK).min(n);
            let b = end - start;
            net.forward_batch(phi, self.y, start..end, ws, nn);
            if jac {
                net.jacobian_batch(phi, ws, jt, STRIDE);
            }
            for s in 0..b {
                let k = start + s;
                self.physics.eval(&window(self.y, k, net.lags), net.ts, bv);
                let phys: f64 = bv.iter().zip(theta).map(|(b, t)| b * t).sum();
                e[s] = self.u[k] - (nn[s] + phys);
                if jac {
                    for (j, v) in bv.iter().enumerate() {
                        jt[(pn + j) * STRIDE + s] = *v;
                    }
                }
                if self.ortho.is_some() {
                    for (a, &ba) in bv.iter().enumerate() {
                        sums.bnn[a] += ba * nn[s];
                    }
                }
            }
            sums.sse += e[..b].iter().map(|v| v * v).sum::<f64>();
            if jac {
                let j = MatRef::from_row_major_slice_with_stride(
                    &jt[..(p - 1) * STRIDE + b],
                    p,
                    b,
                    STRIDE,
                );
                add_layered_normal_equations(
                    net,
                    ws,
                    gram,
                    sums.m.as_mut(),
                    &mut sums.v,
                    j,
                    &e[..b],
                );
                if self.ortho.is_some() {
                    // B^T J_NN over the chunk: the basis rows of `jt` against the network's,
                    // one product (per sample and row it was a strided walk down `jt`).
                    let nb = p - pn;
                    let bj = MatMut::from_row_major_slice_mut(&mut sums.bj, nb, p);
                    matmul(
                        bj.submatrix_mut(0, 0, nb, pn),
                        Accum::Add,
                        j.subrows(pn, nb),
                        j.subrows(0, pn).transpose(),
                        1.0,
                        Par::Seq,
                    );
                }
            }
            start = end;
        }
    }

    /// `L_b^{-1} B^T NN(y)` scaled by `sqrt(lambda)`: the penalty's residual rows.
    fn ortho_rows(&self, bnn: &[f64]) -> Vec<f64> {
        match &self.ortho {
            Some((lambda, lb)) => {
                let mut v = bnn.to_vec();
                let nb = v.len();
                forward_subst(lb, &mut v, nb);
                v.iter().map(|x| x * lambda.sqrt()).collect()
            }
            None => Vec::new(),
        }
    }

    /// The stacked residual vector, dense: data rows, penalty rows, ridge rows (for tests).
    pub fn residual_vector(&self, params: &[f64]) -> Vec<f64> {
        let mut net = self.net.clone();
        let pn = net.n_params();
        net.params = params[..pn].to_vec();
        if let Some(ph) = net.physics.as_mut() {
            ph.weights = params[pn..].to_vec();
        }
        let mut out: Vec<f64> = self
            .experiments
            .iter()
            .flat_map(|e| super::metrics::residuals(&net, &self.u[e.clone()], &self.y[e.clone()]))
            .collect();
        out.extend(self.ortho_rows(&self.pass(params, false).bnn));
        if let Some((mu, r)) = &self.ridge {
            out.extend(params.iter().zip(r).map(|(a, b)| mu.sqrt() * (a - b)));
        }
        out
    }
}

impl LeastSquares for Joint<'_> {
    fn n_params(&self) -> usize {
        self.net.n_params() + self.physics.len()
    }

    fn cost(&self, params: &[f64]) -> f64 {
        let sums = self.pass(params, false);
        let mut c = sums.sse;
        c += self
            .ortho_rows(&sums.bnn)
            .iter()
            .map(|x| x * x)
            .sum::<f64>();
        // Summed as `linearize` sums it, term by term: the optimizer takes a trial's cost
        // from either, and a resumed run must match an uninterrupted one bit for bit.
        if let Some((mu, r)) = &self.ridge {
            for (a, b) in params.iter().zip(r) {
                let d = a - b;
                c += mu * d * d;
            }
        }
        c
    }

    fn linearize(&self, params: &[f64]) -> Linearization {
        let p = params.len();
        let sums = self.pass(params, true);
        let mut normal = sums.m;
        for j in 0..p {
            for i in 0..j {
                normal[(i, j)] = normal[(j, i)];
            }
        }
        // res = u - F: J = -J_F, so J^T res = -J_F^T e.
        let mut gradient: Vec<f64> = sums.v.iter().map(|v| -v).collect();
        let mut cost = sums.sse;
        if let Some((lambda, lb)) = &self.ortho {
            // res_o = sqrt(lambda) L^{-1} B^T NN, J_o = sqrt(lambda) L^{-1} B^T J_NN.
            let nb = self.physics.len();
            let v = self.ortho_rows(&sums.bnn);
            let mut jo = vec![0.0; nb * p];
            for c in 0..p {
                let mut col: Vec<f64> = (0..nb).map(|r| sums.bj[r * p + c]).collect();
                forward_subst(lb, &mut col, nb);
                for r in 0..nb {
                    jo[r * p + c] = col[r] * lambda.sqrt();
                }
            }
            cost += v.iter().map(|x| x * x).sum::<f64>();
            for c in 0..p {
                gradient[c] += (0..nb).map(|r| jo[r * p + c] * v[r]).sum::<f64>();
                for c2 in 0..p {
                    normal[(c, c2)] += (0..nb).map(|r| jo[r * p + c] * jo[r * p + c2]).sum::<f64>();
                }
            }
        }
        if let Some((mu, r)) = &self.ridge {
            for c in 0..p {
                let d = params[c] - r[c];
                cost += mu * d * d;
                gradient[c] += mu * d;
                normal[(c, c)] += mu;
            }
        }
        Linearization {
            cost,
            gradient,
            normal,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::nn::{BasisFn, InputTransform};

    #[test]
    fn closed_form_recovers_a_linear_model() {
        let ts = 1e-3;
        let y: Vec<f64> = (0..3000).map(|k| (k as f64 * 0.003).sin() * 0.1).collect();
        let basis = vec![BasisFn::D2x, BasisFn::Dx, BasisFn::SignDx, BasisFn::One];
        let mut ph = Physics::new(basis, Some(0.01), 2).unwrap();
        ph.weights = vec![5.0, 3.0, 0.7, -0.2];
        let u: Vec<f64> = (0..y.len())
            .map(|k| ph.apply(&window(&y, k, 2), ts))
            .collect();
        let got = fit_theta(&ph, ts, 2, &u, &y, &y, std::slice::from_ref(&(0..y.len())));
        for (g, t) in got.iter().zip(&ph.weights) {
            assert!((g - t).abs() < 1e-6 * t.abs().max(1.0), "{got:?}");
        }
    }

    /// A 2-lag `[4, 3]` network (Glorot seed 3) with the physical part `basis` (eps 0.05
    /// m/s, weights 0), and `n` samples of u (N) and y (m): a slow sine with a fast ripple.
    fn guided_setup(basis: Vec<BasisFn>, n: usize) -> (Network, Vec<f64>, Vec<f64>) {
        let mut net = Network::new(1e-3, 2, &InputTransform::Derivative, &[4, 3]).unwrap();
        net.randomize(3);
        net.physics = Some(Physics::new(basis, Some(0.05), 2).unwrap());
        let y: Vec<f64> = (0..n)
            .map(|k| 0.1 * (k as f64 * 0.004).sin() + 1e-5 * (k as f64 * 0.7).cos())
            .collect();
        let u: Vec<f64> = (0..n).map(|k| (k as f64 * 0.01).sin()).collect();
        (net, u, y)
    }

    /// On concatenated experiments the data rows of the joint objective and the physics
    /// residual are the sums of the parts' (no delay line across the boundary), to 1e-12.
    #[test]
    fn experiments_sum_their_parts() {
        let basis = vec![BasisFn::D2x, BasisFn::Dx, BasisFn::SignDx];
        let n = 1500;
        let (mut net, u, y) = guided_setup(basis, n);
        let mut ph = net.physics.clone().unwrap();
        ph.weights = vec![5.0, 1.0, 0.3];
        net.physics = Some(ph.clone());
        let n1 = 600;
        let mut params = net.params.clone();
        params.extend([5.0, 1.0, 0.3]);
        let whole = Joint::with_experiments(&net, &u, &y, 0.0, None, vec![0..n1, n1..n]).unwrap();
        let a = Joint::new(&net, &u[..n1], &y[..n1], 0.0, None).unwrap();
        let b = Joint::new(&net, &u[n1..], &y[n1..], 0.0, None).unwrap();
        let (lw, la, lb) = (
            whole.linearize(&params),
            a.linearize(&params),
            b.linearize(&params),
        );
        let close = |x: f64, y: f64, s: f64| (x - y).abs() <= 1e-12 * s.max(1e-300);
        assert!(close(lw.cost, la.cost + lb.cost, lw.cost));
        let gs = lw.gradient.iter().fold(0.0f64, |m, v| m.max(v.abs()));
        for i in 0..params.len() {
            assert!(close(lw.gradient[i], la.gradient[i] + lb.gradient[i], gs));
            for j in 0..params.len() {
                let sum = la.normal[(i, j)] + lb.normal[(i, j)];
                assert!(close(
                    lw.normal[(i, j)],
                    sum,
                    lw.normal[(i, i)].max(lw.normal[(j, j)])
                ));
            }
        }
        let ranges = [0..n1, n1..n];
        let sse = physics_sse(&ph, 1e-3, 2, &u, &y, &ranges);
        let one = |e: Range<usize>| {
            physics_sse(
                &ph,
                1e-3,
                2,
                &u[e.clone()],
                &y[e.clone()],
                std::slice::from_ref(&(0..e.len())),
            )
        };
        let parts = one(0..n1) + one(n1..n);
        assert!(close(sse, parts, sse));
        // A model exact on each part is recovered from the concatenation although the
        // boundary is a jump (a delay line across it would see a huge d2x).
        let mut y2 = y.clone();
        for v in &mut y2[n1..] {
            *v += 0.3;
        }
        let exact: Vec<f64> = ranges
            .iter()
            .flat_map(|e| {
                let ye = &y2[e.clone()];
                (0..ye.len())
                    .map(|k| ph.apply(&window(ye, k, 2), 1e-3))
                    .collect::<Vec<_>>()
            })
            .collect();
        let got = fit_theta(&ph, 1e-3, 2, &exact, &y2, &y2, &ranges);
        for (g, t) in got.iter().zip(&ph.weights) {
            assert!((g - t).abs() < 1e-8 * t.abs().max(1.0), "{got:?}");
        }
    }

    /// The analytic gradient `J^T res` and Gauss-Newton matrix `J^T J` equal those of a
    /// central-difference Jacobian of the dense residual vector.
    #[test]
    fn analytic_jacobian_matches_finite_differences() {
        let basis = vec![BasisFn::D2x, BasisFn::Dx, BasisFn::SignDx, BasisFn::One];
        let (net, u, y) = guided_setup(basis, 700);
        let mut params = net.params.clone();
        params.extend([5.0, 1.0, 0.3, 0.1]);
        let reference: Vec<f64> = params.iter().map(|v| v * 0.9).collect();
        let obj = Joint::new(&net, &u, &y, 3.0, Some((0.1, reference))).unwrap();
        let lin = obj.linearize(&params);
        let r0 = obj.residual_vector(&params);
        let cost: f64 = r0.iter().map(|v| v * v).sum();
        assert!((lin.cost - cost).abs() <= 1e-9 * cost);
        assert!((obj.cost(&params) - cost).abs() <= 1e-9 * cost);
        // The optimizer takes an accepted trial's cost from its linearization and other
        // trials' from the cost pass: the two must agree to the last bit.
        assert_eq!(obj.cost(&params).to_bits(), lin.cost.to_bits());
        let p = params.len();
        let jcols: Vec<Vec<f64>> = (0..p)
            .map(|c| {
                let h = 1e-6 * params[c].abs().max(1e-2);
                let (mut a, mut b) = (params.clone(), params.clone());
                a[c] += h;
                b[c] -= h;
                let (ra, rb) = (obj.residual_vector(&a), obj.residual_vector(&b));
                ra.iter()
                    .zip(&rb)
                    .map(|(x, y)| (x - y) / (2.0 * h))
                    .collect()
            })
            .collect();
        let dot = |x: &[f64], y: &[f64]| x.iter().zip(y).map(|(a, b)| a * b).sum::<f64>();
        let gscale = lin.gradient.iter().fold(0.0f64, |m, v| m.max(v.abs()));
        let nscale = (0..p).fold(0.0f64, |m, i| m.max(lin.normal[(i, i)].abs()));
        for c in 0..p {
            let g = dot(&jcols[c], &r0);
            assert!(
                (g - lin.gradient[c]).abs() <= 1e-5 * gscale,
                "gradient {c}: fd {g} vs {}",
                lin.gradient[c]
            );
            for c2 in 0..p {
                let m = dot(&jcols[c], &jcols[c2]);
                assert!(
                    (m - lin.normal[(c, c2)]).abs() <= 1e-5 * nscale,
                    "normal {c},{c2}: fd {m} vs {}",
                    lin.normal[(c, c2)]
                );
            }
        }
    }
}
