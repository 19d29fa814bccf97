//! A succeeded job's figures as SVG, drawn with plotters like the study's: the criterion
//! per iteration (`convergence`, log scale), the fit `u` and `F(y)` over time with the
//! residual below it (`fit`), and, for a simulated dataset, the noiseless tracking error
//! `r - y` with the learned feedforward and without it (`tracking`), replayed on the
//! recorded closed loop exactly as the `tracking_error_norm` metrics are.

use std::ops::Range;

use plotters::coord::Shift;
use plotters::coord::ranged1d::{AsRangedCoord, Ranged, ValueFormatter};
use plotters::prelude::*;

use crate::control::simulation::SimulationSpec;
use crate::nn::Network;
use crate::pipeline::spec::JobMetrics;
use crate::study::figures::{FigureError, plain};
use crate::train::metrics::residuals;

/// Which figure of a job.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum JobFigure {
    /// Criterion value per iteration.
    Convergence,
    /// `u`, `F(y)` and the residual over time.
    Fit,
    /// `r - y` with and without the feedforward (simulated datasets only).
    Tracking,
}

impl JobFigure {
    /// All figures, in link order.
    pub const ALL: [JobFigure; 3] = [JobFigure::Convergence, JobFigure::Fit, JobFigure::Tracking];

    /// The name in URLs (`{name}.svg`).
    pub fn name(self) -> &'static str {
        match self {
            JobFigure::Convergence => "convergence",
            JobFigure::Fit => "fit",
            JobFigure::Tracking => "tracking",
        }
    }

    /// Parses a name (without `.svg`).
    pub fn parse(s: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|f| f.name() == s)
    }
}

/// At most this many points per drawn series: longer signals are drawn as their envelope
/// (the minimum and maximum of each of `MAX_POINTS / 2` buckets), which keeps every peak.
pub const MAX_POINTS: usize = 4000;

const SIZE: (u32, u32) = (900, 560);
const RED: RGBColor = RGBColor(214, 39, 40);
const BLUE: RGBColor = RGBColor(31, 119, 180);
const GREY: RGBColor = RGBColor(110, 110, 110);

/// `(t, v)` with `t = k ts` (s), reduced to its envelope when longer than [`MAX_POINTS`].
pub fn envelope(ts: f64, offset: usize, v: &[f64]) -> Vec<(f64, f64)> {
    let at = |k: usize| ((k + offset) as f64 * ts, v[k]);
    if v.len() <= MAX_POINTS {
        return (0..v.len()).map(at).collect();
    }
    let bucket = v.len().div_ceil(MAX_POINTS / 2);
    let mut out = Vec::with_capacity(MAX_POINTS);
    for start in (0..v.len()).step_by(bucket) {
        let end = (start + bucket).min(v.len());
        let (mut lo, mut hi) = (start, start);
        for k in start..end {
            if v[k] < v[lo] {
                lo = k;
            }
            if v[k] > v[hi] {
                hi = k;
            }
        }
        out.push(at(lo.min(hi)));
        if lo != hi {
            out.push(at(lo.max(hi)));
        }
    }
    out
}

/// The smallest and largest of `values` (finite ones), padded when they coincide.
fn span(values: impl Iterator<Item = f64>) -> (f64, f64) {
    let (lo, hi) = values
        .filter(|v| v.is_finite())
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), v| {
            (a.min(v), b.max(v))
        });
    if !lo.is_finite() {
        return (0.0, 1.0);
    }
    if hi - lo <= 1e-12 * lo.abs().max(hi.abs()).max(1e-300) {
        let d = 0.05 * lo.abs().max(1e-12);
        return (lo - d, hi + d);
    }
    (lo, hi)
}

fn padded((lo, hi): (f64, f64)) -> Range<f64> {
    let d = 0.05 * (hi - lo);
    (lo - d)..(hi + d)
}

/// A log range around positive `(lo, hi)`, a little wider on both sides.
fn log_range((lo, hi): (f64, f64)) -> Range<f64> {
    (lo / 1.5)..(hi * 1.5)
}

/// One drawn line: points, colour, width and legend label.
struct Series<'a> {
    points: Vec<(f64, f64)>,
    color: RGBColor,
    width: u32,
    label: &'a str,
}

