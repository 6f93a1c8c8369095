//! What the pictures `eval` writes share: plotters drawing into plain RGB buffers with an
//! embedded font, and the latency histogram PNG. plotters' `ab_glyph` text needs no system
//! fontconfig or freetype, so the pictures look the same on every machine.

use std::path::Path;
use std::sync::Once;

use plotters::element::DashedPathElement;
use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};

use super::report::DaemonStats;
use crate::output::{write_png, OutputError};

/// The font family every picture's text uses: DejaVu Sans, embedded (licence in
/// hil_sim/assets/DejaVu-LICENSE).
pub const FONT: &str = "DejaVu Sans";
static FONT_TTF: &[u8] = include_bytes!("../../assets/DejaVuSans.ttf");

/// What drawing into a buffer can fail with.
pub type DrawError = Box<dyn std::error::Error + Send + Sync>;

/// Registers the embedded font with plotters, once per process: its `ab_glyph` backend knows no
/// fonts until one is registered, so every picture calls this before drawing text.
pub fn register_font() {
    static ONCE: Once = Once::new();
    ONCE.call_once(|| {
        // A parse failure is a broken build (the file is compiled in), not a runtime condition.
        if plotters::style::register_font(FONT, FontStyle::Normal, FONT_TTF).is_err() {
            panic!("the embedded hil_sim/assets/DejaVuSans.ttf is not a font");
        }
    });
}

/// `map_err` adapter: a picture that could not be drawn is reported as an I/O error on the
/// file it was meant for.
pub fn draw_failed(path: &Path) -> impl FnOnce(DrawError) -> OutputError + '_ {
    move |e| OutputError::io(path)(std::io::Error::other(format!("cannot draw: {e}")))
}

const HIST_W: u32 = 800;
const HIST_H: u32 = 440;
/// Width of the legend column right of the plot, so no label ever covers a bar or a line.
const LEGEND_W: u32 = 210;
const BINS: usize = 100;
const BAR: RGBColor = RGBColor(150, 150, 150);
const P50: RGBColor = RGBColor(40, 90, 220);
const P99: RGBColor = RGBColor(240, 140, 0);
const P999: RGBColor = RGBColor(220, 30, 30);
const MAX: RGBColor = RGBColor(130, 40, 160);

/// The latency histogram: bars of the daemon's observation-to-command latencies (count on a
/// log scale, so the rare slow ticks that decide p99.9 stay visible), lines at p50, p99, p99.9
/// and the maximum, and the deadline (dashed) when it lies within twice the slowest tick. The
/// values are in the legend beside the plot, so no label overlaps another however close the
/// lines are.
pub fn latency_histogram_png(
    path: &Path,
    stats: &DaemonStats,
    title: &str,
) -> Result<(), OutputError> {
    let mut rgb = vec![0u8; (3 * HIST_W * HIST_H) as usize];
    draw_histogram(&mut rgb, stats, title).map_err(draw_failed(path))?;
    write_png(path, &rgb, HIST_W as usize, HIST_H as usize)
}

