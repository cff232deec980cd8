//! A structural pass over the binary FBX records before fbxcel parses them.
//!
//! Written by hand because fbxcel takes every length in a record header on trust and has no
//! caller-set limits: a zlib-compressed array is inflated to whatever element count its header
//! declares (up to 2³² eight-byte values from a few bytes of input), and a string or blob
//! header reserves its declared length up front. This pass walks the same records without
//! decoding anything, checks that every node, property and array lies inside its parent and
//! the file, and adds up the bytes the compressed arrays will inflate to, so that a hostile or
//! truncated file fails here, with the byte offset of what is wrong, before any allocation.
//!
//! The layout (FBX 7.x): a 27-byte header (magic, 0x1A 0x00, u32 version), then node records.
//! A record is `end offset, property count, property bytes` (u32 each before 7.5, u64 from
//! 7.5), a u8 name length and the name, the properties, then child records closed by an
//! all-zero record of the same header size. A property is a one-byte type code and its value:
//! `Y` i16, `C` bool, `I` i32, `F` f32, `D` f64, `L` i64, `S`/`R` a u32 length and bytes, and
//! the arrays `b i f d l`: u32 element count, u32 encoding (0 raw, 1 zlib), u32 byte length.

use std::path::Path;

use matany_mesh::Limits;
use matany_mesh::{Location, MeshError, Result};

/// Nesting deeper than this is refused (real files nest about six levels).
const MAX_DEPTH: usize = 256;

/// Byte offset of the first node record.
pub(super) const FIRST_RECORD: usize = 27;

struct Reader<'a> {
    bytes: &'a [u8],
    path: &'a Path,
    limits: &'a Limits,
}

impl Reader<'_> {
    fn fail(&self, at: usize, message: impl std::fmt::Display) -> MeshError {
        MeshError::invalid(self.path, Location::File, format!("malformed binary FBX at byte {at}: {message}"))
    }

    fn truncated(&self, at: usize, what: &str) -> MeshError {
        self.fail(at, format_args!("the file ends inside {what} ({} bytes in all; truncated file?)", self.bytes.len()))
    }

    fn u32_at(&self, at: usize, what: &str) -> Result<u32> {
        let b = self.bytes.get(at..at.saturating_add(4)).ok_or_else(|| self.truncated(at, what))?;
        Ok(u32::from_le_bytes([b[0], b[1], b[2], b[3]]))
    }

    fn u64_at(&self, at: usize, what: &str) -> Result<u64> {
        let b = self.bytes.get(at..at.saturating_add(8)).ok_or_else(|| self.truncated(at, what))?;
        let mut a = [0u8; 8];
        a.copy_from_slice(b);
        Ok(u64::from_le_bytes(a))
    }

    /// A header field: u32 before FBX 7.5, u64 from 7.5.
    fn field(&self, at: usize, wide: bool, what: &str) -> Result<u64> {
        if wide { self.u64_at(at, what) } else { self.u32_at(at, what).map(u64::from) }
    }
}

