//! The navigation filter's configuration (`[copilot.nav]` in a scenario): the copilot's own
//! model of its sensors, as a navigation engineer would write it from the datasheets, never
//! read from the simulator's configuration.

use serde::{Deserialize, Serialize};

/// How GNSS corrects the filter.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum GnssCoupling {
    /// Not used, except for the initial position at alignment (with no barometer or
    /// magnetometer wired either, the filter is then a free inertial navigator).
    Off,
    /// The receiver's fix (its position, with the DOPs scaled to a covariance).
    Loose,
    /// Each satellite's pseudorange and Doppler (thesis 3.6), with the receiver's clock in
    /// the state: the filter keeps correcting with fewer than four satellites.
    #[default]
    Tight,
}

/// Navigation filter settings. Defaults: the ADIS16448 datasheet's noise (Analog Devices,
/// 1 sigma) with bias walks that cover its in-run instability over the filter's horizon,
/// a u-blox-class receiver, an MS5611-class barometer.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct NavConfig {
    /// How GNSS is used.
    pub gnss: GnssCoupling,
    /// Gyro white noise density, rad/s/sqrt(Hz) (datasheet ARW 0.66 deg/sqrt(h) = 1.92e-4).
    pub gyro_noise_rad_s_sqrt_hz: f64,
    /// Accelerometer white noise density, m/s^2/sqrt(Hz) (VRW 0.11 m/s/sqrt(h) = 1.83e-3).
    pub accel_noise_mps2_sqrt_hz: f64,
    /// Gyro bias random walk, rad/s^2/sqrt(Hz): the 14.5 deg/h instability over ~100 s.
    pub gyro_bias_walk_rad_s2_sqrt_hz: f64,
    /// Accelerometer bias random walk, m/s^3/sqrt(Hz): the 0.25 mg instability reached in
    /// ~10 s (a bias with a flat Allan floor, flicker-like, moves by its instability over
    /// any span; a walk fitted to the 100 s level, 3e-4, left the vertical velocity
    /// overconfident: NEES 2.7 per axis over 20 seeds of open_sky, 1.0 with this).
    pub accel_bias_walk_mps3_sqrt_hz: f64,
    /// Accelerometer turn-on bias, 1 sigma, m/s^2 (datasheet: 16 mg).
    pub accel_bias_sigma_mps2: f64,
    /// Gyro scale-factor error, 1 sigma, fraction (the datasheet's 1 % sensitivity
    /// tolerance); estimated, as a constant per axis.
    pub gyro_scale_factor_sigma: f64,
    /// Accelerometer scale-factor error, 1 sigma, fraction (1 %).
    pub accel_scale_factor_sigma: f64,
    /// Time at rest used to level and to take the gyro bias, s.
    pub align_s: f64,
    /// The GNSS antenna in the body frame (FRD) relative to the IMU, m.
    pub gnss_antenna_m: [f64; 3],
    /// Pseudorange thermal noise at 45 dB-Hz, m (it scales with 10^((45 - C/N0) / 20)).
    pub pseudorange_sigma_45dbhz_m: f64,
    /// Pseudorange error that changes from epoch to epoch besides the thermal noise
    /// (multipath of the direct signal), at zenith, m; scaled by 1 / sin(elevation).
    pub pseudorange_sigma_residual_m: f64,
    /// What the broadcast ionosphere model leaves of the zenith delay, 1 sigma, m (a
    /// Klobuchar model removes about half of a 2-10 m daytime delay: 1.4 m for a 3-5 m
    /// one; 2.0 left the vertical position underconfident over 20 seeds).
    pub iono_zenith_sigma_m: f64,
    /// What the troposphere model leaves of the zenith delay, 1 sigma, m.
    pub tropo_zenith_sigma_m: f64,
    /// Correlation time of both residual delays, s.
    pub atmosphere_correlation_s: f64,
    /// A satellite's broadcast orbit and clock error along the line of sight (its
    /// signal-in-space range error), 1 sigma, m (GPS's published SISRE is under 1 m RMS
    /// for most satellites; 1.2 m covers the older ones).
    pub satellite_range_sigma_m: f64,
    /// Correlation time of a satellite's range error, s.
    pub satellite_correlation_s: f64,
    /// The C/N0 a line-of-sight signal has at zenith with this antenna, dB-Hz (a patch
    /// antenna's curve runs linearly in sin(elevation) down to the horizon value).
    pub los_cn0_zenith_dbhz: f64,
    /// The same at the horizon, dB-Hz.
    pub los_cn0_horizon_dbhz: f64,
    /// A signal weaker than the line-of-sight curve by more than this is taken for a
    /// reflection (non-line-of-sight: a wall reflection costs ~10 dB), dB.
    pub nlos_cn0_deficit_db: f64,
    /// Its pseudorange and Doppler noise is multiplied by this (it still helps a little
    /// where nothing else is tracked). 20, measured with `sartwin sweep urban_canyon`: over
    /// seeds 1-8 (horizontal RMSE 1.99 -> 1.66 m, position NEES 6.3 -> 5.2) and over seeds
    /// 9-16, not used to choose it (1.83 -> 1.38 m, NEES 5.2 -> 3.8, inside its 95 %
    /// bounds), against 10; 40 and 100 changed nothing more. Seeds 9-20: 1.53 m, NEES 4.6
    /// (bound 4.5). open_sky and shipwreck have no suspect and are unchanged.
    pub nlos_sigma_scale: f64,
    /// Range-rate noise from the Doppler, m/s. 2.5 cm/s, where the filter is consistent
    /// (`sartwin sweep open_sky` and `urban_canyon`, seeds 1-20: range-rate NIS 0.89 and
    /// 0.78, velocity NEES 2.9 and 3.1, inside their 95 % bounds; open_sky's seeds 21-40,
    /// not used to choose it: 0.91 and 2.8; at 10 cm/s the NIS was 0.08 and 0.07, below
    /// them, and open_sky's velocity NEES 1.85), and the flights meet more of their checks
    /// (open_sky: 14 of 20 seeds against 11 at 10 cm/s; shipwreck, whose victims are
    /// georeferenced with this velocity: every drift within 0.1 m/s in 8 of 8 seeds against
    /// 7). It took two changes to the monitors, which at 2.5 cm/s took every IMU step of
    /// `tests/navigation.rs` for a spoofer: the spoofing monitor's velocity jump must also
    /// be a physical one ([`NavConfig::spoofing_velocity_jump_min_mps`]), and the INS-drift
    /// check reopens the down accelerometer's bias too (a vertical step on a body pitched to
    /// fly shows first horizontally; with only the tilt reopened the filter took it into
    /// tilt, 5.8 deg RMS). (Before the simulated receiver's Doppler had the lever arm's
    /// turn, 0.1 m/s in a turn for the antenna 0.2 m above the centre of mass, a tighter
    /// Doppler also made the spoofing monitor take the turns for a spoofer's jump; since,
    /// no flight of those seeds takes one, nor an INS drift nor an IMU fault.)
    pub doppler_sigma_mps: f64,
    /// Tightly coupled: also fuse each satellite's carrier-phase change between consecutive
    /// epochs ([`super::carrier`], thesis Eq. 3.18-3.20), the receiver's clock projected
    /// out. Off by default: in `open_sky` (seeds 1-20 and 21-40) it takes the velocity's
    /// RMSE from 1.0 / 0.7 / 1.1 cm/s (north, east, down) to 0.85 / 0.6 / 0.9, the velocity
    /// NEES from 2.96 to 3.39 (inside its bounds), the position unchanged; but after a
    /// 0.5 deg/s heading-gyro step (`tests/navigation.rs`'s IMU-fault test) the heading,
    /// reopened by the IMU-fault monitor, swings to 6-13 deg off under the differences'
    /// pull and the magnetometer is excluded (yaw RMSE 6 deg against 1.5 without), so the
    /// monitors are not yet tuned with it. The harm is done in the 18 s before the monitor
    /// finds the step: holding the differences back for 5-20 s after the reopening left
    /// the yaw RMSE at 5.3-5.5 deg.
    pub carrier_phase: bool,
    /// Sigma of one satellite's carrier-phase change over an epoch against the INS's, m:
    /// the phase noise of both epochs (2 mm at 45 dB-Hz each), the carrier's multipath
    /// change, and the INS's own process noise over the interval that the model leaves out.
    pub carrier_sigma_m: f64,
    /// The longest interval between two epochs that is differenced, s.
    pub carrier_max_interval_s: f64,
    /// The fewest satellites whose differences are fused (their clock-free combinations
    /// are one fewer).
    pub carrier_min_satellites: u32,
    /// Lowest elevation of a satellite the filter uses, degrees.
    pub elevation_mask_deg: f64,
    /// Lowest C/N0 of a satellite the filter uses, dB-Hz.
    pub min_cn0_dbhz: f64,
    /// Loose coupling: horizontal sigma per unit HDOP of a standalone fix, m (the vertical
    /// uses the VDOP).
    pub fix_sigma_per_dop_m: f64,
    /// Loose coupling: the same for a DGPS fix, m.
    pub dgps_sigma_per_dop_m: f64,
    /// Loose coupling: sigma of an RTK fixed fix, m.
    pub rtk_sigma_m: f64,
    /// Receiver clock: bias random walk (white frequency noise), m/sqrt(s).
    pub clock_bias_walk_m_sqrt_s: f64,
    /// Receiver clock: drift random walk, m/s/sqrt(s).
    pub clock_drift_walk_mps_sqrt_s: f64,
    /// Barometric height noise, m (MS5611 at OSR 4096: 0.012 mbar, about 10 cm).
    pub baro_sigma_m: f64,
    /// Barometer offset random walk, m/sqrt(s) (weather and temperature drift).
    pub baro_bias_walk_m_sqrt_s: f64,
    /// The down laser's mount in the body frame (FRD) relative to the IMU, m (the
    /// airframe drawing's; the simulator's default mount is the same).
    pub laser_down_position_m: [f64; 3],
    /// The down laser's mount attitude from the body frame, roll, pitch, yaw (ZYX),
    /// degrees; the scan plane is the mount's x-y plane (`[0, -90, 0]`: the centre beam
    /// down, sweeping across the track).
    pub laser_down_rpy_deg: [f64; 3],
    /// Beams used for the height: those within this angle of the vertical, degrees.
    pub laser_nadir_window_deg: f64,
    /// Fewest returns within the window for a height, beams.
    pub laser_min_beams: u32,
    /// The surface below is taken as flat when its returns' spread (the interquartile
    /// range of their depths below the laser over 1.349) is under this, m; a
    /// wider spread (rubble, an edge, a person) gives no height.
    pub laser_flat_m: f64,
    /// Height-above-surface noise, m, besides the returns' spread (the surface's own
    /// roughness within the footprint; the ranges' 1-3 cm noise is smaller).
    pub laser_height_sigma_m: f64,
    /// How far the height of the surface below wanders per square root of the distance
    /// flown, m/sqrt(m) (gentle terrain; a step beyond the gate is a new surface, taken
    /// again from the scan).
    pub ground_walk_m_sqrt_m: f64,
    /// Magnetic heading noise, degrees. The default is the default magnetometer's: 0.3 uT
    /// of noise per axis against the 26 uT horizontal field near Barcelona, 0.66 deg (an
    /// uncalibrated hard iron or a nearby steel structure needs more).
    pub mag_heading_sigma_deg: f64,
    /// The barometer's and the magnetometer's samples are averaged over slots of this many
    /// seconds of the clock (0.1 s: five samples at 50 Hz) and each slot's mean is fused as
    /// one measurement at the samples' mean time, with the noise variance over their count,
    /// s (0: every sample fused alone). The sensors' noise is white at their rates, so the
    /// mean carries what its samples do, and the motion within a slot is linear to first
    /// order about its mean time (a height climbing, a field turning with the body), so the
    /// mean is the measurement of the state there to second order; each scalar update costs
    /// the same 43-state covariance work, so five samples in one cost a fifth. Must not
    /// exceed [`NavConfig::max_delay_s`] (a slot's mean would come too late to be fused).
    pub baro_mag_average_s: f64,
    /// Local magnetic declination, degrees east (a real system takes it from a model such
    /// as the WMM at its position).
    pub declination_deg: f64,
    /// Innovation gate of one scalar measurement, chi-square with 1 degree of freedom
    /// (10.83: 99.9 %).
    pub gate_chi2_1dof: f64,
    /// Innovation gate of a 3-vector measurement (the loose fix), chi-square with 3 degrees
    /// of freedom (16.27: 99.9 %).
    pub gate_chi2_3dof: f64,
    /// The covariance is propagated over IMU steps of at least this long, s (the state at
    /// every sample; a measurement propagates it first). 0.02 s (every fourth step at 200
    /// Hz) cost a fifth less than 0.01 s and gave the same RMSE and NEES to three digits
    /// over 20 seeds of open_sky; 0.05 s, once the barometer and the magnetometer were
    /// averaged to 10 Hz ([`NavConfig::baro_mag_average_s`]), the same again (NEES 3.01
    /// and 2.96 against 3.01 and 2.91 with each sample fused at 0.02 s); 0.1 s, the
    /// default, the interval of their updates, which propagate it anyway: 56 M of the filter's
    /// 940 M instructions fewer than 0.05 (callgrind, open_sky's whole run) and, over seeds 1-20, NEES
    /// 3.01 and 3.01 against 3.01 and 2.96 in open_sky, 2.78 and 2.84 against 2.78 and 2.80
    /// in urban_canyon, every RMSE the same to the centimetre.
    /// The published covariance is the one of its last propagation, at most this much older
    /// than the state.
    pub covariance_interval_s: f64,
    /// A measurement older than this is not fused (the state history the filter keeps to
    /// fuse delayed measurements at their time of validity), s.
    pub max_delay_s: f64,
    /// A sensor that delivers nothing for this long is disconnected, s (per sensor kind:
    /// IMU, barometer, magnetometer, GNSS).
    pub timeouts_s: Timeouts,
    /// A sensor whose measurements are all refused by their gates for this long is
    /// excluded, s.
    pub exclude_after_s: f64,
    /// How long an excluded sensor stays excluded before it is tested again, s.
    pub readmit_after_s: f64,
    /// Most satellites refused for this long reopens the position uncertainty, s.
    pub reopen_after_s: f64,
    /// The position sigma added when it does, m.
    pub reopen_position_sigma_m: f64,
    /// The IMU-fault monitor's window: each aiding sensor's NIS per degree of freedom is
    /// averaged over about this long (an exponential average), s. 0 turns the monitor off.
    pub imu_fault_window_s: f64,
    /// Two independent aiding sensors (of the barometer, GNSS and the magnetometer) whose
    /// averaged NIS both exceed this at once mean the INS is what is wrong (two sensors
    /// cannot both be wrong the same way), and the IMU's biases are reopened. A consistent
    /// filter averages 1.
    pub imu_fault_nis: f64,
    /// The gyro bias step the reopening allows for, 1 sigma, deg/s (an ADIS16448's bias
    /// shifts by tenths of a degree a second after a shock or a temperature jump).
    pub imu_step_gyro_sigma_deg_s: f64,
    /// The accelerometer bias step it allows for, 1 sigma, m/s^2.
    pub imu_step_accel_sigma_mps2: f64,
    /// The spoofing monitor ([`super::spoofing`], tightly coupled): on unless false.
    pub spoofing_monitor: bool,
    /// An epoch whose satellites agree with each other on a velocity offset from the INS
    /// with a chi-square (3 degrees of freedom) over this, one epoch after they agreed with
    /// the INS, is taken for a spoofer's start (with [`NavConfig::spoofing_confirm_epochs`]).
    /// 30.66 is a 1e-6 chance per epoch for a consistent filter. Measured over 12 seeds
    /// each, with the Doppler at 2.5 cm/s: held for three epochs in a row it reached 13.4
    /// in open_sky and 14.2 in urban_canyon (single epochs 40 and, at a reflection the
    /// satellites disagree on, thousands); a spoofer's 0.33 m/s ramp gives 94.
    pub spoofing_velocity_jump_chi2: f64,
    /// And the velocity offset must have moved by at least this from the epoch before the
    /// jump, at every epoch the jump holds, m/s: more than an IMU fault moves it in an epoch (0.25 m/s in 0.2 s is 1.25 m/s^2,
    /// four times the 0.3 m/s^2 accelerometer step of the navigation tests; the filter,
    /// fusing meanwhile, follows part of even that). A spoofer's ramp makes the offset jump
    /// by its speed; one slower than this is not told from an INS fault (the module's
    /// limits); 0 takes significance alone. Without it, with the Doppler at 2.5 cm/s, every IMU step of the navigation
    /// tests was taken for a spoofer 2-18 s after it (a heading, a roll and a vertical
    /// accelerometer step: the receiver excluded for 30 s, 1.1 km off after the roll step).
    pub spoofing_velocity_jump_min_mps: f64,
    /// The same for the position offset from the pseudoranges. Higher, because their
    /// errors are correlated in time (multipath, reflections the C/N0 test misses) and the
    /// fit runs high among buildings (median 18 in urban_canyon, against 3): held for three
    /// epochs in a row it reached 14 in 12 seeds of open_sky, 18-67 in 11 of urban_canyon
    /// and 109 in seed 8 (the estimate was off at the street's end; it grew from 39 rather
    /// than jumping). A spoofer's 50 m jump gives 1,680.
    pub spoofing_position_jump_chi2: f64,
    /// The jump must hold for this many epochs in a row (the first included) before GNSS
    /// is excluded; they are not fused meanwhile. One epoch's jump of the fit happens
    /// among a street's reflections; a spoofer's holds.
    pub spoofing_confirm_epochs: u32,
    /// An excluded receiver is re-admitted once its epochs have agreed with the INS (both
    /// offsets inside [`NavConfig::gate_chi2_3dof`]) for this long, s.
    pub spoofing_clear_s: f64,
    /// The longest a receiver stays excluded for a suspected spoofer, s. Then it is
    /// re-admitted with the position's uncertainty reopened: the INS drifts meanwhile
    /// (an ADIS16448's tilt and bias leave it 5-20 m off after 30 s), and a jump the
    /// monitor took for a spoofer's start may have been the end of one it did not see
    /// start (a slow ramp), the INS then being the one that is wrong.
    pub spoofing_exclude_max_s: f64,
    /// The INS-drift check ([`super::spoofing`], part of the spoofing monitor): the
    /// satellites agreeing on a horizontal velocity offset from the INS with a chi-square
    /// (2 degrees of freedom) over [`NavConfig::ins_drift_chi2`], with no jump, for this
    /// long, while the barometer and magnetometer agree with the INS, reopen the INS's
    /// attitude and accelerometer biases, s; 0 turns it off. Held for 1 s (5 epochs) the
    /// whole offset's chi-square stayed under 8.1 and 9.8 in 12 seeds each of open_sky and
    /// urban_canyon (the Doppler at 2.5 cm/s; 5.3 at 10 cm/s).
    pub ins_drift_s: f64,
    /// Its threshold (13.82: 99.9 %).
    pub ins_drift_chi2: f64,
    /// The magnetometer agrees with the INS while its averaged NIS (as the IMU-fault
    /// monitor keeps it) is at most this; the barometer while at most
    /// [`NavConfig::imu_fault_nis`]. The default lets the heading innovations' RMS reach
    /// 1.5 deg (4.5 times the variance of the default 0.7 deg noise, whose NIS runs near
    /// 0.9): a roll or pitch error also turns the measured heading (by the dip's tangent,
    /// 1.4 near Barcelona), so a lower bound would refuse the check the tilt faults it is
    /// for; a higher one takes a heading gyro fault, which the IMU-fault monitor finds
    /// with GNSS, for a drift.
    pub ins_drift_mag_nis: f64,
}

