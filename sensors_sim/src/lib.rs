//! `sensors_sim`: sensor models reading truth and world geometry (IMU, baro, GNSS with
//! shadowing, laser, stereo, thermal). Issue 3 fills it; today it holds no model.
//! Depends on `msgs` and `sim`.
