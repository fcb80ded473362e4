//! A lithium-polymer battery: open-circuit voltage from state of charge, internal resistance,
//! charge and energy counting. Default: 6S 14 Ah, which gives the LIFT IV about 35 minutes
//! of hover (about 430 W) down to 20% remaining.

use msgs::state::BatteryState;
use serde::{Deserialize, Serialize};

/// Battery parameters.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct BatteryParams {
    /// Cells in series.
    pub cells: u32,
    /// Capacity, mAh.
    pub capacity_mah: f64,
    /// Pack internal resistance, ohm.
    pub internal_resistance_ohm: f64,
    /// State of charge at the start, 0..1.
    pub initial_charge_frac: f64,
}

impl Default for BatteryParams {
    fn default() -> BatteryParams {
        BatteryParams { cells: 6, capacity_mah: 14_000.0, internal_resistance_ohm: 0.02, initial_charge_frac: 1.0 }
    }
}

/// Battery state.
#[derive(Debug, Clone)]
pub struct Battery {
    params: BatteryParams,
    consumed_mah: f64,
    consumed_wh: f64,
    current_a: f64,
}

impl Battery {
    /// A battery at its initial charge.
    pub fn new(params: BatteryParams) -> Battery {
        let consumed_mah = params.capacity_mah * (1.0 - params.initial_charge_frac.clamp(0.0, 1.0));
        Battery { params, consumed_mah, consumed_wh: 0.0, current_a: 0.0 }
    }
    /// Remaining charge, 0..1.
    pub fn remaining_frac(&self) -> f64 {
        (1.0 - self.consumed_mah / self.params.capacity_mah).clamp(0.0, 1.0)
    }
    /// Open-circuit cell voltage at a state of charge: 4.2 V full, about 3.7 V at half, a knee
    /// towards 3.0 V when empty.
    pub fn cell_ocv_v(soc: f64) -> f64 {
        let s = soc.clamp(0.0, 1.0);
        3.45 + 0.75 * s - 0.45 * (-12.0 * s).exp()
    }
    /// Terminal voltage under the present load, V.
    pub fn voltage_v(&self) -> f64 {
        let ocv = self.params.cells as f64 * Battery::cell_ocv_v(self.remaining_frac());
        (ocv - self.current_a * self.params.internal_resistance_ohm).max(0.0)
    }
    /// Draws `power_w` for `dt_s`.
    pub fn step(&mut self, power_w: f64, dt_s: f64) {
        let ocv = self.params.cells as f64 * Battery::cell_ocv_v(self.remaining_frac());
        // Solve P = I (ocv - I R) for the smaller root.
        let r = self.params.internal_resistance_ohm;
        let disc = ocv * ocv - 4.0 * r * power_w;
        self.current_a = if r > 0.0 && disc > 0.0 { (ocv - disc.sqrt()) / (2.0 * r) } else { power_w / ocv.max(1.0) };
        self.consumed_mah += self.current_a * dt_s / 3.6;
        self.consumed_wh += power_w * dt_s / 3600.0;
    }
    /// State for telemetry and truth.
    pub fn state(&self) -> BatteryState {
        BatteryState {
            voltage_v: self.voltage_v(),
            current_a: self.current_a,
            consumed_mah: self.consumed_mah,
            consumed_wh: self.consumed_wh,
            remaining_frac: self.remaining_frac(),
        }
    }
    /// Parameters.
    pub fn params(&self) -> &BatteryParams {
        &self.params
    }
}
