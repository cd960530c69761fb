//! The DROID-style network (DROID-SLAM's `DroidNet`, the parts its motion filter runs): the
//! feature encoder `fnet` (instance norm, 128 channels), the context encoder `cnet` (no norm,
//! 256 channels split into a `tanh` hidden state and a `relu` input), and one step of the
//! update operator (correlation and flow encoders, ConvGRU with a global branch, delta and
//! weight heads).
//!
//! Topology (both encoders): conv 7x7 / 2 (32) -> two residual blocks of 32 -> two of 64 (the
//! first / 2 with a 1x1 / 2 shortcut) -> two of 128 (likewise) -> conv 1x1 to the output
//! channels: 1/8 resolution. Convolutions run as im2col plus a faer matrix product, rayon
//! parallel; every buffer is kept between frames.
//!
//! Conventions that follow DROID-SLAM exactly, so that its trained weights apply:
//! - input: RGB in `[0, 1]`, normalised with ImageNet's mean `(0.485, 0.456, 0.406)` and std
//!   `(0.229, 0.224, 0.225)`; images are cropped to a multiple of 8 as the crate docs say;
//! - correlation `<f1 / 4, f2 / 4>` (`1/16` in total), level-`l` coordinate `x / 2^l`, zero
//!   outside the map, channels `l * 49 + (dx + 3) * 7 + (dy + 3)` (x offset major: DROID's
//!   `corr_index` kernel);
//! - the motion of a frame is the mean over cells of `|delta|` from one update step at zero
//!   flow, starting from the keyframe's context (DROID-SLAM's `MotionFilter.track`).
//!
//! Weights come from a safetensors file with DROID-SLAM's state-dict names (see the README's
//! "DROID-SLAM weights" section for converting `droid.pth`).

mod layers;
mod weights;

pub use layers::{Conv2d, Scratch, Tensor, instance_norm, relu, sigmoid};
pub use weights::{DroidWeights, droid_tensor_specs, fnv1a64};
pub(crate) use weights::{TensorMap, checked_tensor, read_file, read_tensors, seeded_values};

use crate::corr::{CORR_LEVELS, CORR_RADIUS, CorrLookup, CorrPyramid, LevelCoords};
use crate::{ContextMap, FeatureError, FeatureMap, FeatureNet, cells_of};
use motiongs_core::RgbImage;
use std::path::Path;

const MEAN: [f32; 3] = [0.485, 0.456, 0.406];
const STD: [f32; 3] = [0.229, 0.224, 0.225];
/// Correlation channels: 4 levels of 7x7.
pub const DROID_CORR_CHANNELS: usize = CORR_LEVELS * 49;

fn conv(w: &DroidWeights, name: &str, o: usize, i: usize, k: usize, stride: usize) -> Result<Conv2d, FeatureError> {
    Ok(Conv2d {
        out_channels: o,
        in_channels: i,
        kernel: k,
        stride,
        padding: k / 2,
        weight: w.get(&format!("{name}.weight"), &[o, i, k, k])?,
        bias: w.get(&format!("{name}.bias"), &[o])?,
    })
}

/// Normalisation inside an encoder.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Norm {
    /// `InstanceNorm2d` without affine parameters (the feature encoder).
    Instance,
    /// None (the context encoder).
    Identity,
}

#[derive(Debug, Clone)]
struct Block {
    conv1: Conv2d,
    conv2: Conv2d,
    downsample: Option<Conv2d>,
}

/// DROID-SLAM's `BasicEncoder` (`DIM = 32`).
#[derive(Debug, Clone)]
pub struct Encoder {
    norm: Norm,
    conv1: Conv2d,
    blocks: Vec<Block>,
    conv2: Conv2d,
}

/// Buffers of a forward pass.
#[derive(Debug, Default)]
struct Work {
    a: Tensor,
    b: Tensor,
    c: Tensor,
    d: Tensor,
    scratch: Scratch,
}

