//! # rackfocus-proto
//!
//! The render-farm protocol shared by the coordinator, the worker and the clients: the
//! gRPC messages and service generated from `proto/rackfocus/v1/farm.proto`, and the exact,
//! size-checked encodings that travel in them.
//!
//! ```
//! use rackfocus_proto::{decode_film, encode_film};
//! use rackfocus_core::film::{Aovs, Film};
//! let film = Film::new(32, 0, 8, 4, Aovs::default());
//! let (sums, aovs) = encode_film(&film);
//! assert_eq!(decode_film(32, 0, 8, 4, Aovs::default(), &sums, &aovs).unwrap(), film);
//! ```
//!
//! # Layout
//! - `v1`: the generated messages, `render_farm_client` and `render_farm_server`.
//! - `sums`: partial sums to and from the `UnitResult` byte fields, with validation.
//! - `access`: tokens and their roles, TLS on the client side, URL rules.
//! - `bundle`: scenes as content-addressed bytes, and the chunking of large payloads.

pub mod access;
mod bundle;
#[doc(hidden)]
pub mod fuzzing;
mod sums;

pub use bundle::{chunks, hash_hex, Assembler, BundleError, SceneBundleExt, CHUNK_BYTES};
pub use sums::{
    decode_film, encode_aovs, encode_film, encode_pixels, unit_digest, SumsError, AOV_BYTES,
    PIXEL_BYTES,
};

/// The generated protocol, package `rackfocus.v1`.
pub mod v1 {
    #![allow(clippy::all, missing_docs)]
    tonic::include_proto!("rackfocus.v1");

    /// The descriptor set the code was generated from (for the contract test).
    pub const FILE_DESCRIPTOR_SET: &[u8] =
        include_bytes!(concat!(env!("OUT_DIR"), "/farm_descriptor.bin"));
}

/// The protocol version a worker states at registration; a coordinator of another
/// version answers FAILED_PRECONDITION.
pub const PROTOCOL_VERSION: u32 = 2;

/// Upper bound of every message, both directions (tonic's decoding limit is set to it).
pub const MAX_MESSAGE_BYTES: usize = 16 << 20;

/// Largest tile edge a job may ask for, so a tile result stays under [`MAX_MESSAGE_BYTES`]
/// with every auxiliary channel kept.
pub const MAX_TILE: u32 = 256;

/// The focus pull an `Overrides` asks for: both ends given, and a known `ease` (empty is
/// smooth). `None` when absent or malformed (the coordinator checks at submit).
pub fn focus_pull(o: &v1::Overrides) -> Option<(f64, f64, rackfocus_core::animation::Interp)> {
    let ease = if o.ease.is_empty() {
        rackfocus_core::animation::Interp::Smooth
    } else {
        rackfocus_core::animation::Interp::parse(&o.ease)?
    };
    Some((o.focus_from?, o.focus_to?, ease))
}

/// The scene overrides a job's `Overrides` carry, as the loader takes them (the coordinator
/// and the workers must read them the same way).
pub fn core_overrides(o: &v1::Overrides) -> rackfocus_scene::Overrides {
    rackfocus_scene::Overrides {
        width: o.width,
        height: o.height,
        spp: o.spp,
        seed: o.seed,
        frames: o.frames,
        focus_pull: focus_pull(o),
        noise_threshold: o.noise_threshold,
        min_spp: o.min_spp,
    }
}

/// Bytes in lowercase hex.
pub fn hex(bytes: &[u8]) -> String {
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}

/// An error and its sources on one line: transport errors say what failed only in their
/// sources ("transport error: tcp connect error: Connection refused").
pub fn error_chain(e: &dyn std::error::Error) -> String {
    let mut s = e.to_string();
    let mut src = e.source();
    while let Some(x) = src {
        s.push_str(": ");
        s.push_str(&x.to_string());
        src = x.source();
    }
    s
}
