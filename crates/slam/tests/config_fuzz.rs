//! Fuzz-style property tests of the configuration parser: arbitrary text and valid files with
//! values replaced by hostile ones give a configuration that validates, or an error; never a
//! panic, and never more than [`BOUND`] bytes allocated (the `cap` allocator of this test binary
//! refuses the excess, which aborts the binary and so fails the test).

use cap::Cap;
use motiongs_slam::{Preset, SlamConfig};
use proptest::prelude::*;
use proptest::test_runner::{Config, TestRunner};

#[global_allocator]
static ALLOCATOR: Cap<std::alloc::System> = Cap::new(std::alloc::System, usize::MAX);

const BOUND: usize = 64 << 20;

/// Values a hostile or careless file may hold.
const HOSTILE: &[&str] = &[
    "nan", "-nan", "inf", "-inf", "-1", "0", "-0.0", "1e400", "18446744073709551616", "-9223372036854775809",
    "\"\"", "\"dual\"", "[]", "{}", "true", "0.5", "4294967296", "1e-320",
];

fn parse(text: &str, base: &SlamConfig) {
    ALLOCATOR.set_limit(ALLOCATOR.allocated() + BOUND).expect("limit above current use");
    let r = SlamConfig::from_toml_over(text, base);
    ALLOCATOR.set_limit(usize::MAX).expect("no limit");
    if let Ok(cfg) = r {
        assert!(cfg.into_inner().validated().is_ok(), "an accepted configuration validates");
    }
}

#[test]
fn config_parser_never_panics_and_accepts_only_valid_values() {
    let base = Preset::Synthetic.config();
    let valid = base.to_toml();
    let lines: Vec<String> = valid.lines().map(String::from).collect();
    let mut runner = TestRunner::new(Config { cases: 1024, failure_persistence: None, ..Config::default() });
    // Valid files with some values replaced.
    let replaced = prop::collection::vec((0..lines.len(), 0..HOSTILE.len()), 1..6);
    runner
        .run(&replaced, |edits| {
            let mut l = lines.clone();
            for (line, value) in edits {
                if let Some((key, _)) = l[line].split_once(" = ") {
                    l[line] = format!("{key} = {}", HOSTILE[value]);
                }
            }
            parse(&l.join("\n"), &base);
            Ok(())
        })
        .unwrap();
    // Arbitrary text, and arbitrary text inside a known table.
    runner
        .run(&(".{0,400}", prop::bool::ANY), |(text, in_table)| {
            let text = if in_table { format!("[mapping]\n{text}") } else { text };
            parse(&text, &base);
            Ok(())
        })
        .unwrap();
    // Every hostile value in every numeric field is either accepted as valid or named, and NaN
    // is refused in every float field (so a field added without validation fails here).
    let mut unnamed = Vec::new();
    for line in &lines {
        let Some((key, current)) = line.split_once(" = ") else { continue };
        let is_float = current.parse::<f64>().is_ok() && current.contains(['.', 'e']);
        for value in ["nan", "-1", "inf"] {
            let mut l = lines.clone();
            let at = l.iter().position(|x| x == line).unwrap();
            l[at] = format!("{key} = {value}");
            match SlamConfig::from_toml_over(&l.join("\n"), &base) {
                Err(e) if !e.to_string().contains(key.trim()) => unnamed.push(format!("{key} = {value}: {e}")),
                Ok(_) if is_float && value == "nan" => unnamed.push(format!("{key} = nan was accepted")),
                _ => {}
            }
        }
    }
    assert!(unnamed.is_empty(), "fields not validated or errors that do not name them: {unnamed:#?}");
}
