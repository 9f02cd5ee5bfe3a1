//! [`Mote`]: datagram in, datagram out. Decode, detect duplicates, apply, encode.
//!
//! The host calls [`Mote::handle`] for every unicast datagram and
//! [`Mote::handle_multicast`] for every datagram sent to the beacons' group, and sends back
//! what they return (a multicast answer after a random delay of up to the leisure, see
//! [`crate::timing::leisure_delay_ms`]). The beacon's clock reading is passed in.

use core::net::SocketAddr;

use forage_core::beacon::{BeaconConfig, BeaconId, BeaconKind, BeaconMemory, Tick};

use crate::codec::{self, DecodeError, Kind, ReplyTo, Request, RequestMessage, Response, StateView, LINKS, RESOURCE_TYPE};
use crate::dedup::DuplicateTable;
use crate::state::{BeaconState, Refusal};
use crate::timing::{ms_to_ticks, DEFAULT_TICK_MS, EXCHANGE_LIFETIME_MS, NON_LIFETIME_MS};

/// How one mote is set up.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct MoteConfig {
    /// The beacon's id (its barcode).
    pub id: BeaconId,
    /// Nest, food or regular.
    pub kind: BeaconKind,
    /// Decay and disuse, as in the simulator.
    pub beacon: BeaconConfig,
    /// One tick of the beacon clock in milliseconds.
    pub tick_ms: u32,
    /// Longest lease granted, in ticks.
    pub max_lease: Tick,
    /// Messages the duplicate table remembers.
    pub dedup_capacity: usize,
    /// Message id of the first NON response (the host picks it at random, RFC 7252 4.4).
    pub first_message_id: u16,
    /// Last fencing token issued before this start (restored from storage after a reboot).
    pub last_fence: u64,
}

impl MoteConfig {
    /// The protocol's defaults for beacon `id`.
    pub fn new(id: BeaconId, kind: BeaconKind, beacon: BeaconConfig) -> Self {
        MoteConfig {
            id,
            kind,
            beacon,
            tick_ms: DEFAULT_TICK_MS,
            max_lease: 4 * beacon.disuse_period.max(1),
            dedup_capacity: 64,
            first_message_id: 0,
            last_fence: 0,
        }
    }
}

/// One beacon's service: its state and its duplicate table.
#[derive(Clone, Debug)]
pub struct Mote {
    config: MoteConfig,
    state: BeaconState,
    dedup: DuplicateTable,
    next_message_id: u16,
}

impl Mote {
    /// A mote serving `memory` as configured.
    pub fn new(config: MoteConfig, memory: BeaconMemory) -> Self {
        Mote {
            state: BeaconState::new(memory, config.beacon, config.max_lease, config.last_fence),
            dedup: DuplicateTable::new(config.dedup_capacity),
            next_message_id: config.first_message_id,
            config,
        }
    }

    /// The beacon's state (for the host: persisting the fencing token, showing status).
    pub fn state(&self) -> &BeaconState {
        &self.state
    }

    /// Answer a unicast datagram from `sender` at beacon time `now`: the reply's bytes, or
    /// None where the protocol says to stay silent (garbage, ACKs, responses, NON pings).
    /// A repeated (sender, message id) gets the first answer again and changes nothing.
    pub fn handle(&mut self, now: Tick, sender: SocketAddr, bytes: &[u8]) -> Option<Vec<u8>> {
        let (reply_to, response) = match codec::decode_request(bytes) {
            Err(DecodeError::Ignore) => return None,
            Err(DecodeError::Reset(message_id)) => return Some(codec::encode_reset(message_id)),
            Err(DecodeError::Reject { reply_to, code, diagnostic }) => (reply_to, Err(Response::Error { code, diagnostic })),
            Ok(message) => (reply_to(&message), Ok(message.request)),
        };
        if let Some(cached) = self.dedup.lookup(now, sender, reply_to.message_id) {
            return cached;
        }
        let response = match response {
            Ok(request) => self.apply(now, &request),
            Err(error) => error,
        };
        let bytes = self.encode(&reply_to, &response);
        let lifetime = match reply_to.kind {
            Kind::Confirmable => EXCHANGE_LIFETIME_MS,
            Kind::NonConfirmable => NON_LIFETIME_MS,
        };
        let lifetime = ms_to_ticks(lifetime, self.config.tick_ms);
        self.dedup.insert(now, lifetime, sender, reply_to.message_id, Some(bytes.clone()));
        Some(bytes)
    }

