//! The beacon service of a sensor mote: one beacon's memory exposed as CoAP resources
//! (RFC 7252) with CBOR payloads, as written down in `docs/protocol.md`.
//!
//! The core is a pure function of what it is given: [`Mote::handle`] takes the beacon's
//! clock reading, the sender's address and the datagram's bytes, and returns the reply's
//! bytes. It opens no socket, starts no thread and reads no clock or entropy; a host
//! program (a UDP loop on a PC, or mote firmware) does those things around it.
//!
//! Beacon rules (lazy decay, disuse, lock, versioned writes) are not written here: they
//! are `forage_core::BeaconMemory`'s, shared with the simulator.
//!
//! - [`codec`]: requests and responses <-> CoAP messages with CBOR payloads, and the
//!   swarm-key tag that signs a request.
//! - [`state`]: one beacon: its memory, plus a lease and fencing tokens on its lock.
//! - [`dedup`]: RFC 7252 section 4.5 duplicate detection, with cached responses.
//! - [`service`]: [`Mote`], which ties them together.
//!
//! With the cargo feature `client` (std), the robots' side:
//! - `client`: `MoteLink`, the controller's beacon link over CoAP.
//! - `wire`: its UDP wire, a socket per robot.
//! - `radio`: a simulated radio with seeded loss, duplication, delay and reordering.
//! - `campaign`: many robots contending for a few beacons over that radio, with checks.
//!
//! With the cargo feature `host` (std; it brings `client` too), the motes' side on a PC:
//! - `host`: N motes on UDP sockets, one thread each, and the multicast group.
//! - `epoch`: the state file that keeps their fencing tokens apart across restarts.
// The crate's own code needs no OS: only `core` and `alloc` (tests use std for proptest;
// the `client` and `host` features use std). Not yet usable on a no_std target, because
// forage-core links std.
#![cfg_attr(not(any(test, feature = "client")), no_std)]
#![warn(missing_docs)]

extern crate alloc;

pub mod codec;
pub mod dedup;
pub mod service;
pub mod state;
pub mod timing;

#[cfg(feature = "client")]
pub mod campaign;
#[cfg(feature = "client")]
pub mod client;
#[cfg(feature = "host")]
pub mod epoch;
#[cfg(feature = "host")]
pub mod host;
#[cfg(feature = "client")]
pub mod radio;
#[cfg(feature = "client")]
pub mod wire;

pub use service::{Mote, MoteConfig};
