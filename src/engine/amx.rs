//! 3x3 convolutions (+ bias + ReLU) on Intel AMX bf16 tiles, as a tract operator.
//!
//! Why this exists: on the target Xeon, tract 0.23's f32 path runs GEECO's 3x3 convolutions
//! through lazy im2col and the AVX-512 16x12 kernel at 35-45 GMAC/s, plus a separate `Pad` copy
//! and a separate ReLU pass per layer (`docs/perf.md` has the profile). tract-linalg also ships
//! an AMX kernel, `avx512amx_mmm_f32_16x16`, but tract's optimiser only hands it f32-packed
//! panels, which send it down its scalar-broadcast fallback; fed bf16 panels directly it reaches
//! 200-370 GMAC/s, limited by its single accumulator tile (each TDPBF16PS waits for the last).
//! This operator does the whole convolution itself, inside the tract graph:
//!
//! * the weights are reordered, rounded and packed once, at load, into 16-row bf16 panels;
//! * the B panels are built straight from the NCHW input, a few at a time so they stay in
//!   cache: the zero padding and the stride are handled by the gather (no `Pad` copy) and the
//!   f32 -> bf16 rounding (round to nearest even) is fused in;
//! * a 2 x 2-tile microkernel (four independent TDPBF16PS chains, the register blocking oneDNN
//!   uses) computes 32 x 32 blocks of the output;
//! * bias and ReLU are applied when the block is stored, so the output is written once; a ReLU
//!   in front of the convolution that nothing else reads (one left by a layer this op does not
//!   take) is applied by the gather instead of as a separate pass.
//!
//! [`rewrite`] also moves the few-channel convolutions this op declines (GEECO's first layer)
//! to the exact f32 [`DirectConv`], with their ReLU.
//!
//! Numerics ([`Precision`]): with `Bf16` both operands are rounded to bf16 (8 significant bits)
//! and products are accumulated in f32: about 1 % error on GEECO's commands, too much for the
//! 1e-3 acceptance bound. `Bf16x3` splits each operand into a bf16 head and a bf16 tail
//! (x = hi + lo to 16 significant bits) and computes hi*hi + hi*lo + lo*hi, the three products
//! that matter: near-f32 accuracy for three times the tile work, still several times the
//! AVX-512 f32 throughput. The action error of each against
//! the f32 model is measured by the benchmark's `--check` (`docs/perf.md`).
//!
//! The contraction index k is ordered (tap, channel) with channels in pairs, the pairs the
//! kernel's K2 B layout interleaves: k = (dy * 3 + dx) * cin_even + c. An odd channel count is
//! padded with a zero channel, and k is padded with zeros to a block of whole 32-deep K steps.
//! With `Bf16x3` a B panel holds two blocks, [hi; lo], and the kernel makes two passes over
//! it: [hi, hi] x [hi; lo], then lo x hi (the first block again), accumulating in the same tiles.

use std::sync::Arc;

use tract_onnx::prelude::tract_linalg::x86_64::amx_bf16::{f32_to_bf16_rne, has_amx_bf16};
use tract_onnx::prelude::*;
use tract_onnx::tract_core::internal::*;
use tract_onnx::tract_core::ops::binary::TypedBinOp;
use tract_onnx::tract_core::ops::cnn::{Conv, KernelFormat, PaddingSpec};
use tract_onnx::tract_core::ops::math::Max;
use tract_onnx::tract_core::ops::nn::DataFormat;

use super::direct_conv::DirectConv;

/// Output channels and output points per tile.
const TILE: usize = 16;
/// K step of one TDPBF16PS: 32 bf16, 16 pairs. Panels are padded to a multiple of it.
const K_STEP: usize = 32;
/// Fewest input channels this op takes (see [`AmxConv::for_conv`]).
const MIN_CIN: usize = 16;
/// Bytes of B panels built before each kernel call: small enough to stay in L2 while the
/// output-channel panels stream over them.
const CHUNK_BYTES: usize = 256 << 10;

/// Whether this CPU has AMX-BF16 and Linux granted this process the tile state (tract-linalg's
/// probe asks for it).
pub fn available() -> bool {
    has_amx_bf16() && std::is_x86_feature_detected!("avx512bw")
}

/// How the f32 operands are represented on the bf16 tiles.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Precision {
    /// One bf16 product per f32 product: fastest, ~2^-8 relative error per operand.
    Bf16,
    /// Three bf16 products per f32 product (hi*hi + hi*lo + lo*hi): ~2^-16 per operand.
    Bf16x3,
}

impl Precision {
    /// Blocks per B panel: the heads, and with Bf16x3 the tails.
    fn b_blocks(self) -> usize {
        match self {
            Precision::Bf16 => 1,
            Precision::Bf16x3 => 2,
        }
    }
}

/// Geometry of one 3x3 convolution over a `[batch, cin, h, w]` input.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
struct Geometry {
    /// Images, convolved one after the other (GEECO-R encodes the K frames as one batch).
    batch: usize,
    cin: usize,
    cout: usize,
    h: usize,
    w: usize,
    stride: usize,
    pad_top: usize,
    pad_left: usize,
    oh: usize,
    ow: usize,
    precision: Precision,
    /// Apply max(x, 0) to the input while gathering it.
    relu_in: bool,
}

impl Geometry {
    /// Channels rounded up to the pairs of the K2 layout.
    fn cin_even(&self) -> usize {
        self.cin.next_multiple_of(2)
    }
    /// Depth of the product: taps x channels.
    fn k(&self) -> usize {
        9 * self.cin_even()
    }
    /// Depth of one block, padded to whole K steps.
    fn kb(&self) -> usize {
        self.k().next_multiple_of(K_STEP)
    }
    /// Depth of the first pass ([hi] or [hi, hi] x [hi; lo]) and of the second (lo x hi, or none).
    fn pass_depths(&self) -> (usize, usize) {
        match self.precision {
            Precision::Bf16 => (self.kb(), 0),
            Precision::Bf16x3 => (2 * self.kb(), self.kb()),
        }
    }
    fn n(&self) -> usize {
        self.oh * self.ow
    }
    /// Bytes of one B panel: its blocks of `kb` bf16 for each of `TILE` output points.
    fn panel_bytes(&self) -> usize {
        self.precision.b_blocks() * self.kb() * TILE * 2
    }
}

/// The weights as bf16 A panels, 16 output channels each: the first pass's panels (rows of
/// `pass_depths().0` bf16), then the second pass's (rows of `pass_depths().1`).
#[derive(Debug)]
struct Weights(Blob);

/// `Conv` (3x3, NCHW, f32, group 1) followed by an optional ReLU, computed on AMX bf16 tiles.
#[derive(Debug, Clone)]
pub struct AmxConv {
    geo: Geometry,
    relu: bool,
    weights: Arc<Weights>,
    bias: Arc<Vec<f32>>,
}

