//! `rackfocus convert scene.pbrt -o scene.toml`: writes a pbrt-v4 scene in the native
//! format, so the mapping is visible and editable. Meshes (including PLY files) are
//! written inline; the paths of images (textures, an environment map) are rewritten
//! relative to the folder of the TOML written, so it renders from wherever it is put.

use anyhow::{bail, Context, Result};
use rackfocus_core::output::write_atomic;
use std::path::{Path, PathBuf};

#[derive(clap::Args)]
pub struct ConvertArgs {
    /// A pbrt-v4 scene.
    scene: PathBuf,
    /// The TOML file to write.
    #[arg(short, long, value_name = "FILE.toml")]
    output: PathBuf,
    /// Treat every warning as an error.
    #[arg(long)]
    strict: bool,
}

pub fn run(a: ConvertArgs) -> Result<()> {
    if a.output.extension().and_then(|e| e.to_str()) != Some("toml") {
        bail!("-o {}: the file name must end in .toml", a.output.display());
    }
    let base = a.scene.parent().unwrap_or(Path::new(".")).to_path_buf();
    let mut imp = rackfocus_scene::pbrt::import_file(&a.scene, a.strict)?;
    for w in &imp.warnings {
        eprintln!("{w}");
    }
    let out_dir = match a.output.parent() {
        Some(d) if !d.as_os_str().is_empty() => d.to_path_buf(),
        _ => PathBuf::from("."),
    };
    let out_dir = std::fs::canonicalize(&out_dir)
        .with_context(|| format!("-o {}: its folder", a.output.display()))?;
    let rebase = |p: &mut String| *p = relative_path(&base.join(&*p), &out_dir);
    if let Some(m) = imp.file.environment.as_mut().and_then(|e| e.map.as_mut()) {
        rebase(m);
    }
    for t in imp.file.textures.values_mut() {
        if let rackfocus_scene::format::TextureDesc::Image { file, .. } = t {
            rebase(file);
        }
    }
    // The output file name is the Film's, relative to where the TOML is written.
    let text = toml::to_string(&imp.file).context("serialising the scene")?;
    let header = format!(
        "# Converted from {} by rackfocus {} (`rackfocus convert`).\n\n",
        a.scene.display(),
        env!("CARGO_PKG_VERSION")
    );
    write_atomic(&a.output, |tmp| {
        std::fs::write(tmp, format!("{header}{text}")).map_err(|e| e.to_string())
    })?;
    eprintln!("wrote {}", a.output.display());
    Ok(())
}

/// `target` as a path relative to the folder `from` (canonical), through `..` where it
/// must; absolute when it cannot be resolved (a file that is missing) or shares no root.
fn relative_path(target: &Path, from: &Path) -> String {
    let Ok(t) = std::fs::canonicalize(target) else {
        return std::path::absolute(target)
            .unwrap_or_else(|_| target.to_path_buf())
            .to_string_lossy()
            .to_string();
    };
    let (tc, fc): (Vec<_>, Vec<_>) = (t.components().collect(), from.components().collect());
    let common = tc.iter().zip(&fc).take_while(|(a, b)| a == b).count();
    if common == 0 {
        return t.to_string_lossy().to_string();
    }
    let mut rel = PathBuf::new();
    for _ in common..fc.len() {
        rel.push("..");
    }
    for c in &tc[common..] {
        rel.push(c);
    }
    // Written with forward slashes: TOML strings, read on any system.
    rel.to_string_lossy().replace('\\', "/")
}
