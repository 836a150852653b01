//! One module per subcommand.
pub mod convert;
pub mod diff;
pub mod dof;
pub mod render;