impl Encoder {
    /// The encoder `prefix` (`fnet` or `cnet`) with `out` output channels.
    pub fn new(w: &DroidWeights, prefix: &str, out: usize, norm: Norm) -> Result<Self, FeatureError> {
        let mut blocks = Vec::new();
        let mut cin = 32;
        for (layer, dim) in [(1, 32), (2, 64), (3, 128)] {
            for b in 0..2 {
                let p = format!("{prefix}.layer{layer}.{b}");
                let (bin, stride) = if b == 0 { (cin, if layer == 1 { 1 } else { 2 }) } else { (dim, 1) };
                blocks.push(Block {
                    conv1: conv(w, &format!("{p}.conv1"), dim, bin, 3, stride)?,
                    conv2: conv(w, &format!("{p}.conv2"), dim, dim, 3, 1)?,
                    downsample: if stride == 2 { Some(conv(w, &format!("{p}.downsample.0"), dim, bin, 1, 2)?) } else { None },
                });
            }
            cin = dim;
        }
        Ok(Self {
            norm,
            conv1: conv(w, &format!("{prefix}.conv1"), 32, 3, 7, 2)?,
            blocks,
            conv2: conv(w, &format!("{prefix}.conv2"), out, 128, 1, 1)?,
        })
    }

    fn norm(&self, t: &mut Tensor) {
        if self.norm == Norm::Instance {
            instance_norm(t);
        }
    }

    /// `out = encoder(input)`; `input` is the normalised `3 x 8h x 8w` image.
    fn forward(&self, input: &Tensor, out: &mut Tensor, w: &mut Work) {
        self.conv1.forward(input, &mut w.a, &mut w.scratch);
        self.norm(&mut w.a);
        relu(&mut w.a.data);
        for blk in &self.blocks {
            blk.conv1.forward(&w.a, &mut w.b, &mut w.scratch);
            self.norm(&mut w.b);
            relu(&mut w.b.data);
            blk.conv2.forward(&w.b, &mut w.c, &mut w.scratch);
            self.norm(&mut w.c);
            relu(&mut w.c.data);
            // a <- relu(shortcut + c); with a shortcut convolution its output `d` becomes `a`.
            if let Some(ds) = &blk.downsample {
                ds.forward(&w.a, &mut w.d, &mut w.scratch);
                self.norm(&mut w.d);
                for (d, c) in w.d.data.iter_mut().zip(&w.c.data) {
                    *d = (*d + c).max(0.0);
                }
                std::mem::swap(&mut w.a, &mut w.d);
            } else {
                for (a, c) in w.a.data.iter_mut().zip(&w.c.data) {
                    *a = (*a + c).max(0.0);
                }
            }
        }
        self.conv2.forward(&w.a, out, &mut w.scratch);
    }
}

/// One step of DROID-SLAM's `UpdateModule` without the graph aggregation.
#[derive(Debug, Clone)]
pub struct UpdateStep {
    corr1: Conv2d,
    corr2: Conv2d,
    flow1: Conv2d,
    flow2: Conv2d,
    convz: Conv2d,
    convr: Conv2d,
    convq: Conv2d,
    w: Conv2d,
    z_glo: Conv2d,
    r_glo: Conv2d,
    q_glo: Conv2d,
    delta1: Conv2d,
    delta2: Conv2d,
    weight1: Conv2d,
    weight2: Conv2d,
}

/// What one update step gives: the new hidden state, the flow revision and its confidence.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct UpdateOutput {
    /// Hidden state, `128 x h x w`.
    pub hidden: Tensor,
    /// Flow revision in cells, `2 x h x w` (x, y).
    pub delta: Tensor,
    /// Confidence in `(0, 1)`, `2 x h x w`.
    pub weight: Tensor,
}

