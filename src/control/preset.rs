//! Named simulation settings that resemble a real machine (`docs/defaults.md#presets`):
//! a starting point a request can name and override field by field at the top level.

use serde::{Deserialize, Serialize};

use super::controller::{ControllerSpec, ZInverseTf};
use super::plant::{PlantParams, Ripple};
use super::reference::Segment;
use super::simulation::{
    DisturbanceSpec, PlannedReference, ReferenceSpec, SensorSpec, SimulationSpec,
};

/// A named machine.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Preset {
    /// A 1 kHz linear positioning axis of about 95 kg on a linear motor, with the
    /// features of a public identification benchmark's log: asymmetric viscous and Coulomb
    /// friction, an offset force, cogging, a quantizing encoder, two samples of input delay
    /// and a saturated P/PD cascade.
    LinearAxis,
}

/// The linear axis' sample time, s.
pub const LINEAR_AXIS_TS: f64 = 1e-3;
/// Its position loop gain kp, 1/s (position error to velocity setpoint).
pub const LINEAR_AXIS_KP: f64 = 160.0;
/// Its velocity loop gain kv, V/(m/s).
pub const LINEAR_AXIS_KV: f64 = 243.0;
/// Its drive's output limit, V.
pub const LINEAR_AXIS_SATURATION: f64 = 10.0;
/// Its drive gain, N/V.
pub const LINEAR_AXIS_GAIN: f64 = 35.0;

/// The P/PD cascade `v = kv (kp (r - y) - dy/dt)` with `dy/dt` a backward difference, as
/// a two-degree-of-freedom controller: `C_r = kv kp`, `C_y = kv kp + kv (1 - z^-1) / ts`
/// (V per m), saturated at `saturation` V, `gain` N/V.
pub fn cascade(kp: f64, kv: f64, ts: f64, saturation: f64, gain: f64) -> ControllerSpec {
    ControllerSpec {
        c_r: Some(ZInverseTf {
            num: vec![kv * kp],
            den: vec![1.0],
        }),
        c_y: Some(ZInverseTf {
            num: vec![kv * kp + kv / ts, -kv / ts],
            den: vec![1.0],
        }),
        saturation: Some(saturation),
        gain: Some(gain),
        ..ControllerSpec::default()
    }
}

impl Preset {
    /// The preset's complete settings (seed 0) at its own sample time.
    pub fn spec(self) -> SimulationSpec {
        self.spec_at(None)
    }

    /// The settings at sample time `ts` (s) when given: the controller's discrete
    /// coefficients (the backward difference) follow it.
    pub fn spec_at(self, ts: Option<f64>) -> SimulationSpec {
        match self {
            Preset::LinearAxis => linear_axis(ts.unwrap_or(LINEAR_AXIS_TS)),
        }
    }
}

