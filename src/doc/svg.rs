//! Mission figures as SVG: the paper's Figure 2 panels for one result and Figure 3's overlay of several.
//!
//! [`mission_svg`] draws, over time, the positions x, y, z with their references (dashed) and
//! bounds (dotted), the attitude ψ, θ, φ, the swing angles α, β with their bounds, the thrust
//! u1, and the torques τψ, τθ, τφ — the same panels as the Python client's `plot_mission`.
//! [`compare_svg`] overlays several results, one colour per result, on panels for x, y, z, α,
//! β and u1 (the Python client's `plot_compare`).
//!
//! Non-finite samples (a run that diverged) are left out of the lines and the axis ranges, so
//! a failed mission still draws up to where it failed. In a comparison, the axes are scaled to
//! the runs that completed: a run that ended early is drawn until it ended or left the axes,
//! where a cross marks it, and its legend entry says when and why. The legend sits beside each
//! panel, never over a trace. Text is SVG `<text>`: no font files.

use plotters::coord::Shift;
use plotters::prelude::*;

use super::result::ResultDoc;

/// Width of a figure (px).
const WIDTH: u32 = 960;
/// Height of one panel (px).
const PANEL_HEIGHT: u32 = 240;
/// Height of the figure's title strip (px).
const TITLE_HEIGHT: u32 = 44;
/// Width of the legend column beside each panel (px).
const LEGEND_WIDTH: u32 = 230;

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
    /// Whether the panel's y range is fitted to this line; a line that is not is cut where it
    /// first leaves the range.
    scales: bool,
    /// The run ended early: the end of the line is marked with a cross.
    ended: bool,
}

impl Line {
    fn new(label: impl Into<String>, colour: RGBColor, dashed: bool, points: Vec<(f64, f64)>) -> Self {
        Self { label: label.into(), colour, dashed, points, scales: true, ended: false }
    }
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
        lines.push(Line::new(name, colour, false, column(&tr.t, &tr.outputs, col)));
        if references {
            // Each reference dashed in its signal's colour; the legend names them once.
            lines.push(Line::new("", colour, true, column(&tr.t, &tr.references, col)));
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
        .map(|(i, &(col, name))| Line::new(name, COLOURS[i % COLOURS.len()], false, column(&tr.t, &tr.inputs, col)))
        .collect();
    Panel { title: title.to_string(), unit, lines, bounds: Vec::new() }
}

/// How a run ended early (`diverged at 3.40 s`), or `None` when it completed.
fn ended(doc: &ResultDoc) -> Option<String> {
    use super::result::TerminationDoc as T;
    let why = match &doc.termination {
        T::Completed => return None,
        T::PlantError { .. } => "plant error",
        T::PolicyError { .. } => "policy error",
        T::Diverged { .. } => "diverged",
    };
    Some(format!("{why} at {:.2} s", doc.end_time))
}

/// A one-line summary of how a result ended and how it swung.
fn summary(doc: &ResultDoc) -> String {
    let end = ended(doc).unwrap_or_else(|| "completed".to_string());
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
    let (title, panels) = compare_panels(docs, labels);
    render(&title, &panels)
}

/// The title and panels of [`compare_svg`].
fn compare_panels(docs: &[ResultDoc], labels: Option<&[String]>) -> (String, Vec<Panel>) {
    let label = |i: usize| {
        labels.and_then(|l| l.get(i).cloned()).unwrap_or_else(|| format!("{} / {}", docs[i].controller, docs[i].estimator))
    };
    // The axes follow the runs that completed; if none did, every run.
    let any_held = docs.iter().any(|d| ended(d).is_none());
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
            let mut points = if is_output { column(&tr.t, &tr.outputs, col) } else { column(&tr.t, &tr.inputs, col) };
            let end = ended(doc);
            if end.is_some() {
                points.retain(|p| p.0 <= doc.end_time);
            }
            let name = match &end {
                Some(why) => format!("{}: {why}", label(i)),
                None => label(i),
            };
            let mut line = Line::new(name, COLOURS[i % COLOURS.len()], false, points);
            line.scales = end.is_none() || !any_held;
            line.ended = end.is_some();
            lines.push(line);
        }
        // References and bounds from a run that completed (its trajectory covers the mission).
        let whole = docs.iter().find(|d| ended(d).is_none()).or(docs.first());
        if let (true, Some(first)) = (is_output, whole) {
            if col < 3 {
                let reference = column(&first.trajectory.t, &first.trajectory.references, col);
                lines.push(Line::new("reference", BLACK, true, reference));
            }
            bounds = bound_lines(first, col);
        }
        panels.push(Panel { title: title.to_string(), unit, lines, bounds });
    }
    let names: Vec<String> = (0..docs.len()).map(label).collect();
    (format!("Comparison: {}", names.join(", ")), panels)
}

