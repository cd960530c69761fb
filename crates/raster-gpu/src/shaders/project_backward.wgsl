// Backward of the projection: one invocation per Gaussian. Sums the screen-space gradients of
// its entries (in emission order, deterministic), then back-propagates to every parameter and
// to its pose-twist contribution (translation first), reduced afterwards by twist_reduce.
// SGRAD / 2 vec2 per entry (raster_backward). The bindings are generated (contract.rs,
// `ProjectBackwardBuffers`).

fn outer(a: vec3<f32>, b: vec3<f32>) -> mat3x3<f32> {
    return mat3x3<f32>(a * b.x, a * b.y, a * b.z);
}

// Backward of quat_to_mat composed with normalisation; e(i, j) = dL/dR_ij = gm[j][i].
fn quat_backward(q: vec4<f32>, norm: f32, gm: mat3x3<f32>) -> vec4<f32> {
    let w = q.x; let x = q.y; let y = q.z; let z = q.w;
    let dw = 2.0 * (-z * gm[1][0] + y * gm[2][0] + z * gm[0][1] - x * gm[2][1] - y * gm[0][2] + x * gm[1][2]);
    let dx = 2.0 * (y * gm[1][0] + z * gm[2][0] + y * gm[0][1] - 2.0 * x * gm[1][1] - w * gm[2][1] + z * gm[0][2] + w * gm[1][2]
        - 2.0 * x * gm[2][2]);
    let dy = 2.0 * (-2.0 * y * gm[0][0] + x * gm[1][0] + w * gm[2][0] + x * gm[0][1] + z * gm[2][1] - w * gm[0][2] + z * gm[1][2]
        - 2.0 * y * gm[2][2]);
    let dz = 2.0 * (-2.0 * z * gm[0][0] - w * gm[1][0] + x * gm[2][0] + w * gm[0][1] - 2.0 * z * gm[1][1] + y * gm[2][1]
        + x * gm[0][2] + y * gm[1][2]);
    let dq = vec4<f32>(dw, dx, dy, dz);
    return (dq - q * dot(q, dq)) / norm;
}

