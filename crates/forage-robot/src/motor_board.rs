//! The motor-board protocol of `docs/motor-board.md`: commands and replies as types, and
//! their frames (a packet with version, type, sequence number, payload and CRC-16, COBS
//! encoded, ended by a zero byte). Both ends are here: the host's (encode commands, decode
//! replies) and the board's (the other two), so that tests and board models speak it too.

use crc::{Crc, CRC_16_IBM_3740};

/// The protocol version every packet carries.
pub const VERSION: u8 = 1;
/// The longest payload of any packet.
pub const MAX_PAYLOAD: usize = 48;
/// The longest packet: version, type, sequence, payload, CRC.
pub const MAX_PACKET: usize = 3 + MAX_PAYLOAD + 2;
/// The longest frame on the line: a packet's COBS encoding and the delimiter.
pub const MAX_FRAME: usize = MAX_PACKET + 2;

/// CRC-16/CCITT-FALSE (polynomial 0x1021, initial 0xFFFF, not reflected), catalogued as
/// CRC-16/IBM-3740.
const CRC16: Crc<u16> = Crc::<u16>::new(&CRC_16_IBM_3740);

/// What the host asks of the board (section 4).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Command {
    Hello,
    Configure { ticks_per_m: u32, wheel_base_mm: u16, max_speed_mm_s: u16, watchdog_ms: u16 },
    Wheels { left_mm_s: i16, right_mm_s: i16 },
    Drive { distance_mm: i32, speed_mm_s: u16 },
    Turn { angle_mrad: i32, speed_mm_s: u16 },
    Stop,
    Gripper { close: bool },
    Sense,
}

/// The motion the board is carrying out, or why it stopped (`sensors.motion`).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Motion {
    Idle = 0,
    Wheels = 1,
    Driving = 2,
    Turning = 3,
    Done = 4,
    Bumped = 5,
    Watchdog = 6,
}

/// Where the gripper is (`sensors.gripper`).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Gripper {
    Open = 0,
    Moving = 1,
    ClosedEmpty = 2,
    Holding = 3,
}

/// What `sense` reads (section 5).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Sensors {
    pub left_ticks: i32,
    pub right_ticks: i32,
    pub motion: Motion,
    /// Bit 0 the left bump switch, bit 1 the right one: pressed now.
    pub bumps: u8,
    /// The five IR distances, left to right; `u16::MAX` when nothing is in range.
    pub ir_mm: [u16; 5],
    pub gripper: Gripper,
    /// Frames refused since power-up, wrapping.
    pub errors: u16,
}

/// Why the board refused a command (reply `error`).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Refusal {
    BadFrame = 1,
    BadVersion = 2,
    UnknownType = 3,
    BadLength = 4,
    BadValue = 5,
    NotConfigured = 6,
}

/// What the board answers (section 5).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Reply {
    Done,
    Hello { protocol: u8, firmware: u16, max_payload: u8 },
    Sensors(Sensors),
    Error(Refusal),
}

/// A frame that is not a packet of this protocol, as the receiver of section 2 sees it.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum FrameError {
    /// Longer than `MAX_FRAME`, or its COBS encoding broken: dropped without an answer.
    Unreadable,
    /// Shorter than a packet, or its CRC wrong (error 1).
    BadFrame,
    /// Another protocol version (error 2), with the packet's sequence number.
    BadVersion { sequence: u8 },
    /// A type this version does not have (error 3).
    UnknownType { sequence: u8 },
    /// A payload of the wrong length for its type (error 4).
    BadLength { sequence: u8 },
    /// A field out of its range (error 5).
    BadValue { sequence: u8 },
}

impl FrameError {
    /// The board's answer to this frame: an `error` reply and its sequence number, or none
    /// for an unreadable frame.
    pub fn answer(self) -> Option<(u8, Reply)> {
        let (sequence, refusal) = match self {
            FrameError::Unreadable => return None,
            FrameError::BadFrame => (0, Refusal::BadFrame),
            FrameError::BadVersion { sequence } => (sequence, Refusal::BadVersion),
            FrameError::UnknownType { sequence } => (sequence, Refusal::UnknownType),
            FrameError::BadLength { sequence } => (sequence, Refusal::BadLength),
            FrameError::BadValue { sequence } => (sequence, Refusal::BadValue),
        };
        Some((sequence, Reply::Error(refusal)))
    }
}

