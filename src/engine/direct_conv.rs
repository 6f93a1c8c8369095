//! A 3x3 stride-1 f32 convolution over few input channels (+ bias + ReLU), AVX-512, as a
//! tract operator.
//!
//! Why: GEECO's first layer (3 -> 32 channels at full resolution) is a poor fit for a matrix
//! product (k = 27). tract runs it as its `DirectSpatialConv` followed by a separate ReLU pass
//! over the 8 MB output; at 256 px that measured 1.5 ms in some runs and 4.2 ms in others (the
//! same process layout each time, so memory placement, not the data), plus 0.4-1 ms for the
//! ReLU. This op keeps 16 output channels x 16 pixels in 16 accumulators, reads each input
//! row once per tap from L1, and applies bias and ReLU before its single store. Same f32
//! arithmetic as tract (FMA, f32 accumulation), only the summation order differs.
//!
//! Used by the AMX engines (`super::amx::rewrite`) for the layers the AMX op declines.

use tract_onnx::prelude::*;
use tract_onnx::tract_core::internal::*;
use tract_onnx::tract_core::ops::cnn::{Conv, KernelFormat, PaddingSpec};
use tract_onnx::tract_core::ops::nn::DataFormat;

/// Output channels per accumulator group, and pixels per vector.
const LANES: usize = 16;

/// `Conv` (3x3, stride 1, NCHW, f32, group 1), optionally followed by ReLU.
#[derive(Debug, Clone, PartialEq)]
pub struct DirectConv {
    /// Images, convolved one after the other.
    batch: usize,
    cin: usize,
    cout: usize,
    h: usize,
    w: usize,
    pad_top: usize,
    pad_left: usize,
    oh: usize,
    ow: usize,
    relu: bool,
    /// Weights as `[cout / 16][cin * 9][16]`: the 16 channels of a group for each tap.
    weights: Arc<Vec<f32>>,
    bias: Arc<Vec<f32>>,
}

impl Eq for DirectConv {}

impl Op for DirectConv {
    fn name(&self) -> StaticName {
        "DirectConv".into()
    }

    fn info(&self) -> TractResult<Vec<String>> {
        Ok(vec![format!(
            "{}x{}x{} -> {}x{}x{}, pad ({}, {}){}",
            self.cin,
            self.h,
            self.w,
            self.cout,
            self.oh,
            self.ow,
            self.pad_top,
            self.pad_left,
            if self.relu { ", ReLU" } else { "" }
        )])
    }

    fn validation(&self) -> Validation {
        Validation::Rounding
    }

    op_as_typed_op!();
}

impl EvalOp for DirectConv {
    op_out_of_plan!();

    fn eval(&self, _ctx: &EvalContext, inputs: TVec<TValue>) -> TractResult<TVec<TValue>> {
        let input = args_1!(inputs);
        ensure!(
            input.shape() == [self.batch, self.cin, self.h, self.w],
            "DirectConv input is {:?}",
            input.shape()
        );
        let x = input.try_as_plain_ram()?.as_slice::<f32>()?;
        // SAFETY: every element is written below.
        let mut out =
            unsafe { Tensor::uninitialized::<f32>(&[self.batch, self.cout, self.oh, self.ow])? };
        {
            let mut plain = out.try_as_plain_ram_mut()?;
            let y = plain.as_slice_mut::<f32>()?;
            let (xs, ys) = (self.cin * self.h * self.w, self.cout * self.oh * self.ow);
            for (x, y) in x.chunks_exact(xs).zip(y.chunks_exact_mut(ys)) {
                // SAFETY: `for_conv` only builds the op where AVX-512F is present.
                unsafe { self.run(x, y) };
            }
        }
        Ok(tvec!(out.into_tvalue()))
    }
}

impl TypedOp for DirectConv {
    fn output_facts(&self, inputs: &[&TypedFact]) -> TractResult<TVec<TypedFact>> {
        ensure!(inputs.len() == 1 && inputs[0].datum_type == f32::datum_type());
        Ok(tvec!(f32::fact([self.batch, self.cout, self.oh, self.ow])))
    }

