//! Drawing into a plain RGB buffer (rectangles, lines, dots, scaled images, 5 x 7 text) and the
//! latency histogram picture. A few primitives cover every picture `eval` writes, so no
//! plotting crate is needed.

use std::path::Path;

use super::font::{glyph, GLYPH_H, GLYPH_W};
use super::report::DaemonStats;
use crate::output::{write_png, OutputError};

pub type Rgb = [u8; 3];

pub const WHITE: Rgb = [255, 255, 255];
pub const BLACK: Rgb = [0, 0, 0];
pub const GREY: Rgb = [128, 128, 128];
pub const LIGHT_GREY: Rgb = [220, 220, 220];
pub const DARK: Rgb = [34, 34, 38];
pub const BLUE: Rgb = [40, 90, 220];
pub const ORANGE: Rgb = [240, 140, 0];
pub const RED: Rgb = [220, 30, 30];

/// An RGB image, row 0 = top; drawing outside it is clipped.
#[derive(Debug, Clone)]
pub struct Canvas {
    pub w: usize,
    pub h: usize,
    pub rgb: Vec<u8>,
}

impl Canvas {
    pub fn new(w: usize, h: usize, background: Rgb) -> Self {
        Self {
            w,
            h,
            rgb: background.repeat(w * h),
        }
    }

    pub fn set(&mut self, x: i64, y: i64, c: Rgb) {
        if x >= 0 && y >= 0 && (x as usize) < self.w && (y as usize) < self.h {
            let i = 3 * (y as usize * self.w + x as usize);
            self.rgb[i..i + 3].copy_from_slice(&c);
        }
    }

    pub fn fill_rect(&mut self, x: i64, y: i64, w: i64, h: i64, c: Rgb) {
        for yy in y..y + h {
            for xx in x..x + w {
                self.set(xx, yy, c);
            }
        }
    }

    pub fn outline_rect(&mut self, x: i64, y: i64, w: i64, h: i64, c: Rgb) {
        self.fill_rect(x, y, w, 1, c);
        self.fill_rect(x, y + h - 1, w, 1, c);
        self.fill_rect(x, y, 1, h, c);
        self.fill_rect(x + w - 1, y, 1, h, c);
    }

    /// A filled square of side `2 r + 1` centred on (x, y).
    pub fn dot(&mut self, x: i64, y: i64, r: i64, c: Rgb) {
        self.fill_rect(x - r, y - r, 2 * r + 1, 2 * r + 1, c);
    }

    /// A line from (x0, y0) to (x1, y1), `2 r + 1` pixels thick (Bresenham, with dots).
    pub fn line(&mut self, (x0, y0): (i64, i64), (x1, y1): (i64, i64), r: i64, c: Rgb) {
        let (dx, dy) = ((x1 - x0).abs(), -(y1 - y0).abs());
        let (sx, sy) = ((x1 - x0).signum(), (y1 - y0).signum());
        let (mut x, mut y, mut err) = (x0, y0, dx + dy);
        loop {
            self.dot(x, y, r, c);
            if x == x1 && y == y1 {
                break;
            }
            let e2 = 2 * err;
            if e2 >= dy {
                err += dy;
                x += sx;
            }
            if e2 <= dx {
                err += dx;
                y += sy;
            }
        }
    }

    /// Copies a `res x res` RGB image, each pixel as a `scale x scale` block, to (x, y).
    pub fn blit(&mut self, src: &[u8], res: usize, x: usize, y: usize, scale: usize) {
        for sy in 0..res {
            for sx in 0..res {
                let i = 3 * (sy * res + sx);
                let c = [src[i], src[i + 1], src[i + 2]];
                self.fill_rect(
                    (x + sx * scale) as i64,
                    (y + sy * scale) as i64,
                    scale as i64,
                    scale as i64,
                    c,
                );
            }
        }
    }

    /// Writes `text` with its top-left corner at (x, y), each font pixel `scale` wide.
    pub fn text(&mut self, x: i64, y: i64, text: &str, scale: i64, c: Rgb) {
        for (k, ch) in text.chars().enumerate() {
            let x0 = x + k as i64 * text_advance(scale);
            for (row, bits) in glyph(ch).iter().enumerate() {
                for col in 0..GLYPH_W {
                    if bits & (1 << (GLYPH_W - 1 - col)) != 0 {
                        let (px, py) = (x0 + col as i64 * scale, y + row as i64 * scale);
                        self.fill_rect(px, py, scale, scale, c);
                    }
                }
            }
        }
    }

    pub fn write_png(&self, path: &Path) -> Result<(), OutputError> {
        write_png(path, &self.rgb, self.w as usize, self.h as usize)
    }
}

/// Horizontal distance from one character to the next.
pub const fn text_advance(scale: i64) -> i64 {
    (GLYPH_W as i64 + 1) * scale
}

/// Height of a text line.
pub const fn text_height(scale: i64) -> i64 {
    GLYPH_H as i64 * scale
}

/// A round tick spacing giving about `n` ticks over `span`.
fn tick_step(span: f64, n: f64) -> f64 {
    let raw = span / n;
    let mag = 10f64.powf(raw.log10().floor());
    [1.0, 2.0, 5.0, 10.0]
        .into_iter()
        .map(|m| m * mag)
        .find(|s| *s >= raw)
        .unwrap_or(10.0 * mag)
}

