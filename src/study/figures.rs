//! The study's figures as SVG, drawn with plotters: W0(3,1) against sigma (the paper's
//! Fig. 5), the test residual (Fig. 6) and the tracking error. LS is drawn as red
//! triangles, IV as blue circles, each with its mean per noise level as a line; phi0's
//! value dashed and, for the test residual and tracking error, what no feedforward gives
//! dotted; a log axis where the values span decades; plain tick labels.

use std::ops::Range;

use plotters::coord::ranged1d::Ranged;
use plotters::coord::types::RangedCoordf64;
use plotters::prelude::*;

use super::{Estimator, Row, StudySpec};

/// Which figure.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Figure {
    /// W0(3,1) per realization, means, phi0 dashed.
    Parameter,
    /// `|u0 - F(y0)|` per realization.
    TestResidual,
    /// Noiseless tracking error with the learned feedforward.
    Tracking,
}

impl Figure {
    /// All figures, in link order.
    pub const ALL: [Figure; 3] = [Figure::Parameter, Figure::TestResidual, Figure::Tracking];

    /// The name used in URLs and file names.
    pub fn name(self) -> &'static str {
        match self {
            Figure::Parameter => "parameter",
            Figure::TestResidual => "test_residual",
            Figure::Tracking => "tracking",
        }
    }

    /// phi0's value of the plotted quantity, from its job's metrics: W0(3,1), its residual
    /// on the noiseless set (N; phi0 is fitted on that set, so without a separate test set
    /// it is `sqrt(J_LS)`), its tracking error (m).
    pub fn phi0_value(self, m: &crate::pipeline::spec::JobMetrics) -> Option<f64> {
        match self {
            Figure::Parameter => m.w0_31,
            Figure::TestResidual => m.test_residual_norm.or(Some(m.j_ls.sqrt())),
            Figure::Tracking => m.tracking_error_norm,
        }
    }

    /// Parses a name.
    pub fn parse(s: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|f| f.name() == s)
    }

    fn value(self, r: &Row) -> Option<f64> {
        match self {
            Figure::Parameter => r.w0_31,
            Figure::TestResidual => r.test_residual_norm,
            Figure::Tracking => r.tracking_error_norm,
        }
    }

    fn labels(self) -> (&'static str, &'static str) {
        match self {
            Figure::Parameter => ("Converged coefficient W0(3,1)", "W0(3,1) [-]"),
            Figure::TestResidual => ("Test residual ‖u0 − F(y0)‖", "test residual [N]"),
            Figure::Tracking => (
                "Noiseless tracking error with learned feedforward",
                "‖r − y‖ [m]",
            ),
        }
    }
}

/// Why a figure cannot be drawn (the SVG backend writes into a string, so in practice
/// never).
#[derive(Debug, thiserror::Error)]
#[error(transparent)]
pub struct FigureError(#[from] DrawingAreaErrorKind<std::io::Error>);

/// The chart a figure is drawn on: sigma (N) across, the plotted quantity up (linear or
/// log, `Y`).
type Chart<'a, 'b, Y> = ChartContext<'a, SVGBackend<'b>, Cartesian2d<RangedCoordf64, Y>>;

fn style(c: Estimator) -> (RGBColor, &'static str) {
    match c {
        Estimator::Ls => (RGBColor(214, 39, 40), "LS"),
        Estimator::Iv => (RGBColor(31, 119, 180), "IV"),
        Estimator::LsAveraged => (RGBColor(255, 127, 14), "LS averaged"),
        Estimator::IvCross => (RGBColor(148, 103, 189), "cross IV"),
        Estimator::Auto => (RGBColor(44, 160, 44), "auto"),
        Estimator::PhysicsLs => (RGBColor(140, 86, 75), "physics LS"),
        Estimator::PhysicsIv => (RGBColor(23, 190, 207), "physics IV"),
    }
}

/// An estimator's marker at `at` (data or pixel coordinates): the LS kinds triangles, the
/// others circles.
fn marker<DB: DrawingBackend, C: Clone + 'static>(
    c: Estimator,
    at: C,
) -> DynElement<'static, DB, C> {
    let stroke = style(c).0.stroke_width(1);
    match c {
        Estimator::Ls | Estimator::LsAveraged | Estimator::PhysicsLs => {
            TriangleMarker::new(at, 5, stroke).into_dyn()
        }
        _ => Circle::new(at, 4, stroke).into_dyn(),
    }
}