impl PartialEq for AmxConv {
    fn eq(&self, other: &Self) -> bool {
        self.geo == other.geo
            && self.relu == other.relu
            && Arc::ptr_eq(&self.weights, &other.weights)
    }
}

impl Eq for AmxConv {}

impl Op for AmxConv {
    fn name(&self) -> StaticName {
        "AmxConv".into()
    }

    fn info(&self) -> TractResult<Vec<String>> {
        let g = &self.geo;
        Ok(vec![format!(
            "{}x{}x{} -> {}x{}x{}, stride {}, pad ({}, {}), {:?}, k {} in passes of {:?}{}",
            g.cin,
            g.h,
            g.w,
            g.cout,
            g.oh,
            g.ow,
            g.stride,
            g.pad_top,
            g.pad_left,
            g.precision,
            g.k(),
            g.pass_depths(),
            match (g.relu_in, self.relu) {
                (true, true) => ", ReLU in and out",
                (true, false) => ", ReLU in",
                (false, true) => ", ReLU",
                (false, false) => "",
            },
        )])
    }

    fn validation(&self) -> Validation {
        Validation::Rounding
    }

    op_as_typed_op!();
}

impl EvalOp for AmxConv {
    op_out_of_plan!();

    fn eval(&self, _ctx: &EvalContext, inputs: TVec<TValue>) -> TractResult<TVec<TValue>> {
        let input = args_1!(inputs);
        let g = &self.geo;
        ensure!(
            input.shape() == [g.batch, g.cin, g.h, g.w],
            "AmxConv input is {:?}",
            input.shape()
        );
        let x = input.try_as_plain_ram()?.as_slice::<f32>()?;
        // SAFETY: every element is written by the stores before it is read.
        let mut out = unsafe { Tensor::uninitialized::<f32>(&[g.batch, g.cout, g.oh, g.ow])? };
        {
            let mut plain = out.try_as_plain_ram_mut()?;
            let y = plain.as_slice_mut::<f32>()?;
            let (xs, ys) = (g.cin * g.h * g.w, g.cout * g.n());
            for (x, y) in x.chunks_exact(xs).zip(y.chunks_exact_mut(ys)) {
                self.run(x, y);
            }
        }
        Ok(tvec!(out.into_tvalue()))
    }
}

impl TypedOp for AmxConv {
    fn output_facts(&self, inputs: &[&TypedFact]) -> TractResult<TVec<TypedFact>> {
        ensure!(inputs.len() == 1 && inputs[0].datum_type == f32::datum_type());
        let g = &self.geo;
        Ok(tvec!(f32::fact([g.batch, g.cout, g.oh, g.ow])))
    }

    fn cost(&self, _inputs: &[&TypedFact]) -> TractResult<TVec<(Cost, TDim)>> {
        let g = &self.geo;
        Ok(tvec!((
            Cost::FMA(f32::datum_type()),
            (g.batch * g.cout * g.n() * 9 * g.cin).to_dim()
        )))
    }

    as_op!();
}

impl AmxConv {
    /// The op for `conv` over `input_shape` with these constant weights and bias, or `None`
    /// when the convolution is not one this op computes.
    fn for_conv(
        conv: &Conv,
        input_shape: &[usize],
        kernel: &Tensor,
        bias: &Tensor,
        relu_in: bool,
        relu: bool,
        precision: Precision,
    ) -> TractResult<Option<Self>> {
        let ps = &conv.pool_spec;
        let plain = conv.q_params.is_none()
            && conv.group == 1
            && conv.kernel_fmt == KernelFormat::OIHW
            && ps.data_format == DataFormat::NCHW
            && ps.kernel_shape.as_slice() == [3, 3]
            && ps.dilations().iter().all(|d| *d == 1)
            && ps.stride(0) == ps.stride(1)
            && matches!(ps.padding, PaddingSpec::Explicit(..) | PaddingSpec::Valid)
            && kernel.datum_type() == f32::datum_type()
            && bias.datum_type() == f32::datum_type();
        let &[batch, cin, h, w] = input_shape else {
            return Ok(None);
        };
        if !plain || kernel.shape() != [ps.output_channels, cin, 3, 3] {
            return Ok(None);
        }
        let pads = ps.computed_padding(&[h, w]);
        let geo = Geometry {
            batch,
            cin,
            cout: ps.output_channels,
            h,
            w,
            stride: ps.stride(0),
            pad_top: pads[0].pad_before,
            pad_left: pads[1].pad_before,
            oh: pads[0].convoluted,
            ow: pads[1].convoluted,
            precision,
            relu_in,
        };
        // The kernel's tiles are 16 output channels tall: other counts leave part of the tile
        // idle. Few input channels mean a k mostly made of padding and a gather that costs more
        // than the product: tract's exact f32 DirectSpatialConv is faster there (GEECO's first
        // layer, 3 channels: 1.6 ms against 2.4 ms at 256 px).
        if !geo.cout.is_multiple_of(TILE) || geo.cin < MIN_CIN {
            return Ok(None);
        }
        let bias = bias.try_as_plain_ram()?.as_slice::<f32>()?;
        let bias = match bias.len() {
            1 => vec![bias[0]; geo.cout],
            n if n == geo.cout => bias.to_vec(),
            _ => return Ok(None),
        };
        // A = the weights as bf16 rows in the (tap, channel) order of the B panels: first pass
        // [hi] (Bf16) or [hi, hi] (Bf16x3), second pass [lo]. Output channel o is row o % 16
        // of panel o / 16, so each pass's panels are simply its consecutive rows.
        let (ce, kb) = (geo.cin_even(), geo.kb());
        let (d1, d2) = geo.pass_depths();
        let wk = kernel.try_as_plain_ram()?.as_slice::<f32>()?;
        // SAFETY: every byte is written below (zeros first).
        let mut blob = unsafe { Blob::new_for_size_and_align(geo.cout * (d1 + d2) * 2, 64) };
        blob.as_bytes_mut().fill(0);
        // SAFETY: the blob holds cout * (d1 + d2) u16, 64-aligned.
        let a = unsafe {
            std::slice::from_raw_parts_mut(
                blob.as_bytes_mut().as_mut_ptr() as *mut u16,
                geo.cout * (d1 + d2),
            )
        };
        let (first, second) = a.split_at_mut(geo.cout * d1);
        for o in 0..geo.cout {
            for c in 0..cin {
                for t in 0..9 {
                    let v = wk[((o * cin + c) * 9) + t];
                    let at = t * ce + c;
                    let hi = f32_to_bf16_rne(v);
                    first[o * d1 + at] = hi;
                    if precision == Precision::Bf16x3 {
                        first[o * d1 + kb + at] = hi;
                        second[o * d2 + at] = f32_to_bf16_rne(v - bf16_head(v));
                    }
                }
            }
        }
        Ok(Some(Self {
            geo,
            relu,
            weights: Arc::new(Weights(blob)),
            bias: Arc::new(bias),
        }))
    }

