//! Beacons by camera: each beacon wears an AprilTag (family tag36h11; the paper's robots
//! read barcodes for the same purpose), found by Debian's libapriltag, and each detection
//! becomes the controller's `Sighting` (bearing and distance in the robot's frame) from the
//! tag's estimated pose and the camera's intrinsics.
//!
//! Also here: a renderer of tags seen through a pinhole camera, with blur, noise and
//! occluders, for tests and for a camera fed from a simulated world; and frames from a
//! directory of images.

use std::collections::HashMap;
use std::ffi::c_void;
use std::path::{Path, PathBuf};
use std::ptr::NonNull;

use forage_core::{BeaconId, BeaconKind, Sighting, Vec2};
use rand::SeedableRng;
use rand_distr::{Distribution, Normal};

/// A camera's intrinsics, in pixels (camera frame: x right, y down, z forward): a pinhole
/// and its lens distortion, as `beaconforage camera calibrate` measures them.
#[derive(Clone, Copy, Debug, PartialEq, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Intrinsics {
    pub width: u32,
    pub height: u32,
    pub fx: f64,
    pub fy: f64,
    pub cx: f64,
    pub cy: f64,
    /// Brown-Conrady distortion as OpenCV writes it: k1, k2, p1, p2, k3 (all 0: none).
    pub distortion: [f64; 5],
}

impl Intrinsics {
    /// Where the lens puts the point of normalized pinhole coordinates (x, y): its
    /// distorted normalized coordinates.
    pub fn distort(&self, x: f64, y: f64) -> (f64, f64) {
        let [k1, k2, p1, p2, k3] = self.distortion;
        let r2 = x * x + y * y;
        let radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3));
        (x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x), y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y)
    }

    /// The pinhole coordinates a distorted point came from: `distort` undone by fixed-point
    /// iteration (as OpenCV's undistortPoints does), exact to far below a pixel for the
    /// distortion of ordinary lenses.
    pub fn undistort(&self, xd: f64, yd: f64) -> (f64, f64) {
        if self.distortion == [0.0; 5] {
            return (xd, yd);
        }
        let (mut x, mut y) = (xd, yd);
        for _ in 0..20 {
            let (dx, dy) = self.distort(x, y);
            (x, y) = (x + xd - dx, y + yd - dy);
        }
        (x, y)
    }

    /// The same camera without its lens distortion: what `Undistorter` makes of its frames.
    pub fn pinhole(&self) -> Intrinsics {
        Intrinsics { distortion: [0.0; 5], ..*self }
    }
}

/// Takes the lens distortion out of a camera's frames, so that the detector, which assumes
/// a pinhole, measures bearings right across the picture. The source point of every pixel
/// is computed once.
#[derive(Clone, Debug)]
pub struct Undistorter {
    width: u32,
    height: u32,
    /// For each output pixel, the point of the camera's frame to sample (pixels).
    sources: Vec<(f32, f32)>,
}

impl Undistorter {
    pub fn new(camera: &Intrinsics) -> Undistorter {
        let (w, h) = (camera.width, camera.height);
        let sources = (0..h)
            .flat_map(|v| (0..w).map(move |u| (u, v)))
            .map(|(u, v)| {
                let (x, y) = ((f64::from(u) - camera.cx) / camera.fx, (f64::from(v) - camera.cy) / camera.fy);
                let (xd, yd) = camera.distort(x, y);
                ((camera.fx * xd + camera.cx) as f32, (camera.fy * yd + camera.cy) as f32)
            })
            .collect();
        Undistorter { width: w, height: h, sources }
    }

    /// `frame` as the camera's pinhole would have taken it (bilinear; outside the frame, black).
    pub fn undistort(&self, frame: &GrayImage) -> GrayImage {
        assert_eq!((frame.width, frame.height), (self.width, self.height), "a frame of this camera");
        let (w, h) = (self.width as usize, self.height as usize);
        let at = |x: usize, y: usize| f32::from(frame.pixels[y * w + x]);
        let pixels = self
            .sources
            .iter()
            .map(|&(sx, sy)| {
                if !(0.0..(w - 1) as f32).contains(&sx) || !(0.0..(h - 1) as f32).contains(&sy) {
                    return 0;
                }
                let (x, y) = (sx as usize, sy as usize);
                let (fx, fy) = (sx - x as f32, sy - y as f32);
                let top = at(x, y) * (1.0 - fx) + at(x + 1, y) * fx;
                let bottom = at(x, y + 1) * (1.0 - fx) + at(x + 1, y + 1) * fx;
                (top * (1.0 - fy) + bottom * fy).round() as u8
            })
            .collect();
        GrayImage { width: self.width, height: self.height, pixels }
    }
}

