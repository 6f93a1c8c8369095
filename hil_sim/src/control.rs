//! The control interface of Gym's Fetch tasks (docs/scene.md, Control interface), as plain values.
//!
//! A command `(dx, dy, dz, g)` moves the mocap target to the gripper's current position plus
//! 0.05 m per unit (clipped to [-1, 1] first), with the orientation held pointing down, and moves
//! the finger targets by -5 mm (close), 0 (no-op) or +5 cm (open) from where the fingers are.

pub use geeco::msg::Gripper;

/// Metres of mocap motion per command unit.
pub const ACTION_SCALE: f64 = 0.05;
/// Physics steps per control step and their length: 20 x 2 ms = 40 ms = 25 Hz.
pub const SUBSTEPS: usize = 20;
pub const TIMESTEP: f64 = 0.002;
pub const CONTROL_DT: f64 = SUBSTEPS as f64 * TIMESTEP;
/// Control steps the simulation runs after a reset to drag the gripper into its start pose.
pub const SETTLE_STEPS: usize = 10;
/// Gripper orientation: (1, 0, 1, 0) normalised, gripper x axis pointing down.
pub const DOWN_QUAT: [f64; 4] = [
    std::f64::consts::FRAC_1_SQRT_2,
    0.0,
    std::f64::consts::FRAC_1_SQRT_2,
    0.0,
];

/// One command. `delta` is kept as sent (before clipping), which is what the recorder stores.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Action {
    pub delta: [f64; 3],
    pub grip: Gripper,
}

impl Action {
    pub const NOOP: Action = Action {
        delta: [0.0; 3],
        grip: Gripper::NoOp,
    };

    pub const fn new(delta: [f64; 3], grip: Gripper) -> Self {
        Self { delta, grip }
    }

    /// The command as a dataset stores it: (dx, dy, dz, g) in f32, g in {-1, 0, 1}
    /// (docs/contracts.md §1).
    pub fn to_row(&self) -> [f32; 4] {
        [
            self.delta[0] as f32,
            self.delta[1] as f32,
            self.delta[2] as f32,
            self.grip as i32 as f32,
        ]
    }

    /// The command stored as `row`; `to_row` of it gives `row` back.
    pub fn from_row(row: [f32; 4]) -> Self {
        let grip = Gripper::from_i32(row[3] as i32).unwrap_or(Gripper::NoOp);
        Self::new([row[0], row[1], row[2]].map(f64::from), grip)
    }

    /// The mocap displacement this command asks for, m.
    pub fn displacement(&self) -> [f64; 3] {
        self.delta.map(|d| d.clamp(-1.0, 1.0) * ACTION_SCALE)
    }

    /// Change of the finger position targets relative to the current finger positions, m.
    pub const fn finger_delta(&self) -> f64 {
        match self.grip {
            Gripper::Close => -0.005,
            Gripper::NoOp => 0.0,
            Gripper::Open => 0.05,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn clipping_and_scale() {
        let a = Action::new([2.0, -0.5, -3.0], Gripper::NoOp);
        assert_eq!(a.displacement(), [0.05, -0.025, -0.05]);
        assert_eq!(a.delta, [2.0, -0.5, -3.0]);
    }

    #[test]
    fn gripper_semantics() {
        assert_eq!(Action::new([0.0; 3], Gripper::Close).finger_delta(), -0.005);
        assert_eq!(Action::NOOP.finger_delta(), 0.0);
        assert_eq!(Action::new([0.0; 3], Gripper::Open).finger_delta(), 0.05);
        assert!((CONTROL_DT - 0.04).abs() < 1e-12);
    }
}