impl Command {
    fn kind(&self) -> u8 {
        match self {
            Command::Hello => 0x01,
            Command::Configure { .. } => 0x02,
            Command::Wheels { .. } => 0x03,
            Command::Drive { .. } => 0x04,
            Command::Turn { .. } => 0x05,
            Command::Stop => 0x06,
            Command::Gripper { .. } => 0x07,
            Command::Sense => 0x08,
        }
    }

    fn payload(&self, out: &mut Vec<u8>) {
        match *self {
            Command::Hello | Command::Stop | Command::Sense => {}
            Command::Configure { ticks_per_m, wheel_base_mm, max_speed_mm_s, watchdog_ms } => {
                out.extend(ticks_per_m.to_le_bytes());
                out.extend(wheel_base_mm.to_le_bytes());
                out.extend(max_speed_mm_s.to_le_bytes());
                out.extend(watchdog_ms.to_le_bytes());
            }
            Command::Wheels { left_mm_s, right_mm_s } => {
                out.extend(left_mm_s.to_le_bytes());
                out.extend(right_mm_s.to_le_bytes());
            }
            Command::Drive { distance_mm: amount, speed_mm_s } | Command::Turn { angle_mrad: amount, speed_mm_s } => {
                out.extend(amount.to_le_bytes());
                out.extend(speed_mm_s.to_le_bytes());
            }
            Command::Gripper { close } => out.push(u8::from(close)),
        }
    }

    /// The command of a packet's type and payload, with the ranges of section 4 checked
    /// (those the board knows without its configuration).
    fn parse(kind: u8, sequence: u8, payload: &[u8]) -> Result<Command, FrameError> {
        let wanted = match kind {
            0x01 | 0x06 | 0x08 => 0,
            0x02 => 10,
            0x03 => 4,
            0x04 | 0x05 => 6,
            0x07 => 1,
            _ => return Err(FrameError::UnknownType { sequence }),
        };
        if payload.len() != wanted {
            return Err(FrameError::BadLength { sequence });
        }
        let mut fields = Fields(payload);
        let bad = FrameError::BadValue { sequence };
        let command = match kind {
            0x01 => Command::Hello,
            0x02 => {
                let (ticks_per_m, wheel_base_mm, max_speed_mm_s, watchdog_ms) = (fields.u32(), fields.u16(), fields.u16(), fields.u16());
                let in_range = (1..=1_000_000).contains(&ticks_per_m)
                    && (1..=2000).contains(&wheel_base_mm)
                    && (1..=5000).contains(&max_speed_mm_s)
                    && (50..=10_000).contains(&watchdog_ms);
                if !in_range {
                    return Err(bad);
                }
                Command::Configure { ticks_per_m, wheel_base_mm, max_speed_mm_s, watchdog_ms }
            }
            0x03 => Command::Wheels { left_mm_s: fields.i16(), right_mm_s: fields.i16() },
            0x04 => Command::Drive { distance_mm: fields.i32(), speed_mm_s: fields.u16() },
            0x05 => Command::Turn { angle_mrad: fields.i32(), speed_mm_s: fields.u16() },
            0x06 => Command::Stop,
            0x07 => match fields.u8() {
                0 => Command::Gripper { close: false },
                1 => Command::Gripper { close: true },
                _ => return Err(bad),
            },
            _ => Command::Sense,
        };
        Ok(command)
    }
}

impl Reply {
    fn kind(&self) -> u8 {
        match self {
            Reply::Done => 0x80,
            Reply::Hello { .. } => 0x81,
            Reply::Sensors(_) => 0x88,
            Reply::Error(_) => 0xFF,
        }
    }

    fn payload(&self, out: &mut Vec<u8>) {
        match *self {
            Reply::Done => {}
            Reply::Hello { protocol, firmware, max_payload } => {
                out.push(protocol);
                out.extend(firmware.to_le_bytes());
                out.push(max_payload);
            }
            Reply::Sensors(s) => {
                out.extend(s.left_ticks.to_le_bytes());
                out.extend(s.right_ticks.to_le_bytes());
                out.push(s.motion as u8);
                out.push(s.bumps);
                for range in s.ir_mm {
                    out.extend(range.to_le_bytes());
                }
                out.push(s.gripper as u8);
                out.extend(s.errors.to_le_bytes());
            }
            Reply::Error(refusal) => out.push(refusal as u8),
        }
    }

