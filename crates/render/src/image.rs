//! Linear RGBA float images and writing them as 8-bit PNG (sRGB or linear), 16-bit PNG or
//! OpenEXR, atomically.

use std::path::Path;

use crate::error::{RenderError, Result};

/// A linear-light RGBA image, row 0 at the top.
#[derive(Clone, Debug, PartialEq)]
pub struct Image {
    /// Width in pixels.
    pub width: u32,
    /// Height in pixels.
    pub height: u32,
    /// Row-major pixels.
    pub pixels: Vec<[f32; 4]>,
}

/// How to write an image's values.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Encoding {
    /// 8-bit PNG, RGB encoded with the sRGB transfer function (colour images).
    Srgb8,
    /// 8-bit PNG, values stored as they are (data: normals, roughness, positions).
    Linear8,
    /// 16-bit PNG, values stored as they are.
    Linear16,
    /// 32-bit float OpenEXR (unclamped).
    Exr,
}

impl Image {
    /// An image filled with `fill`.
    pub fn new(width: u32, height: u32, fill: [f32; 4]) -> Image {
        Image { width, height, pixels: vec![fill; width as usize * height as usize] }
    }

    /// The pixel at (x, y).
    #[inline]
    pub fn get(&self, x: u32, y: u32) -> [f32; 4] {
        self.pixels[y as usize * self.width as usize + x as usize]
    }

    /// Sets the pixel at (x, y).
    #[inline]
    pub fn set(&mut self, x: u32, y: u32, v: [f32; 4]) {
        let w = self.width as usize;
        self.pixels[y as usize * w + x as usize] = v;
    }

    /// Box-filters by an integer factor (supersampling resolve).
    pub fn downsample(&self, k: u32) -> Image {
        if k <= 1 {
            return self.clone();
        }
        let (w, h) = (self.width / k, self.height / k);
        let mut out = Image::new(w, h, [0.0; 4]);
        let n = (k * k) as f32;
        for y in 0..h {
            for x in 0..w {
                let mut s = [0.0f32; 4];
                for dy in 0..k {
                    for dx in 0..k {
                        let p = self.get(x * k + dx, y * k + dy);
                        for c in 0..4 {
                            s[c] += p[c];
                        }
                    }
                }
                out.set(x, y, s.map(|v| v / n));
            }
        }
        out
    }

    /// Divides colour by alpha where alpha is positive (premultiplied → straight alpha), as
    /// PNG expects.
    pub fn unpremultiply(&mut self) {
        for p in &mut self.pixels {
            if p[3] > 0.0 && p[3] < 1.0 {
                for c in 0..3 {
                    p[c] /= p[3];
                }
            }
        }
    }

    /// The image as 8-bit RGBA, RGB through the sRGB curve when `srgb`.
    pub fn to_rgba8(&self, srgb: bool) -> image::RgbaImage {
        self.to_rgba8_with(srgb, None)
    }

    /// [`Image::to_rgba8`] with every alpha set to `alpha` when given: maps written opaque
    /// without a float copy of the image (at 8192² a copy is 1 GiB).
    pub fn to_rgba8_with(&self, srgb: bool, alpha: Option<f32>) -> image::RgbaImage {
        let q = |v: f32| (v.clamp(0.0, 1.0) * 255.0).round() as u8;
        image::RgbaImage::from_fn(self.width, self.height, |x, y| {
            let p = self.get(x, y);
            let rgb = |c: f32| if srgb { matany_mesh::color::linear_to_srgb(c.clamp(0.0, 1.0)) } else { c };
            image::Rgba([q(rgb(p[0])), q(rgb(p[1])), q(rgb(p[2])), q(alpha.unwrap_or(p[3]))])
        })
    }

    /// Writes the image as an 8-bit PNG with every alpha set to 1 (atomically).
    pub fn save_opaque(&self, path: &Path, srgb: bool) -> Result<()> {
        let dynamic = image::DynamicImage::ImageRgba8(self.to_rgba8_with(srgb, Some(1.0)));
        let bytes = matany_mesh::files::encode_png(&dynamic, path).map_err(|e| RenderError::Encode(e.to_string()))?;
        matany_mesh::files::write_atomic(path, &bytes).map_err(RenderError::Mesh)
    }

    /// Encodes the image in memory.
    pub fn encode(&self, encoding: Encoding) -> Result<Vec<u8>> {
        let dynamic = match encoding {
            Encoding::Srgb8 => image::DynamicImage::ImageRgba8(self.to_rgba8(true)),
            Encoding::Linear8 => image::DynamicImage::ImageRgba8(self.to_rgba8(false)),
            Encoding::Linear16 => image::DynamicImage::ImageRgba16(image::ImageBuffer::from_fn(self.width, self.height, |x, y| {
                image::Rgba(self.get(x, y).map(|v| (v.clamp(0.0, 1.0) * 65535.0).round() as u16))
            })),
            Encoding::Exr => {
                let mut buf = std::io::Cursor::new(Vec::new());
                let img = image::Rgba32FImage::from_fn(self.width, self.height, |x, y| image::Rgba(self.get(x, y)));
                image::DynamicImage::ImageRgba32F(img).write_to(&mut buf, image::ImageFormat::OpenExr).map_err(|e| RenderError::Encode(e.to_string()))?;
                return Ok(buf.into_inner());
            }
        };
        matany_mesh::files::encode_png(&dynamic, Path::new("image.png")).map_err(|e| RenderError::Encode(e.to_string()))
    }

    /// Writes the image to `path` atomically.
    pub fn save(&self, path: &Path, encoding: Encoding) -> Result<()> {
        let bytes = self.encode(encoding)?;
        matany_mesh::files::write_atomic(path, &bytes).map_err(RenderError::Mesh)
    }
}

/// Lays `frames` out in a grid `columns` wide (a contact sheet).
pub fn contact_sheet(frames: &[Image], columns: u32, background: [f32; 4]) -> Image {
    let Some(first) = frames.first() else { return Image::new(1, 1, background) };
    let (fw, fh) = (first.width, first.height);
    let columns = columns.max(1).min(frames.len() as u32);
    let rows = (frames.len() as u32).div_ceil(columns);
    let mut sheet = Image::new(fw * columns, fh * rows, background);
    for (i, f) in frames.iter().enumerate() {
        let (ox, oy) = ((i as u32 % columns) * fw, (i as u32 / columns) * fh);
        for y in 0..fh.min(f.height) {
            for x in 0..fw.min(f.width) {
                sheet.set(ox + x, oy + y, f.get(x, y));
            }
        }
    }
    sheet
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn encodings_round_trip() {
        let mut img = Image::new(4, 3, [0.0; 4]);
        for y in 0..3 {
            for x in 0..4 {
                img.set(x, y, [x as f32 / 3.0, y as f32 / 2.0, 0.25, 1.0]);
            }
        }
        let png16 = image::load_from_memory(&img.encode(Encoding::Linear16).unwrap()).unwrap().to_rgba16();
        assert_eq!(png16.get_pixel(3, 2).0, [65535, 65535, 16384, 65535]);
        let exr = image::load_from_memory(&img.encode(Encoding::Exr).unwrap()).unwrap().to_rgba32f();
        assert_eq!(exr.get_pixel(1, 1).0, img.get(1, 1));
        let srgb = image::load_from_memory(&img.encode(Encoding::Srgb8).unwrap()).unwrap().to_rgba8();
        // Linear 0.25 is sRGB 137.
        assert_eq!(srgb.get_pixel(0, 0)[2], 137);
        assert_eq!(img.downsample(2).get(0, 0), [1.0 / 6.0, 0.25, 0.25, 1.0]);
    }
}
