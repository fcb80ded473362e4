//! The material table: emissivity, temperature model, visible colour and near-infrared
//! (laser) reflectance per material.

use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;

/// Thermal and visible properties of one material (see `assets/thermal/materials.toml`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Material {
    /// 8-14 um normal emissivity.
    pub emissivity: f64,
    /// Water: angular emissivity and the environment's water temperature.
    #[serde(default)]
    pub water: bool,
    /// A constant temperature, C, overriding the model.
    #[serde(default)]
    pub fixed_c: Option<f64>,
    /// Offset from the ambient air, K.
    pub offset_k: f64,
    /// Solar heating at full sun, K.
    pub solar_k: f64,
    /// Clear-night cooling (or warming, for stored heat), K.
    pub night_k: f64,
    /// RGB albedo, 0-255.
    pub rgb: [u8; 3],
    /// RGB texture contrast, 0-1.
    pub texture: f64,
    /// Diffuse reflectance at the laser scanners' 905 nm, 0-1.
    #[serde(default = "default_laser_reflectance")]
    pub laser_reflectance: f64,
}

fn default_laser_reflectance() -> f64 {
    0.3
}

/// The material table, by name (sorted).
#[derive(Debug, Clone, PartialEq)]
pub struct Materials(pub BTreeMap<String, Material>);

impl Materials {
    /// The shipped table, `assets/thermal/materials.toml`.
    pub fn shipped() -> Materials {
        match toml::from_str(include_str!("../../../assets/thermal/materials.toml")) {
            Ok(m) => Materials(m),
            Err(e) => panic!("assets/thermal/materials.toml is part of the build and must parse: {e}"),
        }
    }

    /// A material by name, falling back to `default`.
    pub fn get(&self, name: &str) -> Material {
        self.0.get(name).or_else(|| self.0.get("default")).cloned().unwrap_or(Material {
            emissivity: 0.93,
            water: false,
            fixed_c: None,
            offset_k: 0.0,
            solar_k: 8.0,
            night_k: -2.0,
            rgb: [128, 128, 128],
            texture: 0.3,
            laser_reflectance: default_laser_reflectance(),
        })
    }
}