/// An 8-bit grey image, row by row.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct GrayImage {
    pub width: u32,
    pub height: u32,
    pub pixels: Vec<u8>,
}

impl GrayImage {
    /// A picture file (PNG, PGM) as grey.
    pub fn read(path: &Path) -> Result<GrayImage, String> {
        let picture = image::open(path).map_err(|e| format!("{}: {e}", path.display()))?.into_luma8();
        let (width, height) = picture.dimensions();
        Ok(GrayImage { width, height, pixels: picture.into_raw() })
    }

    /// Write as PNG or PGM, by the extension.
    pub fn write(&self, path: &Path) -> Result<(), String> {
        image::GrayImage::from_raw(self.width, self.height, self.pixels.clone())
            .expect("pixels for every point")
            .save(path)
            .map_err(|e| format!("{}: {e}", path.display()))
    }
}

/// One tag found in a frame: its id, how sure the decoding was, and its centre in the
/// camera frame (metres).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Detection {
    pub id: u32,
    /// Bits corrected to decode it (0 to 2).
    pub hamming: u32,
    pub margin: f64,
    pub corners: [[f64; 2]; 4],
    pub position: [f64; 3],
}

impl Detection {
    /// Bearing (radians, positive to the left, 0 straight ahead) and distance on the ground
    /// (metres) from the camera.
    pub fn bearing_and_distance(&self) -> (f64, f64) {
        let [x, _, z] = self.position;
        (libm::atan2(-x, z), libm::hypot(x, z))
    }
}

#[repr(C)]
struct RawTag {
    id: i32,
    hamming: i32,
    margin: f64,
    corners: [[f64; 2]; 4],
    position: [f64; 3],
    pose_error: f64,
}

unsafe extern "C" {
    fn forage_tags_open(threads: i32) -> *mut c_void;
    fn forage_tags_close(handle: *mut c_void);
    fn forage_tags_detect(
        handle: *mut c_void,
        pixels: *const u8,
        width: i32,
        height: i32,
        tag_size: f64,
        fx: f64,
        fy: f64,
        cx: f64,
        cy: f64,
        out: *mut RawTag,
        room: i32,
    ) -> i32;
    fn forage_tags_pattern(id: i32, out: *mut u8, room: i32) -> i32;
    fn forage_tags_count() -> i32;
    fn forage_tags_border_cells() -> i32;
}

/// libapriltag's detector for tag36h11, with the size of the tags it looks for.
pub struct Detector {
    handle: NonNull<c_void>,
    /// The side of a tag's black square, metres.
    pub tag_size: f64,
}

// The detector is used by one thread at a time (`&mut self`); libapriltag keeps no
// thread-bound state.
unsafe impl Send for Detector {}

/// The most tags one frame reports.
const MAX_TAGS: usize = 64;

impl Detector {
    /// A detector for tags of `tag_size` metres, on `threads` threads.
    pub fn new(tag_size: f64, threads: u32) -> Detector {
        // SAFETY: the shim allocates and owns the detector; null only when out of memory.
        let handle = NonNull::new(unsafe { forage_tags_open(threads.max(1) as i32) }).expect("libapriltag's detector");
        Detector { handle, tag_size }
    }

    /// The tags in `frame`, seen by a pinhole camera of `intrinsics` (take a real lens's
    /// distortion out first, with `Undistorter`).
    pub fn detect(&mut self, frame: &GrayImage, intrinsics: &Intrinsics) -> Vec<Detection> {
        assert_eq!(frame.pixels.len(), (frame.width * frame.height) as usize, "a frame of width x height pixels");
        let mut raw: Vec<RawTag> = Vec::with_capacity(MAX_TAGS);
        let i = intrinsics;
        // SAFETY: the image buffer outlives the call and is width x height bytes (checked);
        // the shim writes at most MAX_TAGS entries into `raw`'s capacity and returns how many.
        let found = unsafe {
            forage_tags_detect(
                self.handle.as_ptr(),
                frame.pixels.as_ptr(),
                frame.width as i32,
                frame.height as i32,
                self.tag_size,
                i.fx,
                i.fy,
                i.cx,
                i.cy,
                raw.as_mut_ptr(),
                MAX_TAGS as i32,
            )
        };
        // SAFETY: the first `found` entries were written by the shim.
        unsafe { raw.set_len(found.clamp(0, MAX_TAGS as i32) as usize) };
        raw.iter()
            .map(|t| Detection { id: t.id as u32, hamming: t.hamming as u32, margin: t.margin, corners: t.corners, position: t.position })
            .collect()
    }
}

