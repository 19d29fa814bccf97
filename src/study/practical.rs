//! The practical question (`ivnn reproduce --practical`, docs/estimators.md): a user with
//! logs but no noiseless fit phi0, P repetitions of one move, the estimators that need no
//! phi0. One study per P, started from scratch, and one table of them all with the
//! issue's checks (auto against LS, against its own noiseless fit, and as P grows).

use super::{Estimator, StudySpec, StudyStart, Summary};

/// The practical study at one P before `for_repetitions`: noise levels 0 (auto's own
/// noiseless reference), 0.001, 0.005 and 0.01 N, five realizations, runs from the seeded
/// random init (auto from its physics start), 300 LM iterations per run.
pub fn spec(seed: u64) -> StudySpec {
    let mut spec = StudySpec {
        seed,
        sigmas: vec![0.0, 0.001, 0.005, 0.01],
        realizations: 5,
        start: StudyStart::Random,
        criteria: vec![
            Estimator::Ls,
            Estimator::LsAveraged,
            Estimator::IvCross,
            Estimator::PhysicsLs,
            Estimator::PhysicsIv,
            Estimator::Auto,
        ],
        ..StudySpec::default()
    };
    spec.optimizer.max_iterations = 300;
    spec
}

/// `base` with `p` repetitions; the estimators that need two or more are left out at P = 1,
/// and the noiseless level at P >= 2 (noiseless repetitions are copies of one experiment:
/// the P = 1 study has it).
pub fn for_repetitions(base: &StudySpec, p: usize) -> StudySpec {
    let mut spec = base.clone();
    spec.repetitions = p;
    spec.criteria.retain(|c| p >= 2 || !c.needs_repetitions());
    if p >= 2 && spec.sigmas.iter().any(|s| *s > 0.0) {
        spec.sigmas.retain(|s| *s > 0.0);
    }
    spec
}

/// Mean and sample std of one metric at (sigma, estimator) of one study's summaries.
fn stat(s: &[Summary], sigma: f64, c: Estimator, metric: &str) -> Option<(f64, Option<f64>)> {
    s.iter()
        .find(|m| m.sigma == sigma && m.criterion == c && m.metric == metric)
        .and_then(|m| m.mean.map(|mean| (mean, m.std)))
}

fn cell(v: Option<(f64, Option<f64>)>) -> String {
    match v {
        Some((m, Some(sd))) => format!("{m:.2e} ± {sd:.1e}"),
        Some((m, None)) => format!("{m:.2e}"),
        None => "–".into(),
    }
}

/// Training seconds with the digits that matter: a closed-form fit takes milliseconds, an
/// LM run minutes.
fn seconds(s: f64) -> String {
    if s < 10.0 {
        format!("{s:.2}")
    } else {
        format!("{s:.1}")
    }
}

/// One study's results: its P, its spec and its summaries.
pub struct PracticalStudy {
    /// Repetitions of the experiment.
    pub repetitions: usize,
    /// The study as run.
    pub spec: StudySpec,
    /// Its per (sigma, estimator, metric) statistics.
    pub summaries: Vec<Summary>,
}

/// The table over every P, sigma and estimator (tracking error m, test residual N,
/// training seconds; mean ± std over the realizations), then the checks.
pub fn table(studies: &[PracticalStudy]) -> String {
    let mut s = String::from(
        "| P | sigma [N] | estimator | n | tracking error [m] | test residual [N] | seconds |\n| --- | --- | --- | --- | --- | --- | --- |\n",
    );
    for st in studies {
        for &sigma in &st.spec.sigmas {
            for &c in &st.spec.criteria {
                let n = st
                    .summaries
                    .iter()
                    .find(|m| {
                        m.sigma == sigma && m.criterion == c && m.metric == "tracking_error_norm"
                    })
                    .map_or(0, |m| m.n);
                let get = |metric| stat(&st.summaries, sigma, c, metric);
                s.push_str(&format!(
                    "| {} | {sigma} | {} | {n} | {} | {} | {} |\n",
                    st.repetitions,
                    c.as_str(),
                    cell(get("tracking_error_norm")),
                    cell(get("test_residual_norm")),
                    get("seconds").map_or("–".into(), |(m, _)| seconds(m)),
                ));
            }
        }
    }
    s.push_str("\nChecks (means over the realizations):\n\n");
    for line in checks(studies) {
        s.push_str(&format!("- {line}\n"));
    }
    s
}

