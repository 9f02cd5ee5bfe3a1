//! The motor board's firmware (`firmware/motor-board`), run in simavr inside a model of the
//! robot's body (`firmware/board-sim`), driven over its emulated UART with this crate's
//! end of the protocol. `make firmware` builds both (the top-level `make test` does).
//!
//! The model's truth (where the body is, what the motors get) comes on board-sim's stderr,
//! stamped with simulated time, which board-sim paces to the wall clock as a real board is.

use std::io::{BufRead, BufReader, Read, Write};
use std::path::PathBuf;
use std::process::{Child, ChildStdin, Command as Process, Stdio};
use std::sync::mpsc::{channel, Receiver};
use std::sync::{Arc, Mutex};
use std::thread;
use std::time::{Duration, Instant};

use forage_robot::motor_board::{
    decode_reply, encode_command, Command, Deframer, Gripper, Motion, Refusal, Reply, Sensors,
};

const TICKS_PER_M: u32 = 5000;
const WHEEL_BASE_MM: u16 = 120;
const MAX_SPEED: u16 = 400;
const WATCHDOG_MS: u16 = 500;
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

struct Board {
    child: Child,
    line: ChildStdin,
    replies: Receiver<Vec<u8>>,
    truth: Arc<Mutex<Vec<Truth>>>,
    sequence: u8,
}

fn built(name: &str) -> PathBuf {
    let path = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../firmware/build").join(name);
    assert!(path.exists(), "{} is missing: build the firmware and board-sim first (`make firmware`)", path.display());
    path
}

impl Board {
    /// board-sim with the firmware and `options`, configured as the tests' robot.
    fn start(options: &[&str]) -> Board {
        let mut child = Process::new(built("board-sim"))
            .arg(built("motor-board.elf"))
            .args(options)
            .stdin(Stdio::piped())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .expect("board-sim starts");
        let (line, mut out, err) = (child.stdin.take().unwrap(), child.stdout.take().unwrap(), child.stderr.take().unwrap());
        let (sender, replies) = channel();
        thread::spawn(move || {
            let (mut deframer, mut buffer) = (Deframer::default(), [0u8; 256]);
            while let Ok(n @ 1..) = out.read(&mut buffer) {
                for frame in deframer.push(&buffer[..n]) {
                    if sender.send(frame).is_err() {
                        return;
                    }
                }
            }
        });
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
        let mut board = Board { child, line, replies, truth, sequence: 0 };
        // The board takes a moment to boot: ask until it answers.
        let hello = board.ask_with_retries(&Command::Hello, 40);
        assert_eq!(hello, Reply::Hello { protocol: 1, firmware: 1, max_payload: 48 });
        board
    }

    fn configure(&mut self) {
        let configure = Command::Configure { ticks_per_m: TICKS_PER_M, wheel_base_mm: WHEEL_BASE_MM, max_speed_mm_s: MAX_SPEED, watchdog_ms: WATCHDOG_MS };
        assert_eq!(self.ask(&configure), Reply::Done);
    }

    fn send(&mut self, frame: &[u8]) {
        self.line.write_all(frame).unwrap();
        self.line.flush().unwrap();
    }

    /// The reply with `sequence`, waiting at most `wait`.
    fn reply(&self, sequence: u8, wait: Duration) -> Option<(Vec<u8>, Reply)> {
        let deadline = Instant::now() + wait;
        while let Some(left) = deadline.checked_duration_since(Instant::now()) {
            let frame = self.replies.recv_timeout(left).ok()?;
            if let Ok((got, reply)) = decode_reply(&frame) {
                if got == sequence || matches!(reply, Reply::Error(Refusal::BadFrame)) {
                    return Some((frame, reply));
                }
            }
        }
        None
    }

    fn next_sequence(&mut self) -> u8 {
        self.sequence = self.sequence.checked_add(1).unwrap_or(1);
        self.sequence
    }

    fn ask_with_retries(&mut self, command: &Command, tries: usize) -> Reply {
        let sequence = self.next_sequence();
        let frame = encode_command(sequence, command);
        for _ in 0..tries {
            self.send(&frame);
            if let Some((_, reply)) = self.reply(sequence, Duration::from_millis(50)) {
                return reply;
            }
        }
        panic!("no reply to {command:?} after {tries} tries");
    }