impl Drop for Detector {
    fn drop(&mut self) {
        // SAFETY: the handle came from forage_tags_open and is closed once.
        unsafe { forage_tags_close(self.handle.as_ptr()) }
    }
}

/// Which beacon wears which tag, and where the camera sits on the robot.
#[derive(Clone, Debug, Default)]
pub struct TagTable {
    pub beacons: HashMap<u32, (BeaconId, BeaconKind)>,
    /// How far ahead of the robot's centre the camera is, metres.
    pub camera_forward: f64,
}

impl TagTable {
    /// The sightings of a frame's detections: each tag of a known beacon as an offset in
    /// the robot's frame (x forward, y left), in beacon id order; unknown tags are left out.
    pub fn sightings(&self, detections: &[Detection]) -> Vec<Sighting> {
        let mut sightings: Vec<Sighting> = detections
            .iter()
            .filter_map(|d| {
                let &(beacon, kind) = self.beacons.get(&d.id)?;
                let (bearing, distance) = d.bearing_and_distance();
                let offset = Vec2::from_angle(bearing) * distance + Vec2::new(self.camera_forward, 0.0);
                Some(Sighting { beacon, kind, offset })
            })
            .collect();
        sightings.sort_by_key(|s| s.beacon);
        sightings.dedup_by_key(|s| s.beacon);
        sightings
    }
}

/// A tag in front of the camera: its id, its centre in the camera frame (metres), how far
/// it is turned about the vertical (radians; 0 faces the camera) and its size (its black
/// square's side, metres).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TagInView {
    pub id: u32,
    pub center: [f64; 3],
    pub yaw: f64,
    pub size: f64,
}

/// A rectangle of the picture painted over, pixels from (x0, y0) to (x1, y1).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Occluder {
    pub x0: f64,
    pub y0: f64,
    pub x1: f64,
    pub y1: f64,
    pub shade: u8,
}

/// How a picture is spoilt: box blur of `blur` pixels each way, Gaussian noise of
/// `noise` grey levels, from `seed`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Spoil {
    pub blur: u32,
    pub noise: f64,
    pub seed: u64,
}

/// The pattern of tag `id`, one byte a cell, white border included, and its side in cells.
pub fn tag_pattern(id: u32) -> Option<(Vec<u8>, usize)> {
    let mut cells = vec![0u8; 64 * 64];
    // SAFETY: the shim writes at most `cells.len()` bytes.
    let side = unsafe { forage_tags_pattern(id as i32, cells.as_mut_ptr(), cells.len() as i32) };
    (side > 0).then(|| {
        cells.truncate((side * side) as usize);
        (cells, side as usize)
    })
}

/// How many tags the family has (ids 0 to this, exclusive).
pub fn tag_count() -> u32 {
    // SAFETY: no arguments; the shim reads the family's size.
    unsafe { forage_tags_count() as u32 }
}

