//! Thesis 5.1.4, the image-space tracker: blobs are associated across frames by distance
//! (a blob continues a track when its centroid is within `maximum_pixel_distance` of the
//! track's last one), and a track seen in `minimum_object_lifetime` frames is a detection.
//!
//! Association is greedy on distance: all track-blob pairs within the gate, nearest first,
//! each track and each blob used once (ties broken by track then blob order, so a run is
//! deterministic). A blob left over starts a track; a track missing for more than
//! `maximum_missed_frames` frames in a row ends. The thesis notes that the gate depends on
//! the platform's speed: at 5 m/s and 25 m a ground point moves 0.2 rad/s, at 30 Hz
//! through the Tau2's 9 mm lens (f = 524 px), about 3.5 px: the default 20 px leaves room
//! for turns and gusts.

use super::detect::Blob;
use msgs::SimTime;
use serde::{Deserialize, Serialize};

/// The image tracker's parameters.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ImageTrackerParams {
    /// The association gate between a track's last centroid and a blob's, px.
    pub maximum_pixel_distance: f64,
    /// MinimumObjectLifetime: frames a track must be seen in to be a detection.
    pub minimum_object_lifetime: u32,
    /// Frames in a row a track may go unseen before it ends.
    pub maximum_missed_frames: u32,
}

impl Default for ImageTrackerParams {
    fn default() -> ImageTrackerParams {
        ImageTrackerParams { maximum_pixel_distance: 20.0, minimum_object_lifetime: 5, maximum_missed_frames: 3 }
    }
}

impl ImageTrackerParams {
    /// What is wrong with the parameters, if anything.
    pub fn problem(&self) -> Option<String> {
        if !(self.maximum_pixel_distance > 0.0 && self.maximum_pixel_distance.is_finite()) {
            return Some(format!(
                "maximum_pixel_distance must be a positive number of px (got {})",
                self.maximum_pixel_distance
            ));
        }
        if self.minimum_object_lifetime == 0 {
            return Some("minimum_object_lifetime must be at least 1 frame".into());
        }
        None
    }
}

/// One image-space track.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct ImageTrack {
    /// Unique within the run, from 1.
    pub id: u64,
    /// The blob last associated.
    pub blob: Blob,
    /// Frames it has been seen in.
    pub hits: u32,
    /// Frames in a row it has not been seen in (0: seen in the latest).
    pub missed: u32,
    /// Seen in at least MinimumObjectLifetime frames.
    pub confirmed: bool,
    /// When it was first seen.
    pub first_seen: SimTime,
}

/// The tracker.
#[derive(Debug, Default)]
pub struct ImageTracker {
    tracks: Vec<ImageTrack>,
    next_id: u64,
}

impl ImageTracker {
    /// Associates one frame's blobs; returns the live tracks (seen in this frame or recently).
    pub fn update(&mut self, time: SimTime, blobs: &[Blob], p: &ImageTrackerParams) -> &[ImageTrack] {
        let mut pairs: Vec<(f64, usize, usize)> = Vec::new();
        for (ti, t) in self.tracks.iter().enumerate() {
            for (bi, b) in blobs.iter().enumerate() {
                let d = (t.blob.centroid_px[0] - b.centroid_px[0]).hypot(t.blob.centroid_px[1] - b.centroid_px[1]);
                if d <= p.maximum_pixel_distance {
                    pairs.push((d, ti, bi));
                }
            }
        }
        pairs.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)).then(a.2.cmp(&b.2)));
        let (mut track_used, mut blob_used) = (vec![false; self.tracks.len()], vec![false; blobs.len()]);
        for (_, ti, bi) in pairs {
            if track_used[ti] || blob_used[bi] {
                continue;
            }
            (track_used[ti], blob_used[bi]) = (true, true);
            let t = &mut self.tracks[ti];
            t.blob = blobs[bi];
            t.hits += 1;
            t.missed = 0;
            t.confirmed |= t.hits >= p.minimum_object_lifetime;
        }
        for (t, used) in self.tracks.iter_mut().zip(&track_used) {
            if !used {
                t.missed += 1;
            }
        }
        self.tracks.retain(|t| t.missed <= p.maximum_missed_frames);
        for (b, _) in blobs.iter().zip(&blob_used).filter(|(_, u)| !**u) {
            self.next_id += 1;
            self.tracks.push(ImageTrack {
                id: self.next_id,
                blob: *b,
                hits: 1,
                missed: 0,
                confirmed: p.minimum_object_lifetime <= 1,
                first_seen: time,
            });
        }
        &self.tracks
    }

    /// The live tracks.
    pub fn tracks(&self) -> &[ImageTrack] {
        &self.tracks
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn blob(x: f64, y: f64) -> Blob {
        Blob { area: 9, bbox: [x as u32, y as u32, 3, 3], centroid_px: [x, y], peak: 250 }
    }

    #[test]
    fn a_moving_blob_is_one_track_confirmed_after_its_lifetime_and_noise_is_not() {
        let p =
            ImageTrackerParams { maximum_pixel_distance: 10.0, minimum_object_lifetime: 3, maximum_missed_frames: 1 };
        let mut t = ImageTracker::default();
        let mut confirmed_at = None;
        for k in 0..6 {
            // A person moving 4 px a frame, and a noise blob at a new place every frame.
            let frame = [blob(100.0 + 4.0 * k as f64, 50.0), blob(20.0 + 40.0 * k as f64, 200.0)];
            let tracks = t.update(SimTime(k * 33_000_000), &frame, &p);
            let person = tracks.iter().find(|tr| tr.id == 1).expect("the person keeps track 1");
            if person.confirmed && confirmed_at.is_none() {
                confirmed_at = Some(k);
            }
            assert!(tracks.iter().filter(|tr| tr.id != 1).all(|tr| !tr.confirmed), "frame {k}");
        }
        assert_eq!(confirmed_at, Some(2), "seen in frames 0, 1 and 2");
        // Two frames unseen ends it (one is allowed).
        t.update(SimTime(1), &[], &p);
        assert!(t.tracks().iter().any(|tr| tr.id == 1));
        t.update(SimTime(2), &[], &p);
        assert!(t.tracks().is_empty());
    }

    #[test]
    fn the_nearer_blob_wins_a_contested_track() {
        let p = ImageTrackerParams::default();
        let mut t = ImageTracker::default();
        t.update(SimTime(0), &[blob(50.0, 50.0)], &p);
        let tracks = t.update(SimTime(1), &[blob(60.0, 50.0), blob(52.0, 50.0)], &p);
        let first = tracks.iter().find(|tr| tr.id == 1).expect("track 1");
        assert_eq!(first.blob.centroid_px, [52.0, 50.0]);
        assert_eq!(tracks.len(), 2);
    }
}
