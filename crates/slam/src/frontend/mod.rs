//! The monocular front-end's geometry, where no depth sensor gives it: the two-view bootstrap
//! ([`bootstrap`]: corners followed by Lucas-Kanade, [`lk`], an essential matrix by RANSAC), the
//! initial phase's check of tracked poses against the image motion ([`frame_tracks`]), the
//! epipolar depth search of new keyframes ([`stereo`]) and the window's photometric bundle
//! adjustment ([`photo_ba`]). The session drives the lifecycle (`session::monocular`); mapping
//! calls the depth search and the adjustment.

pub(crate) mod bootstrap;
pub(crate) mod frame_tracks;
pub(crate) mod lk;
pub mod photo_ba;
pub mod stereo;
