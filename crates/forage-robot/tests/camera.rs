//! Beacons by camera, on pictures the project renders itself: tags at known poses through
//! a pinhole camera, blurred, noisy and partly hidden.

use std::collections::HashMap;

use forage_core::{BeaconId, BeaconKind};
use forage_robot::camera::{
    render, tag_count, Detector, DirectoryFrames, GrayImage, Intrinsics, Occluder, Spoil, TagInView, TagTable, Undistorter,
};
use rand::{Rng, SeedableRng};

const CAMERA: Intrinsics = Intrinsics { width: 640, height: 480, fx: 600.0, fy: 600.0, cx: 320.0, cy: 240.0, distortion: [0.0; 5] };
/// A wide lens with strong barrel distortion, as a cheap webcam's.
const BARREL: Intrinsics = Intrinsics { distortion: [-0.3, 0.1, 0.001, -0.001, 0.0], ..CAMERA };
const TAG: f64 = 0.1;

/// A tag `distance` metres away at `bearing` (radians, left positive), turned by `yaw`,
/// its centre `height` metres below the camera's axis.
fn placed(id: u32, distance: f64, bearing: f64, yaw: f64, height: f64) -> TagInView {
    TagInView { id, center: [-distance * bearing.sin(), height, distance * bearing.cos()], yaw, size: TAG }
}

#[test]
fn bearing_within_2_degrees_and_distance_within_5_percent() {
    let mut detector = Detector::new(TAG, 2);
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
    let (mut seen, mut worst_bearing, mut worst_distance) = (0, 0f64, 0f64);
    for case in 0..60 {
        // A pose with the whole tag, white border too, inside the picture.
        let (distance, bearing, yaw, height) = loop {
            let (distance, bearing) = (rng.random_range(0.4..2.5), rng.random_range(-25f64..25.0).to_radians());
            let (yaw, height) = (rng.random_range(-40f64..40.0).to_radians(), rng.random_range(-0.05..0.05));
            let half = TAG * 10.0 / 8.0 / 2.0;
            let corners = [-1.0, 1.0].map(|side| {
                let tag = placed(0, distance, bearing, yaw, height);
                let x = tag.center[0] + side * half * yaw.cos();
                let z = tag.center[2] + side * half * yaw.sin();
                CAMERA.cx + CAMERA.fx * x / z
            });
            if corners.iter().all(|&u| (5.0..CAMERA.width as f64 - 5.0).contains(&u)) {
                break (distance, bearing, yaw, height);
            }
        };
        let id = rng.random_range(0..tag_count());
        let spoil = Spoil { blur: 1, noise: 6.0, seed: case };
        let frame = render(&CAMERA, &[placed(id, distance, bearing, yaw, height)], &[], spoil);
        let found = detector.detect(&frame, &CAMERA);
        assert_eq!(found.len(), 1, "case {case}: tag {id} at {distance:.2} m, {:.1} degrees: found {found:?}", bearing.to_degrees());
        let (got_bearing, got_distance) = found[0].bearing_and_distance();
        assert_eq!(found[0].id, id, "case {case}");
        let error = (got_bearing - bearing).to_degrees().abs();
        assert!(error <= 2.0, "case {case}: bearing off by {error:.2} degrees");
        assert!((got_distance / distance - 1.0).abs() <= 0.05, "case {case}: {got_distance:.3} m for {distance:.3} m");
        (worst_bearing, worst_distance) = (worst_bearing.max(error), worst_distance.max((got_distance / distance - 1.0).abs()));
        seen += 1;
    }
    assert_eq!(seen, 60);
    eprintln!("60 tags: worst bearing error {worst_bearing:.2} degrees, worst distance error {:.1}%", 100.0 * worst_distance);
}

#[test]
fn a_tag_a_fifth_to_half_hidden_is_not_seen_or_seen_as_itself() {
    let mut detector = Detector::new(TAG, 2);
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(5);
    let (mut hidden, mut still_seen) = (0, 0);
    for case in 0..120 {
        let id = rng.random_range(0..tag_count());
        let tag = placed(id, rng.random_range(0.5..1.5), rng.random_range(-15f64..15.0).to_radians(), rng.random_range(-30f64..30.0).to_radians(), 0.0);
        // The tag's width in the picture, white border included (`width` across, about its
        // centre; a turned tag is narrower, so the cover is at least what is said), then a
        // fifth up to half of it covered, from a side chosen in turn, the rest of the
        // picture around it left clear.
        let width = TAG * 10.0 / 8.0 * CAMERA.fx / tag.center[2];
        let (u, v) = (CAMERA.cx + CAMERA.fx * tag.center[0] / tag.center[2], CAMERA.cy + CAMERA.fy * tag.center[1] / tag.center[2]);
        let half = width / 2.0;
        let (x0, y0, x1, y1) = (u - 2.0 * half, v - 2.0 * half, u + 2.0 * half, v + 2.0 * half);
        let cover = width * rng.random_range(0.2..0.5);
        let occluder = match case % 4 {
            0 => Occluder { x0, y0, x1: u - half + cover, y1, shade: 40 },
            1 => Occluder { x0: u + half - cover, y0, x1, y1, shade: 220 },
            2 => Occluder { x0, y0, x1, y1: v - half + cover, shade: 90 },
            _ => Occluder { x0, y0: v + half - cover, x1, y1, shade: 0 },
        };
        let frame = render(&CAMERA, &[tag], &[occluder], Spoil { blur: 1, noise: 6.0, seed: case });
        let found = detector.detect(&frame, &CAMERA);
        assert!(found.iter().all(|d| d.id == id), "case {case}: tag {id} half hidden was read as {:?}", found.iter().map(|d| d.id).collect::<Vec<_>>());
        if found.is_empty() { hidden += 1 } else { still_seen += 1 }
    }
    assert!(hidden > 0 && still_seen > 0, "both outcomes happen: {hidden} hidden, {still_seen} seen");
    eprintln!("120 tags a fifth to half hidden: {hidden} not seen, {still_seen} seen as themselves, none as another");
}

