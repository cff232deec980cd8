//! `matany blender-addon`: the Blender add-on as one zip, from the copy compiled into the
//! binary, so that installing it needs no checkout. The zip holds one `matany/` folder, which
//! Blender 3.4–4.1 installs as an add-on (`bl_info`) and 4.2+ as an extension
//! (`blender_manifest.toml`).

use std::io::Write;
use std::path::PathBuf;

use anyhow::{Context, Result};

use crate::common::BadInput;

/// The add-on's files, as they are in `integrations/blender/matany/`.
const FILES: [(&str, &str); 3] = [
    ("matany/__init__.py", include_str!("../../../../integrations/blender/matany/__init__.py")),
    ("matany/core.py", include_str!("../../../../integrations/blender/matany/core.py")),
    ("matany/blender_manifest.toml", include_str!("../../../../integrations/blender/matany/blender_manifest.toml")),
];

#[derive(clap::Args)]
pub struct Args {
    /// Where to write the zip (install it in Blender: Edit → Preferences → Add-ons → Install).
    #[arg(short, long, default_value = "matany-blender.zip")]
    output: PathBuf,
}

/// The zip's bytes.
pub fn zip_bytes() -> Result<Vec<u8>> {
    let mut zip = zip::ZipWriter::new(std::io::Cursor::new(Vec::new()));
    let options = zip::write::SimpleFileOptions::default().compression_method(zip::CompressionMethod::Deflated);
    for (name, text) in FILES {
        zip.start_file(name, options).context("writing the add-on zip")?;
        zip.write_all(text.as_bytes()).context("writing the add-on zip")?;
    }
    Ok(zip.finish().context("writing the add-on zip")?.into_inner())
}

#[allow(clippy::print_stderr)]
pub fn run(args: Args) -> Result<()> {
    if args.output.extension().and_then(|e| e.to_str()).map(str::to_ascii_lowercase).as_deref() != Some("zip") {
        return Err(anyhow::Error::new(BadInput(format!("{}: the add-on is written as a .zip", args.output.display()))));
    }
    let bytes = zip_bytes()?;
    matany_mesh::files::write_atomic(&args.output, &bytes).map_err(crate::common::mesh_error)?;
    eprintln!("wrote {} ({} files); install it in Blender under Edit → Preferences → Add-ons → Install", args.output.display(), FILES.len());
    Ok(())
}