#[derive(Debug, Default)]
struct UpdateWork {
    t1: Tensor,
    cat: Tensor,
    z: Tensor,
    r: Tensor,
    q: Tensor,
    motion: Tensor,
    scratch: Scratch,
}

fn concat(parts: &[&Tensor], out: &mut Tensor) {
    let (h, w) = (parts[0].height, parts[0].width);
    let c: usize = parts.iter().map(|p| p.channels).sum();
    out.reshape(c, h, w);
    let mut off = 0;
    for p in parts {
        assert!(p.height == h && p.width == w, "concatenated tensors differ in size");
        out.data[off..off + p.data.len()].copy_from_slice(&p.data);
        off += p.data.len();
    }
}

impl UpdateStep {
    /// From `update.*` weights.
    pub fn new(w: &DroidWeights) -> Result<Self, FeatureError> {
        let u = |n: &str, o, i, k| conv(w, &format!("update.{n}"), o, i, k, 1);
        Ok(Self {
            corr1: u("corr_encoder.0", 128, DROID_CORR_CHANNELS, 1)?,
            corr2: u("corr_encoder.2", 128, 128, 3)?,
            flow1: u("flow_encoder.0", 128, 4, 7)?,
            flow2: u("flow_encoder.2", 64, 128, 3)?,
            convz: u("gru.convz", 128, 448, 3)?,
            convr: u("gru.convr", 128, 448, 3)?,
            convq: u("gru.convq", 128, 448, 3)?,
            w: u("gru.w", 128, 128, 1)?,
            z_glo: u("gru.convz_glo", 128, 128, 1)?,
            r_glo: u("gru.convr_glo", 128, 128, 1)?,
            q_glo: u("gru.convq_glo", 128, 128, 1)?,
            delta1: u("delta.0", 128, 128, 3)?,
            delta2: u("delta.2", 2, 128, 3)?,
            weight1: u("weight.0", 128, 128, 3)?,
            weight2: u("weight.2", 2, 128, 3)?,
        })
    }

    /// One step from hidden state `net` (128), context input `inp` (128), correlation `corr`
    /// (196) and motion `flow` (4: flow and residual, x y each).
    fn forward(&self, net: &Tensor, inp: &Tensor, corr: &Tensor, flow: &Tensor, out: &mut UpdateOutput, w: &mut UpdateWork) {
        let s = &mut w.scratch;
        // Motion features: inp | corr features (128) | flow features (64) = 320 channels.
        self.corr1.forward(corr, &mut w.t1, s);
        relu(&mut w.t1.data);
        self.corr2.forward(&w.t1, &mut w.z, s);
        relu(&mut w.z.data);
        self.flow1.forward(flow, &mut w.t1, s);
        relu(&mut w.t1.data);
        self.flow2.forward(&w.t1, &mut w.r, s);
        relu(&mut w.r.data);
        concat(&[inp, &w.z, &w.r], &mut w.motion);
        concat(&[net, &w.motion], &mut w.cat);
        // Global branch: mean over pixels of sigmoid(w net) * net.
        self.w.forward(net, &mut w.t1, s);
        let p = net.plane();
        let mut glo = [0.0f32; 128];
        for (c, g) in glo.iter_mut().enumerate() {
            let acc: f64 = w.t1.channel(c).iter().zip(net.channel(c)).map(|(a, n)| (sigmoid(*a) * n) as f64).sum();
            *g = (acc / p as f64) as f32;
        }
        let mut g = [[0.0f32; 128]; 3];
        self.z_glo.apply_to_vector(&glo, &mut g[0]);
        self.r_glo.apply_to_vector(&glo, &mut g[1]);
        self.q_glo.apply_to_vector(&glo, &mut g[2]);
        self.convz.forward(&w.cat, &mut w.z, s);
        self.convr.forward(&w.cat, &mut w.r, s);
        for c in 0..128 {
            let (z, r) = (&mut w.z.data[c * p..(c + 1) * p], &mut w.r.data[c * p..(c + 1) * p]);
            z.iter_mut().for_each(|v| *v = sigmoid(*v + g[0][c]));
            r.iter_mut().for_each(|v| *v = sigmoid(*v + g[1][c]));
        }
        // q = tanh(convq([r * net, motion]) + q_glo).
        for (i, v) in w.cat.data[..128 * p].iter_mut().enumerate() {
            *v = w.r.data[i] * net.data[i];
        }
        self.convq.forward(&w.cat, &mut w.q, s);
        out.hidden.reshape(128, net.height, net.width);
        for c in 0..128 {
            for i in c * p..(c + 1) * p {
                let q = (w.q.data[i] + g[2][c]).tanh();
                let z = w.z.data[i];
                out.hidden.data[i] = (1.0 - z) * net.data[i] + z * q;
            }
        }
        self.delta1.forward(&out.hidden, &mut w.t1, s);
        relu(&mut w.t1.data);
        self.delta2.forward(&w.t1, &mut out.delta, s);
        self.weight1.forward(&out.hidden, &mut w.t1, s);
        relu(&mut w.t1.data);
        self.weight2.forward(&w.t1, &mut out.weight, s);
        out.weight.data.iter_mut().for_each(|v| *v = sigmoid(*v));
    }
}