/// The targets, each as a sentence with its numbers and whether it holds.
pub fn checks(studies: &[PracticalStudy]) -> Vec<String> {
    let mut out = Vec::new();
    let mean = |st: &PracticalStudy, sigma, c, metric| {
        stat(&st.summaries, sigma, c, metric).map(|(m, _)| m)
    };
    let verdict = |ok: bool| if ok { "holds" } else { "NOT met" };
    let noisy = |st: &PracticalStudy| -> Vec<f64> {
        st.spec
            .sigmas
            .iter()
            .copied()
            .filter(|s| *s > 0.0)
            .collect()
    };
    // auto's noiseless tracking: its own study's sigma = 0 runs, else the first study's
    // that has them (the recipe on one noiseless experiment).
    let noiseless = |st: &PracticalStudy| mean(st, 0.0, Estimator::Auto, "tracking_error_norm");
    let first_noiseless = studies.iter().find_map(noiseless);
    for st in studies {
        let p = st.repetitions;
        let auto0 = noiseless(st).or(first_noiseless);
        for sigma in noisy(st) {
            let t = |c| mean(st, sigma, c, "tracking_error_norm");
            let e = |c| mean(st, sigma, c, "test_residual_norm");
            if let (Some(ls), Some(auto)) = (t(Estimator::Ls), t(Estimator::Auto)) {
                let (els, eauto) = (e(Estimator::Ls), e(Estimator::Auto));
                out.push(format!(
                    "P = {p}, sigma = {sigma}: auto tracks {:.1}x better than LS from random init ({auto:.2e} vs {ls:.2e} m; target >= 10x at P = 8, better at P = 1: {}); test residual {} vs {} N",
                    ls / auto,
                    verdict(if p >= 8 { ls >= 10.0 * auto } else { auto < ls }),
                    eauto.map_or("–".into(), |v| format!("{v:.2e}")),
                    els.map_or("–".into(), |v| format!("{v:.2e}")),
                ));
            }
            if let (Some(auto), Some(a0)) = (t(Estimator::Auto), auto0) {
                // The 3x target is the at P = 8; fewer repetitions are only reported.
                let target = if p >= 8 {
                    format!("target <= 3x: {}", verdict(auto <= 3.0 * a0))
                } else {
                    "the 3x target applies at P = 8".to_string()
                };
                out.push(format!(
                    "P = {p}, sigma = {sigma}: auto is {:.1}x its own noiseless tracking ({auto:.2e} vs {a0:.2e} m; {target})",
                    auto / a0,
                ));
            }
        }
    }
    let sigmas: Vec<f64> = studies.first().map(noisy).unwrap_or_default();
    for sigma in sigmas {
        let trend = |c| -> Vec<(usize, f64)> {
            studies
                .iter()
                .filter_map(|st| {
                    mean(st, sigma, c, "test_residual_norm").map(|v| (st.repetitions, v))
                })
                .collect()
        };
        let (auto, ls) = (trend(Estimator::Auto), trend(Estimator::Ls));
        if auto.len() < 2 || ls.len() < 2 {
            continue;
        }
        let text = |t: &[(usize, f64)]| {
            let v: Vec<String> = t.iter().map(|(p, v)| format!("{v:.2e} (P={p})")).collect();
            v.join(", ")
        };
        let factor = |t: &[(usize, f64)]| t[0].1 / t[t.len() - 1].1;
        let monotone = auto.windows(2).all(|w| w[1].1 < w[0].1);
        out.push(format!(
            "sigma = {sigma}: test residual of auto {} N falls {:.1}x from the fewest to the most repetitions, LS on the raw data {} N {:.1}x (target: auto falls with every P, {}; LS levels off at its bias)",
            text(&auto),
            factor(&auto),
            text(&ls),
            factor(&ls),
            verdict(monotone),
        ));
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::study::{rows_with, summarize};

    #[test]
    fn one_repetition_drops_the_estimators_that_need_several() {
        let base = spec(1);

        let one = for_repetitions(&base, 1);
        let one_expected = [
            Estimator::Ls,
            Estimator::PhysicsLs,
            Estimator::PhysicsIv,
            Estimator::Auto,
        ];
        assert_eq!(one.criteria, one_expected);
        assert!(one.validate().is_ok());
        let eight = for_repetitions(&base, 8);
        assert_eq!(eight.criteria.len(), 6);
        assert!(eight.validate().is_ok());
        // Asked for without repetitions, they are refused with the field named.
        let mut bad = one.clone();
        bad.criteria.push(Estimator::IvCross);
        assert_eq!(bad.validate().unwrap_err().0, "/criteria/4");
    }

    #[test]
    fn checks_report_ratios_and_verdicts() {
        let base = spec(1);
        let studies: Vec<PracticalStudy> = [1usize, 8]
            .iter()
            .map(|&p| {
                let spec = for_repetitions(&base, p);
                // auto: 1e-4 noiseless, 1e-4 (1 + 100 sigma / P) noisy; LS 1e-2 always.
                let r = rows_with(&spec, |c, s| match c {
                    Estimator::Auto => 1e-4 * (1.0 + 100.0 * s / p as f64),
                    _ => 1e-2,
                });
                let summaries = summarize(&spec, &r);
                PracticalStudy {
                    repetitions: p,
                    spec,
                    summaries,
                }
            })
            .collect();
        let md = table(&studies);
        assert!(
            md.contains("| 8 | 0.005 | auto | 5 | 1.06e-4 ± 0.0e0"),
            "{md}"
        );
        let checks = checks(&studies);
        // P = 8, sigma = 0.01: auto 1.125e-4 vs LS 1e-2, 88.9x; 1.125x its noiseless.
        assert!(
            checks
                .iter()
                .any(|c| c.starts_with("P = 8, sigma = 0.01: auto tracks 88.9x")
                    && c.contains("holds")),
            "{checks:?}"
        );
        assert!(
            checks
                .iter()
                .any(|c| c.contains("1.1x its own noiseless") && c.contains("target <= 3x: holds"))
        );
        // Below P = 8 the 3x target is reported, not judged.
        assert!(checks.iter().any(
            |c| c.starts_with("P = 1, sigma = 0.01: auto is") && c.contains("applies at P = 8")
        ));
        // auto 2e-4 (P=1) -> 1.125e-4 (P=8): 1.8x; LS flat: 1.0x.
        let trend = checks
            .iter()
            .find(|c| c.starts_with("sigma = 0.01: test residual"))
            .expect("a consistency line");
        assert!(
            trend.contains("falls 1.8x") && trend.contains("1.0x"),
            "{trend}"
        );
        assert!(trend.contains("holds"), "{trend}");
        assert!(
            !studies[1].spec.sigmas.contains(&0.0),
            "P = 8 has no noiseless level"
        );
    }
}