    fn cost(&self, _inputs: &[&TypedFact]) -> TractResult<TVec<(Cost, TDim)>> {
        Ok(tvec!((
            Cost::FMA(f32::datum_type()),
            (self.batch * self.cout * self.oh * self.ow * 9 * self.cin).to_dim()
        )))
    }

    as_op!();
}

impl DirectConv {
    /// The op for `conv` over `input_shape` with these constant weights and bias, or `None`
    /// when the convolution is not one this op computes (or the CPU lacks AVX-512F).
    pub fn for_conv(
        conv: &Conv,
        input_shape: &[usize],
        kernel: &Tensor,
        bias: &Tensor,
        relu: bool,
    ) -> TractResult<Option<Self>> {
        let ps = &conv.pool_spec;
        let plain = std::is_x86_feature_detected!("avx512f")
            && conv.q_params.is_none()
            && conv.group == 1
            && conv.kernel_fmt == KernelFormat::OIHW
            && ps.data_format == DataFormat::NCHW
            && ps.kernel_shape.as_slice() == [3, 3]
            && ps.dilations().iter().all(|d| *d == 1)
            && ps.strides().iter().all(|s| *s == 1)
            && matches!(ps.padding, PaddingSpec::Explicit(..) | PaddingSpec::Valid)
            && kernel.datum_type() == f32::datum_type()
            && bias.datum_type() == f32::datum_type();
        let &[batch, cin, h, w] = input_shape else {
            return Ok(None);
        };
        let cout = ps.output_channels;
        if !plain || kernel.shape() != [cout, cin, 3, 3] || !cout.is_multiple_of(LANES) {
            return Ok(None);
        }
        let pads = ps.computed_padding(&[h, w]);
        let bias = bias.try_as_plain_ram()?.as_slice::<f32>()?;
        let bias = match bias.len() {
            1 => vec![bias[0]; cout],
            n if n == cout => bias.to_vec(),
            _ => return Ok(None),
        };
        let wk = kernel.try_as_plain_ram()?.as_slice::<f32>()?;
        let mut weights = vec![0f32; cout * cin * 9];
        for o in 0..cout {
            for ct in 0..cin * 9 {
                weights[((o / LANES) * cin * 9 + ct) * LANES + o % LANES] = wk[o * cin * 9 + ct];
            }
        }
        Ok(Some(Self {
            batch,
            cin,
            cout,
            h,
            w,
            pad_top: pads[0].pad_before,
            pad_left: pads[1].pad_before,
            oh: pads[0].convoluted,
            ow: pads[1].convoluted,
            relu,
            weights: Arc::new(weights),
            bias: Arc::new(bias),
        }))
    }