/// A tick label without needless digits: `0`, `0.25`, `120`, `1e-4`, `2.5e-7` (four
/// significant digits at most).
pub fn plain(v: f64) -> String {
    fn trim(s: &str) -> &str {
        if s.contains('.') {
            s.trim_end_matches('0').trim_end_matches('.')
        } else {
            s
        }
    }
    if v == 0.0 {
        return "0".into();
    }
    if !v.is_finite() {
        return format!("{v}");
    }
    let a = v.abs();
    if (1e-3..1e5).contains(&a) {
        let decimals = (3 - a.log10().floor() as i32).max(0) as usize;
        return trim(&format!("{v:.decimals$}")).to_string();
    }
    let s = format!("{v:.2e}");
    let (m, e) = s.split_once('e').unwrap_or((&s, "0"));
    format!("{}e{e}", trim(m))
}

/// A horizontal reference line across the chart: its value, label and whether dashed
/// (phi0) or dotted (no feedforward).
#[derive(Debug, Clone, PartialEq)]
struct Reference {
    value: f64,
    label: &'static str,
    dashed: bool,
}

/// The figure's reference lines: phi0's value when the caller gives it, and for the test
/// residual and tracking figures what no feedforward at all gives on the noiseless
/// experiment (`|u0|` from sample `p` on: the residual of F = 0; `|r - y|` of feedback
/// alone), computed from the study's experiment.
fn references(fig: Figure, spec: &StudySpec, phi0: Option<f64>) -> Vec<Reference> {
    let mut refs: Vec<Reference> = phi0
        .filter(|v| v.is_finite())
        .map(|value| Reference {
            value,
            label: "noiseless fit φ0",
            dashed: true,
        })
        .into_iter()
        .collect();
    if fig == Figure::Parameter {
        return refs;
    }
    let Ok(sig) = spec.simulation_for(0.0, 0).run(None) else {
        return refs;
    };
    let norm = |v: &mut dyn Iterator<Item = f64>| v.map(|x| x * x).sum::<f64>().sqrt();
    let value = match fig {
        Figure::TestResidual => norm(&mut sig.u.iter().skip(spec.model.lags).copied()),
        _ => norm(&mut sig.r.iter().zip(&sig.y).map(|(r, y)| r - y)),
    };
    if value.is_finite() {
        refs.push(Reference {
            value,
            label: "no feedforward",
            dashed: false,
        });
    }
    refs
}

/// Draws one figure as SVG. `phi0` is the noiseless fit's value of the plotted quantity,
/// drawn dashed; the test residual and tracking figures also show what no feedforward
/// gives (dotted), and use a log axis when their positive values span more than a factor 30.
pub fn draw(
    fig: Figure,
    spec: &StudySpec,
    rows: &[Row],
    phi0: Option<f64>,
) -> Result<String, FigureError> {
    let points: Vec<(f64, f64, Estimator)> = rows
        .iter()
        .filter_map(|r| {
            fig.value(r)
                .filter(|v| v.is_finite())
                .map(|v| (r.sigma, v, r.criterion))
        })
        .collect();
    let refs = references(fig, spec, phi0);
    let x = x_range(spec);
    let (y0, y1) = y_span(
        points
            .iter()
            .map(|p| p.1)
            .chain(refs.iter().map(|r| r.value)),
    );
    let log = fig != Figure::Parameter && y0 > 0.0 && y1 / y0 > 30.0;
    let mut buf = String::new();
    {
        let root = SVGBackend::with_string(&mut buf, (800, 500)).into_drawing_area();
        root.fill(&WHITE)?;
        let ctx = Drawing {
            fig,
            spec,
            points: &points,
            refs: &refs,
            x,
        };
        if log {
            ctx.render(&root, ((y0 / 1.5)..(y1 * 1.5)).log_scale())?;
        } else {
            let pad = 0.06 * (y1 - y0);
            ctx.render(&root, (y0 - pad)..(y1 + pad))?;
        }
        root.present()?;
    }
    Ok(buf)
}

