//! The robot runtime: the paper's controller, unchanged, polled by a fixed-rate control
//! loop on the robot's computer. Each period the loop reads the motor board (odometry,
//! bumps, gripper; which also feeds the board's watchdog), polls the controller once, and
//! logs a frame of telemetry when the beacons' clock has ticked. Motor programs and radio
//! exchanges are futures that stay pending across periods, so neither stalls the loop.

use std::cell::RefCell;
use std::collections::{BTreeMap, HashMap};
use std::fs::File;
use std::future::Future;
use std::io::{BufWriter, Write};
use std::pin::pin;
use std::rc::Rc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::task::{Context, Waker};
use std::thread;
use std::time::{Duration, Instant};

use forage_core::{rng_stream, BeaconId, BeaconKind, Controller, Mode, RobotId, RobotState};
use forage_mote::client::{ClientConfig, LinkStats};
use serde::Serialize;

use crate::board::Board;
use crate::body::{Camera, Hardware, RobotBody};
use crate::camera::{DirectoryFrames, GrayImage};
use crate::config::{FrameSource, RobotConfig};
use crate::link::{RadioLink, UdpTransport};
use crate::motor_board::Command;
use crate::rig::BenchRig;

/// How a run of the robot ended.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Summary {
    pub seconds: f64,
    pub periods: u64,
    /// Periods the loop ran late by more than one period.
    pub overruns: u64,
    pub loop_iterations: u64,
    pub pellets_delivered: u64,
    /// What the beacon link did; None if the radio was still busy when the robot stopped.
    pub link: Option<LinkStats>,
}

/// How long a stopping robot gives its radio to release the locks it holds.
const RADIO_PATIENCE: Duration = Duration::from_secs(3);

/// Run the robot of `config` until `stop` is set, its `seconds` are over or its
/// `iterations` done.
pub fn run(config: &RobotConfig, stop: &AtomicBool) -> Result<Summary, String> {
    let rig = match &config.board.simulator {
        Some(simulator) => Some(BenchRig::start(simulator, config)?),
        None => None,
    };
    let port = match (&rig, &config.board.port) {
        (Some(rig), _) => rig.port.clone(),
        (None, Some(port)) => port.clone(),
        (None, None) => return Err("board: neither a port nor a simulator".into()),
    };
    let mut board = Board::open(&port, Duration::from_secs_f64(config.board.boot_s)).map_err(|e| format!("board {port}: {e}"))?;
    board.configure(config.body.geometry()).map_err(|e| format!("board {port}: {e}"))?;
    let camera: Box<dyn Camera> = match (&config.camera.source, &rig) {
        (FrameSource::Rendered, Some(rig)) => Box::new(rig.camera(config)),
        (FrameSource::Rendered, None) => return Err("camera: a rendered camera needs board.simulator".into()),
        (FrameSource::Directory(directory), _) => Box::new(Recorded(DirectoryFrames::open(directory)?)),
        (FrameSource::Device(device), _) => Box::new(crate::capture::Capture::open(device, &config.camera)?),
    };
    let hardware = Rc::new(RefCell::new(Hardware::new(board, camera, config)));

    let motes: HashMap<BeaconId, _> = config.beacons.iter().map(|entry| (BeaconId(entry.beacon), entry.mote)).collect();
    let transport = UdpTransport::bind(config.motes.bind, motes, config.motes.tick_ms)
        .map_err(|e| format!("motes: the robot's socket {}: {e}", config.motes.bind))?;
    let client = ClientConfig {
        ack_timeout_ms: config.motes.ack_timeout_ms,
        max_retransmit: config.motes.max_retransmit,
        double_send: config.motes.double_send,
        lease: config.motes.lease,
        key: config.key()?,
        ..ClientConfig::default()
    };
    let robot = RobotId(config.robot_id);
    let link = RadioLink::spawn(robot, transport, client, config.seed).map_err(|e| format!("the radio thread: {e}"))?;
    let readings = link.readings();
    let body = RobotBody::new(Rc::clone(&hardware), config, rng_stream(config.seed, 2));
    let mut controller = Controller::new(robot, config.controller_params(), rng_stream(config.seed, 1), body, link);

    let mut telemetry = Telemetry::create(config)?;
    let period = Duration::from_secs_f64(1.0 / config.body.control_hz);
    let started = Instant::now();
    let mut summary = Summary::default();
    let outcome = {
        let mut top_level = pin!(controller.top_level());
        let mut context = Context::from_waker(Waker::noop());
        let mut due = started;
        loop {
            let iterations = hardware.borrow().state.as_ref().map_or(0, |state| state.loop_iterations);
            if stop.load(Ordering::SeqCst)
                || config.seconds.is_some_and(|s| started.elapsed().as_secs_f64() >= s)
                || config.iterations.is_some_and(|n| iterations >= n)
            {
                break Ok(());
            }
            hardware.borrow_mut().sense();
            if hardware.borrow().failure.is_none() {
                let _ = top_level.as_mut().poll(&mut context); // TopLevel never returns
            }
            if let Some(failure) = hardware.borrow().failure.clone() {
                break Err(failure);
            }
            let truth = rig.as_ref().and_then(BenchRig::pose);
            if let Err(failure) = telemetry.observe(started.elapsed(), &hardware.borrow(), &readings.borrow(), truth, false) {
                break Err(failure);
            }
            summary.periods += 1;
            due += period;
            let now = Instant::now();
            if now < due {
                thread::sleep(due - now);
            } else {
                summary.overruns += u64::from(now - due > period);
                due = now; // late: start the next period now rather than catch up in a burst
            }
        }
    };
    let _ = hardware.borrow_mut().command(Command::Stop);
    let truth = rig.as_ref().and_then(BenchRig::pose);
    let closed = telemetry.observe(started.elapsed(), &hardware.borrow(), &readings.borrow(), truth, true);
    let hardware = hardware.borrow();
    summary.seconds = started.elapsed().as_secs_f64();
    summary.loop_iterations = controller.state.loop_iterations;
    summary.pellets_delivered = hardware.pellets_delivered;
    let Controller { link, .. } = controller;
    summary.link = link.finish(RADIO_PATIENCE);
    outcome.and(closed).map(|()| summary)
}

