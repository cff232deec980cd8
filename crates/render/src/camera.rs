//! Perspective cameras and the reference view sets (official-pipeline.md §4, §5).
//!
//! Camera space (ARCHITECTURE.md, Conventions): +x right, +y up, +z toward the camera (the camera looks down −z).
//! Images have row 0 at the top.

use crate::math::{Vec3, cross, dot, normalize, normalize_or, scale, sub};

/// A pinhole camera.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Camera {
    /// Position in world space.
    pub eye: Vec3,
    /// Unit vector to the image's right.
    pub right: Vec3,
    /// Unit vector to the image's top.
    pub up: Vec3,
    /// Unit vector from the scene toward the camera (−forward).
    pub back: Vec3,
    /// Vertical field of view in radians.
    pub fov_y: f32,
    /// Near clipping distance.
    pub near: f32,
}

/// The reference's field of view: PyTorch3D `PerspectiveCameras(focal_length=2.0)` in NDC,
/// so tan(fov/2) = 1/2, i.e. 53.13°.
pub fn reference_fov() -> f32 {
    2.0 * 0.5f32.atan()
}

/// The reference camera distance (test.sh `dist 1.2`).
pub const REFERENCE_DISTANCE: f32 = 1.2;

impl Camera {
    /// A camera at `eye` looking at `target`, with `up` as the world's up direction.
    ///
    /// Follows PyTorch3D's `look_at_rotation`, including its fallback when `up` is (nearly)
    /// parallel to the view direction, so that views straight from above or below match the
    /// reference: from above the image's up is +Z and its right −X; from below up is −Z.
    pub fn look_at(eye: Vec3, target: Vec3, up: Vec3, fov_y: f32) -> Camera {
        // PyTorch3D axes: z forward, x = up × z (which points to the image's left), y = z × x.
        // F.normalize clamps the norm at 1e-5, which matters for the fallback test below.
        let clamp_normalize = |v: Vec3| {
            let l = dot(v, v).sqrt().max(1e-5);
            scale(v, 1.0 / l)
        };
        let z = clamp_normalize(sub(target, eye));
        let mut x = clamp_normalize(cross(up, z));
        let y = clamp_normalize(cross(z, x));
        let mut y = y;
        if x.iter().all(|c| c.abs() <= 5e-3) {
            x = clamp_normalize(cross(y, z));
        }
        // Exactly vertical (no float residue to steer the fallback): take the frame the
        // reference's residue produces, x = +X, so every pole view agrees.
        if x.iter().all(|c| c.abs() <= 5e-3) {
            x = [1.0, 0.0, 0.0];
            y = clamp_normalize(cross(z, x));
        }
        Camera { eye, right: scale(x, -1.0), up: y, back: scale(z, -1.0), fov_y, near: 0.01 }
    }

    /// A camera on a sphere of radius `dist` around the origin, at `azim` and `elev` degrees,
    /// as PyTorch3D's `look_at_view_transform(dist, elev, azim)`: azimuth 0, elevation 0 is on
    /// +Z looking at the origin; positive azimuth turns toward +X, positive elevation up.
    pub fn orbit(azim_deg: f32, elev_deg: f32, dist: f32, fov_y: f32) -> Camera {
        // Computed in f32 like the reference, so cos(90°) leaves the same tiny residue that
        // steers its up-vector fallback.
        let (a, e) = (azim_deg.to_radians(), elev_deg.to_radians());
        let eye = [dist * e.cos() * a.sin(), dist * e.sin(), dist * e.cos() * a.cos()];
        Camera::look_at(eye, [0.0; 3], [0.0, 1.0, 0.0], fov_y)
    }

    /// Camera-space coordinates of a world point.
    #[inline]
    pub fn to_camera(&self, p: Vec3) -> Vec3 {
        let d = sub(p, self.eye);
        [dot(d, self.right), dot(d, self.up), dot(d, self.back)]
    }

    /// A world direction expressed in camera space.
    #[inline]
    pub fn dir_to_camera_space(&self, v: Vec3) -> Vec3 {
        [dot(v, self.right), dot(v, self.up), dot(v, self.back)]
    }

    /// The focal length in units of half the image height (2.0 for the reference).
    pub fn focal(&self) -> f32 {
        1.0 / (0.5 * self.fov_y).tan()
    }