    /// Answer a datagram sent to the beacons' multicast group: only NON reads and
    /// discovery are answered, errors never (RFC 7252 section 8.1); writes are ignored.
    pub fn handle_multicast(&mut self, now: Tick, _sender: SocketAddr, bytes: &[u8]) -> Option<Vec<u8>> {
        let message = codec::decode_request(bytes).ok()?;
        if message.kind != Kind::NonConfirmable || !message.request.is_safe() {
            return None;
        }
        let response = self.apply(now, &message.request);
        if let Response::Links(links) = &response {
            if links.is_empty() {
                return None; // A filtered discovery this beacon does not match.
            }
        }
        Some(self.encode(&reply_to(&message), &response))
    }

    fn apply(&mut self, now: Tick, request: &Request) -> Response {
        match *request {
            Request::Discover { ref resource_type } => {
                let matches = resource_type.as_deref().is_none_or(matches_resource_type);
                Response::Links(if matches { LINKS.into() } else { String::new() })
            }
            Request::Read => Response::State(self.view(now)),
            Request::WritePheromones { pheromones, expected_version } => {
                self.state.write_pheromones(now, pheromones, expected_version).map_or_else(refused, changed)
            }
            Request::Touch => {
                self.state.touch(now);
                changed(self.state.version())
            }
            Request::Lock { holder, lease } => match self.state.lock(now, holder, lease) {
                Ok(grant) => {
                    Response::Granted { new: grant.new, fence: grant.fence, lease: grant.lease, version: self.state.version() }
                }
                Err(refusal) => refused(refusal),
            },
            Request::Unlock { fence } => {
                self.state.unlock(now, fence);
                Response::Released
            }
            Request::SetStatus { status, fence, expected_version } => {
                self.state.set_status(now, status, fence, expected_version).map_or_else(refused, changed)
            }
        }
    }

    fn view(&mut self, now: Tick) -> StateView {
        let (reading, lease) = self.state.read(now);
        StateView {
            id: self.config.id.0,
            kind: self.config.kind,
            status: reading.status,
            pheromones: reading.pheromones,
            version: reading.version,
            holder: reading.lock,
            lease_left: lease.map_or(0, |lease| lease.expires_at.saturating_sub(now)),
            since_last_use: self.state.since_last_use(now),
            disused: reading.disused,
            tick_ms: self.config.tick_ms,
        }
    }

    fn encode(&mut self, reply_to: &ReplyTo, response: &Response) -> Vec<u8> {
        let message_id = self.next_message_id;
        if reply_to.kind == Kind::NonConfirmable {
            self.next_message_id = self.next_message_id.wrapping_add(1);
        }
        codec::encode_response(reply_to, message_id, response)
    }
}

fn reply_to(message: &RequestMessage) -> ReplyTo {
    ReplyTo { kind: message.kind, message_id: message.message_id, token: message.token.clone() }
}

fn changed(version: u64) -> Response {
    Response::Changed { version }
}

fn refused(refusal: Refusal) -> Response {
    match refusal {
        Refusal::VersionMismatch { current } => Response::PreconditionFailed { version: current },
        Refusal::Locked { holder, lease_left } => Response::Held { holder, lease_left },
    }
}

/// RFC 6690 section 4.1: an `rt` filter matches exactly, or as a prefix when it ends in `*`.
fn matches_resource_type(filter: &str) -> bool {
    match filter.strip_suffix('*') {
        Some(prefix) => RESOURCE_TYPE.starts_with(prefix),
        None => filter == RESOURCE_TYPE,
    }
}
