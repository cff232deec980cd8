//! Light sources with Blender's units, so that the supplement's lighting recipe (point lights
//! of 900–2400 W at 4–5 m, area lights of 1000–2000 W, world strength 0.5–3) means here what
//! it meant in the reference's Cycles renders.
//!
//! - Point light of power P watts: radiant intensity I = P / (4π) W/sr (Cycles converts a
//!   point light's "Power" this way), so irradiance at distance d is I cos θ / d².
//! - Area light of power P on a one-sided rectangle of area A: Lambertian emission with
//!   radiance L = P / (π A).
//! - World: uniform radiance `strength` (or an HDR map times `strength`).

use std::f32::consts::PI;

use crate::env::Environment;
use crate::math::{Vec3, cross, length, normalize, scale, sub};

/// A light.
#[derive(Clone, Debug, PartialEq)]
pub enum Light {
    /// A spherical point light (radius 0: a true point).
    Point {
        /// Position.
        position: Vec3,
        /// Power in watts (Blender's "Power").
        power: f32,
        /// Linear RGB colour (white = [1, 1, 1]).
        color: Vec3,
        /// Radius ("soft size") for soft shadows.
        radius: f32,
    },
    /// A rectangular area light emitting from one side.
    Area {
        /// Centre.
        center: Vec3,
        /// Unit direction the light faces (emits toward).
        facing: Vec3,
        /// Half-extent along the rectangle's first edge (a vector in its plane).
        half_u: Vec3,
        /// Half-extent along the second edge.
        half_v: Vec3,
        /// Power in watts.
        power: f32,
        /// Linear RGB colour.
        color: Vec3,
    },
}

impl Light {
    /// A point light of `power` watts at `position`.
    pub fn point(position: Vec3, power: f32) -> Light {
        Light::Point { position, power, color: [1.0; 3], radius: 0.0 }
    }

    /// A square area light of side `size` at `center`, facing `target`.
    pub fn area_facing(center: Vec3, target: Vec3, size: f32, power: f32) -> Light {
        let facing = normalize(sub(target, center));
        let (t, b) = crate::math::basis(facing);
        Light::Area { center, facing, half_u: scale(t, 0.5 * size), half_v: scale(b, 0.5 * size), power, color: [1.0; 3] }
    }

    /// Radiant intensity of a point light per unit colour, I = P / 4π.
    pub fn point_intensity(power: f32) -> f32 {
        power / (4.0 * PI)
    }

    /// Emitted radiance of an area light, L = P / (π A).
    pub fn area_radiance(power: f32, half_u: Vec3, half_v: Vec3) -> f32 {
        let area = 4.0 * length(cross(half_u, half_v));
        power / (PI * area.max(1e-12))
    }
}

/// Everything that lights a scene.
#[derive(Clone, Debug)]
pub struct Lighting {
    /// Discrete lights.
    pub lights: Vec<Light>,
    /// The world (None: black).
    pub environment: Option<Environment>,
    /// Whether discrete lights cast shadows (ray cast against the mesh).
    pub shadows: bool,
    /// Light samples per pixel for area lights and soft point lights.
    pub light_samples: u32,
}

impl Default for Lighting {
    fn default() -> Self {
        Lighting { lights: Vec::new(), environment: None, shadows: true, light_samples: 16 }
    }
}
