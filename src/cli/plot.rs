//! Minimal SVG line charts for `flowmatch eval` (no plotting dependency): axes with ticks, one
//! polyline per series, a legend, an optional `y = x` diagonal.

use std::fmt::Write;

/// One curve.
#[derive(Clone, Debug)]
pub struct Series {
    pub name: String,
    pub points: Vec<[f64; 2]>,
    pub dashed: bool,
}

/// A chart: data ranges are fixed by the caller.
#[derive(Clone, Debug)]
pub struct Chart {
    pub title: String,
    pub x_label: String,
    pub y_label: String,
    pub x_range: (f64, f64),
    pub y_range: (f64, f64),
    pub diagonal: bool,
    pub series: Vec<Series>,
}

const COLOURS: [&str; 8] = [
    "#1f77b4", "#d62728", "#2ca02c", "#ff7f0e", "#9467bd", "#8c564b", "#e377c2", "#7f7f7f",
];

fn esc(s: &str) -> String {
    s.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
}

/// Round tick step: 1, 2 or 5 times a power of ten giving about 5 ticks.
fn tick_step(span: f64) -> f64 {
    let raw = span / 5.0;
    let p = 10f64.powf(raw.log10().floor());
    [1.0, 2.0, 5.0, 10.0]
        .iter()
        .map(|m| m * p)
        .find(|s| *s >= raw)
        .unwrap_or(10.0 * p)
}

/// Render the chart as a standalone SVG document (640 x 420).
pub fn line_chart_svg(c: &Chart) -> String {
    let (w, h) = (640.0, 420.0);
    let (l, r, t, b) = (70.0, 170.0, 40.0, 55.0);
    let pw = w - l - r;
    let ph = h - t - b;
    let (x0, x1) = c.x_range;
    let (y0, y1) = c.y_range;
    let sx = |x: f64| l + (x.clamp(x0, x1) - x0) / (x1 - x0) * pw;
    let sy = |y: f64| t + ph - (y.clamp(y0, y1) - y0) / (y1 - y0) * ph;
    let mut s = String::new();
    let _ = writeln!(
        s,
        r#"<svg xmlns="http://www.w3.org/2000/svg" width="{w}" height="{h}" viewBox="0 0 {w} {h}" font-family="sans-serif" font-size="12">"#
    );
    let _ = writeln!(s, r#"<rect width="{w}" height="{h}" fill="white"/>"#);
    let _ = writeln!(
        s,
        r#"<text x="{}" y="22" text-anchor="middle" font-size="14">{}</text>"#,
        l + pw / 2.0,
        esc(&c.title)
    );
    // Grid and ticks.
    let xs = tick_step(x1 - x0);
    let mut x = (x0 / xs).ceil() * xs;
    while x <= x1 + 1e-9 * xs {
        let px = sx(x);
        let _ = writeln!(
            s,
            r##"<line x1="{px:.1}" y1="{t}" x2="{px:.1}" y2="{}" stroke="#e0e0e0"/><text x="{px:.1}" y="{}" text-anchor="middle">{}</text>"##,
            t + ph,
            t + ph + 16.0,
            trim(x)
        );
        x += xs;
    }
    let ys = tick_step(y1 - y0);
    let mut y = (y0 / ys).ceil() * ys;
    while y <= y1 + 1e-9 * ys {
        let py = sy(y);
        let _ = writeln!(
            s,
            r##"<line x1="{l}" y1="{py:.1}" x2="{}" y2="{py:.1}" stroke="#e0e0e0"/><text x="{}" y="{:.1}" text-anchor="end">{}</text>"##,
            l + pw,
            l - 6.0,
            py + 4.0,
            trim(y)
        );
        y += ys;
    }
    let _ = writeln!(
        s,
        r#"<rect x="{l}" y="{t}" width="{pw}" height="{ph}" fill="none" stroke="black"/>"#
    );
    let _ = writeln!(
        s,
        r#"<text x="{}" y="{}" text-anchor="middle">{}</text>"#,
        l + pw / 2.0,
        h - 15.0,
        esc(&c.x_label)
    );
    let _ = writeln!(
        s,
        r#"<text transform="translate(18,{}) rotate(-90)" text-anchor="middle">{}</text>"#,
        t + ph / 2.0,
        esc(&c.y_label)
    );
    if c.diagonal {
        let m = x1.min(y1);
        let _ = writeln!(
            s,
            r##"<line x1="{:.1}" y1="{:.1}" x2="{:.1}" y2="{:.1}" stroke="#999" stroke-dasharray="2,3"/>"##,
            sx(x0.max(y0)),
            sy(x0.max(y0)),
            sx(m),
            sy(m)
        );
    }
    for (k, ser) in c.series.iter().enumerate() {
        let col = COLOURS[k % COLOURS.len()];
        let pts: Vec<String> = ser
            .points
            .iter()
            .filter(|p| p[0].is_finite() && p[1].is_finite())
            .map(|p| format!("{:.1},{:.1}", sx(p[0]), sy(p[1])))
            .collect();
        let dash = if ser.dashed {
            r#" stroke-dasharray="6,4""#
        } else {
            ""
        };
        let _ = writeln!(
            s,
            r#"<polyline fill="none" stroke="{col}" stroke-width="1.8"{dash} points="{}"/>"#,
            pts.join(" ")
        );
        let ly = t + 14.0 + 18.0 * k as f64;
        let _ = writeln!(
            s,
            r#"<line x1="{}" y1="{ly}" x2="{}" y2="{ly}" stroke="{col}" stroke-width="2"{dash}/><text x="{}" y="{}">{}</text>"#,
            l + pw + 10.0,
            l + pw + 34.0,
            l + pw + 40.0,
            ly + 4.0,
            esc(&ser.name)
        );
    }
    s.push_str("</svg>\n");
    s
}

fn trim(v: f64) -> String {
    let s = format!("{v:.4}");
    let s = s.trim_end_matches('0').trim_end_matches('.');
    if s == "-0" { "0".into() } else { s.into() }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn svg_has_one_polyline_per_series_and_escapes_names() {
        let c = Chart {
            title: "a<b".into(),
            x_label: "t".into(),
            y_label: "f".into(),
            x_range: (0.0, 0.25),
            y_range: (0.0, 1.0),
            diagonal: true,
            series: vec![
                Series {
                    name: "flow".into(),
                    points: vec![[0.0, 0.0], [0.25, 1.0]],
                    dashed: false,
                },
                Series {
                    name: "nn & co".into(),
                    points: vec![[0.0, 0.5], [0.1, f64::NAN]],
                    dashed: true,
                },
            ],
        };
        let s = line_chart_svg(&c);
        assert_eq!(s.matches("<polyline").count(), 2);
        assert!(s.contains("a&lt;b") && s.contains("nn &amp; co"));
        // The first series ends in the top-right corner of the plot area (x = 470, y = 40).
        assert!(s.contains("points=\"70.0,365.0 470.0,40.0\""));
        assert_eq!(tick_step(0.25), 0.05);
        assert_eq!(trim(0.05), "0.05");
    }
}
