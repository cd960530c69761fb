// Forward projection: one invocation per Gaussian. Writes the splat, its tile rectangle and
// tile count, and the depth sort key (culled Gaussians: key 0xffffffff, count 0).
@group(0) @binding(0) var<uniform> g: Globals;
@group(0) @binding(1) var<storage, read> params: array<f32>;
@group(0) @binding(2) var<storage, read_write> splats: array<f32>;
@group(0) @binding(3) var<storage, read_write> counts: array<u32>;
@group(0) @binding(4) var<storage, read_write> rects: array<vec4<u32>>;
@group(0) @binding(5) var<storage, read_write> depth_keys: array<u32>;
@group(0) @binding(6) var<storage, read_write> depth_vals: array<u32>;
@group(0) @binding(7) var<storage, read_write> radii: array<f32>;

@compute @workgroup_size(WORKGROUP)
fn main(@builtin(global_invocation_id) gid: vec3<u32>) {
    let i = gid.x;
    if i >= g.gaussians {
        return;
    }
    let pr = project_gaussian(i);
    let rect = tile_rect(pr);
    let on_screen = pr.valid && pr.opacity > 0.0 && rect.x < rect.y && rect.z < rect.w;
    let s = i * SPLAT;
    depth_vals[i] = i;
    if !on_screen {
        for (var k = 0u; k < SPLAT; k++) {
            splats[s + k] = 0.0;
        }
        counts[i] = 0u;
        rects[i] = vec4<u32>(0u);
        depth_keys[i] = 0xffffffffu;
        radii[i] = 0.0;
        return;
    }
    splats[s] = pr.uv.x;
    splats[s + 1u] = pr.uv.y;
    splats[s + 2u] = pr.conic.x;
    splats[s + 3u] = pr.conic.y;
    splats[s + 4u] = pr.conic.z;
    splats[s + 5u] = pr.opacity;
    let color = max(pr.color_raw, vec3<f32>(0.0));
    splats[s + 6u] = color.x;
    splats[s + 7u] = color.y;
    splats[s + 8u] = color.z;
    splats[s + 9u] = pr.p.z;
    splats[s + SPLAT_RADIUS] = pr.radius;
    splats[s + SPLAT_VALID] = 1.0;
    splats[s + SPLAT_BOX] = bitcast<f32>(pr.bbox.x);
    splats[s + SPLAT_BOX + 1u] = bitcast<f32>(pr.bbox.y);
    splats[s + SPLAT_BOX + 2u] = bitcast<f32>(pr.bbox.z);
    splats[s + SPLAT_BOX + 3u] = bitcast<f32>(pr.bbox.w);
    counts[i] = (rect.y - rect.x) * (rect.w - rect.z);
    rects[i] = rect;
    depth_keys[i] = bitcast<u32>(pr.p.z);
    radii[i] = pr.radius;
}
