//! # motiongs-slam
//!
//! Will own tracking, the keyframe policies (motion filter, information filter), mapping with
//! the compact mask, the final refinement and the two-thread system, over the backend traits of
//! `motiongs-core`. Not implemented yet (see the issue tracker).
