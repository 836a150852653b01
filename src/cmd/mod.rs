//! The subcommands: one module each (`token` lives in `access`, `bench`'s measurements in
//! `bench_*` beside it, `bench error`'s report in `bench_report`), and what several share: `access` (the security flags: tokens and
//! TLS files), `client` (the farm's client side: reaching a coordinator, uploading,
//! submitting, fetching frames), `image_args` (the image flags render, submit, cluster and
//! animate share), `metrics` (the metrics port), `resources` (CPU time and memory of the
//! process).
pub mod access;
pub mod animate;
pub mod bench;
pub mod bench_animate;
pub mod bench_cluster;
pub mod bench_report;
pub mod bench_soak;
pub mod bench_speed;
pub mod bench_stress;
pub mod client;
pub mod cluster;
pub mod convert;
pub mod coordinator;
pub mod diff;
pub mod dof;
pub mod health;
pub mod image_args;
pub mod metrics;
pub mod render;
pub mod resources;
pub mod status;
pub mod submit;
pub mod worker;
