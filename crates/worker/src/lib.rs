//! # rackfocus-worker
//!
//! The render-farm worker: it will register with a coordinator, pull work units (a tile,
//! a frame and a sample range), trace them with `rackfocus_core::render_region` on a rayon
//! pool kept off the async runtime, and report the exact sums. The cluster issue fills
//! this crate; today it only fixes its place in the workspace.
//!
//! # Layout
//! (empty until the cluster work lands)
