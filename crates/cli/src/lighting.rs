//! Light and view specifications as written on the command line.

use std::path::PathBuf;

use anyhow::{Result, bail};
use matany_render::env::{Environment, EquirectMap};
use matany_render::{Camera, Light, Lighting, ViewSet};

use crate::common::BadInput;

/// Lighting flags shared by `render` and `preview`.
#[derive(clap::Args, Clone, Debug)]
pub struct LightArgs {
    /// A light, repeatable. Units are those of the normalized object (longest side 1) and
    /// Blender's watts: `point:X,Y,Z:WATTS[:RADIUS]`, `area:X,Y,Z:SIZE:WATTS` (facing the
    /// object), `white:STRENGTH` (uniform world), `studio` (the default: a key light and a
    /// dim white world), `none`.
    #[arg(long = "light", value_name = "SPEC")]
    pub lights: Vec<String>,
    /// An equirectangular HDR environment (Radiance .hdr or OpenEXR).
    #[arg(long, value_name = "FILE")]
    pub env: Option<PathBuf>,
    /// Multiplier on the environment map.
    #[arg(long, default_value_t = 1.0)]
    pub env_strength: f32,
    /// Rotation of the environment map about +Y, degrees.
    #[arg(long, default_value_t = 0.0)]
    pub env_rotation: f32,
    /// Disable shadows from point and area lights.
    #[arg(long)]
    pub no_shadows: bool,
    /// Light samples per pixel for area and soft point lights.
    #[arg(long, default_value_t = 16)]
    pub light_samples: u32,
}

fn bad(msg: String) -> anyhow::Error {
    anyhow::Error::new(BadInput(msg))
}

fn floats(s: &str, n: usize, what: &str) -> Result<Vec<f32>> {
    let v: Vec<f32> = s.split(',').map(|t| t.trim().parse::<f32>().map_err(|_| bad(format!("{what}: {t:?} is not a number")))).collect::<Result<_>>()?;
    if v.len() != n || v.iter().any(|x| !x.is_finite()) {
        return Err(bad(format!("{what}: expected {n} finite numbers, got {s:?}")));
    }
    Ok(v)
}

fn number(s: &str, what: &str) -> Result<f32> {
    let v = floats(s, 1, what)?[0];
    if v < 0.0 {
        return Err(bad(format!("{what}: must not be negative")));
    }
    Ok(v)
}

impl LightArgs {
    /// Builds the lighting; `max_env_pixels` bounds the HDR map.
    pub fn lighting(&self, max_env_pixels: u64) -> Result<Lighting> {
        let mut lighting = Lighting { shadows: !self.no_shadows, light_samples: self.light_samples.clamp(1, 1024), ..Lighting::default() };
        let specs: Vec<&str> = if self.lights.is_empty() && self.env.is_none() { vec!["studio"] } else { self.lights.iter().map(String::as_str).collect() };
        for spec in specs {
            let parts: Vec<&str> = spec.split(':').collect();
            match parts.as_slice() {
                ["none"] => {}
                ["studio"] => {
                    lighting.lights.push(Light::Point { position: [1.2, 1.8, 2.0], power: 300.0, color: [1.0; 3], radius: 0.1 });
                    lighting.environment.get_or_insert(Environment::uniform([1.0; 3], 0.35));
                }
                ["white", s] => lighting.environment = Some(Environment::uniform([1.0; 3], number(s, "white strength")?)),
                ["point", p, w] | ["point", p, w, _] => {
                    let p = floats(p, 3, "point light position")?;
                    let radius = if parts.len() == 4 { number(parts[3], "point light radius")? } else { 0.0 };
                    lighting.lights.push(Light::Point { position: [p[0], p[1], p[2]], power: number(w, "point light watts")?, color: [1.0; 3], radius });
                }
                ["area", p, size, w] => {
                    let p = floats(p, 3, "area light position")?;
                    lighting.lights.push(Light::area_facing([p[0], p[1], p[2]], [0.0; 3], number(size, "area light size")?, number(w, "area light watts")?));
                }
                _ => bail!(bad(format!("unknown light {spec:?}: see `--help` for the forms"))),
            }
        }
        if let Some(path) = &self.env {
            let map = EquirectMap::open(path, max_env_pixels).map_err(|e| bad(e.to_string()))?;
            let mut env = Environment::from_map(map, self.env_strength);
            env.rotation = self.env_rotation.to_radians();
            lighting.environment = Some(env);
        }
        Ok(lighting)
    }
}

/// Parses `--views`: a reference set name, `rig` (the training cameras), or `AZ,EL;AZ,EL…`.
pub fn parse_views(s: &str) -> Result<Vec<Camera>> {
    if let Some(set) = ViewSet::parse(s) {
        return Ok(set.cameras());
    }
    if s.eq_ignore_ascii_case("rig") {
        return Ok(matany_render::camera::training_rig());
    }
    s.split(';')
        .map(|v| {
            let ae = floats(v, 2, "view (AZIMUTH,ELEVATION in degrees)")?;
            Ok(Camera::orbit(ae[0], ae[1], matany_render::camera::REFERENCE_DISTANCE, matany_render::camera::reference_fov()))
        })
        .collect()
}
