// Projection of one Gaussian (EWA splatting, 3DGS rules) shared by the forward projection
// and its backward. Needs `g: Globals` and `params: array<f32>` declared by the including file.

const SH_C1: f32 = 0.4886025;
const SH_C2_0: f32 = 1.0925484;
const SH_C2_1: f32 = -1.0925484;
const SH_C2_2: f32 = 0.31539157;
const SH_C2_3: f32 = -1.0925484;
const SH_C2_4: f32 = 0.5462742;
const SH_C3_0: f32 = -0.5900436;
const SH_C3_1: f32 = 2.8906114;
const SH_C3_2: f32 = -0.4570458;
const SH_C3_3: f32 = 0.37317633;
const SH_C3_4: f32 = -0.4570458;
const SH_C3_5: f32 = 1.4453057;
const SH_C3_6: f32 = -0.5900436;

struct Proj {
    valid: bool,
    uv: vec2<f32>,
    conic: vec3<f32>,
    opacity: f32,
    color_raw: vec3<f32>,
    radius: f32,
    bbox: vec4<i32>,
    p: vec3<f32>,
    clamped: vec2<bool>,
    xr: f32,
    yr: f32,
    t0: vec3<f32>,
    t1: vec3<f32>,
    j: vec4<f32>,          // J00, J02, J11, J12
    sigma: mat3x3<f32>,
    m: mat3x3<f32>,
    r: mat3x3<f32>,
    scale: vec3<f32>,      // masked scales
    q_unit: vec4<f32>,
    q_norm: f32,
    opacity_raw: f32,
    mask_value: f32,
    mask_sigmoid: f32,
    dir_unnorm: vec3<f32>,
}

fn quat_to_mat(q: vec4<f32>) -> mat3x3<f32> {
    let w = q.x; let x = q.y; let y = q.z; let z = q.w;
    return mat3x3<f32>(
        vec3<f32>(1.0 - 2.0 * (y * y + z * z), 2.0 * (x * y + w * z), 2.0 * (x * z - w * y)),
        vec3<f32>(2.0 * (x * y - w * z), 1.0 - 2.0 * (x * x + z * z), 2.0 * (y * z + w * x)),
        vec3<f32>(2.0 * (x * z + w * y), 2.0 * (y * z - w * x), 1.0 - 2.0 * (x * x + y * y)),
    );
}

fn is_finite(x: f32) -> bool {
    // NaN fails both comparisons; infinities fail the bound.
    return abs(x) <= F32_MAX;
}

// The real SH basis value k at unit direction d.
fn sh_value(k: u32, d: vec3<f32>) -> f32 {
    let x = d.x; let y = d.y; let z = d.z;
    let xx = x * x; let yy = y * y; let zz = z * z;
    switch k {
        case 0u: { return SH_C0; }
        case 1u: { return -SH_C1 * y; }
        case 2u: { return SH_C1 * z; }
        case 3u: { return -SH_C1 * x; }
        case 4u: { return SH_C2_0 * x * y; }
        case 5u: { return SH_C2_1 * y * z; }
        case 6u: { return SH_C2_2 * (2.0 * zz - xx - yy); }
        case 7u: { return SH_C2_3 * x * z; }
        case 8u: { return SH_C2_4 * (xx - yy); }
        case 9u: { return SH_C3_0 * y * (3.0 * xx - yy); }
        case 10u: { return SH_C3_1 * x * y * z; }
        case 11u: { return SH_C3_2 * y * (4.0 * zz - xx - yy); }
        case 12u: { return SH_C3_3 * z * (2.0 * zz - 3.0 * xx - 3.0 * yy); }
        case 13u: { return SH_C3_4 * x * (4.0 * zz - xx - yy); }
        case 14u: { return SH_C3_5 * z * (xx - yy); }
        default: { return SH_C3_6 * x * (xx - 3.0 * yy); }
    }
}