fn draw_histogram(rgb: &mut [u8], stats: &DaemonStats, title: &str) -> Result<(), DrawError> {
    register_font();
    let root = BitMapBackend::with_buffer(rgb, (HIST_W, HIST_H)).into_drawing_area();
    root.fill(&WHITE)?;
    let root = root.titled(title, (FONT, 22))?;
    let (plot, side) = root.split_horizontally(HIST_W - LEGEND_W);

    let l = &stats.latency_ms;
    let show_deadline = stats.deadline_ms <= 2.0 * l.max;
    let x_max = if show_deadline {
        l.max.max(stats.deadline_ms)
    } else {
        l.max
    }
    .max(1e-3)
        * 1.05;
    let mut bins = [0u64; BINS];
    for &(lo, n) in &stats.latency_histogram {
        let b = ((lo / x_max) * BINS as f64) as usize;
        bins[b.min(BINS - 1)] += n;
    }
    // Headroom above the tallest bar: a decade on the log axis.
    let y_top = 10 * bins.iter().copied().max().unwrap_or(1).max(1);

    let mut chart = ChartBuilder::on(&plot)
        .margin(12)
        .x_label_area_size(44)
        .y_label_area_size(56)
        .build_cartesian_2d(0.0..x_max, (0u64..y_top).log_scale())?;
    chart
        .configure_mesh()
        .disable_x_mesh()
        .x_desc("observation → command latency, ms")
        .y_desc("ticks (log scale)")
        .label_style((FONT, 13))
        .axis_desc_style((FONT, 14))
        .y_label_formatter(&|n| n.to_string())
        .draw()?;
    let width = x_max / BINS as f64;
    chart.draw_series(
        bins.iter()
            .enumerate()
            .filter(|(_, n)| **n > 0)
            .map(|(b, &n)| {
                let x0 = b as f64 * width;
                Rectangle::new([(x0, 0), (x0 + width, n)], BAR.filled())
            }),
    )?;

    // (colour, name, ms, dashed) in legend order; drawn the other way round, so p99.9 stays
    // visible where it coincides with the maximum.
    let markers = [
        (P50, "p50", l.p50, false),
        (P99, "p99", l.p99, false),
        (P999, "p99.9", l.p999, false),
        (MAX, "max", l.max, false),
        (BLACK, "deadline", stats.deadline_ms, true),
    ];
    for &(colour, _, ms, dashed) in markers.iter().rev().filter(|m| m.2 <= x_max) {
        mark(
            chart.plotting_area(),
            [(ms, 0), (ms, y_top)],
            colour,
            dashed,
        )?;
    }

    // The legend column: a sample of each mark, its name, and its value right-aligned.
    let left = TextStyle::from((FONT, 14).into_font()).color(&BLACK);
    let right = left.pos(Pos::new(HPos::Right, VPos::Top));
    let (x, value_x, row) = (12, LEGEND_W as i32 - 16, 24);
    let mut y = 28;
    side.draw(&Rectangle::new(
        [(x, y + 2), (x + 22, y + 14)],
        BAR.filled(),
    ))?;
    side.draw_text("ticks", &left, (x + 32, y))?;
    side.draw_text(&l.count.to_string(), &right, (value_x, y))?;
    for &(colour, name, ms, dashed) in &markers {
        y += row;
        mark(&side, [(x, y + 8), (x + 22, y + 8)], colour, dashed)?;
        side.draw_text(name, &left, (x + 32, y))?;
        side.draw_text(&format!("{ms:.2} ms"), &right, (value_x, y))?;
    }
    y += row;
    let share = 100.0 * stats.deadline_misses as f64 / stats.ticks.max(1) as f64;
    side.draw_text("misses", &left, (x + 32, y))?;
    side.draw_text(
        &format!("{} ({share:.1} %)", stats.deadline_misses),
        &right,
        (value_x, y),
    )?;
    if !show_deadline {
        y += row;
        side.draw_text("(deadline off scale)", &left, (x + 32, y))?;
    }
    root.present()?;
    Ok(())
}

/// A marker line between `ends` on `area`, in the plot and as its legend sample alike: dashed
/// for the deadline, solid for the measured figures.
fn mark<C: CoordTranslate>(
    area: &DrawingArea<BitMapBackend<'_>, C>,
    ends: [C::From; 2],
    colour: RGBColor,
    dashed: bool,
) -> Result<(), DrawError>
where
    C::From: Clone,
{
    let style = colour.stroke_width(2);
    if dashed {
        area.draw(&DashedPathElement::new(ends, 6, 4, style))?;
    } else {
        area.draw(&PathElement::new(ends, style))?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::super::report::Latency;
    use super::*;

    #[test]
    fn histogram_png_decodes_at_its_size() {
        let stats = DaemonStats {
            model: serde_json::json!({"variant": "geeco-f"}),
            ticks: 1001,
            deadline_misses: 1,
            deadline_ms: 30.0,
            deadband: 0.0,
            latency_ms: Latency {
                count: 1001,
                mean: 3.2,
                p50: 3.0,
                p90: 3.5,
                p99: 3.6,
                p999: 35.0,
                max: 35.0,
            },
            latency_histogram: vec![(3.0, 900), (3.5, 100), (35.0, 1)],
        };
        let path = std::env::temp_dir().join(format!("hil_sim-hist-{}.png", std::process::id()));
        latency_histogram_png(&path, &stats, "geeco-f 64 px, goal2cube2-pick").unwrap();
        let decoder = png::Decoder::new(std::fs::File::open(&path).unwrap());
        let info = decoder.read_info().unwrap().info().clone();
        std::fs::remove_file(&path).unwrap();
        assert_eq!((info.width, info.height), (HIST_W, HIST_H));
        assert_eq!(info.color_type, png::ColorType::Rgb);
    }
}
