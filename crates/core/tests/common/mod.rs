//! Helpers shared by the core's integration tests: scenes from TOML text, and renders.
#![allow(dead_code)] // each test binary uses its own subset

use rackfocus_core::{render, Film, RenderOptions, Scene};
use rackfocus_scene::Overrides;
use rackfocus_scene::{parse_scene, SceneError};
use std::path::Path;

/// A scene from TOML text; files it names are read relative to `dir`.
pub fn parse_with(text: &str, dir: &Path) -> Result<Scene, SceneError> {
    let d = dir.to_path_buf();
    parse_scene(
        Path::new("t.toml"),
        text.as_bytes(),
        &Overrides::default(),
        &move |p| std::fs::read(d.join(p)),
        dir,
    )
}

/// A scene from TOML text that must parse.
pub fn parse(text: &str) -> Scene {
    parse_with(text, Path::new(".")).expect("scene parses")
}

/// The whole frame at the scene's spp on `threads` threads with `tile`-pixel tiles.
pub fn render_with(s: &Scene, threads: usize, tile: u32) -> Film {
    let opts = RenderOptions {
        threads,
        tile,
        frame: 1,
        s0: 0,
        s1: s.settings.spp as u64,
    };
    render(s, &opts, None, None).expect("render").0
}

/// The whole frame on two threads (the bits do not depend on it).
pub fn render_film(s: &Scene) -> Film {
    render_with(s, 2, 16)
}
