//! The host-kernel contract without an adapter: every kernel parses and validates with naga
//! with one `main` entry point; its bind group is the one of `Kernel::bindings` (the table the
//! host builds its layouts from); every uniform block has naga's layout of the generated WGSL
//! struct (member offsets and size) on the Rust side.

use motiongs_raster_gpu::{Kernel, Variant};
use naga::valid::Capabilities;
use motiongs_raster_gpu::contract::{Access, Storage, blocks};
use naga::{AddressSpace, StorageAccess, TypeInner};

fn parse(kernel: Kernel, variant: Variant) -> Result<naga::Module, String> {
    let src = kernel.source(variant);
    naga::front::wgsl::parse_str(&src).map_err(|e| format!("{} ({variant:?}): parse: {}", kernel.name(), e.emit_to_string(&src)))
}

fn capabilities(variant: Variant) -> Capabilities {
    match variant {
        Variant::Subgroups | Variant::CpuSubgroups => Capabilities::SUBGROUP,
        Variant::Portable => Capabilities::empty(),
    }
}

#[test]
fn every_kernel_validates() {
    let mut failures = Vec::new();
    for (kernel, variant) in Kernel::ALL.into_iter().flat_map(|k| Variant::ALL.map(|v| (k, v))) {
        let name = format!("{} ({variant:?})", kernel.name());
        let module = match parse(kernel, variant) {
            Ok(m) => m,
            Err(e) => {
                failures.push(e);
                continue;
            }
        };
        let eps: Vec<&str> = module.entry_points.iter().map(|e| e.name.as_str()).collect();
        if eps != ["main"] {
            failures.push(format!("{name}: entry points {eps:?}"));
        }
        let mut v = naga::valid::Validator::new(naga::valid::ValidationFlags::all(), capabilities(variant));
        v.subgroup_stages(naga::valid::ShaderStages::COMPUTE);
        v.subgroup_operations(naga::valid::SubgroupOperationSet::all());
        if let Err(e) = v.validate(&module) {
            failures.push(format!("{name}: validate: {}", e.emit_to_string(&kernel.source(variant))));
        }
    }
    assert!(failures.is_empty(), "{}", failures.join("\n"));
}

#[test]
fn bind_groups_match_the_binding_table() {
    let mut failures = Vec::new();
    for (kernel, variant) in Kernel::ALL.into_iter().flat_map(|k| Variant::ALL.map(|v| (k, v))) {
        let name = format!("{} ({variant:?})", kernel.name());
        let module = parse(kernel, variant).unwrap();
        let table = kernel.bindings();
        // (binding, variable name, what) from the shader.
        let mut found: Vec<(u32, String, String)> = Vec::new();
        for (_, var) in module.global_variables.iter() {
            let Some(binding) = &var.binding else { continue };
            if binding.group != 0 {
                failures.push(format!("{name}: {:?} in group {}", var.name, binding.group));
            }
            let what = match var.space {
                AddressSpace::Uniform => format!("uniform {}", module.types[var.ty].name.clone().unwrap_or_default()),
                AddressSpace::Storage { access } if access == StorageAccess::LOAD => "read".to_string(),
                AddressSpace::Storage { access } if access == StorageAccess::LOAD | StorageAccess::STORE => "read_write".to_string(),
                other => format!("{other:?}"),
            };
            found.push((binding.binding, var.name.clone().unwrap_or_default(), what));
        }
        found.sort();
        let mut expected = vec![(0, table.uniform.var_name().to_string(), format!("uniform {}", table.uniform.struct_name()))];
        for (k, Storage { name: var, access, .. }) in table.storage.iter().enumerate() {
            let what = match access {
                Access::Read => "read",
                Access::ReadWrite => "read_write",
            };
            expected.push((k as u32 + 1, var.to_string(), what.to_string()));
        }
        if found != expected {
            failures.push(format!("{name}: shader {found:?}\n  table {expected:?}"));
        }
    }
    assert!(failures.is_empty(), "{}", failures.join("\n"));
}

#[test]
fn uniform_blocks_have_the_wgsl_layout() {
    // Every kernel's source starts with the same generated prelude; one module has every block.
    let module = parse(Kernel::Project, Variant::Portable).unwrap();
    let mut failures = Vec::new();
    for (name, members, size) in blocks() {
        let Some((_, ty)) = module.types.iter().find(|(_, t)| t.name.as_deref() == Some(name)) else {
            failures.push(format!("{name}: not in the WGSL"));
            continue;
        };
        let TypeInner::Struct { members: wgsl, span } = &ty.inner else {
            failures.push(format!("{name}: not a struct"));
            continue;
        };
        if *span as usize != size {
            failures.push(format!("{name}: WGSL size {span}, Rust size {size}"));
        }
        let wgsl: Vec<(String, usize)> = wgsl.iter().map(|m| (m.name.clone().unwrap_or_default(), m.offset as usize)).collect();
        let rust: Vec<(String, usize)> = members.iter().map(|m| (m.name.to_string(), m.offset)).collect();
        if wgsl != rust {
            failures.push(format!("{name}: WGSL members {wgsl:?}\n  Rust members {rust:?}"));
        }
    }
    assert!(failures.is_empty(), "{}", failures.join("\n"));
}

#[test]
fn prelude_states_the_core_rules() {
    let prelude = motiongs_raster_gpu::contract::prelude(Variant::Portable);
    for line in ["const TILE: u32 = 16u;", "const LOW_PASS: f32 = 0.3;", "const RADIUS_SIGMAS: f32 = 3.0;", "const F32_MAX: f32 = 3.4028235e38;"] {
        assert!(prelude.contains(line), "prelude lacks `{line}`:\n{prelude}");
    }
    // Tied to core, not restated: a change there shows here.
    assert!(prelude.contains(&format!("const TILE: u32 = {}u;", motiongs_core::raster::rules::TILE)));
}
