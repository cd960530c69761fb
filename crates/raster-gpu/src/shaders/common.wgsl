// Shared declarations of every kernel (prepended to each entry-point file by the host and by
// the naga test). Layout rules: flat f32 / u32 arrays with fixed strides, no struct padding.

// View, camera and rules of the current render (one uniform for all kernels).
struct Globals {
    w0: vec4<f32>,      // row 0 of W (camera_from_world rotation); w: translation x
    w1: vec4<f32>,      // row 1; w: translation y
    w2: vec4<f32>,      // row 2; w: translation z
    centre: vec4<f32>,  // camera centre in the world; w: near plane
    intr: vec4<f32>,    // fx, fy, cx, cy
    lims: vec4<f32>,    // limits of x/z and y/z used in the Jacobian: x_lo, x_hi, y_lo, y_hi
    rules: vec4<f32>,   // alpha_max, alpha_min, t_min, visibility transmittance
    bg: vec4<f32>,      // background rgb; w: mask threshold
    dims: vec4<u32>,    // width, height, tiles_x, tiles_y
    info: vec4<u32>,    // gaussians, sh coefficients, has mask (0/1), smooth cutoff (0/1)
}

// Per-dispatch scalars (a dynamic-offset uniform slot).
struct Params {
    a: u32,
    b: u32,
    c: u32,
    d: u32,
}

const TILE: u32 = 16u;
const TILE_PIXELS: u32 = 256u;
// Floats per projected splat: u, v, conic A B C, opacity, r g b, depth, radius, valid,
// bbox x_min x_max y_min y_max (i32 bit patterns).
const SPLAT: u32 = 16u;
// Screen-space gradient of a splat: du dv, dA dB dC, d opacity, d rgb, d depth.
const SGRAD: u32 = 10u;
const SH_C0: f32 = 0.28209479177387814;

fn sigmoid(x: f32) -> f32 {
    return 1.0 / (1.0 + exp(-x));
}

// Parameters of Gaussian i: mean, log-scales, quaternion (w x y z), opacity logit, mask
// logit, then the SH coefficients (coefficient-major, RGB).
fn param_stride(coeffs: u32) -> u32 {
    return 12u + 3u * coeffs;
}
