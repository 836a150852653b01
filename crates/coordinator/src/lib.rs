//! # rackfocus-coordinator
//!
//! The render-farm coordinator: it will keep the job queue, split frames into tiles and
//! seeded sample ranges, lease them to workers over gRPC, and merge the exact partial sums
//! that come back (see `rackfocus_core::film`). The cluster issue fills this crate; today
//! it only fixes its place in the workspace.
//!
//! # Layout
//! (empty until the cluster work lands)
