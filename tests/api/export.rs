//! The feedforward exported as C and Python (`GET /v1/jobs/{id}/model.c`, `model.py`,
//! `ivnn export`): the C file compiles with `cc -std=c99 -Wall -Werror` on its own, and it
//! and the Python module reproduce `POST /v1/models/evaluate` on 10,000 reference samples
//! to 1e-12 relative, for a trained v1 model, a trained physics-guided v2 model and a
//! hand-written v2 document with every basis function. Jobs that have not succeeded
//! answer `409`, unknown jobs `404`.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Duration;

use crate::common::bodies::{long_job, small_ls_job, tiny_sim};
use crate::common::{Server, TestApp, temp_dir};
use serde_json::{Value, json};

const LIMIT: Duration = Duration::from_secs(300);

/// The reference the exports are run on: 10,000 samples (10 s at 1 ms) of a slow 1 cm
/// stroke with a faster ripple, m.
fn reference() -> Vec<f64> {
    (0..10_000)
        .map(|k| {
            let t = k as f64;
            0.005 * (1.0 - (std::f64::consts::TAU * t / 4000.0).cos())
                + 0.001 * (std::f64::consts::TAU * t / 700.0).sin()
        })
        .collect()
}

/// What the service says: `POST /v1/models/evaluate` on `model` (`{"job_id": ..}` or
/// `{"model": ..}`).
fn evaluate(s: &Server, mut model: Value, r: &[f64]) -> Vec<f64> {
    model["r"] = json!(r);
    let resp = s.post("/v1/models/evaluate", &model);
    assert_eq!(resp.status, 200, "{}", resp.text());
    serde_json::from_value(resp.json()["f"].clone()).unwrap()
}

/// Largest `|a - b| / |b|` over the samples, and largest `|a - b| / max|b|`.
fn errors(got: &[f64], want: &[f64]) -> (f64, f64) {
    assert_eq!(got.len(), want.len());
    let scale = want.iter().fold(0.0f64, |m, v| m.max(v.abs()));
    let mut worst = (0.0f64, 0.0f64);
    for (a, b) in got.iter().zip(want) {
        let d = (a - b).abs();
        worst.0 = worst.0.max(if d == 0.0 { 0.0 } else { d / b.abs() });
        worst.1 = worst.1.max(d / scale);
    }
    worst
}

/// The C file's `ivnn_ff_tanh` against the service's `tanh`, bit for bit, on `xs`.
fn check_c_tanh(dir: &Path, source: &str) {
    let xs: Vec<f64> = (-60_000..=60_000)
        .map(|i| i as f64 * 4e-4)
        .chain([
            0.625, -0.625, 22.0, -22.0, 22.000001, 1e-300, -0.0, 0.0, 44.0,
        ])
        .collect();
    let driver = "#include <stdio.h>\n#include \"model.c\"\nint main(void)\n{\n    double x;\n    \
                  while (scanf(\"%lf\", &x) == 1) {\n        printf(\"%a\\n\", ivnn_ff_tanh(x));\n    }\n    return 0;\n}\n";
    std::fs::write(dir.join("model.c"), source).unwrap();
    std::fs::write(dir.join("tanh.c"), driver).unwrap();
    let out = Command::new("cc")
        .current_dir(dir)
        .args([
            "-std=c99", "-Wall", "-Werror", "-O2", "tanh.c", "-o", "tanh", "-lm",
        ])
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let input: String = xs.iter().map(|x| format!("{x:e}\n")).collect();
    std::fs::write(dir.join("x.txt"), input).unwrap();
    let out = Command::new("sh")
        .current_dir(dir)
        .args(["-c", "./tanh < x.txt"])
        .output()
        .unwrap();
    let text = String::from_utf8(out.stdout).unwrap();
    let mut n = 0;
    for (x, line) in xs.iter().zip(text.lines()) {
        let want = ivnn::nn::network::tanh(*x);
        let got = parse_hex(line);
        assert_eq!(
            got.to_bits(),
            want.to_bits(),
            "tanh({x:e}): C {line}, service {want:e}"
        );
        n += 1;
    }
    assert_eq!(n, xs.len());
}