/// What one figure shows, ready to be drawn on either kind of axis.
struct Drawing<'s> {
    fig: Figure,
    spec: &'s StudySpec,
    points: &'s [(f64, f64, Estimator)],
    refs: &'s [Reference],
    x: Range<f64>,
}

impl Drawing<'_> {
    fn render<Y>(
        &self,
        root: &DrawingArea<SVGBackend<'_>, plotters::coord::Shift>,
        y: Y,
    ) -> Result<(), FigureError>
    where
        Y: plotters::coord::ranged1d::AsRangedCoord<Value = f64>,
        Y::CoordDescType: plotters::coord::ranged1d::ValueFormatter<f64>,
    {
        let (title, ylabel) = self.fig.labels();
        let mut chart = ChartBuilder::on(root)
            .caption(title, ("sans-serif", 22))
            .margin(12)
            .x_label_area_size(45)
            .y_label_area_size(85)
            .build_cartesian_2d(self.x.clone(), y)?;
        chart
            .configure_mesh()
            .x_desc("noise standard deviation σ [N]")
            .y_desc(ylabel)
            .x_label_formatter(&|v| plain(*v))
            .y_label_formatter(&|v| plain(*v))
            .draw()?;
        for &c in &self.spec.criteria {
            draw_criterion(&mut chart, c, self.points, &self.spec.sigmas)?;
        }
        for r in self.refs {
            draw_reference(&mut chart, &self.x, r)?;
        }
        chart
            .configure_series_labels()
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK)
            .position(SeriesLabelPosition::UpperLeft)
            .draw()?;
        Ok(())
    }
}

/// A reference value as a horizontal line across the chart (`x`, N): dashed for phi0,
/// dotted for no feedforward.
fn draw_reference<'a, 'b: 'a, Y: Ranged<ValueType = f64>>(
    chart: &mut Chart<'a, 'b, Y>,
    x: &Range<f64>,
    r: &Reference,
) -> Result<(), FigureError> {
    let (dash, gap, color) = if r.dashed {
        (8, 5, BLACK)
    } else {
        (2, 4, RGBColor(110, 110, 110))
    };
    let line = vec![(x.start, r.value), (x.end, r.value)];
    chart
        .draw_series(DashedLineSeries::new(
            line,
            dash,
            gap,
            color.stroke_width(2),
        ))?
        .label(r.label)
        .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], color.stroke_width(2)));
    Ok(())
}

/// The noise levels across, padded, N.
fn x_range(spec: &StudySpec) -> Range<f64> {
    let (mut x0, mut x1) = spec
        .sigmas
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &s| {
            (a.min(s), b.max(s))
        });
    if x1 <= x0 {
        x0 -= 0.001;
        x1 += 0.001;
    }
    let pad_x = 0.04 * (x1 - x0);
    (x0 - pad_x)..(x1 + pad_x)
}

/// The smallest and largest value plotted (widened when they coincide).
fn y_span(values: impl Iterator<Item = f64>) -> (f64, f64) {
    let (mut y0, mut y1) = values.fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), v| {
        (a.min(v), b.max(v))
    });
    if !y0.is_finite() {
        (y0, y1) = (0.0, 1.0);
    }
    if y1 - y0 < 1e-12 * y0.abs().max(1e-12) {
        let d = 0.05 * y0.abs().max(1e-9);
        y0 -= d;
        y1 += d;
    }
    (y0, y1)
}

