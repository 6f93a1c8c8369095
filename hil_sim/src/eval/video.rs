//! Episode videos: an animated GIF per filmed trial, 25 frames a second like the robot. Each
//! frame shows the camera view the controller saw, the target image beside it, and a top-down
//! plot of the table: the actual grip-site path against the path the model predicts with its
//! `aux_ee` output (world metres, carried in every `Command`), with the task's object and goal.
//!
//! Frames are buffered during the episode and encoded after it, so filming costs the realtime
//! loop only a copy per step.

use std::path::Path;

use geeco::msg::Gripper;

use super::plot::{text_advance, text_height, Canvas, Rgb, DARK, GREY, WHITE};
use crate::geometry::{
    CUBE_HALF, GOAL_RGB, OBJECT_RGB, PAD_HALF, SPAWN_X, SPAWN_Y, TABLE_POS, TABLE_TOP_HALF,
};
use crate::layout::EpisodeSpec;
use crate::output::OutputError;
use crate::server::StepView;

const MARGIN: usize = 6;
/// Height of a label line: text plus a gap.
const LINE: usize = 12;
/// Panels are at least this many pixels wide: small frames are scaled up by whole pixels.
const MIN_PANEL: usize = 128;
/// World window of the top-down plot: 1 m x 1 m around the table. x (away from the robot)
/// runs down the panel and y to the right, so the plot is seen like the camera sees the table.
const VIEW_X0: f64 = 0.9;
const VIEW_Y0: f64 = 0.25;
const VIEW_SPAN: f64 = 1.0;
/// Frame delay, 1/100 s: 4 = 25 Hz; the last frame stays up a second before the loop.
const DELAY_CS: u16 = 4;
const LAST_DELAY_CS: u16 = 100;
/// NeuQuant speed (1 best .. 30 fastest); 10 is the gif crate's recommended balance.
const QUANT_SPEED: i32 = 10;

const ACTUAL: Rgb = [0, 220, 255];
const PREDICTED: Rgb = [255, 60, 255];
const TABLE: Rgb = [120, 92, 64];
const SPAWN: Rgb = [150, 118, 86];

fn rgb_of(c: [f64; 3]) -> Rgb {
    c.map(|v| (v * 255.0) as u8)
}

/// One buffered step.
#[derive(Debug, Clone)]
struct ClipFrame {
    rgb: Vec<u8>,
    ee: [f64; 3],
    obj: [f64; 3],
    other: Option<[f64; 3]>,
    predicted: Option<[f32; 3]>,
    gripper: Option<Gripper>,
}

/// The buffered steps of one filmed trial.
#[derive(Debug, Clone)]
pub struct Clip {
    pub trial: u32,
    res: usize,
    steps: u32,
    spec: EpisodeSpec,
    target: Vec<u8>,
    frames: Vec<ClipFrame>,
}

impl Clip {
    /// Starts a clip at the trial's first step.
    pub fn new(trial: u32, v: &StepView) -> Self {
        let mut clip = Self {
            trial,
            res: v.res,
            steps: v.steps,
            spec: v.spec.clone(),
            target: v.target.to_vec(),
            frames: Vec::with_capacity(v.steps as usize),
        };
        clip.push(v);
        clip
    }

    pub fn push(&mut self, v: &StepView) {
        self.frames.push(ClipFrame {
            rgb: v.rgb.to_vec(),
            ee: v.truth.ee,
            obj: v.truth.obj,
            other: v.truth.other,
            predicted: v.command.map(|c| c.aux_ee),
            gripper: v.command.and_then(|c| Gripper::from_i32(c.gripper)),
        });
    }

    /// Encodes the clip as an animated GIF at `path`.
    pub fn write_gif(&self, path: &Path) -> Result<(), OutputError> {
        let gif_err = |source| OutputError::Gif {
            path: path.to_path_buf(),
            source,
        };
        let scale = (MIN_PANEL / self.res).max(1);
        let panel = self.res * scale;
        let (w, h) = (
            3 * panel + 4 * MARGIN,
            MARGIN + LINE + panel + MARGIN + 2 * LINE,
        );
        let file = std::fs::File::create(path).map_err(OutputError::io(path))?;
        let mut enc = gif::Encoder::new(std::io::BufWriter::new(file), w as u16, h as u16, &[])
            .map_err(gif_err)?;
        enc.set_repeat(gif::Repeat::Infinite).map_err(gif_err)?;
        for t in 0..self.frames.len() {
            let canvas = self.compose(t, w, h, panel, scale);
            let mut frame =
                gif::Frame::from_rgb_speed(w as u16, h as u16, &canvas.rgb, QUANT_SPEED);
            frame.delay = if t + 1 == self.frames.len() {
                LAST_DELAY_CS
            } else {
                DELAY_CS
            };
            enc.write_frame(&frame).map_err(gif_err)?;
        }
        Ok(())
    }

