//! The layers of the DROID-style network on CHW tensors: 2D convolution (im2col and a faer
//! matrix product), instance normalisation, activations.

use faer::{Accum, MatMut, MatRef, Par};
use rayon::prelude::*;

/// A `channels x height x width` tensor, row-major within a channel.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Tensor {
    /// Channels.
    pub channels: usize,
    /// Rows.
    pub height: usize,
    /// Columns.
    pub width: usize,
    /// `channels * height * width` values.
    pub data: Vec<f32>,
}

impl Tensor {
    /// Resizes (reusing the allocation); the contents are unspecified afterwards.
    pub fn reshape(&mut self, channels: usize, height: usize, width: usize) {
        self.channels = channels;
        self.height = height;
        self.width = width;
        self.data.resize(channels * height * width, 0.0);
    }
    /// Pixels per channel.
    pub fn plane(&self) -> usize {
        self.height * self.width
    }
    /// Channel `c`.
    pub fn channel(&self, c: usize) -> &[f32] {
        let p = self.plane();
        &self.data[c * p..(c + 1) * p]
    }
}

/// A 2D convolution with bias, zero padding and square kernels, as `torch.nn.Conv2d`.
#[derive(Debug, Clone, PartialEq)]
pub struct Conv2d {
    /// Output channels.
    pub out_channels: usize,
    /// Input channels.
    pub in_channels: usize,
    /// Kernel side.
    pub kernel: usize,
    /// Stride.
    pub stride: usize,
    /// Zero padding on every side.
    pub padding: usize,
    /// `out x in x k x k`, PyTorch's layout.
    pub weight: Vec<f32>,
    /// `out`.
    pub bias: Vec<f32>,
}

/// Reused buffers of the convolutions.
#[derive(Debug, Default)]
pub struct Scratch {
    columns: Vec<f32>,
}

impl Conv2d {
    /// Output size for an input of `height x width`.
    pub fn output_size(&self, height: usize, width: usize) -> (usize, usize) {
        let o = |n: usize| (n + 2 * self.padding - self.kernel) / self.stride + 1;
        (o(height), o(width))
    }

    /// `out = conv(input)`.
    pub fn forward(&self, input: &Tensor, out: &mut Tensor, scratch: &mut Scratch) {
        assert_eq!(input.channels, self.in_channels, "input channels of a convolution");
        assert!(input.height + 2 * self.padding >= self.kernel && input.width + 2 * self.padding >= self.kernel, "input smaller than the kernel");
        let (ho, wo) = self.output_size(input.height, input.width);
        let p = ho * wo;
        let k = self.in_channels * self.kernel * self.kernel;
        out.reshape(self.out_channels, ho, wo);
        let direct = self.kernel == 1 && self.stride == 1 && self.padding == 0;
        if !direct {
            // Row r = (ci, ky, kx) of the column matrix holds the input each output pixel sees
            // through that kernel tap.
            scratch.columns.resize(k * p, 0.0);
            let (kk, s, pad) = (self.kernel, self.stride as isize, self.padding as isize);
            let (h, w) = (input.height as isize, input.width as isize);
            scratch.columns.par_chunks_mut(p).enumerate().for_each(|(r, row)| {
                let (ci, ky, kx) = (r / (kk * kk), (r / kk) % kk, r % kk);
                let src = input.channel(ci);
                for oy in 0..ho {
                    let y = oy as isize * s - pad + ky as isize;
                    let dst = &mut row[oy * wo..(oy + 1) * wo];
                    if y < 0 || y >= h {
                        dst.fill(0.0);
                        continue;
                    }
                    let line = &src[(y * w) as usize..((y + 1) * w) as usize];
                    for (ox, d) in dst.iter_mut().enumerate() {
                        let x = ox as isize * s - pad + kx as isize;
                        *d = if x >= 0 && x < w { line[x as usize] } else { 0.0 };
                    }
                }
            });
        }
        let b = if direct { &input.data[..] } else { &scratch.columns[..] };
        let a = MatRef::from_row_major_slice(&self.weight, self.out_channels, k);
        let b = MatRef::from_row_major_slice(b, k, p);
        let dst = MatMut::from_row_major_slice_mut(&mut out.data, self.out_channels, p);
        faer::linalg::matmul::matmul(dst, Accum::Replace, a, b, 1.0, Par::rayon(0));
        out.data.par_chunks_mut(p).zip(&self.bias).for_each(|(row, b)| row.iter_mut().for_each(|v| *v += b));
    }

    /// `W x + b` for a `1 x 1` input (a per-channel vector), as the ConvGRU's global branch.
    pub fn apply_to_vector(&self, x: &[f32], out: &mut [f32]) {
        assert!(self.kernel == 1 && x.len() == self.in_channels && out.len() == self.out_channels);
        for (o, (row, b)) in out.iter_mut().zip(self.weight.chunks_exact(self.in_channels).zip(&self.bias)) {
            *o = b + row.iter().zip(x).map(|(w, v)| w * v).sum::<f32>();
        }
    }
}

/// `torch.nn.InstanceNorm2d` without affine parameters: each channel to zero mean and unit
/// (biased) variance, `eps = 1e-5`; statistics in f64.
pub fn instance_norm(t: &mut Tensor) {
    let p = t.plane();
    t.data.par_chunks_mut(p).for_each(|c| {
        let n = c.len() as f64;
        let mean = c.iter().map(|&v| v as f64).sum::<f64>() / n;
        let var = c.iter().map(|&v| (v as f64 - mean).powi(2)).sum::<f64>() / n;
        let inv = 1.0 / (var + 1e-5).sqrt();
        c.iter_mut().for_each(|v| *v = ((*v as f64 - mean) * inv) as f32);
    });
}

/// `max(x, 0)` in place.
pub fn relu(x: &mut [f32]) {
    x.iter_mut().for_each(|v| *v = v.max(0.0));
}

/// `1 / (1 + e^-x)`.
pub fn sigmoid(x: f32) -> f32 {
    1.0 / (1.0 + (-x).exp())
}
