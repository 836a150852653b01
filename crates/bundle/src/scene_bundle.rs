//! Scenes as content-addressed bytes. The submitter loads its scene once with a reader
//! that records every file the loader asks for; the bundle holds those bytes under the
//! paths the scene wrote, so the coordinator and the workers rebuild the same scene (and
//! the same scene hash) without touching the submitter's disk.

use rackfocus_core::Scene;
use rackfocus_proto::v1::{SceneBundle, SceneFile};
use rackfocus_scene::{Format, LoadOptions, Overrides, SceneError};
use std::cell::RefCell;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// Why a bundle did not load.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum LoadError {
    #[error(transparent)]
    Scene(#[from] SceneError),
    #[error("scene bundle: {0}")]
    Malformed(String),
}

fn format_name(f: Format) -> &'static str {
    match f {
        Format::Toml => "toml",
        Format::Pbrt => "pbrt",
    }
}

/// Loading scenes to and from bundles.
pub trait SceneBundleExt: Sized {
    /// Loads the scene at `path` from disk and returns it with the bundle of every file it
    /// read and the import's warnings.
    fn collect(
        path: &Path,
        ov: &Overrides,
        opts: &LoadOptions,
    ) -> Result<(Self, Scene, Vec<String>), SceneError>;
    /// Builds the scene from the bundle's bytes alone.
    fn load(&self, ov: &Overrides) -> Result<(Scene, Vec<String>), LoadError>;
    /// The bundle's canonical encoding (files sorted by path).
    fn encode(&self) -> Vec<u8>;
    /// SHA-256 of [`SceneBundleExt::encode`], in hex: the scene's address in the farm.
    fn hash_hex(&self) -> String;
}

impl SceneBundleExt for SceneBundle {
    fn collect(
        path: &Path,
        ov: &Overrides,
        opts: &LoadOptions,
    ) -> Result<(Self, Scene, Vec<String>), SceneError> {
        let format = opts.format.unwrap_or_else(|| Format::of_path(path));
        let seen: RefCell<BTreeMap<PathBuf, Vec<u8>>> = RefCell::new(BTreeMap::new());
        let read = |p: &Path| -> std::io::Result<Vec<u8>> {
            let b = rackfocus_core::limits::read_file(p)?;
            seen.borrow_mut().insert(p.to_path_buf(), b.clone());
            Ok(b)
        };
        let opts = LoadOptions {
            format: Some(format),
            strict: opts.strict,
        };
        let (scene, warnings) = rackfocus_scene::load_from(path, &opts, ov, &read)?;
        let files = seen
            .into_inner()
            .into_iter()
            .map(|(p, data)| SceneFile {
                path: p.to_string_lossy().into_owned(),
                data,
            })
            .collect();
        let bundle = SceneBundle {
            name: path.to_string_lossy().into_owned(),
            format: format_name(format).into(),
            strict: opts.strict,
            files,
        };
        Ok((bundle, scene, warnings))
    }

    fn load(&self, ov: &Overrides) -> Result<(Scene, Vec<String>), LoadError> {
        let format = match self.format.as_str() {
            "toml" => Format::Toml,
            "pbrt" => Format::Pbrt,
            f => return Err(LoadError::Malformed(format!("unknown format {f:?}"))),
        };
        let files: BTreeMap<&str, &[u8]> = self
            .files
            .iter()
            .map(|f| (f.path.as_str(), f.data.as_slice()))
            .collect();
        let read = |p: &Path| -> std::io::Result<Vec<u8>> {
            let key = p.to_string_lossy();
            files.get(key.as_ref()).map(|b| b.to_vec()).ok_or_else(|| {
                std::io::Error::new(
                    std::io::ErrorKind::NotFound,
                    "not in the scene bundle the submitter sent",
                )
            })
        };
        let opts = LoadOptions {
            format: Some(format),
            strict: self.strict,
        };
        Ok(rackfocus_scene::load_from(
            Path::new(&self.name),
            &opts,
            ov,
            &read,
        )?)
    }

    fn encode(&self) -> Vec<u8> {
        rackfocus_proto::encode_bundle(self)
    }

    fn hash_hex(&self) -> String {
        rackfocus_proto::hash_hex(&self.encode())
    }
}