    /// Computes the convolution of one image `x` (`[cin, h, w]`, C order) into `out`
    /// (`[cout, oh * ow]`).
    fn run(&self, x: &[f32], out: &mut [f32]) {
        let g = &self.geo;
        let n = g.n();
        let panels = n.div_ceil(TILE);
        let m_panels = g.cout / TILE;
        // Enough B panels to reuse each A panel pair over, few enough to stay in L2; even, so
        // the 2 x 2 kernel runs on full pairs.
        let chunk = (CHUNK_BYTES / g.panel_bytes())
            .max(2)
            .next_multiple_of(2)
            .min(panels.next_multiple_of(2));
        // SAFETY: pack_panel writes every byte of a panel before the kernel reads it.
        let mut b = unsafe { Blob::new_for_size_and_align(chunk * g.panel_bytes(), 64) };
        let bptr = b.as_bytes_mut().as_mut_ptr();
        let aptr = self.weights.0.as_bytes().as_ptr();
        let (d1, d2) = g.pass_depths();
        let a2ptr = aptr.wrapping_add(g.cout * d1 * 2);
        let optr = out.as_mut_ptr();
        let simd =
            std::is_x86_feature_detected!("avx512f") && std::is_x86_feature_detected!("avx512bw");
        let mut c = tiles::Block::default();
        let mut p0 = 0;
        while p0 < panels {
            let count = chunk.min(panels - p0);
            // SAFETY: the buffer holds `chunk` panels of `panel_bytes`, 64-aligned.
            unsafe { self.pack_panels(x, p0, count, bptr as *mut u32, simd) };
            for mp in (0..m_panels).step_by(2) {
                let mt = (m_panels - mp).min(2);
                for np in (0..count).step_by(2) {
                    let nt = (count - np).min(2);
                    // SAFETY: A and B panels in bounds (mp + mt <= m_panels, np + nt <= count),
                    // both padded to `k_padded`; AMX availability was checked at rewrite time.
                    unsafe {
                        tiles::block(
                            (mt, nt),
                            [
                                tiles::Pass {
                                    a: aptr.add(mp * TILE * d1 * 2),
                                    a_row: d1 * 2,
                                    steps: d1 / K_STEP,
                                },
                                tiles::Pass {
                                    a: a2ptr.wrapping_add(mp * TILE * d2 * 2),
                                    a_row: d2 * 2,
                                    steps: d2 / K_STEP,
                                },
                            ],
                            bptr.add(np * g.panel_bytes()),
                            g.panel_bytes(),
                            &mut c,
                        );
                        let cols = (p0 + np) * TILE;
                        self.store(&c, mt, nt, mp * TILE, cols, optr);
                    }
                }
            }
            p0 += count;
        }
    }

    /// Adds the bias, applies the ReLU and writes the `mt x nt` tiles of `c` to output rows
    /// `m0..`, columns `n0..` (dropping columns past the end of the output).
    ///
    /// # Safety
    /// AVX-512F present; `out` is the `[cout, n]` output; `m0 + 16 mt <= cout`.
    #[target_feature(enable = "avx512f")]
    unsafe fn store(
        &self,
        c: &tiles::Block,
        mt: usize,
        nt: usize,
        m0: usize,
        n0: usize,
        out: *mut f32,
    ) {
        use std::arch::x86_64::*;
        let n = self.geo.n();
        let zero = _mm512_setzero_ps();
        for ni in 0..nt {
            let col = n0 + ni * TILE;
            if col >= n {
                continue;
            }
            let mask: __mmask16 = if n - col >= TILE {
                0xFFFF
            } else {
                (1u16 << (n - col)) - 1
            };
            for mi in 0..mt {
                let tile = c.0[(mi * 2 + ni) * TILE * TILE..].as_ptr();
                for r in 0..TILE {
                    let o = m0 + mi * TILE + r;
                    // SAFETY: row r of the tile; row o < cout, the masked columns lie in 0..n.
                    unsafe {
                        let mut v = _mm512_add_ps(
                            _mm512_loadu_ps(tile.add(r * TILE)),
                            _mm512_set1_ps(self.bias[o]),
                        );
                        if self.relu {
                            v = _mm512_max_ps(v, zero);
                        }
                        _mm512_mask_storeu_ps(out.add(o * n + col), mask, v);
                    }
                }
            }
        }
    }

    /// Writes B panels `p0 .. p0 + count` (output points `16 p ..`) one after the other at
    /// `dst`. Panel layout: for each k pair, 16 words of two bf16 (channel 2j in the low half,
    /// 2j + 1 in the high half), zero beyond k (to `kb`) and beyond n; with Bf16x3 the heads
    /// block, then the tails block. Runs of panels inside one output row are gathered together,
    /// tap by tap and channel by channel, so each input row is read from start to end once per
    /// tap instead of in 32-float pieces scattered over all the channel planes.
    ///
    /// # Safety
    /// `dst` is 64-aligned and valid for `count * panel_bytes` bytes.
    unsafe fn pack_panels(&self, x: &[f32], p0: usize, count: usize, dst: *mut u32, simd: bool) {
        let g = &self.geo;
        let words = g.panel_bytes() / 4;
        let in_row = |p: usize| (p * TILE) % g.ow + TILE <= g.ow;
        let mut p = p0;
        // SAFETY: forwarded from the caller; the fast paths read within `x` (masked lanes are
        // not accessed); every panel written lies in the first `count`.
        unsafe {
            while p < p0 + count {
                let out = dst.add((p - p0) * words);
                if !simd {
                    pack_scalar(x, g, p * TILE, out);
                    p += 1;
                } else if in_row(p) {
                    let oy = p * TILE / g.ow;
                    let mut run = 1;
                    while p + run < p0 + count && in_row(p + run) && (p + run) * TILE / g.ow == oy {
                        run += 1;
                    }
                    pack_row_avx512(x, g, oy, (p * TILE) % g.ow, run, words, out);
                    p += run;
                } else {
                    pack_gather_avx512(x, g, p * TILE, out);
                    p += 1;
                }
            }
            let (written, block) = (g.k() / 2 * TILE, g.kb() / 2 * TILE);
            for q in 0..count {
                for b in 0..g.precision.b_blocks() {
                    std::ptr::write_bytes(
                        dst.add(q * words + b * block + written),
                        0,
                        block - written,
                    );
                }
            }
        }
    }
}

