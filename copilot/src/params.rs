//! The victim search's parameters as MAVLink parameters of the copilot's component
//! (MAV_COMP_ID_ONBOARD_COMPUTER, 191): the thesis tuned them live with ROS's
//! dynamic_reconfigure; here a stock ground station lists and changes them in flight
//! (QGroundControl's parameter editor for component 191, MAVProxy's `param` with
//! `param fetch` for component 191, pymavlink's PARAM_SET to it). The autopilot routes the
//! requests to the companion link and the answers back (its routing, in `flight`).
//!
//! Names are at most 16 characters, `TH_` for the thermal search, grouped by the tables of
//! [`SearchParams`] (`TH_NORM_*` normalization, `TH_DET_*` the detector, `TH_IMG_*` the image
//! tracker, `TH_GEO_*` georeferencing, `TH_WLD_*` the world tracker), then `RS_*` for the
//! rescue ([`RescueParams`]) when one is configured (a change takes effect at its next
//! step). Every value travels as a REAL32 (integers and flags as their value: 0 or 1 for a
//! flag; the normalization mode 0 fixed, 1 adaptive; RS_TARGET 0 isolated, 1 most seen). A
//! PARAM_SET is applied only when the whole table stays valid ([`Tuning::problem`]); either
//! way the answer is a PARAM_VALUE with the value in force, and a refusal is also said as a
//! STATUSTEXT naming the reason (ArduPilot's way).

use crate::mission::RescueParams;
use crate::thermal::SearchParams;
use crate::thermal::normalize::NormalizationMode;

/// What the parameters tune.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Tuning {
    /// The victim search's parameters.
    pub search: SearchParams,
    /// The rescue's (its `RS_*` parameters are listed only when a rescue is configured).
    pub rescue: RescueParams,
}

impl Tuning {
    /// What is wrong, naming the table, if anything.
    pub fn problem(&self) -> Option<String> {
        self.search.problem().or_else(|| self.rescue.problem().map(|p| format!("rescue: {p}")))
    }
}

/// One parameter: its name, how to read it, how to write it.
pub struct ParamDef {
    /// MAVLink name (at most 16 characters).
    pub name: &'static str,
    /// Its value in `p`.
    pub get: fn(&Tuning) -> f64,
    /// Sets it in `p` (the value finite; integers rounded, flags non-zero).
    pub set: fn(&mut Tuning, f64),
}

fn uint(v: f64) -> u32 {
    v.round().clamp(0.0, u32::MAX as f64) as u32
}

/// A real-valued parameter at a field path of [`Tuning`].
macro_rules! real {
    ($name:literal, $($f:ident).+) => {
        ParamDef { name: $name, get: |p| p.$($f).+, set: |p, v| p.$($f).+ = v }
    };
}

/// A whole-number parameter (rounded, at least 0) at a `u32` field path.
macro_rules! whole {
    ($name:literal, $($f:ident).+) => {
        ParamDef { name: $name, get: |p| f64::from(p.$($f).+), set: |p, v| p.$($f).+ = uint(v) }
    };
}

/// A count of the thermal camera (rounded, 0..=65535) at a `u16` field path.
macro_rules! counts {
    ($name:literal, $($f:ident).+) => {
        ParamDef {
            name: $name,
            get: |p| f64::from(p.$($f).+),
            set: |p, v| p.$($f).+ = v.round().clamp(0.0, 65535.0) as u16,
        }
    };
}

/// A flag (0 or 1; any non-zero value sets it) at a `bool` field path.
macro_rules! flag {
    ($name:literal, $($f:ident).+) => {
        ParamDef { name: $name, get: |p| f64::from(u8::from(p.$($f).+)), set: |p, v| p.$($f).+ = v != 0.0 }
    };
}