/// The DROID-style feature network: [`FeatureNet`] with context features and the motion of
/// one update step.
pub struct DroidNet {
    fnet: Encoder,
    cnet: Encoder,
    update: UpdateStep,
    input: Tensor,
    chw: Tensor,
    work: Work,
    uwork: UpdateWork,
    out: UpdateOutput,
    ctx: [Tensor; 2],
    corr: Tensor,
    flow: Tensor,
    lookups: Vec<f32>,
}

/// `FeatureMap` (cell-major) from a CHW tensor, channels `c0..c0 + n`, through `f`.
fn to_cells(t: &Tensor, c0: usize, n: usize, out: &mut FeatureMap, f: impl Fn(f32) -> f32) {
    out.reset(t.width, t.height, n);
    let p = t.plane();
    for c in 0..n {
        let src = t.channel(c0 + c);
        for i in 0..p {
            out.data[i * n + c] = f(src[i]);
        }
    }
}

/// CHW tensor from a cell-major `FeatureMap`.
fn to_chw(m: &FeatureMap, out: &mut Tensor) {
    out.reshape(m.dim, m.height, m.width);
    let p = m.width * m.height;
    for i in 0..p {
        for c in 0..m.dim {
            out.data[c * p + i] = m.data[i * m.dim + c];
        }
    }
}

impl DroidNet {
    /// The network from weights with DROID-SLAM's names.
    pub fn new(weights: &DroidWeights) -> Result<Self, FeatureError> {
        Ok(Self {
            fnet: Encoder::new(weights, "fnet", 128, Norm::Instance)?,
            cnet: Encoder::new(weights, "cnet", 256, Norm::Identity)?,
            update: UpdateStep::new(weights)?,
            input: Tensor::default(),
            chw: Tensor::default(),
            work: Work::default(),
            uwork: UpdateWork::default(),
            out: UpdateOutput::default(),
            ctx: Default::default(),
            corr: Tensor::default(),
            flow: Tensor::default(),
            lookups: Vec::new(),
        })
    }

    /// Loads a safetensors file.
    pub fn load(path: &Path) -> Result<Self, FeatureError> {
        Self::new(&DroidWeights::load(path)?)
    }

    fn normalise(&mut self, image: &RgbImage) -> Result<(), FeatureError> {
        let (cw, ch) = cells_of(image.width(), image.height())?;
        let (w, h) = (8 * cw, 8 * ch);
        self.input.reshape(3, h, w);
        let (iw, data) = (image.width() as usize, image.data());
        for c in 0..3 {
            for y in 0..h {
                for x in 0..w {
                    self.input.data[(c * h + y) * w + x] = (data[(y * iw + x) * 3 + c] - MEAN[c]) / STD[c];
                }
            }
        }
        Ok(())
    }