/// The y range of a panel (lines and bounds, finite values only), padded by 5 %; a flat or
/// empty panel gets a unit-wide range around its value.
fn y_range(panel: &Panel) -> (f64, f64) {
    let values = panel
        .lines
        .iter()
        .filter(|l| l.scales)
        .flat_map(|l| l.points.iter().map(|p| p.1))
        .chain(panel.bounds.iter().copied());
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

/// A tick label: as few decimals as the axis span needs, and never `-0`.
fn tick(v: f64, span: f64) -> String {
    let decimals = if span >= 20.0 {
        0
    } else if span >= 2.0 {
        1
    } else if span >= 0.2 {
        2
    } else {
        (-(span.max(1e-12)).log10()).ceil() as usize + 2
    };
    let s = format!("{v:.decimals$}");
    if s.trim_start_matches('-').chars().all(|c| c == '0' || c == '.') {
        s.trim_start_matches('-').to_string()
    } else {
        s
    }
}

/// `points` up to (not including) the first one outside `lo..=hi`.
fn within(points: &[(f64, f64)], (lo, hi): (f64, f64)) -> &[(f64, f64)] {
    let end = points.iter().position(|p| p.1 < lo || p.1 > hi).unwrap_or(points.len());
    &points[..end]
}

/// How a legend entry's sample line is drawn.
#[derive(Clone, Copy)]
enum Sample {
    Solid,
    Dashed,
    Dotted,
}

fn draw_panel(area: &DrawingArea<SVGBackend<'_>, Shift>, panel: &Panel, (t0, t1): (f64, f64)) -> Result<(), SvgError> {
    let (y0, y1) = y_range(panel);
    let (plot, side) = area.split_horizontally(WIDTH - LEGEND_WIDTH);
    let mut chart = ChartBuilder::on(&plot)
        .caption(&panel.title, ("sans-serif", 15))
        .margin(8)
        .x_label_area_size(32)
        .y_label_area_size(64)
        .build_cartesian_2d(t0..t1, y0..y1)
        .map_err(err)?;
    let (t_span, y_span) = (t1 - t0, y1 - y0);
    chart
        .configure_mesh()
        .light_line_style(WHITE.mix(0.0))
        .x_desc("t (s)")
        .y_desc(panel.unit)
        .x_label_formatter(&|v| tick(*v, t_span))
        .y_label_formatter(&|v| tick(*v, y_span))
        .draw()
        .map_err(err)?;
    let mut legend: Vec<(String, RGBColor, Sample)> = Vec::new();
    let mut references = false;
    for line in &panel.lines {
        // A line the axes were not fitted to stops where it leaves them.
        let points = if line.scales { &line.points[..] } else { within(&line.points, (y0, y1)) };
        let style = line.colour.stroke_width(if line.dashed { 1 } else { 2 });
        if line.dashed {
            chart.draw_series(DashedLineSeries::new(points.iter().copied(), 6, 4, style)).map_err(err)?;
        } else {
            chart.draw_series(LineSeries::new(points.iter().copied(), style)).map_err(err)?;
        }
        let cut = points.len() < line.points.len();
        if let (true, Some(&last)) = (line.ended || cut, points.last()) {
            chart.draw_series([Cross::new(last, 6, line.colour.stroke_width(2))]).map_err(err)?;
        }
        match (line.label.is_empty(), line.dashed) {
            (false, dashed) => {
                let label = if cut && !line.ended { format!("{} (leaves the axes)", line.label) } else { line.label.clone() };
                legend.push((label, line.colour, if dashed { Sample::Dashed } else { Sample::Solid }));
            }
            (true, true) => references = true,
            (true, false) => {}
        }
    }
    let grey = RGBColor(110, 110, 110);
    for value in &panel.bounds {
        chart.draw_series(DashedLineSeries::new([(t0, *value), (t1, *value)], 2, 3, grey.stroke_width(1))).map_err(err)?;
    }
    if references {
        legend.push(("references (dashed)".into(), grey, Sample::Dashed));
    }
    if !panel.bounds.is_empty() {
        legend.push(("bounds".into(), grey, Sample::Dotted));
    }
    draw_legend(&side, &legend)
}

/// The legend in its own column beside the panel: a sample of each line's stroke and its label.
fn draw_legend(area: &DrawingArea<SVGBackend<'_>, Shift>, entries: &[(String, RGBColor, Sample)]) -> Result<(), SvgError> {
    let font = ("sans-serif", 12).into_font().color(&BLACK);
    let note = ("sans-serif", 11).into_font().color(&RGBColor(90, 90, 90));
    let mut y = 40;
    for (label, colour, sample) in entries {
        // `name: how it ended` on two rows, so that a long name fits the column.
        let (name, why) = label.split_once(": ").map_or((label.as_str(), None), |(n, w)| (n, Some(w)));
        let (x0, x1) = (4, 28);
        let stroke = colour.stroke_width(2);
        match sample {
            Sample::Solid => area.draw(&PathElement::new(vec![(x0, y), (x1, y)], stroke)).map_err(err)?,
            Sample::Dashed | Sample::Dotted => {
                let (on, off) = if matches!(sample, Sample::Dashed) { (6, 3) } else { (2, 3) };
                let mut x = x0;
                while x < x1 {
                    let to = (x + on).min(x1);
                    area.draw(&PathElement::new(vec![(x, y), (to, y)], colour.stroke_width(1))).map_err(err)?;
                    x = to + off;
                }
            }
        }
        area.draw(&Text::new(name.to_string(), (x1 + 6, y - 7), font.clone())).map_err(err)?;
        if let Some(why) = why {
            y += 14;
            area.draw(&Text::new(why.to_string(), (x1 + 6, y - 7), note.clone())).map_err(err)?;
        }
        y += 18;
    }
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
    fn a_comparison_is_scaled_to_the_runs_that_held_and_marks_where_the_others_ended() {
        // The paper's Figure 3 trio: the unconstrained MPC and LQR diverge with the paper's
        // weights (MODEL.md's pitfalls), the constrained MPC holds.
        let held = flown(r#"{"duration": 6}"#);
        let lost = flown(r#"{"duration": 6, "controller": {"kind": "lqr", "estimator": "full-state", "saturate_baselines": false}}"#);
        assert!(ended(&held).is_none() && ended(&lost).is_some(), "{:?} / {:?}", held.termination, lost.termination);
        let docs = [held.clone(), lost.clone()];
        let (_, panels) = compare_panels(&docs, None);
        let alpha = &panels[3];
        assert_eq!(alpha.title, "Swing α");
        let (lo, hi) = y_range(alpha);
        let held_max = held.metrics.max_swing.alpha;
        assert!(hi <= 0.1047 * 1.2 + held_max, "the α axis follows the held run and the bounds, got up to {hi}");
        assert!(lo >= -0.2, "{lo}");
        let lost_line = &alpha.lines[1];
        assert!(lost_line.ended && !lost_line.scales);
        assert!(lost_line.label.contains("diverged at") || lost_line.label.contains("error at"), "{}", lost_line.label);
        assert!(lost_line.points.iter().all(|p| p.0 <= lost.end_time), "the trace ends where the run did");
        let svg = compare_svg(&docs, None).unwrap();
        let (name, why) = lost_line.label.split_once(": ").unwrap();
        assert!(svg.contains(name) && svg.contains(why), "the legend says when and why the run ended");
        assert!(!svg.contains(">-0.0<") && !svg.contains(">-0<"), "no negative-zero tick labels");
        // Alone, an ended run is scaled to itself.
        let (_, alone) = compare_panels(&[lost], None);
        assert!(alone[3].lines[0].scales);
    }

    #[test]
    fn ticks_and_the_cut_of_a_line_that_leaves_the_axes() {
        assert_eq!(tick(-0.0001, 1.0), "0.00");
        assert_eq!(tick(-0.0, 5.0), "0.0");
        assert_eq!(tick(-1.25, 1.0), "-1.25");
        assert_eq!(tick(12.0, 40.0), "12");
        assert_eq!(tick(0.0012, 0.01), "0.0012");
        let points = [(0.0, 0.1), (0.1, 0.5), (0.2, 3.0), (0.3, 0.2)];
        assert_eq!(within(&points, (-1.0, 1.0)), &points[..2]);
        assert_eq!(within(&points, (-5.0, 5.0)), &points[..]);
        let svg = mission_svg(&flown(r#"{"duration": 1}"#)).unwrap();
        assert!(svg.contains("references (dashed)"));
    }

    #[test]
    fn flat_and_empty_panels_get_a_usable_range() {
        let flat = Panel { title: String::new(), unit: "m", lines: vec![Line::new("", BLACK, false, vec![(0.0, 2.0), (1.0, 2.0)])], bounds: vec![] };
        let (lo, hi) = y_range(&flat);
        assert!(lo < 2.0 && hi > 2.0);
        let empty = Panel { title: String::new(), unit: "m", lines: vec![], bounds: vec![] };
        assert_eq!(y_range(&empty), (-1.0, 1.0));
    }
}
