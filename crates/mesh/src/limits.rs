//! Resource limits on untrusted input, in one place.
//!
//! Every loader checks counts against these before allocating, and images are measured from
//! their headers before any pixel is decoded, so a hostile or broken file fails fast with a
//! message instead of exhausting memory. Decoded sizes (compressed buffers, FBX arrays,
//! texture pixels) are held to a share of [`Limits::max_memory_bytes`], and `paint` checks its
//! own estimate against the whole of it before it starts.

use std::sync::OnceLock;

/// Upper bounds on what one input may make matany allocate.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct Limits {
    /// Largest accepted input file, in bytes.
    pub max_file_bytes: u64,
    /// Most triangles after triangulation.
    pub max_triangles: u64,
    /// Most vertices.
    pub max_vertices: u64,
    /// Most pixels in one texture (width × height), checked before decoding.
    pub max_texture_pixels: u64,
    /// Most textures in one asset.
    pub max_textures: u64,
    /// Most memory a run may plan for, in bytes ([`default_max_memory`]).
    #[serde(default = "default_max_memory")]
    pub max_memory_bytes: u64,
}

impl Default for Limits {
    /// Generous for real assets (a 16K² texture, 50 M triangles, 4 GiB files) yet bounded,
    /// with half of this machine's memory to plan with.
    fn default() -> Self {
        Limits {
            max_file_bytes: 4 << 30,
            max_triangles: 50_000_000,
            max_vertices: 50_000_000,
            max_texture_pixels: 16384 * 16384,
            max_textures: 1024,
            max_memory_bytes: default_max_memory(),
        }
    }
}

impl Limits {
    /// The most bytes that decoding may produce (decompressed buffers and arrays, decoded
    /// texels): a quarter of the memory limit, since what is decoded is then copied into the
    /// mesh and worked on.
    pub fn max_decoded_bytes(&self) -> u64 {
        self.max_memory_bytes / 4
    }
}

/// The command-line flag that raises the limit on `what` (a [`crate::MeshError::Limit`]'s
/// `what`), for messages.
pub fn flag_for(what: &str) -> Option<&'static str> {
    Some(match what {
        "file size in bytes" => "--max-file-mib",
        "triangle count" | "face count" | "vertex count" => "--max-triangles",
        "texture pixel count" => "--max-texture-pixels",
        w if w.contains("bytes") => "--max-memory",
        _ => return None,
    })
}

/// Half of the memory this process may use: the machine's physical memory, or a container's
/// (cgroup) limit when that is lower; 8 GiB where neither can be read.
pub fn default_max_memory() -> u64 {
    static MEMORY: OnceLock<u64> = OnceLock::new();
    *MEMORY.get_or_init(|| available_memory().unwrap_or(16 << 30) / 2)
}

/// Physical memory (Linux `/proc/meminfo`), capped by the cgroup v2 or v1 memory limit.
fn available_memory() -> Option<u64> {
    let physical = std::fs::read_to_string("/proc/meminfo").ok().and_then(|s| {
        let line = s.lines().find(|l| l.starts_with("MemTotal:"))?;
        let kib: u64 = line.split_whitespace().nth(1)?.parse().ok()?;
        Some(kib * 1024)
    })?;
    let cgroup = ["/sys/fs/cgroup/memory.max", "/sys/fs/cgroup/memory/memory.limit_in_bytes"]
        .iter()
        .filter_map(|p| std::fs::read_to_string(p).ok()?.trim().parse::<u64>().ok())
        .min();
    Some(cgroup.map_or(physical, |c| c.min(physical)))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_memory_limit_is_half_of_what_the_machine_has() {
        let m = default_max_memory();
        if let Some(all) = available_memory() {
            assert_eq!(m, all / 2);
        }
        assert!(m >= 64 << 20, "{m}");
        assert_eq!(flag_for("decompressed buffer bytes"), Some("--max-memory"));
        assert_eq!(flag_for("triangle count"), Some("--max-triangles"));
        assert_eq!(flag_for("texture count"), None);
    }
}
