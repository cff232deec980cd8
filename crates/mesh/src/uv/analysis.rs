//! Is UV0 usable for baking materials? Missing, degenerate, out-of-range and overlapping UVs
//! each need a fresh atlas.

use crate::mesh::Mesh;
use crate::uv::raster::rasterize;

/// Resolution of the overlap test grid: fine enough that a 1 % overlap shows, coarse enough
/// to take milliseconds.
const TEST_GRID: u32 = 512;

/// Thresholds for [`UvReport::problem`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct UvThresholds {
    /// Largest tolerated fraction of triangles with zero UV area.
    pub max_degenerate_fraction: f64,
    /// Largest tolerated fraction of covered texels claimed twice.
    pub max_overlap_fraction: f64,
    /// How far outside [0, 1] a coordinate may stray (filtering slop).
    pub range_tolerance: f32,
}

impl Default for UvThresholds {
    fn default() -> Self {
        UvThresholds { max_degenerate_fraction: 0.01, max_overlap_fraction: 0.01, range_tolerance: 1e-3 }
    }
}

/// Measurements of a mesh's UV0.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct UvReport {
    /// Whether the mesh has UV0 at all.
    pub present: bool,
    /// Triangles whose UV triangle has (numerically) zero area.
    pub degenerate_triangles: usize,
    /// Triangles in total.
    pub triangles: usize,
    /// Vertices with a coordinate outside [0, 1] (beyond the tolerance).
    pub out_of_range_vertices: usize,
    /// Smallest and largest coordinates, [u_min, v_min, u_max, v_max].
    pub range: [f32; 4],
    /// Fraction of covered test texels claimed by more than one triangle.
    pub overlap_fraction: f64,
    /// The same, counting only triangles of the same material (each material has its own
    /// texture space, so multi-material meshes legitimately overlap across materials).
    pub overlap_within_material_fraction: f64,
    /// Fraction of the unit square covered by charts (atlas utilisation).
    pub coverage: f64,
}

/// Why UVs cannot be used as they are.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum UvProblem {
    /// No UV0.
    Missing,
    /// Too many zero-area UV triangles.
    Degenerate,
    /// Coordinates outside [0, 1] (tiling or UDIM layouts).
    OutOfRange,
    /// Surface points share texels.
    Overlapping,
}

impl std::fmt::Display for UvProblem {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            UvProblem::Missing => "the mesh has no UVs",
            UvProblem::Degenerate => "many UV triangles have zero area",
            UvProblem::OutOfRange => "UVs leave the [0, 1] square (tiling)",
            UvProblem::Overlapping => "UV charts overlap",
        })
    }
}

/// What the UVs are for, which decides how strict the test is.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum UvPurpose {
    /// Carrying the mesh's existing textures (format conversion): the layout belongs to those
    /// textures, so mirrored or overlapping charts, tiling and a few collapsed triangles are
    /// the artist's choice. Only missing or mostly collapsed UVs are a problem.
    KeepTextures,
    /// Holding one baked atlas for the whole mesh (painting): every surface point needs its
    /// own texels, across materials too.
    Bake,
}

impl UvReport {
    /// Measures the UV0 of `mesh`.
    pub fn of(mesh: &Mesh) -> UvReport {
        let triangles = mesh.triangles.len();
        let Some(uv) = mesh.uv0() else {
            return UvReport {
                present: false,
                degenerate_triangles: triangles,
                triangles,
                out_of_range_vertices: 0,
                range: [0.0; 4],
                overlap_fraction: 0.0,
                overlap_within_material_fraction: 0.0,
                coverage: 0.0,
            };
        };
        let degenerate_triangles = mesh
            .triangles
            .iter()
            .filter(|t| {
                let [a, b, c] = t.map(|i| uv[i as usize]);
                let area2 = (b[0] - a[0]) as f64 * (c[1] - a[1]) as f64 - (b[1] - a[1]) as f64 * (c[0] - a[0]) as f64;
                // Below a millionth of a texel at 16K: no texture resolution can resolve it.
                area2.abs() < 1e-14
            })
            .count();
        let tol = UvThresholds::default().range_tolerance;
        let out_of_range_vertices = uv.iter().filter(|p| p.iter().any(|&c| c < -tol || c > 1.0 + tol)).count();
        let range = uv.iter().fold([f32::INFINITY, f32::INFINITY, f32::NEG_INFINITY, f32::NEG_INFINITY], |r, p| {
            [r[0].min(p[0]), r[1].min(p[1]), r[2].max(p[0]), r[3].max(p[1])]
        });
        let raster = rasterize(uv, &mesh.triangles, Some(&mesh.material_ids), TEST_GRID, TEST_GRID);
        let covered = raster.covered.max(1) as f64;
        UvReport {
            present: true,
            degenerate_triangles,
            triangles,
            out_of_range_vertices,
            range,
            overlap_fraction: raster.overlapping as f64 / covered,
            overlap_within_material_fraction: raster.overlapping_within_group as f64 / covered,
            coverage: raster.covered as f64 / (TEST_GRID as f64 * TEST_GRID as f64),
        }
    }