/// A C `%a` hexadecimal float (`0x1.8p-3`, `-0x0p+0`) as f64.
fn parse_hex(s: &str) -> f64 {
    let (neg, s) = s.strip_prefix('-').map_or((false, s), |r| (true, r));
    let s = s.strip_prefix("0x").unwrap();
    let (mant, exp) = s.split_once('p').unwrap();
    let (int, frac) = mant.split_once('.').unwrap_or((mant, ""));
    let mut m = u64::from_str_radix(int, 16).unwrap() as f64;
    let mut scale = 1.0 / 16.0;
    for c in frac.chars() {
        m += c.to_digit(16).unwrap() as f64 * scale;
        scale /= 16.0;
    }
    let v = m * 2f64.powi(exp.parse().unwrap());
    if neg { -v } else { v }
}

fn have(tool: &str) -> bool {
    Command::new(tool)
        .arg("--version")
        .output()
        .is_ok_and(|o| o.status.success())
}

/// The driver that runs the exported file: reads r from argv[1], writes F(r) with 17
/// digits, then resets and writes the first 100 samples again.
const DRIVER: &str = r#"#include <stdio.h>
#include "model.c"
int main(int argc, char **argv)
{
    static double r[20000];
    int n = 0, k;
    ivnn_ff_state s;
    FILE *in = fopen(argv[1], "r");
    if (argc < 2 || in == NULL) {
        return 2;
    }
    while (n < 20000 && fscanf(in, "%lf", &r[n]) == 1) {
        ++n;
    }
    fclose(in);
    ivnn_ff_reset(&s);
    for (k = 0; k < n; ++k) {
        printf("%.17g\n", ivnn_ff_step(&s, r[k]));
    }
    ivnn_ff_reset(&s);
    for (k = 0; k < 100 && k < n; ++k) {
        printf("%.17g\n", ivnn_ff_step(&s, r[k]));
    }
    return 0;
}
"#;

/// Compiles `source` (alone, then with the driver) and runs it on `r`: F(r), and F again
/// for the first 100 samples after a reset.
fn run_c(dir: &Path, source: &str, r: &[f64]) -> (Vec<f64>, Vec<f64>) {
    std::fs::write(dir.join("model.c"), source).unwrap();
    std::fs::write(dir.join("driver.c"), DRIVER).unwrap();
    let text: String = r.iter().map(|v| format!("{v:e}\n")).collect();
    std::fs::write(dir.join("r.txt"), text).unwrap();
    let cc = |args: &[&str]| {
        let out = Command::new("cc")
            .current_dir(dir)
            .args(["-std=c99", "-Wall", "-Werror"])
            .args(args)
            .output()
            .unwrap();
        assert!(
            out.status.success(),
            "cc {args:?}: {}",
            String::from_utf8_lossy(&out.stderr)
        );
    };
    cc(&["-Wextra", "-pedantic", "-c", "model.c", "-o", "model.o"]);
    cc(&["-O2", "driver.c", "-o", "driver", "-lm"]);
    let out = Command::new(dir.join("driver"))
        .arg(dir.join("r.txt"))
        .output()
        .unwrap();
    assert!(out.status.success());
    let f: Vec<f64> = String::from_utf8(out.stdout)
        .unwrap()
        .lines()
        .map(|l| l.parse().unwrap())
        .collect();
    assert_eq!(f.len(), r.len() + 100.min(r.len()));
    let (all, again) = f.split_at(r.len());
    (all.to_vec(), again.to_vec())
}

