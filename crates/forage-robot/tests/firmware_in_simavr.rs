//! The motor board's firmware (`firmware/motor-board`), run in simavr inside a model of the
//! robot's body (`firmware/board-sim`), driven over its emulated UART by this crate's
//! driver (`forage_robot::board`) through a pseudo-terminal, as a real Uno's USB serial
//! port would be opened. `make firmware` builds both (the top-level `make test` does).
//!
//! The model's truth (where the body is, what the motors get) comes on board-sim's stderr,
//! stamped with simulated time, which board-sim paces to the wall clock as a real board is.

use std::io::{BufRead, BufReader};
use std::os::fd::OwnedFd;
use std::path::PathBuf;
use std::process::{Child, Command as Process, Stdio};
use std::sync::{Arc, Mutex};
use std::thread;
use std::time::{Duration, Instant};

use forage_robot::board::{Board, BoardError, Geometry};
use forage_robot::motor_board::{encode_command, Command, Gripper, Motion, Refusal, Reply, Sensors};

const GEOMETRY: Geometry = Geometry { ticks_per_m: 5000, wheel_base_mm: 120, max_speed_mm_s: 400, watchdog_ms: 500 };
const RADIUS_MM: f64 = 80.0;

/// The body's true state at one moment of simulated time.
#[derive(Clone, Copy, Debug)]
struct Truth {
    t_ms: u64,
    x: f64,
    y: f64,
    heading_deg: f64,
    left_pwm: i32,
    right_pwm: i32,
}

/// board-sim on one end of a pseudo-terminal, this crate's `Board` on the other.
struct Rig {
    child: Child,
    board: Board,
    truth: Arc<Mutex<Vec<Truth>>>,
    /// The terminal's own end, held open while the driver and board-sim use it.
    _terminal: OwnedFd,
}

fn built(name: &str) -> PathBuf {
    let path = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../firmware/build").join(name);
    assert!(path.exists(), "{} is missing: build the firmware and board-sim first (`make firmware`)", path.display());
    path
}

impl Rig {
    /// board-sim with the firmware and `options`, its UART on a pseudo-terminal whose
    /// other end the driver opens as a serial port.
    fn start(options: &[&str]) -> Rig {
        let pty = nix::pty::openpty(None, None).expect("a pseudo-terminal");
        let path = nix::unistd::ttyname(&pty.slave).expect("its name").to_string_lossy().into_owned();
        let mut child = Process::new(built("board-sim"))
            .arg(built("motor-board.elf"))
            .args(options)
            .stdin(Stdio::from(pty.master.try_clone().unwrap()))
            .stdout(Stdio::from(pty.master))
            .stderr(Stdio::piped())
            .spawn()
            .expect("board-sim starts");
        let err = child.stderr.take().unwrap();
        let truth = Arc::new(Mutex::new(Vec::new()));
        let log = truth.clone();
        thread::spawn(move || {
            for text in BufReader::new(err).lines().map_while(Result::ok) {
                let fields: Vec<f64> = text.split_whitespace().filter_map(|f| f.parse().ok()).collect();
                if let [t, x, y, heading, left, right, _, _] = fields[..] {
                    log.lock().unwrap().push(Truth { t_ms: t as u64, x, y, heading_deg: heading, left_pwm: left as i32, right_pwm: right as i32 });
                }
            }
        });
        let board = Board::open(&path, Duration::from_secs(3)).expect("the board answers hello");
        Rig { child, board, truth, _terminal: pty.slave }
    }

    fn configured(options: &[&str]) -> Rig {
        let mut rig = Rig::start(options);
        rig.board.configure(GEOMETRY).unwrap();
        rig
    }

    fn ask(&mut self, command: &Command) -> Result<Reply, BoardError> {
        self.board.ask(command)
    }

    /// Poll every 20 ms (which feeds the watchdog) until `done`, at most `seconds` of
    /// board-sim's clock. Durations here are the simulated AVR's: a loaded machine runs
    /// simavr slower than real time, and the firmware's timing is what is tested.
    fn poll_until(&mut self, seconds: f64, done: impl Fn(&Sensors) -> bool) -> Sensors {
        let deadline = self.clock_ms() + (seconds * 1000.0) as u64;
        loop {
            let sensors = self.board.sense().unwrap();
            if done(&sensors) {
                return sensors;
            }
            assert!(self.clock_ms() < deadline, "not done after {seconds} s: {sensors:?}");
            thread::sleep(Duration::from_millis(20));
        }
    }

