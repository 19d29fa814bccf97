#!/usr/bin/env python3
"""SciPy's MINPACK Levenberg-Marquardt on the problem ivnn's side-by-side example wrote.

    cargo run --release --example side_by_side -- /tmp/sbs.json
    pip install -r scripts/requirements-scipy.txt
    python3 scripts/scipy-lm.py /tmp/sbs.json

Reads the data (u, y, r), the network (its model document) and the start phi0 from the
JSON file, implements the same network F(y; phi) and its analytic Jacobian in NumPy
(vectorized over the samples), the same LS residual u - F(y) and the same IV residual
Z^T (u - F(y)) (the paper's reference-lag instruments, not whitened), checks that the
cost at phi0 equals ivnn's to 1e-9 relative (and at ivnn's final parameters to 1e-6: the
IV cost there is a far smaller difference of the same terms) and that the
Jacobian matches central finite differences, then times
scipy.optimize.least_squares(method="lm", jac=...) for 300 iterations, median of 3 runs,
on one thread, and prints the table of docs/side-by-side.md.

How the iterations are counted: MINPACK's lmder evaluates the Jacobian once per outer
iteration, at the current point, then tries damped steps (one function evaluation each)
until one is accepted. An iteration is one Jacobian evaluation with its trials, as in
ivnn (one linearization and its trial cost passes). least_squares takes max_nfev, a
budget of function evaluations, not iterations, so the budget is left large and the run
is stopped when MINPACK asks for its 301st Jacobian: that call raises before computing
anything and records the clock and the point (the iterate after 300 iterations). The
SciPy figure is the wall time from the call of least_squares to that moment over 300; it
includes the first function evaluation at phi0, every trial evaluation, MINPACK's QR and
step computations and SciPy's wrappers. The final cost is computed afterwards at that
point, outside the timing.
"""

import os

# One thread for every BLAS NumPy may load: before NumPy is imported.
for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_var] = "1"

import json  # noqa: E402
import statistics  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402
import scipy  # noqa: E402
from scipy.optimize import least_squares  # noqa: E402

ITERATIONS = 300
RUNS = 3


class Network:
    """The feedforward of an ivnn.feedforward.v1 document (docs/model-format.md)."""

    def __init__(self, doc):
        assert doc["format"] == "ivnn.feedforward.v1", doc["format"]
        self.lags = doc["lags"]
        self.transform = np.array(doc["input_transform"], dtype=float)
        self.layers = []  # (offset, n_in, n_out, activation)
        offset, n_in = 0, self.lags + 1
        for i, layer in enumerate(doc["layers"]):
            w = np.array(layer["weights"], dtype=float)
            n_out = w.shape[0]
            assert w.shape == (n_out, n_in)
            last = i == len(doc["layers"]) - 1
            assert layer["activation"] == ("linear" if last else "tanh")
            self.layers.append((offset, n_in, n_out, layer["activation"]))
            offset += n_out * (n_in + 1)
            n_in = n_out
        assert n_in == 1
        self.n_params = offset

    @staticmethod
    def params_of(doc):
        """phi in ivnn's order: per layer, the rows of the weights, then the bias."""
        out = []
        for layer in doc["layers"]:
            for row in layer["weights"]:
                out.extend(row)
            out.extend(layer["bias"])
        return np.array(out, dtype=float)

    def inputs(self, x):
        """h0(k) = T [x(k), ..., x(k-p)] for k = p .. N-1 (rows): fixed, computed once.

        Summed term by term in ivnn's order, not by a matrix product: the derivative
        transform's rows (1, -2, 1) / ts^2 cancel, so a different order changes h0 by about
        1e-11 and the IV cost (itself a difference of terms some 500 times larger) by 5e-7.
        """
        p, n = self.lags, len(x)
        cols = [x[p - j : n - j] for j in range(p + 1)]  # x(k - j)
        h0 = np.empty((n - p, p + 1))
        for i in range(p + 1):
            acc = self.transform[i, 0] * cols[0]
            for j in range(1, p + 1):
                acc = acc + self.transform[i, j] * cols[j]
            h0[:, i] = acc
        return h0

    def _unpack(self, phi, layer):
        offset, n_in, n_out, _ = layer
        w = phi[offset : offset + n_in * n_out].reshape(n_out, n_in)
        b = phi[offset + n_in * n_out : offset + n_out * (n_in + 1)]
        return w, b

    def forward(self, phi, h0):
        """F at every row of h0, and each layer's input (the activations backprop needs)."""
        acts = [h0]
        h = h0
        for layer in self.layers:
            w, b = self._unpack(phi, layer)
            z = h @ w.T + b
            h = np.tanh(z) if layer[3] == "tanh" else z
            acts.append(h)
        return h[:, 0], acts

    def jacobian(self, phi, acts):
        """dF/dphi (samples x parameters) by backpropagation, vectorized over samples."""
        m = acts[0].shape[0]
        jac = np.empty((m, self.n_params))
        delta = np.ones((m, 1))  # dF/dz of the linear output neuron
        for l in range(len(self.layers) - 1, -1, -1):
            offset, n_in, n_out, _ = self.layers[l]
            a = acts[l]
            nw = n_in * n_out
            jac[:, offset : offset + nw] = (delta[:, :, None] * a[:, None, :]).reshape(m, nw)
            jac[:, offset + nw : offset + nw + n_out] = delta
            if l > 0:
                w, _ = self._unpack(phi, self.layers[l])
                delta = (delta @ w) * (1.0 - a * a)  # a = tanh output of layer l-1
        return jac