/// `v` rounded to the nearest bf16 (ties to even), as an f32.
#[inline]
fn bf16_head(v: f32) -> f32 {
    f32::from_bits((f32_to_bf16_rne(v) as u32) << 16)
}

/// Round to nearest even, the bf16 bits of two values packed in one word.
#[inline]
fn pair(lo: f32, hi: f32) -> u32 {
    f32_to_bf16_rne(lo) as u32 | (f32_to_bf16_rne(hi) as u32) << 16
}

/// Any panel: output points that may span several rows or run past the end of the output.
/// Writes the heads block (and with Bf16x3 the tails block after it).
///
/// # Safety
/// `dst` is valid for `kb / 2 * 16` words (twice that with Bf16x3).
unsafe fn pack_scalar(x: &[f32], g: &Geometry, n0: usize, dst: *mut u32) {
    let plane = g.h * g.w;
    let ce = g.cin_even();
    let at = |c: usize, iy: isize, ix: isize| -> f32 {
        if c < g.cin && iy >= 0 && (iy as usize) < g.h && ix >= 0 && (ix as usize) < g.w {
            let v = x[c * plane + iy as usize * g.w + ix as usize];
            if g.relu_in {
                v.max(0.0)
            } else {
                v
            }
        } else {
            0.0
        }
    };
    for j in 0..TILE {
        let n = n0 + j;
        let (oy, ox) = (n / g.ow, n % g.ow);
        for t in 0..9 {
            let iy = (oy * g.stride + t / 3) as isize - g.pad_top as isize;
            let ix = (ox * g.stride + t % 3) as isize - g.pad_left as isize;
            for cp in 0..ce / 2 {
                let (a, b) = if n < g.n() {
                    (at(2 * cp, iy, ix), at(2 * cp + 1, iy, ix))
                } else {
                    (0.0, 0.0)
                };
                let at = (t * ce / 2 + cp) * TILE + j;
                // SAFETY: (t * ce / 2 + cp) < k / 2 pairs, j < 16; the tails block follows.
                unsafe {
                    *dst.add(at) = pair(a, b);
                    if g.precision == Precision::Bf16x3 {
                        *dst.add(g.kb() / 2 * TILE + at) = pair(a - bf16_head(a), b - bf16_head(b));
                    }
                }
            }
        }
    }
}

/// `run` panels of sixteen consecutive output points each, one after the other in row `oy`
/// from column `ox0`, written `words` apart: per tap and channel pair, one (stride 1) or two
/// (stride 2) masked 16-float loads per panel and channel, even lanes picked for stride 2.
///
/// # Safety
/// AVX-512F/BW present; `ox0 + 16 run <= ow`; `dst` valid for `run` panels, 64-aligned.
#[target_feature(enable = "avx512f,avx512bw")]
unsafe fn pack_row_avx512(
    x: &[f32],
    g: &Geometry,
    oy: usize,
    ox0: usize,
    run: usize,
    words: usize,
    dst: *mut u32,
) {
    use std::arch::x86_64::*;
    let plane = g.h * g.w;
    let ce = g.cin_even();
    let span = TILE * g.stride;
    for t in 0..9 {
        let iy = (oy * g.stride + t / 3) as isize - g.pad_top as isize;
        let row_ok = iy >= 0 && (iy as usize) < g.h;
        for cp in 0..ce / 2 {
            let (c0, c1) = (2 * cp, 2 * cp + 1);
            for j in 0..run {
                let ix0 = ((ox0 + j * TILE) * g.stride + t % 3) as isize - g.pad_left as isize;
                // Lanes of the span that fall inside the image.
                let (lo, hi) = if row_ok {
                    (
                        (-ix0).clamp(0, span as isize) as u32,
                        (g.w as isize - ix0).clamp(0, span as isize) as u32,
                    )
                } else {
                    (0, 0)
                };
                let bits: u64 = if hi > lo {
                    ((1u64 << hi) - 1) & !((1u64 << lo) - 1)
                } else {
                    0
                };
                let masks = (bits as u16, (bits >> 16) as u16);
                let row = x.as_ptr().wrapping_offset(iy * g.w as isize + ix0);
                // SAFETY: only the lanes in `masks` are read, and they lie inside row iy of
                // channel c (< cin) of `x`; the store stays in panel j, pair (t, cp).
                unsafe {
                    let va = load_span(row.wrapping_add(c0 * plane), masks, g.stride);
                    let vb = if c1 < g.cin {
                        load_span(row.wrapping_add(c1 * plane), masks, g.stride)
                    } else {
                        _mm512_setzero_ps()
                    };
                    store_pairs(g, va, vb, dst.add(j * words + (t * ce / 2 + cp) * TILE));
                }
            }
        }
    }
}

/// Any sixteen output points (rows shorter than a panel, the last panel): per tap, one
/// masked gather per channel.
///
/// # Safety
/// AVX-512F/BW present; `dst` valid for `kb / 2 * 16` words (twice that with Bf16x3), 64-aligned.
#[target_feature(enable = "avx512f,avx512bw")]
unsafe fn pack_gather_avx512(x: &[f32], g: &Geometry, n0: usize, dst: *mut u32) {
    use std::arch::x86_64::*;
    let plane = g.h * g.w;
    let ce = g.cin_even();
    let (mut iy0, mut ix0, mut live) = ([0i32; TILE], [0i32; TILE], 0u16);
    for j in 0..TILE {
        let n = n0 + j;
        if n < g.n() {
            iy0[j] = ((n / g.ow) * g.stride) as i32 - g.pad_top as i32;
            ix0[j] = ((n % g.ow) * g.stride) as i32 - g.pad_left as i32;
            live |= 1 << j;
        }
    }
    // SAFETY: 16 i32 each.
    let (iy0, ix0) = unsafe {
        (
            _mm512_loadu_si512(iy0.as_ptr().cast()),
            _mm512_loadu_si512(ix0.as_ptr().cast()),
        )
    };
    let (h, w) = (_mm512_set1_epi32(g.h as i32), _mm512_set1_epi32(g.w as i32));
    for t in 0..9 {
        let iy = _mm512_add_epi32(iy0, _mm512_set1_epi32((t / 3) as i32));
        let ix = _mm512_add_epi32(ix0, _mm512_set1_epi32((t % 3) as i32));
        // Unsigned compares: negative coordinates are huge, so one test covers both ends.
        let inside = live & _mm512_cmplt_epu32_mask(iy, h) & _mm512_cmplt_epu32_mask(ix, w);
        let offsets = _mm512_add_epi32(_mm512_mullo_epi32(iy, w), ix);
        // SAFETY: t * ce / 2 + cp < k / 2 pairs of 16 words.
        let out = unsafe { dst.add(t * ce / 2 * TILE) };
        for cp in 0..ce / 2 {
            let (c0, c1) = (2 * cp, 2 * cp + 1);
            // SAFETY: the lanes in `inside` index row iy, column ix of channel c < cin; the
            // others are not read; the stores stay in the panel.
            unsafe {
                let gather = |c: usize| -> __m512 {
                    if c < g.cin {
                        _mm512_mask_i32gather_ps::<4>(
                            _mm512_setzero_ps(),
                            inside,
                            offsets,
                            x.as_ptr().add(c * plane),
                        )
                    } else {
                        _mm512_setzero_ps()
                    }
                };
                store_pairs(g, gather(c0), gather(c1), out.add(cp * TILE));
            }
        }
    }
}