/// The latency histogram: bars of the daemon's observation-to-command latencies (count on a
/// log scale, so the rare slow ticks that decide p99.9 stay visible), lines at p50, p99 and
/// p99.9, and the deadline when it falls inside the plotted range.
pub fn latency_histogram_png(
    path: &Path,
    stats: &DaemonStats,
    title: &str,
) -> Result<(), OutputError> {
    const W: i64 = 720;
    const H: i64 = 420;
    const LEFT: i64 = 70;
    const RIGHT: i64 = 20;
    const TOP: i64 = 76;
    const BOTTOM: i64 = 50;
    const BINS: usize = 100;
    let mut c = Canvas::new(W as usize, H as usize, WHITE);
    let l = &stats.latency_ms;
    let x_max = {
        let top = l.max.max(1e-3) * 1.05;
        let step = tick_step(top, 5.0);
        (top / step).ceil() * step
    };
    let mut bins = [0u64; BINS];
    for &(lo, n) in &stats.latency_histogram {
        let b = ((lo / x_max) * BINS as f64) as usize;
        bins[b.min(BINS - 1)] += n;
    }
    let (pw, ph) = (W - LEFT - RIGHT, H - TOP - BOTTOM);
    let y_max = (*bins.iter().max().unwrap_or(&1) as f64 + 1.0)
        .log10()
        .max(1.0);
    let x_px = |ms: f64| LEFT + ((ms / x_max) * pw as f64).round() as i64;

    c.text(LEFT, 10, title, 2, BLACK);
    c.text(
        LEFT,
        34,
        &format!(
            "{} TICKS   P50 {:.3}  P99 {:.3}  P99.9 {:.3}  MAX {:.3} MS",
            l.count, l.p50, l.p99, l.p999, l.max
        ),
        1,
        BLACK,
    );
    c.text(
        LEFT,
        48,
        &format!(
            "DEADLINE {} MS: {} MISSES",
            stats.deadline_ms, stats.deadline_misses
        ),
        1,
        BLACK,
    );
    // Axes, vertical grid and tick labels.
    let step = tick_step(x_max, 5.0);
    let mut t = 0.0;
    while t <= x_max + 1e-9 {
        let x = x_px(t);
        c.fill_rect(x, TOP, 1, ph, LIGHT_GREY);
        let label = format!(
            "{t:.*}",
            if step < 0.01 {
                3
            } else if step < 0.1 {
                2
            } else {
                1
            }
        );
        c.text(
            x - text_advance(1) * label.len() as i64 / 2,
            TOP + ph + 6,
            &label,
            1,
            BLACK,
        );
        t += step;
    }
    for decade in 0..=(y_max.floor() as i64) {
        let y = TOP + ph - ((decade as f64 / y_max) * ph as f64) as i64;
        c.fill_rect(LEFT, y, pw, 1, LIGHT_GREY);
        c.text(LEFT - 50, y - 3, &format!("1E{decade}"), 1, BLACK);
    }
    c.text(
        LEFT + pw / 2 - 150,
        H - 18,
        "OBSERVATION -> COMMAND LATENCY, MS",
        1,
        BLACK,
    );
    c.text(8, TOP - 14, "COUNT (LOG)", 1, BLACK);
    let bar_w = pw as f64 / BINS as f64;
    for (b, &n) in bins.iter().enumerate().filter(|(_, n)| **n > 0) {
        let hgt = (((n as f64 + 1.0).log10() / y_max) * ph as f64).max(1.0) as i64;
        let x0 = LEFT + (b as f64 * bar_w) as i64;
        let x1 = LEFT + ((b + 1) as f64 * bar_w) as i64;
        c.fill_rect(x0, TOP + ph - hgt, (x1 - x0 - 1).max(1), hgt, GREY);
    }
    for (ms, colour, name) in [
        (l.p50, BLUE, "P50"),
        (l.p99, ORANGE, "P99"),
        (l.p999, RED, "P99.9"),
    ] {
        let x = x_px(ms);
        c.fill_rect(x, TOP, 2, ph, colour);
        c.text(
            x + 4,
            TOP + 2 + 10 * (name.len() as i64 - 3),
            name,
            1,
            colour,
        );
    }
    if stats.deadline_ms <= x_max {
        let x = x_px(stats.deadline_ms);
        for y in (TOP..TOP + ph).step_by(6) {
            c.fill_rect(x, y, 2, 3, BLACK);
        }
        c.text(x - 60, TOP + 2, "DEADLINE", 1, BLACK);
    }
    c.fill_rect(LEFT, TOP + ph, pw, 1, BLACK);
    c.fill_rect(LEFT, TOP, 1, ph, BLACK);
    c.write_png(path)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn lines_reach_both_ends_and_clip() {
        let mut c = Canvas::new(10, 10, BLACK);
        c.line((-5, 2), (20, 7), 0, WHITE);
        let lit = |c: &Canvas, x: usize, y: usize| c.rgb[3 * (y * c.w + x)] == 255;
        assert!(lit(&c, 0, 3) || lit(&c, 0, 2));
        assert!(lit(&c, 9, 5) || lit(&c, 9, 6));
        c.line((3, 0), (3, 9), 0, WHITE);
        assert!((0..10).all(|y| lit(&c, 3, y)));
    }

    #[test]
    fn tick_steps_are_round() {
        for (span, step) in [(2.3, 0.5), (37.0, 10.0), (0.9, 0.2)] {
            assert!((tick_step(span, 5.0) - step).abs() < 1e-12, "{span}");
        }
    }
}
