//! `rackfocus convert scene.pbrt -o scene.toml`: writes a pbrt-v4 scene in the native
//! format, so the mapping is visible and editable. Meshes (including PLY files) are
//! written inline; an environment map's path is made absolute.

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
    if let Some(env) = &mut imp.file.environment {
        if let Some(m) = &mut env.map {
            let p = base.join(&*m);
            *m = std::fs::canonicalize(&p)
                .unwrap_or(p)
                .to_string_lossy()
                .to_string();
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