/// Runs the Python module on `r` (None without python3).
fn run_python(dir: &Path, source: &str, r: &[f64]) -> Option<Vec<f64>> {
    if !have("python3") {
        eprintln!("skipped: no python3 to run the exported module");
        return None;
    }
    std::fs::write(dir.join("model.py"), source).unwrap();
    let mut child = Command::new("python3")
        .arg(dir.join("model.py"))
        .stdin(std::process::Stdio::piped())
        .stdout(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    use std::io::Write;
    let body = json!({ "r": r }).to_string();
    child
        .stdin
        .take()
        .unwrap()
        .write_all(body.as_bytes())
        .unwrap();
    let out = child.wait_with_output().unwrap();
    assert!(out.status.success());
    let v: Value = serde_json::from_slice(&out.stdout).unwrap();
    Some(serde_json::from_value(v["f"].clone()).unwrap())
}

/// Checks both exports of one model against the service's `want`; returns the C errors.
fn check(dir: &Path, what: &str, c: &str, py: Option<&str>, r: &[f64], want: &[f64]) {
    let (got, again) = run_c(dir, c, r);
    let (rel, scaled) = errors(&got, want);
    eprintln!("{what}: C against evaluate: max relative {rel:.2e}, max scaled {scaled:.2e}");
    assert!(
        rel <= 1e-12,
        "{what}: C differs from evaluate by {rel:e} relative"
    );
    assert_eq!(
        again,
        got[..again.len()],
        "{what}: reset restarts the delay line"
    );
    if let Some(py) = py
        && let Some(got) = run_python(dir, py, r)
    {
        let (rel, scaled) = errors(&got, want);
        eprintln!(
            "{what}: Python against evaluate: max relative {rel:.2e}, max scaled {scaled:.2e}"
        );
        assert!(rel <= 1e-12, "{what}: Python differs by {rel:e} relative");
    }
}

fn succeeded(s: &Server, body: &Value) -> String {
    let r = s.post("/v1/jobs", body);
    assert_eq!(r.status, 202, "{}", r.text());
    let id = r.id();
    let done = s.wait_job(&id, LIMIT);
    assert_eq!(done["status"], "succeeded", "{done}");
    id
}

#[test]
fn exported_c_and_python_match_evaluate_for_trained_v1_and_v2_models() {
    if !have("cc") {
        eprintln!("skipped: no C compiler (cc)");
        return;
    }
    let s = TestApp::new().workers(2).start();
    let sim = s.post("/v1/simulations", &tiny_sim(0.001, 1));
    assert_eq!(sim.status, 201);
    let ds = sim.id();
    let ls = succeeded(&s, &small_ls_job(&ds));
    let mut auto = small_ls_job(&ds);
    auto["criterion"] = "auto".into();
    let auto = succeeded(&s, &auto);
    let r = reference();
    let dir = temp_dir();
    for (id, format) in [(&ls, "ivnn.feedforward.v1"), (&auto, "ivnn.feedforward.v2")] {
        let result = s.get(&format!("/v1/jobs/{id}/result")).json();
        assert_eq!(result["model"]["format"], format);
        let c = s.get(&format!("/v1/jobs/{id}/model.c"));
        assert_eq!(c.status, 200);
        assert_eq!(c.header("content-type"), Some("text/x-c; charset=utf-8"));
        let c = c.text();
        assert!(c.contains(&format!("job: {id}")), "{c}");
        assert!(c.contains(&format!("format: {format}")));
        assert!(c.contains("static const double ivnn_ff_w0["));
        assert!(!c.contains("malloc") && !c.contains("exp("));
        let py = s.get(&format!("/v1/jobs/{id}/model.py"));
        assert_eq!(py.status, 200);
        let want = evaluate(&s, json!({ "job_id": id }), &r);
        check(&dir, format, &c, Some(&py.text()), &r, &want);
        check_c_tanh(&dir, &c);
    }
    let _ = std::fs::remove_dir_all(dir);
}

/// A v2 document written by hand: three lags (so the physical part reads inside a longer
/// delay line), two tanh layers, every basis function.
fn hand_written_v2() -> Value {
    let ts = 5e-4;
    let n = 4;
    let mut t = vec![vec![0.0; n]; n];
    t[0][0] = 1.0;
    (t[1][0], t[1][1]) = (1.0 / ts, -1.0 / ts);
    (t[2][0], t[2][1], t[2][2]) = (1.0 / (ts * ts), -2.0 / (ts * ts), 1.0 / (ts * ts));
    (t[3][0], t[3][3]) = (0.5, -0.5);
    let w0: Vec<Vec<f64>> = (0..5)
        .map(|i| {
            (0..n)
                .map(|j| ((i * 7 + j * 3) % 11) as f64 / 13.0 - 0.4)
                .collect()
        })
        .collect();
    let w1: Vec<Vec<f64>> = (0..3)
        .map(|i| {
            (0..5)
                .map(|j| ((i * 5 + j) % 7) as f64 / 3.0 - 1.0)
                .collect()
        })
        .collect();
    json!({
        "format": "ivnn.feedforward.v2", "ts": ts, "lags": 3, "input_transform": t,
        "layers": [
            {"weights": w0, "bias": [0.1, -0.2, 0.3, 1.0 / 3.0, -1e-3], "activation": "tanh"},
            {"weights": w1, "bias": [0.05, 0.0, -0.7], "activation": "tanh"},
            {"weights": [[1.25, -0.5, 2.0]], "bias": [0.1], "activation": "linear"}
        ],
        "physics": {
            "basis": ["d2x", "dx", "sign_dx", "x", "one"], "eps": 0.004,
            "weights": [5.000_000_000_000_1, -7.56, 1.0 / 3.0, 250.0, -0.125]
        }
    })
}

fn ivnn_export(flag: &str, path: &Path) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_ivnn"))
        .args(["export", flag])
        .arg(path)
        .output()
        .unwrap()
}

