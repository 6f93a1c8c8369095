//! A synthetic scene for the tick benchmark (rendering is the robot's work and is not timed).

/// A synthetic tabletop: wall and table, two cubes and two pads, and a grey gripper that moves
/// on a smooth path. Its frames change in a few places between steps, like the simulator's,
/// so the dynamic images (and the cost of computing them) are realistic.
pub struct Scene {
    res: usize,
}

impl Scene {
    /// The step whose frame serves as the target image I_T.
    pub const TARGET_STEP: u32 = 90;

    pub fn new(res: usize) -> Self {
        Self { res }
    }

    /// Gripper centre at `step`, in [0, 1] image coordinates.
    fn gripper(step: u32) -> (f32, f32) {
        let t = step as f32 * 0.04;
        (0.5 + 0.25 * (0.7 * t).sin(), 0.45 + 0.2 * (0.5 * t).cos())
    }

    /// Plausible joint angles that follow the gripper.
    pub fn joints(&self, step: u32) -> [f32; 7] {
        let (x, y) = Self::gripper(step);
        [x - 0.5, 0.3 + y, 0.0, -1.2 + x, 0.0, 1.0 - y, 0.1]
    }

    /// Writes the frame of `step` (RGB, HWC, row 0 = top) into `rgb`.
    pub fn render(&self, rgb: &mut [u8], step: u32) {
        let r = self.res;
        let s = r as f32;
        let (gx, gy) = Self::gripper(step);
        let boxes: [(f32, f32, f32, [u8; 3]); 5] = [
            (0.30, 0.62, 0.07, [200, 30, 30]),  // red cube
            (0.62, 0.70, 0.07, [210, 200, 40]), // yellow cube
            (0.42, 0.80, 0.10, [30, 40, 190]),  // blue pad
            (0.75, 0.58, 0.10, [40, 170, 60]),  // green pad
            (gx, gy, 0.09, [150, 150, 155]),    // gripper
        ];
        for (row, line) in rgb.chunks_exact_mut(3 * r).enumerate() {
            let y = row as f32 / s;
            for (col, px) in line.chunks_exact_mut(3).enumerate() {
                let x = col as f32 / s;
                let mut c = if y < 0.4 {
                    [180, 170 - (60.0 * y) as u8, 150] // wall
                } else {
                    [120 + (40.0 * x) as u8, 80, 50] // table
                };
                for (bx, by, half, colour) in boxes {
                    if (x - bx).abs() < half && (y - by).abs() < half {
                        c = colour;
                    }
                }
                px.copy_from_slice(&c);
            }
        }
    }
}