// d sh_value(k, d) / d d, treating d as a free vector.
fn sh_grad(k: u32, d: vec3<f32>) -> vec3<f32> {
    let x = d.x; let y = d.y; let z = d.z;
    let xx = x * x; let yy = y * y; let zz = z * z;
    switch k {
        case 0u: { return vec3<f32>(0.0); }
        case 1u: { return vec3<f32>(0.0, -SH_C1, 0.0); }
        case 2u: { return vec3<f32>(0.0, 0.0, SH_C1); }
        case 3u: { return vec3<f32>(-SH_C1, 0.0, 0.0); }
        case 4u: { return vec3<f32>(SH_C2_0 * y, SH_C2_0 * x, 0.0); }
        case 5u: { return vec3<f32>(0.0, SH_C2_1 * z, SH_C2_1 * y); }
        case 6u: { return vec3<f32>(-2.0 * SH_C2_2 * x, -2.0 * SH_C2_2 * y, 4.0 * SH_C2_2 * z); }
        case 7u: { return vec3<f32>(SH_C2_3 * z, 0.0, SH_C2_3 * x); }
        case 8u: { return vec3<f32>(2.0 * SH_C2_4 * x, -2.0 * SH_C2_4 * y, 0.0); }
        case 9u: { return vec3<f32>(SH_C3_0 * 6.0 * x * y, SH_C3_0 * (3.0 * xx - 3.0 * yy), 0.0); }
        case 10u: { return vec3<f32>(SH_C3_1 * y * z, SH_C3_1 * x * z, SH_C3_1 * x * y); }
        case 11u: { return vec3<f32>(SH_C3_2 * -2.0 * x * y, SH_C3_2 * (4.0 * zz - xx - 3.0 * yy), SH_C3_2 * 8.0 * y * z); }
        case 12u: { return vec3<f32>(SH_C3_3 * -6.0 * x * z, SH_C3_3 * -6.0 * y * z, SH_C3_3 * (6.0 * zz - 3.0 * xx - 3.0 * yy)); }
        case 13u: { return vec3<f32>(SH_C3_4 * (4.0 * zz - 3.0 * xx - yy), SH_C3_4 * -2.0 * x * y, SH_C3_4 * 8.0 * x * z); }
        case 14u: { return vec3<f32>(SH_C3_5 * 2.0 * x * z, SH_C3_5 * -2.0 * y * z, SH_C3_5 * (xx - yy)); }
        default: { return vec3<f32>(SH_C3_6 * (3.0 * xx - 3.0 * yy), SH_C3_6 * -6.0 * x * y, 0.0); }
    }
}

fn sh_coeff(i: u32, k: u32) -> vec3<f32> {
    let base = i * param_stride(g.sh_coeffs) + PARAM_HEAD + 3u * k;
    return vec3<f32>(params[base], params[base + 1u], params[base + 2u]);
}

