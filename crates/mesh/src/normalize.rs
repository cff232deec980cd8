//! Normalization as the reference does it (`scripts/normalize_mesh.py`, official-pipeline.md
//! §4): centre at the bounding-box centre, scale so the longest side is 1, giving coordinates
//! in [−0.5, 0.5].

use crate::mesh::{Mesh, Similarity};

impl Mesh {
    /// Moves and scales the mesh into the unit box and records the inverse in
    /// [`Mesh::to_world`], so exports can return to the user's placement. Returns the
    /// transform that was applied (original → normalized). A mesh of zero extent is only
    /// centred.
    pub fn normalize(&mut self) -> Similarity {
        let Some(b) = self.bounds() else { return Similarity::IDENTITY };
        let c = b.center();
        let longest = b.extent().into_iter().fold(0.0f32, f32::max);
        let s = if longest > 0.0 && longest.is_finite() { 1.0 / longest } else { 1.0 };
        let forward = Similarity { scale: s, translation: c.map(|x| -x * s) };
        for p in &mut self.positions {
            *p = forward.apply(*p);
        }
        // Normals and tangents are unchanged by a uniform scale and a translation.
        self.to_world = self.to_world.compose(&forward.inverse());
        forward
    }
}

#[cfg(test)]
mod tests {
    use crate::mesh::Mesh;

    #[test]
    fn normalized_box_is_centred_with_longest_side_one_and_inverts() {
        let mut m = Mesh { positions: vec![[1.0, 2.0, 3.0], [5.0, 3.0, 4.0], [3.0, 2.5, 3.5]], triangles: vec![[0, 1, 2]], ..Mesh::default() };
        let original = m.positions.clone();
        m.normalize();
        let b = m.bounds().unwrap();
        assert_eq!(b.min, [-0.5, -0.125, -0.125]);
        assert_eq!(b.max, [0.5, 0.125, 0.125]);
        for (p, o) in m.positions.iter().zip(&original) {
            let back = m.to_world.apply(*p);
            for k in 0..3 {
                assert!((back[k] - o[k]).abs() < 1e-6);
            }
        }
        // Normalizing twice changes nothing and keeps the way back.
        m.normalize();
        assert_eq!(m.bounds().unwrap().max, [0.5, 0.125, 0.125]);
        assert!((m.to_world.apply([0.5, 0.0, 0.0])[0] - 5.0).abs() < 1e-6);
    }
}
