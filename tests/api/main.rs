//! The integration tests, in one binary (each test binary links the whole crate, so one
//! link instead of thirteen). One module per area; run one with a filter, e.g.
//! `cargo test --test api studies::`.
//!
//! Most are black-box: they start the real `ivnn` binary as a process ([`common::TestApp`])
//! on an ephemeral port and talk HTTP to it, every response checked against
//! `openapi/openapi.yaml`; with `IVNN_TEST_STORE=postgres` those servers run on PostgreSQL.
//! [`paper`] checks the paper's findings through the library, in-process.

mod common;

mod api;
mod connections;
mod experiments;
mod export;
mod figures;
mod instances;
mod malformed;
mod openapi;
mod paper;
mod physics;
mod readme;
mod status_page;
mod studies;
