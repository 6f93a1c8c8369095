//! Dynamic images by approximate rank pooling (Bilen et al.), as GEECO uses them.
//!
//! `rho(I_1..I_H) = sum_t alpha_t I_t` with
//! `alpha_t = 2 (H - t + 1) - (H + 1) (Harm_H - Harm_{t-1})`, t = 1 the oldest frame, followed by
//! a min-max normalisation over all pixels and channels, `(d - min) / (max - min + 1e-6)`.
//! The Python training code (`models/geeco_models/dynimg.py`) implements the same function; a
//! parity test on shared fixtures keeps the two equal.
//!
//! Everything here writes into caller-provided buffers and never allocates: it runs on the tick.

/// Largest window the weights are computed for.
pub const MAX_H: usize = 32;

/// Added to the range in the normalisation so a constant image maps to 0 instead of NaN.
pub const NORM_EPS: f32 = 1e-6;

/// The rank-pooling weights `alpha_1..alpha_H`, oldest frame first.
///
/// Computed in f64 and rounded once, so they match the closed form to f32 precision.
pub fn weights(h: usize) -> heapless::Vec<f32, MAX_H> {
    assert!(
        (1..=MAX_H).contains(&h),
        "window length {h} outside 1..={MAX_H}"
    );
    let harmonic = |n: usize| (1..=n).map(|i| 1.0 / i as f64).sum::<f64>();
    let hf = h as f64;
    let harm_h = harmonic(h);
    (1..=h)
        .map(|t| {
            let a = 2.0 * (hf - t as f64 + 1.0) - (hf + 1.0) * (harm_h - harmonic(t - 1));
            a as f32
        })
        .collect()
}

/// `out = sum_t w[t] * frames[t]` element-wise; all slices have the same length.
///
/// Evaluated as `sum_{t < H} w[t] * (frames[t] - frames[H-1])`, which is the same sum because
/// the weights add up to zero, but is exactly 0 where a pixel did not change. That matters: at
/// the start of an episode the window holds copies of one frame, and the rounding noise of the
/// direct sum would be stretched to the full [0, 1] range by the normalisation.
pub fn weighted_sum(frames: &[&[f32]], w: &[f32], out: &mut [f32]) {
    assert_eq!(frames.len(), w.len(), "one weight per frame");
    let (last, rest) = frames.split_last().expect("at least one frame");
    assert_eq!(last.len(), out.len(), "frame size differs from output size");
    out.fill(0.0);
    for (frame, &wt) in rest.iter().zip(w) {
        assert_eq!(
            frame.len(),
            out.len(),
            "frame size differs from output size"
        );
        for ((o, &x), &n) in out.iter_mut().zip(frame.iter()).zip(last.iter()) {
            *o += wt * (x - n);
        }
    }
}

/// Min-max normalisation in place over the whole buffer: `(d - min) / (max - min + 1e-6)`.
pub fn normalise(d: &mut [f32]) {
    let (mut lo, mut hi) = (f32::INFINITY, f32::NEG_INFINITY);
    for &v in d.iter() {
        lo = lo.min(v);
        hi = hi.max(v);
    }
    if d.is_empty() {
        return;
    }
    let scale = 1.0 / (hi - lo + NORM_EPS);
    for v in d.iter_mut() {
        *v = (*v - lo) * scale;
    }
}

/// The normalised dynamic image of `frames` (oldest first) with precomputed weights `w`.
pub fn dynamic_image(frames: &[&[f32]], w: &[f32], out: &mut [f32]) {
    weighted_sum(frames, w, out);
    normalise(out);
}

/// The normalised goal-difference image `rho(I_t, I_T)` (H = 2: half of `I_T - I_t`).
pub fn goal_difference(current: &[f32], target: &[f32], out: &mut [f32]) {
    dynamic_image(&[current, target], &[-0.5, 0.5], out);
}

