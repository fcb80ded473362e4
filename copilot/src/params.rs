//! The victim search's parameters as MAVLink parameters of the copilot's component
//! (MAV_COMP_ID_ONBOARD_COMPUTER, 191): the thesis tuned them live with ROS's
//! dynamic_reconfigure; here a stock ground station lists and changes them in flight
//! (QGroundControl's parameter editor for component 191, MAVProxy's `param` with
//! `param fetch` for component 191, pymavlink's PARAM_SET to it). The autopilot routes the
//! requests to the companion link and the answers back (its routing, in `flight`).
//!
//! Names are at most 16 characters, `TH_` for the thermal search, grouped by the tables of
//! [`SearchParams`] (`TH_NORM_*` normalization, `TH_DET_*` the detector, `TH_IMG_*` the image
//! tracker, `TH_GEO_*` georeferencing, `TH_WLD_*` the world tracker). Every value travels as
//! a REAL32 (integers and flags as their value: 0 or 1 for a flag; the normalization mode 0
//! fixed, 1 adaptive). A PARAM_SET is applied only when the whole table stays valid
//! ([`SearchParams::problem`]); either way the answer is a PARAM_VALUE with the value in
//! force, and a refusal is also said as a STATUSTEXT naming the reason (ArduPilot's way).

use crate::thermal::SearchParams;
use crate::thermal::normalize::NormalizationMode;

/// One parameter: its name, how to read it, how to write it.
pub struct ParamDef {
    /// MAVLink name (at most 16 characters).
    pub name: &'static str,
    /// Its value in `p`.
    pub get: fn(&SearchParams) -> f64,
    /// Sets it in `p` (the value finite; integers rounded, flags non-zero).
    pub set: fn(&mut SearchParams, f64),
}

fn uint(v: f64) -> u32 {
    v.round().clamp(0.0, u32::MAX as f64) as u32
}

/// Every parameter, in index order.
pub const PARAMS: &[ParamDef] = &[
    ParamDef {
        name: "TH_NORM_MODE",
        get: |p| f64::from(u8::from(p.normalization.mode == NormalizationMode::Adaptive)),
        set: |p, v| {
            p.normalization.mode = if v >= 0.5 { NormalizationMode::Adaptive } else { NormalizationMode::Fixed }
        },
    },
    ParamDef {
        name: "TH_NORM_LOW",
        get: |p| f64::from(p.normalization.lowest),
        set: |p, v| p.normalization.lowest = v.round().clamp(0.0, 65535.0) as u16,
    },
    ParamDef {
        name: "TH_NORM_HIGH",
        get: |p| f64::from(p.normalization.highest),
        set: |p, v| p.normalization.highest = v.round().clamp(0.0, 65535.0) as u16,
    },
    ParamDef {
        name: "TH_NORM_BOOST",
        get: |p| p.normalization.contrast_booster,
        set: |p, v| p.normalization.contrast_booster = v,
    },
    ParamDef { name: "TH_NORM_MINDLT", get: |p| p.normalization.min_delta, set: |p, v| p.normalization.min_delta = v },
    ParamDef {
        name: "TH_DET_SMOOTH",
        get: |p| f64::from(p.detector.smoothing_factor),
        set: |p, v| p.detector.smoothing_factor = uint(v),
    },
    ParamDef {
        name: "TH_DET_THRESH",
        get: |p| f64::from(p.detector.intensity_threshold),
        set: |p, v| p.detector.intensity_threshold = v.round().clamp(0.0, 255.0) as u8,
    },
    ParamDef {
        name: "TH_DET_DILATE",
        get: |p| f64::from(p.detector.dilating_factor),
        set: |p, v| p.detector.dilating_factor = uint(v),
    },
    ParamDef {
        name: "TH_DET_MINSIZE",
        get: |p| f64::from(p.detector.min_object_size),
        set: |p, v| p.detector.min_object_size = uint(v),
    },
    ParamDef {
        name: "TH_DET_MAXSIZE",
        get: |p| f64::from(p.detector.max_object_size),
        set: |p, v| p.detector.max_object_size = uint(v),
    },
    ParamDef {
        name: "TH_DET_MINALT",
        get: |p| p.detector.minimum_altitude_m,
        set: |p, v| p.detector.minimum_altitude_m = v,
    },
    ParamDef {
        name: "TH_DET_BORDER",
        get: |p| f64::from(u8::from(p.detector.reject_border_blobs)),
        set: |p, v| p.detector.reject_border_blobs = v != 0.0,
    },
    ParamDef {
        name: "TH_IMG_GATE",
        get: |p| p.image_tracker.maximum_pixel_distance,
        set: |p, v| p.image_tracker.maximum_pixel_distance = v,
    },
    ParamDef {
        name: "TH_IMG_LIFE",
        get: |p| f64::from(p.image_tracker.minimum_object_lifetime),
        set: |p, v| p.image_tracker.minimum_object_lifetime = uint(v),
    },
    ParamDef {
        name: "TH_IMG_MISSED",
        get: |p| f64::from(p.image_tracker.maximum_missed_frames),
        set: |p, v| p.image_tracker.maximum_missed_frames = uint(v),
    },
    ParamDef { name: "TH_GEO_PXSIG", get: |p| p.georef.pixel_sigma_px, set: |p, v| p.georef.pixel_sigma_px = v },
    ParamDef { name: "TH_GEO_PLSIG", get: |p| p.georef.plane_sigma_m, set: |p, v| p.georef.plane_sigma_m = v },
    ParamDef {
        name: "TH_GEO_MINDEP",
        get: |p| p.georef.min_depression_deg,
        set: |p, v| p.georef.min_depression_deg = v,
    },
    ParamDef { name: "TH_GEO_MAXRNG", get: |p| p.georef.max_range_m, set: |p, v| p.georef.max_range_m = v },
    ParamDef {
        name: "TH_WLD_DIST",
        get: |p| p.world_tracker.maximum_relative_distance_m,
        set: |p, v| p.world_tracker.maximum_relative_distance_m = v,
    },
    ParamDef { name: "TH_WLD_SIGP", get: |p| p.world_tracker.sigma_p, set: |p, v| p.world_tracker.sigma_p = v },
    ParamDef { name: "TH_WLD_SIGN", get: |p| p.world_tracker.sigma_n, set: |p, v| p.world_tracker.sigma_n = v },
    ParamDef {
        name: "TH_WLD_V0SIG",
        get: |p| p.world_tracker.initial_speed_sigma_mps,
        set: |p, v| p.world_tracker.initial_speed_sigma_mps = v,
    },
    ParamDef {
        name: "TH_WLD_MINUPD",
        get: |p| f64::from(p.world_tracker.minimum_updates),
        set: |p, v| p.world_tracker.minimum_updates = uint(v),
    },
];

