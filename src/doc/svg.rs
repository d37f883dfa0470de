//! Mission figures as SVG: the paper's Figure 2 panels for one result and Figure 3's overlay of several.
//!
//! [`mission_svg`] draws, over time, the positions x, y, z with their references (dashed) and
//! bounds (dotted), the attitude ψ, θ, φ, the swing angles α, β with their bounds, the thrust
//! u1, and the torques τψ, τθ, τφ — the same panels as the Python client's `plot_mission`.
//! [`compare_svg`] overlays several results, one colour per result, on panels for x, y, z, α,
//! β and u1 (the Python client's `plot_compare`).
//!
//! Non-finite samples (a run that diverged) are left out of the lines and the axis ranges, so
//! a failed mission still draws up to where it failed. Text is SVG `<text>`: no font files.

use plotters::coord::Shift;
use plotters::prelude::*;

use super::result::ResultDoc;

/// Width of a figure (px).
const WIDTH: u32 = 960;
/// Height of one panel (px).
const PANEL_HEIGHT: u32 = 240;
/// Height of the figure's title strip (px).
const TITLE_HEIGHT: u32 = 44;

/// One colour per signal within a panel, and per result in a comparison.
const COLOURS: [RGBColor; 6] = [
    RGBColor(31, 119, 180),
    RGBColor(214, 39, 40),
    RGBColor(44, 160, 44),
    RGBColor(255, 127, 14),
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
];

/// The plotting failed (the backend reports nothing else for an in-memory string).
#[derive(Debug, thiserror::Error)]
#[error("rendering the figure: {0}")]
pub struct SvgError(String);

/// One line of a panel: a label, a colour, and points `(t, value)`.
struct Line {
    label: String,
    colour: RGBColor,
    dashed: bool,
    points: Vec<(f64, f64)>,
}

/// A panel: its title, the y-axis unit, its lines, and the values of its horizontal bound lines.
struct Panel {
    title: String,
    unit: &'static str,
    lines: Vec<Line>,
    bounds: Vec<f64>,
}

/// Points of column `col` of `rows` against `t`, finite ones only.
fn column<const N: usize>(t: &[f64], rows: &[[f64; N]], col: usize) -> Vec<(f64, f64)> {
    t.iter()
        .zip(rows)
        .map(|(&t, r)| (t, r[col]))
        .filter(|(t, v)| t.is_finite() && v.is_finite())
        .collect()
}

/// The finite bounds of output `col` of `doc`.
fn bound_lines(doc: &ResultDoc, col: usize) -> Vec<f64> {
    [doc.bounds.lower[col], doc.bounds.upper[col]].into_iter().flatten().collect()
}

/// Panel of outputs `cols` (with names), each with its reference when `references`, and bounds.
fn output_panel(doc: &ResultDoc, title: &str, unit: &'static str, cols: &[(usize, &str)], references: bool) -> Panel {
    let tr = &doc.trajectory;
    let mut lines = Vec::new();
    let mut bounds = Vec::new();
    for (i, &(col, name)) in cols.iter().enumerate() {
        let colour = COLOURS[i % COLOURS.len()];
        lines.push(Line { label: name.to_string(), colour, dashed: false, points: column(&tr.t, &tr.outputs, col) });
        if references {
            // One legend entry for all references (dashed, in each signal's colour).
            let label = if i == 0 { "references".to_string() } else { String::new() };
            lines.push(Line { label, colour, dashed: true, points: column(&tr.t, &tr.references, col) });
        }
        bounds.extend(bound_lines(doc, col));
    }
    Panel { title: title.to_string(), unit, lines, bounds }
}

/// Panel of inputs `cols` (with names).
fn input_panel(doc: &ResultDoc, title: &str, unit: &'static str, cols: &[(usize, &str)]) -> Panel {
    let tr = &doc.trajectory;
    let lines = cols
        .iter()
        .enumerate()
        .map(|(i, &(col, name))| Line {
            label: name.to_string(),
            colour: COLOURS[i % COLOURS.len()],
            dashed: false,
            points: column(&tr.t, &tr.inputs, col),
        })
        .collect();
    Panel { title: title.to_string(), unit, lines, bounds: Vec::new() }
}

/// A one-line summary of how a result ended and how it swung.
fn summary(doc: &ResultDoc) -> String {
    let end = match &doc.termination {
        super::result::TerminationDoc::Completed => "completed".to_string(),
        super::result::TerminationDoc::PlantError { .. } => format!("plant error at {:.2} s", doc.end_time),
        super::result::TerminationDoc::PolicyError { .. } => format!("policy error at {:.2} s", doc.end_time),
        super::result::TerminationDoc::Diverged { .. } => format!("diverged at {:.2} s", doc.end_time),
    };
    let swing = &doc.metrics.max_swing;
    format!(
        "{} / {}: {end}, max |α| {:.4} rad, max |β| {:.4} rad",
        doc.controller, doc.estimator, swing.alpha, swing.beta
    )
}