    /// Projects a camera-space point to continuous pixel coordinates (x right, y down) in a
    /// `width × height` image; None behind the near plane.
    pub fn project_camera_space(&self, c: Vec3, width: u32, height: u32) -> Option<[f32; 2]> {
        let depth = -c[2];
        // Half the near distance: points clipped exactly onto the near plane must project
        // even when rounding puts them a hair in front of it.
        if !(depth >= 0.5 * self.near) {
            return None;
        }
        let f = self.focal();
        let half_h = 0.5 * height as f32;
        // Square pixels: the vertical field of view spans the height.
        Some([0.5 * width as f32 + f * c[0] / depth * half_h, half_h - f * c[1] / depth * half_h])
    }

    /// The world-space direction (unit) of the ray through continuous pixel position `px`.
    pub fn ray_dir(&self, px: [f32; 2], width: u32, height: u32) -> Vec3 {
        let half_h = 0.5 * height as f32;
        let f = self.focal();
        let x = (px[0] - 0.5 * width as f32) / (half_h * f);
        let y = (half_h - px[1]) / (half_h * f);
        normalize(std::array::from_fn(|k| x * self.right[k] + y * self.up[k] - self.back[k]))
    }
}

/// One view of a view set: azimuth and elevation in degrees.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct View {
    /// Degrees around +Y from +Z toward +X.
    pub azim: f32,
    /// Degrees above the horizon.
    pub elev: f32,
}

/// The reference's view sets (official-pipeline.md §4).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ViewSet {
    /// 10 views, `--use_objaverse` (as test.sh runs it).
    Objaverse10,
    /// The 6-view default.
    Default6,
    /// 10 views, `--use_shapenet`.
    Shapenet10,
}

impl ViewSet {
    /// The views in the reference's order.
    pub fn views(self) -> Vec<View> {
        let (azim, elev): (&[f32], &[f32]) = match self {
            ViewSet::Objaverse10 => {
                (&[0.0, 45.0, 315.0, 90.0, 270.0, 135.0, 225.0, 180.0, 0.0, 0.0], &[0.0, 35.0, 35.0, 0.0, 0.0, 35.0, 35.0, 0.0, 90.0, -90.0])
            }
            ViewSet::Default6 => (&[0.0, 90.0, 270.0, 0.0, 180.0, 0.0], &[0.0, 0.0, 0.0, 90.0, 0.0, -90.0]),
            ViewSet::Shapenet10 => {
                (&[270.0, 315.0, 225.0, 0.0, 180.0, 45.0, 135.0, 90.0, 270.0, 270.0], &[15.0, 15.0, 15.0, 15.0, 15.0, 15.0, 15.0, 15.0, 90.0, -90.0])
            }
        };
        azim.iter().zip(elev).map(|(&azim, &elev)| View { azim, elev }).collect()
    }

    /// Parses "objaverse10", "default6"/"6", "shapenet10".
    pub fn parse(s: &str) -> Option<ViewSet> {
        match s.to_ascii_lowercase().as_str() {
            "objaverse10" | "objaverse" | "10" => Some(ViewSet::Objaverse10),
            "default6" | "default" | "6" => Some(ViewSet::Default6),
            "shapenet10" | "shapenet" => Some(ViewSet::Shapenet10),
            _ => None,
        }
    }

    /// The reference cameras of this set at distance 1.2 and 53.13°.
    pub fn cameras(self) -> Vec<Camera> {
        self.views().into_iter().map(|v| Camera::orbit(v.azim, v.elev, REFERENCE_DISTANCE, reference_fov())).collect()
    }
}

/// Vertical field of view of a lens of `focal_mm` on a square sensor of `sensor_mm` (Blender's
/// sensor fit on square images).
pub fn lens_fov(focal_mm: f32, sensor_mm: f32) -> f32 {
    2.0 * (0.5 * sensor_mm / focal_mm).atan()
}