/// A recorded camera: the directory's frames in order, and an error once they run out.
struct Recorded(DirectoryFrames);

impl Camera for Recorded {
    fn frame(&mut self) -> Result<GrayImage, String> {
        self.0.next().unwrap_or_else(|| Err("the directory's frames are all used".into()))
    }
}

/// One line of the telemetry log: the robot and the beacons it knows of, at one tick of
/// the beacons' clock, with the snapshot's column names (docs/robot.md).
#[derive(Serialize)]
struct Frame {
    step: u64,
    t_ms: u64,
    pellets_delivered: u64,
    robot: RobotFrame,
    beacons: Vec<BeaconFrame>,
    /// The body's true pose, on a bench rig.
    truth: Option<[f64; 3]>,
}

#[derive(Serialize)]
struct RobotFrame {
    x: f64,
    y: f64,
    heading: f64,
    ferrying: bool,
    food: bool,
    beacons_carried: u32,
    c: i64,
    p: i64,
    n: i64,
    program: &'static str,
    loop_iterations: u64,
}

#[derive(Serialize)]
struct BeaconFrame {
    id: u32,
    kind: &'static str,
    x: f64,
    y: f64,
    deployed: Option<bool>,
    lock: Option<u32>,
    disused: Option<bool>,
    foraging: Option<f64>,
    ferrying: Option<f64>,
    wandering: Option<f64>,
    version: Option<u64>,
}

struct Telemetry {
    out: BufWriter<File>,
    path: String,
    tick_ms: u64,
    last_step: Option<u64>,
}

impl Telemetry {
    fn create(config: &RobotConfig) -> Result<Telemetry, String> {
        let path = config.telemetry.log.display().to_string();
        let file = File::create(&config.telemetry.log).map_err(|e| format!("telemetry log {path}: {e}"))?;
        Ok(Telemetry { out: BufWriter::new(file), path, tick_ms: u64::from(config.motes.tick_ms.max(1)), last_step: None })
    }

    /// Log a frame if the beacons' clock has ticked since the last one, or the run is
    /// `closing` (its last frame, counted as the next tick if one was logged this tick).
    fn observe(
        &mut self,
        elapsed: Duration,
        hardware: &Hardware,
        readings: &BTreeMap<BeaconId, forage_core::BeaconReading>,
        truth: Option<crate::body::Pose>,
        closing: bool,
    ) -> Result<(), String> {
        let t_ms = elapsed.as_millis() as u64;
        let mut step = t_ms / self.tick_ms;
        if self.last_step == Some(step) {
            if !closing {
                return Ok(());
            }
            step += 1; // steps stay increasing: the closing frame counts as the next tick
        }
        self.last_step = Some(step);
        let id = |beacon: Option<BeaconId>| beacon.map_or(-1, |b| i64::from(b.0));
        let state: Option<&RobotState> = hardware.state.as_ref();
        let robot = RobotFrame {
            x: hardware.pose.x,
            y: hardware.pose.y,
            heading: hardware.pose.heading,
            ferrying: state.is_some_and(|s| s.mode == Mode::Ferrying),
            food: hardware.pellet,
            beacons_carried: hardware.beacons_carried,
            c: id(state.and_then(|s| s.c)),
            p: id(state.and_then(|s| s.p)),
            n: id(state.and_then(|s| s.n)),
            program: hardware.activity.name(),
            loop_iterations: state.map_or(0, |s| s.loop_iterations),
        };
        let beacons = hardware
            .seen
            .iter()
            .map(|(&beacon, &(at, kind))| {
                let reading = readings.get(&beacon);
                BeaconFrame {
                    id: beacon.0,
                    kind: match kind {
                        BeaconKind::Nest => "nest",
                        BeaconKind::Food => "food",
                        BeaconKind::Regular => "regular",
                    },
                    x: at.x,
                    y: at.y,
                    deployed: reading.map(|r| r.status == forage_core::Status::Deployed),
                    lock: reading.and_then(|r| r.lock.map(|holder| holder.0)),
                    disused: reading.map(|r| r.disused),
                    foraging: reading.map(|r| r.pheromones.foraging),
                    ferrying: reading.map(|r| r.pheromones.ferrying),
                    wandering: reading.map(|r| r.pheromones.wandering),
                    version: reading.map(|r| r.version),
                }
            })
            .collect();
        let frame = Frame {
            step,
            t_ms,
            pellets_delivered: hardware.pellets_delivered,
            robot,
            beacons,
            truth: truth.map(|pose| [pose.x, pose.y, pose.heading]),
        };
        serde_json::to_writer(&mut self.out, &frame).map_err(|e| format!("telemetry log {}: {e}", self.path))?;
        // Flushed frame by frame: a robot switched off keeps its log up to then.
        self.out.write_all(b"\n").and_then(|()| self.out.flush()).map_err(|e| format!("telemetry log {}: {e}", self.path))
    }
}
