//! The shipwreck scenario flies with the thermal and mapping cameras on the software
//! renderer: it passes its expectations, sees its victims, and records decodable images,
//! boxes and geotags.

use foxglove::messages::{CompressedImage, ImageAnnotations};
use sartwin_tests::{decode, fly, mcap_messages, run_dir};

fn decode_png(bytes: &[u8]) -> (png::OutputInfo, Vec<u8>) {
    let mut reader = png::Decoder::new(std::io::Cursor::new(bytes)).read_info().expect("png header");
    let mut buf = vec![0; reader.output_buffer_size()];
    let info = reader.next_frame(&mut buf).expect("png data");
    buf.truncate(info.buffer_size());
    (info, buf)
}

#[test]
fn the_shipwreck_search_sees_its_victims_and_records_thermal_and_mapping_images() {
    let (d, checks) = fly("shipwreck", None, "shipwreck");
    for c in &checks {
        assert!(c.passed, "{}: {} (required {})", c.name, c.measured, c.required);
    }
    let cams = d.cameras.clone().expect("camera stats");
    let thermal_hz = 10.0;
    assert!(
        (cams.frames as f64 - d.sim_time_s * thermal_hz).abs() < 3.0,
        "{} frames in {} s",
        cams.frames,
        d.sim_time_s
    );
    assert!(cams.victims_seen >= 6, "{cams:?}");
    let msgs = mcap_messages(&run_dir("shipwreck").join("run.mcap"));
    let on = |topic: &'static str| msgs.iter().filter(move |m| m.0 == topic);
    let images: Vec<_> = on("/thermal/image").collect();
    assert_eq!(images.len() as u64, cams.recorded);
    assert!(images.len() as f64 >= d.sim_time_s * 0.9, "1 Hz recording");
    let img: CompressedImage = decode(&images[images.len() / 2].2);
    assert_eq!(img.format, "png");
    let (info, data) = decode_png(&img.data);
    assert_eq!((info.width, info.height, info.bit_depth), (640, 512, png::BitDepth::Sixteen));
    let counts: Vec<u16> = data.chunks_exact(2).map(|b| u16::from_be_bytes([b[0], b[1]])).collect();
    assert!(counts.iter().all(|&c| c <= 16383));
    let truths: Vec<serde_json::Value> =
        on("/thermal/truth").map(|m| serde_json::from_slice(&m.2).expect("truth json")).collect();
    assert_eq!(truths.len(), images.len());
    let mut boxes = 0;
    for (t, a) in truths.iter().zip(on("/thermal/annotations")) {
        let ann: ImageAnnotations = decode(&a.2);
        let visible: Vec<_> =
            t["objects"].as_array().expect("objects").iter().filter(|o| o["visible"] == true).collect();
        assert_eq!(ann.points.len(), visible.len());
        assert_eq!(ann.texts.len(), visible.len());
        for o in visible {
            let b: Vec<u64> = o["bbox_px"].as_array().expect("box").iter().map(|v| v.as_u64().expect("int")).collect();
            assert!(b[0] + b[2] <= 640 && b[1] + b[3] <= 512 && b[2] > 0 && b[3] > 0, "{b:?}");
            boxes += 1;
        }
    }
    assert!(boxes > 10, "{boxes} boxes recorded");
    let maps: Vec<_> = on("/mapping/image").collect();
    assert_eq!(maps.len() as u64, cams.mapping_images);
    assert_eq!(on("/mapping/geotag").count(), maps.len(), "every mapping image is geotagged");
    let m: CompressedImage = decode(&maps[maps.len() / 2].2);
    let (info, rgb) = decode_png(&m.data);
    assert_eq!((info.width, info.height, info.color_type), (640, 480, png::ColorType::Rgb));
    let distinct: std::collections::BTreeSet<_> = rgb.chunks_exact(3).map(|p| [p[0], p[1], p[2]]).collect();
    assert!(distinct.len() > 50, "a textured image, not a flat fill");
    copilot_search_recorded(&d, &msgs);
}

