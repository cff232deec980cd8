//! KTX2 texture images (KHR_texture_basisu): Basis Universal ETC1S (BasisLZ) and UASTC,
//! plain or Zstandard-supercompressed, transcoded to 8-bit RGBA; and KTX2 holding
//! uncompressed 8-bit formats (R, RG, RGB, BGR, RGBA, BGRA; UNORM or SRGB), plain or
//! Zstandard-supercompressed.
//!
//! The container is read by the `ktx2` crate, Basis payloads are transcoded by `basisu` (a
//! pure-Rust port of Binomial's transcoder) and Zstandard by `ruzstd`. Only the base level
//! is decoded: matany wants the full-resolution texels. They are stored as they are encoded,
//! as PNG texels are: whether they mean sRGB or linear values is the glTF slot's business
//! (base colour and emissive sRGB, the others linear), exactly as for PNG and JPEG.
//!
//! Every size is checked before the decoders allocate: the base level's pixel count against
//! [`Limits::max_texture_pixels`], and each level's declared (decompressed) byte length
//! against what its dimensions allow, so a few bytes of header cannot ask for gigabytes.

use std::path::Path;

use image::{DynamicImage, RgbImage, RgbaImage};
use ktx2::{ColorModel, Format, SupercompressionScheme};

use matany_mesh::Limits;
use matany_mesh::{Location, MeshError, Result};

/// The KTX 2.0 file identifier.
const MAGIC: &[u8; 12] = b"\xABKTX 20\xBB\r\n\x1A\n";

/// Whether `bytes` start like a KTX2 file.
pub(crate) fn is_ktx2(bytes: &[u8]) -> bool {
    bytes.starts_with(MAGIC)
}

/// What a failed decode was.
enum Failure {
    Unsupported(String),
    Corrupt(String),
    TooManyPixels(u64),
}

/// Decodes a KTX2 image's base level. `path` and `location` name where the bytes came from.
pub(crate) fn decode(bytes: &[u8], path: &Path, location: &Location, limits: &Limits) -> Result<DynamicImage> {
    // The decoders check as they go; a panic on a malformed file is that file's fault.
    let result = std::panic::catch_unwind(|| decode_inner(bytes, limits.max_texture_pixels))
        .unwrap_or_else(|_| Err(Failure::Corrupt("the decoder stopped on an inconsistency".into())));
    result.map_err(|f| match f {
        Failure::Unsupported(what) => MeshError::unsupported(path, location.clone(), format!("{what}; convert it to PNG first (e.g. with `ktx extract`)")),
        Failure::Corrupt(m) => MeshError::invalid(path, location.clone(), format!("corrupt KTX2 image: {m}")),
        Failure::TooManyPixels(actual) => MeshError::Limit { path: path.to_path_buf(), what: "texture pixel count", actual, limit: limits.max_texture_pixels },
    })
}

/// Bytes per texel of the uncompressed formats decoded, and whether they are stored BGR.
fn plain_layout(format: Format) -> Option<(usize, bool)> {
    Some(match format {
        Format::R8_UNORM | Format::R8_SRGB => (1, false),
        Format::R8G8_UNORM | Format::R8G8_SRGB => (2, false),
        Format::R8G8B8_UNORM | Format::R8G8B8_SRGB => (3, false),
        Format::B8G8R8_UNORM | Format::B8G8R8_SRGB => (3, true),
        Format::R8G8B8A8_UNORM | Format::R8G8B8A8_SRGB => (4, false),
        Format::B8G8R8A8_UNORM | Format::B8G8R8A8_SRGB => (4, true),
        _ => return None,
    })
}

fn decode_inner(bytes: &[u8], max_pixels: u64) -> std::result::Result<DynamicImage, Failure> {
    let reader = ktx2::Reader::new(bytes).map_err(|e| Failure::Corrupt(format!("{e}")))?;
    let header = reader.header();
    if header.pixel_depth > 0 {
        return Err(Failure::Unsupported("KTX2 3D texture (a glTF texture is one 2D image)".into()));
    }
    if header.face_count != 1 {
        return Err(Failure::Unsupported(format!("KTX2 cubemap ({} faces; a glTF texture is one 2D image)", header.face_count)));
    }
    if header.layer_count > 1 {
        return Err(Failure::Unsupported(format!("KTX2 texture array ({} layers; a glTF texture is one 2D image)", header.layer_count)));
    }
    if header.pixel_height == 0 {
        return Err(Failure::Unsupported("KTX2 1D texture (a glTF texture is one 2D image)".into()));
    }
    let (w, h) = (header.pixel_width, header.pixel_height);
    let pixels = u64::from(w) * u64::from(h);
    if pixels > max_pixels {
        return Err(Failure::TooManyPixels(pixels));
    }
    let levels: Vec<ktx2::Level<'_>> = reader.levels().collect();
    let Some(base) = levels.first() else { return Err(Failure::Corrupt("no image levels".into())) };
    let level_dims = |i: usize| {
        let s = |x: u32| u64::from((x >> i.min(31)).max(1));
        (s(w), s(h))
    };
    match header.format {
        None => {
            // Basis Universal. Its 4×4 blocks take at most 16 bytes each; a level that
            // claims to decompress to more is corrupt (and would be allocated as claimed).
            let scheme = header.supercompression_scheme;
            if !matches!(scheme, None | Some(SupercompressionScheme::BasisLZ) | Some(SupercompressionScheme::Zstandard)) {
                return Err(Failure::Unsupported(format!("KTX2 supercompression {scheme:?} for a Basis Universal texture")));
            }
            let model = reader.basic_dfd().and_then(|d| d.color_model);
            for (i, level) in levels.iter().enumerate() {
                let (lw, lh) = level_dims(i);
                let bound = lw.div_ceil(4) * lh.div_ceil(4) * 16;
                let declared = level.uncompressed_byte_length;
                let ok = match (model, scheme) {
                    // UASTC: exactly one 16-byte block per 4×4 texels.
                    (Some(ColorModel::UASTC), None) => declared == bound && level.data.len() as u64 == bound,
                    (Some(ColorModel::UASTC), _) => declared == bound,
                    _ => declared <= bound,
                };
                if !ok {
                    return Err(Failure::Corrupt(format!(
                        "level {i} ({lw}×{lh}) declares {declared} bytes ({} stored) where its blocks take {bound}",
                        level.data.len()
                    )));
                }
            }
            transcode(bytes, w, h)
        }
        Some(format) => {
            let Some((bpp, bgr)) = plain_layout(format) else {
                return Err(Failure::Unsupported(format!(
                    "KTX2 texture format {format:?} (matany decodes Basis Universal ETC1S and UASTC, and uncompressed 8-bit formats)"
                )));
            };
            let want = pixels * bpp as u64;
            let data: std::borrow::Cow<'_, [u8]> = match header.supercompression_scheme {
                None if base.data.len() as u64 >= want => std::borrow::Cow::Borrowed(&base.data[..want as usize]),
                None => return Err(Failure::Corrupt(format!("base level has {} bytes where {w}×{h} {format:?} takes {want}", base.data.len()))),
                Some(SupercompressionScheme::Zstandard) if base.uncompressed_byte_length == want => std::borrow::Cow::Owned(zstd(base.data, want as usize)?),
                Some(SupercompressionScheme::Zstandard) => {
                    return Err(Failure::Corrupt(format!(
                        "base level decompresses to {} bytes where {w}×{h} {format:?} takes {want}",
                        base.uncompressed_byte_length
                    )));
                }
                Some(other) => return Err(Failure::Unsupported(format!("KTX2 supercompression {other:?}"))),
            };
            Ok(plain_image(&data, w, h, bpp, bgr))
        }
    }
}

