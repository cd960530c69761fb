//! Fuzz-style property tests of every parser of user files in this crate: the 3DGS PLY reader,
//! TUM trajectories, `rgb.txt`/`depth.txt` lists and `calibration.json`. Arbitrary bytes and
//! mutations of valid files must give `Ok` or an error, never a panic, and never allocate more
//! than [`BOUND`] beyond what was allocated before the call: the global allocator of this test
//! binary (`cap`) refuses the excess, which aborts the binary and so fails the test.
//!
//! Everything runs inside one `#[test]` so that no other test thread allocates against the
//! same limit.

use cap::Cap;
use motiongs_core::dataset::parse_file_list;
use motiongs_core::{Calibration, Gaussian, GaussianCloud, MaskMode, Trajectory, ply};
use proptest::prelude::*;
use proptest::test_runner::{Config, TestRunner};
use std::path::Path;

#[global_allocator]
static ALLOCATOR: Cap<std::alloc::System> = Cap::new(std::alloc::System, usize::MAX);

/// Most bytes one parse of an input of at most a few kilobytes may allocate.
const BOUND: usize = 64 << 20;

/// Limits allocation to [`BOUND`] more than now until dropped (also when the parser panics).
struct Bounded;

impl Bounded {
    fn new() -> Self {
        ALLOCATOR.set_limit(ALLOCATOR.allocated() + BOUND).expect("limit above the current use");
        Bounded
    }
}

impl Drop for Bounded {
    fn drop(&mut self) {
        ALLOCATOR.set_limit(usize::MAX).expect("no limit");
    }
}

fn bounded<T>(f: impl FnOnce() -> T) -> T {
    let _guard = Bounded::new();
    f()
}

/// Byte-level mutations of a valid file: overwrite, insert, delete, truncate.
#[derive(Debug, Clone)]
enum Mutation {
    Set(usize, u8),
    Insert(usize, Vec<u8>),
    Delete(usize, usize),
    Truncate(usize),
}

fn mutation() -> impl Strategy<Value = Mutation> {
    prop_oneof![
        (any::<usize>(), any::<u8>()).prop_map(|(i, b)| Mutation::Set(i, b)),
        (any::<usize>(), prop::collection::vec(any::<u8>(), 1..16)).prop_map(|(i, b)| Mutation::Insert(i, b)),
        (any::<usize>(), 1usize..32).prop_map(|(i, n)| Mutation::Delete(i, n)),
        any::<usize>().prop_map(Mutation::Truncate),
    ]
}

fn mutate(mut bytes: Vec<u8>, mutations: &[Mutation]) -> Vec<u8> {
    for m in mutations {
        let len = bytes.len().max(1);
        match m {
            Mutation::Set(i, b) if !bytes.is_empty() => bytes[i % len] = *b,
            Mutation::Set(..) => {}
            Mutation::Insert(i, b) => {
                let at = i % (bytes.len() + 1);
                bytes.splice(at..at, b.iter().copied());
            }
            Mutation::Delete(i, n) => {
                let at = i % len;
                let end = (at + n).min(bytes.len());
                bytes.drain(at.min(end)..end);
            }
            Mutation::Truncate(i) => bytes.truncate(i % len),
        }
    }
    bytes
}

fn valid_ply() -> Vec<u8> {
    let mut cloud = GaussianCloud::new(1, MaskMode::Masked);
    for i in 0..3 {
        let mut g = Gaussian::isotropic([i as f32, 0.5, 2.0], 0.1, 0.6, [0.2, 0.4, 0.6]);
        g.sh = vec![[0.1; 3]; 4];
        cloud.push(&g).unwrap();
    }
    ply::encode_ply(&cloud)
}

const VALID_TUM: &str = "# ground truth\n1.0 0 0 0 0 0 0 1\n1.5 0.1 0.2 0.3 0 0 0.7071 0.7071\n2.0 1 2 3 0.5 0.5 0.5 0.5\n";
const VALID_LIST: &str = "# colour images\n1305031102.175304 rgb/1305031102.175304.png\n1305031102.211214 rgb/1305031102.211214.png\n";
const VALID_CALIBRATION: &str =
    r#"{"width": 640, "height": 480, "fx": 525.0, "fy": 525.0, "cx": 319.5, "cy": 239.5, "depth_factor": 5000.0, "k1": 0.1}"#;

/// Runs every parser on `bytes`; each must return (its result is dropped).
fn parse_all(bytes: &[u8]) {
    let p = Path::new("fuzz.input");
    let text = String::from_utf8_lossy(bytes);
    bounded(|| {
        drop(ply::decode_ply(std::io::Cursor::new(bytes), p));
        drop(Trajectory::parse_tum(&text, p));
        drop(parse_file_list(&text, p));
        drop(Calibration::parse(&text, p));
    });
}

fn run(name: &str, cases: u32, strategy: impl Strategy<Value = Vec<u8>>) {
    let mut runner = TestRunner::new(Config { cases, failure_persistence: None, ..Config::default() });
    let result = runner.run(&strategy, |bytes| {
        parse_all(&bytes);
        Ok(())
    });
    if let Err(e) = result {
        panic!("{name}: {e}");
    }
}

#[test]
fn parsers_never_panic_and_allocate_within_a_bound() {
    // Hostile inputs that aborted before the checks (a 12 GB allocation from a PLY header):
    // now errors, inside the bound.
    let mut hostile = valid_ply();
    let header = String::from_utf8_lossy(&hostile[..200]).into_owned();
    let at = header.find("element vertex 3").unwrap() + "element vertex ".len();
    hostile.splice(at..at + 1, b"50000000".iter().copied());
    let e = bounded(|| ply::decode_ply(std::io::Cursor::new(&hostile), Path::new("h.ply")).unwrap_err().to_string());
    assert!(e.contains("fewer than the 50000000 vertices"), "{e}");
    let huge = r#"{"width": 4000000000, "height": 4000000000, "fx": 1, "fy": 1, "cx": 0, "cy": 0}"#;
    assert!(bounded(|| Calibration::parse(huge, Path::new("c.json"))).is_err());

    // The valid files parse (so that the mutations below start from something real).
    assert_eq!(ply::decode_ply(std::io::Cursor::new(valid_ply()), Path::new("v.ply")).unwrap().len(), 3);
    assert_eq!(Trajectory::parse_tum(VALID_TUM, Path::new("v.txt")).unwrap().len(), 3);
    assert_eq!(parse_file_list(VALID_LIST, Path::new("rgb.txt")).unwrap().len(), 2);
    assert!(Calibration::parse(VALID_CALIBRATION, Path::new("calibration.json")).is_ok());

    run("arbitrary bytes", 512, prop::collection::vec(any::<u8>(), 0..4096));
    for (name, valid) in [
        ("mutated PLY", valid_ply()),
        ("mutated TUM trajectory", VALID_TUM.as_bytes().to_vec()),
        ("mutated file list", VALID_LIST.as_bytes().to_vec()),
        ("mutated calibration", VALID_CALIBRATION.as_bytes().to_vec()),
    ] {
        run(name, 512, prop::collection::vec(mutation(), 1..8).prop_map(move |m| mutate(valid.clone(), &m)));
    }
    // PLY headers with arbitrary vertex counts over a short body.
    let body = valid_ply();
    run(
        "PLY vertex counts",
        256,
        any::<u64>().prop_map(move |n| {
            let text = String::from_utf8_lossy(&body).replacen("element vertex 3", &format!("element vertex {n}"), 1);
            text.into_bytes()
        }),
    );
}