fn project_gaussian(i: u32) -> Proj {
    var pr: Proj;
    pr.valid = false;
    let base = i * param_stride(g.sh_coeffs);
    let at_mean = base + PARAM_MEAN;
    let mean = vec3<f32>(params[at_mean], params[at_mean + 1u], params[at_mean + 2u]);
    let at_scale = base + PARAM_LOG_SCALES;
    let log_scale = vec3<f32>(params[at_scale], params[at_scale + 1u], params[at_scale + 2u]);
    let at_rot = base + PARAM_ROTATION;
    let q_raw = vec4<f32>(params[at_rot], params[at_rot + 1u], params[at_rot + 2u], params[at_rot + 3u]);
    let opacity_logit = params[base + PARAM_OPACITY_LOGIT];
    if !(is_finite(mean.x) && is_finite(mean.y) && is_finite(mean.z) && is_finite(log_scale.x) && is_finite(log_scale.y)
        && is_finite(log_scale.z) && is_finite(opacity_logit)) {
        return pr;
    }
    let q_norm = sqrt(dot(q_raw, q_raw));
    if !(q_norm > 1e-12 && is_finite(q_norm)) {
        return pr;
    }
    var mask_value = 1.0;
    var mask_sigmoid = 1.0;
    if g.has_mask == FLAG_ON {
        mask_sigmoid = sigmoid(params[base + PARAM_MASK_LOGIT]);
        if g.smooth_cutoff == FLAG_ON {
            mask_value = mask_sigmoid;
        } else {
            mask_value = select(0.0, 1.0, mask_sigmoid > g.mask_threshold);
        }
    }
    if !(mask_value > 0.0) {
        return pr;
    }
    let p = vec3<f32>(dot(g.camera_from_world_row0.xyz, mean), dot(g.camera_from_world_row1.xyz, mean), dot(g.camera_from_world_row2.xyz, mean)) + vec3<f32>(g.camera_from_world_row0.w, g.camera_from_world_row1.w, g.camera_from_world_row2.w);
    if !(p.z > g.near_plane) {
        return pr;
    }
    let q_unit = q_raw / q_norm;
    let r = quat_to_mat(q_unit);
    let scale = exp(log_scale) * mask_value;
    let m = mat3x3<f32>(r[0] * scale.x, r[1] * scale.y, r[2] * scale.z);
    let sigma = m * transpose(m);
    let inv_z = 1.0 / p.z;
    let xr_raw = p.x * inv_z;
    let yr_raw = p.y * inv_z;
    let xr = clamp(xr_raw, g.jacobian_limits.x, g.jacobian_limits.y);
    let yr = clamp(yr_raw, g.jacobian_limits.z, g.jacobian_limits.w);
    let fx = g.fx; let fy = g.fy;
    let j = vec4<f32>(fx * inv_z, -fx * xr * inv_z, fy * inv_z, -fy * yr * inv_z);
    let t0 = g.camera_from_world_row0.xyz * j.x + g.camera_from_world_row2.xyz * j.y;
    let t1 = g.camera_from_world_row1.xyz * j.z + g.camera_from_world_row2.xyz * j.w;
    let st0 = sigma * t0;
    let st1 = sigma * t1;
    let a = dot(t0, st0) + LOW_PASS;
    let b = dot(t0, st1);
    let c = dot(t1, st1) + LOW_PASS;
    let det = a * c - b * b;
    if !(det > 0.0 && is_finite(det)) {
        return pr;
    }
    let inv_det = 1.0 / det;
    let mid = 0.5 * (a + c);
    let lambda = mid + sqrt(max(mid * mid - det, 0.1));
    let u = fx * xr_raw + g.cx;
    let v = fy * yr_raw + g.cy;
    // Colour from SH, view direction from the camera centre.
    let coeffs = g.sh_coeffs;
    let dir_unnorm = mean - g.camera_centre;
    var color_raw = vec3<f32>(0.5);
    if coeffs == 1u {
        color_raw += SH_C0 * sh_coeff(i, 0u);
    } else {
        let len = length(dir_unnorm);
        var dir = vec3<f32>(0.0);
        if len > 0.0 {
            dir = dir_unnorm / len;
        }
        for (var k = 0u; k < coeffs; k++) {
            color_raw += sh_value(k, dir) * sh_coeff(i, k);
        }
    }
    if !(is_finite(color_raw.x) && is_finite(color_raw.y) && is_finite(color_raw.z)) {
        return pr;
    }
    let opacity_raw = sigmoid(opacity_logit);
    let opacity = opacity_raw * mask_value;
    let level = 2.0 * log(SUPPORT_INV_ALPHA * opacity);
    var bbox = vec4<i32>(1, 0, 1, 0);
    if level > 0.0 {
        let ex = sqrt(level * a);
        let ey = sqrt(level * c);
        let lim = 1.0e8;
        if abs(u - ex) < lim && abs(u + ex) < lim && abs(v - ey) < lim && abs(v + ey) < lim {
            bbox = vec4<i32>(i32(ceil(u - ex)), i32(floor(u + ex)), i32(ceil(v - ey)), i32(floor(v + ey)));
        }
    }
    if g.smooth_cutoff != FLAG_ON && bbox.x > bbox.y {
        return pr;
    }
    pr.valid = true;
    pr.uv = vec2<f32>(u, v);
    pr.conic = vec3<f32>(c * inv_det, -b * inv_det, a * inv_det);
    pr.opacity = opacity;
    pr.color_raw = color_raw;
    pr.radius = ceil(RADIUS_SIGMAS * sqrt(lambda));
    pr.bbox = bbox;
    pr.p = p;
    pr.clamped = vec2<bool>(xr != xr_raw, yr != yr_raw);
    pr.xr = xr;
    pr.yr = yr;
    pr.t0 = t0;
    pr.t1 = t1;
    pr.j = j;
    pr.sigma = sigma;
    pr.m = m;
    pr.r = r;
    pr.scale = scale;
    pr.q_unit = q_unit;
    pr.q_norm = q_norm;
    pr.opacity_raw = opacity_raw;
    pr.mask_value = mask_value;
    pr.mask_sigmoid = mask_sigmoid;
    pr.dir_unnorm = dir_unnorm;
    return pr;
}

// Tile rectangle [x0, x1) x [y0, y1) of a projection; x0 == x1 when off screen.
fn tile_rect(pr: Proj) -> vec4<u32> {
    if g.smooth_cutoff == FLAG_ON {
        return vec4<u32>(0u, g.tiles_x, 0u, g.tiles_y);
    }
    let w = i32(g.width);
    let h = i32(g.height);
    let xa = max(pr.bbox.x, 0);
    let xb = min(pr.bbox.y, w - 1);
    let ya = max(pr.bbox.z, 0);
    let yb = min(pr.bbox.w, h - 1);
    if xa > xb || ya > yb {
        return vec4<u32>(0u, 0u, 0u, 0u);
    }
    let t = i32(TILE);
    return vec4<u32>(u32(xa / t), u32(xb / t) + 1u, u32(ya / t), u32(yb / t) + 1u);
}
