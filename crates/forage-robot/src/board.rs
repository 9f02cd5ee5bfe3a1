//! The host's driver of the motor board (`docs/motor-board.md` sections 1 and 3): one
//! command in flight, answered within its timeout or sent again with the same sequence
//! number (so the board answers it again rather than doing it twice), over a serial port.

use std::io::{self, Read, Write};
use std::time::{Duration, Instant};

use crate::motor_board::{decode_reply, encode_command, Command, Deframer, Refusal, Reply, Sensors};

/// A motor-board command that did not get its answer.
#[derive(Debug, thiserror::Error)]
pub enum BoardError {
    /// No reply after every try.
    #[error("the motor board did not answer {command:?} ({tries} tries)")]
    NoReply { command: Command, tries: usize },
    /// The board refused the command (reply `error`).
    #[error("the motor board refused {command:?}: {refusal:?}")]
    Refused { command: Command, refusal: Refusal },
    /// A reply of another kind than the command's.
    #[error("the motor board answered {command:?} with {reply:?}")]
    Unexpected { command: Command, reply: Reply },
    /// The line itself failed.
    #[error("the motor board's serial line: {0}")]
    Line(io::Error),
}

/// The robot's geometry, as `configure` gives it to the board.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Geometry {
    pub ticks_per_m: u32,
    pub wheel_base_mm: u16,
    pub max_speed_mm_s: u16,
    pub watchdog_ms: u16,
}

/// The motor board at the end of a serial line.
pub struct Board {
    line: Box<dyn serialport::SerialPort>,
    deframer: Deframer,
    sequence: u8,
    /// How long one try waits for its reply (section 1: 50 ms).
    pub timeout: Duration,
    /// Tries per command.
    pub tries: usize,
}

impl Board {
    /// The board on the serial port `path` (115,200 baud 8N1), once it answers `hello`
    /// (waiting up to `boot`: a Uno resets when its port is opened).
    pub fn open(path: &str, boot: Duration) -> Result<Board, BoardError> {
        let line = serialport::new(path, 115_200)
            .data_bits(serialport::DataBits::Eight)
            .parity(serialport::Parity::None)
            .stop_bits(serialport::StopBits::One)
            .flow_control(serialport::FlowControl::None)
            .timeout(Duration::from_millis(10))
            .open()
            .map_err(|e| BoardError::Line(io::Error::other(format!("{path}: {e}"))))?;
        let mut board = Board { line, deframer: Deframer::default(), sequence: 0, timeout: Duration::from_millis(50), tries: 3 };
        let tries = (boot.as_millis() / board.timeout.as_millis()).max(1) as usize;
        match board.ask_with(&Command::Hello, tries)? {
            Reply::Hello { protocol: 1, .. } => Ok(board),
            reply => Err(BoardError::Unexpected { command: Command::Hello, reply }),
        }
    }

    /// Give the board the robot's geometry (`configure`; it stops the motors).
    pub fn configure(&mut self, geometry: Geometry) -> Result<(), BoardError> {
        let Geometry { ticks_per_m, wheel_base_mm, max_speed_mm_s, watchdog_ms } = geometry;
        self.done(&Command::Configure { ticks_per_m, wheel_base_mm, max_speed_mm_s, watchdog_ms })
    }

    /// Send `command` and return its reply (a refusal is an error).
    pub fn ask(&mut self, command: &Command) -> Result<Reply, BoardError> {
        self.ask_with(command, self.tries)
    }

    /// Send `command`, expecting `done`.
    pub fn done(&mut self, command: &Command) -> Result<(), BoardError> {
        match self.ask(command)? {
            Reply::Done => Ok(()),
            reply => Err(BoardError::Unexpected { command: *command, reply }),
        }
    }

    /// What the board senses now (and the watchdog fed).
    pub fn sense(&mut self) -> Result<Sensors, BoardError> {
        match self.ask(&Command::Sense)? {
            Reply::Sensors(sensors) => Ok(sensors),
            reply => Err(BoardError::Unexpected { command: Command::Sense, reply }),
        }
    }

    /// Send `frame` as it is, once (a test of the board's own checks), and return the
    /// reply to `sequence`, or the board's `bad frame` answer, within the timeout.
    pub fn send_frame(&mut self, frame: &[u8], sequence: u8) -> Result<Option<Reply>, BoardError> {
        self.write(frame)?;
        self.receive(sequence)
    }

    /// A new sequence number, 1 to 255 and round again (0 is never a command's).
    pub fn next_sequence(&mut self) -> u8 {
        self.sequence = self.sequence.checked_add(1).unwrap_or(1);
        self.sequence
    }

    fn ask_with(&mut self, command: &Command, tries: usize) -> Result<Reply, BoardError> {
        let sequence = self.next_sequence();
        let frame = encode_command(sequence, command);
        for _ in 0..tries {
            self.write(&frame)?;
            match self.receive(sequence)? {
                None | Some(Reply::Error(Refusal::BadFrame)) => continue, // lost, or garbled on the way: again
                Some(Reply::Error(refusal)) => return Err(BoardError::Refused { command: *command, refusal }),
                Some(reply) => return Ok(reply),
            }
        }
        Err(BoardError::NoReply { command: *command, tries })
    }

    fn write(&mut self, frame: &[u8]) -> Result<(), BoardError> {
        // A signal during the write is no error: `write_all` goes on after it, and
        // serialport's flush retries its drain itself.
        self.line.write_all(frame).and_then(|()| self.line.flush()).map_err(BoardError::Line)
    }

    /// The reply to `sequence` within the timeout, or the board's `bad frame` answer (which
    /// carries sequence 0); replies to earlier tries and frames that do not decode are
    /// passed over.
    fn receive(&mut self, sequence: u8) -> Result<Option<Reply>, BoardError> {
        let deadline = Instant::now() + self.timeout;
        let mut buffer = [0u8; 64];
        while Instant::now() < deadline {
            let n = match self.line.read(&mut buffer) {
                Ok(n) => n,
                // Interrupted: a signal came during the wait (the SIGTERM that stops the
                // robot, which the control loop then sees); the wait goes on.
                Err(error) if matches!(error.kind(), io::ErrorKind::TimedOut | io::ErrorKind::Interrupted) => 0,
                Err(error) => return Err(BoardError::Line(error)),
            };
            for frame in self.deframer.push(&buffer[..n]) {
                match decode_reply(&frame) {
                    Ok((got, reply)) if got == sequence || (got == 0 && reply == Reply::Error(Refusal::BadFrame)) => {
                        return Ok(Some(reply));
                    }
                    _ => {}
                }
            }
        }
        Ok(None)
    }
}
