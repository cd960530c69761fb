// Shared declarations of every kernel, after the generated prelude (constants and uniform
// blocks of contract.rs). Layout rules: flat f32 / u32 arrays with fixed strides, no struct
// padding.

fn sigmoid(x: f32) -> f32 {
    return 1.0 / (1.0 + exp(-x));
}

// Parameters of Gaussian i: mean, log-scales, quaternion (w x y z), opacity logit, mask
// logit (PARAM_HEAD floats), then the SH coefficients (coefficient-major, RGB).
fn param_stride(coeffs: u32) -> u32 {
    return PARAM_HEAD + 3u * coeffs;
}
