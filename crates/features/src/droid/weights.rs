//! Weights of the DROID-style network: the tensor names and shapes of DROID-SLAM's state
//! dict, read from safetensors, and seeded untrained weights for tests and timing.

use crate::FeatureError;
use motiongs_core::SplitMix64;
use safetensors::{Dtype, SafeTensors, tensor::TensorView};
use std::collections::BTreeMap;
use std::path::Path;

/// Named tensors, f32, with their shapes (PyTorch's `out x in x kh x kw` for convolutions).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct DroidWeights {
    source: String,
    tensors: BTreeMap<String, (Vec<usize>, Vec<f32>)>,
}

/// Every tensor the network reads, with its shape: DROID-SLAM's `fnet.*`, `cnet.*` and the
/// `update.*` entries the motion filter uses (`update.agg.*`, the graph aggregation of the
/// bundle adjustment, is not needed and ignored when present).
pub fn droid_tensor_specs() -> Vec<(String, Vec<usize>)> {
    let mut specs = Vec::new();
    let mut conv = |name: String, o: usize, i: usize, k: usize| {
        specs.push((format!("{name}.weight"), vec![o, i, k, k]));
        specs.push((format!("{name}.bias"), vec![o]));
    };
    for (enc, out) in [("fnet", 128), ("cnet", 256)] {
        conv(format!("{enc}.conv1"), 32, 3, 7);
        let mut cin = 32;
        for (layer, dim) in [(1, 32), (2, 64), (3, 128)] {
            for block in 0..2 {
                let p = format!("{enc}.layer{layer}.{block}");
                let bin = if block == 0 { cin } else { dim };
                conv(format!("{p}.conv1"), dim, bin, 3);
                conv(format!("{p}.conv2"), dim, dim, 3);
                if block == 0 && layer > 1 {
                    conv(format!("{p}.downsample.0"), dim, bin, 1);
                }
            }
            cin = dim;
        }
        conv(format!("{enc}.conv2"), out, 128, 1);
    }
    conv("update.corr_encoder.0".into(), 128, 196, 1);
    conv("update.corr_encoder.2".into(), 128, 128, 3);
    conv("update.flow_encoder.0".into(), 128, 4, 7);
    conv("update.flow_encoder.2".into(), 64, 128, 3);
    for head in ["weight", "delta"] {
        conv(format!("update.{head}.0"), 128, 128, 3);
        conv(format!("update.{head}.2"), 2, 128, 3);
    }
    for g in ["convz", "convr", "convq"] {
        conv(format!("update.gru.{g}"), 128, 128 + 320, 3);
    }
    for g in ["w", "convz_glo", "convr_glo", "convq_glo"] {
        conv(format!("update.gru.{g}"), 128, 128, 1);
    }
    specs
}

/// FNV-1a, 64 bits: the per-tensor seed of [`DroidWeights::seeded`].
pub fn fnv1a64(s: &str) -> u64 {
    s.bytes().fold(0xcbf2_9ce4_8422_2325, |h, b| (h ^ b as u64).wrapping_mul(0x0100_0000_01b3))
}

fn bad(source: &str, message: impl Into<String>) -> FeatureError {
    FeatureError::Weights { source_name: source.to_string(), message: message.into() }
}

impl DroidWeights {
    /// Reads a safetensors file (see [`DroidWeights::from_safetensors`]).
    pub fn load(path: &Path) -> Result<Self, FeatureError> {
        Self::from_safetensors(&read_file(path)?, &path.display().to_string())
    }

    /// Parses safetensors bytes; `source` names them in errors. Tensors may be F32, F64, F16 or
    /// BF16 (converted to f32); a `module.` prefix (PyTorch `DataParallel`) is removed.
    pub fn from_safetensors(bytes: &[u8], source: &str) -> Result<Self, FeatureError> {
        Ok(Self { source: source.to_string(), tensors: read_tensors(bytes, source)? })
    }

    /// Untrained weights for every tensor of [`droid_tensor_specs`]: uniform in
    /// `[-1/sqrt(fan_in), 1/sqrt(fan_in))` (PyTorch's default convolution initialisation
    /// range), drawn by [`SplitMix64`] seeded with `seed ^ fnv1a64(name)` through
    /// `SplitMix64::range` and rounded to f32. For tests, benchmarks and the reference fixture;
    /// they estimate no motion worth the name.
    pub fn seeded(seed: u64) -> Self {
        let mut tensors = BTreeMap::new();
        for (name, shape) in droid_tensor_specs() {
            let fan_in: usize = if name.ends_with(".bias") {
                let w = format!("{}.weight", name.trim_end_matches(".bias"));
                droid_tensor_specs().into_iter().find(|(n, _)| *n == w).map(|(_, s)| s[1..].iter().product()).expect("bias has a weight")
            } else {
                shape[1..].iter().product()
            };
            let bound = 1.0 / (fan_in as f64).sqrt();
            let data = seeded_values(seed, &name, shape.iter().product(), -bound, bound);
            tensors.insert(name, (shape, data));
        }
        Self { source: format!("seeded({seed})"), tensors }
    }

