//! Runs the README's curl walkthrough verbatim against a real server.

use std::process::Command;

#[test]
fn readme_walkthrough_runs_verbatim() {
    let readme =
        std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/README.md")).unwrap();
    let start = readme
        .find("<!-- walkthrough -->")
        .expect("walkthrough marker");
    let end = readme.find("<!-- /walkthrough -->").expect("end marker");
    let block = &readme[start..end];
    let script = block
        .split("```sh")
        .nth(1)
        .and_then(|b| b.split("```").next())
        .expect("a sh code block");
    let server = crate::common::TestApp::new().workers(2).start();
    let work = server.data_dir.join("walkthrough");
    std::fs::create_dir_all(&work).unwrap();
    let out = Command::new("bash")
        .args(["-euo", "pipefail", "-c", script])
        .env("IVNN", &server.base)
        .current_dir(&work)
        .output()
        .expect("run bash");
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "walkthrough failed:\nstdout:\n{stdout}\nstderr:\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(stdout.contains("event: end"), "{stdout}");
    assert!(stdout.contains("\"status\": \"succeeded\""), "{stdout}");
    let model: serde_json::Value =
        serde_json::from_slice(&std::fs::read(work.join("feedforward.json")).unwrap()).unwrap();
    assert_eq!(model["format"], "ivnn.feedforward.v1");
}
