//! A small SVG writer for the run report's pictures (`report.html`): bar charts, histograms,
//! line charts, scatter plots and graphs, each a self-contained `<svg>` element (no script, no
//! external file). Coordinates are SVG pixels (y down); [`Frame`] maps data to them.

use std::fmt::Write;

/// Escapes text for XML.
pub fn escape(s: &str) -> String {
    s.replace('&', "&amp;").replace('<', "&lt;").replace('>', "&gt;").replace('"', "&quot;")
}

/// Colours of components / series, in order (the largest model first).
pub const PALETTE: [&str; 10] =
    ["#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b", "#e377c2", "#7f7f7f", "#bcbd22", "#17becf"];

/// An SVG image being drawn.
pub struct Svg {
    width: f64,
    height: f64,
    body: String,
}

impl Svg {
    pub fn new(width: f64, height: f64) -> Self {
        Self { width, height, body: String::new() }
    }

    pub fn rect(&mut self, x: f64, y: f64, w: f64, h: f64, fill: &str) {
        let _ = write!(
            self.body,
            r#"<rect x="{x:.1}" y="{y:.1}" width="{:.1}" height="{:.1}" fill="{fill}"/>"#,
            w.max(0.0),
            h.max(0.0)
        );
    }

    pub fn line(&mut self, (x1, y1): (f64, f64), (x2, y2): (f64, f64), stroke: &str, width: f64, opacity: f64) {
        let _ = write!(
            self.body,
            r#"<line x1="{x1:.1}" y1="{y1:.1}" x2="{x2:.1}" y2="{y2:.1}" stroke="{stroke}" stroke-width="{width:.2}" stroke-opacity="{opacity:.3}"/>"#
        );
    }

    pub fn circle(&mut self, (cx, cy): (f64, f64), r: f64, fill: &str, opacity: f64) {
        let _ = write!(
            self.body,
            r#"<circle cx="{cx:.1}" cy="{cy:.1}" r="{r:.2}" fill="{fill}" fill-opacity="{opacity:.3}"/>"#
        );
    }

    pub fn polyline(&mut self, points: &[(f64, f64)], stroke: &str, width: f64) {
        let pts: Vec<String> = points.iter().map(|(x, y)| format!("{x:.1},{y:.1}")).collect();
        let _ = write!(
            self.body,
            r#"<polyline points="{}" fill="none" stroke="{stroke}" stroke-width="{width:.2}"/>"#,
            pts.join(" ")
        );
    }

    /// Text; `anchor` is `start`, `middle` or `end`.
    pub fn text(&mut self, (x, y): (f64, f64), text: &str, size: f64, anchor: &str) {
        let _ = write!(
            self.body,
            r#"<text x="{x:.1}" y="{y:.1}" font-size="{size:.0}" text-anchor="{anchor}" font-family="sans-serif">{}</text>"#,
            escape(text)
        );
    }

    /// Text rotated by -90° (a y-axis label).
    pub fn vtext(&mut self, (x, y): (f64, f64), text: &str, size: f64) {
        let _ = write!(
            self.body,
            r#"<text x="{x:.1}" y="{y:.1}" font-size="{size:.0}" text-anchor="middle" font-family="sans-serif" transform="rotate(-90 {x:.1} {y:.1})">{}</text>"#,
            escape(text)
        );
    }

    pub fn finish(self) -> String {
        format!(
            r#"<svg xmlns="http://www.w3.org/2000/svg" width="{w:.0}" height="{h:.0}" viewBox="0 0 {w:.0} {h:.0}"><rect width="100%" height="100%" fill="white"/>{}</svg>"#,
            self.body,
            w = self.width,
            h = self.height
        )
    }
}

/// A plot area: data ranges mapped onto a pixel rectangle.
#[derive(Debug, Clone, Copy)]
pub struct Frame {
    pub left: f64,
    pub top: f64,
    pub width: f64,
    pub height: f64,
    pub x: (f64, f64),
    pub y: (f64, f64),
}

impl Frame {
    pub fn px(&self, x: f64) -> f64 {
        let (a, b) = self.x;
        self.left + if b > a { (x - a) / (b - a) * self.width } else { 0.5 * self.width }
    }
    pub fn py(&self, y: f64) -> f64 {
        let (a, b) = self.y;
        self.top + self.height - if b > a { (y - a) / (b - a) * self.height } else { 0.5 * self.height }
    }
    pub fn at(&self, x: f64, y: f64) -> (f64, f64) {
        (self.px(x), self.py(y))
    }