    /// The first reason the UVs are unusable for `purpose`, or None if they are fine.
    pub fn problem(&self, purpose: UvPurpose, th: &UvThresholds) -> Option<UvProblem> {
        if !self.present {
            return Some(UvProblem::Missing);
        }
        let degenerate = self.degenerate_triangles as f64 / self.triangles.max(1) as f64;
        match purpose {
            UvPurpose::KeepTextures => (degenerate > 0.5).then_some(UvProblem::Degenerate),
            UvPurpose::Bake => {
                if degenerate > th.max_degenerate_fraction {
                    Some(UvProblem::Degenerate)
                } else if self.out_of_range_vertices > 0 {
                    Some(UvProblem::OutOfRange)
                } else if self.overlap_fraction > th.max_overlap_fraction {
                    Some(UvProblem::Overlapping)
                } else {
                    None
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn quad(uv: Vec<[f32; 2]>) -> Mesh {
        Mesh {
            positions: vec![[0., 0., 0.], [1., 0., 0.], [1., 1., 0.], [0., 1., 0.]],
            uv_sets: vec![uv],
            triangles: vec![[0, 1, 2], [0, 2, 3]],
            material_ids: vec![0, 0],
            ..Mesh::default()
        }
    }

    #[test]
    fn verdicts() {
        let th = UvThresholds::default();
        let bake = |m: &Mesh| UvReport::of(m).problem(UvPurpose::Bake, &th);
        let keep = |m: &Mesh| UvReport::of(m).problem(UvPurpose::KeepTextures, &th);
        let good = quad(vec![[0., 0.], [1., 0.], [1., 1.], [0., 1.]]);
        assert_eq!(bake(&good), None);
        assert!((UvReport::of(&good).coverage - 1.0).abs() < 1e-9);

        let zero = quad(vec![[0.5, 0.5]; 4]);
        assert_eq!(bake(&zero), Some(UvProblem::Degenerate));
        assert_eq!(keep(&zero), Some(UvProblem::Degenerate));

        // Tiling is fine for the textures it was made for, not for one baked atlas.
        let tiled = quad(vec![[0., 0.], [4., 0.], [4., 4.], [0., 4.]]);
        assert_eq!(bake(&tiled), Some(UvProblem::OutOfRange));
        assert_eq!(keep(&tiled), None);

        // Both triangles on the same half of the square: every texel they cover overlaps.
        let folded = quad(vec![[0., 0.], [1., 0.], [1., 1.], [1., 0.]]);
        let r = UvReport::of(&folded);
        assert!(r.overlap_fraction > 0.99 && r.overlap_within_material_fraction > 0.99, "{r:?}");
        assert_eq!(bake(&folded), Some(UvProblem::Overlapping));
        assert_eq!(keep(&folded), None);

        // Across two materials only the whole-mesh measure sees the overlap.
        let mut two = folded.clone();
        two.material_ids = vec![0, 1];
        let r = UvReport::of(&two);
        assert!(r.overlap_fraction > 0.99 && r.overlap_within_material_fraction == 0.0, "{r:?}");

        let mut none = good;
        none.uv_sets.clear();
        assert_eq!(keep(&none), Some(UvProblem::Missing));
    }
}
