//! A small SVG bar chart for `bench --svg`: one group of bars per data set, one bar per
//! strategy, log-scaled, for the figures people would rather look at than read.

use std::fmt::Write;

/// One bar: its group (data set), its series (strategy) and its value.
pub struct Bar {
    pub group: String,
    pub series: String,
    pub value: f64,
}

const COLOURS: [&str; 8] = [
    "#4e79a7", "#f28e2b", "#e15759", "#76b7b2", "#59a14f", "#edc948", "#b07aa1", "#9c755f",
];

fn escape(s: &str) -> String {
    s.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
}

/// A grouped bar chart with a log₁₀ value axis (values ≤ 0 are drawn as empty).
pub fn bar_chart(title: &str, unit: &str, bars: &[Bar]) -> String {
    let mut groups: Vec<&str> = Vec::new();
    let mut series: Vec<&str> = Vec::new();
    for b in bars {
        if !groups.contains(&b.group.as_str()) {
            groups.push(&b.group);
        }
        if !series.contains(&b.series.as_str()) {
            series.push(&b.series);
        }
    }
    let positive = bars.iter().map(|b| b.value).filter(|v| *v > 0.0);
    let lo = positive
        .clone()
        .fold(f64::INFINITY, f64::min)
        .max(1e-9)
        .log10()
        .floor();
    let hi = positive
        .fold(0.0, f64::max)
        .max(1e-9)
        .log10()
        .ceil()
        .max(lo + 1.0);
    let (bw, gap, left, top, h) = (14.0, 24.0, 70.0, 40.0, 260.0);
    let gw = bw * series.len() as f64 + gap;
    let width = left + gw * groups.len() as f64 + 180.0;
    let height = top + h + 60.0;
    let y = |v: f64| top + h - (v.log10() - lo) / (hi - lo) * h;
    let mut s = String::new();
    let _ = writeln!(
        s,
        r#"<svg xmlns="http://www.w3.org/2000/svg" width="{width:.0}" height="{height:.0}" font-family="sans-serif" font-size="11">"#
    );
    let _ = writeln!(
        s,
        r#"<text x="{left}" y="20" font-size="14">{}</text>"#,
        escape(title)
    );
    for e in lo as i32..=hi as i32 {
        let yy = y(10f64.powi(e));
        let _ = writeln!(
            s,
            r##"<line x1="{left}" x2="{:.0}" y1="{yy:.1}" y2="{yy:.1}" stroke="#ddd"/><text x="{:.0}" y="{:.1}" text-anchor="end">1e{e}</text>"##,
            width - 180.0,
            left - 6.0,
            yy + 4.0
        );
    }
    let _ = writeln!(
        s,
        r#"<text x="14" y="{:.0}" transform="rotate(-90 14 {:.0})" text-anchor="middle">{}</text>"#,
        top + h / 2.0,
        top + h / 2.0,
        escape(unit)
    );
    for (gi, g) in groups.iter().enumerate() {
        let x0 = left + gi as f64 * gw + gap / 2.0;
        for (si, se) in series.iter().enumerate() {
            if let Some(b) = bars.iter().find(|b| b.group == *g && b.series == *se)
                && b.value > 0.0
            {
                let yy = y(b.value);
                let _ = writeln!(
                    s,
                    r#"<rect x="{:.1}" y="{yy:.1}" width="{bw}" height="{:.1}" fill="{}"><title>{} {}: {}</title></rect>"#,
                    x0 + si as f64 * bw,
                    top + h - yy,
                    COLOURS[si % COLOURS.len()],
                    escape(g),
                    escape(se),
                    b.value
                );
            }
        }
        let _ = writeln!(
            s,
            r#"<text x="{:.1}" y="{:.0}" text-anchor="middle">{}</text>"#,
            x0 + bw * series.len() as f64 / 2.0,
            top + h + 18.0,
            escape(g)
        );
    }
    for (si, se) in series.iter().enumerate() {
        let ly = top + 14.0 * si as f64;
        let lx = width - 170.0;
        let _ = writeln!(
            s,
            r#"<rect x="{lx:.0}" y="{ly:.0}" width="10" height="10" fill="{}"/><text x="{:.0}" y="{:.0}">{}</text>"#,
            COLOURS[si % COLOURS.len()],
            lx + 14.0,
            ly + 9.0,
            escape(se)
        );
    }
    s.push_str("</svg>\n");
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn chart_has_one_bar_per_positive_value_and_a_legend() {
        let bars = vec![
            Bar {
                group: "a".into(),
                series: "amr".into(),
                value: 10.0,
            },
            Bar {
                group: "a".into(),
                series: "full".into(),
                value: 1000.0,
            },
            Bar {
                group: "b<".into(),
                series: "amr".into(),
                value: 0.0,
            },
        ];
        let svg = bar_chart("t", "MiB", &bars);
        assert_eq!(
            svg.matches("<rect").count(),
            2 + 2,
            "two bars and two legend keys"
        );
        assert!(svg.contains("b&lt;") && svg.ends_with("</svg>\n"));
    }
}