/// The index of the parameter called `name`.
pub fn index_of(name: &str) -> Option<usize> {
    PARAMS.iter().position(|d| d.name == name)
}

/// Sets parameter `i` of `p` to `value` when the table stays valid; the reason otherwise.
pub fn set(p: &mut SearchParams, i: usize, value: f64) -> Result<(), String> {
    let d = PARAMS.get(i).ok_or_else(|| format!("no parameter {i}"))?;
    if !value.is_finite() {
        return Err(format!("{}: {value} is not a number", d.name));
    }
    let mut candidate = *p;
    (d.set)(&mut candidate, value);
    if let Some(why) = candidate.problem() {
        return Err(format!("{}: {why}", d.name));
    }
    *p = candidate;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Every name fits MAVLink's 16 characters and is unique; each parameter reads back what
    /// was set, and a value that breaks its table is refused and leaves it as it was.
    #[test]
    fn every_parameter_reads_back_and_a_bad_value_is_refused() {
        let names: std::collections::BTreeSet<_> = PARAMS.iter().map(|d| d.name).collect();
        assert_eq!(names.len(), PARAMS.len());
        assert!(PARAMS.iter().all(|d| d.name.len() <= 16 && d.name.starts_with("TH_")));
        let mut p = SearchParams::default();
        let t = index_of("TH_DET_THRESH").expect("threshold");
        set(&mut p, t, 180.4).expect("a threshold");
        assert_eq!(p.detector.intensity_threshold, 180);
        assert_eq!((PARAMS[t].get)(&p), 180.0);
        let s = index_of("TH_DET_SMOOTH").expect("smoothing");
        let err = set(&mut p, s, 0.0).expect_err("SmoothingFactor 0");
        assert!(err.starts_with("TH_DET_SMOOTH: detector: smoothing_factor"), "{err}");
        assert_eq!(p.detector.smoothing_factor, SearchParams::default().detector.smoothing_factor);
        assert!(set(&mut p, s, f64::NAN).is_err());
        let sigma = index_of("TH_WLD_SIGP").expect("sigma_p");
        set(&mut p, sigma, 0.05).expect("sigma_p");
        assert_eq!(p.world_tracker.sigma_p, 0.05);
        for (i, d) in PARAMS.iter().enumerate() {
            let mut q = SearchParams::default();
            let v = (d.get)(&q);
            set(&mut q, i, v).unwrap_or_else(|e| panic!("{}: its own default refused: {e}", d.name));
            assert_eq!(q, SearchParams::default(), "{}", d.name);
        }
    }
}
