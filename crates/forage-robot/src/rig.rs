//! A bench rig: the robot without its hardware. The motor board's firmware runs in simavr
//! inside board-sim's model of the body (`firmware/board-sim`), on a pseudo-terminal that
//! the runtime opens as it would a Uno's serial port; the camera draws the beacons' tags
//! as seen from the pose board-sim reports. The runtime above is the robot's, unchanged.
//!
//! The rendered beacons stand where `robot.toml` puts them (`at`) for the whole run: the
//! rig is for trying a configuration, the motes and the runtime, not for foraging.

use std::io::{BufRead, BufReader};
use std::os::fd::OwnedFd;
use std::process::{Child, Command as Process, Stdio};
use std::sync::{Arc, Mutex};
use std::thread;
use std::time::{Duration, Instant};

use forage_core::geometry::wrap_angle;
use forage_core::Vec2;

use crate::body::{Camera, Pose};
use crate::camera::{render, GrayImage, Intrinsics, Spoil, TagInView};
use crate::config::{RobotConfig, SimulatorConfig};

/// board-sim running the firmware, and the body's true pose as it reports it.
pub struct BenchRig {
    child: Child,
    /// The serial port to open.
    pub port: String,
    truth: Arc<Mutex<Option<Pose>>>,
    start: Pose,
    /// The terminal's own end, held open while the runtime and board-sim use it.
    _terminal: OwnedFd,
}

impl BenchRig {
    /// Start board-sim for a robot of `config`.
    pub fn start(simulator: &SimulatorConfig, config: &RobotConfig) -> Result<BenchRig, String> {
        let pty = nix::pty::openpty(None, None).map_err(|e| format!("a pseudo-terminal for board-sim: {e}"))?;
        let port = nix::unistd::ttyname(&pty.slave).map_err(|e| format!("the pseudo-terminal's name: {e}"))?;
        let master = pty.master.try_clone().map_err(|e| format!("the pseudo-terminal: {e}"))?;
        let body = &config.body;
        let mut child = Process::new(&simulator.board_sim)
            .arg(&simulator.firmware)
            .args(["--max-speed", &format!("{}", body.max_speed * 1000.0)])
            .args(["--ticks-per-m", &body.ticks_per_m.to_string()])
            .args(["--wheel-base", &format!("{}", body.wheel_base * 1000.0)])
            .args(simulator.beacon_in_jaws.then_some("--beacon"))
            .stdin(Stdio::from(master))
            .stdout(Stdio::from(pty.master))
            .stderr(Stdio::piped())
            .spawn()
            .map_err(|e| format!("{}: {e}", simulator.board_sim.display()))?;
        let [x, y, heading] = simulator.start;
        let start = Pose { x, y, heading };
        let truth = Arc::new(Mutex::new(None));
        let report = Arc::clone(&truth);
        let stderr = child.stderr.take().expect("piped");
        thread::spawn(move || {
            // t_ms x_mm y_mm heading_deg ... (firmware/board-sim/board_sim.c); other lines
            // are board-sim's messages, passed on.
            for line in BufReader::new(stderr).lines().map_while(Result::ok) {
                let fields: Result<Vec<f64>, _> = line.split_whitespace().map(str::parse).collect();
                match fields.as_deref() {
                    Ok(&[_, x, y, heading, _, _, _, _]) => {
                        let moved = Pose { x: x / 1000.0, y: y / 1000.0, heading: heading.to_radians() };
                        *report.lock().expect("truth") = Some(moved);
                    }
                    _ => eprintln!("{line}"),
                }
            }
        });
        let rig = BenchRig { child, port: port.to_string_lossy().into_owned(), truth, start, _terminal: pty.slave };
        // The camera draws from the pose: wait for board-sim's first report of it.
        let deadline = Instant::now() + Duration::from_secs_f64(config.board.boot_s);
        while rig.pose().is_none() {
            if Instant::now() > deadline {
                return Err(format!("{}: no pose reported within board.boot_s", simulator.board_sim.display()));
            }
            thread::sleep(Duration::from_millis(5));
        }
        Ok(rig)
    }

    /// Where the body truly is, in the world of `robot.toml`'s `at`.
    pub fn pose(&self) -> Option<Pose> {
        true_pose(&self.truth, self.start)
    }

    /// A camera that draws the beacons of `config` from the true pose.
    pub fn camera(&self, config: &RobotConfig) -> RenderedCamera {
        let tags = config
            .beacons
            .iter()
            .filter_map(|entry| {
                let [x, y] = entry.at?;
                Some((*entry.tags.first()?, Vec2::new(x, y)))
            })
            .collect();
        RenderedCamera {
            truth: Arc::clone(&self.truth),
            start: self.start,
            intrinsics: config.camera.lens,
            tag_size: config.camera.tag_size,
            forward: config.camera.forward,
            tags,
            frames: 0,
        }
    }
}

impl Drop for BenchRig {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// Frames drawn from the rig's true pose: each beacon's first tag facing the camera at
/// its height, with a little blur and noise.
pub struct RenderedCamera {
    truth: Arc<Mutex<Option<Pose>>>,
    start: Pose,
    intrinsics: Intrinsics,
    tag_size: f64,
    forward: f64,
    tags: Vec<(u32, Vec2)>,
    frames: u64,
}

/// The body's true pose in the world: board-sim's report, from the start pose.
fn true_pose(truth: &Mutex<Option<Pose>>, start: Pose) -> Option<Pose> {
    let moved = (*truth.lock().expect("truth"))?;
    let place = start.place(Vec2::new(moved.x, moved.y));
    Some(Pose { x: place.x, y: place.y, heading: wrap_angle(start.heading + moved.heading) })
}

impl Camera for RenderedCamera {
    fn frame(&mut self) -> Result<GrayImage, String> {
        let pose = true_pose(&self.truth, self.start).ok_or("board-sim has not reported the body's pose")?;
        let heading = pose.heading;
        let eye = Vec2::new(pose.x, pose.y) + Vec2::from_angle(heading) * self.forward;
        let in_view: Vec<TagInView> = self
            .tags
            .iter()
            .filter_map(|&(id, at)| {
                let seen = (at - eye).turned(Vec2::from_angle(-heading)); // x ahead, y left
                // Camera frame: x right, y down, z ahead; the tag at the camera's height.
                (seen.x > 0.1).then_some(TagInView { id, center: [-seen.y, 0.0, seen.x], yaw: 0.0, size: self.tag_size })
            })
            .collect();
        self.frames += 1;
        Ok(render(&self.intrinsics, &in_view, &[], Spoil { blur: 1, noise: 2.0, seed: self.frames }))
    }
}