@compute @workgroup_size(WORKGROUP)
fn main(@builtin(global_invocation_id) gid: vec3<u32>) {
    let i = gid.x;
    if i >= g.gaussians {
        return;
    }
    let coeffs = g.sh_coeffs;
    let gs = param_stride(coeffs);
    // Pose only: the twist, no parameter gradient is written (the host reads none back).
    let want_params = g.pose_only != FLAG_ON;
    // An unprojected Gaussian's gradients stay the zeros the host cleared the buffers to (a
    // projected one writes every value below).
    if splats[i * SPLAT + SPLAT_VALID] != 1.0 {
        return;
    }
    let pr = project_gaussian(i);
    if !pr.valid {
        return;
    }
    // Screen-space gradient summed over the Gaussian's entries.
    var sg: array<f32, SGRAD>;
    for (var j = 0u; j < SGRAD; j++) {
        sg[j] = 0.0;
    }
    let first = offsets[rank[i]];
    for (var e = first; e < first + counts[i]; e++) {
        for (var j = 0u; j < SGRAD / 2u; j++) {
            let v = entry_grads[e * (SGRAD / 2u) + j];
            sg[2u * j] += v.x;
            sg[2u * j + 1u] += v.y;
        }
    }
    let p = pr.p;
    let inv_z = 1.0 / p.z;
    // Colour -> SH and view direction (no gradient where the colour was clamped at 0).
    let dir_len = length(pr.dir_unnorm);
    var dir = vec3<f32>(0.0);
    if dir_len > 0.0 {
        dir = pr.dir_unnorm / dir_len;
    }
    let dcol = select(vec3<f32>(sg[SGRAD_COLOR], sg[SGRAD_COLOR + 1u], sg[SGRAD_COLOR + 2u]), vec3<f32>(0.0), pr.color_raw < vec3<f32>(0.0));
    var d_dir = vec3<f32>(0.0);
    for (var k = 0u; k < coeffs; k++) {
        if want_params {
            let y = sh_value(k, dir);
            let o = i * gs + PARAM_HEAD + 3u * k;
            grads[o] = y * dcol.x;
            grads[o + 1u] = y * dcol.y;
            grads[o + 2u] = y * dcol.z;
        }
        d_dir += sh_grad(k, dir) * dot(sh_coeff(i, k), dcol);
    }
    var d_mean_world = vec3<f32>(0.0);
    var d_centre = vec3<f32>(0.0);
    if coeffs > 1u && dir_len > 0.0 {
        let d_unnorm = (d_dir - dir * dot(dir, d_dir)) / dir_len;
        d_mean_world += d_unnorm;
        d_centre -= d_unnorm;
    }
    // Conic -> screen covariance.
    let qa = pr.conic.x; let qb = pr.conic.y; let qc = pr.conic.z;
    let ga = sg[SGRAD_CONIC]; let gb = 0.5 * sg[SGRAD_CONIC + 1u]; let gc = sg[SGRAD_CONIC + 2u];
    let p00 = qa * ga + qb * gb;
    let p01 = qa * gb + qb * gc;
    let p10 = qb * ga + qc * gb;
    let p11 = qb * gb + qc * gc;
    let dcov00 = -(p00 * qa + p01 * qb);
    let dcov01 = -(p00 * qb + p01 * qc);
    let dcov11 = -(p10 * qb + p11 * qc);
    let t0 = pr.t0; let t1 = pr.t1;
    let st0 = pr.sigma * t0;
    let st1 = pr.sigma * t1;
    let dt0 = (st0 * dcov00 + st1 * dcov01) * 2.0;
    let dt1 = (st0 * dcov01 + st1 * dcov11) * 2.0;
    let d_sigma = outer(t0, t0) * dcov00 + (outer(t0, t1) + outer(t1, t0)) * dcov01 + outer(t1, t1) * dcov11;
    let w0 = g.camera_from_world_row0.xyz; let w1 = g.camera_from_world_row1.xyz; let w2 = g.camera_from_world_row2.xyz;
    let dj00 = dot(dt0, w0);
    let dj02 = dot(dt0, w2);
    let dj11 = dot(dt1, w1);
    let dj12 = dot(dt1, w2);
    let j00 = pr.j.x; let j02 = pr.j.y; let j11 = pr.j.z; let j12 = pr.j.w;
    let dw0 = dt0 * j00;
    let dw1 = dt1 * j11;
    let dw2 = dt0 * j02 + dt1 * j12;
    // M = dW W^T, M_rc = dw_r . w_c; dtheta = (M21 - M12, M02 - M20, M10 - M01).
    var d_theta = vec3<f32>(dot(dw2, w1) - dot(dw1, w2), dot(dw0, w2) - dot(dw2, w0), dot(dw1, w0) - dot(dw0, w1));
    let fx = g.fx; let fy = g.fy;
    var dp = vec3<f32>(0.0);
    dp.z += dj00 * (-fx * inv_z * inv_z) + dj11 * (-fy * inv_z * inv_z);
    if pr.clamped.x {
        dp.z += dj02 * (fx * pr.xr * inv_z * inv_z);
    } else {
        dp.x += dj02 * (-fx * inv_z * inv_z);
        dp.z += dj02 * (2.0 * fx * p.x * inv_z * inv_z * inv_z);
    }
    if pr.clamped.y {
        dp.z += dj12 * (fy * pr.yr * inv_z * inv_z);
    } else {
        dp.y += dj12 * (-fy * inv_z * inv_z);
        dp.z += dj12 * (2.0 * fy * p.y * inv_z * inv_z * inv_z);
    }
    let du = sg[SGRAD_UV]; let dv = sg[SGRAD_UV + 1u];
    dp.x += du * fx * inv_z;
    dp.y += dv * fy * inv_z;
    dp.z += -(du * fx * p.x + dv * fy * p.y) * inv_z * inv_z;
    dp.z += sg[SGRAD_DEPTH];
    d_mean_world += dp.x * w0 + dp.y * w1 + dp.z * w2;
    let d_rho = dp - vec3<f32>(dot(w0, d_centre), dot(w1, d_centre), dot(w2, d_centre));
    d_theta += cross(p, dp);
    // Sigma = M M^T, M = R S.
    twists[i * TWIST] = d_rho.x;
    twists[i * TWIST + 1u] = d_rho.y;
    twists[i * TWIST + 2u] = d_rho.z;
    twists[i * TWIST + 3u] = d_theta.x;
    twists[i * TWIST + 4u] = d_theta.y;
    twists[i * TWIST + 5u] = d_theta.z;
    if !want_params {
        return;
    }
    let dm = d_sigma * pr.m * 2.0;
    let sc = pr.scale;
    let d_scale_masked = vec3<f32>(dot(dm[0], pr.r[0]), dot(dm[1], pr.r[1]), dot(dm[2], pr.r[2]));
    let dr = mat3x3<f32>(dm[0] * sc.x, dm[1] * sc.y, dm[2] * sc.z);
    let drot = quat_backward(pr.q_unit, pr.q_norm, dr);
    let dlog = d_scale_masked * sc;
    let d_opacity_raw = sg[SGRAD_OPACITY] * pr.mask_value;
    let d_logit = d_opacity_raw * pr.opacity_raw * (1.0 - pr.opacity_raw);
    var d_mask = 0.0;
    if g.has_mask == FLAG_ON {
        let dmv = sg[SGRAD_OPACITY] * pr.opacity_raw + dot(d_scale_masked, sc) / pr.mask_value;
        d_mask = dmv * pr.mask_sigmoid * (1.0 - pr.mask_sigmoid);
    }
    let o = i * gs;
    let g_mean = o + PARAM_MEAN;
    grads[g_mean] = d_mean_world.x;
    grads[g_mean + 1u] = d_mean_world.y;
    grads[g_mean + 2u] = d_mean_world.z;
    let g_scale = o + PARAM_LOG_SCALES;
    grads[g_scale] = dlog.x;
    grads[g_scale + 1u] = dlog.y;
    grads[g_scale + 2u] = dlog.z;
    let g_rot = o + PARAM_ROTATION;
    grads[g_rot] = drot.x;
    grads[g_rot + 1u] = drot.y;
    grads[g_rot + 2u] = drot.z;
    grads[g_rot + 3u] = drot.w;
    grads[o + PARAM_OPACITY_LOGIT] = d_logit;
    grads[o + PARAM_MASK_LOGIT] = d_mask;
}