/// The picture a camera of `intrinsics` (its lens distortion included) takes of `tags` on a
/// grey background, with `occluders` painted over and spoilt by `spoil`. Each pixel
/// averages 3 x 3 samples.
pub fn render(intrinsics: &Intrinsics, tags: &[TagInView], occluders: &[Occluder], spoil: Spoil) -> GrayImage {
    const BACKGROUND: f64 = 150.0;
    // SAFETY: no arguments.
    let border_cells = unsafe { forage_tags_border_cells() } as f64;
    let patterns: Vec<(Vec<u8>, usize)> = tags.iter().map(|t| tag_pattern(t.id).expect("a tag36h11 id")).collect();
    let (w, h) = (intrinsics.width as usize, intrinsics.height as usize);
    let mut picture = vec![0.0f64; w * h];
    for (index, value) in picture.iter_mut().enumerate() {
        let (px, py) = ((index % w) as f64, (index / w) as f64);
        let mut sum = 0.0;
        for sy in 0..3 {
            for sx in 0..3 {
                let (u, v) = (px + (sx as f64 + 0.5) / 3.0, py + (sy as f64 + 0.5) / 3.0);
                let (x, y) = intrinsics.undistort((u - intrinsics.cx) / intrinsics.fx, (v - intrinsics.cy) / intrinsics.fy);
                let ray = [x, y, 1.0];
                let mut nearest = (f64::INFINITY, BACKGROUND);
                for (tag, (cells, side)) in tags.iter().zip(&patterns) {
                    let (sin, cos) = (libm::sin(tag.yaw), libm::cos(tag.yaw));
                    // The tag's plane: normal towards the camera, axes right and down.
                    let normal = [sin, 0.0, -cos];
                    let right = [cos, 0.0, sin];
                    let along = dot(normal, ray);
                    if along.abs() < 1e-12 {
                        continue;
                    }
                    let t = dot(normal, tag.center) / along;
                    if t <= 0.0 || t >= nearest.0 {
                        continue;
                    }
                    let hit = [ray[0] * t - tag.center[0], ray[1] * t - tag.center[1], ray[2] * t - tag.center[2]];
                    let cell = tag.size / border_cells;
                    let half = *side as f64 / 2.0;
                    let (column, row) = (dot(hit, right) / cell + half, hit[1] / cell + half);
                    if (0.0..*side as f64).contains(&column) && (0.0..*side as f64).contains(&row) {
                        nearest = (t, f64::from(cells[row as usize * side + column as usize]));
                    }
                }
                sum += nearest.1;
            }
        }
        *value = sum / 9.0;
        for o in occluders {
            if (o.x0..o.x1).contains(&px) && (o.y0..o.y1).contains(&py) {
                *value = f64::from(o.shade);
            }
        }
    }
    let blurred = box_blur(&picture, w, h, spoil.blur as usize);
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(spoil.seed);
    let noise = Normal::new(0.0, spoil.noise.max(0.0)).expect("a noise level");
    let pixels = blurred.iter().map(|&v| (v + noise.sample(&mut rng)).round().clamp(0.0, 255.0) as u8).collect();
    GrayImage { width: intrinsics.width, height: intrinsics.height, pixels }
}

fn dot(a: [f64; 3], b: [f64; 3]) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

/// A box blur `radius` pixels each way, rows then columns, edges held.
fn box_blur(picture: &[f64], w: usize, h: usize, radius: usize) -> Vec<f64> {
    if radius == 0 {
        return picture.to_vec();
    }
    let pass = |source: &[f64], step: usize, count: usize, lines: usize, stride: usize| {
        let mut out = vec![0.0; source.len()];
        for line in 0..lines {
            for i in 0..count {
                let (from, to) = (i.saturating_sub(radius), (i + radius).min(count - 1));
                let total: f64 = (from..=to).map(|k| source[line * stride + k * step]).sum();
                out[line * stride + i * step] = total / (to - from + 1) as f64;
            }
        }
        out
    };
    let rows = pass(picture, 1, w, h, w);
    pass(&rows, w, h, w, 1)
}

/// Frames from a directory of pictures (PNG, PGM), in file-name order: a camera that was
/// recorded, or a world rendered ahead.
#[derive(Debug)]
pub struct DirectoryFrames {
    files: std::vec::IntoIter<PathBuf>,
}

impl DirectoryFrames {
    /// The pictures in `directory`.
    pub fn open(directory: &Path) -> Result<DirectoryFrames, String> {
        let mut files: Vec<PathBuf> = std::fs::read_dir(directory)
            .map_err(|e| format!("{}: {e}", directory.display()))?
            .filter_map(|entry| entry.ok().map(|e| e.path()))
            .filter(|p| p.extension().is_some_and(|e| ["png", "pgm"].contains(&e.to_string_lossy().to_lowercase().as_str())))
            .collect();
        if files.is_empty() {
            return Err(format!("{}: no .png or .pgm pictures", directory.display()));
        }
        files.sort();
        Ok(DirectoryFrames { files: files.into_iter() })
    }
}

impl Iterator for DirectoryFrames {
    type Item = Result<GrayImage, String>;

    fn next(&mut self) -> Option<Self::Item> {
        self.files.next().map(|path| GrayImage::read(&path))
    }
}