/// Per-sensor delivery timeouts, s.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Timeouts {
    /// IMU.
    pub imu: f64,
    /// Barometer.
    pub baro: f64,
    /// Magnetometer.
    pub mag: f64,
    /// GNSS receiver.
    pub gnss: f64,
    /// The down laser.
    pub laser_down: f64,
}

impl Default for Timeouts {
    fn default() -> Timeouts {
        Timeouts { imu: 0.1, baro: 0.5, mag: 0.5, gnss: 1.5, laser_down: 0.5 }
    }
}

impl Default for NavConfig {
    fn default() -> NavConfig {
        let deg = std::f64::consts::PI / 180.0;
        NavConfig {
            gnss: GnssCoupling::Tight,
            gyro_noise_rad_s_sqrt_hz: 0.66 * deg / 60.0,
            accel_noise_mps2_sqrt_hz: 0.11 / 60.0,
            gyro_bias_walk_rad_s2_sqrt_hz: 1.0e-5,
            accel_bias_walk_mps3_sqrt_hz: 8.0e-4,
            accel_bias_sigma_mps2: 16e-3 * 9.80665,
            gyro_scale_factor_sigma: 0.01,
            accel_scale_factor_sigma: 0.01,
            align_s: 2.0,
            gnss_antenna_m: [0.0, 0.0, -0.2],
            pseudorange_sigma_45dbhz_m: 1.0,
            pseudorange_sigma_residual_m: 0.4,
            iono_zenith_sigma_m: 1.4,
            tropo_zenith_sigma_m: 0.1,
            atmosphere_correlation_s: 1800.0,
            satellite_range_sigma_m: 1.2,
            satellite_correlation_s: 1800.0,
            los_cn0_zenith_dbhz: 49.0,
            los_cn0_horizon_dbhz: 35.0,
            nlos_cn0_deficit_db: 6.0,
            nlos_sigma_scale: 20.0,
            doppler_sigma_mps: 0.025,
            carrier_phase: false,
            carrier_sigma_m: 0.005,
            carrier_max_interval_s: 1.5,
            carrier_min_satellites: 4,
            elevation_mask_deg: 10.0,
            min_cn0_dbhz: 28.0,
            fix_sigma_per_dop_m: 2.0,
            dgps_sigma_per_dop_m: 0.5,
            rtk_sigma_m: 0.03,
            clock_bias_walk_m_sqrt_s: 0.1,
            clock_drift_walk_mps_sqrt_s: 0.05,
            baro_sigma_m: 0.1,
            baro_bias_walk_m_sqrt_s: 0.05,
            laser_down_position_m: [0.0, 0.0, 0.12],
            laser_down_rpy_deg: [0.0, -90.0, 0.0],
            laser_nadir_window_deg: 10.0,
            laser_min_beams: 5,
            laser_flat_m: 0.15,
            laser_height_sigma_m: 0.05,
            ground_walk_m_sqrt_m: 0.02,
            mag_heading_sigma_deg: 0.7,
            baro_mag_average_s: 0.1,
            declination_deg: 1.5,
            gate_chi2_1dof: 10.83,
            gate_chi2_3dof: 16.27,
            covariance_interval_s: 0.1,
            max_delay_s: 0.5,
            timeouts_s: Timeouts::default(),
            exclude_after_s: 2.0,
            readmit_after_s: 5.0,
            reopen_after_s: 2.0,
            reopen_position_sigma_m: 20.0,
            imu_fault_window_s: 1.0,
            imu_fault_nis: 3.0,
            imu_step_gyro_sigma_deg_s: 1.0,
            imu_step_accel_sigma_mps2: 0.5,
            spoofing_monitor: true,
            spoofing_velocity_jump_chi2: 30.66,
            spoofing_velocity_jump_min_mps: 0.25,
            spoofing_position_jump_chi2: 100.0,
            spoofing_confirm_epochs: 3,
            spoofing_clear_s: 5.0,
            spoofing_exclude_max_s: 30.0,
            ins_drift_s: 1.0,
            ins_drift_chi2: 13.82,
            ins_drift_mag_nis: 4.5,
        }
    }
}