    /// The tensors as safetensors bytes (F32).
    pub fn to_safetensors(&self) -> Vec<u8> {
        let bytes: Vec<(String, Vec<usize>, Vec<u8>)> = self
            .tensors
            .iter()
            .map(|(n, (s, d))| (n.clone(), s.clone(), d.iter().flat_map(|v| v.to_le_bytes()).collect()))
            .collect();
        let views = bytes.iter().map(|(n, s, b)| (n.clone(), TensorView::new(Dtype::F32, s.clone(), b).expect("sizes agree")));
        safetensors::serialize(views, None).expect("serialisable")
    }

    /// Replaces (or adds) a tensor; for tests of mis-shaped weights and for users who build
    /// weights in code.
    pub fn insert(&mut self, name: &str, shape: Vec<usize>, data: Vec<f32>) {
        assert_eq!(shape.iter().product::<usize>(), data.len(), "shape and data of '{name}'");
        self.tensors.insert(name.to_string(), (shape, data));
    }

    /// Removes a tensor.
    pub fn remove(&mut self, name: &str) -> Option<(Vec<usize>, Vec<f32>)> {
        self.tensors.remove(name)
    }

    /// The tensor `name`: shape and values.
    pub fn tensor(&self, name: &str) -> Option<(&[usize], &[f32])> {
        self.tensors.get(name).map(|(s, d)| (&s[..], &d[..]))
    }

    /// Tensor names.
    pub fn names(&self) -> impl Iterator<Item = &str> {
        self.tensors.keys().map(String::as_str)
    }

    /// The tensor `name`, checked against `shape`.
    pub(crate) fn get(&self, name: &str, shape: &[usize]) -> Result<Vec<f32>, FeatureError> {
        checked_tensor(&self.tensors, &self.source, name, shape)
    }
}

/// `n` values uniform in `[lo, hi)` for the tensor `name`: [`SplitMix64`] seeded with
/// `seed ^ fnv1a64(name)` through `SplitMix64::range`, rounded to f32 (the untrained weights of
/// the networks of this crate).
pub(crate) fn seeded_values(seed: u64, name: &str, n: usize, lo: f64, hi: f64) -> Vec<f32> {
    let mut rng = SplitMix64::new(seed ^ fnv1a64(name));
    (0..n).map(|_| rng.range(lo, hi) as f32).collect()
}

/// Named f32 tensors with their shapes, as read from a safetensors file.
pub(crate) type TensorMap = BTreeMap<String, (Vec<usize>, Vec<f32>)>;

/// Parses safetensors bytes into f32 tensors (F32, F64, F16 or BF16 converted), removing a
/// `module.` prefix; `source` names the bytes in errors.
pub(crate) fn read_tensors(bytes: &[u8], source: &str) -> Result<TensorMap, FeatureError> {
    if bytes.is_empty() {
        return Err(bad(source, "the file is empty"));
    }
    let st = SafeTensors::deserialize(bytes).map_err(|e| bad(source, format!("not a safetensors file: {e}")))?;
    let mut tensors = BTreeMap::new();
    for (name, view) in st.tensors() {
        let raw = view.data();
        let data: Vec<f32> = match view.dtype() {
            Dtype::F32 => raw.chunks_exact(4).map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]])).collect(),
            Dtype::F64 => raw.chunks_exact(8).map(|c| f64::from_le_bytes(c.try_into().expect("8 bytes")) as f32).collect(),
            Dtype::F16 => raw.chunks_exact(2).map(|c| half::f16::from_le_bytes([c[0], c[1]]).to_f32()).collect(),
            Dtype::BF16 => raw.chunks_exact(2).map(|c| half::bf16::from_le_bytes([c[0], c[1]]).to_f32()).collect(),
            other => return Err(bad(source, format!("tensor '{name}' has dtype {other:?}; expected F32, F64, F16 or BF16"))),
        };
        let name = name.strip_prefix("module.").unwrap_or(&name).to_string();
        tensors.insert(name, (view.shape().to_vec(), data));
    }
    Ok(tensors)
}

/// Reads a weights file into bytes, naming it in the error.
pub(crate) fn read_file(path: &Path) -> Result<Vec<u8>, FeatureError> {
    use motiongs_core::CoreError;
    motiongs_core::io::read_bounded(path, motiongs_core::io::FileKind::Weights).map_err(|e| {
        // The error names the file already: keep only what it says of it.
        let what = match e {
            CoreError::Io { error, .. } => format!("cannot read: {error}"),
            CoreError::NotAFile { kind, .. } => format!("not a regular file ({kind})"),
            CoreError::TooLarge { message, .. } => message,
            other => other.to_string(),
        };
        bad(&path.display().to_string(), what)
    })
}

/// The tensor `name` of `tensors`, checked against `shape` and for finite values.
pub(crate) fn checked_tensor(tensors: &TensorMap, source: &str, name: &str, shape: &[usize]) -> Result<Vec<f32>, FeatureError> {
    let (s, d) = tensors.get(name).ok_or_else(|| bad(source, format!("tensor '{name}' (shape {shape:?}) is missing")))?;
    if s != shape {
        return Err(bad(source, format!("tensor '{name}' has shape {s:?}; expected {shape:?}")));
    }
    if let Some(i) = d.iter().position(|v| !v.is_finite()) {
        return Err(bad(source, format!("tensor '{name}' has a non-finite value at index {i}")));
    }
    Ok(d.clone())
}