#[test]
fn several_tags_become_sightings_in_the_robot_frame() {
    let tags = [placed(7, 1.0, 20f64.to_radians(), 0.0, 0.0), placed(12, 1.6, -10f64.to_radians(), 0.3, 0.0), placed(400, 0.8, 0.0, 0.0, 0.0)];
    let frame = render(&CAMERA, &tags, &[], Spoil { blur: 1, noise: 4.0, seed: 1 });
    let mut detector = Detector::new(TAG, 2);
    let found = detector.detect(&frame, &CAMERA);
    assert_eq!(found.len(), 3);
    let table = TagTable {
        beacons: HashMap::from([(7, (BeaconId(5), BeaconKind::Regular)), (12, (BeaconId(0), BeaconKind::Nest))]),
        camera_forward: 0.05,
    };
    let sightings = table.sightings(&found);
    assert_eq!(sightings.iter().map(|s| s.beacon).collect::<Vec<_>>(), [BeaconId(0), BeaconId(5)], "tag 400 is no beacon's");
    let nest = sightings[0].offset;
    let expected = forage_core::Vec2::new(1.6 * (-10f64).to_radians().cos() + 0.05, 1.6 * (-10f64).to_radians().sin());
    assert!((nest - expected).length() < 0.05 * 1.6, "the nest at {nest:?}, expected {expected:?}");
    assert_eq!(sightings[0].kind, BeaconKind::Nest);
}

#[test]
fn frames_come_from_a_directory_in_name_order() {
    let directory = std::env::temp_dir().join(format!("forage-frames-{}", std::process::id()));
    std::fs::create_dir_all(&directory).unwrap();
    for (i, id) in [3u32, 1, 2].iter().enumerate() {
        let frame = render(&CAMERA, &[placed(*id, 1.0, 0.0, 0.0, 0.0)], &[], Spoil { blur: 0, noise: 0.0, seed: 0 });
        frame.write(&directory.join(format!("frame-{i}.{}", if i == 1 { "pgm" } else { "png" }))).unwrap();
    }
    std::fs::write(directory.join("notes.txt"), "not a picture").unwrap();
    let mut detector = Detector::new(TAG, 1);
    let ids: Vec<u32> = DirectoryFrames::open(&directory)
        .unwrap()
        .map(|frame| detector.detect(&frame.unwrap(), &CAMERA)[0].id)
        .collect();
    assert_eq!(ids, [3, 1, 2]);
    let read_back: GrayImage = GrayImage::read(&directory.join("frame-1.pgm")).unwrap();
    assert_eq!((read_back.width, read_back.height), (640, 480));
    std::fs::remove_dir_all(&directory).unwrap();
    assert!(DirectoryFrames::open(&directory).is_err(), "a missing directory is an error");
}

#[test]
fn undistortion_puts_a_wide_lens_right() {
    let mut detector = Detector::new(TAG, 2);
    let undistorter = Undistorter::new(&BARREL);
    let (mut worst_raw, mut worst_undistorted) = (0f64, 0f64);
    for (case, bearing) in [-22.0f64, -15.0, 15.0, 22.0].into_iter().enumerate() {
        let tag = placed(case as u32 + 10, 0.9, bearing.to_radians(), 0.0, 0.08);
        let frame = render(&BARREL, &[tag], &[], Spoil { blur: 1, noise: 4.0, seed: case as u64 });
        let error = |found: &[forage_robot::camera::Detection]| {
            assert_eq!(found.len(), 1, "{bearing} degrees: {found:?}");
            let (got, distance) = found[0].bearing_and_distance();
            ((got.to_degrees() - bearing).abs(), (distance / 0.9 - 1.0).abs())
        };
        let (raw, _) = error(&detector.detect(&frame, &BARREL.pinhole()));
        let (undistorted, distance) = error(&detector.detect(&undistorter.undistort(&frame), &BARREL.pinhole()));
        assert!(undistorted <= 2.0 && distance <= 0.05, "{bearing} degrees: {undistorted:.2} degrees, distance {:.1}% off", 100.0 * distance);
        (worst_raw, worst_undistorted) = (worst_raw.max(raw), worst_undistorted.max(undistorted));
    }
    assert!(worst_raw > 0.5 && worst_undistorted * 4.0 < worst_raw, "undistortion matters: {worst_raw:.2} degrees as taken, {worst_undistorted:.2} undistorted");
    eprintln!("barrel lens: worst bearing error {worst_raw:.2} degrees as taken, {worst_undistorted:.2} undistorted");
}

#[test]
fn distortion_and_its_inverse_agree() {
    for &(x, y) in &[(0.0, 0.0), (0.3, -0.2), (-0.5, 0.35), (0.1, 0.4)] {
        let (xd, yd) = BARREL.distort(x, y);
        let (ux, uy) = BARREL.undistort(xd, yd);
        assert!((ux - x).abs() < 1e-9 && (uy - y).abs() < 1e-9, "({x}, {y}) came back as ({ux}, {uy})");
    }
}
