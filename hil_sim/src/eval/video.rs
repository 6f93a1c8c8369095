//! Episode videos: an animated GIF per filmed trial, 25 frames a second like the robot. Each
//! frame shows the camera view the controller saw, the target image beside it, and a top-down
//! plot of the table: the actual grip-site path against the path the model predicts with its
//! `aux_ee` output (world metres, carried in every `Command`), with the task's object and goal.
//!
//! Frames are buffered during the episode and encoded after it, so filming costs the realtime
//! loop only a copy per step.

use std::path::Path;

use geeco::msg::Gripper;
use plotters::coord::Shift;
use plotters::prelude::*;

use super::chart::{draw_failed, register_font, DrawError, FONT};
use crate::geometry::{
    CUBE_HALF, GOAL_RGB, OBJECT_RGB, PAD_HALF, SPAWN_X, SPAWN_Y, TABLE_POS, TABLE_TOP_HALF,
};
use crate::layout::EpisodeSpec;
use crate::output::OutputError;
use crate::server::StepView;

const MARGIN: usize = 6;
/// Text size in pixels.
const TEXT_PX: u32 = 12;
/// Height of a label line: text plus a gap.
const LINE: usize = 16;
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

const DARK: RGBColor = RGBColor(34, 34, 38);
const FLOOR: RGBColor = RGBColor(128, 128, 128);
const ACTUAL: RGBColor = RGBColor(0, 220, 255);
const PREDICTED: RGBColor = RGBColor(255, 60, 255);
const TABLE: RGBColor = RGBColor(120, 92, 64);
const SPAWN: RGBColor = RGBColor(150, 118, 86);

fn rgb_of(c: [f64; 3]) -> RGBColor {
    let [r, g, b] = c.map(|v| (v * 255.0) as u8);
    RGBColor(r, g, b)
}

/// A world point as top-view coordinates (y, x), held inside the window so that a stray
/// estimate shows at the edge rather than vanishing.
fn top_xy(p: [f64; 3]) -> (f64, f64) {
    (
        p[1].clamp(VIEW_Y0, VIEW_Y0 + VIEW_SPAN),
        p[0].clamp(VIEW_X0, VIEW_X0 + VIEW_SPAN),
    )
}

