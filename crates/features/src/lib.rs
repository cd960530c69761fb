//! # motiongs-features
//!
//! Will own the feature-network trait and its implementations (a weight-free default and the
//! DROID-style encoders loaded from safetensors), the correlation pyramid and the motion filter
//! that picks motion keyframes. Not implemented yet (see the issue tracker).