/// Converts an RGB frame (HWC u8, row 0 = top) to the model's CHW f32 layout in [0, 1].
pub fn rgb_to_chw(rgb: &[u8], res: usize, out: &mut [f32]) {
    let plane = res * res;
    assert_eq!(rgb.len(), plane * 3, "frame is not {res} x {res} x 3");
    assert_eq!(out.len(), plane * 3, "output is not 3 x {res} x {res}");
    let (r, rest) = out.split_at_mut(plane);
    let (g, b) = rest.split_at_mut(plane);
    for (i, px) in rgb.chunks_exact(3).enumerate() {
        // A division, not a multiplication by 1/255, to match the training code bit for bit.
        r[i] = px[0] as f32 / 255.0;
        g[i] = px[1] as f32 / 255.0;
        b[i] = px[2] as f32 / 255.0;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn close(a: f32, b: f32, tol: f32) -> bool {
        (a - b).abs() <= tol
    }

    #[test]
    fn weights_for_h2_are_minus_half_plus_half() {
        let w = weights(2);
        assert!(close(w[0], -0.5, 1e-7) && close(w[1], 0.5, 1e-7), "{w:?}");
    }

    #[test]
    fn weights_for_h4_match_hand_computation() {
        // alpha_t = 2(5 - t) - 5 (H_4 - H_{t-1}), H_4 = 25/12.
        let expected = [-29.0 / 12.0, 7.0 / 12.0, 13.0 / 12.0, 3.0 / 4.0];
        for (w, e) in weights(4).iter().zip(expected) {
            assert!(close(*w, e, 1e-6), "{w} vs {e}");
        }
    }

    #[test]
    fn weights_match_brute_force_formula_and_sum_to_zero() {
        for h in 1..=16usize {
            let w = weights(h);
            let mut sum = 0.0f64;
            for t in 1..=h {
                // Direct evaluation with explicit harmonic numbers, term by term.
                let mut harm_h = 0.0f64;
                for i in 1..=h {
                    harm_h += 1.0 / i as f64;
                }
                let mut harm_tm1 = 0.0f64;
                for i in 1..t {
                    harm_tm1 += 1.0 / i as f64;
                }
                let a = 2.0 * (h - t + 1) as f64 - (h + 1) as f64 * (harm_h - harm_tm1);
                assert!(
                    close(w[t - 1], a as f32, 1e-5),
                    "H={h} t={t}: {} vs {a}",
                    w[t - 1]
                );
                sum += a;
            }
            assert!(sum.abs() < 1e-9, "weights of H={h} sum to {sum}");
        }
    }

    #[test]
    fn dynamic_image_of_a_linear_ramp_is_weighted_sum() {
        let frames: Vec<Vec<f32>> = (0..4)
            .map(|t| vec![t as f32 * 0.1, 0.5, 1.0 - t as f32 * 0.2])
            .collect();
        let refs: Vec<&[f32]> = frames.iter().map(|f| f.as_slice()).collect();
        let w = weights(4);
        let mut out = [0.0f32; 3];
        weighted_sum(&refs, &w, &mut out);
        let expect0: f32 = (0..4).map(|t| w[t] * t as f32 * 0.1).sum();
        assert!(close(out[0], expect0, 1e-6));
        // A pixel that never changes is exactly 0.
        assert_eq!(out[1], 0.0);
    }

    #[test]
    fn normalising_a_constant_image_gives_zeros_not_nan() {
        let mut d = [0.7f32; 12];
        normalise(&mut d);
        assert!(d.iter().all(|v| *v == 0.0), "{d:?}");
    }

    #[test]
    fn normalised_range_is_zero_to_one() {
        let mut d = [-2.0f32, 0.0, 3.0, 1.0];
        normalise(&mut d);
        assert!(close(d[0], 0.0, 1e-7));
        assert!(close(d[2], 1.0, 1e-6));
        assert!(d.iter().all(|v| (0.0..=1.0).contains(v)));
    }

    #[test]
    fn goal_difference_is_half_the_difference_before_normalising() {
        let cur = [0.2f32, 0.4, 0.9];
        let tgt = [0.6f32, 0.4, 0.1];
        let mut raw = [0.0f32; 3];
        weighted_sum(&[&cur, &tgt], &weights(2), &mut raw);
        for i in 0..3 {
            assert!(close(raw[i], 0.5 * (tgt[i] - cur[i]), 1e-7));
        }
        let mut out = [0.0f32; 3];
        goal_difference(&cur, &tgt, &mut out);
        assert!(close(out[2], 0.0, 1e-6) && close(out[0], 1.0, 1e-5));
    }

    #[test]
    fn rgb_to_chw_splits_planes() {
        // A 2 x 2 frame: pixel i has (r, g, b) = (10 i, 100 + i, 255 - i).
        let rgb: Vec<u8> = (0..4u8).flat_map(|i| [10 * i, 100 + i, 255 - i]).collect();
        let mut out = [0.0f32; 12];
        rgb_to_chw(&rgb, 2, &mut out);
        for i in 0..4 {
            assert!(close(out[i], (10 * i) as f32 / 255.0, 1e-7));
            assert!(close(out[4 + i], (100 + i) as f32 / 255.0, 1e-7));
            assert!(close(out[8 + i], (255 - i) as f32 / 255.0, 1e-7));
        }
    }
}
