//! Test-only float64 reference of a 3x3 convolution (NCHW, batch 1), shared by the tests of the
//! optional engines' convolution ops.

/// The operands and geometry of one reference convolution.
pub(crate) struct Conv3x3<'a> {
    /// Input [cin, h, w].
    pub x: &'a [f32],
    /// Weights [cout, cin, 3, 3].
    pub kernel: &'a [f32],
    pub bias: &'a [f32],
    pub cin: usize,
    pub h: usize,
    pub w: usize,
    pub stride: usize,
    /// Padding before the first row and column.
    pub pad_top: usize,
    pub pad_left: usize,
    /// ReLU applied to the input (a fused preceding ReLU) and to the output.
    pub relu_in: bool,
    pub relu_out: bool,
}

impl Conv3x3<'_> {
    /// Largest absolute difference between `got` ([cout, oh, ow]) and the reference, where
    /// `product(input, weight)` is the float64 product as the engine's precision forms it.
    pub fn max_abs_error(
        &self,
        got: &[f32],
        oh: usize,
        ow: usize,
        product: impl Fn(f32, f32) -> f64,
    ) -> f64 {
        let cout = self.bias.len();
        let mut worst = 0f64;
        for o in 0..cout {
            for y in 0..oh {
                for x in 0..ow {
                    let mut acc = self.bias[o] as f64;
                    for c in 0..self.cin {
                        for t in 0..9 {
                            let iy = (y * self.stride + t / 3) as isize - self.pad_top as isize;
                            let ix = (x * self.stride + t % 3) as isize - self.pad_left as isize;
                            if iy < 0 || ix < 0 || iy as usize >= self.h || ix as usize >= self.w {
                                continue;
                            }
                            let v = self.x[(c * self.h + iy as usize) * self.w + ix as usize];
                            let v = if self.relu_in { v.max(0.0) } else { v };
                            acc += product(v, self.kernel[(o * self.cin + c) * 9 + t]);
                        }
                    }
                    if self.relu_out {
                        acc = acc.max(0.0);
                    }
                    worst = worst.max((acc - got[(o * oh + y) * ow + x] as f64).abs());
                }
            }
        }
        worst
    }
}
