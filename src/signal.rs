//! Signal conditioning of logged data before identification: the zero-phase low-pass
//! prefilter that identification practice applies to double-differenced encoder data
//! (`preprocess: {lowpass_hz}`), and the integer sample shift that aligns two recordings of
//! one reference (a logger starts when it starts). No HTTP, no storage: plain sequences in,
//! plain sequences out.

use crate::control::TransferFunction;

/// A second-order Butterworth low-pass with its -3 dB point at `cutoff_hz` (Hz), sampled
/// at `ts` (s), by the bilinear transform with the cutoff prewarped, so the digital filter
/// has |H| = 1/sqrt(2) exactly at `cutoff_hz`. `None` unless `0 < cutoff_hz < 1/(2 ts)`.
pub fn butterworth2(ts: f64, cutoff_hz: f64) -> Option<TransferFunction> {
    let nyquist = 0.5 / ts;
    if !(ts > 0.0 && cutoff_hz > 0.0 && cutoff_hz < nyquist) {
        return None;
    }
    let k = (std::f64::consts::PI * cutoff_hz * ts).tan();
    let s2 = std::f64::consts::SQRT_2;
    let norm = 1.0 / (1.0 + s2 * k + k * k);
    let b0 = k * k * norm;
    let num = vec![b0, 2.0 * b0, b0];
    let den = vec![
        1.0,
        2.0 * (k * k - 1.0) * norm,
        (1.0 - s2 * k + k * k) * norm,
    ];
    TransferFunction::new(num, den).ok()
}

/// Samples of odd reflection at each end of a zero-phase run: enough for the filter's
/// transient (a few time constants of `cutoff_hz`) to die out before the data begin.
fn pad_length(n: usize, ts: f64, cutoff_hz: f64) -> usize {
    let settle = (4.0 / (cutoff_hz * ts)).ceil() as usize;
    settle.max(12).min(n.saturating_sub(1))
}

/// Runs `tf` over `x` from a steady state at `x[0]` (the output starts at the DC gain
/// times `x[0]`, with no start-up transient).
fn run_from_steady_state(tf: &TransferFunction, x: &[f64]) -> Vec<f64> {
    let mut f = tf.filter();
    let Some(&x0) = x.first() else {
        return Vec::new();
    };
    // A stable filter settles on a constant input; 4096 steps are far beyond the
    // settling time of any cutoff `butterworth2` accepts at the pad lengths used here.
    for _ in 0..4096 {
        f.step(x0);
    }
    x.iter().map(|&v| f.step(v)).collect()
}

/// `x` low-passed at `cutoff_hz` (Hz) with no phase shift: the second-order Butterworth of
/// [`butterworth2`] run forward, then backward (so the magnitude is |H|^2: 1/2 at the
/// cutoff, and the phase is zero at every frequency), with odd reflections of `x` at both
/// ends so the edges keep their level and slope. `None` for a cutoff [`butterworth2`]
/// refuses or fewer than 2 samples.
pub fn lowpass_zero_phase(x: &[f64], ts: f64, cutoff_hz: f64) -> Option<Vec<f64>> {
    let tf = butterworth2(ts, cutoff_hz)?;
    let n = x.len();
    if n < 2 {
        return None;
    }
    let pad = pad_length(n, ts, cutoff_hz);
    let (first, last) = (x[0], x[n - 1]);
    let mut ext = Vec::with_capacity(n + 2 * pad);
    ext.extend((1..=pad).rev().map(|i| 2.0 * first - x[i]));
    ext.extend_from_slice(x);
    ext.extend((1..=pad).map(|i| 2.0 * last - x[n - 1 - i]));
    let mut fwd = run_from_steady_state(&tf, &ext);
    fwd.reverse();
    let mut back = run_from_steady_state(&tf, &fwd);
    back.reverse();
    Some(back[pad..pad + n].to_vec())
}

/// The integer shift `s` (samples, `|s| <= max_shift`) that best aligns `other` to `base`:
/// `other[k + s]` is compared with `base[k]` over the samples both have, and the shift with
/// the smallest mean squared difference wins (ties: the smallest `|s|`, then the negative
/// one). Returns the shift and the root mean square difference there (in the signals'
/// unit), or `None` when no shift leaves an overlap of at least half of the shorter signal.
pub fn best_shift(base: &[f64], other: &[f64], max_shift: usize) -> Option<(isize, f64)> {
    let min_overlap = base.len().min(other.len()).div_ceil(2).max(1);
    let mut best: Option<(isize, f64)> = None;
    let m = max_shift as isize;
    let mut shifts: Vec<isize> = (-m..=m).collect();
    shifts.sort_by_key(|s| (s.abs(), *s));
    for s in shifts {
        let (lo, hi) = overlap(base.len(), other.len(), s);
        if hi <= lo || hi - lo < min_overlap {
            continue;
        }
        let sse: f64 = (lo..hi)
            .map(|k| {
                let d = other[(k as isize + s) as usize] - base[k];
                d * d
            })
            .sum();
        let rms = (sse / (hi - lo) as f64).sqrt();
        if rms.is_finite() && best.is_none_or(|(_, b)| rms < b) {
            best = Some((s, rms));
        }
    }
    best
}

