//! The DROID-style network against the independent NumPy reference of
//! `tests/fixtures/droid/make_reference.py` (float64, same seeded weights, same inputs).
//! Tolerance: every element within `1e-4` of the reference relative to the tensor's scale,
//! `|a - b| <= 1e-4 * max|b|`, and the mean |delta| within 1e-4 relative.

use motiongs_core::RgbImage;
use motiongs_features::droid::{DroidNet, DroidWeights, Tensor};
use motiongs_features::{ContextMap, FeatureMap, FeatureNet, MotionFilter, MotionFilterConfig};
use safetensors::SafeTensors;

const SEED: u64 = 2024;

struct Reference {
    bytes: Vec<u8>,
}

impl Reference {
    fn load() -> Self {
        let path = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/fixtures/droid/reference.safetensors");
        Self { bytes: std::fs::read(path).expect("fixture present") }
    }
    fn tensor(&self, name: &str) -> (Vec<usize>, Vec<u8>) {
        let st = SafeTensors::deserialize(&self.bytes).expect("fixture parses");
        let t = st.tensor(name).unwrap_or_else(|_| panic!("fixture has {name}"));
        (t.shape().to_vec(), t.data().to_vec())
    }
    fn f32s(&self, name: &str) -> (Vec<usize>, Vec<f32>) {
        let (s, b) = self.tensor(name);
        (s, b.chunks_exact(4).map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]])).collect())
    }
    fn image(&self, name: &str) -> RgbImage {
        let (s, b) = self.tensor(name);
        assert_eq!(s.len(), 3);
        RgbImage::from_vec(s[1] as u32, s[0] as u32, b.iter().map(|&v| v as f32 / 255.0).collect()).unwrap()
    }
}

/// CHW values of a cell-major map.
fn chw(m: &FeatureMap) -> Vec<f32> {
    let p = m.width * m.height;
    let mut out = vec![0.0; p * m.dim];
    for i in 0..p {
        for c in 0..m.dim {
            out[c * p + i] = m.data[i * m.dim + c];
        }
    }
    out
}

fn compare(name: &str, ours: &[f32], shape: (usize, usize, usize), reference: &Reference, failures: &mut Vec<String>) {
    let (s, r) = reference.f32s(name);
    if s != [shape.0, shape.1, shape.2] {
        failures.push(format!("{name}: shape {shape:?} vs reference {s:?}"));
        return;
    }
    let scale = r.iter().fold(0.0f32, |m, v| m.max(v.abs()));
    let worst = ours.iter().zip(&r).map(|(a, b)| (a - b).abs()).fold(0.0f32, f32::max);
    println!("{name}: max |ours - reference| = {worst:.3e} (scale {scale:.3e}, relative {:.3e})", worst / scale);
    if !(worst <= 1e-4 * scale) || scale == 0.0 {
        failures.push(format!("{name}: max error {worst:e} > 1e-4 x {scale:e}"));
    }
}

fn shape_of(t: &Tensor) -> (usize, usize, usize) {
    (t.channels, t.height, t.width)
}

fn net_through_file() -> DroidNet {
    // Through a safetensors file, as a user's converted checkpoint would come.
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("droid.safetensors");
    std::fs::write(&path, DroidWeights::seeded(SEED).to_safetensors()).unwrap();
    DroidNet::load(&path).unwrap()
}

#[test]
fn droid_forward_matches_the_numpy_reference() {
    let reference = Reference::load();
    let (f0, f1) = (reference.image("frame0"), reference.image("frame1"));
    let mut net = net_through_file();
    let (mut m0, mut m1, mut ctx) = (FeatureMap::default(), FeatureMap::default(), ContextMap::default());
    net.extract(&f0, &mut m0).unwrap();
    net.extract(&f1, &mut m1).unwrap();
    net.context(&f0, &mut ctx).unwrap();
    let cells = (m0.height, m0.width);
    assert_eq!(cells, (8, 12));
    let mut failures = Vec::new();
    compare("fmap0", &chw(&m0), (128, 8, 12), &reference, &mut failures);
    compare("fmap1", &chw(&m1), (128, 8, 12), &reference, &mut failures);
    compare("context_hidden", &chw(&ctx.hidden), (128, 8, 12), &reference, &mut failures);
    compare("context_input", &chw(&ctx.input), (128, 8, 12), &reference, &mut failures);
    let mut corr = Tensor::default();
    net.correlation(&m0, &m1, &mut corr).unwrap();
    compare("corr", &corr.data, shape_of(&corr), &reference, &mut failures);
    let out = net.update_step(&ctx, &corr).unwrap().clone();
    compare("hidden", &out.hidden.data, shape_of(&out.hidden), &reference, &mut failures);
    compare("delta", &out.delta.data, shape_of(&out.delta), &reference, &mut failures);
    compare("weight", &out.weight.data, shape_of(&out.weight), &reference, &mut failures);

    // The whole motion-filter path gives the reference's mean |delta|.
    let want = reference.f32s("motion").1[0];
    let mut filter = MotionFilter::new(net, MotionFilterConfig::default());
    assert!(filter.process(&f0).unwrap().is_keyframe);
    let got = filter.process(&f1).unwrap().motion.unwrap();
    println!("motion: ours {got:.7}, reference {want:.7}");
    if !((got - want).abs() <= 1e-4 * want.abs()) {
        failures.push(format!("motion {got} vs reference {want}"));
    }
    assert!(failures.is_empty(), "{failures:#?}");
}

#[test]
fn sizes_not_a_multiple_of_eight_are_cropped() {
    let reference = Reference::load();
    let f0 = reference.image("frame0");
    // 101 x 67: the extra 5 columns and 3 rows are ignored.
    let mut big = RgbImage::new(101, 67);
    for v in 0..67 {
        for u in 0..101 {
            big.set(u, v, if u < 96 && v < 64 { f0.get(u, v) } else { [1.0, 0.0, 0.5] });
        }
    }
    let mut net = DroidNet::new(&DroidWeights::seeded(SEED)).unwrap();
    let (mut a, mut b) = (FeatureMap::default(), FeatureMap::default());
    net.extract(&f0, &mut a).unwrap();
    net.extract(&big, &mut b).unwrap();
    assert_eq!(a, b);
    assert!(net.extract(&RgbImage::new(7, 64), &mut a).is_err());
}