/// Rounds two channels' 16 values to bf16 and stores them as 16 pair words at `out` (channel a
/// in the low half); with Bf16x3 also the tails (value minus its rounded head, rounded again)
/// at the same place in the tails block. Applies the input ReLU first when asked.
///
/// # Safety
/// AVX-512F present; `out` 64-aligned and valid for 16 words (and the tails block).
#[inline]
#[target_feature(enable = "avx512f")]
unsafe fn store_pairs(
    g: &Geometry,
    va: std::arch::x86_64::__m512,
    vb: std::arch::x86_64::__m512,
    out: *mut u32,
) {
    use std::arch::x86_64::*;
    let (va, vb) = if g.relu_in {
        (
            _mm512_max_ps(va, _mm512_setzero_ps()),
            _mm512_max_ps(vb, _mm512_setzero_ps()),
        )
    } else {
        (va, vb)
    };
    let high = _mm512_set1_epi32(0xFFFF_0000u32 as i32);
    let (a, b) = (bf16_bits(va), bf16_bits(vb));
    let word = _mm512_or_si512(_mm512_srli_epi32::<16>(a), _mm512_and_si512(b, high));
    // SAFETY: as the caller promises.
    unsafe { _mm512_store_si512(out as *mut __m512i, word) };
    if g.precision == Precision::Bf16x3 {
        let ra = bf16_bits(_mm512_sub_ps(
            va,
            _mm512_castsi512_ps(_mm512_and_si512(a, high)),
        ));
        let rb = bf16_bits(_mm512_sub_ps(
            vb,
            _mm512_castsi512_ps(_mm512_and_si512(b, high)),
        ));
        let word = _mm512_or_si512(_mm512_srli_epi32::<16>(ra), _mm512_and_si512(rb, high));
        // SAFETY: as the caller promises, in the tails block.
        unsafe { _mm512_store_si512(out.add(g.kb() / 2 * TILE) as *mut __m512i, word) };
    }
}

/// Sixteen input values `stride` apart from `p`, zero where the mask is clear.
///
/// # Safety
/// AVX-512F present; the lanes set in `masks` (16 per 16-float block) are readable.
#[inline]
#[target_feature(enable = "avx512f")]
unsafe fn load_span(p: *const f32, masks: (u16, u16), stride: usize) -> std::arch::x86_64::__m512 {
    use std::arch::x86_64::*;
    // SAFETY: masked-off lanes are not accessed.
    unsafe {
        if stride == 1 {
            _mm512_maskz_loadu_ps(masks.0, p)
        } else {
            let even = _mm512_setr_epi32(0, 2, 4, 6, 8, 10, 12, 14, 16, 18, 20, 22, 24, 26, 28, 30);
            let a = _mm512_maskz_loadu_ps(masks.0, p);
            let b = _mm512_maskz_loadu_ps(masks.1, p.wrapping_add(16));
            _mm512_permutex2var_ps(a, even, b)
        }
    }
}

/// f32 bits rounded to nearest even at bit 16 (the bf16 value is the high half).
#[inline]
#[target_feature(enable = "avx512f")]
fn bf16_bits(v: std::arch::x86_64::__m512) -> std::arch::x86_64::__m512i {
    use std::arch::x86_64::*;
    let b = _mm512_castps_si512(v);
    let lsb = _mm512_and_si512(_mm512_srli_epi32::<16>(b), _mm512_set1_epi32(1));
    _mm512_add_epi32(b, _mm512_add_epi32(lsb, _mm512_set1_epi32(0x7FFF)))
}

/// Replaces every convolution of `model` that [`AmxConv`] computes by an [`AmxConv`] at
/// `precision`, with the ReLU after it and a ReLU before it (when nothing else reads that
/// ReLU's output) folded in, and the few-channel ones it declines (GEECO's first layer) by the
/// exact f32 [`DirectConv`] with its ReLU. Returns how many were replaced by each.
pub fn rewrite(model: &mut TypedModel, precision: Precision) -> TractResult<(usize, usize)> {
    if !available() {
        bail!("AMX-BF16 is not available on this CPU (or Linux refused the tile state)");
    }
    let (mut amx, mut direct) = (0, 0);
    for id in model.eval_order()? {
        let patch = {
            let node = model.node(id);
            let Some(conv) = node.op_as::<Conv>() else {
                continue;
            };
            let facts = model.node_input_facts(id)?;
            let (Some(kernel), Some(bias)) = (&facts[1].konst, &facts[2].konst) else {
                continue;
            };
            let Some(shape) = facts[0].shape.as_concrete() else {
                continue;
            };
            if facts[0].datum_type != f32::datum_type() {
                continue;
            }
            let relu_out = relu_after(model, node)?;
            let relu_in = relu_before(model, node)?;
            let (op, input): (Box<dyn TypedOp>, OutletId) = if let Some(op) = AmxConv::for_conv(
                conv,
                shape,
                kernel,
                bias,
                relu_in.is_some(),
                relu_out.is_some(),
                precision,
            )? {
                amx += 1;
                (Box::new(op), relu_in.unwrap_or(node.inputs[0]))
            } else if let Some(op) =
                DirectConv::for_conv(conv, shape, kernel, bias, relu_out.is_some())?
            {
                direct += 1;
                (Box::new(op), node.inputs[0])
            } else {
                continue;
            };
            let mut patch = TypedModelPatch::new("amx-conv");
            let x = patch.tap_model(model, input)?;
            let y = patch.wire_node(&node.name, op, &[x])?[0];
            patch.shunt_outside(model, relu_out.unwrap_or(OutletId::new(id, 0)), y)?;
            patch
        };
        patch.apply(model)?;
    }
    model.compact()?;
    Ok((amx, direct))
}

/// Whether `node` is `max(x, 0)`: the `x` wire, and the zero's input slot.
fn relu_input(model: &TypedModel, node: &TypedNode) -> TractResult<Option<OutletId>> {
    let is_max = node.op_as::<TypedBinOp>().is_some_and(|b| b.0.is::<Max>());
    if !is_max || node.inputs.len() != 2 {
        return Ok(None);
    }
    for (x, zero) in [(0, 1), (1, 0)] {
        if let Some(k) = &model.outlet_fact(node.inputs[zero])?.konst {
            if k.datum_type() == f32::datum_type() && k.is_all_zero()? {
                return Ok(Some(node.inputs[x]));
            }
        }
    }
    Ok(None)
}

