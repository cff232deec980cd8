//! Decoding texture images from untrusted files and encoding them as PNG.

use std::io::Cursor;
use std::path::Path;

use image::{DynamicImage, ImageFormat, ImageReader};

use matany_mesh::Limits;
use matany_mesh::{Location, MeshError, Result};

/// A container format recognised by its first bytes that the `image` crate does not decode;
/// naming it gives a far better message than "unknown format".
fn sniff_unsupported(bytes: &[u8]) -> Option<&'static str> {
    const KTX1: &[u8] = b"\xABKTX 11\xBB\r\n\x1A\n";
    if bytes.starts_with(KTX1) {
        Some("KTX")
    } else if bytes.starts_with(b"DDS ") {
        Some("DDS")
    } else if bytes.starts_with(b"sB") {
        Some("Basis Universal")
    } else if bytes.starts_with(b"\x76\x2f\x31\x01") {
        Some("OpenEXR (not a texture format matany reads for materials)")
    } else {
        None
    }
}

/// Decodes an image, refusing anything above `limits.max_texture_pixels` from its header
/// before a single pixel is decoded (so a decompression bomb costs nothing).
///
/// `path` and `location` name where the bytes came from, for messages.
pub fn decode_image(bytes: &[u8], path: &Path, location: &Location, limits: &Limits) -> Result<DynamicImage> {
    // KTX2 (Basis Universal or uncompressed), wherever it is referenced from: a glTF's
    // KHR_texture_basisu, an MTL's map_Kd, an FBX texture.
    if crate::load::ktx2::is_ktx2(bytes) {
        return crate::load::ktx2::decode(bytes, path, location, limits);
    }
    if let Some(what) = sniff_unsupported(bytes) {
        return Err(MeshError::unsupported(path, location.clone(), format!("image format {what}")));
    }
    let reader =
        ImageReader::new(Cursor::new(bytes)).with_guessed_format().map_err(|e| MeshError::invalid(path, location.clone(), format!("unreadable image: {e}")))?;
    let Some(format) = reader.format() else {
        return Err(MeshError::unsupported(path, location.clone(), "image format (not PNG, JPEG, WebP, BMP or TGA)".to_string()));
    };
    if !matches!(format, ImageFormat::Png | ImageFormat::Jpeg | ImageFormat::WebP | ImageFormat::Bmp | ImageFormat::Tga) {
        return Err(MeshError::unsupported(path, location.clone(), format!("image format {format:?}")));
    }
    let (w, h) = reader.into_dimensions().map_err(|e| MeshError::invalid(path, location.clone(), format!("unreadable {format:?} image header: {e}")))?;
    let pixels = w as u64 * h as u64;
    if pixels > limits.max_texture_pixels {
        return Err(MeshError::Limit { path: path.to_path_buf(), what: "texture pixel count", actual: pixels, limit: limits.max_texture_pixels });
    }
    if pixels == 0 {
        return Err(MeshError::invalid(path, location.clone(), "image has zero width or height"));
    }
    // What the decoded texels will hold (4 bytes a pixel for 8-bit layouts, more for deeper
    // ones), against the memory limit's share for decoding.
    let decoded = pixels.saturating_mul(4);
    if decoded > limits.max_decoded_bytes() {
        return Err(MeshError::Limit { path: path.to_path_buf(), what: "decoded texture bytes", actual: decoded, limit: limits.max_decoded_bytes() });
    }
    let mut reader = ImageReader::with_format(Cursor::new(bytes), format);
    let mut image_limits = image::Limits::default();
    image_limits.max_image_width = Some(w);
    image_limits.max_image_height = Some(h);
    // 16 bytes per pixel covers every decoded layout (RGBA f32) plus the decoder's buffers.
    image_limits.max_alloc = Some(pixels.saturating_mul(16).saturating_add(1 << 20));
    reader.limits(image_limits);
    reader.decode().map_err(|e| MeshError::invalid(path, location.clone(), format!("corrupt {format:?} image: {e}")))
}

/// Reads and decodes an image file.
pub fn read_image_file(path: &Path, limits: &Limits) -> Result<DynamicImage> {
    let bytes = crate::load::read_file(path, limits)?;
    decode_image(&bytes, path, &Location::File, limits)
}

#[cfg(test)]
mod tests {
    use super::*;
    use matany_mesh::files::encode_png;

    #[test]
    fn png_round_trip_keeps_texels_and_depth() {
        let mut img = image::RgbaImage::new(7, 5);
        for (x, y, p) in img.enumerate_pixels_mut() {
            *p = image::Rgba([x as u8 * 30, y as u8 * 50, (x * y) as u8, 200]);
        }
        let dynamic = DynamicImage::ImageRgba8(img.clone());
        let bytes = encode_png(&dynamic, Path::new("t.png")).unwrap();
        let back = decode_image(&bytes, Path::new("t.png"), &Location::File, &Limits::default()).unwrap();
        assert_eq!(back.to_rgba8(), img);

        let g16 = DynamicImage::ImageLuma16(image::ImageBuffer::from_fn(3, 3, |x, y| image::Luma([(x * 20000 + y) as u16])));
        let bytes = encode_png(&g16, Path::new("t.png")).unwrap();
        let back = decode_image(&bytes, Path::new("t.png"), &Location::File, &Limits::default()).unwrap();
        assert_eq!(back, g16);
    }

    #[test]
    fn oversized_images_are_refused_before_decoding() {
        // A valid PNG header claiming 100000 × 100000 pixels, with no pixel data at all.
        let img = DynamicImage::ImageLuma8(image::GrayImage::new(4, 4));
        let mut bytes = encode_png(&img, Path::new("t.png")).unwrap();
        // IHDR width and height live at bytes 16..24, its CRC (over type and data) at 29..33.
        bytes[16..20].copy_from_slice(&100_000u32.to_be_bytes());
        bytes[20..24].copy_from_slice(&100_000u32.to_be_bytes());
        let crc = crc32fast::hash(&bytes[12..29]);
        bytes[29..33].copy_from_slice(&crc.to_be_bytes());
        let err = decode_image(&bytes, Path::new("bomb.png"), &Location::File, &Limits::default()).unwrap_err();
        let msg = err.to_string();
        assert!(msg.contains("bomb.png") && msg.contains("above the limit"), "{msg}");
    }

    #[test]
    fn ktx2_is_named() {
        let mut bytes = b"\xABKTX 20\xBB\r\n\x1A\n".to_vec();
        bytes.extend([0u8; 64]);
        let err = decode_image(&bytes, Path::new("a.ktx2"), &Location::File, &Limits::default()).unwrap_err();
        assert!(err.to_string().contains("KTX2"), "{err}");
    }
}