    fn parse(kind: u8, sequence: u8, payload: &[u8]) -> Result<Reply, FrameError> {
        let wanted = match kind {
            0x80 => 0,
            0x81 => 4,
            0x88 => 23,
            0xFF => 1,
            _ => return Err(FrameError::UnknownType { sequence }),
        };
        if payload.len() != wanted {
            return Err(FrameError::BadLength { sequence });
        }
        let mut fields = Fields(payload);
        let bad = FrameError::BadValue { sequence };
        Ok(match kind {
            0x80 => Reply::Done,
            0x81 => Reply::Hello { protocol: fields.u8(), firmware: fields.u16(), max_payload: fields.u8() },
            0x88 => {
                let (left_ticks, right_ticks) = (fields.i32(), fields.i32());
                let motion = match fields.u8() {
                    0 => Motion::Idle,
                    1 => Motion::Wheels,
                    2 => Motion::Driving,
                    3 => Motion::Turning,
                    4 => Motion::Done,
                    5 => Motion::Bumped,
                    6 => Motion::Watchdog,
                    _ => return Err(bad),
                };
                let bumps = fields.u8();
                let ir_mm = [fields.u16(), fields.u16(), fields.u16(), fields.u16(), fields.u16()];
                let gripper = match fields.u8() {
                    0 => Gripper::Open,
                    1 => Gripper::Moving,
                    2 => Gripper::ClosedEmpty,
                    3 => Gripper::Holding,
                    _ => return Err(bad),
                };
                Reply::Sensors(Sensors { left_ticks, right_ticks, motion, bumps, ir_mm, gripper, errors: fields.u16() })
            }
            _ => Reply::Error(match fields.u8() {
                1 => Refusal::BadFrame,
                2 => Refusal::BadVersion,
                3 => Refusal::UnknownType,
                4 => Refusal::BadLength,
                5 => Refusal::BadValue,
                6 => Refusal::NotConfigured,
                _ => return Err(bad),
            }),
        })
    }
}

/// Little-endian fields read in turn from a payload whose length was checked.
struct Fields<'a>(&'a [u8]);

impl Fields<'_> {
    fn take<const N: usize>(&mut self) -> [u8; N] {
        let (head, rest) = self.0.split_at(N);
        self.0 = rest;
        head.try_into().expect("the payload's length was checked")
    }
    fn u8(&mut self) -> u8 {
        self.take::<1>()[0]
    }
    fn u16(&mut self) -> u16 {
        u16::from_le_bytes(self.take())
    }
    fn i16(&mut self) -> i16 {
        i16::from_le_bytes(self.take())
    }
    fn u32(&mut self) -> u32 {
        u32::from_le_bytes(self.take())
    }
    fn i32(&mut self) -> i32 {
        i32::from_le_bytes(self.take())
    }
}

/// The packet of (`kind`, `sequence`, payload written by `payload`), with its CRC.
fn packet(kind: u8, sequence: u8, payload: impl FnOnce(&mut Vec<u8>)) -> Vec<u8> {
    let mut packet = vec![VERSION, kind, sequence];
    payload(&mut packet);
    let crc = CRC16.checksum(&packet);
    packet.extend(crc.to_le_bytes());
    packet
}

/// A packet as a frame on the line: COBS-encoded, then the zero delimiter.
fn frame(packet: &[u8]) -> Vec<u8> {
    let mut frame = cobs::encode_vec(packet);
    frame.push(0);
    frame
}

/// The frame of `command` with `sequence` (1 to 255; section 3).
pub fn encode_command(sequence: u8, command: &Command) -> Vec<u8> {
    frame(&packet(command.kind(), sequence, |out| command.payload(out)))
}

/// The frame of `reply` to the command with `sequence`.
pub fn encode_reply(sequence: u8, reply: &Reply) -> Vec<u8> {
    frame(&packet(reply.kind(), sequence, |out| reply.payload(out)))
}

/// The packet's (type, sequence, payload) of a frame (with or without its delimiter),
/// after the checks of section 2 up to the version.
fn open(frame: &[u8]) -> Result<(u8, u8, Vec<u8>), FrameError> {
    let body = frame.strip_suffix(&[0]).unwrap_or(frame);
    if body.len() + 1 > MAX_FRAME || body.contains(&0) {
        return Err(FrameError::Unreadable);
    }
    let packet = cobs::decode_vec(body).map_err(|_| FrameError::Unreadable)?;
    if packet.len() < 5 {
        return Err(FrameError::BadFrame);
    }
    let (content, crc) = packet.split_at(packet.len() - 2);
    if CRC16.checksum(content).to_le_bytes() != crc {
        return Err(FrameError::BadFrame);
    }
    let sequence = content[2];
    if content[0] != VERSION {
        return Err(FrameError::BadVersion { sequence });
    }
    Ok((content[1], sequence, content[3..].to_vec()))
}