/// The output of the ReLU that is the only consumer of `node`'s output, if any.
fn relu_after(model: &TypedModel, node: &TypedNode) -> TractResult<Option<OutletId>> {
    let succ = &node.outputs[0].successors;
    if succ.len() != 1 || model.outputs.contains(&OutletId::new(node.id, 0)) {
        return Ok(None);
    }
    let next = model.node(succ[0].node);
    Ok(relu_input(model, next)?.map(|_| OutletId::new(next.id, 0)))
}

/// The input of the ReLU that feeds `node` and nothing else, if any.
fn relu_before(model: &TypedModel, node: &TypedNode) -> TractResult<Option<OutletId>> {
    let prev = model.node(node.inputs[0].node);
    let only_here =
        prev.outputs[0].successors.len() == 1 && !model.outputs.contains(&node.inputs[0]);
    if !only_here {
        return Ok(None);
    }
    relu_input(model, prev)
}

/// The AMX microkernel.
mod tiles {
    use std::arch::asm;

    /// Four 16 x 16 f32 tiles of C, tile (mi, ni) at index 2 mi + ni, rows of 16.
    #[repr(C, align(64))]
    pub struct Block(pub [f32; 4 * 16 * 16]);

    impl Default for Block {
        fn default() -> Self {
            Block([0.0; 4 * 16 * 16])
        }
    }

    /// Tile configuration: palette 1, tmm0..tmm7 all 16 rows of 64 bytes.
    #[repr(C, align(64))]
    struct Config([u8; 64]);

    static CONFIG: Config = {
        let mut c = [0u8; 64];
        c[0] = 1;
        let mut i = 0;
        while i < 8 {
            c[16 + 2 * i] = 64;
            c[48 + i] = 16;
            i += 1;
        }
        Config(c)
    };

    /// One pass of the product: A panels from `a` (panel i + 1 is 16 rows after panel i), rows
    /// `a_row` bytes apart, `steps` K steps of 32, against the start of the B panels.
    #[derive(Clone, Copy)]
    pub struct Pass {
        pub a: *const u8,
        pub a_row: usize,
        pub steps: usize,
    }