/// Draws `series` on `area` with the given axes (x linear, y any f64 coordinate).
fn chart<Y>(
    area: &DrawingArea<SVGBackend<'_>, Shift>,
    caption: &str,
    x: Range<f64>,
    y: Y,
    (xdesc, ydesc): (&str, &str),
    series: Vec<Series<'_>>,
) -> Result<(), FigureError>
where
    Y: AsRangedCoord<Value = f64>,
    Y::CoordDescType: ValueFormatter<f64>,
    <Y as AsRangedCoord>::CoordDescType: Ranged<ValueType = f64>,
{
    let mut chart = ChartBuilder::on(area)
        .caption(caption, ("sans-serif", 20))
        .margin(10)
        .x_label_area_size(40)
        .y_label_area_size(80)
        .build_cartesian_2d(x, y)?;
    chart
        .configure_mesh()
        .x_desc(xdesc)
        .y_desc(ydesc)
        .x_label_formatter(&|v| plain(*v))
        .y_label_formatter(&|v| plain(*v))
        .draw()?;
    for s in series {
        let style = s.color.stroke_width(s.width);
        chart
            .draw_series(LineSeries::new(s.points, style))?
            .label(s.label)
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], style));
    }
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .position(SeriesLabelPosition::UpperRight)
        .draw()?;
    Ok(())
}

