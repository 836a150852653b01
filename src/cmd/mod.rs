//! One module per subcommand.
pub mod dof;
pub mod render;