/// The samples `k` of `base` (length `nb`) for which `other[k + s]` exists (length `no`).
fn overlap(nb: usize, no: usize, s: isize) -> (usize, usize) {
    let lo = (-s).max(0) as usize;
    let hi = (no as isize - s).clamp(0, nb as isize) as usize;
    (lo, hi)
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f64::consts::PI;

    const TS: f64 = 1e-3;

    fn sine(n: usize, hz: f64) -> Vec<f64> {
        (0..n)
            .map(|k| (2.0 * PI * hz * k as f64 * TS).sin())
            .collect()
    }

    /// The amplitude of `y` against the unit sine `x` of the same frequency in the middle
    /// half, by least squares on `x` (a phase shift would leave a residual).
    fn gain_and_residual(x: &[f64], y: &[f64]) -> (f64, f64) {
        let n = x.len();
        let (a, b) = (n / 4, 3 * n / 4);
        let xy: f64 = (a..b).map(|k| x[k] * y[k]).sum();
        let xx: f64 = (a..b).map(|k| x[k] * x[k]).sum();
        let g = xy / xx;
        let res: f64 = (a..b).map(|k| (y[k] - g * x[k]).powi(2)).sum::<f64>() / xx;
        (g, res.sqrt())
    }

    #[test]
    fn butterworth_has_unit_dc_gain_and_half_power_at_the_cutoff() {
        let tf = butterworth2(TS, 50.0).unwrap();
        let dc = tf.num.iter().sum::<f64>() / tf.den.iter().sum::<f64>();
        assert!((dc - 1.0).abs() < 1e-14, "{dc}");
        // |H(e^{jw})| at the cutoff from the coefficients.
        let w = 2.0 * PI * 50.0 * TS;
        let eval = |c: &[f64]| {
            let (mut re, mut im) = (0.0, 0.0);
            for (i, &ci) in c.iter().enumerate() {
                re += ci * (-(w * i as f64)).cos();
                im += ci * (-(w * i as f64)).sin();
            }
            (re * re + im * im).sqrt()
        };
        let mag = eval(&tf.num) / eval(&tf.den);
        assert!((mag - 0.5f64.sqrt()).abs() < 1e-12, "{mag}");
        assert!(butterworth2(TS, 500.0).is_none());
        assert!(butterworth2(TS, 0.0).is_none());
    }

    #[test]
    fn zero_phase_gain_is_the_squared_butterworth_with_no_phase() {
        let n = 4000;
        for hz in [1.0, 20.0, 50.0, 200.0] {
            // |H|^2 of the bilinear Butterworth: 1 / (1 + (tan(pi f ts) / tan(pi fc ts))^4).
            let ratio = (PI * hz * TS).tan() / (PI * 50.0 * TS).tan();
            let want = 1.0 / (1.0 + ratio.powi(4));
            let tol = 1e-4 * want.max(1e-2);
            let x = sine(n, hz);
            let y = lowpass_zero_phase(&x, TS, 50.0).unwrap();
            let (g, res) = gain_and_residual(&x, &y);
            assert!((g - want).abs() < tol, "{hz} Hz: gain {g}, want {want}");
            // No phase shift: y is a multiple of x, nothing in quadrature.
            assert!(res < 1e-4, "{hz} Hz: residual {res}");
        }
    }

    #[test]
    fn zero_phase_keeps_constants_and_ramps_to_the_edges() {
        let c = vec![3.5; 500];
        let y = lowpass_zero_phase(&c, TS, 20.0).unwrap();
        assert!(y.iter().all(|v| (v - 3.5).abs() < 1e-12));
        // A ramp is odd about each end point, so the odd reflections keep it a ramp.
        let ramp: Vec<f64> = (0..500).map(|k| 0.2 * k as f64).collect();
        let y = lowpass_zero_phase(&ramp, TS, 20.0).unwrap();
        let worst = y
            .iter()
            .zip(&ramp)
            .map(|(a, b)| (a - b).abs())
            .fold(0.0, f64::max);
        // Up to 100 in value: what is left of the start-up transient after the pad.
        assert!(worst < 1e-6, "{worst}");
    }

    #[test]
    fn the_impulse_response_is_symmetric() {
        let mut x = vec![0.0; 401];
        x[200] = 1.0;
        let y = lowpass_zero_phase(&x, TS, 30.0).unwrap();
        for i in 1..150 {
            assert!((y[200 - i] - y[200 + i]).abs() < 1e-12, "{i}");
        }
        let area: f64 = y.iter().sum();
        assert!((area - 1.0).abs() < 1e-9, "{area}");
    }

    #[test]
    fn best_shift_finds_a_known_shift_and_its_difference() {
        let base: Vec<f64> = (0..1000)
            .map(|k| (k as f64 * 0.01).sin() + 0.3 * (k as f64 * 0.037).cos())
            .collect();
        for s in [-7isize, 0, 4] {
            // other[k + s] = base[k]
            let other: Vec<f64> = (0..1000)
                .map(|j| {
                    let k = j as isize - s;
                    let k = k.clamp(0, 999) as usize;
                    base[k] + 1e-3
                })
                .collect();
            let (found, rms) = best_shift(&base, &other, 10).unwrap();
            assert_eq!(found, s);
            assert!((rms - 1e-3).abs() < 1e-9, "{rms}");
        }
        assert!(best_shift(&base[..4], &base[..4], 10).is_some());
        assert_eq!(best_shift(&[], &base, 3), None);
    }
}