/// Renders into an SVG string.
fn svg(
    draw: impl FnOnce(&DrawingArea<SVGBackend<'_>, Shift>) -> Result<(), FigureError>,
) -> Result<String, FigureError> {
    let mut buf = String::new();
    {
        let root = SVGBackend::with_string(&mut buf, SIZE).into_drawing_area();
        root.fill(&WHITE)?;
        draw(&root)?;
        root.present()?;
    }
    Ok(buf)
}

/// The criterion per iteration on a log axis: iteration 0 is `cost_initial`, iteration i
/// the cost after it (`cost_history`).
pub fn convergence(m: &JobMetrics) -> Result<String, FigureError> {
    let costs: Vec<f64> = std::iter::once(m.cost_initial)
        .chain(m.cost_history.iter().copied())
        .collect();
    let floor = costs
        .iter()
        .copied()
        .filter(|c| *c > 0.0 && c.is_finite())
        .fold(f64::INFINITY, f64::min);
    let floor = if floor.is_finite() { floor } else { 1e-300 };
    let points: Vec<(f64, f64)> = costs
        .iter()
        .enumerate()
        .map(|(i, c)| (i as f64, c.max(floor)))
        .collect();
    let x = -0.5..(points.len() as f64 - 0.5).max(1.0);
    let y = log_range(span(points.iter().map(|p| p.1))).log_scale();
    let caption = format!(
        "Convergence: {} criterion, {} iterations",
        m.criterion.as_str().to_uppercase(),
        m.iterations
    );
    svg(|root| {
        chart(
            root,
            &caption,
            x,
            y,
            ("iteration", "criterion [N²]"),
            vec![Series {
                points,
                color: BLUE,
                width: 2,
                label: "criterion after the iteration",
            }],
        )
    })
}

/// The fit on the training data: `u` and `F(y)` over time (from sample `p`, where the
/// delay line is full), and the residual `u - F(y)` below.
pub fn fit(net: &Network, u: &[f64], y: &[f64]) -> Result<String, FigureError> {
    let p = net.lags;
    let res = residuals(net, u, y);
    let fy: Vec<f64> = res.iter().zip(&u[p..]).map(|(e, u)| u - e).collect();
    let (pu, pf, pe) = (
        envelope(net.ts, p, &u[p..p + res.len()]),
        envelope(net.ts, p, &fy),
        envelope(net.ts, p, &res),
    );
    let t_end = (p + res.len()).max(p + 1) as f64 * net.ts;
    let x = (p as f64 * net.ts)..t_end;
    let top_y = padded(span(pu.iter().chain(&pf).map(|p| p.1)));
    let bottom_y = padded(span(pe.iter().map(|p| p.1)));
    svg(|root| {
        let (top, bottom) = root.split_vertically(SIZE.1 * 3 / 5);
        chart(
            &top,
            "Fit on the training data",
            x.clone(),
            top_y,
            ("time [s]", "force [N]"),
            vec![
                Series {
                    points: pu,
                    color: GREY,
                    width: 2,
                    label: "u (measured)",
                },
                Series {
                    points: pf,
                    color: RED,
                    width: 1,
                    label: "F(y) (model)",
                },
            ],
        )?;
        chart(
            &bottom,
            "Residual u − F(y)",
            x,
            bottom_y,
            ("time [s]", "residual [N]"),
            vec![Series {
                points: pe,
                color: BLUE,
                width: 1,
                label: "u − F(y)",
            }],
        )
    })
}

/// The noiseless tracking errors `r - y` (m) of the recorded loop with the feedforward
/// `F(r)` and without: what `tracking_error_norm` and
/// `tracking_error_norm_without_feedforward` are the norms of. `r` is the dataset's
/// recorded reference, or the experiment's when the dataset has none.
pub fn tracking_errors(
    sim: &SimulationSpec,
    r: Option<&[f64]>,
    net: &Network,
) -> Result<(Vec<f64>, Vec<f64>), String> {
    let cl = sim.closed_loop().map_err(|e| e.to_string())?;
    let r = match r {
        Some(r) => r.to_vec(),
        None => sim.reference().map_err(|e| e.to_string())?,
    };
    let f = net.feedforward_held(&r);
    let err = |ff: Option<&[f64]>| -> Result<Vec<f64>, String> {
        let s = cl.simulate(&r, ff, 0.0, 0).map_err(|e| e.to_string())?;
        Ok(s.r.iter().zip(&s.y).map(|(r, y)| r - y).collect())
    };
    Ok((err(Some(&f))?, err(None)?))
}

/// The two tracking errors over time: `|r - y|` on a log axis when the two differ by more
/// than a decade and a half (a good feedforward), `r - y` on a linear axis otherwise.
pub fn tracking(ts: f64, with: &[f64], without: &[f64]) -> Result<String, FigureError> {
    let peak = |v: &[f64]| v.iter().fold(0.0f64, |m, e| m.max(e.abs()));
    let (pw, po) = (peak(with), peak(without));
    let log = pw > 0.0 && po > 0.0 && (po / pw > 30.0 || pw / po > 30.0);
    let t_end = (with.len().max(1)) as f64 * ts;
    let x = 0.0..t_end;
    let caption = "Noiseless tracking error on the recorded loop";
    if log {
        let floor = pw.min(po) * 1e-3;
        let abs = |v: &[f64]| -> Vec<f64> { v.iter().map(|e| e.abs().max(floor)).collect() };
        let (a, b) = (abs(with), abs(without));
        let series = vec![
            Series {
                points: envelope(ts, 0, &b),
                color: GREY,
                width: 1,
                label: "without feedforward",
            },
            Series {
                points: envelope(ts, 0, &a),
                color: RED,
                width: 1,
                label: "with the learned feedforward",
            },
        ];
        let y = log_range((floor, pw.max(po))).log_scale();
        svg(|root| chart(root, caption, x, y, ("time [s]", "|r − y| [m]"), series))
    } else {
        let series = vec![
            Series {
                points: envelope(ts, 0, without),
                color: GREY,
                width: 1,
                label: "without feedforward",
            },
            Series {
                points: envelope(ts, 0, with),
                color: RED,
                width: 1,
                label: "with the learned feedforward",
            },
        ];
        let y = padded(span(with.iter().chain(without).copied()));
        svg(|root| chart(root, caption, x, y, ("time [s]", "r − y [m]"), series))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn envelope_keeps_every_extreme_and_bounds_the_points() {
        let v: Vec<f64> = (0..100_003).map(|k| ((k * 7919) % 1000) as f64).collect();
        let e = envelope(1e-3, 2, &v);
        assert!(e.len() <= MAX_POINTS, "{}", e.len());
        let max = e.iter().fold(f64::NEG_INFINITY, |m, p| m.max(p.1));
        let min = e.iter().fold(f64::INFINITY, |m, p| m.min(p.1));
        assert_eq!((min, max), (0.0, 999.0));
        assert!(e.windows(2).all(|w| w[0].0 < w[1].0), "time increases");
        let short = envelope(0.5, 1, &[3.0, 4.0]);
        assert_eq!(short, vec![(0.5, 3.0), (1.0, 4.0)]);
    }
}