    /// Frame `t`: camera, target, top-down plot; labels above, step and legend below.
    fn compose(&self, t: usize, w: usize, h: usize, panel: usize, scale: usize) -> Canvas {
        let mut c = Canvas::new(w, h, DARK);
        let top = MARGIN + LINE;
        let x_of = |k: usize| MARGIN + k * (panel + MARGIN);
        for (k, label) in ["CAMERA", "TARGET", "TOP VIEW"].iter().enumerate() {
            c.text(x_of(k) as i64, MARGIN as i64, label, 1, WHITE);
        }
        c.blit(&self.frames[t].rgb, self.res, x_of(0), top, scale);
        c.blit(&self.target, self.res, x_of(1), top, scale);
        self.top_view(&mut c, t, x_of(2) as i64, top as i64, panel as i64);

        let f = &self.frames[t];
        let grip = match f.gripper {
            Some(Gripper::Close) => "CLOSE",
            Some(Gripper::NoOp) => "HOLD",
            Some(Gripper::Open) => "OPEN",
            None => "NO COMMAND",
        };
        let y1 = (top + panel + MARGIN) as i64;
        c.text(
            MARGIN as i64,
            y1,
            &format!(
                "TRIAL {}  STEP {:03}/{}  GRIPPER {grip}",
                self.trial + 1,
                t + 1,
                self.steps
            ),
            1,
            WHITE,
        );
        let mut x = MARGIN as i64;
        let y2 = y1 + LINE as i64;
        for (colour, name) in [(ACTUAL, "ACTUAL EE"), (PREDICTED, "PREDICTED EE (AUX_EE)")] {
            c.fill_rect(x, y2, text_height(1), text_height(1), colour);
            x += text_height(1) + 4;
            c.text(x, y2, name, 1, WHITE);
            x += text_advance(1) * (name.len() as i64 + 2);
        }
        c
    }

    /// The table from above with both paths up to step `t`.
    fn top_view(&self, c: &mut Canvas, t: usize, x0: i64, y0: i64, size: i64) {
        let px = |p: [f64; 3]| -> (i64, i64) {
            let u = ((p[1] - VIEW_Y0) / VIEW_SPAN).clamp(0.0, 1.0);
            let v = ((p[0] - VIEW_X0) / VIEW_SPAN).clamp(0.0, 1.0);
            (
                x0 + (u * (size - 1) as f64) as i64,
                y0 + (v * (size - 1) as f64) as i64,
            )
        };
        let m = |metres: f64| ((metres / VIEW_SPAN) * size as f64).round() as i64;
        let rect = |c: &mut Canvas, x: [f64; 2], y: [f64; 2], colour: Rgb| {
            let (a, b) = (px([x[0], y[0], 0.0]), px([x[1], y[1], 0.0]));
            c.fill_rect(a.0, a.1, b.0 - a.0 + 1, b.1 - a.1 + 1, colour);
        };
        c.fill_rect(x0, y0, size, size, GREY);
        let (tx, ty) = (TABLE_POS[0], TABLE_POS[1]);
        let (hx, hy) = (TABLE_TOP_HALF[0], TABLE_TOP_HALF[1]);
        rect(c, [tx - hx, tx + hx], [ty - hy, ty + hy], TABLE);
        rect(c, SPAWN_X, SPAWN_Y, SPAWN);
        for (i, g) in self.spec.layout.goals.iter().enumerate() {
            let (cx, cy) = px([g[0], g[1], 0.0]);
            let half = m(PAD_HALF[0]);
            let colour = rgb_of(GOAL_RGB[i % GOAL_RGB.len()]);
            c.outline_rect(cx - half, cy - half, 2 * half + 1, 2 * half + 1, colour);
            if i == self.spec.task.goal {
                c.outline_rect(
                    cx - half + 1,
                    cy - half + 1,
                    2 * half - 1,
                    2 * half - 1,
                    colour,
                );
            }
        }
        let f = &self.frames[t];
        let task = self.spec.task.object;
        let objects = [
            (Some(f.obj), task),
            (f.other, (task + 1) % OBJECT_RGB.len()),
        ];
        for (pos, i) in objects {
            if let Some(p) = pos {
                let (cx, cy) = px(p);
                let colour = rgb_of(OBJECT_RGB[i % OBJECT_RGB.len()]);
                c.dot(cx, cy, m(CUBE_HALF), colour);
            }
        }
        for pair in self.frames[..=t].windows(2) {
            c.line(px(pair[0].ee), px(pair[1].ee), 0, ACTUAL);
            if let (Some(a), Some(b)) = (pair[0].predicted, pair[1].predicted) {
                c.line(px(a.map(f64::from)), px(b.map(f64::from)), 0, PREDICTED);
            }
        }
        let (ex, ey) = px(f.ee);
        c.dot(ex, ey, 2, ACTUAL);
        if let Some(p) = f.predicted {
            let (qx, qy) = px(p.map(f64::from));
            c.dot(qx, qy, 2, PREDICTED);
        }
    }
}
