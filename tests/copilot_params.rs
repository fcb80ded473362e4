//! The victim search's parameters live as MAVLink parameters of the copilot's component, and
//! a ground station on the autopilot's GCS link lists and changes them in flight: its
//! requests are routed through the autopilot to the companion link, the copilot answers with
//! PARAM_VALUE from component 191, a valid change is applied and a bad one refused with a
//! STATUSTEXT (the thesis's live tuning, dynamic_reconfigure there).

use mavlink::dialects::ardupilotmega::*;
use mavwire::{FrameParser, encode};
use msgs::SimTime;
use sartwin_tests::test_dir;
use scenarios::gcs::{GroundStation, SharedStation};
use scenarios::runner::{RunOptions, run};
use std::sync::{Arc, Mutex};

const GCS: (u8, u8) = (255, 190);

/// Sends its plan, keeps what it hears with the sender's ids.
#[derive(Default)]
struct Station {
    plan: Vec<(SimTime, Vec<u8>)>,
    heard: Vec<(u8, u8, MavMessage)>,
}

impl GroundStation for Station {
    fn datagrams(&mut self, t: SimTime) -> Vec<Vec<u8>> {
        let due = self.plan.iter().take_while(|(at, _)| *at <= t).count();
        self.plan.drain(..due).map(|(_, d)| d).collect()
    }
    fn telemetry(&mut self, _t: SimTime, frames: &[Vec<u8>]) {
        let mut p = FrameParser::new();
        frames.iter().for_each(|f| p.push(f));
        while let Some(f) = p.next_frame() {
            if let Ok(m) = f.decode() {
                self.heard.push((f.sysid, f.compid, m));
            }
        }
    }
}

fn set(name: &str, value: f32, seq: u8) -> Vec<u8> {
    let m = MavMessage::PARAM_SET(PARAM_SET_DATA {
        param_value: value,
        target_system: 1,
        target_component: 191,
        param_id: name.into(),
        param_type: MavParamType::MAV_PARAM_TYPE_REAL32,
    });
    encode(&m, seq, GCS.0, GCS.1, None)
}

#[test]
fn a_ground_station_lists_and_tunes_the_victim_search_in_flight() {
    let (_, mut s) = scenarios::load("shipwreck").expect("shipped scenario");
    s.run.duration_s = 30.0;
    let at = SimTime::from_secs_f64;
    let list = MavMessage::PARAM_REQUEST_LIST(PARAM_REQUEST_LIST_DATA { target_system: 1, target_component: 191 });
    let station = Station {
        plan: vec![
            (at(20.0), encode(&list, 0, GCS.0, GCS.1, None)),
            (at(21.0), set("TH_DET_THRESH", 190.0, 1)),
            (at(22.0), set("TH_DET_SMOOTH", 0.0, 2)),
        ],
        heard: Vec::new(),
    };
    let station = Arc::new(Mutex::new(station));
    let mut opts = RunOptions::headless(test_dir("copilot_params"));
    opts.plots = false;
    opts.station = Some(SharedStation(station.clone()));
    let d = run(&s, &opts).expect("the run finishes");
    let heard = std::mem::take(&mut station.lock().expect("not poisoned").heard);
    let values: Vec<(String, f32, u16)> = heard
        .iter()
        .filter_map(|(sys, comp, m)| match m {
            MavMessage::PARAM_VALUE(v) if (*sys, *comp) == (1, 191) => {
                Some((v.param_id.to_str().unwrap_or("").to_string(), v.param_value, v.param_count))
            }
            _ => None,
        })
        .collect();
    let count = copilot::params::table(true).len();
    assert!(values.len() >= count + 2, "the list, then an answer to each set: {values:?}");
    assert!(values.iter().all(|v| usize::from(v.2) == count));
    let names: std::collections::BTreeSet<&str> = values.iter().map(|v| v.0.as_str()).collect();
    assert_eq!(names.len(), count, "every parameter listed");
    let threshold: Vec<f32> = values.iter().filter(|v| v.0 == "TH_DET_THRESH").map(|v| v.1).collect();
    assert_eq!(threshold, [200.0, 190.0], "listed at its default, then set");
    let smoothing: Vec<f32> = values.iter().filter(|v| v.0 == "TH_DET_SMOOTH").map(|v| v.1).collect();
    assert_eq!(smoothing, [3.0, 3.0], "0 refused: the value in force comes back");
    let refused = heard.iter().any(|(sys, comp, m)| {
        (*sys, *comp) == (1, 191)
            && matches!(m, MavMessage::STATUSTEXT(t) if t.text.to_str().is_ok_and(|x| x.starts_with("Param set failed: TH_DET_SMOOTH")))
    });
    assert!(refused, "the refusal said to the GCS");
    assert!(d.events.iter().any(|e| e.1 == "copilot: param TH_DET_THRESH = 190"), "{:?}", d.events);
    assert!(heard.iter().any(|(s, c, m)| (*s, *c) == (1, 191) && matches!(m, MavMessage::HEARTBEAT(_))));
    assert!(names.contains("RS_DROP_HGT"), "the rescue's parameters too");
}