    fn ask(&mut self, command: &Command) -> Reply {
        self.ask_with_retries(command, 3)
    }

    fn sense(&mut self) -> Sensors {
        match self.ask(&Command::Sense) {
            Reply::Sensors(sensors) => sensors,
            other => panic!("sense answered {other:?}"),
        }
    }

    /// Poll every 20 ms (which feeds the watchdog) until `done`, at most `seconds`.
    fn poll_until(&mut self, seconds: f64, done: impl Fn(&Sensors) -> bool) -> Sensors {
        let deadline = Instant::now() + Duration::from_secs_f64(seconds);
        loop {
            let sensors = self.sense();
            if done(&sensors) {
                return sensors;
            }
            assert!(Instant::now() < deadline, "not done after {seconds} s: {sensors:?}");
            thread::sleep(Duration::from_millis(20));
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

impl Drop for Board {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

fn finished(s: &Sensors) -> bool {
    !matches!(s.motion, Motion::Driving | Motion::Turning | Motion::Wheels)
}

#[test]
fn motion_waits_for_the_geometry() {
    let mut board = Board::start(&[]);
    assert_eq!(board.ask(&Command::Wheels { left_mm_s: 100, right_mm_s: 100 }), Reply::Error(Refusal::NotConfigured));
    board.configure();
    assert_eq!(board.ask(&Command::Wheels { left_mm_s: 500, right_mm_s: 0 }), Reply::Error(Refusal::BadValue), "over the maximum speed");
    assert_eq!(board.ask(&Command::Stop), Reply::Done);
}

#[test]
fn a_drive_covers_its_distance() {
    let mut board = Board::start(&[]);
    board.configure();
    assert_eq!(board.ask(&Command::Drive { distance_mm: 300, speed_mm_s: 150 }), Reply::Done);
    let sensors = board.poll_until(5.0, finished);
    assert_eq!(sensors.motion, Motion::Done);
    let end = board.now();
    assert!((end.x - 300.0).abs() <= 6.0, "drove {:.1} mm of 300", end.x);
    assert!(end.y.abs() < 3.0 && end.heading_deg.abs() < 2.0, "not straight: {end:?}");
    assert_eq!((end.left_pwm, end.right_pwm), (0, 0), "the motors are off once there");
    let expected = 300 * TICKS_PER_M as i32 / 1000;
    assert!((sensors.left_ticks - expected).abs() <= 15 && (sensors.right_ticks - expected).abs() <= 15, "{sensors:?}");
}

#[test]
fn a_turn_turns_its_angle() {
    let mut board = Board::start(&[]);
    board.configure();
    assert_eq!(board.ask(&Command::Turn { angle_mrad: 1571, speed_mm_s: 80 }), Reply::Done);
    assert_eq!(board.poll_until(5.0, finished).motion, Motion::Done);
    let end = board.now();
    assert!((end.heading_deg - 90.0).abs() <= 3.0, "turned {:.1} degrees of 90", end.heading_deg);
    assert!(end.x.abs() < 3.0 && end.y.abs() < 3.0, "a turn on the spot moved the robot: {end:?}");
}

#[test]
fn a_bump_stops_the_robot_and_it_may_back_away() {
    let mut board = Board::start(&["--wall", "300"]);
    board.configure();
    assert_eq!(board.ask(&Command::Drive { distance_mm: 1000, speed_mm_s: 150 }), Reply::Done);
    let sensors = board.poll_until(5.0, finished);
    assert_eq!(sensors.motion, Motion::Bumped);
    assert_eq!(sensors.bumps, 3);
    let end = board.now();
    assert!((end.x - (300.0 - RADIUS_MM)).abs() < 2.0 && (end.left_pwm, end.right_pwm) == (0, 0), "{end:?}");
    assert!(sensors.ir_mm[2] < 60, "the front IR sensor sees the wall: {:?}", sensors.ir_mm);
    assert_eq!(board.ask(&Command::Drive { distance_mm: -50, speed_mm_s: 100 }), Reply::Done);
    assert_eq!(board.poll_until(5.0, finished).motion, Motion::Done, "backing away from the wall is allowed");
    assert!((board.now().x - (300.0 - RADIUS_MM - 50.0)).abs() < 3.0);
}

#[test]
fn the_watchdog_stops_the_motors_when_the_host_falls_silent() {
    let mut board = Board::start(&[]);
    board.configure();
    assert_eq!(board.ask(&Command::Wheels { left_mm_s: 150, right_mm_s: 150 }), Reply::Done);
    let last_frame = board.truth().last().map_or(0, |t| t.t_ms);
    thread::sleep(Duration::from_millis(1200)); // the host is silent
    let truth = board.truth();
    let moving = truth.iter().filter(|t| t.t_ms > last_frame && t.left_pwm != 0).count();
    assert!(moving > 0, "the wheels never turned");
    let stopped = truth.iter().find(|t| t.t_ms > last_frame + 50 && t.left_pwm == 0 && t.right_pwm == 0).expect("the motors stop");
    let after = stopped.t_ms - last_frame;
    assert!(after <= u64::from(WATCHDOG_MS) + 40, "stopped {after} ms after the last frame, the watchdog is {WATCHDOG_MS} ms");
    assert_eq!(board.sense().motion, Motion::Watchdog);
}

#[test]
fn a_corrupted_frame_is_refused_and_moves_nothing() {
    let mut board = Board::start(&[]);
    board.configure();
    let start = board.now();
    let sequence = board.next_sequence();
    let mut frame = encode_command(sequence, &Command::Drive { distance_mm: 500, speed_mm_s: 200 });
    frame[5] ^= 0x10; // inside the distance
    board.send(&frame);
    let (_, reply) = board.reply(sequence, Duration::from_millis(200)).expect("an answer to a corrupted frame");
    assert_eq!(reply, Reply::Error(Refusal::BadFrame));
    thread::sleep(Duration::from_millis(300));
    let after = board.truth();
    assert!(after.iter().filter(|t| t.t_ms > start.t_ms).all(|t| t.left_pwm == 0 && t.right_pwm == 0), "a motor ran");
    assert!((board.now().x - start.x).abs() < 1e-9);
    let sensors = board.sense();
    assert_eq!((sensors.motion, sensors.errors), (Motion::Idle, 1));
}

#[test]
fn a_retransmitted_command_is_answered_again_not_done_again() {
    let mut board = Board::start(&[]);
    board.configure();
    let sequence = board.next_sequence();
    let frame = encode_command(sequence, &Command::Drive { distance_mm: 100, speed_mm_s: 150 });
    board.send(&frame);
    let (first, _) = board.reply(sequence, Duration::from_millis(200)).unwrap();
    thread::sleep(Duration::from_millis(200));
    board.send(&frame); // its reply was lost, say
    let (again, _) = board.reply(sequence, Duration::from_millis(200)).unwrap();
    assert_eq!(first, again, "the same answer, byte for byte");
    assert_eq!(board.poll_until(5.0, finished).motion, Motion::Done);
    let x = board.now().x;
    assert!((x - 100.0).abs() <= 4.0, "drove {x:.1} mm: the retransmission drove again");
}

#[test]
fn the_gripper_closes_on_a_beacon_and_opens() {
    let mut board = Board::start(&["--beacon"]);
    board.configure();
    assert_eq!(board.ask(&Command::Gripper { close: true }), Reply::Done);
    assert_eq!(board.poll_until(2.0, |s| s.gripper != Gripper::Open && s.gripper != Gripper::Moving).gripper, Gripper::Holding);
    assert_eq!(board.ask(&Command::Gripper { close: false }), Reply::Done);
    assert_eq!(board.poll_until(2.0, |s| s.gripper == Gripper::Open).gripper, Gripper::Open);
    let mut empty = Board::start(&[]);
    empty.configure();
    assert_eq!(empty.ask(&Command::Gripper { close: true }), Reply::Done);
    assert_eq!(empty.poll_until(2.0, |s| s.gripper != Gripper::Moving && s.gripper != Gripper::Open).gripper, Gripper::ClosedEmpty);
}