/// Inflates a Zstandard level to exactly `want` bytes.
fn zstd(compressed: &[u8], want: usize) -> std::result::Result<Vec<u8>, Failure> {
    use std::io::Read;
    let corrupt = |e: &dyn std::fmt::Display| Failure::Corrupt(format!("Zstandard data: {e}"));
    let mut decoder = ruzstd::StreamingDecoder::new(compressed).map_err(|e| corrupt(&e))?;
    let mut out = vec![0u8; want];
    decoder.read_exact(&mut out).map_err(|e| corrupt(&e))?;
    Ok(out)
}

/// An uncompressed level as an RGB or RGBA image; one- and two-channel formats fill the
/// missing channels with 0, as a GPU samples them.
fn plain_image(data: &[u8], w: u32, h: u32, bpp: usize, bgr: bool) -> DynamicImage {
    let texel = |i: usize| &data[i * bpp..(i + 1) * bpp];
    let rgb = |t: &[u8]| -> [u8; 3] {
        match (t.len(), bgr) {
            (1, _) => [t[0], 0, 0],
            (2, _) => [t[0], t[1], 0],
            (_, false) => [t[0], t[1], t[2]],
            (_, true) => [t[2], t[1], t[0]],
        }
    };
    if bpp == 4 {
        let mut out = RgbaImage::new(w, h);
        for (i, p) in out.pixels_mut().enumerate() {
            let t = texel(i);
            let [r, g, b] = rgb(t);
            *p = image::Rgba([r, g, b, t[3]]);
        }
        DynamicImage::ImageRgba8(out)
    } else {
        let mut out = RgbImage::new(w, h);
        for (i, p) in out.pixels_mut().enumerate() {
            *p = image::Rgb(rgb(texel(i)));
        }
        DynamicImage::ImageRgb8(out)
    }
}

/// Transcodes a Basis Universal base level to RGBA8 (RGB8 when it has no alpha).
fn transcode(bytes: &[u8], w: u32, h: u32) -> std::result::Result<DynamicImage, Failure> {
    use basisu::{DecodeFlags, Error, TargetFormat, Transcoder};
    let describe = |e: Error| match e {
        Error::Unsupported { source, .. } => Failure::Unsupported(format!("Basis Universal {source:?} texture (matany decodes ETC1S and UASTC LDR)")),
        Error::UnsupportedFeature(what) => Failure::Unsupported(format!("Basis Universal feature ({what})")),
        Error::VideoRequiresState => Failure::Unsupported("Basis Universal video texture".into()),
        e => Failure::Corrupt(format!("{e:?}")),
    };
    let transcoder = Transcoder::new(bytes).map_err(describe)?;
    if transcoder.base_dimensions() != (w, h) {
        return Err(Failure::Corrupt(format!("the Basis payload is {:?}, the KTX2 header says {w}×{h}", transcoder.base_dimensions())));
    }
    // RGBA32 is implemented for every codec the transcoder opened, so its "not implemented"
    // here is the transcoder giving up on the data: corrupt, not unsupported.
    let rgba = transcoder.transcode(0, TargetFormat::Rgba32, DecodeFlags::NONE).map_err(|e| match e {
        Error::UnsupportedFeature(_) => Failure::Corrupt("the Basis Universal data does not decode (corrupt or truncated)".into()),
        e => describe(e),
    })?;
    let image = RgbaImage::from_raw(w, h, rgba).ok_or_else(|| Failure::Corrupt("the transcoder returned too few texels".into()))?;
    Ok(if transcoder.has_alpha() { DynamicImage::ImageRgba8(image) } else { DynamicImage::ImageRgb8(DynamicImage::ImageRgba8(image).to_rgb8()) })
}