/// Walks every record of `bytes` (which starts with the binary FBX magic), checking offsets
/// and lengths and the inflated size of compressed arrays against `limits.max_file_bytes`.
/// Returns the FBX version (7400 for 7.4).
pub(super) fn check(bytes: &[u8], path: &Path, limits: &Limits) -> Result<u32> {
    let r = Reader { bytes, path, limits };
    let version = r.version()?;
    let wide = version >= 7500;
    let header_len = if wide { 25 } else { 13 };
    let mut inflated: u64 = 0;
    // End offsets of the open records, innermost last.
    let mut open: Vec<usize> = Vec::new();
    let mut pos = FIRST_RECORD;
    loop {
        let limit = open.last().copied().unwrap_or(bytes.len());
        if pos == limit && !open.is_empty() {
            // A record with children but no closing null record (some writers omit it when
            // a record has no children); fbxcel accepts it with a warning.
            open.pop();
            continue;
        }
        let end = r.field(pos, wide, "a node record header")?;
        let count = r.field(pos + if wide { 8 } else { 4 }, wide, "a node record header")?;
        let list_len = r.field(pos + if wide { 16 } else { 8 }, wide, "a node record header")?;
        let name_len = *bytes.get(pos + header_len - 1).ok_or_else(|| r.truncated(pos, "a node record header"))? as usize;
        if end == 0 {
            // The null record closing a child list (or, at the top level, the node list).
            if count != 0 || list_len != 0 || name_len != 0 {
                return Err(r.fail(pos, "node record with end offset 0"));
            }
            pos += header_len;
            match open.pop() {
                Some(e) if pos == e => continue,
                Some(e) => return Err(r.fail(pos, format_args!("node ends at byte {e}, but its child list closes at byte {pos}"))),
                None => break,
            }
        }
        let end = usize::try_from(end).map_err(|_| r.fail(pos, "node end offset out of range"))?;
        let name_end = pos + header_len + name_len;
        let props_end = u64::try_from(name_end)
            .ok()
            .and_then(|n| n.checked_add(list_len))
            .and_then(|e| usize::try_from(e).ok())
            .ok_or_else(|| r.fail(pos, "property list length out of range"))?;
        if end > limit {
            let what = if open.is_empty() { format!("the file's {} bytes", bytes.len()) } else { format!("its parent, which ends at byte {limit}") };
            return Err(r.fail(pos, format_args!("node record ends at byte {end}, past {what} (truncated file?)")));
        }
        if props_end > end {
            return Err(r.fail(pos, format_args!("node's properties end at byte {props_end}, past the node's end at byte {end}")));
        }
        r.properties(name_end..props_end, count, &mut inflated)?;
        if props_end == end {
            // No children.
            pos = end;
            continue;
        }
        if open.len() >= MAX_DEPTH {
            return Err(r.fail(pos, format_args!("nodes nest more than {MAX_DEPTH} levels deep")));
        }
        open.push(end);
        pos = props_end;
    }
    Ok(version)
}