    /// Axes with `ticks` ticks each, labels and a title.
    pub fn axes(&self, svg: &mut Svg, title: &str, xlabel: &str, ylabel: &str, ticks: usize) {
        let (l, t, w, h) = (self.left, self.top, self.width, self.height);
        svg.line((l, t + h), (l + w, t + h), "#333", 1.0, 1.0);
        svg.line((l, t), (l, t + h), "#333", 1.0, 1.0);
        for k in 0..=ticks {
            let f = k as f64 / ticks as f64;
            let xv = self.x.0 + f * (self.x.1 - self.x.0);
            let yv = self.y.0 + f * (self.y.1 - self.y.0);
            svg.line((l + f * w, t + h), (l + f * w, t + h + 4.0), "#333", 1.0, 1.0);
            svg.text((l + f * w, t + h + 16.0), &tick_label(xv), 11.0, "middle");
            svg.line((l - 4.0, t + h - f * h), (l, t + h - f * h), "#333", 1.0, 1.0);
            svg.line((l, t + h - f * h), (l + w, t + h - f * h), "#ddd", 0.5, 1.0);
            svg.text((l - 7.0, t + h - f * h + 4.0), &tick_label(yv), 11.0, "end");
        }
        svg.text((l + w / 2.0, t - 10.0), title, 14.0, "middle");
        svg.text((l + w / 2.0, t + h + 34.0), xlabel, 12.0, "middle");
        svg.vtext((l - 44.0, t + h / 2.0), ylabel, 12.0);
    }
}

fn tick_label(v: f64) -> String {
    let a = v.abs();
    if a == 0.0 {
        "0".into()
    } else if a >= 1e5 || a < 1e-2 {
        format!("{v:.1e}")
    } else if a >= 100.0 || (v.fract() == 0.0) {
        format!("{v:.0}")
    } else if a >= 10.0 {
        format!("{v:.1}")
    } else {
        format!("{v:.2}")
    }
}

/// Horizontal bars `(label, value, note)`: the stage times.
pub fn bar_chart(bars: &[(String, f64, String)], title: &str, unit: &str) -> String {
    let row = 26.0;
    let (left, width) = (170.0, 520.0);
    let height = 60.0 + row * bars.len() as f64;
    let mut svg = Svg::new(left + width + 140.0, height);
    svg.text(((left + width) / 2.0, 20.0), title, 14.0, "middle");
    let max = bars.iter().map(|b| b.1).fold(0.0, f64::max).max(1e-9);
    for (k, (label, value, note)) in bars.iter().enumerate() {
        let y = 36.0 + row * k as f64;
        svg.text((left - 8.0, y + 15.0), label, 12.0, "end");
        svg.rect(left, y + 3.0, width * value / max, row - 8.0, PALETTE[0]);
        svg.text((left + width * value / max + 6.0, y + 15.0), &format!("{value:.2} {unit} {note}"), 11.0, "start");
    }
    svg.finish()
}

/// A histogram of `values` over `range` in `bins` bins (values outside go to the end bins).
pub fn histogram(values: &[f64], range: (f64, f64), bins: usize, title: &str, xlabel: &str) -> String {
    let mut counts = vec![0usize; bins.max(1)];
    let (a, b) = range;
    for &v in values.iter().filter(|v| v.is_finite()) {
        let k = (((v - a) / (b - a)) * bins as f64).floor().clamp(0.0, bins as f64 - 1.0) as usize;
        counts[k] += 1;
    }
    let max = counts.iter().copied().max().unwrap_or(0).max(1) as f64;
    let frame = Frame { left: 70.0, top: 36.0, width: 420.0, height: 220.0, x: range, y: (0.0, max) };
    let mut svg = Svg::new(520.0, 310.0);
    frame.axes(&mut svg, title, xlabel, "count", 5);
    let bw = frame.width / bins as f64;
    for (k, &c) in counts.iter().enumerate() {
        let h = frame.height * c as f64 / max;
        svg.rect(frame.left + bw * k as f64 + 0.5, frame.top + frame.height - h, bw - 1.0, h, PALETTE[0]);
    }
    svg.finish()
}

/// Line chart of `series` `(name, points, colour)`.
pub fn line_chart(
    series: &[(String, Vec<(f64, f64)>, &str)],
    x: (f64, f64),
    y: (f64, f64),
    title: &str,
    xlabel: &str,
    ylabel: &str,
) -> String {
    let frame = Frame { left: 70.0, top: 36.0, width: 420.0, height: 220.0, x, y };
    let mut svg = Svg::new(640.0, 310.0);
    frame.axes(&mut svg, title, xlabel, ylabel, 5);
    for (k, (name, pts, colour)) in series.iter().enumerate() {
        let px: Vec<(f64, f64)> = pts.iter().map(|&(a, b)| frame.at(a, b)).collect();
        svg.polyline(&px, colour, 2.0);
        for &p in &px {
            svg.circle(p, 2.5, colour, 1.0);
        }
        let ly = frame.top + 14.0 + 18.0 * k as f64;
        svg.line(
            (frame.left + frame.width + 14.0, ly - 4.0),
            (frame.left + frame.width + 34.0, ly - 4.0),
            colour,
            2.0,
            1.0,
        );
        svg.text((frame.left + frame.width + 40.0, ly), name, 11.0, "start");
    }
    svg.finish()
}