/// The copilot's victim search as recorded: the operator's false-coloured feed with its
/// detections at the thermal record rate, the victims once a second (JSON, one LocationFix
/// per confirmed victim, a scene), and the GeoJSON of the confirmed ones.
fn copilot_search_recorded(d: &scenarios::stats::RunData, msgs: &[(String, u64, Vec<u8>)]) {
    use foxglove::messages::{LocationFix, SceneUpdate};
    let on = |topic: &'static str| msgs.iter().filter(move |m| m.0 == topic);
    let search = d.search.as_ref().expect("the search ran");
    let images: Vec<_> = on("/copilot/thermal/image").collect();
    assert!(images.len() as f64 >= d.sim_time_s * 0.8, "{} images", images.len());
    assert_eq!(on("/copilot/thermal/detections").count(), images.len());
    let img: CompressedImage = decode(&images[images.len() / 2].2);
    let (info, _) = decode_png(&img.data);
    assert_eq!((info.width, info.height, info.color_type), (640, 512, png::ColorType::Rgb));
    let boxes: usize = on("/copilot/thermal/detections").map(|m| decode::<ImageAnnotations>(&m.2).points.len()).sum();
    assert!(boxes > 20, "{boxes} detection boxes recorded");
    let last: serde_json::Value =
        serde_json::from_slice(&on("/copilot/victims").next_back().expect("victims").2).expect("json");
    let confirmed = last["victims"].as_array().expect("list").iter().filter(|v| v["confirmed"] == true).count();
    assert_eq!(confirmed as u32, search.confirmed_tracks, "the last report holds every confirmed track");
    let fixes: std::collections::BTreeSet<String> =
        on("/copilot/victims/fix").map(|m| decode::<LocationFix>(&m.2).frame_id).collect();
    assert_eq!(fixes.len(), confirmed, "{fixes:?}");
    let scene: SceneUpdate = decode(&on("/copilot/victims/scene").next_back().expect("scene").2);
    assert_eq!(scene.entities[0].spheres.len(), confirmed);
    // Each confirmed victim was reported to the autopilot as a STATUSTEXT, once.
    let reports = on("/mavlink/companion/raw").filter(|m| m.2.windows(7).any(|w| w == b"VICTIM ")).count();
    assert_eq!(reports as u32, search.confirmed_tracks, "one STATUSTEXT per confirmed victim");
    rescue_recorded(d, msgs);
    let path = run_dir("shipwreck").join("victims.geojson");
    scenarios::victims::write_geojson(&path, &search.tracks).expect("geojson");
    let g: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&path).expect("read")).expect("json");
    assert_eq!(g["features"].as_array().expect("features").len(), confirmed);
}

/// The rescue after the scan, as the companion link and the run's events have it: GUIDED
/// position targets as offsets, one gripper release that the autopilot acknowledged, the
/// lifejacket in the water near what it was dropped for, the rescue said to the operator,
/// and the vehicle home again.
fn rescue_recorded(d: &scenarios::stats::RunData, msgs: &[(String, u64, Vec<u8>)]) {
    use mavlink::dialects::ardupilotmega::{MavCmd, MavFrame, MavMessage, MavResult};
    let mut targets = 0;
    let (mut releases, mut acks) = (0, 0);
    let mut parser = mavwire::FrameParser::new();
    for m in msgs.iter().filter(|m| m.0 == "/mavlink/companion/raw") {
        parser.push(&m.2);
    }
    while let Some(frame) = parser.next_frame() {
        match frame.decode() {
            Ok(MavMessage::SET_POSITION_TARGET_LOCAL_NED(t)) => {
                assert_eq!(t.coordinate_frame, MavFrame::MAV_FRAME_LOCAL_OFFSET_NED);
                targets += 1;
            }
            Ok(MavMessage::COMMAND_LONG(c)) if c.command == MavCmd::MAV_CMD_DO_GRIPPER => releases += 1,
            Ok(MavMessage::COMMAND_ACK(a))
                if a.command == MavCmd::MAV_CMD_DO_GRIPPER && a.result == MavResult::MAV_RESULT_ACCEPTED =>
            {
                acks += 1
            }
            _ => {}
        }
    }
    assert!(targets > 20, "{targets} position targets");
    assert_eq!((releases, acks), (1, 1), "one release, acknowledged");
    let l = d.search.as_ref().and_then(|s| s.lifejacket.clone()).expect("a lifejacket dropped");
    assert!(l.in_water && (4.0..9.0).contains(&l.release_height_m), "{l:?}");
    let near = l.distance_m.into_iter().chain(l.distractor_distance_m).fold(f64::INFINITY, f64::min);
    assert!(near < 3.0, "{l:?}");
    let said = |what: &str| d.events.iter().any(|e| e.1.contains(what));
    assert!(said("RESCUE approaching victim") && said("LIFEJACKET dropped") && said("RESCUE done: returning"));
    assert_eq!(d.copilot_state, "Complete");
}
