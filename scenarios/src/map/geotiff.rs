//! A GeoTIFF writer for the maps: a baseline TIFF 6.0 of 8-bit RGBA (the alpha band marks
//! where no image saw the ground, `ExtraSamples` = unassociated alpha), Deflate-compressed
//! strips with horizontal differencing (`Predictor` 2), and the GeoTIFF 1.0 tags of a
//! north-aligned raster in WGS84 geographic coordinates (EPSG:4326): `ModelTiepointTag`
//! ties the top-left corner of the top-left pixel to its longitude and latitude,
//! `ModelPixelScaleTag` gives a pixel's size in degrees, `GeoKeyDirectoryTag` says
//! geographic, pixel-is-area, EPSG 4326. GDAL and rasterio read it (tests/py/test_map.py).
//!
//! Why EPSG:4326 and not UTM: the map is built north-aligned on a latitude-longitude grid
//! (`copilot::mapping::mosaic`), which is what KML's `GroundOverlay` wants too; a UTM grid
//! is turned from true north by the meridian convergence (1.8 degrees at the rubble
//! field), so a north-aligned map is not aligned with it.

use anyhow::{Context, Result};
use copilot::mapping::GeoGrid;
use std::io::Write;

/// TIFF field types.
const SHORT: u16 = 3;
const LONG: u16 = 4;
const DOUBLE: u16 = 12;
/// Rows per strip.
const ROWS_PER_STRIP: usize = 64;

/// One IFD entry's value.
enum Value {
    Short(Vec<u16>),
    Long(Vec<u32>),
    Double(Vec<f64>),
}

impl Value {
    fn bytes(&self) -> (u16, u32, Vec<u8>) {
        match self {
            Value::Short(v) => (SHORT, v.len() as u32, v.iter().flat_map(|x| x.to_le_bytes()).collect()),
            Value::Long(v) => (LONG, v.len() as u32, v.iter().flat_map(|x| x.to_le_bytes()).collect()),
            Value::Double(v) => (DOUBLE, v.len() as u32, v.iter().flat_map(|x| x.to_le_bytes()).collect()),
        }
    }
}

/// The deflated strips of an RGBA image with horizontal differencing.
fn strips(width: usize, rgba: &[u8]) -> Result<Vec<Vec<u8>>> {
    let mut out = Vec::new();
    for rows in rgba.chunks(ROWS_PER_STRIP * width * 4) {
        let mut diff = rows.to_vec();
        for row in diff.chunks_mut(width * 4) {
            for x in (1..width).rev() {
                for c in 0..4 {
                    row[x * 4 + c] = row[x * 4 + c].wrapping_sub(row[(x - 1) * 4 + c]);
                }
            }
        }
        let mut z = flate2::write::ZlibEncoder::new(Vec::new(), flate2::Compression::new(6));
        z.write_all(&diff).context("compressing a strip")?;
        out.push(z.finish().context("compressing a strip")?);
    }
    Ok(out)
}

/// The GeoTIFF file of an RGBA map on `grid`.
pub fn encode(grid: &GeoGrid, rgba: &[u8]) -> Result<Vec<u8>> {
    let (w, h) = (grid.width, grid.height);
    anyhow::ensure!(rgba.len() == w * h * 4 && w > 0 && h > 0, "a {w} x {h} map needs {} RGBA bytes", w * h * 4);
    let strips = strips(w, rgba)?;
    let mut file = b"II*\0\0\0\0\0".to_vec();
    let mut strip_offsets = Vec::with_capacity(strips.len());
    for s in &strips {
        strip_offsets.push(file.len() as u32);
        file.extend_from_slice(s);
    }
    let geokeys: Vec<u16> = vec![
        1, 1, 0, 3, // version 1.1.0, three keys
        1024, 0, 1, 2, // GTModelTypeGeoKey: geographic
        1025, 0, 1, 1, // GTRasterTypeGeoKey: pixel is area
        2048, 0, 1, 4326, // GeographicTypeGeoKey: WGS 84
    ];
    let entries: Vec<(u16, Value)> = vec![
        (256, Value::Long(vec![w as u32])),
        (257, Value::Long(vec![h as u32])),
        (258, Value::Short(vec![8; 4])),
        (259, Value::Short(vec![8])), // Adobe Deflate
        (262, Value::Short(vec![2])), // RGB
        (273, Value::Long(strip_offsets)),
        (277, Value::Short(vec![4])),
        (278, Value::Long(vec![ROWS_PER_STRIP as u32])),
        (279, Value::Long(strips.iter().map(|s| s.len() as u32).collect())),
        (284, Value::Short(vec![1])),    // chunky
        (317, Value::Short(vec![2])),    // horizontal differencing
        (338, Value::Short(vec![2])),    // unassociated alpha
        (339, Value::Short(vec![1; 4])), // unsigned integers
        (33550, Value::Double(vec![grid.dlon_deg, grid.dlat_deg, 0.0])),
        (33922, Value::Double(vec![0.0, 0.0, 0.0, grid.west_deg, grid.north_deg, 0.0])),
        (34735, Value::Short(geokeys)),
    ];
    // Values longer than four bytes go before the IFD, word-aligned.
    let mut fields = Vec::with_capacity(entries.len());
    for (tag, v) in &entries {
        let (kind, count, bytes) = v.bytes();
        let value = if bytes.len() <= 4 {
            let mut b = [0u8; 4];
            b[..bytes.len()].copy_from_slice(&bytes);
            u32::from_le_bytes(b)
        } else {
            if file.len() % 2 == 1 {
                file.push(0);
            }
            let at = file.len() as u32;
            file.extend_from_slice(&bytes);
            at
        };
        fields.push((*tag, kind, count, value));
    }
    if file.len() % 2 == 1 {
        file.push(0);
    }
    let ifd = file.len() as u32;
    anyhow::ensure!(file.len() < u32::MAX as usize - 4096, "the map is too large for a classic TIFF (4 GiB)");
    file[4..8].copy_from_slice(&ifd.to_le_bytes());
    file.extend_from_slice(&(fields.len() as u16).to_le_bytes());
    for (tag, kind, count, value) in fields {
        file.extend_from_slice(&tag.to_le_bytes());
        file.extend_from_slice(&kind.to_le_bytes());
        file.extend_from_slice(&count.to_le_bytes());
        file.extend_from_slice(&value.to_le_bytes());
    }
    file.extend_from_slice(&0u32.to_le_bytes());
    Ok(file)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_tiff_decodes_to_the_same_pixels() {
        let grid =
            GeoGrid { north_deg: 50.2, west_deg: 5.3, dlat_deg: 1e-6, dlon_deg: 1.5e-6, width: 150, height: 130 };
        let rgba: Vec<u8> = (0..150 * 130 * 4).map(|i| ((i * 7919) % 251) as u8).collect();
        let bytes = encode(&grid, &rgba).expect("encoded");
        let img =
            image::load_from_memory_with_format(&bytes, image::ImageFormat::Tiff).expect("a TIFF decoder reads it");
        assert_eq!((img.width(), img.height()), (150, 130));
        assert_eq!(img.to_rgba8().into_raw(), rgba);
        assert!(encode(&grid, &rgba[4..]).is_err());
    }
}
