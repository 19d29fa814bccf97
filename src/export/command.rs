//! `ivnn export`: a model file (a model document or a job's result document) as C or Python
//! source, as `GET /v1/jobs/{id}/model.c` and `model.py` serve it.

use std::path::{Path, PathBuf};

use super::{Provenance, c_source, python_source};
use crate::pipeline::spec::JobResult;

/// The options of `ivnn export`.
#[derive(Debug, Clone, clap::Args)]
pub struct ExportArgs {
    /// A C99 file with `ivnn_ff_reset` and `ivnn_ff_step` (docs/deploy-c.md).
    #[arg(long, conflicts_with = "python", required_unless_present = "python")]
    pub c: bool,
    /// A Python module (standard library only) with `Feedforward` and `evaluate`.
    #[arg(long)]
    pub python: bool,
    /// A model document (docs/model-format.md), or a job's result document
    /// (`GET /v1/jobs/{id}/result`, whose metrics go into the header comment).
    pub model: PathBuf,
}

/// The source `ivnn export` prints: the model in `args.model` as C (`--c`) or Python; the
/// error is the line to print, naming the file.
pub fn export_command(args: &ExportArgs) -> Result<String, String> {
    let path: &Path = &args.model;
    let failed = |e: &dyn std::fmt::Display| format!("{}: {e}", path.display());
    let value = std::fs::read(path)
        .map_err(|e| e.to_string())
        .and_then(|bytes| {
            serde_json::from_slice::<serde_json::Value>(&bytes).map_err(|e| e.to_string())
        })
        .map_err(|e| failed(&e))?;
    let job_id = value.get("id").and_then(|v| v.as_str()).map(str::to_string);
    let parsed = if value.get("metrics").is_some() {
        serde_json::from_value::<JobResult>(value).map(|r| (r.model, Some(r.metrics)))
    } else {
        serde_json::from_value(value).map(|m| (m, None))
    };
    let (doc, metrics) = parsed.map_err(|e| {
        format!(
            "{}: not a model document or job result: {e}",
            path.display()
        )
    })?;
    let about = Provenance {
        job_id: job_id.as_deref(),
        metrics: metrics.as_ref(),
    };
    let generate = if args.c { c_source } else { python_source };
    generate(&doc, &about).map_err(|e| failed(&e))
}
