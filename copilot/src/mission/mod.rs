//! What the copilot flies (thesis 6.1's flight operation): the search pattern it plans
//! ([`plan`]: lines over a polygon or a circle, spaced by the thermal camera's footprint) and
//! the rescue after the scan ([`rescue`]: to the isolated victim in GUIDED, down, a
//! lifejacket released over it, tracking, home), clear of the operator's keep-out zones
//! ([`keepout`]).

pub mod keepout;
pub mod plan;
pub mod rescue;

pub use keepout::KeepOut;
pub use plan::{MAX_LAWNMOWER_LINES, SearchArea, SearchPlan, SearchPlanParams, lawnmower, plan_search, swath_m};
pub use rescue::{Action, Phase, Rescue, RescueParams, Situation, TargetChoice};
