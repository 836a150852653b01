//! Integration tests that run the real `rackfocus` binary, one module per surface.

mod animate;
mod bad_input;
mod bench;
mod cluster;
mod deploy;
mod dof;
mod edges;
mod farm;
mod farm_restart;
mod figures;
mod hair;
mod house;
mod media;
mod motion;
mod netfault;
mod ops;
mod pbrt;
mod render;
mod security;
mod util;
mod web;
