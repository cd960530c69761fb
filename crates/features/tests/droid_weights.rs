//! Weights files that cannot be used give clear errors, never a panic.

use motiongs_features::droid::{DroidNet, DroidWeights, droid_tensor_specs};
use motiongs_features::FeatureError;
use safetensors::{Dtype, tensor::TensorView};

fn message(r: Result<DroidNet, FeatureError>) -> String {
    match r {
        Ok(_) => panic!("expected an error"),
        Err(e) => e.to_string(),
    }
}

#[test]
fn unusable_weights_are_clear_errors() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("w.safetensors");

    assert!(message(DroidNet::load(&dir.path().join("absent.safetensors"))).contains("cannot read"));

    std::fs::write(&path, b"").unwrap();
    let m = message(DroidNet::load(&path));
    assert!(m.contains("empty") && m.contains("w.safetensors"), "{m}");

    std::fs::write(&path, b"\x10\x00\x00\x00\x00\x00\x00\x00{not json}      ").unwrap();
    assert!(message(DroidNet::load(&path)).contains("not a safetensors file"));

    let mut w = DroidWeights::seeded(1);
    w.remove("update.gru.convq.weight");
    let m = message(DroidNet::new(&w));
    assert!(m.contains("update.gru.convq.weight") && m.contains("missing"), "{m}");

    let mut w = DroidWeights::seeded(1);
    w.insert("fnet.layer2.0.downsample.0.weight", vec![64, 32, 3, 3], vec![0.0; 64 * 32 * 9]);
    let m = message(DroidNet::new(&w));
    assert!(m.contains("fnet.layer2.0.downsample.0.weight") && m.contains("[64, 32, 3, 3]") && m.contains("[64, 32, 1, 1]"), "{m}");

    let mut w = DroidWeights::seeded(1);
    w.insert("cnet.conv2.bias", vec![256], vec![f32::NAN; 256]);
    assert!(message(DroidNet::new(&w)).contains("non-finite"));

    let bytes = [0u8; 8];
    let ints = safetensors::serialize([("fnet.conv1.bias", TensorView::new(Dtype::I32, vec![2], &bytes).unwrap())], None).unwrap();
    std::fs::write(&path, ints).unwrap();
    assert!(message(DroidNet::load(&path)).contains("dtype I32"));
}

#[test]
fn checkpoint_names_with_a_module_prefix_and_half_precision_load() {
    // A DataParallel checkpoint saved in f16, with the bundle adjustment's extra tensors.
    let w = DroidWeights::seeded(3);
    let specs = droid_tensor_specs();
    let mut data: Vec<(String, Vec<usize>, Vec<u8>)> = Vec::new();
    for (name, shape) in &specs {
        let (s, vals) = w.tensor(name).unwrap();
        assert_eq!(s, &shape[..]);
        data.push((format!("module.{name}"), shape.clone(), vals.iter().flat_map(|v| half::f16::from_f32(*v).to_le_bytes()).collect()));
    }
    data.push(("module.update.agg.conv1.weight".into(), vec![2], vec![0; 4]));
    let views = data.iter().map(|(n, s, b)| (n.clone(), TensorView::new(Dtype::F16, s.clone(), b).unwrap()));
    let bytes = safetensors::serialize(views, None).unwrap();
    let loaded = DroidWeights::from_safetensors(&bytes, "mem").unwrap();
    assert!(loaded.names().all(|n| !n.starts_with("module.")));
    DroidNet::new(&loaded).unwrap();
}
