//! The criterion of a plain network's job on its data (LS, or IV with the instruments the
//! job names, docs/mathematics.md): what its training minimizes, and the `J_IV` its metrics
//! report.

use super::data::{PipelineError, TrainingData, check_repetitions, leave_one_out_means};
use super::spec::InstrumentSpec;
use crate::nn::Network;
use crate::train::{Criterion, CriterionKind, InstrumentKind, InstrumentSource, Instruments};

/// The criterion of a job on its data.
pub fn criterion_for(
    kind: CriterionKind,
    instruments: Option<&InstrumentSpec>,
    net: &Network,
    data: &TrainingData,
) -> Result<Criterion, PipelineError> {
    Ok(match kind {
        CriterionKind::Ls | CriterionKind::Auto => Criterion::Ls,
        CriterionKind::Iv => {
            let ins = instruments.cloned().unwrap_or_default();
            let count = ins.lags.unwrap_or(net.n_params());
            let need_r = || data.r.ok_or(PipelineError::NoReference);
            let source = match ins.kind {
                InstrumentKind::ReferenceLags => InstrumentSource::Lags {
                    signal: need_r()?.to_vec(),
                    count,
                },
                InstrumentKind::DatasetOutputLags => InstrumentSource::Lags {
                    signal: data
                        .instrument_y
                        .ok_or(PipelineError::NoInstrumentOutput)?
                        .to_vec(),
                    count,
                },
                InstrumentKind::ReferenceJacobian => InstrumentSource::Jacobian {
                    reference: need_r()?.to_vec(),
                    params: net.params.clone(),
                },
                // At `net`; training recomputes them as the parameters move.
                InstrumentKind::CrossExperiment => {
                    let m = check_repetitions(data.experiments, data.r)
                        .map_err(PipelineError::Experiments)?;
                    InstrumentSource::Jacobian {
                        reference: leave_one_out_means(data.y, data.experiments.len(), m),
                        params: net.params.clone(),
                    }
                }
            };
            Criterion::Iv(Instruments {
                source,
                constant: ins.constant,
            })
        }
    })
}
