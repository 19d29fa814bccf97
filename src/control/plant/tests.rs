//! The plant's forward solve against its inverse form, term by term.
use super::*;

fn plant() -> StribeckPlant {
    StribeckPlant::new(PlantParams::default(), 1e-3).unwrap()
}

#[test]
fn forward_solve_inverts_the_inverse_form() {
    let p = plant();
    // Random-ish histories and forces spanning the friction hump.
    for i in 0..2000 {
        let t = i as f64 * 0.37;
        let y2 = 0.1 * t.sin();
        let y1 = y2 + 1e-3 * (0.8 * (1.3 * t).cos());
        let u = 12.0 * (0.7 * t).sin();
        let y = p.solve_output(u, y1, y2).unwrap();
        let back = p.inverse(y, y1, y2);
        assert!((back - u).abs() <= 1e-9 * (1.0 + u.abs()), "{back} vs {u}");
    }
}

/// A real axis' plant (the linear_axis preset's) with a Stribeck hump too: every
/// term set.
fn axis() -> StribeckPlant {
    let mut params = crate::control::preset::Preset::LinearAxis.spec().plant;
    params.c2 = 180.0;
    params.alpha = 20.0;
    StribeckPlant::new(params, 1e-3).unwrap()
}

#[test]
fn forward_solve_inverts_the_inverse_form_with_every_term() {
    let p = axis();
    let mut worst = (0.0f64, 0.0f64);
    for i in 0..4000 {
        let t = i as f64 * 0.37;
        let y2 = 0.1 * t.sin();
        // Velocities through zero both ways, up to 0.5 m/s.
        let y1 = y2 + 1e-3 * 0.5 * (1.3 * t).cos();
        let y = y1 + 1e-3 * 0.5 * (1.7 * t).cos();
        // Output -> force -> output, and force -> output -> force.
        let u = p.inverse(y, y1, y2);
        let back = p.solve_output(u, y1, y2).unwrap();
        worst.0 = worst.0.max((back - y).abs());
        let f = 400.0 * (0.7 * t).sin();
        let yf = p.solve_output(f, y1, y2).unwrap();
        worst.1 = worst
            .1
            .max((p.inverse(yf, y1, y2) - f).abs() / (1.0 + f.abs()));
    }
    assert!(worst.0 <= 1e-12, "y off by {:e} m", worst.0);
    // The force goes through m / ts^2 = 9.5e7 N/m: one ulp of y is ~1e-9 N.
    assert!(worst.1 <= 1e-9, "u off by {:e} relative", worst.1);
}

#[test]
fn the_further_terms_enter_as_documented() {
    let p = axis();
    // At rest (y = y1 = y2) only offset and ripple remain.
    for y in [0.0, 0.005, 0.013] {
        let expect = -3.0 + 2.0 * (std::f64::consts::TAU * y / 0.02).sin();
        assert!((p.inverse(y, y, y) - expect).abs() < 1e-12);
    }
    // Viscous by direction, Coulomb saturated at high speed, no hump there.
    let v: f64 = 0.4;
    let hump = 30.0 * v / (20.0 * v).cosh();
    assert!((p.friction(v) - (150.0 * v + hump + 21.0 * (v / 1e-3).tanh())).abs() < 1e-9);
    assert!((p.friction(-v) - (-225.0 * v - hump - 21.0)).abs() < 1e-9);
    for v in [-0.3, -1e-3, 2e-4, 0.2] {
        let h = 1e-7;
        let fd = (p.friction(v + h) - p.friction(v - h)) / (2.0 * h);
        assert!(
            (fd - p.friction_slope(v)).abs() < 1e-4 * (1.0 + fd.abs()),
            "{v}"
        );
    }
    let r = Ripple {
        amplitude: 2.0,
        period: 0.02,
    };
    let (y, h) = (0.0031, 1e-7);
    assert!(((r.force(y + h) - r.force(y - h)) / (2.0 * h) - r.stiffness(y)).abs() < 1e-5);
}

#[test]
fn absent_terms_read_and_write_as_the_papers_plant() {
    let old: PlantParams =
        serde_json::from_str(r#"{"m":5.0,"c1":1.0,"c2":20.0,"alpha":2.5}"#).unwrap();
    assert_eq!(old, PlantParams::default());
    assert_eq!(
        serde_json::to_string(&old).unwrap(),
        r#"{"m":5.0,"c1":1.0,"c2":20.0,"alpha":2.5}"#
    );
}

#[test]
fn friction_is_odd_and_matches_the_formula() {
    let p = plant();
    for v in [-0.5, -0.1, 0.0, 0.05, 0.3] {
        assert_eq!(p.friction(-v), -p.friction(v));
        let expect = v + 19.0 * v / (2.5 * v).cosh();
        assert!((p.friction(v) - expect).abs() < 1e-15);
    }
}

#[test]
fn friction_slope_matches_central_difference() {
    let p = plant();
    for v in [-0.7, -0.2, 0.0, 0.1, 0.4, 1.3] {
        let h = 1e-6;
        let fd = (p.friction(v + h) - p.friction(v - h)) / (2.0 * h);
        assert!((fd - p.friction_slope(v)).abs() < 1e-7);
    }
}

#[test]
fn rejects_nonphysical_parameters() {
    let pp = PlantParams {
        m: 0.0,
        ..PlantParams::default()
    };
    assert!(matches!(
        StribeckPlant::new(pp, 1e-3),
        Err(PlantError::Invalid { field: "m", .. })
    ));
    let pp = PlantParams {
        c2: f64::NAN,
        ..PlantParams::default()
    };
    assert!(matches!(
        StribeckPlant::new(pp, 1e-3),
        Err(PlantError::Invalid { field: "c2", .. })
    ));
    assert!(StribeckPlant::new(PlantParams::default(), 0.0).is_err());
    let field = |pp: PlantParams| match StribeckPlant::new(pp, 1e-3) {
        Err(PlantError::Invalid { field, .. }) => field,
        other => panic!("{other:?}"),
    };
    let d = PlantParams::default;
    assert_eq!(
        field(PlantParams {
            coulomb: -1.0,
            ..d()
        }),
        "coulomb"
    );
    assert_eq!(
        field(PlantParams {
            coulomb_eps: 0.0,
            ..d()
        }),
        "coulomb_eps"
    );
    assert_eq!(
        field(PlantParams {
            c1_neg: Some(f64::INFINITY),
            ..d()
        }),
        "c1_neg"
    );
    let ripple = |amplitude, period| PlantParams {
        ripple: Some(Ripple { amplitude, period }),
        ..d()
    };
    assert_eq!(field(ripple(1.0, 0.0)), "ripple/period");
    assert_eq!(field(ripple(1e9, 1e-3)), "ripple/amplitude");
    assert!(StribeckPlant::new(ripple(2.0, 0.02), 1e-3).is_ok());
}