    /// DROID's correlation features of `current` against `keyframe` at zero flow, into `out`
    /// (`196 x h x w`, channel order in the module docs).
    pub fn correlation(&mut self, keyframe: &FeatureMap, current: &FeatureMap, out: &mut Tensor) -> Result<(), FeatureError> {
        let pyr = CorrPyramid::with_options(keyframe, current, 1.0 / 16.0, LevelCoords::Divided)?;
        let (w, h) = (keyframe.width, keyframe.height);
        let coords: Vec<[f32; 2]> = (0..w * h).map(|i| [(i % w) as f32, (i / w) as f32]).collect();
        pyr.lookup(&coords, &mut self.lookups);
        out.reshape(DROID_CORR_CHANNELS, h, w);
        let side = (2 * CORR_RADIUS + 1) as usize;
        for i in 0..w * h {
            let src = &self.lookups[i * DROID_CORR_CHANNELS..(i + 1) * DROID_CORR_CHANNELS];
            for l in 0..CORR_LEVELS {
                for dy in 0..side {
                    for dx in 0..side {
                        out.data[(l * 49 + dx * side + dy) * w * h + i] = src[l * 49 + dy * side + dx];
                    }
                }
            }
        }
        Ok(())
    }

    /// One update step from a keyframe's context and a correlation volume at zero flow.
    pub fn update_step(&mut self, context: &ContextMap, corr: &Tensor) -> Result<&UpdateOutput, FeatureError> {
        if context.hidden.shape() != (corr.width, corr.height, 128) || context.input.shape() != (corr.width, corr.height, 128) {
            return Err(FeatureError::ShapeMismatch { a: context.hidden.shape(), b: (corr.width, corr.height, 128) });
        }
        to_chw(&context.hidden, &mut self.ctx[0]);
        to_chw(&context.input, &mut self.ctx[1]);
        self.flow.reshape(4, corr.height, corr.width);
        self.flow.data.fill(0.0);
        self.update.forward(&self.ctx[0], &self.ctx[1], corr, &self.flow, &mut self.out, &mut self.uwork);
        Ok(&self.out)
    }
}

impl FeatureNet for DroidNet {
    fn name(&self) -> &str {
        "droid"
    }
    fn dim(&self) -> usize {
        128
    }
    fn extract(&mut self, image: &RgbImage, out: &mut FeatureMap) -> Result<(), FeatureError> {
        self.normalise(image)?;
        self.fnet.forward(&self.input, &mut self.chw, &mut self.work);
        to_cells(&self.chw, 0, 128, out, |v| v);
        Ok(())
    }
    fn context(&mut self, image: &RgbImage, out: &mut ContextMap) -> Result<(), FeatureError> {
        self.normalise(image)?;
        self.cnet.forward(&self.input, &mut self.chw, &mut self.work);
        to_cells(&self.chw, 0, 128, &mut out.hidden, f32::tanh);
        to_cells(&self.chw, 128, 128, &mut out.input, |v| v.max(0.0));
        Ok(())
    }
    fn motion(&mut self, keyframe: &FeatureMap, context: &ContextMap, current: &FeatureMap) -> Result<Option<f32>, FeatureError> {
        let mut corr = std::mem::take(&mut self.corr);
        let res = self.correlation(keyframe, current, &mut corr).and_then(|_| {
            let out = self.update_step(context, &corr)?;
            let p = out.delta.plane();
            let (dx, dy) = (out.delta.channel(0), out.delta.channel(1));
            let sum: f64 = dx.iter().zip(dy).map(|(x, y)| ((x * x + y * y) as f64).sqrt()).sum();
            Ok(Some((sum / p as f64) as f32))
        });
        self.corr = corr;
        res
    }
}
