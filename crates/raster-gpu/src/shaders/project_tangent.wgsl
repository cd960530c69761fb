// Forward mode of the projection for the six twist directions `tau = (rho, theta)`: one
// invocation per Gaussian. Through the camera point (`dp = rho + theta x p`), through `W` in
// the screen covariance (`dW = [theta]x W`) and through the SH view direction (the camera
// centre moves by `-W^T rho`). Row r of d(u, v, A, B, C, r, g, b, depth) / d tau is vec4s
// 2r (components 0..3) and 2r + 1 (4, 5); TANGENT_COLOR_FLAG marks a splat whose colour rows
// are not all zero (view-dependent colour, unclamped).

var<private> rows: array<array<f32, 8>, TANGENT_ROWS>;

@compute @workgroup_size(WORKGROUP)
fn main(@builtin(global_invocation_id) gid: vec3<u32>) {
    let i = gid.x;
    if i >= g.gaussians {
        return;
    }
    for (var r = 0u; r < TANGENT_ROWS; r++) {
        for (var j = 0u; j < 8u; j++) {
            rows[r][j] = 0.0;
        }
    }
    let pr = project_gaussian(i);
    var color_moves = false;
    if pr.valid {
        let p = pr.p;
        let inv_z = 1.0 / p.z;
        let inv_z2 = inv_z * inv_z;
        let fx = g.fx;
        let fy = g.fy;
        let xr_raw = p.x * inv_z;
        let yr_raw = p.y * inv_z;
        let w0 = g.camera_from_world_row0.xyz;
        let w1 = g.camera_from_world_row1.xyz;
        let w2 = g.camera_from_world_row2.xyz;
        let j00 = pr.j.x; let j02 = pr.j.y; let j11 = pr.j.z; let j12 = pr.j.w;
        let st0 = pr.sigma * pr.t0;
        let st1 = pr.sigma * pr.t1;
        let qa = pr.conic.x; let qb = pr.conic.y; let qc = pr.conic.z;
        let coeffs = g.sh_coeffs;
        let dir_len = length(pr.dir_unnorm);
        let view_dependent = coeffs > 1u && dir_len > 0.0;
        var dir = vec3<f32>(0.0);
        if dir_len > 0.0 {
            dir = pr.dir_unnorm / dir_len;
        }
        for (var k = 0u; k < 6u; k++) {
            // tau = e_k: a translation (W fixed) or a rotation about axis k - 3.
            var dp = vec3<f32>(0.0);
            var dw0 = vec3<f32>(0.0);
            var dw1 = vec3<f32>(0.0);
            var dw2 = vec3<f32>(0.0);
            switch k {
                case 0u: { dp = vec3<f32>(1.0, 0.0, 0.0); }
                case 1u: { dp = vec3<f32>(0.0, 1.0, 0.0); }
                case 2u: { dp = vec3<f32>(0.0, 0.0, 1.0); }
                case 3u: { dp = vec3<f32>(0.0, -p.z, p.y); dw1 = -w2; dw2 = w1; }
                case 4u: { dp = vec3<f32>(p.z, 0.0, -p.x); dw0 = w2; dw2 = -w0; }
                default: { dp = vec3<f32>(-p.y, p.x, 0.0); dw0 = -w1; dw1 = w0; }
            }
            let du = fx * (dp.x - xr_raw * dp.z) * inv_z;
            let dv = fy * (dp.y - yr_raw * dp.z) * inv_z;
            let dj00 = -fx * dp.z * inv_z2;
            let dj11 = -fy * dp.z * inv_z2;
            var dj02 = -fx * (dp.x * inv_z2 - 2.0 * p.x * dp.z * inv_z2 * inv_z);
            if pr.clamped.x {
                dj02 = fx * pr.xr * dp.z * inv_z2;
            }
            var dj12 = -fy * (dp.y * inv_z2 - 2.0 * p.y * dp.z * inv_z2 * inv_z);
            if pr.clamped.y {
                dj12 = fy * pr.yr * dp.z * inv_z2;
            }
            let dt0 = w0 * dj00 + dw0 * j00 + w2 * dj02 + dw2 * j02;
            let dt1 = w1 * dj11 + dw1 * j11 + w2 * dj12 + dw2 * j12;
            // cov = T Sigma T^T (+ low-pass): symmetric product rule; conic Q = cov^-1:
            // dQ = -Q dCov Q.
            let da = 2.0 * dot(dt0, st0);
            let db = dot(dt0, st1) + dot(dt1, st0);
            let dc = 2.0 * dot(dt1, st1);
            let p00 = qa * da + qb * db;
            let p01 = qa * db + qb * dc;
            let p10 = qb * da + qc * db;
            let p11 = qb * db + qc * dc;
            rows[TANGENT_MEAN_U][k] = du;
            rows[TANGENT_MEAN_V][k] = dv;
            rows[TANGENT_CONIC_A][k] = -(p00 * qa + p01 * qb);
            rows[TANGENT_CONIC_B][k] = -(p00 * qb + p01 * qc);
            rows[TANGENT_CONIC_C][k] = -(p10 * qb + p11 * qc);
            rows[TANGENT_DEPTH][k] = dp.z;
            if view_dependent && k < 3u {
                // The view direction (mu - c) / |mu - c|, the centre moving by -W^T e_k.
                // W^T e_k: row k of W.
                var d_unnorm = w0;
                if k == 1u {
                    d_unnorm = w1;
                } else if k == 2u {
                    d_unnorm = w2;
                }
                let d_dir = (d_unnorm - dir * dot(dir, d_unnorm)) / dir_len;
                var d = vec3<f32>(0.0);
                for (var b = 0u; b < coeffs; b++) {
                    d += dot(sh_grad(b, dir), d_dir) * sh_coeff(i, b);
                }
                // Clamped at 0: no derivative.
                d = select(d, vec3<f32>(0.0), pr.color_raw < vec3<f32>(0.0));
                rows[TANGENT_COLOR][k] = d.x;
                rows[TANGENT_COLOR + 1u][k] = d.y;
                rows[TANGENT_COLOR + 2u][k] = d.z;
                color_moves = color_moves || any(d != vec3<f32>(0.0));
            }
        }
    }
    rows[0][TANGENT_COLOR_FLAG_SLOT] = select(0.0, 1.0, color_moves);
    let base = i * TANGENT_VECS;
    for (var r = 0u; r < TANGENT_ROWS; r++) {
        tangents[base + 2u * r] = vec4<f32>(rows[r][0], rows[r][1], rows[r][2], rows[r][3]);
        tangents[base + 2u * r + 1u] = vec4<f32>(rows[r][4], rows[r][5], rows[r][6], rows[r][7]);
    }
}