/// The command and sequence number of a frame, as the board reads it.
pub fn decode_command(frame: &[u8]) -> Result<(u8, Command), FrameError> {
    let (kind, sequence, payload) = open(frame)?;
    Ok((sequence, Command::parse(kind, sequence, &payload)?))
}

/// The reply and sequence number of a frame, as the host reads it.
pub fn decode_reply(frame: &[u8]) -> Result<(u8, Reply), FrameError> {
    let (kind, sequence, payload) = open(frame)?;
    Ok((sequence, Reply::parse(kind, sequence, &payload)?))
}

/// Cuts a byte stream into frames at the zero delimiters (section 2): a frame longer than
/// `MAX_FRAME` is dropped whole, and an empty one (a delimiter sent ahead of a frame) is
/// none.
#[derive(Debug, Default)]
pub struct Deframer {
    buffer: Vec<u8>,
    overflowed: bool,
}

impl Deframer {
    /// Feed `bytes`; every complete frame in them, without its delimiter.
    pub fn push(&mut self, bytes: &[u8]) -> Vec<Vec<u8>> {
        let mut frames = Vec::new();
        for &byte in bytes {
            if byte == 0 {
                let frame = std::mem::take(&mut self.buffer);
                if !std::mem::take(&mut self.overflowed) && !frame.is_empty() {
                    frames.push(frame);
                }
            } else if self.buffer.len() < MAX_FRAME {
                self.buffer.push(byte);
            } else {
                self.overflowed = true;
            }
        }
        frames
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn hex(text: &str) -> Vec<u8> {
        text.split_whitespace().map(|b| u8::from_str_radix(b, 16).unwrap()).collect()
    }

    #[test]
    fn the_crc_is_ccitt_false_with_its_check_value() {
        assert_eq!(CRC16.checksum(b"123456789"), 0x29B1);
    }

    /// The example of docs/motor-board.md section 7, byte for byte.
    #[test]
    fn the_documented_example_frames() {
        let drive = Command::Drive { distance_mm: 200, speed_mm_s: 100 };
        assert_eq!(packet(0x04, 7, |out| drive.payload(out)), hex("01 04 07 c8 00 00 00 64 00 e4 91"));
        assert_eq!(encode_command(7, &drive), hex("05 01 04 07 c8 01 01 02 64 03 e4 91 00"));
        assert_eq!(encode_reply(7, &Reply::Done), hex("06 01 80 07 d3 90 00"));
        assert_eq!(decode_command(&hex("05 01 04 07 c8 01 01 02 64 03 e4 91 00")), Ok((7, drive)));
    }

    #[test]
    fn refusals_follow_the_order_of_section_2() {
        let good = encode_command(9, &Command::Gripper { close: true });
        let mut wrong_crc = cobs::decode_vec(&good[..good.len() - 1]).unwrap();
        *wrong_crc.last_mut().unwrap() ^= 0x40;
        assert_eq!(decode_command(&frame(&wrong_crc)), Err(FrameError::BadFrame));
        let reframed = |version: u8, kind: u8, payload: &[u8]| {
            let mut p = vec![version, kind, 9];
            p.extend(payload);
            let crc = CRC16.checksum(&p);
            p.extend(crc.to_le_bytes());
            frame(&p)
        };
        assert_eq!(decode_command(&reframed(2, 0x07, &[1])), Err(FrameError::BadVersion { sequence: 9 }));
        assert_eq!(decode_command(&reframed(1, 0x42, &[1])), Err(FrameError::UnknownType { sequence: 9 }));
        assert_eq!(decode_command(&reframed(1, 0x07, &[1, 0])), Err(FrameError::BadLength { sequence: 9 }));
        assert_eq!(decode_command(&reframed(1, 0x07, &[2])), Err(FrameError::BadValue { sequence: 9 }));
        let configure = |watchdog_ms: u16| Command::Configure { ticks_per_m: 5000, wheel_base_mm: 120, max_speed_mm_s: 300, watchdog_ms };
        assert!(decode_command(&encode_command(9, &configure(49))).is_err(), "a watchdog under 50 ms");
        assert_eq!(decode_command(&encode_command(9, &configure(50))), Ok((9, configure(50))));
        assert_eq!(decode_command(&[0x01, 0x00]), Err(FrameError::BadFrame), "an empty packet");
        assert_eq!(decode_command(&[0x09, 1, 2, 0]), Err(FrameError::Unreadable), "a COBS code past the end");
        assert_eq!(FrameError::BadFrame.answer(), Some((0, Reply::Error(Refusal::BadFrame))));
        assert_eq!(FrameError::Unreadable.answer(), None);
    }

    #[test]
    fn a_deframer_finds_its_step_again_after_garbage() {
        let mut deframer = Deframer::default();
        let stop = encode_command(3, &Command::Stop);
        let mut line = vec![0x13, 0x37, 0x00]; // the tail of a frame begun before we listened
        line.extend(&stop);
        line.extend(vec![0x55; MAX_FRAME + 10]); // an overlong frame: dropped
        line.extend([0, 0]); // and an empty one: none
        line.extend(&stop);
        let frames: Vec<_> = line.chunks(5).flat_map(|chunk| deframer.push(chunk)).collect();
        let decoded: Vec<_> = frames.iter().map(|f| decode_command(f)).collect();
        assert_eq!(decoded, vec![Err(FrameError::Unreadable), Ok((3, Command::Stop)), Ok((3, Command::Stop))]);
    }

    fn command() -> impl Strategy<Value = Command> {
        prop_oneof![
            Just(Command::Hello),
            (1u32..=1_000_000, 1u16..=2000, 1u16..=5000, 50u16..=10_000).prop_map(|(t, w, m, d)| Command::Configure {
                ticks_per_m: t,
                wheel_base_mm: w,
                max_speed_mm_s: m,
                watchdog_ms: d
            }),
            (any::<i16>(), any::<i16>()).prop_map(|(l, r)| Command::Wheels { left_mm_s: l, right_mm_s: r }),
            (any::<i32>(), any::<u16>()).prop_map(|(d, s)| Command::Drive { distance_mm: d, speed_mm_s: s }),
            (any::<i32>(), any::<u16>()).prop_map(|(a, s)| Command::Turn { angle_mrad: a, speed_mm_s: s }),
            Just(Command::Stop),
            any::<bool>().prop_map(|close| Command::Gripper { close }),
            Just(Command::Sense),
        ]
    }

    fn sensors() -> impl Strategy<Value = Reply> {
        (any::<i32>(), any::<i32>(), 0u8..7, 0u8..4, any::<[u16; 5]>(), 0u8..4, any::<u16>()).prop_map(|(l, r, m, b, ir, g, e)| {
            let motion = [Motion::Idle, Motion::Wheels, Motion::Driving, Motion::Turning, Motion::Done, Motion::Bumped, Motion::Watchdog][m as usize];
            let gripper = [Gripper::Open, Gripper::Moving, Gripper::ClosedEmpty, Gripper::Holding][g as usize];
            Reply::Sensors(Sensors { left_ticks: l, right_ticks: r, motion, bumps: b, ir_mm: ir, gripper, errors: e })
        })
    }

    proptest! {
        #[test]
        fn every_command_and_reply_survives_its_frame(sequence in 1u8.., command in command(), reply in sensors()) {
            let frame = encode_command(sequence, &command);
            prop_assert!(frame.len() <= MAX_FRAME && frame.iter().filter(|&&b| b == 0).count() == 1);
            prop_assert_eq!(decode_command(&frame), Ok((sequence, command)));
            prop_assert_eq!(decode_reply(&encode_reply(sequence, &reply)), Ok((sequence, reply)));
        }

    }

    /// Any one byte changed in any way, anywhere in the frame of any kind of command, and
    /// the frame is refused: nothing that decodes as another command can come of it.
    /// Exhaustive, so that no draw of chance decides it.
    #[test]
    fn a_corrupted_frame_never_decodes() {
        let commands = [
            Command::Hello,
            Command::Configure { ticks_per_m: 9000, wheel_base_mm: 140, max_speed_mm_s: 400, watchdog_ms: 500 },
            Command::Wheels { left_mm_s: -120, right_mm_s: 250 },
            Command::Drive { distance_mm: 200, speed_mm_s: 100 },
            Command::Turn { angle_mrad: -1571, speed_mm_s: 80 },
            Command::Stop,
            Command::Gripper { close: true },
            Command::Sense,
        ];
        for command in commands {
            let frame = encode_command(5, &command);
            for at in 0..frame.len() - 1 {
                for flip in 1..=255u8 {
                    let mut corrupted = frame.clone();
                    corrupted[at] ^= flip;
                    for piece in Deframer::default().push(&corrupted) {
                        let decoded = decode_command(&piece);
                        assert!(decoded.is_err(), "{command:?}: byte {at} ^ {flip:#x} decoded as {decoded:?}");
                    }
                }
            }
        }
    }
}