class Budget(Exception):
    """Raised at the Jacobian call after the last counted iteration."""

    def __init__(self, x, at):
        super().__init__("iteration budget reached")
        self.x, self.at = x, at


class Problem:
    """The residual and its Jacobian for least_squares, with call counts and times."""

    def __init__(self, net, h0, u, z=None, max_jacobians=None):
        self.net, self.h0, self.u, self.z = net, h0, u, z
        self.max_jacobians = max_jacobians
        self.nfev = self.njev = 0
        self.t_fun = self.t_jac = 0.0
        self._cache = (None, None)
        self.jac_points = []

    def fun(self, x):
        t = time.perf_counter()
        f, acts = self.net.forward(x, self.h0)
        # MINPACK asks for the Jacobian at the point it has just evaluated and accepted:
        # keep that forward pass, as a careful user would.
        self._cache = (np.array(x, copy=True), acts)
        e = self.u - f
        res = e if self.z is None else self.z.T @ e
        self.t_fun += time.perf_counter() - t
        self.nfev += 1
        return res

    def jac(self, x):
        if self.max_jacobians is not None and self.njev == self.max_jacobians:
            raise Budget(np.array(x, copy=True), time.perf_counter())
        t = time.perf_counter()
        cx, acts = self._cache
        if cx is None or not np.array_equal(cx, x):
            acts = self.net.forward(x, self.h0)[1]
        jf = self.net.jacobian(x, acts)
        j = -jf if self.z is None else -(self.z.T @ jf)
        self.t_jac += time.perf_counter() - t
        self.njev += 1
        self.jac_points.append(np.array(x, copy=True))
        return j

    def cost(self, x):
        r = self.fun(x)
        return float(r @ r)


def lag_instruments(r, lags, count):
    """Z (samples x count): z_j(k) = r(max(k - j, 0)) for k = p .. N-1, as ivnn pads."""
    k = np.arange(lags, len(r))[:, None]
    j = np.arange(count)[None, :]
    return r[np.maximum(k - j, 0)]


def check_jacobian(prob, x):
    """Largest entry of |J - J_fd| over the largest |J|, central differences per column."""
    j = prob.jac(x)
    fd = np.empty_like(j)
    for c in range(len(x)):
        h = 1e-6 * max(1.0, abs(x[c]))
        xp, xm = x.copy(), x.copy()
        xp[c] += h
        xm[c] -= h
        fd[:, c] = (prob.fun(xp) - prob.fun(xm)) / (2 * h)
    return float(np.max(np.abs(j - fd)) / np.max(np.abs(j)))


def rel(a, b):
    return abs(a - b) / abs(b)


def timed_run(make, x0):
    """One run of ITERATIONS iterations: (seconds, iterations, final point, problem, status)."""
    prob = make(ITERATIONS)
    eps = np.finfo(float).eps
    t0 = time.perf_counter()
    try:
        res = least_squares(
            prob.fun,
            x0,
            jac=prob.jac,
            method="lm",
            x_scale="jac",  # MINPACK's own scaling (mode 1), as ivnn's D
            ftol=eps,  # the smallest 'lm' accepts: no tolerance test stops it early
            xtol=eps,
            gtol=eps,
            max_nfev=100 * ITERATIONS * len(x0),
        )
    except Budget as stop:
        return stop.at - t0, ITERATIONS, stop.x, prob, "budget"
    # MINPACK stopped by itself before the budget (least_squares then evaluates the
    # Jacobian once more at the end, which is not an iteration).
    wall = time.perf_counter() - t0
    return wall, res.njev, res.x, prob, f"minpack status {res.status}: {res.message}"


