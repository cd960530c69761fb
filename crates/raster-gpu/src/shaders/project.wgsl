// Forward projection: one invocation per Gaussian. Writes the splat, its tile rectangle and
// tile count, and the depth sort key (culled Gaussians: key 0xffffffff, count 0).
// SPLAT / 4 vec4 per Gaussian (vector stores: llvmpipe emulates each store lane by lane). The
// bindings are generated (contract.rs, `ProjectBuffers`).

@compute @workgroup_size(WORKGROUP)
fn main(@builtin(global_invocation_id) gid: vec3<u32>) {
    let i = gid.x;
    if i >= g.gaussians {
        return;
    }
    let pr = project_gaussian(i);
    let rect = tile_rect(pr);
    let on_screen = pr.valid && pr.opacity > 0.0 && rect.x < rect.y && rect.z < rect.w;
    let s = i * (SPLAT / 4u);
    depth_vals[i] = i;
    if !on_screen {
        for (var k = 0u; k < SPLAT / 4u; k++) {
            splats[s + k] = vec4<f32>(0.0);
        }
        counts[i] = 0u;
        rects[i] = vec4<u32>(0u);
        depth_keys[i] = 0xffffffffu;
        radii[i] = 0.0;
        return;
    }
    // (u v A B) (C opacity r g) (b depth radius valid) (box): contract.rs's SplatRecord.
    let color = max(pr.color_raw, vec3<f32>(0.0));
    splats[s] = vec4<f32>(pr.uv, pr.conic.x, pr.conic.y);
    splats[s + 1u] = vec4<f32>(pr.conic.z, pr.opacity, color.x, color.y);
    splats[s + 2u] = vec4<f32>(color.z, pr.p.z, pr.radius, 1.0);
    splats[s + SPLAT_BOX / 4u] = bitcast<vec4<f32>>(pr.bbox);
    counts[i] = (rect.y - rect.x) * (rect.w - rect.z);
    rects[i] = rect;
    depth_keys[i] = bitcast<u32>(pr.p.z);
    radii[i] = pr.radius;
}
