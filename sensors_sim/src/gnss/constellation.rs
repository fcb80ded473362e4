//! Physical constants and time scales of the signal model (IS-GPS-200 values).

/// Earth's gravitational parameter (WGS84 GPS value), m^3/s^2.
pub const MU_M3_S2: f64 = 3.986_005e14;
/// Earth rotation rate, rad/s.
pub const OMEGA_E_RAD_S: f64 = 7.292_115_146_7e-5;
/// Speed of light, m/s.
pub const C_MPS: f64 = 299_792_458.0;
/// GPS L1 (and Galileo E1) carrier frequency, Hz.
pub const L1_HZ: f64 = 1_575.42e6;
/// L1 carrier wavelength, m.
pub const LAMBDA_L1_M: f64 = C_MPS / L1_HZ;
/// C/A code chip length, m.
pub const CHIP_M: f64 = C_MPS / 1.023e6;
/// Unix time of the GPS epoch, 1980-01-06 00:00 UTC.
pub const GPS_EPOCH_UNIX_S: f64 = 315_964_800.0;
/// GPS time minus UTC since 2017-01-01 (the scenarios' dates), s.
pub const GPS_MINUS_UTC_S: f64 = 18.0;

/// GPS seconds (since the GPS epoch) of a Unix (UTC) time.
pub fn gps_from_unix_s(unix_s: f64) -> f64 {
    unix_s - GPS_EPOCH_UNIX_S + GPS_MINUS_UTC_S
}