/// A point cloud with cameras, in a frame of equal scale on both axes.
pub struct Scatter<'a> {
    pub title: &'a str,
    pub xlabel: &'a str,
    pub ylabel: &'a str,
    /// `(x, y)` of the 3D points.
    pub points: &'a [(f64, f64)],
    /// Camera centres and the tip of a short viewing-direction tick.
    pub cameras: &'a [((f64, f64), (f64, f64))],
}

impl Scatter<'_> {
    pub fn render(&self, size: f64) -> String {
        let all = self.points.iter().chain(self.cameras.iter().map(|(c, _)| c));
        let (mut x0, mut x1, mut y0, mut y1) = (f64::INFINITY, f64::NEG_INFINITY, f64::INFINITY, f64::NEG_INFINITY);
        for &(x, y) in all {
            x0 = x0.min(x);
            x1 = x1.max(x);
            y0 = y0.min(y);
            y1 = y1.max(y);
        }
        if !x0.is_finite() {
            (x0, x1, y0, y1) = (-1.0, 1.0, -1.0, 1.0);
        }
        let span = (x1 - x0).max(y1 - y0).max(1e-9) * 1.05;
        let (cx, cy) = ((x0 + x1) / 2.0, (y0 + y1) / 2.0);
        let frame = Frame {
            left: 60.0,
            top: 36.0,
            width: size,
            height: size,
            x: (cx - span / 2.0, cx + span / 2.0),
            y: (cy - span / 2.0, cy + span / 2.0),
        };
        let mut svg = Svg::new(size + 90.0, size + 90.0);
        frame.axes(&mut svg, self.title, self.xlabel, self.ylabel, 4);
        for &(x, y) in self.points {
            svg.circle(frame.at(x, y), 0.9, "#555", 0.45);
        }
        for &((x, y), (tx, ty)) in self.cameras {
            svg.line(frame.at(x, y), frame.at(tx, ty), "#d62728", 1.2, 0.9);
            svg.circle(frame.at(x, y), 2.6, "#d62728", 1.0);
        }
        svg.finish()
    }
}

/// A graph: nodes `(x, y, colour)` in [0, 1]², edges `(a, b, weight in [0, 1])`.
pub fn graph(nodes: &[(f64, f64, &str)], edges: &[(usize, usize, f64)], title: &str, size: f64) -> String {
    let mut svg = Svg::new(size + 40.0, size + 60.0);
    svg.text((size / 2.0 + 20.0, 20.0), title, 14.0, "middle");
    let at = |k: usize| (20.0 + nodes[k].0 * size, 40.0 + (1.0 - nodes[k].1) * size);
    for &(a, b, w) in edges {
        svg.line(at(a), at(b), "#4a6fa5", 0.4 + 1.2 * w, 0.12 + 0.5 * w);
    }
    let r = if nodes.len() > 500 { 1.8 } else { 4.0 };
    for (k, n) in nodes.iter().enumerate() {
        svg.circle(at(k), r, n.2, 1.0);
    }
    svg.finish()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn frames_map_data_corners_to_the_plot_corners() {
        let f = Frame { left: 10.0, top: 20.0, width: 100.0, height: 50.0, x: (0.0, 2.0), y: (-1.0, 1.0) };
        assert_eq!(f.at(0.0, -1.0), (10.0, 70.0));
        assert_eq!(f.at(2.0, 1.0), (110.0, 20.0));
        // A degenerate range draws in the middle instead of dividing by zero.
        let g = Frame { x: (1.0, 1.0), ..f };
        assert_eq!(g.px(1.0), 60.0);
    }

    #[test]
    fn histograms_count_every_finite_value_and_text_is_escaped() {
        let svg = histogram(&[0.1, 0.2, 5.0, 99.0, f64::NAN], (0.0, 1.0), 4, "a<b", "x");
        assert!(svg.starts_with("<svg") && svg.ends_with("</svg>"));
        assert!(svg.contains("a&lt;b") && !svg.contains("a<b"));
        // Four bars (counts 2, 0, 0, 2: values past the range go to the last bin).
        assert_eq!(svg.matches(r##"fill="#1f77b4""##).count(), 4);
    }
}