    /// `y = conv(x)` for one image, both C order.
    ///
    /// # Safety
    /// AVX-512F present; `x` and `y` have the op's input and output sizes.
    #[target_feature(enable = "avx512f")]
    unsafe fn run(&self, x: &[f32], y: &mut [f32]) {
        use std::arch::x86_64::*;
        let plane = self.h * self.w;
        let taps = self.cin * 9;
        for oy in 0..self.oh {
            for og in 0..self.cout / LANES {
                let wg = &self.weights[og * taps * LANES..][..taps * LANES];
                for ox0 in (0..self.ow).step_by(LANES) {
                    let mut acc = [_mm512_setzero_ps(); LANES];
                    for c in 0..self.cin {
                        for t in 0..9 {
                            let iy = (oy + t / 3) as isize - self.pad_top as isize;
                            if iy < 0 || iy as usize >= self.h {
                                continue;
                            }
                            // Columns ix0 .. ix0 + 16 of row iy, zero outside the image.
                            let ix0 = (ox0 + t % 3) as isize - self.pad_left as isize;
                            let lo = (-ix0).clamp(0, LANES as isize) as u32;
                            let hi = (self.w as isize - ix0).clamp(0, LANES as isize) as u32;
                            let bits: u32 = if hi > lo {
                                (((1u64 << hi) - 1) as u32) & !((1u32 << lo) - 1)
                            } else {
                                0
                            };
                            let p = x
                                .as_ptr()
                                .wrapping_offset((c * plane) as isize + iy * self.w as isize + ix0);
                            // SAFETY: only the lanes in the mask are read; they lie in row iy of
                            // channel c.
                            let v = unsafe { _mm512_maskz_loadu_ps(bits as u16, p) };
                            let wt = &wg[(c * 9 + t) * LANES..][..LANES];
                            for (a, &wv) in acc.iter_mut().zip(wt) {
                                *a = _mm512_fmadd_ps(v, _mm512_set1_ps(wv), *a);
                            }
                        }
                    }
                    let valid = (self.ow - ox0).min(LANES);
                    let mask = ((1u32 << valid) - 1) as u16;
                    for (o, a) in acc.iter().enumerate() {
                        let ch = og * LANES + o;
                        let mut v = _mm512_add_ps(*a, _mm512_set1_ps(self.bias[ch]));
                        if self.relu {
                            v = _mm512_max_ps(v, _mm512_setzero_ps());
                        }
                        // SAFETY: row oy of output channel ch, columns ox0 .. ox0 + valid.
                        unsafe {
                            _mm512_mask_storeu_ps(
                                y.as_mut_ptr()
                                    .add(ch * self.oh * self.ow + oy * self.ow + ox0),
                                mask,
                                v,
                            )
                        };
                    }
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::super::reference::Conv3x3;
    use super::*;

    /// Against a float64 evaluation of the same convolution, on an odd size with padding.
    #[test]
    fn matches_a_direct_reference() {
        if !std::is_x86_feature_detected!("avx512f") {
            return;
        }
        let (cin, cout, h, w) = (3usize, 32usize, 21usize, 37usize);
        let pool_spec = tract_onnx::tract_core::ops::cnn::PoolSpec {
            data_format: DataFormat::NCHW,
            kernel_shape: tvec!(3, 3),
            padding: PaddingSpec::Explicit(tvec!(1, 1), tvec!(1, 1)),
            dilations: None,
            strides: None,
            input_channels: cin,
            output_channels: cout,
        };
        let conv = Conv {
            pool_spec,
            kernel_fmt: KernelFormat::OIHW,
            group: 1,
            q_params: None,
        };
        let kv: Vec<f32> = (0..cout * cin * 9)
            .map(|i| (i as f32 * 0.37).sin() * 0.3)
            .collect();
        let bv: Vec<f32> = (0..cout).map(|i| (i as f32 * 0.7).cos() * 0.1).collect();
        let kernel = Tensor::from_shape(&[cout, cin, 3, 3], &kv).unwrap();
        let bias = Tensor::from_shape(&[cout], &bv).unwrap();
        let op = DirectConv::for_conv(&conv, &[1, cin, h, w], &kernel, &bias, true)
            .unwrap()
            .unwrap();
        let xv: Vec<f32> = (0..cin * h * w).map(|i| (i as f32 * 0.053).cos()).collect();
        let x = Tensor::from_shape(&[1, cin, h, w], &xv).unwrap();
        let y = op
            .eval(&EvalContext::out_of_plan(), tvec!(x.into_tvalue()))
            .unwrap()
            .remove(0);
        let y = y
            .try_as_plain_ram()
            .unwrap()
            .as_slice::<f32>()
            .unwrap()
            .to_vec();
        let worst = Conv3x3 {
            x: &xv,
            kernel: &kv,
            bias: &bv,
            cin,
            h,
            w,
            stride: 1,
            pad_top: 1,
            pad_left: 1,
            relu_in: false,
            relu_out: true,
        }
        .max_abs_error(&y, h, w, |v, k| v as f64 * k as f64);
        assert!(worst < 1e-5, "max abs error {worst}");
    }
}