/// One criterion's points (one marker per realization) and its mean per noise level.
fn draw_criterion<'a, 'b: 'a, Y: Ranged<ValueType = f64>>(
    chart: &mut Chart<'a, 'b, Y>,
    c: Estimator,
    points: &[(f64, f64, Estimator)],
    sigmas: &[f64],
) -> Result<(), FigureError> {
    let (color, label) = style(c);
    let mine: Vec<(f64, f64)> = points
        .iter()
        .filter(|p| p.2 == c)
        .map(|p| (p.0, p.1))
        .collect();
    chart
        .draw_series(mine.iter().map(|&p| marker(c, p)))?
        .label(format!("{label} per realization"))
        .legend(move |(x, y)| marker(c, (x + 10, y)));
    let means: Vec<(f64, f64)> = sigmas
        .iter()
        .filter_map(|&s| {
            let v: Vec<f64> = mine.iter().filter(|p| p.0 == s).map(|p| p.1).collect();
            (!v.is_empty()).then(|| (s, v.iter().sum::<f64>() / v.len() as f64))
        })
        .collect();
    chart
        .draw_series(LineSeries::new(means, color.stroke_width(2)))?
        .label(format!("{label} mean"))
        .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], color.stroke_width(2)));
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::study::rows_with;

    #[test]
    fn markers_one_per_value_plus_legend() {
        let spec = StudySpec {
            sigmas: vec![0.0, 0.005],
            realizations: 3,
            ..Default::default()
        };
        let mut rows = rows_with(&spec, |_, _| 1.0);
        for r in &mut rows {
            r.w0_31 = Some(r.sigma + r.realization as f64);
        }
        let svg = draw(Figure::Parameter, &spec, &rows, Some(0.5)).unwrap();
        assert!(svg.starts_with("<svg"));
        assert_eq!(svg.matches("<circle").count(), 6 + 1);
        assert_eq!(svg.matches("<polygon").count(), 6 + 1);
        assert!(svg.contains("noise standard deviation"));
        assert!(svg.contains("W0(3,1) [-]"));
        assert!(svg.contains("LS mean") && svg.contains("IV mean"));
        assert!(svg.contains("noiseless fit φ0"));
        assert!(!svg.contains("no feedforward"), "W0(3,1) has no such line");
    }

    fn y_tick_labels(svg: &str) -> Vec<String> {
        // Tick labels are <text> elements anchored at the end (right-aligned y labels).
        svg.split("<text")
            .filter(|t| t.contains("text-anchor=\"end\""))
            .filter_map(|t| t.split('>').nth(1))
            .map(|t| t.trim_end_matches("</text").trim().to_string())
            .collect()
    }

    #[test]
    fn values_spanning_decades_get_a_log_axis_with_plain_labels_and_a_no_feedforward_line() {
        let spec = StudySpec {
            sigmas: vec![0.0, 0.005, 0.01],
            realizations: 2,
            ..Default::default()
        };
        // LS grows with sigma, IV stays four decades below: a log axis.
        let rows = rows_with(&spec, |c, s| match c {
            Estimator::Ls => 1e-2 + s,
            _ => 1e-6 * (1.0 + s),
        });
        let svg = draw(Figure::TestResidual, &spec, &rows, Some(2e-6)).unwrap();
        let labels = y_tick_labels(&svg);
        assert!(!labels.is_empty(), "{svg}");
        assert!(
            labels
                .iter()
                .all(|l| !l.contains("e+") && !l.contains(".000")),
            "{labels:?}"
        );
        // Decades are ticked as powers of ten.
        assert!(
            labels.iter().any(|l| l == "1e-4" || l == "1e-5"),
            "{labels:?}"
        );
        assert!(svg.contains("no feedforward") && svg.contains("noiseless fit φ0"));
        // The no-feedforward level is |u0|: far above every fitted residual here, so the
        // axis reaches up to it.
        let refs = references(Figure::TestResidual, &spec, None);
        assert_eq!(refs.len(), 1);
        assert!(refs[0].value > 1e-2, "{refs:?}");
        // Values within a factor 30: linear.
        let rows = rows_with(
            &spec,
            |c, s| {
                if c == Estimator::Ls { 2.0 + s } else { 1.0 + s }
            },
        );
        let svg = draw(Figure::Parameter, &spec, &rows, None).unwrap();
        assert!(svg.starts_with("<svg"));
    }

    #[test]
    fn plain_labels() {
        for (v, s) in [
            (0.0, "0"),
            (0.25, "0.25"),
            (120.0, "120"),
            (1e-4, "1e-4"),
            (2.5e-7, "2.5e-7"),
            (0.005, "0.005"),
            (-0.0123456, "-0.01235"),
            (3e6, "3e6"),
        ] {
            assert_eq!(plain(v), s, "{v}");
        }
    }
}
