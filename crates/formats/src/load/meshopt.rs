//! EXT_meshopt_compression: buffer views whose bytes are stored compressed by meshoptimizer
//! in another buffer. Each is decoded into the view's place in its (fallback) buffer, so the
//! accessors read them as if they had never been compressed. Decoding is the meshoptimizer
//! library's own (the `meshopt` crate), which is written to be safe on untrusted input.

use matany_mesh::{Location, MeshError, Result};

/// One compressed view's description.
struct Compressed {
    buffer: usize,
    offset: usize,
    length: usize,
    stride: usize,
    count: usize,
    mode: String,
    filter: String,
}

fn field<'a>(v: &'a serde_json::Value, k: &str) -> Option<&'a serde_json::Value> {
    v.get(k)
}

fn parse(v: &serde_json::Value) -> Option<Compressed> {
    let num = |k: &str| field(v, k).and_then(|x| x.as_u64()).map(|x| x as usize);
    Some(Compressed {
        buffer: num("buffer")?,
        offset: num("byteOffset").unwrap_or(0),
        length: num("byteLength")?,
        stride: num("byteStride")?,
        count: num("count")?,
        mode: field(v, "mode")?.as_str()?.to_string(),
        filter: field(v, "filter").and_then(|f| f.as_str()).unwrap_or("NONE").to_string(),
    })
}

/// One vertex of N bytes, for the decoder's vertex-sized element type (arrays above 32
/// elements have no `Default`).
#[derive(Clone, Copy)]
#[repr(transparent)]
struct Vertex<const N: usize>([u8; N]);

impl<const N: usize> Default for Vertex<N> {
    fn default() -> Self {
        Vertex([0; N])
    }
}

/// The decoder's refusal, said as what it means for the file.
fn corrupt(e: meshopt::Error) -> String {
    format!("the compressed data is corrupt (meshoptimizer: {e})")
}

/// Decodes `count` vertices of `stride` bytes (a multiple of 4, at most 64).
fn vertices(encoded: &[u8], count: usize, stride: usize) -> std::result::Result<Vec<u8>, String> {
    macro_rules! by_stride {
        ($($n:literal)*) => {
            match stride {
                $($n => meshopt::decode_vertex_buffer::<Vertex<$n>>(encoded, count).map(|v| v.iter().flat_map(|x| x.0).collect()).map_err(corrupt),)*
                _ => Err(format!("byteStride {stride} is not a multiple of 4 up to 64")),
            }
        };
    }
    by_stride!(4 8 12 16 20 24 28 32 36 40 44 48 52 56 60 64)
}

/// Applies a vertex filter in place to decoded bytes (little-endian components).
fn unfilter(bytes: &mut [u8], stride: usize, filter: &str) -> std::result::Result<(), String> {
    match filter {
        "NONE" => Ok(()),
        "OCTAHEDRAL" if stride == 4 => {
            let mut v: Vec<[i8; 4]> = bytes.chunks_exact(4).map(|c| [c[0] as i8, c[1] as i8, c[2] as i8, c[3] as i8]).collect();
            meshopt::decode_filter_oct(&mut v);
            bytes.copy_from_slice(&v.iter().flat_map(|c| c.map(|x| x as u8)).collect::<Vec<u8>>());
            Ok(())
        }
        "OCTAHEDRAL" | "QUATERNION" if stride == 8 => {
            let mut v: Vec<[i16; 4]> = bytes.chunks_exact(8).map(|c| std::array::from_fn(|k| i16::from_le_bytes([c[2 * k], c[2 * k + 1]]))).collect();
            if filter == "OCTAHEDRAL" {
                meshopt::decode_filter_oct(&mut v);
            } else {
                meshopt::decode_filter_quat(&mut v);
            }
            bytes.copy_from_slice(&v.iter().flat_map(|c| c.iter().flat_map(|x| x.to_le_bytes()).collect::<Vec<u8>>()).collect::<Vec<u8>>());
            Ok(())
        }
        "EXPONENTIAL" => {
            macro_rules! exp {
                ($($n:literal)*) => {
                    match stride / 4 {
                        $($n => {
                            let mut v: Vec<[u32; $n]> = bytes.chunks_exact(stride).map(|c| std::array::from_fn(|k| u32::from_le_bytes([c[4 * k], c[4 * k + 1], c[4 * k + 2], c[4 * k + 3]]))).collect();
                            meshopt::decode_filter_exp(&mut v);
                            bytes.copy_from_slice(&v.iter().flat_map(|c| c.iter().flat_map(|x| x.to_le_bytes()).collect::<Vec<u8>>()).collect::<Vec<u8>>());
                            Ok(())
                        })*
                        _ => Err(format!("EXPONENTIAL filter with byteStride {stride}")),
                    }
                };
            }
            exp!(1 2 3 4 5 6 7 8 9 10 11 12 13 14 15 16)
        }
        other => Err(format!("filter {other} with byteStride {stride}")),
    }
}