/// Copies a `res x res` RGB image into the `w` pixels wide RGB `frame` with its top-left
/// corner at (x, y), each pixel as a `scale x scale` block.
fn blit(frame: &mut [u8], w: usize, src: &[u8], res: usize, scale: usize, (x, y): (usize, usize)) {
    for (sy, row) in src.chunks_exact(3 * res).enumerate() {
        let wide: Vec<u8> = row.chunks_exact(3).flat_map(|p| p.repeat(scale)).collect();
        for dy in 0..scale {
            let at = 3 * ((y + sy * scale + dy) * w + x);
            frame[at..at + wide.len()].copy_from_slice(&wide);
        }
    }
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
        let (w, h) = self.frame_size();
        let file = std::fs::File::create(path).map_err(OutputError::io(path))?;
        let mut enc = gif::Encoder::new(std::io::BufWriter::new(file), w as u16, h as u16, &[])
            .map_err(gif_err)?;
        enc.set_repeat(gif::Repeat::Infinite).map_err(gif_err)?;
        for t in 0..self.frames.len() {
            let rgb = self.compose(t).map_err(draw_failed(path))?;
            let mut frame = gif::Frame::from_rgb_speed(w as u16, h as u16, &rgb, QUANT_SPEED);
            frame.delay = if t + 1 == self.frames.len() {
                LAST_DELAY_CS
            } else {
                DELAY_CS
            };
            enc.write_frame(&frame).map_err(gif_err)?;
        }
        Ok(())
    }

    /// Pixel scale of the image panels, and their side.
    fn panel(&self) -> (usize, usize) {
        let scale = (MIN_PANEL / self.res).max(1);
        (scale, self.res * scale)
    }

    /// Frame width and height: three panels, a label line above, two lines below.
    fn frame_size(&self) -> (usize, usize) {
        let panel = self.panel().1;
        (
            3 * panel + 4 * MARGIN,
            MARGIN + LINE + panel + MARGIN + 2 * LINE,
        )
    }

    /// Frame `t` as RGB: camera, target, top-down plot; labels above, step and legend below.
    fn compose(&self, t: usize) -> Result<Vec<u8>, DrawError> {
        register_font();
        let ((w, h), (scale, panel)) = (self.frame_size(), self.panel());
        let top = MARGIN + LINE;
        let x_of = |k: usize| MARGIN + k * (panel + MARGIN);
        let f = &self.frames[t];
        let mut rgb = [DARK.0, DARK.1, DARK.2].repeat(w * h);
        blit(&mut rgb, w, &f.rgb, self.res, scale, (x_of(0), top));
        blit(&mut rgb, w, &self.target, self.res, scale, (x_of(1), top));
        {
            let root =
                BitMapBackend::with_buffer(&mut rgb, (w as u32, h as u32)).into_drawing_area();
            let text = TextStyle::from((FONT, TEXT_PX).into_font()).color(&WHITE);
            for (k, label) in ["Camera", "Target", "Top view"].iter().enumerate() {
                root.draw_text(label, &text, (x_of(k) as i32, MARGIN as i32))?;
            }
            let view = root
                .clone()
                .shrink((x_of(2) as u32, top as u32), (panel as u32, panel as u32));
            self.top_view(&view, t)?;

            let grip = match f.gripper {
                Some(Gripper::Close) => "close",
                Some(Gripper::NoOp) => "hold",
                Some(Gripper::Open) => "open",
                None => "no command",
            };
            let y1 = (top + panel + MARGIN) as i32;
            let status = format!(
                "Trial {}    step {:03}/{}    gripper {grip}",
                self.trial + 1,
                t + 1,
                self.steps
            );
            root.draw_text(&status, &text, (MARGIN as i32, y1))?;
            let (mut x, y2) = (MARGIN as i32, y1 + LINE as i32);
            let swatch = TEXT_PX as i32 - 2;
            for (colour, name) in [(ACTUAL, "actual EE"), (PREDICTED, "predicted EE (aux_ee)")] {
                root.draw(&Rectangle::new(
                    [(x, y2 + 1), (x + swatch, y2 + 1 + swatch)],
                    colour.filled(),
                ))?;
                x += swatch + 4;
                root.draw_text(name, &text, (x, y2))?;
                x += root.estimate_text_size(name, &text)?.0 as i32 + 14;
            }
            root.present()?;
        }
        Ok(rgb)
    }

    /// The table from above with both paths up to step `t`, drawn in world metres.
    fn top_view(
        &self,
        area: &DrawingArea<BitMapBackend, Shift>,
        t: usize,
    ) -> Result<(), DrawError> {
        // Pixel rows count down from the top, so the x range runs from far to near.
        let mut chart = ChartBuilder::on(area)
            .build_cartesian_2d(VIEW_Y0..VIEW_Y0 + VIEW_SPAN, VIEW_X0 + VIEW_SPAN..VIEW_X0)?;
        let square = |centre: [f64; 2], half: f64| {
            let (y, x) = top_xy([centre[0], centre[1], 0.0]);
            [(y - half, x - half), (y + half, x + half)]
        };
        area.fill(&FLOOR)?;
        let (tx, ty) = (TABLE_POS[0], TABLE_POS[1]);
        let (hx, hy) = (TABLE_TOP_HALF[0], TABLE_TOP_HALF[1]);
        let f = &self.frames[t];
        let task = self.spec.task.object;
        chart.draw_series([
            Rectangle::new([(ty - hy, tx - hx), (ty + hy, tx + hx)], TABLE.filled()),
            Rectangle::new(
                [(SPAWN_Y[0], SPAWN_X[0]), (SPAWN_Y[1], SPAWN_X[1])],
                SPAWN.filled(),
            ),
        ])?;
        // Goal pads as outlines, the task's twice as thick.
        chart.draw_series(self.spec.layout.goals.iter().enumerate().map(|(i, g)| {
            let width = if i == self.spec.task.goal { 2 } else { 1 };
            let colour = rgb_of(GOAL_RGB[i % GOAL_RGB.len()]);
            Rectangle::new(square(*g, PAD_HALF[0]), colour.stroke_width(width))
        }))?;
        let objects = [(Some(f.obj), task), (f.other, task + 1)];
        chart.draw_series(objects.into_iter().filter_map(|(pos, i)| {
            let p = pos?;
            let colour = rgb_of(OBJECT_RGB[i % OBJECT_RGB.len()]);
            Some(Rectangle::new(
                square([p[0], p[1]], CUBE_HALF),
                colour.filled(),
            ))
        }))?;
        let seen = &self.frames[..=t];
        chart.draw_series([PathElement::new(
            seen.iter().map(|s| top_xy(s.ee)).collect::<Vec<_>>(),
            ACTUAL,
        )])?;
        // The predicted path breaks where a step had no command.
        chart.draw_series(seen.split(|s| s.predicted.is_none()).map(|run| {
            let points = run.iter().flat_map(|s| s.predicted);
            PathElement::new(
                points.map(|p| top_xy(p.map(f64::from))).collect::<Vec<_>>(),
                PREDICTED,
            )
        }))?;
        chart.draw_series([Circle::new(top_xy(f.ee), 2, ACTUAL.filled())])?;
        if let Some(p) = f.predicted {
            chart.draw_series([Circle::new(top_xy(p.map(f64::from)), 2, PREDICTED.filled())])?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::scenario::Scenario;

    #[test]
    fn gif_frames_decode_at_the_frame_size() {
        let res = 32;
        let image = |v: u8| vec![v; 3 * res * res];
        let step = |k: usize| ClipFrame {
            rgb: image(40 * k as u8),
            ee: [1.3, 0.7 + 0.05 * k as f64, 0.6],
            obj: [1.3, 0.9, 0.44],
            other: Some([1.2, 0.6, 0.44]),
            // The middle step had no command: the predicted path breaks there.
            predicted: (k != 1).then_some([1.32, 0.72 + 0.05 * k as f32, 0.6]),
            gripper: (k != 1).then_some(Gripper::Open),
        };
        let clip = Clip {
            trial: 0,
            res,
            steps: 3,
            spec: EpisodeSpec::from_seed(Scenario::Goal2Cube2Pick, 7),
            target: image(200),
            frames: (0..3).map(step).collect(),
        };
        let path = std::env::temp_dir().join(format!("hil_sim-clip-{}.gif", std::process::id()));
        clip.write_gif(&path).unwrap();
        let mut options = gif::DecodeOptions::new();
        options.set_color_output(gif::ColorOutput::RGBA);
        let mut decoder = options
            .read_info(std::fs::File::open(&path).unwrap())
            .unwrap();
        let (w, h) = clip.frame_size();
        // 32 px images are scaled 4 x into 128 px panels.
        assert_eq!(
            (w, h),
            (3 * 128 + 4 * MARGIN, MARGIN + 3 * LINE + 128 + MARGIN)
        );
        assert_eq!(
            (decoder.width() as usize, decoder.height() as usize),
            (w, h)
        );
        let mut frames = 0;
        while let Some(frame) = decoder.read_next_frame().unwrap() {
            assert_eq!((frame.width as usize, frame.height as usize), (w, h));
            frames += 1;
        }
        std::fs::remove_file(&path).unwrap();
        assert_eq!(frames, 3);
    }
}