    /// Board-sim's clock: its last report's time.
    fn clock_ms(&self) -> u64 {
        self.truth().last().map_or(0, |t| t.t_ms)
    }

    /// Wait, doing nothing, until board-sim's clock reads `until_ms` (by the wall, at most
    /// a minute: board-sim has stopped by then).
    fn wait_until(&self, until_ms: u64) {
        let patience = Instant::now() + Duration::from_secs(60);
        while self.clock_ms() < until_ms {
            assert!(Instant::now() < patience, "board-sim's clock stopped at {} ms", self.clock_ms());
            thread::sleep(Duration::from_millis(10));
        }
    }

    fn truth(&self) -> Vec<Truth> {
        self.truth.lock().unwrap().clone()
    }

    fn now(&self) -> Truth {
        thread::sleep(Duration::from_millis(30)); // the next telemetry line
        *self.truth().last().expect("board-sim reports the body's state")
    }
}

impl Drop for Rig {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

fn refused(result: Result<Reply, BoardError>) -> Refusal {
    match result {
        Err(BoardError::Refused { refusal, .. }) => refusal,
        other => panic!("expected a refusal, got {other:?}"),
    }
}

fn finished(s: &Sensors) -> bool {
    !matches!(s.motion, Motion::Driving | Motion::Turning | Motion::Wheels)
}

#[test]
fn motion_waits_for_the_geometry() {
    let mut rig = Rig::start(&[]);
    assert_eq!(refused(rig.ask(&Command::Wheels { left_mm_s: 100, right_mm_s: 100 })), Refusal::NotConfigured);
    rig.board.configure(GEOMETRY).unwrap();
    assert_eq!(refused(rig.ask(&Command::Wheels { left_mm_s: 500, right_mm_s: 0 })), Refusal::BadValue, "over the maximum speed");
    assert_eq!(rig.ask(&Command::Stop).unwrap(), Reply::Done);
}

#[test]
fn a_drive_covers_its_distance() {
    let mut board = Rig::configured(&[]);
    assert_eq!(board.ask(&Command::Drive { distance_mm: 300, speed_mm_s: 150 }).unwrap(), Reply::Done);
    let sensors = board.poll_until(5.0, finished);
    assert_eq!(sensors.motion, Motion::Done);
    let end = board.now();
    assert!((end.x - 300.0).abs() <= 6.0, "drove {:.1} mm of 300", end.x);
    assert!(end.y.abs() < 3.0 && end.heading_deg.abs() < 2.0, "not straight: {end:?}");
    assert_eq!((end.left_pwm, end.right_pwm), (0, 0), "the motors are off once there");
    let expected = 300 * GEOMETRY.ticks_per_m as i32 / 1000;
    assert!((sensors.left_ticks - expected).abs() <= 15 && (sensors.right_ticks - expected).abs() <= 15, "{sensors:?}");
}

#[test]
fn a_turn_turns_its_angle() {
    let mut board = Rig::configured(&[]);
    assert_eq!(board.ask(&Command::Turn { angle_mrad: 1571, speed_mm_s: 80 }).unwrap(), Reply::Done);
    assert_eq!(board.poll_until(5.0, finished).motion, Motion::Done);
    let end = board.now();
    assert!((end.heading_deg - 90.0).abs() <= 3.0, "turned {:.1} degrees of 90", end.heading_deg);
    assert!(end.x.abs() < 3.0 && end.y.abs() < 3.0, "a turn on the spot moved the robot: {end:?}");
}

#[test]
fn a_bump_stops_the_robot_and_it_may_back_away() {
    let mut board = Rig::configured(&["--wall", "300"]);
    assert_eq!(board.ask(&Command::Drive { distance_mm: 1000, speed_mm_s: 150 }).unwrap(), Reply::Done);
    let sensors = board.poll_until(5.0, finished);
    assert_eq!(sensors.motion, Motion::Bumped);
    assert_eq!(sensors.bumps, 3);
    let end = board.now();
    assert!((end.x - (300.0 - RADIUS_MM)).abs() < 2.0 && (end.left_pwm, end.right_pwm) == (0, 0), "{end:?}");
    assert!(sensors.ir_mm[2] < 60, "the front IR sensor sees the wall: {:?}", sensors.ir_mm);
    assert_eq!(board.ask(&Command::Drive { distance_mm: -50, speed_mm_s: 100 }).unwrap(), Reply::Done);
    assert_eq!(board.poll_until(5.0, finished).motion, Motion::Done, "backing away from the wall is allowed");
    assert!((board.now().x - (300.0 - RADIUS_MM - 50.0)).abs() < 3.0);
}

#[test]
fn the_watchdog_stops_the_motors_when_the_host_falls_silent() {
    let mut board = Rig::configured(&[]);
    assert_eq!(board.ask(&Command::Wheels { left_mm_s: 150, right_mm_s: 150 }).unwrap(), Reply::Done);
    let last_frame = board.clock_ms();
    board.wait_until(last_frame + 1200); // the host is silent
    let truth = board.truth();
    let moving = truth.iter().filter(|t| t.t_ms > last_frame && t.left_pwm != 0).count();
    assert!(moving > 0, "the wheels never turned");
    let stopped = truth.iter().find(|t| t.t_ms > last_frame + 50 && t.left_pwm == 0 && t.right_pwm == 0).expect("the motors stop");
    let after = stopped.t_ms - last_frame;
    assert!(after <= u64::from(GEOMETRY.watchdog_ms) + 40, "stopped {after} ms after the last frame, the watchdog is {} ms", GEOMETRY.watchdog_ms);
    assert_eq!(board.board.sense().unwrap().motion, Motion::Watchdog);
}

#[test]
fn a_corrupted_frame_is_refused_and_moves_nothing() {
    let mut board = Rig::configured(&[]);
    let start = board.now();
    let sequence = board.board.next_sequence();
    let mut frame = encode_command(sequence, &Command::Drive { distance_mm: 500, speed_mm_s: 200 });
    frame[5] ^= 0x10; // inside the distance
    let reply = board.board.send_frame(&frame, sequence).unwrap().expect("an answer to a corrupted frame");
    assert_eq!(reply, Reply::Error(Refusal::BadFrame));
    thread::sleep(Duration::from_millis(300));
    let after = board.truth();
    assert!(after.iter().filter(|t| t.t_ms > start.t_ms).all(|t| t.left_pwm == 0 && t.right_pwm == 0), "a motor ran");
    assert!((board.now().x - start.x).abs() < 1e-9);
    let sensors = board.board.sense().unwrap();
    assert_eq!((sensors.motion, sensors.errors), (Motion::Idle, 1));
}

#[test]
fn a_retransmitted_command_is_answered_again_not_done_again() {
    let mut board = Rig::configured(&[]);
    let sequence = board.board.next_sequence();
    let frame = encode_command(sequence, &Command::Drive { distance_mm: 100, speed_mm_s: 150 });
    let first = board.board.send_frame(&frame, sequence).unwrap();
    thread::sleep(Duration::from_millis(200));
    let again = board.board.send_frame(&frame, sequence).unwrap(); // its reply was lost, say
    assert_eq!((first, again), (Some(Reply::Done), Some(Reply::Done)), "answered again");
    assert_eq!(board.poll_until(5.0, finished).motion, Motion::Done);
    let x = board.now().x;
    assert!((x - 100.0).abs() <= 4.0, "drove {x:.1} mm: the retransmission drove again");
}

#[test]
fn the_gripper_closes_on_a_beacon_and_opens() {
    let mut board = Rig::configured(&["--beacon"]);
    assert_eq!(board.ask(&Command::Gripper { close: true }).unwrap(), Reply::Done);
    assert_eq!(board.poll_until(2.0, |s| s.gripper != Gripper::Open && s.gripper != Gripper::Moving).gripper, Gripper::Holding);
    assert_eq!(board.ask(&Command::Gripper { close: false }).unwrap(), Reply::Done);
    assert_eq!(board.poll_until(2.0, |s| s.gripper == Gripper::Open).gripper, Gripper::Open);
    let mut empty = Rig::configured(&[]);
    assert_eq!(empty.ask(&Command::Gripper { close: true }).unwrap(), Reply::Done);
    assert_eq!(empty.poll_until(2.0, |s| s.gripper != Gripper::Moving && s.gripper != Gripper::Open).gripper, Gripper::ClosedEmpty);
}

#[test]
fn speeds_past_the_maximum_are_refused_to_the_last_value() {
    let mut rig = Rig::configured(&[]);
    for (left, right) in [(i16::MIN, 0), (0, i16::MIN), (401, 0), (i16::MAX, 0)] {
        assert_eq!(refused(rig.ask(&Command::Wheels { left_mm_s: left, right_mm_s: right })), Refusal::BadValue, "{left}, {right}");
    }
    assert!(rig.truth().iter().all(|t| (t.left_pwm, t.right_pwm) == (0, 0)), "a refused speed moved a wheel");
}

#[test]
fn refused_frames_do_not_feed_the_watchdog() {
    let mut rig = Rig::configured(&[]);
    assert_eq!(rig.ask(&Command::Wheels { left_mm_s: 150, right_mm_s: 150 }).unwrap(), Reply::Done);
    let last_carried_out = rig.clock_ms();
    while rig.clock_ms() < last_carried_out + 1200 {
        assert_eq!(refused(rig.ask(&Command::Wheels { left_mm_s: 999, right_mm_s: 0 })), Refusal::BadValue);
        thread::sleep(Duration::from_millis(100));
    }
    let stopped = rig.truth().into_iter().find(|t| t.t_ms > last_carried_out + 50 && t.left_pwm == 0).expect("the motors stop");
    let after = stopped.t_ms - last_carried_out;
    assert!(after <= u64::from(GEOMETRY.watchdog_ms) + 40, "stopped {after} ms after the last command carried out");
}

#[test]
fn a_new_command_with_the_last_sequence_number_is_carried_out() {
    let mut rig = Rig::configured(&[]);
    let sequence = rig.board.next_sequence();
    assert_eq!(rig.board.send_frame(&encode_command(sequence, &Command::Stop), sequence).unwrap(), Some(Reply::Done));
    let sense = rig.board.send_frame(&encode_command(sequence, &Command::Sense), sequence).unwrap();
    assert!(matches!(sense, Some(Reply::Sensors(_))), "answered from the last command's reply: {sense:?}");
}

#[test]
fn a_bump_stops_an_arc_too_and_the_side_sensors_see_the_wall() {
    let mut rig = Rig::configured(&["--wall", "300"]);
    assert_eq!(rig.ask(&Command::Turn { angle_mrad: 1000, speed_mm_s: 80 }).unwrap(), Reply::Done); // 57 degrees left
    let sensors = rig.poll_until(5.0, finished);
    assert!(sensors.ir_mm[4] < sensors.ir_mm[2] && sensors.ir_mm[0] == u16::MAX, "the wall is to the right now: {:?}", sensors.ir_mm);
    assert_eq!(rig.ask(&Command::Wheels { left_mm_s: 200, right_mm_s: 150 }).unwrap(), Reply::Done); // an arc to the right, of 420 mm radius
    assert_eq!(rig.poll_until(10.0, finished).motion, Motion::Bumped);
}

#[test]
fn a_coarse_encoder_still_drives_at_its_speed() {
    let mut rig = Rig::start(&["--ticks-per-m", "400"]); // a 20-slot wheel: a tick every 2.5 mm
    rig.board.configure(Geometry { ticks_per_m: 400, ..GEOMETRY }).unwrap();
    let started = rig.now().t_ms;
    assert_eq!(rig.ask(&Command::Drive { distance_mm: 300, speed_mm_s: 100 }).unwrap(), Reply::Done);
    assert_eq!(rig.poll_until(20.0, finished).motion, Motion::Done);
    let x = rig.now().x;
    assert!((x - 300.0).abs() <= 8.0, "drove {x:.1} mm of 300");
    // By board-sim's clock (the simulated AVR's), not the wall's: a loaded machine runs
    // simavr slower than real time.
    let truth = rig.truth();
    let driving: Vec<u64> = truth.iter().filter(|t| t.t_ms > started && (t.left_pwm != 0 || t.right_pwm != 0)).map(|t| t.t_ms).collect();
    let took = (driving.last().expect("the wheels turned") - driving[0]) as f64 / 1000.0;
    assert!(took < 4.5, "300 mm at 100 mm/s took {took:.1} s: the wheels slowed down");
}