/// The paper's Figure 2 for one mission result, as an SVG document.
pub fn mission_svg(doc: &ResultDoc) -> Result<String, SvgError> {
    let panels = vec![
        output_panel(doc, "Positions", "m", &[(0, "x"), (1, "y"), (2, "z")], true),
        output_panel(doc, "Attitude", "rad", &[(3, "ψ"), (4, "θ"), (5, "φ")], false),
        output_panel(doc, "Swing angles", "rad", &[(6, "α"), (7, "β")], false),
        input_panel(doc, "Thrust", "N", &[(0, "u1")]),
        input_panel(doc, "Torques", "N·m", &[(1, "τψ"), (2, "τθ"), (3, "τφ")]),
    ];
    render(&summary(doc), &panels)
}

/// The paper's Figure 3: several results overlaid (x, y, z, α, β, u1), one colour per result,
/// labelled by `labels` (the controller names when `None` or too short).
pub fn compare_svg(docs: &[ResultDoc], labels: Option<&[String]>) -> Result<String, SvgError> {
    let label = |i: usize| {
        labels.and_then(|l| l.get(i).cloned()).unwrap_or_else(|| format!("{} / {}", docs[i].controller, docs[i].estimator))
    };
    let signals: [(&str, &'static str, bool, usize); 6] = [
        ("Position x", "m", true, 0),
        ("Position y", "m", true, 1),
        ("Position z", "m", true, 2),
        ("Swing α", "rad", true, 6),
        ("Swing β", "rad", true, 7),
        ("Thrust u1", "N", false, 0),
    ];
    let mut panels = Vec::new();
    for (title, unit, is_output, col) in signals {
        let mut lines = Vec::new();
        let mut bounds = Vec::new();
        for (i, doc) in docs.iter().enumerate() {
            let tr = &doc.trajectory;
            let points = if is_output { column(&tr.t, &tr.outputs, col) } else { column(&tr.t, &tr.inputs, col) };
            lines.push(Line { label: label(i), colour: COLOURS[i % COLOURS.len()], dashed: false, points });
        }
        if let (true, Some(first)) = (is_output, docs.first()) {
            if col < 3 {
                lines.push(Line {
                    label: "reference".into(),
                    colour: BLACK,
                    dashed: true,
                    points: column(&first.trajectory.t, &first.trajectory.references, col),
                });
            }
            bounds = bound_lines(first, col);
        }
        panels.push(Panel { title: title.to_string(), unit, lines, bounds });
    }
    let names: Vec<String> = (0..docs.len()).map(label).collect();
    render(&format!("Comparison: {}", names.join(", ")), &panels)
}

/// The y range of a panel (lines and bounds, finite values only), padded by 5 %; a flat or
/// empty panel gets a unit-wide range around its value.
fn y_range(panel: &Panel) -> (f64, f64) {
    let values = panel.lines.iter().flat_map(|l| l.points.iter().map(|p| p.1)).chain(panel.bounds.iter().copied());
    let (lo, hi) = values.fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), v| (lo.min(v), hi.max(v)));
    if !lo.is_finite() {
        return (-1.0, 1.0);
    }
    let span = hi - lo;
    if !span.is_finite() {
        // Values near ±f64::MAX in one panel: no finite axis holds them.
        return (-1.0, 1.0);
    }
    if span < 1e-9 * (1.0 + lo.abs()) {
        let half = 0.5 * (1.0 + lo.abs()) * 0.1;
        return (lo - half, hi + half);
    }
    (lo - 0.05 * span, hi + 0.05 * span)
}

/// The t range shared by all panels.
fn t_range(panels: &[Panel]) -> (f64, f64) {
    let ts = panels.iter().flat_map(|p| p.lines.iter().flat_map(|l| l.points.iter().map(|p| p.0)));
    let (lo, hi) = ts.fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), t| (lo.min(t), hi.max(t)));
    if !lo.is_finite() || hi <= lo {
        (0.0, 1.0)
    } else {
        (lo, hi)
    }
}

fn err<E: std::fmt::Debug>(e: E) -> SvgError {
    SvgError(format!("{e:?}"))
}

/// Draws `panels` stacked vertically under `title`.
fn render(title: &str, panels: &[Panel]) -> Result<String, SvgError> {
    let height = TITLE_HEIGHT + PANEL_HEIGHT * panels.len() as u32;
    let mut buf = String::new();
    {
        let root = SVGBackend::with_string(&mut buf, (WIDTH, height)).into_drawing_area();
        root.fill(&WHITE).map_err(err)?;
        let (head, body) = root.split_vertically(TITLE_HEIGHT);
        head.draw_text(title, &("sans-serif", 18).into_font().color(&BLACK), (16, 14)).map_err(err)?;
        let (t0, t1) = t_range(panels);
        for (panel, area) in panels.iter().zip(body.split_evenly((panels.len(), 1))) {
            draw_panel(&area, panel, (t0, t1))?;
        }
        root.present().map_err(err)?;
    }
    Ok(buf)
}