/// Every parameter, in index order.
pub const PARAMS: &[ParamDef] = &[
    ParamDef {
        name: "TH_NORM_MODE",
        get: |p| f64::from(u8::from(p.search.normalization.mode == NormalizationMode::Adaptive)),
        set: |p, v| {
            p.search.normalization.mode = if v >= 0.5 { NormalizationMode::Adaptive } else { NormalizationMode::Fixed }
        },
    },
    counts!("TH_NORM_LOW", search.normalization.lowest),
    counts!("TH_NORM_HIGH", search.normalization.highest),
    real!("TH_NORM_BOOST", search.normalization.contrast_booster),
    real!("TH_NORM_MINDLT", search.normalization.min_delta),
    whole!("TH_DET_SMOOTH", search.detector.smoothing_factor),
    ParamDef {
        name: "TH_DET_THRESH",
        get: |p| f64::from(p.search.detector.intensity_threshold),
        set: |p, v| p.search.detector.intensity_threshold = v.round().clamp(0.0, 255.0) as u8,
    },
    whole!("TH_DET_DILATE", search.detector.dilating_factor),
    whole!("TH_DET_MINSIZE", search.detector.min_object_size),
    whole!("TH_DET_MAXSIZE", search.detector.max_object_size),
    real!("TH_DET_MINALT", search.detector.minimum_altitude_m),
    flag!("TH_DET_BORDER", search.detector.reject_border_blobs),
    real!("TH_IMG_GATE", search.image_tracker.maximum_pixel_distance),
    whole!("TH_IMG_LIFE", search.image_tracker.minimum_object_lifetime),
    whole!("TH_IMG_MISSED", search.image_tracker.maximum_missed_frames),
    real!("TH_GEO_PXSIG", search.georef.pixel_sigma_px),
    real!("TH_GEO_PLSIG", search.georef.plane_sigma_m),
    real!("TH_GEO_MINDEP", search.georef.min_depression_deg),
    real!("TH_GEO_MAXRNG", search.georef.max_range_m),
    real!("TH_WLD_DIST", search.world_tracker.maximum_relative_distance_m),
    real!("TH_WLD_SIGP", search.world_tracker.sigma_p),
    real!("TH_WLD_SIGN", search.world_tracker.sigma_n),
    real!("TH_WLD_V0SIG", search.world_tracker.initial_speed_sigma_mps),
    real!("TH_WLD_VMAX", search.world_tracker.maximum_speed_mps),
    whole!("TH_WLD_MINUPD", search.world_tracker.minimum_updates),
    counts!("TH_WLD_MINPK", search.world_tracker.minimum_peak_counts),
    counts!("TH_WLD_MAXPK", search.world_tracker.maximum_peak_counts),
    flag!("TH_WLD_HOFS", search.world_tracker.height_offset),
    real!("TH_WLD_HOFSIG", search.world_tracker.height_offset_sigma_m),
];

/// The rescue's parameters ([`RescueParams`]), after [`PARAMS`] when a rescue is configured.
pub const RESCUE_PARAMS: &[ParamDef] = &[
    ParamDef {
        name: "RS_TARGET",
        get: |p| f64::from(u8::from(p.rescue.target == crate::mission::TargetChoice::MostSeen)),
        set: |p, v| {
            use crate::mission::TargetChoice;
            p.rescue.target = if v >= 0.5 { TargetChoice::MostSeen } else { TargetChoice::Isolated }
        },
    },
    real!("RS_DROP_HGT", rescue.drop_height_m),
    real!("RS_ACCEPT", rescue.accept_m),
    real!("RS_SETTLE", rescue.settle_s),
    real!("RS_OVER_TMO", rescue.over_timeout_s),
    real!("RS_WATCH", rescue.watch_s),
    real!("RS_RECENT", rescue.recent_s),
    real!("RS_REACQUIRE", rescue.reacquire_m),
    real!("RS_CLEAR", rescue.clearance_m),
    flag!("RS_TRACK", rescue.tracking),
    real!("RS_CLUSTER", rescue.cluster_m),
    real!("RS_TRK_SHORT", rescue.tracking_short_m),
    real!("RS_TRK_TMO", rescue.tracking_timeout_s),
];

/// The component's parameters, in index order: the search's, then the rescue's when one is
/// configured.
pub fn table(with_rescue: bool) -> Vec<&'static ParamDef> {
    let rescue = if with_rescue { RESCUE_PARAMS } else { &[] };
    PARAMS.iter().chain(rescue).collect()
}

/// Sets `d` in `p` to `value` when the whole of `p` stays valid; the reason otherwise.
pub fn set(p: &mut Tuning, d: &ParamDef, value: f64) -> Result<(), String> {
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
        let all = table(true);
        let names: std::collections::BTreeSet<_> = all.iter().map(|d| d.name).collect();
        assert_eq!((names.len(), table(false).len()), (all.len(), PARAMS.len()));
        assert!(all.iter().all(|d| d.name.len() <= 16));
        let named = |n: &str| *all.iter().find(|d| d.name == n).expect("a parameter");
        let mut p = Tuning::default();
        set(&mut p, named("TH_DET_THRESH"), 180.4).expect("a threshold");
        assert_eq!(p.search.detector.intensity_threshold, 180);
        assert_eq!((named("TH_DET_THRESH").get)(&p), 180.0);
        let err = set(&mut p, named("TH_DET_SMOOTH"), 0.0).expect_err("SmoothingFactor 0");
        assert!(err.starts_with("TH_DET_SMOOTH: detector: smoothing_factor"), "{err}");
        assert_eq!(p.search.detector.smoothing_factor, SearchParams::default().detector.smoothing_factor);
        assert!(set(&mut p, named("TH_DET_SMOOTH"), f64::NAN).is_err());
        set(&mut p, named("TH_WLD_SIGP"), 0.05).expect("sigma_p");
        assert_eq!(p.search.world_tracker.sigma_p, 0.05);
        set(&mut p, named("RS_DROP_HGT"), 8.0).expect("a drop height");
        assert_eq!(p.rescue.drop_height_m, 8.0);
        let err = set(&mut p, named("RS_DROP_HGT"), 0.1).expect_err("too low");
        assert!(err.starts_with("RS_DROP_HGT: rescue: drop_height_m"), "{err}");
        for d in &all {
            let mut q = Tuning::default();
            let v = (d.get)(&q);
            set(&mut q, d, v).unwrap_or_else(|e| panic!("{}: its own default refused: {e}", d.name));
            assert_eq!(q, Tuning::default(), "{}", d.name);
        }
    }
}