impl NavConfig {
    /// Every value out of its range, as `(key, what was expected)`.
    pub fn problems(&self) -> Vec<(String, String)> {
        let mut out = Vec::new();
        let positive = [
            ("gyro_noise_rad_s_sqrt_hz", self.gyro_noise_rad_s_sqrt_hz),
            ("accel_noise_mps2_sqrt_hz", self.accel_noise_mps2_sqrt_hz),
            ("gyro_bias_walk_rad_s2_sqrt_hz", self.gyro_bias_walk_rad_s2_sqrt_hz),
            ("accel_bias_walk_mps3_sqrt_hz", self.accel_bias_walk_mps3_sqrt_hz),
            ("accel_bias_sigma_mps2", self.accel_bias_sigma_mps2),
            ("gyro_scale_factor_sigma", self.gyro_scale_factor_sigma),
            ("accel_scale_factor_sigma", self.accel_scale_factor_sigma),
            ("align_s", self.align_s),
            ("pseudorange_sigma_45dbhz_m", self.pseudorange_sigma_45dbhz_m),
            ("iono_zenith_sigma_m", self.iono_zenith_sigma_m),
            ("tropo_zenith_sigma_m", self.tropo_zenith_sigma_m),
            ("atmosphere_correlation_s", self.atmosphere_correlation_s),
            ("satellite_range_sigma_m", self.satellite_range_sigma_m),
            ("satellite_correlation_s", self.satellite_correlation_s),
            ("doppler_sigma_mps", self.doppler_sigma_mps),
            ("los_cn0_zenith_dbhz", self.los_cn0_zenith_dbhz),
            ("los_cn0_horizon_dbhz", self.los_cn0_horizon_dbhz),
            ("nlos_cn0_deficit_db", self.nlos_cn0_deficit_db),
            ("nlos_sigma_scale", self.nlos_sigma_scale),
            ("fix_sigma_per_dop_m", self.fix_sigma_per_dop_m),
            ("dgps_sigma_per_dop_m", self.dgps_sigma_per_dop_m),
            ("rtk_sigma_m", self.rtk_sigma_m),
            ("clock_drift_walk_mps_sqrt_s", self.clock_drift_walk_mps_sqrt_s),
            ("baro_sigma_m", self.baro_sigma_m),
            ("mag_heading_sigma_deg", self.mag_heading_sigma_deg),
            ("gate_chi2_1dof", self.gate_chi2_1dof),
            ("gate_chi2_3dof", self.gate_chi2_3dof),
            ("max_delay_s", self.max_delay_s),
            ("readmit_after_s", self.readmit_after_s),
            ("imu_fault_nis", self.imu_fault_nis),
            ("imu_step_gyro_sigma_deg_s", self.imu_step_gyro_sigma_deg_s),
            ("imu_step_accel_sigma_mps2", self.imu_step_accel_sigma_mps2),
            ("spoofing_clear_s", self.spoofing_clear_s),
            ("spoofing_velocity_jump_chi2", self.spoofing_velocity_jump_chi2),
            ("ins_drift_chi2", self.ins_drift_chi2),
            ("ins_drift_mag_nis", self.ins_drift_mag_nis),
            ("spoofing_position_jump_chi2", self.spoofing_position_jump_chi2),
            ("spoofing_exclude_max_s", self.spoofing_exclude_max_s),
            ("exclude_after_s", self.exclude_after_s),
            ("reopen_after_s", self.reopen_after_s),
            ("reopen_position_sigma_m", self.reopen_position_sigma_m),
            ("timeouts_s.imu", self.timeouts_s.imu),
            ("timeouts_s.baro", self.timeouts_s.baro),
            ("timeouts_s.mag", self.timeouts_s.mag),
            ("timeouts_s.gnss", self.timeouts_s.gnss),
            ("timeouts_s.laser_down", self.timeouts_s.laser_down),
            ("laser_flat_m", self.laser_flat_m),
            ("laser_height_sigma_m", self.laser_height_sigma_m),
            ("carrier_sigma_m", self.carrier_sigma_m),
            ("carrier_max_interval_s", self.carrier_max_interval_s),
        ];
        if !(2..=super::carrier::CARRIER_SATS as u32).contains(&self.carrier_min_satellites) {
            out.push((
                "carrier_min_satellites".into(),
                format!("expected 2..{}, got {}", super::carrier::CARRIER_SATS, self.carrier_min_satellites),
            ));
        }
        for (k, v) in positive {
            if !(v > 0.0 && v < 1e9) {
                out.push((k.to_string(), format!("expected a positive number, got {v}")));
            }
        }
        let non_negative = [
            ("pseudorange_sigma_residual_m", self.pseudorange_sigma_residual_m),
            ("clock_bias_walk_m_sqrt_s", self.clock_bias_walk_m_sqrt_s),
            ("baro_bias_walk_m_sqrt_s", self.baro_bias_walk_m_sqrt_s),
            ("ground_walk_m_sqrt_m", self.ground_walk_m_sqrt_m),
            ("min_cn0_dbhz", self.min_cn0_dbhz),
            ("imu_fault_window_s", self.imu_fault_window_s),
            ("ins_drift_s", self.ins_drift_s),
            ("spoofing_velocity_jump_min_mps", self.spoofing_velocity_jump_min_mps),
        ];
        for (k, v) in non_negative {
            if !(0.0..1e9).contains(&v) {
                out.push((k.to_string(), format!("expected a number >= 0, got {v}")));
            }
        }
        if !(self.laser_nadir_window_deg > 0.0 && self.laser_nadir_window_deg <= 60.0) {
            out.push((
                "laser_nadir_window_deg".into(),
                format!("expected 0..60 degrees, got {}", self.laser_nadir_window_deg),
            ));
        }
        if self.laser_min_beams == 0 {
            out.push(("laser_min_beams".into(), "expected at least 1 beam".into()));
        }
        if !self.laser_down_position_m.iter().all(|v| v.abs() <= 10.0) {
            out.push((
                "laser_down_position_m".into(),
                format!("expected metres within 10 m of the IMU, got {:?}", self.laser_down_position_m),
            ));
        }
        if !self.laser_down_rpy_deg.iter().all(|v| v.abs() <= 360.0) {
            out.push((
                "laser_down_rpy_deg".into(),
                format!("expected degrees within 360, got {:?}", self.laser_down_rpy_deg),
            ));
        }
        if !(0.0..90.0).contains(&self.elevation_mask_deg) {
            out.push(("elevation_mask_deg".into(), format!("expected 0..90, got {}", self.elevation_mask_deg)));
        }
        if !(self.declination_deg.abs() <= 180.0) {
            out.push(("declination_deg".into(), format!("expected -180..180, got {}", self.declination_deg)));
        }
        self.timing_problems(&mut out);
        if self.gnss_antenna_m.iter().any(|v| !(v.abs() < 10.0)) {
            out.push(("gnss_antenna_m".into(), "expected each within 10 m of the IMU".into()));
        }
        out
    }

    /// [`NavConfig::problems`]' intervals and delays: the covariance's, the spoofing
    /// monitor's epochs, the barometer's and magnetometer's averaging and the history.
    fn timing_problems(&self, out: &mut Vec<(String, String)>) {
        if !(0.0..=0.1).contains(&self.covariance_interval_s) {
            out.push((
                "covariance_interval_s".into(),
                format!("expected 0..0.1 s, got {}", self.covariance_interval_s),
            ));
        }
        if !(1..=50).contains(&self.spoofing_confirm_epochs) {
            out.push((
                "spoofing_confirm_epochs".into(),
                format!("expected 1..50 epochs, got {}", self.spoofing_confirm_epochs),
            ));
        }
        if !(0.0..=1.0).contains(&self.baro_mag_average_s) || self.baro_mag_average_s > self.max_delay_s {
            out.push((
                "baro_mag_average_s".into(),
                format!(
                    "expected 0..1 s and at most max_delay_s ({} s), got {}",
                    self.max_delay_s, self.baro_mag_average_s
                ),
            ));
        }
        if self.max_delay_s > 5.0 {
            out.push(("max_delay_s".into(), format!("expected at most 5 s, got {}", self.max_delay_s)));
        }
    }
}