fn draw_panel(area: &DrawingArea<SVGBackend<'_>, Shift>, panel: &Panel, (t0, t1): (f64, f64)) -> Result<(), SvgError> {
    let (y0, y1) = y_range(panel);
    let mut chart = ChartBuilder::on(area)
        .caption(&panel.title, ("sans-serif", 15))
        .margin(8)
        .x_label_area_size(32)
        .y_label_area_size(64)
        .build_cartesian_2d(t0..t1, y0..y1)
        .map_err(err)?;
    chart
        .configure_mesh()
        .light_line_style(WHITE.mix(0.0))
        .x_desc("t (s)")
        .y_desc(panel.unit)
        .draw()
        .map_err(err)?;
    for line in &panel.lines {
        let style = line.colour.stroke_width(if line.dashed { 1 } else { 2 });
        let colour = line.colour;
        let legend = move |(x, y): (i32, i32)| PathElement::new(vec![(x, y), (x + 18, y)], colour.stroke_width(2));
        let series = if line.dashed {
            chart.draw_series(DashedLineSeries::new(line.points.iter().copied(), 6, 4, style)).map_err(err)?
        } else {
            chart.draw_series(LineSeries::new(line.points.iter().copied(), style)).map_err(err)?
        };
        if !line.label.is_empty() {
            series.label(&line.label).legend(legend);
        }
    }
    let grey = RGBColor(110, 110, 110);
    for (i, value) in panel.bounds.iter().enumerate() {
        let series = chart
            .draw_series(DashedLineSeries::new([(t0, *value), (t1, *value)], 2, 3, grey.stroke_width(1)))
            .map_err(err)?;
        // One legend entry for all bounds of a panel keeps the legend short.
        if i == 0 {
            series.label("bounds").legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 18, y)], grey.stroke_width(1)));
        }
    }
    chart
        .configure_series_labels()
        .position(SeriesLabelPosition::UpperRight)
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK.mix(0.3))
        .label_font(("sans-serif", 12))
        .draw()
        .map_err(err)?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::doc::{parse_mission, ResultDoc};
    use crate::service::run_mission;

    fn flown(json: &str) -> ResultDoc {
        let spec = parse_mission(json).unwrap();
        let result = run_mission(&spec).unwrap();
        ResultDoc::new(spec.controller.kind, spec.controller.estimator, &result)
    }

    #[test]
    fn mission_figure_has_every_panel_and_the_bounds() {
        let doc = flown(r#"{"duration": 2, "controller": {"estimator": "full-state"}}"#);
        let svg = mission_svg(&doc).unwrap();
        assert!(svg.starts_with("<svg") && svg.trim_end().ends_with("</svg>"), "a whole SVG document");
        for title in ["Positions", "Attitude", "Swing angles", "Thrust", "Torques", "bounds", "references"] {
            assert!(svg.contains(title), "missing `{title}`");
        }
        // The bound lines sit at the swing bounds: their labels are on the y axis only if the
        // range reaches them, so check the range does.
        let panel = output_panel(&doc, "Swing angles", "rad", &[(6, "α"), (7, "β")], false);
        let (lo, hi) = y_range(&panel);
        assert!(lo <= -0.1745 && hi >= 0.1745, "swing range {lo}..{hi} includes the β bounds");
        assert!(svg.matches("<polyline").count() >= 12, "one polyline per signal at least");
    }

    #[test]
    fn a_diverged_run_still_draws() {
        // LQR with the paper's R loses the payload: the trajectory ends early, maybe non-finite.
        let doc = flown(r#"{"duration": 10, "controller": {"kind": "lqr", "estimator": "full-state", "saturate_baselines": false}}"#);
        let mut doc = doc;
        doc.trajectory.outputs.push([f64::NAN; 8]);
        doc.trajectory.inputs.push([f64::INFINITY; 4]);
        doc.trajectory.t.push(doc.end_time + 0.01);
        let svg = mission_svg(&doc).unwrap();
        assert!(!svg.contains("NaN") && !svg.contains("inf"), "no non-finite coordinates in the SVG");
    }

    #[test]
    fn comparison_labels_each_result() {
        let a = flown(r#"{"duration": 1, "controller": {"estimator": "full-state"}}"#);
        let b = flown(r#"{"duration": 1, "controller": {"kind": "lqr", "estimator": "full-state"}}"#);
        let svg = compare_svg(&[a, b], Some(&["tuned MPC".to_string(), "LQR".to_string()])).unwrap();
        for s in ["tuned MPC", "LQR", "Position x", "Swing β", "Thrust u1", "reference"] {
            assert!(svg.contains(s), "missing `{s}`");
        }
    }

    #[test]
    fn flat_and_empty_panels_get_a_usable_range() {
        let flat = Panel { title: String::new(), unit: "m", lines: vec![Line { label: String::new(), colour: BLACK, dashed: false, points: vec![(0.0, 2.0), (1.0, 2.0)] }], bounds: vec![] };
        let (lo, hi) = y_range(&flat);
        assert!(lo < 2.0 && hi > 2.0);
        let empty = Panel { title: String::new(), unit: "m", lines: vec![], bounds: vec![] };
        assert_eq!(y_range(&empty), (-1.0, 1.0));
    }
}
