//! One module per subcommand.
pub mod bench;
pub mod convert;
pub mod diff;
pub mod dof;
pub mod render;
pub mod usage;
