//! The closed loop against hand-driven plants and the paper's loop.
use super::*;
use crate::control::ControllerSpec;
use crate::control::simulation::SimulationSpec;

/// The paper's loop with some force noise and a feedforward that is half the true
/// inverse (so plant input, controller and feedforward all matter).
fn noisy_paper(delay: usize) -> (SimulationSpec, Vec<f64>, Vec<f64>) {
    let mut spec = SimulationSpec::default();
    spec.disturbance.sigma = 0.005;
    spec.seed = 4;
    spec.delay = delay;
    let cl = spec.closed_loop().unwrap();
    let r = spec.reference().unwrap();
    let f = cl
        .plant
        .inverse_sequence(&r)
        .iter()
        .map(|v| 0.5 * v)
        .collect();
    (spec, r, f)
}

#[test]
fn delay_shifts_the_plant_input_by_exactly_delay_samples() {
    for delay in [1, 2, 5] {
        let (spec, r, f) = noisy_paper(delay);
        let cl = spec.closed_loop().unwrap();
        let sig = cl.simulate(&r, Some(&f), 0.005, 4).unwrap();
        // By hand: the plant driven by the logged u + f shifted by `delay`, plus d(k).
        let (mut y1, mut y2) = (0.0, 0.0);
        for k in 0..r.len() {
            let applied = if k >= delay {
                sig.u[k - delay] + sig.f[k - delay]
            } else {
                0.0
            };
            let yk = cl.plant.solve_output(applied + sig.d[k], y1, y2).unwrap();
            assert_eq!(yk.to_bits(), sig.y[k].to_bits(), "delay {delay}, k {k}");
            (y2, y1) = (y1, yk);
        }
        // And it is another run than without delay.
        let none = noisy_paper(0).0.closed_loop().unwrap();
        assert_ne!(none.simulate(&r, Some(&f), 0.005, 4).unwrap().y, sig.y);
    }
}

#[test]
fn an_open_loop_delay_is_the_feedforward_shifted_by_hand() {
    // No feedback (C = 0): the delayed run must equal the undelayed run of the
    // feedforward shifted by `delay` samples, to the bit.
    let (mut spec, r, f) = noisy_paper(3);
    spec.controller = ControllerSpec {
        num: Some(vec![0.0]),
        den: Some(vec![1.0, 0.0]),
        ..ControllerSpec::default()
    };
    let delayed = spec.closed_loop().unwrap().simulate(&r, Some(&f), 0.005, 4);
    spec.delay = 0;
    let mut shifted = vec![0.0; 3];
    shifted.extend_from_slice(&f[..f.len() - 3]);
    let by_hand = spec
        .closed_loop()
        .unwrap()
        .simulate(&r, Some(&shifted), 0.005, 4);
    assert_eq!(delayed.unwrap().y, by_hand.unwrap().y);
}

#[test]
fn the_measured_output_lies_on_the_encoders_grid_and_feeds_the_controller() {
    let q = 1e-6;
    let mut spec = SimulationSpec::default();
    spec.sensor.quantization = q;
    let cl = spec.closed_loop().unwrap();
    let r = spec.reference().unwrap();
    let sig = cl.simulate(&r, None, 0.0, 0).unwrap();
    for &y in &sig.y {
        assert_eq!(y, q * (y / q).round(), "{y} is off the grid");
    }
    assert!(sig.y.iter().any(|&y| y != 0.0));
    // The controller saw the quantized y: u = C (r - y_measured).
    let e: Vec<f64> = r.iter().zip(&sig.y).map(|(r, y)| r - y).collect();
    assert_eq!(crate::control::paper_controller().simulate(&e), sig.u);
    // Near the exact loop, off it by the encoder's error.
    let exact = SimulationSpec::default().run(None).unwrap();
    let dev = exact
        .y
        .iter()
        .zip(&sig.y)
        .fold(0.0f64, |m, (a, b)| m.max((a - b).abs()));
    assert!(dev > 0.0 && dev < 1e-4, "{dev}");
    assert_eq!(quantize(0.34, 0.0), 0.34);
    assert_eq!(quantize(7.4e-6, 1e-6), 7e-6);
}

#[test]
fn a_feedback_with_feedthrough_needs_a_delay() {
    let (mut spec, r, _) = noisy_paper(0);
    spec.controller = crate::control::preset::cascade(160.0, 243.0, 1e-3, 10.0, 35.0);
    assert_eq!(spec.closed_loop().unwrap_err().field, "/controller/c_y/num");
    spec.delay = 1;
    let mut cl = spec.closed_loop().unwrap();
    assert!(cl.simulate(&r, None, 0.0, 0).is_ok());
    cl.delay = 0;
    assert_eq!(
        cl.simulate(&r, None, 0.0, 0).unwrap_err(),
        LoopError::ControllerNotStrictlyProper
    );
}
