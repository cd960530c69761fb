//! The device prefix sum and radix sort against the host on odd sizes (not multiples of a
//! workgroup or a radix block, one block, many blocks, empty), with keys that tie.
//!
//! Without an adapter the tests print why and pass, unless `MOTIONGS_REQUIRE_GPU=1` (set by
//! `.ci/run`), where they fail.

use motiongs_core::SplitMix64;
use motiongs_raster_gpu::GpuSorter;

fn sorter() -> Option<GpuSorter> {
    match GpuSorter::new() {
        Ok(s) => Some(s),
        Err(e) => {
            if std::env::var("MOTIONGS_REQUIRE_GPU").as_deref() == Ok("1") {
                panic!("MOTIONGS_REQUIRE_GPU=1 but no GPU: {e}");
            }
            eprintln!("skipping the GPU sort test: {e}");
            None
        }
    }
}

const SIZES: [usize; 12] = [0, 1, 7, 255, 256, 257, 1023, 1024, 1025, 4099, 70_001, 300_001];

#[test]
fn exclusive_scan_matches_a_serial_sum() {
    let Some(mut s) = sorter() else { return };
    let mut rng = SplitMix64::new(7);
    let mut failures = Vec::new();
    for n in SIZES {
        let values: Vec<u32> = (0..n).map(|_| (rng.uniform() * 1000.0) as u32).collect();
        let (scan, total) = s.exclusive_scan(&values).unwrap();
        let mut expected = Vec::with_capacity(n);
        let mut acc = 0u32;
        for v in &values {
            expected.push(acc);
            acc = acc.wrapping_add(*v);
        }
        if scan != expected || total != acc {
            let first = scan.iter().zip(&expected).position(|(a, b)| a != b);
            failures.push(format!("n = {n}: total {total} vs {acc}, first difference at {first:?}"));
        }
    }
    assert!(failures.is_empty(), "{}", failures.join("\n"));
}

#[test]
fn radix_sort_matches_a_stable_host_sort() {
    let Some(mut s) = sorter() else { return };
    let mut rng = SplitMix64::new(11);
    let mut failures = Vec::new();
    for n in SIZES {
        for bits in [32, 12, 5] {
            // Few distinct keys at 5 bits: many ties, which must keep their input order.
            let keys: Vec<u32> = (0..n).map(|_| (rng.next_u64() as u32) >> (32 - bits)).collect();
            let vals: Vec<u32> = (0..n as u32).collect();
            let (k, v) = s.sort_pairs(&keys, &vals, bits).unwrap();
            let mut expected: Vec<(u32, u32)> = keys.iter().copied().zip(vals.iter().copied()).collect();
            expected.sort_by_key(|&(key, _)| key);
            let got: Vec<(u32, u32)> = k.into_iter().zip(v).collect();
            if got != expected {
                let first = got.iter().zip(&expected).position(|(a, b)| a != b);
                failures.push(format!("n = {n}, bits = {bits}: first difference at {first:?}"));
            }
        }
    }
    assert!(failures.is_empty(), "{}", failures.join("\n"));
}
