//! One module per subcommand.
pub mod access;
pub mod animate;
pub mod bench;
pub mod bench_cluster;
pub mod client;
pub mod cluster;
pub mod convert;
pub mod coordinator;
pub mod diff;
pub mod dof;
pub mod image_args;
pub mod render;
pub mod status;
pub mod submit;
pub mod usage;
pub mod worker;
