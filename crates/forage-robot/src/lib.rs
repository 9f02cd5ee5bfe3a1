//! forage-robot: the paper's robot on real hardware (SPEC.md section 7): a computer that
//! decides and sees, over a motor board that drives two wheels with encoders and reads
//! five IR distance sensors, two bump switches and a one-beacon gripper.
//!
//! So far: the motor board's serial protocol ([`motor_board`], `docs/motor-board.md`),
//! framed binary with a version, a CRC and sequence numbers, both ends of it, and the
//! host's driver of the board over a serial port ([`board`]); and beacons
//! seen by camera ([`camera`]): AprilTags found by libapriltag, as the controller's
//! sightings.

pub mod board;
pub mod camera;
pub mod motor_board;
