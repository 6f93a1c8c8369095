//! Ring buffer of the last K observations (frame + joints), the input of the dynamic image.
//!
//! The window length K is a compile-time constant; the frame size is fixed when the buffer is
//! built (from the model's resolution), so the storage is allocated once, at setup. Frames are
//! stored already converted to the model's CHW f32 layout, so each frame is converted exactly
//! once however often it is read.

use crate::dynimg::rgb_to_chw;
use crate::msg::N_JOINTS;

/// The last `K` observations, oldest first, left-padded with copies of an episode's first frame.
pub struct FrameRing<const K: usize> {
    res: usize,
    /// `K` frames of `3 * res * res` values each, in slot order.
    frames: Box<[f32]>,
    joints: [[f32; N_JOINTS]; K],
    /// Slot of the oldest frame.
    head: usize,
    /// False until the first frame of an episode arrives.
    primed: bool,
}

impl<const K: usize> FrameRing<K> {
    /// Allocates storage for `K` frames of `res x res` pixels.
    pub fn new(res: usize) -> Self {
        assert!(K > 0, "a frame ring needs room for at least one frame");
        Self {
            res,
            frames: vec![0.0; K * Self::frame_len_for(res)].into_boxed_slice(),
            joints: [[0.0; N_JOINTS]; K],
            head: 0,
            primed: false,
        }
    }

    const fn frame_len_for(res: usize) -> usize {
        3 * res * res
    }

    /// Values per stored frame (`3 * res * res`).
    pub fn frame_len(&self) -> usize {
        Self::frame_len_for(self.res)
    }

    pub fn res(&self) -> usize {
        self.res
    }

    /// Forgets all frames: the next push starts a new episode.
    pub fn clear(&mut self) {
        self.primed = false;
        self.head = 0;
    }

    pub fn is_empty(&self) -> bool {
        !self.primed
    }

    /// Adds the newest observation. The first one after `clear` fills every slot, so the window
    /// is always K frames long (the paper's left padding).
    pub fn push(&mut self, rgb: &[u8], joints: &[f32; N_JOINTS]) {
        let n = self.frame_len();
        if !self.primed {
            rgb_to_chw(rgb, self.res, &mut self.frames[..n]);
            for k in 1..K {
                self.frames.copy_within(..n, k * n);
            }
            self.joints = [*joints; K];
            self.head = 0;
            self.primed = true;
            return;
        }
        // The oldest slot becomes the newest.
        let slot = self.head;
        rgb_to_chw(rgb, self.res, &mut self.frames[slot * n..(slot + 1) * n]);
        self.joints[slot] = *joints;
        self.head = (self.head + 1) % K;
    }

    /// Slot index of the i-th frame in time order (0 = oldest).
    fn slot(&self, i: usize) -> usize {
        (self.head + i) % K
    }

    /// The i-th frame in time order (0 = oldest, K - 1 = newest), CHW f32.
    pub fn frame(&self, i: usize) -> &[f32] {
        let n = self.frame_len();
        let s = self.slot(i);
        &self.frames[s * n..(s + 1) * n]
    }

    pub fn joints(&self, i: usize) -> &[f32; N_JOINTS] {
        &self.joints[self.slot(i)]
    }

    pub fn newest_joints(&self) -> &[f32; N_JOINTS] {
        self.joints(K - 1)
    }

    /// All frames in time order, as an array of slices (no allocation).
    pub fn frames_in_order(&self) -> [&[f32]; K] {
        core::array::from_fn(|i| self.frame(i))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn frame(value: u8) -> Vec<u8> {
        vec![value; 2 * 2 * 3]
    }

    fn j(v: f32) -> [f32; N_JOINTS] {
        [v; N_JOINTS]
    }

    #[test]
    fn first_frame_is_left_padded() {
        let mut ring = FrameRing::<4>::new(2);
        assert!(ring.is_empty());
        ring.push(&frame(51), &j(1.0));
        for i in 0..4 {
            assert!(ring.frame(i).iter().all(|v| (*v - 0.2).abs() < 1e-6));
            assert_eq!(ring.joints(i), &j(1.0));
        }
    }

    #[test]
    fn keeps_last_k_in_time_order() {
        let mut ring = FrameRing::<4>::new(2);
        for v in 1..=6u8 {
            ring.push(&frame(v * 10), &j(v as f32));
        }
        // Frames 3, 4, 5, 6 remain, oldest first.
        for (i, v) in (3..=6u8).enumerate() {
            assert!((ring.frame(i)[0] - (v * 10) as f32 / 255.0).abs() < 1e-6);
            assert_eq!(ring.joints(i), &j(v as f32));
        }
        assert_eq!(ring.newest_joints(), &j(6.0));
    }

    #[test]
    fn padding_then_partial_fill() {
        let mut ring = FrameRing::<4>::new(2);
        ring.push(&frame(10), &j(1.0));
        ring.push(&frame(20), &j(2.0));
        let order: Vec<f32> = (0..4).map(|i| ring.joints(i)[0]).collect();
        assert_eq!(order, [1.0, 1.0, 1.0, 2.0]);
    }

    #[test]
    fn clear_starts_a_new_episode_with_fresh_padding() {
        let mut ring = FrameRing::<4>::new(2);
        for v in 1..=5u8 {
            ring.push(&frame(v), &j(v as f32));
        }
        ring.clear();
        assert!(ring.is_empty());
        ring.push(&frame(200), &j(9.0));
        for i in 0..4 {
            assert_eq!(ring.joints(i), &j(9.0));
            assert!((ring.frame(i)[3] - 200.0 / 255.0).abs() < 1e-6);
        }
    }
}