/// The reference training-data rig (official-pipeline.md §5): 10 fixed directions at radius 4
/// for a scene of extent 2 — radius 2 for matany's unit box — with a 50 mm lens on a 32 mm
/// sensor, tracking the origin with world up. Directions are given in Blender's Z-up frame and
/// converted to Y-up as the reference's position pass does: (x, y, z) → (x, z, −y).
pub fn training_rig() -> Vec<Camera> {
    const DIRS: [[f32; 3]; 10] = [
        [0.0, -1.0, 0.0],
        [-1.0, 0.0, 0.0],
        [0.0, 1.0, 0.0],
        [1.0, 0.0, 0.0],
        [-1.0, -1.0, 1.0],
        [-1.0, 1.0, 1.0],
        [1.0, 1.0, 1.0],
        [1.0, -1.0, 1.0],
        [0.0, 0.0, 1.0],
        [0.0, 0.0, -1.0],
    ];
    let fov = lens_fov(50.0, 32.0);
    DIRS.iter()
        .map(|d| {
            let y_up = normalize_or([d[0], d[2], -d[1]], [0.0, 0.0, 1.0]);
            Camera::look_at(scale(y_up, 2.0), [0.0; 3], [0.0, 1.0, 0.0], fov)
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn close(a: Vec3, b: Vec3) -> bool {
        (0..3).all(|k| (a[k] - b[k]).abs() < 1e-4)
    }

    #[test]
    fn front_view_is_the_usual_frame() {
        let c = Camera::orbit(0.0, 0.0, 1.2, reference_fov());
        assert!(close(c.eye, [0.0, 0.0, 1.2]) && close(c.right, [1.0, 0.0, 0.0]) && close(c.up, [0.0, 1.0, 0.0]));
        // The origin lands in the image centre; a point at x = 0.3·depth·tan lands at 3/4 width.
        let p = c.project_camera_space(c.to_camera([0.0; 3]), 100, 100).unwrap();
        assert!((p[0] - 50.0).abs() < 1e-4 && (p[1] - 50.0).abs() < 1e-4);
        // With focal 2 (NDC), x = depth/2 is the right edge.
        let edge = c.project_camera_space(c.to_camera([0.6, 0.0, 0.0]), 100, 100).unwrap();
        assert!((edge[0] - 100.0).abs() < 1e-3, "{edge:?}");
        assert!((reference_fov().to_degrees() - 53.130_1).abs() < 1e-3);
    }

    #[test]
    fn azimuth_90_looks_from_plus_x() {
        let c = Camera::orbit(90.0, 0.0, 1.2, reference_fov());
        assert!(close(c.eye, [1.2, 0.0, 0.0]), "{:?}", c.eye);
        assert!(close(c.right, [0.0, 0.0, -1.0]), "{:?}", c.right);
    }

    #[test]
    fn poles_follow_the_reference_fallback() {
        // official-pipeline.md §4: top: PyTorch3D cam-x = +X, cam-y = +Z; bottom: cam-x = +X,
        // cam-y = −Z. PyTorch3D's x points left, so our right is −X in both.
        let top = Camera::orbit(0.0, 90.0, 1.2, reference_fov());
        assert!(close(top.up, [0.0, 0.0, 1.0]) && close(top.right, [-1.0, 0.0, 0.0]), "{top:?}");
        assert!(close(top.back, [0.0, 1.0, 0.0]));
        let bottom = Camera::orbit(0.0, -90.0, 1.2, reference_fov());
        assert!(close(bottom.up, [0.0, 0.0, -1.0]) && close(bottom.right, [-1.0, 0.0, 0.0]), "{bottom:?}");
        // Every frame is right-handed: right × up = back.
        for c in ViewSet::Objaverse10.cameras().iter().chain(&training_rig()) {
            assert!(close(cross(c.right, c.up), c.back), "{c:?}");
        }
    }

    #[test]
    fn rays_and_projection_agree() {
        let c = Camera::orbit(45.0, 35.0, 1.2, reference_fov());
        let p = [0.1, -0.2, 0.05];
        let px = c.project_camera_space(c.to_camera(p), 64, 48).unwrap();
        let d = c.ray_dir(px, 64, 48);
        let to_p = normalize(sub(p, c.eye));
        assert!(close(d, to_p), "{d:?} vs {to_p:?}");
    }

    #[test]
    fn training_rig_matches_the_reference() {
        let rig = training_rig();
        assert_eq!(rig.len(), 10);
        // First camera: Blender (0, −1, 0) is glTF +Z, the front.
        assert!(close(rig[0].eye, [0.0, 0.0, 2.0]));
        // Diagonals sit at elevation 35.26°.
        let e = (rig[4].eye[1] / 2.0).asin().to_degrees();
        assert!((e - 35.26).abs() < 0.01, "{e}");
        assert!((lens_fov(50.0, 32.0).to_degrees() - 35.489).abs() < 1e-2);
    }
}
