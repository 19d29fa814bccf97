//! The study's figures as SVG, drawn with plotters: W0(3,1) against sigma (the paper's
//! Fig. 5), the test residual (Fig. 6) and the tracking error. LS is drawn as red
//! triangles, IV as blue circles, each with its mean per noise level as a line.

use std::ops::Range;

use plotters::coord::types::RangedCoordf64;
use plotters::prelude::*;

use super::{Row, StudySpec};
use crate::train::CriterionKind;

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

/// The chart a figure is drawn on: sigma (N) across, the plotted quantity up.
type Chart<'a, 'b> = ChartContext<'a, SVGBackend<'b>, Cartesian2d<RangedCoordf64, RangedCoordf64>>;

fn style(c: CriterionKind) -> (RGBColor, &'static str) {
    match c {
        CriterionKind::Ls => (RGBColor(214, 39, 40), "LS"),
        CriterionKind::Iv => (RGBColor(31, 119, 180), "IV"),
        CriterionKind::Auto => (RGBColor(44, 160, 44), "auto"),
    }
}

/// A criterion's marker at `at` (data or pixel coordinates): LS triangles, IV circles.
fn marker<DB: DrawingBackend, C: Clone + 'static>(
    c: CriterionKind,
    at: C,
) -> DynElement<'static, DB, C> {
    let stroke = style(c).0.stroke_width(1);
    match c {
        CriterionKind::Ls => TriangleMarker::new(at, 5, stroke).into_dyn(),
        CriterionKind::Iv | CriterionKind::Auto => Circle::new(at, 4, stroke).into_dyn(),
    }
}

/// Draws one figure as SVG. `phi0` is the noiseless fit's value of the plotted quantity,
/// drawn dashed (for the parameter figure).
pub fn draw(
    fig: Figure,
    spec: &StudySpec,
    rows: &[Row],
    phi0: Option<f64>,
) -> Result<String, FigureError> {
    let points: Vec<(f64, f64, CriterionKind)> = rows
        .iter()
        .filter_map(|r| {
            fig.value(r)
                .filter(|v| v.is_finite())
                .map(|v| (r.sigma, v, r.criterion))
        })
        .collect();
    let (x, y) = ranges(spec, &points, phi0);
    let mut buf = String::new();
    {
        let root = SVGBackend::with_string(&mut buf, (800, 500)).into_drawing_area();
        root.fill(&WHITE)?;
        let (title, ylabel) = fig.labels();
        let mut chart = ChartBuilder::on(&root)
            .caption(title, ("sans-serif", 22))
            .margin(12)
            .x_label_area_size(45)
            .y_label_area_size(85)
            .build_cartesian_2d(x.clone(), y)?;
        chart
            .configure_mesh()
            .x_desc("noise standard deviation σ [N]")
            .y_desc(ylabel)
            .x_label_formatter(&|v| format!("{v:.3}"))
            .y_label_formatter(&|v| format!("{v:.3e}"))
            .draw()?;
        for &c in &spec.criteria {
            draw_criterion(&mut chart, c, &points, &spec.sigmas)?;
        }
        if let Some(p) = phi0 {
            draw_phi0(&mut chart, &x, p)?;
        }
        chart
            .configure_series_labels()
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK)
            .position(SeriesLabelPosition::UpperLeft)
            .draw()?;
        root.present()?;
    }
    Ok(buf)
}

/// The noiseless fit's value `p` as a dashed line across the chart (`x`, N).
fn draw_phi0<'a, 'b: 'a>(
    chart: &mut Chart<'a, 'b>,
    x: &Range<f64>,
    p: f64,
) -> Result<(), FigureError> {
    chart
        .draw_series(DashedLineSeries::new(
            vec![(x.start, p), (x.end, p)],
            8,
            5,
            BLACK.stroke_width(1),
        ))?
        .label("noiseless fit φ0")
        .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], BLACK.stroke_width(1)));
    Ok(())
}

/// The plotted ranges, padded: the noise levels across, the values (and `phi0`) up.
fn ranges(
    spec: &StudySpec,
    points: &[(f64, f64, CriterionKind)],
    phi0: Option<f64>,
) -> (Range<f64>, Range<f64>) {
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
    let ys = points.iter().map(|p| p.1).chain(phi0);
    let (mut y0, mut y1) = ys.fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), v| {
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
    let pad_y = 0.06 * (y1 - y0);
    ((x0 - pad_x)..(x1 + pad_x), (y0 - pad_y)..(y1 + pad_y))
}

/// One criterion's points (one marker per realization) and its mean per noise level.
fn draw_criterion<'a, 'b: 'a>(
    chart: &mut Chart<'a, 'b>,
    c: CriterionKind,
    points: &[(f64, f64, CriterionKind)],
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

    #[test]
    fn markers_one_per_value_plus_legend() {
        let spec = StudySpec {
            sigmas: vec![0.0, 0.005],
            realizations: 3,
            ..Default::default()
        };
        let rows: Vec<Row> = spec
            .runs()
            .iter()
            .map(|run| Row {
                sigma: run.sigma,
                realization: run.realization,
                criterion: run.criterion,
                job_id: None,
                status: "succeeded".into(),
                w0_31: Some(run.sigma + run.realization as f64),
                parameter_distance: None,
                test_residual_norm: None,
                tracking_error_norm: None,
                iterations: Some(3),
            })
            .collect();
        let svg = draw(Figure::Parameter, &spec, &rows, Some(0.5)).unwrap();
        assert!(svg.starts_with("<svg"));
        assert_eq!(svg.matches("<circle").count(), 6 + 1);
        assert_eq!(svg.matches("<polygon").count(), 6 + 1);
        assert!(svg.contains("noise standard deviation"));
        assert!(svg.contains("W0(3,1) [-]"));
        assert!(svg.contains("LS mean") && svg.contains("IV mean"));
    }
}
