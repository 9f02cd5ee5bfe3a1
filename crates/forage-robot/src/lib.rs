//! forage-robot: the paper's robot on real hardware (SPEC.md section 7): a computer that
//! decides and sees, over a motor board that drives two wheels with encoders and reads
//! five IR distance sensors, two bump switches and a one-beacon gripper.
//!
//! - [`runtime`]: the control loop that polls the unchanged controller (docs/robot.md),
//!   over the [`body`] (motor programs, odometry, camera) and the [`link`] to the beacon
//!   motes, which never blocks the loop;
//! - [`motor_board`] and [`board`]: the motor board's serial protocol
//!   (docs/motor-board.md), both ends, and the host's driver of it;
//! - [`camera`] and [`capture`]: beacons seen by camera as AprilTags (docs/camera.md), with
//!   frames from V4L2 or a directory;
//! - [`rig`]: a bench rig, the firmware in simavr and a rendered camera, for a robot
//!   without its hardware;
//! - [`config`]: `robot.toml` as the runtime receives it.

pub mod board;
pub mod body;
pub mod camera;
pub mod capture;
pub mod config;
pub mod link;
pub mod motor_board;
pub mod rig;
pub mod runtime;