def main():
    if len(sys.argv) != 2:
        sys.exit("usage: scipy-lm.py OUT.json (written by the side_by_side example)")
    with open(sys.argv[1]) as fh:
        doc = json.load(fh)
    u, y, r = (np.array(doc[k], dtype=float) for k in ("u", "y", "r"))
    net = Network(doc["model"])
    x0 = np.array(doc["params"], dtype=float)
    assert np.array_equal(Network.params_of(doc["model"]), x0), "model and params differ"
    h0 = net.inputs(y)
    ut = u[net.lags :]
    print(
        f"numpy {np.__version__}, scipy {scipy.__version__}; N = {len(u)}, "
        f"{net.n_params} parameters, {ITERATIONS} iterations x {RUNS} runs, 1 thread"
    )

    rows = []
    for name in ("ls", "iv"):
        crit = doc["criteria"].get(name)
        if crit is None:
            continue
        z = None
        if name == "iv":
            ins = crit["instruments"]
            assert ins["kind"] == "reference_lags" and ins["signal"] == "r"
            assert not ins["constant"] and not ins["whitened"]
            z = lag_instruments(r, net.lags, ins["count"])

        def make(max_jacobians=None, z=z):
            return Problem(net, h0, ut, z, max_jacobians)

        check = make()
        c0 = check.cost(x0)
        c_ivnn_final = check.cost(np.array(crit["params_final"], dtype=float))
        d0 = rel(c0, crit["cost_start"])
        d1 = rel(c_ivnn_final, crit["cost_final"])
        fd = check_jacobian(check, x0)
        print(
            f"{name}: cost at phi0 {c0:.12e} (ivnn {crit['cost_start']:.12e}, rel {d0:.1e}); "
            f"at ivnn's final phi rel {d1:.1e}; Jacobian vs central differences {fd:.1e}"
        )
        assert d0 <= 1e-9, f"{name}: cost at phi0 differs from ivnn's by {d0:e}"
        # At ivnn's final point the IV cost is some 1e-9 of the terms it is summed from
        # (4e-4 -> 1e-9 in 300 iterations), so rounding alone moves it by about 1e-9.
        assert d1 <= 1e-6, f"{name}: cost at ivnn's final phi differs by {d1:e}"
        assert fd <= 1e-6, f"{name}: Jacobian differs from finite differences by {fd:e}"

        runs = [timed_run(make, x0) for _ in range(RUNS)]
        ms = [wall * 1e3 / its for wall, its, *_ in runs]
        med = statistics.median(ms)
        # The run whose time is the median gives the split (all runs take the same path).
        wall, its, x, prob, status = runs[ms.index(med)]
        pts = prob.jac_points
        repeats = sum(np.array_equal(a, b) for a, b in zip(pts, pts[1:]))
        cost = make().cost(x)
        print(
            f"    SciPy {med:.2f} ms/iter (runs {'/'.join(f'{v:.2f}' for v in ms)}), "
            f"{its} iterations ({status}), {prob.nfev} function and {prob.njev} Jacobian "
            f"evaluations ({repeats} at a repeated point), cost {c0:.6e} -> {cost:.6e}"
        )
        print(
            f"    per iteration: fun {prob.t_fun * 1e3 / its:.2f} ms "
            f"({prob.nfev / its:.2f} calls), jac {prob.t_jac * 1e3 / its:.2f} ms, "
            f"MINPACK and wrappers {(wall - prob.t_fun - prob.t_jac) * 1e3 / its:.2f} ms"
        )
        rows.append((name, crit["ms_per_iteration"], med, crit["cost_final"], cost))

    print()
    print(
        "| criterion | ivnn ms/it | SciPy ms/it | ratio "
        "| ivnn cost after 300 | SciPy cost after 300 |"
    )
    print("| --- | ---: | ---: | ---: | ---: | ---: |")
    for name, a, b, ca, cb in rows:
        print(f"| {name.upper()} | {a:.2f} | {b:.2f} | {b / a:.1f}x | {ca:.6e} | {cb:.6e} |")


if __name__ == "__main__":
    main()