fn linear_axis(ts: f64) -> SimulationSpec {
    let plant = PlantParams {
        m: 95.0,
        c1: 150.0,
        c1_neg: Some(225.0),
        // c2 = c1 and alpha = 0: no Stribeck hump, plain viscous friction by direction.
        c2: 150.0,
        alpha: 0.0,
        coulomb: 21.0,
        coulomb_eps: 1e-3,
        offset: -3.0,
        ripple: Some(Ripple {
            amplitude: 2.0,
            period: 0.02,
        }),
    };
    // Moves of several lengths both ways within [0, 0.25] m: short ones stay slow, long ones
    // reach vmax, so the log spans the velocities friction is identified over.
    let moves = [
        0.25, -0.1, -0.15, 0.05, 0.15, -0.2, 0.02, 0.1, -0.05, 0.13, -0.2, 0.05, -0.05, 0.25,
        -0.03, -0.12, 0.08, -0.18, 0.2, -0.2,
    ];
    let mut segments = vec![Segment::Dwell(0.5)];
    for (i, m) in moves.into_iter().enumerate() {
        segments.push(Segment::Move(m));
        segments.push(Segment::Dwell(if i % 2 == 0 { 0.8 } else { 0.4 }));
    }
    SimulationSpec {
        ts,
        seed: 0,
        plant,
        controller: cascade(
            LINEAR_AXIS_KP,
            LINEAR_AXIS_KV,
            ts,
            LINEAR_AXIS_SATURATION,
            LINEAR_AXIS_GAIN,
        ),
        // White force noise of 0.5 N (drive current noise), beside the encoder's
        // quantization noise.
        disturbance: DisturbanceSpec {
            num: vec![1.0],
            den: vec![1.0],
            sigma: 0.5,
        },
        reference: ReferenceSpec::Planned(PlannedReference {
            segments,
            vmax: 0.3,
            amax: 2.0,
            jmax: 60.0,
            smax: 4000.0,
        }),
        sensor: SensorSpec { quantization: 5e-8 },
        delay: 2,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn peak(v: impl Iterator<Item = f64>) -> f64 {
        v.fold(0.0, |m, x| m.max(x.abs()))
    }

    #[test]
    fn the_linear_axis_tracks_its_moves_without_saturating() {
        let mut spec = Preset::LinearAxis.spec();
        spec.seed = 1;
        let sig = spec.run(None).unwrap();
        let n = sig.u.len();
        let r = spec.reference().unwrap();
        let (lo, hi) = r
            .iter()
            .fold((0.0f64, 0.0f64), |(a, b), &x| (a.min(x), b.max(x)));
        let emax = peak(sig.r.iter().zip(&sig.y).map(|(r, y)| r - y));
        let umax = peak(sig.u.iter().copied());
        let limit = LINEAR_AXIS_GAIN * LINEAR_AXIS_SATURATION;
        let saturated = sig.u.iter().filter(|u| u.abs() >= limit).count();
        println!(
            "linear_axis: N = {n}, r in [{lo}, {hi}] m, max |r - y| = {emax:.3e} m, max |u| = {umax:.1} N (limit {limit} N, {saturated} samples at it), rms u = {:.2} N",
            (sig.u.iter().map(|u| u * u).sum::<f64>() / n as f64).sqrt()
        );
        assert!((15_000..=30_000).contains(&n), "N = {n}");
        assert!(lo >= -1e-12 && (hi - 0.25).abs() < 1e-9);
        // A P position loop lags by about v / kp (1.9 mm at 0.3 m/s).
        assert!(emax < 3e-3, "max |e| = {emax}");
        assert_eq!(saturated, 0, "max |u| = {umax}");
        assert!(umax > 0.5 * limit, "the moves should use the drive: {umax}");
        // Ends at rest near its target, to the static error offset and Coulomb leave.
        assert!((sig.y[n - 1] - sig.r[n - 1]).abs() < 1e-4);
        // Every sample on the encoder's grid.
        let q = 5e-8;
        assert!(sig.y.iter().all(|&y| y == q * (y / q).round()));
    }

    #[test]
    fn the_linear_axis_plant_takes_the_logged_force_two_samples_late() {
        // Without the encoder, the plant's inverse form of y returns u(k - 2) + d(k).
        let mut spec = Preset::LinearAxis.spec();
        spec.sensor.quantization = 0.0;
        spec.seed = 5;
        let sig = spec.run(None).unwrap();
        let back = spec.closed_loop().unwrap().plant.inverse_sequence(&sig.y);
        let scale = peak(sig.u.iter().copied());
        for (k, b) in back.iter().enumerate().skip(2) {
            let input = sig.u[k - 2] + sig.d[k];
            assert!((b - input).abs() <= 1e-7 * scale, "k {k}");
        }
    }

    #[test]
    fn a_lower_limit_saturates_the_drive_at_gain_times_limit() {
        let mut spec = Preset::LinearAxis.spec();
        spec.controller = cascade(LINEAR_AXIS_KP, LINEAR_AXIS_KV, LINEAR_AXIS_TS, 3.0, 35.0);
        let sig = spec.run(None).unwrap();
        let at = sig.u.iter().filter(|u| u.abs() == 105.0).count();
        assert!(sig.u.iter().all(|u| u.abs() <= 105.0));
        assert!(at > 10, "{at} samples at the limit");
    }

    #[test]
    fn the_cascade_is_the_p_pd_law() {
        // u(k) = gain kv (kp (r - y) - (y(k) - y(k-1)) / ts) for small signals.
        let c = cascade(160.0, 243.0, 1e-3, 10.0, 35.0).build().unwrap();
        let mut s = c.start();
        let mut y1 = 0.0;
        for k in 0..50 {
            let (r, y) = (1e-5 * k as f64, 0.8e-5 * k as f64 + 1e-6 * (k as f64).sin());
            let u = s.step(r, y);
            let expect = 35.0 * 243.0 * (160.0 * (r - y) - (y - y1) / 1e-3);
            assert!(
                (u - expect).abs() <= 1e-9 * (1.0 + expect.abs()),
                "{u} vs {expect}"
            );
            y1 = y;
        }
    }
}
