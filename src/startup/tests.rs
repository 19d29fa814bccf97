//! The service started in-process as `ivnn serve` starts it: on a free port, answering
//! over its listener, and stopping when told; the refusals of start-up; and every route of
//! the table mounted in the assembled application.

use std::io::{Read, Write};

use axum::body::{Body, to_bytes};
use axum::http::{Method, Request, StatusCode};
use tower::ServiceExt;

use super::*;
use crate::http::mounted_routes;

/// A fresh folder for a store (removed by the caller).
fn temp_dir(name: &str) -> std::path::PathBuf {
    let d = std::env::temp_dir().join(format!(
        "ivnn-startup-{name}-{}-{}",
        std::process::id(),
        uuid::Uuid::new_v4().simple()
    ));
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// A fresh folder (removed by the caller), the settings of a service on a free loopback
/// port with one worker keeping its store there, and that store opened.
fn local(name: &str) -> (std::path::PathBuf, Config, Arc<dyn Store>) {
    let dir = temp_dir(name);
    let data_dir = dir.display().to_string();
    let flags = [
        "--bind",
        "127.0.0.1:0",
        "--data-dir",
        &data_dir,
        "--workers",
        "1",
    ];
    let config = Config::from_args(flags).unwrap();
    let store = open_store(&config).unwrap();
    (dir, config, store)
}

/// `GET path` over a plain TCP connection; the whole response as text.
fn get(addr: SocketAddr, path: &str) -> String {
    let mut c = std::net::TcpStream::connect(addr).unwrap();
    write!(
        c,
        "GET {path} HTTP/1.1\r\nHost: x\r\nConnection: close\r\n\r\n"
    )
    .unwrap();
    let mut out = String::new();
    c.read_to_string(&mut out).unwrap();
    out
}

#[test]
fn a_public_bind_needs_a_token_or_the_insecure_flag() {
    let refused = Config::from_args(["--bind", "0.0.0.0:8080"]).unwrap();
    let err = check_bind(&refused).unwrap_err();
    assert!(
        err.starts_with("refusing to serve 0.0.0.0:8080 without --api-token"),
        "{err}"
    );
    for args in [
        &["--bind", "127.0.0.1:8080"][..],
        &["--bind", "0.0.0.0:8080", "--api-token", "t"][..],
        &["--bind", "0.0.0.0:8080", "--insecure-no-auth"][..],
    ] {
        let config = Config::from_args(args).unwrap();
        assert_eq!(check_bind(&config), Ok(()), "{args:?}");
    }
}

#[test]
fn a_store_that_cannot_be_opened_is_an_error_before_serving() {
    let dir = temp_dir("file");
    let file = dir.join("not-a-folder");
    std::fs::write(&file, b"x").unwrap();
    let config = Config::from_args(["--data-dir", &file.display().to_string()]).unwrap();
    let err = open_store(&config)
        .err()
        .expect("a file is not a store folder");
    assert!(err.starts_with("cannot open the store in "), "{err}");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn an_application_on_port_0_serves_until_stopped() {
    let (dir, config, store) = local("serve");
    let runtime = tokio::runtime::Runtime::new().unwrap();
    let served = runtime.block_on(async {
        let app = Application::build(config, Arc::clone(&store))
            .await
            .unwrap();
        let addr = app.address();
        assert!(addr.ip().is_loopback() && addr.port() != 0, "{addr}");
        assert_eq!(app.workers(), 1);
        let (stop, stopped) = tokio::sync::oneshot::channel::<()>();
        let running = tokio::spawn(app.run_until_stopped(async {
            let _ = stopped.await;
        }));
        let health = tokio::task::spawn_blocking(move || get(addr, "/healthz"))
            .await
            .unwrap();
        assert!(health.starts_with("HTTP/1.1 200"), "{health}");
        stop.send(()).unwrap();
        let served = tokio::time::timeout(Duration::from_secs(10), running)
            .await
            .expect("stops within the grace period")
            .unwrap();
        // Stopped: the listener is closed.
        assert!(
            std::net::TcpStream::connect(addr).is_err(),
            "{addr} still open"
        );
        served
    });
    assert_eq!(served, Ok(()));
    drop(runtime);
    drop(store);
    let _ = std::fs::remove_dir_all(&dir);
}

/// A path of the table with every `{param}` filled in.
fn concrete(path: &str) -> String {
    path.split('/')
        .map(|s| if s.starts_with('{') { "x" } else { s })
        .collect::<Vec<_>>()
        .join("/")
}

/// The status of `method path` through the whole app, and whether the router's
/// fallback (no such route) answered it.
async fn answer(app: &Router, method: &Method, path: &str) -> (StatusCode, bool) {
    let req = Request::builder()
        .method(method)
        .uri(path)
        .body(Body::empty())
        .unwrap();
    let resp = app.clone().oneshot(req).await.unwrap();
    let status = resp.status();
    let body = to_bytes(resp.into_body(), usize::MAX).await.unwrap();
    let detail = serde_json::from_slice::<serde_json::Value>(&body)
        .ok()
        .and_then(|v| v["detail"].as_str().map(str::to_string))
        .unwrap_or_default();
    (status, detail.starts_with("route "))
}

#[tokio::test]
async fn every_listed_route_is_mounted() {
    let (dir, config, store) = local("routes");
    let service = Application::build(config, Arc::clone(&store))
        .await
        .unwrap();
    let app = service.router();
    let routes = mounted_routes();
    assert!(routes.len() >= 15, "{routes:?}");
    let mut seen = std::collections::HashSet::new();
    for (method, path) in &routes {
        assert!(
            seen.insert((method.clone(), *path)),
            "{method} {path} twice"
        );
        let (status, fallback) = answer(&app, method, &concrete(path)).await;
        assert!(
            status != StatusCode::METHOD_NOT_ALLOWED && !fallback,
            "{method} {path}: {status}"
        );
    }
    // The check can fail: what is not in the table is answered by the fallbacks.
    assert_eq!(
        answer(&app, &Method::GET, "/v1/nothing").await,
        (StatusCode::NOT_FOUND, true)
    );
    let (status, _) = answer(&app, &Method::PUT, "/v1/jobs").await;
    assert_eq!(status, StatusCode::METHOD_NOT_ALLOWED);
    service.run_until_stopped(async {}).await.unwrap();
    drop(store);
    let _ = std::fs::remove_dir_all(&dir);
}