/// Indices (TRIANGLES: an encoded index buffer; INDICES: an index sequence) as `stride`-byte
/// little-endian integers.
fn indices(encoded: &[u8], count: usize, stride: usize, mode: &str) -> std::result::Result<Vec<u8>, String> {
    // meshoptimizer's C decoder asserts this (an abort, not an error): check it first.
    if mode == "TRIANGLES" && !count.is_multiple_of(3) {
        return Err(format!("TRIANGLES mode with count {count}, not a multiple of 3"));
    }
    let out: std::result::Result<Vec<u8>, String> = match (stride, mode) {
        (2, "TRIANGLES") => meshopt::decode_index_buffer::<u16>(encoded, count).map(|v| v.iter().flat_map(|x| x.to_le_bytes()).collect()).map_err(corrupt),
        (4, "TRIANGLES") => meshopt::decode_index_buffer::<u32>(encoded, count).map(|v| v.iter().flat_map(|x| x.to_le_bytes()).collect()).map_err(corrupt),
        (2, _) => meshopt::decode_index_sequence::<u16>(encoded, count).map(|v| v.iter().flat_map(|x| x.to_le_bytes()).collect()).map_err(corrupt),
        (4, _) => meshopt::decode_index_sequence::<u32>(encoded, count).map(|v| v.iter().flat_map(|x| x.to_le_bytes()).collect()).map_err(corrupt),
        _ => Err(format!("index byteStride {stride} (2 or 4)")),
    };
    out
}

/// Decodes every compressed view of `doc` into `buffers` (the views' own buffers, which a
/// compressed file leaves empty: they are sized here). `lengths` gives each buffer's
/// declared byteLength.
pub(super) fn decode_views(path: &std::path::Path, doc: &gltf::Document, buffers: &mut [Vec<u8>]) -> Result<()> {
    let root = doc.as_json();
    for (i, view) in root.buffer_views.iter().enumerate() {
        let Some(ext) = view.extensions.as_ref().and_then(|e| e.others.get("EXT_meshopt_compression")) else {
            continue;
        };
        let loc = Location::Json(format!("bufferViews[{i}].extensions.EXT_meshopt_compression"));
        let c = parse(ext).ok_or_else(|| MeshError::invalid(path, loc.clone(), "needs buffer, byteLength, byteStride, count and mode"))?;
        let src = buffers.get(c.buffer).ok_or_else(|| MeshError::invalid(path, loc.clone(), format!("buffer {} does not exist", c.buffer)))?;
        // The decoded bytes fill the view (the extension's rule), so the view's declared
        // length, already inside its bounded buffer, bounds what decoding allocates: a count
        // of 2³¹ in a small file is refused here, not attempted.
        let decoded_len = c.count.checked_mul(c.stride);
        if decoded_len.is_none_or(|n| n > view.byte_length.0 as usize) {
            return Err(MeshError::invalid(
                path,
                loc,
                format!("count {} × byteStride {} is more than the view's byteLength {}", c.count, c.stride, view.byte_length.0),
            ));
        }
        let target = view.buffer.value();
        let start = view.byte_offset.map_or(0, |o| o.0 as usize);
        if buffers.get(target).is_none_or(|b| start.saturating_add(view.byte_length.0 as usize) > b.len()) {
            return Err(MeshError::invalid(path, loc, "the view lies outside its buffer"));
        }
        let encoded = src
            .get(c.offset..c.offset.saturating_add(c.length))
            .ok_or_else(|| MeshError::invalid(path, loc.clone(), "the compressed bytes lie outside their buffer"))?
            .to_vec();
        let decoded = match c.mode.as_str() {
            "ATTRIBUTES" => {
                let mut v = vertices(&encoded, c.count, c.stride).map_err(|m| MeshError::invalid(path, loc.clone(), m))?;
                unfilter(&mut v, c.stride, &c.filter).map_err(|m| MeshError::invalid(path, loc.clone(), m))?;
                v
            }
            "TRIANGLES" | "INDICES" => indices(&encoded, c.count, c.stride, &c.mode).map_err(|m| MeshError::invalid(path, loc.clone(), m))?,
            other => {
                return Err(MeshError::invalid(path, loc, format!("unknown mode {other}")));
            }
        };
        let dst = buffers.get_mut(target).ok_or_else(|| MeshError::invalid(path, loc.clone(), format!("the view's buffer {target} does not exist")))?;
        let end = start.checked_add(decoded.len()).ok_or_else(|| MeshError::invalid(path, loc.clone(), "size overflow"))?;
        if end > dst.len() {
            return Err(MeshError::invalid(path, loc, format!("decoded {} bytes do not fit the view at {start} in a buffer of {}", decoded.len(), dst.len())));
        }
        dst[start..end].copy_from_slice(&decoded);
    }
    Ok(())
}
