//! After start-up the tracker touches the heap in no frame: not tracking, not coasting, not
//! acquiring. A counting global allocator proves it (the rendering is counted apart).

mod common;

use common::{Scene, camera, holes, pose};
use vservo_math::ibvs::Screw;
use vservo_test_support::counting;
use vservo_tracker::{TrackStatus, Tracker, TrackerConfig};

vservo_test_support::count_allocations!();

#[test]
fn no_frame_allocates() {
    let mut scene = Scene::new(21);
    let mut tracker = Tracker::new(camera(), &holes(), TrackerConfig::default()).unwrap();
    let mut seen = Vec::with_capacity(64);
    let mut render_allocations = 0;
    for k in 0..60 {
        let hidden = (20..26).contains(&k);
        let occluded = [hidden; 5];
        let w = [0.05 * k as f64, 0.0, 30.0, 0.0, 0.01 * k as f64, 0.0];
        let ((_, frame), rendered) = counting(|| scene.render(&pose(w), &occluded));
        render_allocations += rendered;
        let (status, count) = counting(|| tracker.process(&frame, &Screw::zeros()).unwrap().status);
        assert_eq!(count, 0, "frame {k} ({status:?}) allocated {count} times");
        seen.push(status);
    }
    assert_eq!(render_allocations, 0, "the renderer allocated");
    for wanted in [
        TrackStatus::Acquired,
        TrackStatus::Tracking,
        TrackStatus::Coasting { frames: 1 },
        TrackStatus::Lost,
        TrackStatus::Searching,
    ] {
        assert!(seen.contains(&wanted), "{wanted:?} not exercised: {seen:?}");
    }
}