    /// C = sum over `passes` of A x B for `mt` (1 or 2) A panels and `nt` (1 or 2) B panels:
    /// tmm0..3 accumulate the C tiles (0,0), (0,1), (1,0), (1,1), tmm4/5 hold the A tiles and
    /// tmm6/7 the B tiles of a step, so the four TDPBF16PS of a step are independent. A step
    /// reads 64 bytes of each of 16 A rows and 1 KB (16 pairs of 16 columns) of each B panel;
    /// B panel j + 1 starts `b_panel` bytes after panel j, and every pass starts at its top.
    ///
    /// # Safety
    /// The CPU has AMX-BF16 and the tile state was granted; the panels hold the passes' steps.
    pub unsafe fn block(
        (mt, nt): (usize, usize),
        passes: [Pass; 2],
        b: *const u8,
        b_panel: usize,
        c: &mut Block,
    ) {
        let [p, q] = passes;
        // Everything the loops start from, read by the asm (too many for registers).
        let args: [usize; 10] = [
            CONFIG.0.as_ptr() as usize,
            p.a as usize,
            p.a.wrapping_add(16 * p.a_row) as usize,
            p.steps,
            q.a as usize,
            q.a.wrapping_add(16 * q.a_row) as usize,
            q.steps,
            q.a_row,
            b as usize,
            b.wrapping_add(b_panel) as usize,
        ];
        let cp = c.0.as_mut_ptr();
        // One K loop per pass; a pass of zero steps is skipped. The variants only differ in the
        // tiles they use.
        macro_rules! run {
            ($($body:literal),* ; $($store:literal),*) => {
                asm!(
                    "mov {a0}, [{x}]",
                    "ldtilecfg [{a0}]",
                    "tilezero tmm0", "tilezero tmm1", "tilezero tmm2", "tilezero tmm3",
                    "mov {a0}, [{x} + 8]", "mov {a1}, [{x} + 16]", "mov {k}, [{x} + 24]",
                    "mov {b0}, [{x} + 64]", "mov {b1}, [{x} + 72]",
                    "test {k}, {k}", "jz 3f",
                    "2:",
                    $($body,)*
                    "dec {k}", "jnz 2b",
                    "3:",
                    "mov {a0}, [{x} + 32]", "mov {a1}, [{x} + 40]", "mov {k}, [{x} + 48]",
                    "mov {sa}, [{x} + 56]", "mov {b0}, [{x} + 64]", "mov {b1}, [{x} + 72]",
                    "test {k}, {k}", "jz 5f",
                    "4:",
                    $($body,)*
                    "dec {k}", "jnz 4b",
                    "5:",
                    $($store,)*
                    "tilerelease",
                    x = in(reg) args.as_ptr(), c = in(reg) cp, s64 = in(reg) 64usize,
                    sa = inout(reg) p.a_row => _,
                    a0 = out(reg) _, a1 = out(reg) _, b0 = out(reg) _, b1 = out(reg) _, k = out(reg) _,
                    options(nostack),
                )
            };
        }
        // SAFETY: forwarded; the asm reads the panels and writes the tiles of `c` it uses.
        unsafe {
            match (mt, nt) {
                (2, 2) => run!(
                    "tileloadd tmm4, [{a0} + {sa}*1]", "tileloadd tmm5, [{a1} + {sa}*1]",
                    "tileloadd tmm6, [{b0} + {s64}*1]", "tileloadd tmm7, [{b1} + {s64}*1]",
                    "tdpbf16ps tmm0, tmm4, tmm6", "tdpbf16ps tmm1, tmm4, tmm7",
                    "tdpbf16ps tmm2, tmm5, tmm6", "tdpbf16ps tmm3, tmm5, tmm7",
                    "add {a0}, 64", "add {a1}, 64", "add {b0}, 1024", "add {b1}, 1024";
                    "tilestored [{c} + {s64}*1], tmm0", "tilestored [{c} + {s64}*1 + 1024], tmm1",
                    "tilestored [{c} + {s64}*1 + 2048], tmm2", "tilestored [{c} + {s64}*1 + 3072], tmm3"
                ),
                (1, 2) => run!(
                    "tileloadd tmm4, [{a0} + {sa}*1]",
                    "tileloadd tmm6, [{b0} + {s64}*1]", "tileloadd tmm7, [{b1} + {s64}*1]",
                    "tdpbf16ps tmm0, tmm4, tmm6", "tdpbf16ps tmm1, tmm4, tmm7",
                    "add {a0}, 64", "add {b0}, 1024", "add {b1}, 1024";
                    "tilestored [{c} + {s64}*1], tmm0", "tilestored [{c} + {s64}*1 + 1024], tmm1"
                ),
                (2, 1) => run!(
                    "tileloadd tmm4, [{a0} + {sa}*1]", "tileloadd tmm5, [{a1} + {sa}*1]",
                    "tileloadd tmm6, [{b0} + {s64}*1]",
                    "tdpbf16ps tmm0, tmm4, tmm6", "tdpbf16ps tmm2, tmm5, tmm6",
                    "add {a0}, 64", "add {a1}, 64", "add {b0}, 1024";
                    "tilestored [{c} + {s64}*1], tmm0", "tilestored [{c} + {s64}*1 + 2048], tmm2"
                ),
                _ => run!(
                    "tileloadd tmm4, [{a0} + {sa}*1]",
                    "tileloadd tmm6, [{b0} + {s64}*1]",
                    "tdpbf16ps tmm0, tmm4, tmm6",
                    "add {a0}, 64", "add {b0}, 1024";
                    "tilestored [{c} + {s64}*1], tmm0"
                ),
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::super::reference::Conv3x3;
    use super::*;

    /// A one-conv model, optionally followed by ReLU, in plain tract f32.
    fn conv_model(
        cin: usize,
        cout: usize,
        res: usize,
        stride: usize,
        pads: [usize; 4],
        relu: bool,
    ) -> TypedModel {
        conv_model_batch(1, cin, cout, res, stride, pads, relu)
    }

    fn conv_model_batch(
        batch: usize,
        cin: usize,
        cout: usize,
        res: usize,
        stride: usize,
        pads: [usize; 4],
        relu: bool,
    ) -> TypedModel {
        let mut model = TypedModel::default();
        let mut x = model
            .add_source("x", f32::fact([batch, cin, res, res]))
            .unwrap();
        if relu {
            // A ReLU in front too, as between GEECO's first and second layers.
            let z = model
                .add_const(
                    "zero_in",
                    Tensor::from_shape(&[1, 1, 1, 1], &[0f32]).unwrap(),
                )
                .unwrap();
            x = model
                .wire_node("relu_in", tract_onnx::tract_core::ops::math::max(), &[x, z])
                .unwrap()[0];
        }
        let kv: Vec<f32> = (0..cout * cin * 9)
            .map(|i| ((i as f32 * 0.37).sin()) * 0.2)
            .collect();
        let bv: Vec<f32> = (0..cout).map(|i| (i as f32 * 0.11).cos() * 0.1).collect();
        let k = model
            .add_const("k", Tensor::from_shape(&[cout, cin, 3, 3], &kv).unwrap())
            .unwrap();
        let b = model
            .add_const("b", Tensor::from_shape(&[cout], &bv).unwrap())
            .unwrap();
        let pool_spec = tract_onnx::tract_core::ops::cnn::PoolSpec {
            data_format: DataFormat::NCHW,
            kernel_shape: tvec!(3, 3),
            padding: PaddingSpec::Explicit(tvec!(pads[0], pads[1]), tvec!(pads[2], pads[3])),
            dilations: None,
            strides: Some(tvec!(stride, stride)),
            input_channels: cin,
            output_channels: cout,
        };
        let conv = Conv {
            pool_spec,
            kernel_fmt: KernelFormat::OIHW,
            group: 1,
            q_params: None,
        };
        let mut y = model.wire_node("conv", conv, &[x, k, b]).unwrap();
        if relu {
            let z = model
                .add_const("zero", Tensor::from_shape(&[1, 1, 1, 1], &[0f32]).unwrap())
                .unwrap();
            y = model
                .wire_node("relu", tract_onnx::tract_core::ops::math::max(), &[y[0], z])
                .unwrap();
        }
        model.select_output_outlets(&y).unwrap();
        model
    }

    fn run(model: TypedModel, x: &Tensor) -> Tensor {
        let plan = model.into_runnable().unwrap();
        plan.run(tvec!(x.clone().into_tvalue()))
            .unwrap()
            .remove(0)
            .into_tensor()
    }

    fn bf16(v: f32) -> f32 {
        f32::from_bits((f32_to_bf16_rne(v) as u32) << 16)
    }

    /// AmxConv against a float64 reference of the operands as the precision represents them:
    /// the only difference left is f32 accumulation order.
    #[test]
    fn matches_its_reference_on_every_path() {
        if !available() {
            eprintln!("no AMX bf16 on this machine: skipped");
            return;
        }
        // (cin, cout, res, stride, pads): TF-SAME stride 2 (fast path with edge masks), stride 1
        // with left padding, odd channels, rows shorter than a panel (scalar path), n tail.
        for (cin, cout, res, stride, pads, relu) in [
            (32, 48, 64, 2, [0, 0, 1, 1], true),
            (16, 16, 40, 1, [1, 1, 1, 1], false),
            (17, 32, 24, 2, [0, 0, 1, 1], true),
            (48, 64, 8, 2, [0, 0, 1, 1], true),
            (64, 32, 5, 2, [1, 1, 1, 1], false),
        ] {
            for precision in [Precision::Bf16, Precision::Bf16x3] {
                let model = conv_model(cin, cout, res, stride, pads, relu);
                let xv: Vec<f32> = (0..cin * res * res)
                    .map(|i| (i as f32 * 0.013).sin())
                    .collect();
                let x = Tensor::from_shape(&[1, cin, res, res], &xv).unwrap();
                let mut amx = model.clone();
                assert_eq!(
                    rewrite(&mut amx, precision).unwrap(),
                    (1, 0),
                    "cin {cin} res {res} stride {stride}"
                );
                assert!(
                    amx.nodes.iter().all(|n| n.op_as::<TypedBinOp>().is_none()),
                    "ReLUs fused"
                );
                let got = run(amx, &x);
                // Reference in f64: products of the bf16 heads (and with Bf16x3 the cross terms of
                // heads and tails), as the tiles compute them.
                let kv: Vec<f32> = (0..cout * cin * 9)
                    .map(|i| ((i as f32 * 0.37).sin()) * 0.2)
                    .collect();
                let product = |v: f32, w: f32| -> f64 {
                    let (vh, wh) = (bf16(v), bf16(w));
                    match precision {
                        Precision::Bf16 => vh as f64 * wh as f64,
                        Precision::Bf16x3 => {
                            vh as f64 * wh as f64
                                + vh as f64 * bf16(w - wh) as f64
                                + bf16(v - vh) as f64 * wh as f64
                        }
                    }
                };
                let bv: Vec<f32> = (0..cout).map(|i| (i as f32 * 0.11).cos() * 0.1).collect();
                let oh = got.shape()[2];
                let ow = got.shape()[3];
                let got = got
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
                    h: res,
                    w: res,
                    stride,
                    pad_top: pads[0],
                    pad_left: pads[1],
                    relu_in: relu,
                    relu_out: relu,
                }
                .max_abs_error(&got, oh, ow, product);
                assert!(
                    worst < 1e-4,
                    "cin {cin} res {res} stride {stride} {precision:?}: max abs error {worst}"
                );
            }
        }
    }

    /// A batch (GEECO-R's K frames) gives each image the output it gets alone, on both ops.
    #[test]
    fn batches_are_convolved_image_by_image() {
        if !available() {
            return;
        }
        for cin in [3, 32] {
            let (batch, res) = (3, 20);
            let model = conv_model_batch(batch, cin, 32, res, 1, [1, 1, 1, 1], true);
            let mut fast = model.clone().into_decluttered().unwrap();
            let replaced = rewrite(&mut fast, Precision::Bf16x3).unwrap();
            assert_eq!(replaced.0 + replaced.1, 1, "cin {cin}");
            let plan = fast.into_optimized().unwrap().into_runnable().unwrap();
            let single = {
                let mut m = conv_model(cin, 32, res, 1, [1, 1, 1, 1], true)
                    .into_decluttered()
                    .unwrap();
                rewrite(&mut m, Precision::Bf16x3).unwrap();
                m.into_optimized().unwrap().into_runnable().unwrap()
            };
            let n = cin * res * res;
            let xv: Vec<f32> = (0..batch * n).map(|i| (i as f32 * 0.031).sin()).collect();
            let all = plan
                .run(tvec!(Tensor::from_shape(&[batch, cin, res, res], &xv)
                    .unwrap()
                    .into_tvalue()))
                .unwrap();
            let all = all[0]
                .try_as_plain_ram()
                .unwrap()
                .as_slice::<f32>()
                .unwrap()
                .to_vec();
            for b in 0..batch {
                let one = Tensor::from_shape(&[1, cin, res, res], &xv[b * n..(b + 1) * n]).unwrap();
                let y = single.run(tvec!(one.into_tvalue())).unwrap();
                let y = y[0]
                    .try_as_plain_ram()
                    .unwrap()
                    .as_slice::<f32>()
                    .unwrap()
                    .to_vec();
                assert_eq!(
                    &all[b * y.len()..(b + 1) * y.len()],
                    &y[..],
                    "cin {cin} image {b}"
                );
            }
        }
    }

    /// The AVX-512 packers (row and gather) write exactly the words of the scalar one.
    #[test]
    fn simd_packers_match_scalar() {
        if !available() {
            return;
        }
        for (cin, res, stride, pads, relu_in) in [
            (32, 64, 2, [0, 0, 1, 1], true),
            (17, 20, 1, [1, 1, 1, 1], false),
            (48, 6, 2, [1, 1, 1, 1], true),
        ] {
            for precision in [Precision::Bf16, Precision::Bf16x3] {
                let model = conv_model(cin, 16, res, stride, pads, false);
                let conv = model.nodes.iter().find_map(|n| n.op_as::<Conv>()).unwrap();
                let kernel = Tensor::zero::<f32>(&[16, cin, 3, 3]).unwrap();
                let bias = Tensor::zero::<f32>(&[16]).unwrap();
                let op = AmxConv::for_conv(
                    conv,
                    &[1, cin, res, res],
                    &kernel,
                    &bias,
                    relu_in,
                    false,
                    precision,
                )
                .unwrap()
                .unwrap();
                let xv: Vec<f32> = (0..cin * res * res)
                    .map(|i| (i as f32 * 0.71).sin())
                    .collect();
                // All panels in one call (runs along the rows), and one at a time.
                let panels = op.geo.n().div_ceil(TILE);
                let bytes = panels * op.geo.panel_bytes();
                // SAFETY: each buffer holds `panels` panels, 64-aligned.
                let (mut a, mut b, mut c) = unsafe {
                    (
                        Blob::new_for_size_and_align(bytes, 64),
                        Blob::new_for_size_and_align(bytes, 64),
                        Blob::new_for_size_and_align(bytes, 64),
                    )
                };
                // SAFETY: as above.
                unsafe {
                    op.pack_panels(
                        &xv,
                        0,
                        panels,
                        a.as_bytes_mut().as_mut_ptr() as *mut u32,
                        true,
                    );
                    op.pack_panels(
                        &xv,
                        0,
                        panels,
                        b.as_bytes_mut().as_mut_ptr() as *mut u32,
                        false,
                    );
                    let words = op.geo.panel_bytes() / 4;
                    for p in 0..panels {
                        let at = (c.as_bytes_mut().as_mut_ptr() as *mut u32).add(p * words);
                        op.pack_panels(&xv, p, 1, at, true);
                    }
                }
                assert_eq!(
                    a.as_bytes(),
                    b.as_bytes(),
                    "cin {cin} res {res} {precision:?}: runs vs scalar"
                );
                assert_eq!(
                    c.as_bytes(),
                    b.as_bytes(),
                    "cin {cin} res {res} {precision:?}: single vs scalar"
                );
            }
        }
    }

    /// Rewritten then optimised like `Policy::load_with` does, the model stays close to the f32
    /// one: about 1 % of the output range with Bf16 on this cancellation-heavy data (structured
    /// weights, 288-term sums), 256 times less with Bf16x3.
    #[test]
    fn close_to_the_f32_model_after_optimisation() {
        if !available() {
            return;
        }
        let model = conv_model(32, 48, 32, 2, [0, 0, 1, 1], true);
        let xv: Vec<f32> = (0..32 * 32 * 32)
            .map(|i| (i as f32 * 0.029).cos())
            .collect();
        let x = Tensor::from_shape(&[1, 32, 32, 32], &xv).unwrap();
        let want = run(model.clone().into_optimized().unwrap(), &x);
        for (precision, bound) in [(Precision::Bf16, 2e-2), (Precision::Bf16x3, 1e-4)] {
            let mut amx = model.clone().into_decluttered().unwrap();
            rewrite(&mut amx, precision).unwrap();
            let got = run(amx.into_optimized().unwrap(), &x);
            let (w, g) = (
                want.try_as_plain_ram().unwrap(),
                got.try_as_plain_ram().unwrap(),
            );
            let (w, g) = (w.as_slice::<f32>().unwrap(), g.as_slice::<f32>().unwrap());
            let scale = w.iter().fold(0f32, |m, v| m.max(v.abs()));
            let err = w.iter().zip(g).fold(0f32, |m, (a, b)| m.max((a - b).abs()));
            assert!(
                err <= scale * bound,
                "{precision:?}: max abs error {err} for outputs up to {scale}"
            );
        }
    }
}