impl Reader<'_> {
    /// The version in the 27-byte header, refused unless it is 7.x.
    fn version(&self) -> Result<u32> {
        if self.bytes.len() < FIRST_RECORD {
            return Err(self.truncated(self.bytes.len(), "the 27-byte header"));
        }
        let version = self.u32_at(23, "the header")?;
        if !(7000..8000).contains(&version) {
            return Err(MeshError::unsupported(
                self.path,
                Location::File,
                format!("FBX version {}.{} (matany reads binary FBX 7.x; re-export as FBX 7.4 or 7.5)", version / 1000, version % 1000 / 100),
            ));
        }
        Ok(version)
    }

    /// A node's `count` properties, which must fill the bytes `range` exactly.
    fn properties(&self, range: std::ops::Range<usize>, count: u64, inflated: &mut u64) -> Result<()> {
        let (mut p, props_end) = (range.start, range.end);
        for i in 0..count {
            if p >= props_end {
                return Err(self.fail(p, format_args!("node declares {count} properties, but its property bytes hold only {i}")));
            }
            let code = self.bytes[p];
            p += 1;
            let size = self.property_size(code, p, inflated)?;
            let next = (p as u64).checked_add(size).filter(|&e| e <= props_end as u64);
            let Some(next) = next else {
                return Err(self.fail(p - 1, format_args!("property of {size} bytes runs past the node's property bytes, which end at byte {props_end}")));
            };
            p = next as usize;
        }
        if p != props_end {
            return Err(self.fail(p, format_args!("node's properties end at byte {p}, but its header says byte {props_end}")));
        }
        Ok(())
    }

    /// The bytes after its type code that a property of type `code`, its value at `p`, takes.
    fn property_size(&self, code: u8, p: usize, inflated: &mut u64) -> Result<u64> {
        let fixed = match code {
            b'C' => Some(1),
            b'Y' => Some(2),
            b'I' | b'F' => Some(4),
            b'D' | b'L' => Some(8),
            _ => None,
        };
        Ok(match (fixed, code) {
            (Some(n), _) => n,
            (None, b'S' | b'R') => self.u32_at(p, "a string property")? as u64 + 4,
            (None, b'b' | b'i' | b'f' | b'd' | b'l') => self.array_size(code, p, inflated)?,
            _ => return Err(self.fail(p - 1, format_args!("unknown property type code {:?}", code as char))),
        })
    }

    /// An array property's size (its 12-byte header and stored bytes), adding what a zlib
    /// array inflates to to `inflated`, the total so far.
    fn array_size(&self, code: u8, p: usize, inflated: &mut u64) -> Result<u64> {
        let elem: u64 = match code {
            b'b' => 1,
            b'i' | b'f' => 4,
            _ => 8,
        };
        let n = self.u32_at(p, "an array header")? as u64;
        let encoding = self.u32_at(p + 4, "an array header")?;
        let stored = self.u32_at(p + 8, "an array header")? as u64;
        let raw = n * elem;
        match encoding {
            0 if stored != raw => {
                return Err(self.fail(p, format_args!("array of {n} elements stores {stored} bytes, not {raw}")));
            }
            0 => {}
            1 => {
                *inflated = inflated.saturating_add(raw);
                let limit = self.limits.max_file_bytes.min(self.limits.max_decoded_bytes());
                if *inflated > limit {
                    return Err(MeshError::Limit { path: self.path.to_path_buf(), what: "decompressed FBX array bytes", actual: *inflated, limit });
                }
            }
            e => return Err(self.fail(p, format_args!("array encoding {e} (only 0, raw, and 1, zlib, exist)"))),
        }
        Ok(stored + 12)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A 7.4 record: name, properties (already encoded), children (already encoded records).
    fn record(at: usize, name: &str, props: &[(usize, Vec<u8>)], children: &[u8]) -> Vec<u8> {
        let list: Vec<u8> = props.iter().flat_map(|(_, p)| p.clone()).collect();
        let mut children = children.to_vec();
        if !children.is_empty() {
            children.extend_from_slice(&[0u8; 13]);
        }
        let end = at + 13 + name.len() + list.len() + children.len();
        let mut out = Vec::new();
        out.extend_from_slice(&(end as u32).to_le_bytes());
        out.extend_from_slice(&(props.len() as u32).to_le_bytes());
        out.extend_from_slice(&(list.len() as u32).to_le_bytes());
        out.push(name.len() as u8);
        out.extend_from_slice(name.as_bytes());
        out.extend_from_slice(&list);
        out.extend_from_slice(&children);
        out
    }

    fn file(records: &[u8]) -> Vec<u8> {
        let mut out = super::super::MAGIC.to_vec();
        out.extend_from_slice(&[0x1A, 0x00]);
        out.extend_from_slice(&7400u32.to_le_bytes());
        out.extend_from_slice(records);
        out.extend_from_slice(&[0u8; 13]);
        out
    }

    fn int(v: i32) -> (usize, Vec<u8>) {
        let mut p = vec![b'I'];
        p.extend_from_slice(&v.to_le_bytes());
        (p.len(), p)
    }

    fn zlib_array(count: u32, stored: &[u8]) -> (usize, Vec<u8>) {
        let mut p = vec![b'd'];
        p.extend_from_slice(&count.to_le_bytes());
        p.extend_from_slice(&1u32.to_le_bytes());
        p.extend_from_slice(&(stored.len() as u32).to_le_bytes());
        p.extend_from_slice(stored);
        (p.len(), p)
    }

    #[test]
    fn well_formed_records_pass_and_broken_ones_name_the_byte() {
        let path = Path::new("x.fbx");
        let inner = record(27 + 13 + 5, "Child", &[int(7)], &[]);
        let outer = record(27, "Outer", &[], &inner);
        let ok = file(&outer);
        assert_eq!(check(&ok, path, &Limits::default()).unwrap(), 7400);

        // Truncated anywhere: an error, never a panic.
        for cut in 0..ok.len() - 13 {
            let err = check(&ok[..cut], path, &Limits::default()).unwrap_err();
            assert!(err.to_string().contains("x.fbx"), "{err}");
        }
        // A property count larger than the property bytes.
        let mut bad = ok.clone();
        bad[27 + 13 + 5 + 4] = 3;
        let err = check(&bad, path, &Limits::default()).unwrap_err().to_string();
        assert!(err.contains("declares 3 properties"), "{err}");
    }

    #[test]
    fn a_zlib_bomb_is_refused_before_inflating() {
        let path = Path::new("bomb.fbx");
        let rec = record(27, "Vertices", &[zlib_array(u32::MAX, &[0x78, 0x9c, 0, 0])], &[]);
        let limits = Limits { max_file_bytes: 1 << 20, ..Limits::default() };
        let err = check(&file(&rec), path, &limits).unwrap_err();
        assert!(matches!(err, MeshError::Limit { what: "decompressed FBX array bytes", .. }), "{err}");
    }
}
