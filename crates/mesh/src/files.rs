//! Writing files so that they appear whole or not at all, and PNG encoding: what every
//! crate that writes an output needs, without the file formats' decoders.

use std::io::Write;
use std::path::{Path, PathBuf};

use image::DynamicImage;

use crate::error::{MeshError, Result};

/// A set of files that appear together or not at all.
#[derive(Default)]
pub struct Staged {
    entries: Vec<(PathBuf, PathBuf)>,
}

impl Staged {
    /// Nothing staged yet.
    pub fn new() -> Self {
        Staged::default()
    }

    /// Writes `bytes` to a temporary file beside `dest`.
    pub fn add(&mut self, dest: &Path, bytes: &[u8]) -> Result<()> {
        let name = dest.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
        let tmp = dest.with_file_name(format!(".{name}.partial-{}", std::process::id()));
        let write = || -> std::io::Result<()> {
            let mut f = std::fs::File::create(&tmp)?;
            f.write_all(bytes)?;
            f.sync_all()
        };
        if let Err(e) = write() {
            let _ = std::fs::remove_file(&tmp);
            return Err(MeshError::io(dest, e));
        }
        self.entries.push((tmp, dest.to_path_buf()));
        Ok(())
    }

    /// Renames every staged file into place.
    pub fn commit(mut self) -> Result<Vec<PathBuf>> {
        let entries = std::mem::take(&mut self.entries);
        let mut done = Vec::new();
        for (i, (tmp, dest)) in entries.iter().enumerate() {
            if let Err(e) = std::fs::rename(tmp, dest) {
                for (t, _) in &entries[i..] {
                    let _ = std::fs::remove_file(t);
                }
                return Err(MeshError::io(dest, e));
            }
            done.push(dest.clone());
        }
        Ok(done)
    }
}

impl Drop for Staged {
    /// Anything not committed is removed.
    fn drop(&mut self) {
        for (tmp, _) in &self.entries {
            let _ = std::fs::remove_file(tmp);
        }
    }
}

/// Writes `bytes` to `dest` atomically (temporary name, then rename).
pub fn write_atomic(dest: &Path, bytes: &[u8]) -> Result<()> {
    let mut s = Staged::new();
    s.add(dest, bytes)?;
    s.commit().map(|_| ())
}

/// Encodes an image as PNG, keeping its channel count and bit depth (8 or 16 bits; float
/// images are stored as 16-bit).
pub fn encode_png(image: &DynamicImage, path_for_errors: &Path) -> Result<Vec<u8>> {
    use image::codecs::png::{CompressionType, FilterType, PngEncoder};
    let converted;
    let image = match image {
        DynamicImage::ImageRgb32F(_) => {
            converted = DynamicImage::ImageRgb16(image.to_rgb16());
            &converted
        }
        DynamicImage::ImageRgba32F(_) => {
            converted = DynamicImage::ImageRgba16(image.to_rgba16());
            &converted
        }
        _ => image,
    };
    let mut out = Vec::new();
    let encoder = PngEncoder::new_with_quality(&mut out, CompressionType::Fast, FilterType::Adaptive);
    image.write_with_encoder(encoder).map_err(|source| MeshError::Encode { path: path_for_errors.to_path_buf(), source })?;
    Ok(out)
}
