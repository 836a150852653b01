//! # rackfocus-bundle
//!
//! Scenes on the render farm's wire, where the protocol meets the scene loader: a scene
//! collected into a bundle of every file it reads and loaded back from the bundle's bytes
//! alone, the scene overrides in their wire form and back, and the fuzz entry points of
//! every reader a peer's bytes reach. `rackfocus-proto` knows the messages and their
//! bytes, `rackfocus-scene` the scene formats; this crate is the one that knows both, so
//! neither depends on the other.
//!
//! # Layout
//! - `scene_bundle`: `SceneBundleExt`, a scene to a bundle and a bundle to a scene.
//! - `fuzzing`: the fuzz targets' entry points (hidden from the docs): the readers a peer's
//!   bytes reach, each to return without panicking, hanging or unbounded allocation.
//! - the overrides' wire form (`overrides_to_wire`, `overrides_from_wire`), here.

#[doc(hidden)]
pub mod fuzzing;
mod scene_bundle;

pub use scene_bundle::{LoadError, SceneBundleExt};

use rackfocus_proto::v1;
use rackfocus_scene::Overrides;

/// The scene overrides a job's wire `Overrides` carry, as the loader takes them (the
/// coordinator and the workers must read them the same way).
pub fn overrides_from_wire(o: &v1::Overrides) -> Overrides {
    Overrides {
        width: o.width,
        height: o.height,
        spp: o.spp,
        seed: o.seed,
        frames: o.frames,
        focus_pull: rackfocus_proto::focus_pull(o),
        noise_threshold: o.noise_threshold,
        min_spp: o.min_spp,
        spectral: o.spectral,
    }
}

/// Scene overrides as the wire carries them (`overrides_from_wire` reads them back the same).
pub fn overrides_to_wire(o: &Overrides) -> v1::Overrides {
    v1::Overrides {
        width: o.width,
        height: o.height,
        spp: o.spp,
        seed: o.seed,
        frames: o.frames,
        focus_from: o.focus_pull.map(|p| p.0),
        focus_to: o.focus_pull.map(|p| p.1),
        ease: o
            .focus_pull
            .map(|p| p.2.name().to_string())
            .unwrap_or_default(),
        noise_threshold: o.noise_threshold,
        min_spp: o.min_spp,
        spectral: o.spectral,
    }
}
