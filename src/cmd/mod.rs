//! One module per subcommand.
pub mod diff;
pub mod dof;
pub mod render;
