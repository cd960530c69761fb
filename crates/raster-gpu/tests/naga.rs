//! Every kernel parses and validates with naga (no adapter needed), with one `main` entry point.

#[test]
fn every_kernel_validates() {
    let mut failures = Vec::new();
    for (name, _, _) in motiongs_raster_gpu::KERNELS {
        let src = motiongs_raster_gpu::kernel_source(name).unwrap();
        let module = match naga::front::wgsl::parse_str(&src) {
            Ok(m) => m,
            Err(e) => {
                failures.push(format!("{name}: parse: {}", e.emit_to_string(&src)));
                continue;
            }
        };
        let eps: Vec<&str> = module.entry_points.iter().map(|e| e.name.as_str()).collect();
        if eps != ["main"] {
            failures.push(format!("{name}: entry points {eps:?}"));
        }
        let mut v = naga::valid::Validator::new(naga::valid::ValidationFlags::all(), naga::valid::Capabilities::empty());
        if let Err(e) = v.validate(&module) {
            failures.push(format!("{name}: validate: {}", e.emit_to_string(&src)));
        }
    }
    assert!(failures.is_empty(), "{}", failures.join("\n"));
}