#[test]
fn the_command_line_exports_a_hand_written_v2_document_with_every_basis_function() {
    if !have("cc") {
        eprintln!("skipped: no C compiler (cc)");
        return;
    }
    let s = TestApp::new().workers(1).start();
    let doc = hand_written_v2();
    let dir = temp_dir();
    let path: PathBuf = dir.join("model.json");
    std::fs::write(&path, doc.to_string()).unwrap();
    let c = ivnn_export("--c", &path);
    assert!(c.status.success(), "{}", String::from_utf8_lossy(&c.stderr));
    let c = String::from_utf8(c.stdout).unwrap();
    assert!(c.contains("job: (not given)"));
    assert!(c.contains("basis [d2x, dx, sign_dx, x, one]"));
    let py = ivnn_export("--python", &path);
    assert!(py.status.success());
    let py = String::from_utf8(py.stdout).unwrap();
    let r = reference();
    let want = evaluate(&s, json!({ "model": doc }), &r);
    check(&dir, "hand-written v2", &c, Some(&py), &r, &want);
    // A wrong document is refused with the entry it names, and nothing on stdout.
    let mut bad = doc.clone();
    bad["physics"]["weights"] = json!([1.0]);
    std::fs::write(&path, bad.to_string()).unwrap();
    let out = ivnn_export("--c", &path);
    assert_eq!(out.status.code(), Some(2));
    assert!(out.stdout.is_empty());
    assert!(String::from_utf8_lossy(&out.stderr).contains("/physics/weights"));
    let _ = std::fs::remove_dir_all(dir);
}

#[test]
fn only_a_succeeded_job_exports_its_model() {
    let s = TestApp::new().workers(1).start();
    let nope = s.get("/v1/jobs/job_nope/model.c");
    nope.assert_problem(404, None);
    let sim = s.post("/v1/simulations", &tiny_sim(0.001, 1));
    let job = s.post("/v1/jobs", &long_job(&sim.id()));
    assert_eq!(job.status, 202);
    let id = job.id();
    for ext in ["c", "py"] {
        let r = s.get(&format!("/v1/jobs/{id}/model.{ext}"));
        r.assert_problem(409, None);
        assert!(r.json()["detail"].as_str().unwrap().contains(&id));
    }
    assert_eq!(s.delete(&format!("/v1/jobs/{id}")).status, 202);
    let done = s.wait_job(&id, LIMIT);
    assert_eq!(done["status"], "cancelled");
    let r = s.get(&format!("/v1/jobs/{id}/model.c"));
    r.assert_problem(409, None);
    assert!(r.json()["detail"].as_str().unwrap().contains("cancelled"));
}
