//! [`Mote`]: datagram in, datagram out. Decode, detect duplicates, apply, encode.
//!
//! The host calls [`Mote::handle`] for every unicast datagram and
//! [`Mote::handle_multicast`] for every datagram sent to the beacons' group, and sends back
//! what they return (a multicast answer after a random delay of up to the leisure, see
//! [`crate::timing::leisure_delay_ms`]). The beacon's clock reading is passed in.

use alloc::vec::Vec;
use core::net::SocketAddr;

use forage_core::beacon::{BeaconConfig, BeaconId, BeaconKind, BeaconMemory, Tick};

use coap_lite::link_format::{LinkFormatParser, LINK_ATTR_RESOURCE_TYPE};
use coap_lite::ResponseType;

use crate::codec::{self, Auth, DecodeError, Kind, ReplyTo, Request, RequestMessage, Response, StateView, LINKS};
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
    /// The swarm key, if requests must be signed (section 9); None: no authentication.
    pub auth: Option<Auth>,
}

impl MoteConfig {
    /// The protocol's defaults for beacon `id`.
    pub fn new(id: BeaconId, kind: BeaconKind, beacon: BeaconConfig) -> Self {
        MoteConfig {
            id,
            kind,
            beacon,
            tick_ms: DEFAULT_TICK_MS,
            max_lease: beacon.disuse_period.max(1).saturating_mul(4),
            dedup_capacity: 64,
            first_message_id: 0,
            last_fence: 0,
            auth: None,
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

    /// The beacon's state, to change by hand rather than by radio (a lab resetting a
    /// beacon, a simulated dispenser retiring one).
    pub fn state_mut(&mut self) -> &mut BeaconState {
        &mut self.state
    }

    /// Answer a unicast datagram from `sender` at beacon time `now`: the reply's bytes, or
    /// None where the protocol says to stay silent (garbage, ACKs, responses, NON pings).
    /// A repeated (sender, message id) gets the first answer again and changes nothing,
    /// unless the first got 4.01 Unauthorized: those answers are not remembered.
    pub fn handle(&mut self, now: Tick, sender: SocketAddr, bytes: &[u8]) -> Option<Vec<u8>> {
        if bytes.len() > codec::MAX_DATAGRAM {
            return None; // too long to be a request, and maybe cut short by the host
        }
        let (reply_to, response) = match codec::decode_request(bytes, self.config.auth.as_ref()) {
            Err(DecodeError::Ignore) => return None,
            Err(DecodeError::Reset(message_id)) => return Some(codec::encode_reset(message_id)),
            Err(DecodeError::Reject { reply_to, code, diagnostic }) => (reply_to, Err(Response::Error { code, diagnostic: diagnostic.into() })),
            Ok(message) => (reply_to(&message), Ok(message.request)),
        };
        if let Some(cached) = self.dedup.lookup(now, sender, reply_to.message_id, &reply_to.token) {
            return cached;
        }
        let response = match response {
            Ok(request) => self.apply(now, &request),
            Err(error) => error,
        };
        let bytes = self.encode(&reply_to, &response);
        // A forged request from a spoofed address must not take the table entry that the
        // robot's own signed request with that message id would then be answered from.
        if matches!(response, Response::Error { code: ResponseType::Unauthorized, .. }) {
            return Some(bytes);
        }
        let lifetime = match reply_to.kind {
            Kind::Confirmable => EXCHANGE_LIFETIME_MS,
            Kind::NonConfirmable => NON_LIFETIME_MS,
        };
        let lifetime = ms_to_ticks(lifetime, self.config.tick_ms);
        self.dedup.insert(now, lifetime, sender, reply_to.message_id, &reply_to.token, Some(bytes.clone()));
        Some(bytes)
    }

    /// Answer a datagram sent to the beacons' multicast group: only NON reads and
    /// discovery are answered, errors never (RFC 7252 section 8.1); writes are ignored, and
    /// so is a request this mote's key refuses (an invalid tag, or none when reads are closed).
    /// The second copy of a double-sent discovery gets the first answer again.
    pub fn handle_multicast(&mut self, now: Tick, sender: SocketAddr, bytes: &[u8]) -> Option<Vec<u8>> {
        if bytes.len() > codec::MAX_DATAGRAM {
            return None;
        }
        let message = codec::decode_request(bytes, self.config.auth.as_ref()).ok()?;
        if message.kind != Kind::NonConfirmable || !message.request.is_safe() {
            return None;
        }
        if let Some(cached) = self.dedup.lookup(now, sender, message.message_id, &message.token) {
            return cached;
        }
        let response = self.apply(now, &message.request);
        let filtered_out = matches!(&response, Response::Links(links) if links.is_empty());
        let reply = (!filtered_out).then(|| self.encode(&reply_to(&message), &response));
        let lifetime = ms_to_ticks(NON_LIFETIME_MS, self.config.tick_ms);
        self.dedup.insert(now, lifetime, sender, message.message_id, &message.token, reply.clone());
        reply
    }

    fn apply(&mut self, now: Tick, request: &Request) -> Response {
        match *request {
            Request::Discover { ref resource_type } => Response::Links(match resource_type {
                None => LINKS.into(),
                // RFC 6690 section 4.1: a filtered discovery lists only the links that match,
                // as LINKS spells them (no value in it holds a ',' to split at).
                Some(filter) => LINKS.split(',').filter(|link| has_resource_type(link, filter)).collect::<Vec<_>>().join(","),
            }),
            Request::Read => Response::State(self.view(now)),
            Request::WritePheromones { pheromones, expected_version } => {
                self.state.write_pheromones(now, pheromones, expected_version).map_or_else(refused, changed)
            }
            Request::Touch => {
                self.state.touch(now);
                changed(self.state.version())
            }
            Request::Offer { pheromones } => {
                let answer = if self.state.take_offer(now, pheromones) { changed } else { valid };
                answer(self.state.version())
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

fn valid(version: u64) -> Response {
    Response::Valid { version }
}

fn refused(refusal: Refusal) -> Response {
    match refusal {
        Refusal::VersionMismatch { current } => Response::PreconditionFailed { version: current },
        Refusal::Locked { holder, lease_left } => Response::Held { holder, lease_left },
    }
}

/// RFC 6690 section 4.1: a link matches an `rt` filter when one of its `rt` values equals
/// it, or starts with it when the filter ends in `*`.
fn has_resource_type(link: &str, filter: &str) -> bool {
    let matches = |rt: &str| match filter.strip_suffix('*') {
        Some(prefix) => rt.starts_with(prefix),
        None => rt == filter,
    };
    let mut attributes = LinkFormatParser::new(link).flatten().flat_map(|(_, attributes)| attributes);
    attributes.any(|(key, value)| key == LINK_ATTR_RESOURCE_TYPE && value.to_cow().split(' ').any(matches))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::codec::{encode_request, etag, Body};
    use coap_lite::{CoapOption, MessageClass, MessageType, Packet, ResponseType};
    use forage_core::beacon::{Pheromones, RobotId, Status};
    use proptest::prelude::*;

    const CONFIG: BeaconConfig = BeaconConfig { decay: 0.99, disuse_period: 270 };
    const START: Pheromones = Pheromones { foraging: 1.0, ferrying: 0.5, wandering: -1.0 };

    fn mote() -> Mote {
        let mut config = MoteConfig::new(BeaconId(42), BeaconKind::Regular, CONFIG);
        config.first_message_id = 1000;
        Mote::new(config, BeaconMemory::new(Status::Deployed, START, 0))
    }

    fn robot(n: u8) -> SocketAddr {
        SocketAddr::from(([10, 0, 0, n], 5683))
    }

    fn con(message_id: u16, request: Request) -> Vec<u8> {
        encode_request(&RequestMessage { kind: Kind::Confirmable, message_id, token: vec![0xAB, message_id as u8], request })
    }

    fn non(message_id: u16, request: Request) -> Vec<u8> {
        encode_request(&RequestMessage { kind: Kind::NonConfirmable, message_id, token: vec![7], request })
    }

    /// The response's code, ETag version and CBOR body (empty when it has none).
    fn parse(bytes: &[u8]) -> (ResponseType, Option<u64>, Body) {
        let packet = Packet::from_bytes(bytes).expect("the mote sent a CoAP message");
        let MessageClass::Response(code) = packet.header.code else { panic!("not a response: {:?}", packet.header.code) };
        let tag = packet.get_first_option(CoapOption::ETag).map(|tag| u64::from_be_bytes(tag.as_slice().try_into().unwrap()));
        let cbor = packet.get_first_option(CoapOption::ContentFormat) == Some(&vec![60]);
        let body = if cbor { minicbor::decode(&packet.payload).expect("a CBOR body") } else { Body::default() };
        (code, tag, body)
    }

    fn write(version: u64, foraging: f64) -> Request {
        Request::WritePheromones { pheromones: Pheromones { foraging, ..START }, expected_version: version }
    }

    #[test]
    fn an_offer_raises_what_it_beats_and_leaves_the_rest() {
        // D56: START decayed for 10 ticks is 0.904 foraging and 0.452 ferrying.
        let mut mote = mote();
        let offer = |mote: &mut Mote, id, foraging, ferrying| {
            let request = Request::Offer { pheromones: Pheromones { foraging, ferrying, wandering: 0.0 } };
            parse(&mote.handle(10, robot(1), &con(id, request)).unwrap())
        };
        let (code, tag, _) = offer(&mut mote, 1, 0.5, 0.25);
        assert_eq!((code, tag), (ResponseType::Valid, Some(0)), "beaten on both: nothing changes");
        let (code, tag, _) = offer(&mut mote, 2, 0.5, 0.75);
        assert_eq!((code, tag), (ResponseType::Changed, Some(1)), "ferrying raised, the version with it");
        let (_, _, body) = parse(&mote.handle(10, robot(1), &con(3, Request::Read)).unwrap());
        assert!((body.foraging.unwrap() - 0.99f64.powi(10)).abs() < 1e-12 && body.ferrying == Some(0.75), "{body:?}");
        assert!((body.wandering.unwrap() + 0.99f64.powi(10)).abs() < 1e-12, "wandering is not exchanged: {body:?}");
        let mut retired = Mote::new(MoteConfig::new(BeaconId(1), BeaconKind::Regular, CONFIG), BeaconMemory::new(Status::Inactive, START, 0));
        assert_eq!(offer(&mut retired, 4, 9.0, 9.0).0, ResponseType::Valid, "an inactive beacon is out of the network");
    }

    #[test]
    fn a_read_returns_the_whole_state_decayed_by_the_beacon_clock() {
        let mut mote = mote();
        let (code, tag, body) = parse(&mote.handle(10, robot(1), &con(1, Request::Read)).unwrap());
        assert_eq!(code, ResponseType::Content);
        assert_eq!((tag, body.version), (Some(0), Some(0)), "ETag and key 6 both carry the version");
        let foraging = body.foraging.unwrap();
        assert!((foraging - 0.99f64.powi(10)).abs() < 1e-12, "foraging {foraging} not decayed for 10 ticks");
        assert_eq!((body.id, body.kind, body.status), (Some(42), Some(2), Some(1)));
        assert_eq!((body.since_last_use, body.disused, body.holder), (Some(10), Some(false), None));
        assert_eq!(body.tick_ms, Some(DEFAULT_TICK_MS));
    }

    #[test]
    fn a_datagram_longer_than_a_beacon_takes_is_dropped_unanswered() {
        let mut mote = mote();
        let mut longer = con(4, Request::Read);
        longer.push(0xFF); // a payload marker, then a payload that makes it one byte too long
        longer.resize(crate::codec::MAX_DATAGRAM + 1, b'x');
        assert_eq!(mote.handle(1, robot(1), &longer), None, "over the limit: no answer, not even an error");
        assert_eq!(mote.handle_multicast(1, robot(1), &longer), None);
        let mut fits = con(5, Request::Read);
        fits.push(0xFF);
        fits.resize(crate::codec::MAX_DATAGRAM, b'x');
        assert!(mote.handle(1, robot(1), &fits).is_some(), "a datagram at the limit is answered (here an error: a read takes no payload)");
    }

    #[test]
    fn a_duplicate_message_id_from_the_same_sender_is_answered_from_the_table_and_applied_once() {
        let mut mote = mote();
        let request = con(5, write(0, 0.75));
        let first = mote.handle(1, robot(1), &request).unwrap();
        let second = mote.handle(2, robot(1), &request).unwrap();
        assert_eq!(first, second, "a retransmission must get the first answer, byte for byte");
        assert_eq!(parse(&first).0, ResponseType::Changed);
        assert_eq!(mote.state().version(), 1, "the write must apply once");
        let (code, tag, _) = parse(&mote.handle(2, robot(2), &request).unwrap());
        assert_eq!((code, tag), (ResponseType::PreconditionFailed, Some(1)), "another sender's message is new, and stale");
    }

    #[test]
    fn the_double_send_of_a_non_request_applies_once() {
        let mut mote = mote();
        let request = non(9, Request::Lock { holder: RobotId(1), lease: 30 });
        let first = mote.handle(0, robot(1), &request).unwrap();
        let second = mote.handle(0, robot(1), &request).unwrap();
        assert_eq!(first, second);
        let packet = Packet::from_bytes(&first).unwrap();
        assert_eq!(packet.header.get_type(), MessageType::NonConfirmable);
        assert_eq!(packet.header.message_id, 1000, "a NON answer carries the mote's own message id");
        assert_eq!(parse(&first).0, ResponseType::Created);
        assert_eq!(mote.state().last_fence(), 1, "one acquisition, one token");
    }

    #[test]
    fn a_duplicate_is_forgotten_after_the_exchange_lifetime() {
        let mut mote = mote();
        mote.handle(0, robot(1), &con(5, Request::Touch));
        let lifetime = ms_to_ticks(EXCHANGE_LIFETIME_MS, DEFAULT_TICK_MS);
        let (_, tag, _) = parse(&mote.handle(lifetime, robot(1), &con(5, Request::Read)).unwrap());
        assert_eq!(tag, Some(0), "after the lifetime the id is new again and the read is served");
    }

    #[test]
    fn lock_lease_and_fencing_over_the_wire() {
        let mut mote = mote();
        let lock = |holder| Request::Lock { holder: RobotId(holder), lease: 20 };
        let (code, _, granted) = parse(&mote.handle(0, robot(1), &con(1, lock(1))).unwrap());
        assert_eq!((code, granted.lease), (ResponseType::Created, Some(20)));
        let old_fence = granted.fence.unwrap();
        let (code, _, held) = parse(&mote.handle(5, robot(2), &con(1, lock(2))).unwrap());
        assert_eq!((code, held.holder, held.lease), (ResponseType::Conflict, Some(1), Some(15)));
        let (_, _, state) = parse(&mote.handle(5, robot(2), &con(2, Request::Read)).unwrap());
        assert_eq!((state.holder, state.lease), (Some(1), Some(15)), "a read shows holder and lease left");
        let (code, _, granted) = parse(&mote.handle(20, robot(2), &con(3, lock(2))).unwrap());
        assert_eq!(code, ResponseType::Created, "the first lease ran out at tick 20");
        assert!(granted.fence.unwrap() > old_fence, "the new holder must get a higher token");
        let retire = |fence| Request::SetStatus { status: Status::Inactive, fence, expected_version: None };
        let (code, _, _) = parse(&mote.handle(21, robot(1), &con(2, retire(Some(old_fence)))).unwrap());
        assert_eq!(code, ResponseType::Conflict, "a write with the old token must be refused");
        let (code, _, _) = parse(&mote.handle(21, robot(2), &con(4, retire(granted.fence))).unwrap());
        assert_eq!(code, ResponseType::Changed);
        for id in [5, 6] {
            let (code, _, _) = parse(&mote.handle(22, robot(2), &con(id, Request::Unlock { fence: granted.fence.unwrap() })).unwrap());
            assert_eq!(code, ResponseType::Deleted, "release is idempotent");
        }
        assert_eq!(mote.state().clone().read(22).1, None);
    }

    #[test]
    fn a_status_write_with_a_stale_if_match_is_refused() {
        let mut mote = mote();
        let retire = Request::SetStatus { status: Status::Inactive, fence: None, expected_version: Some(3) };
        let (code, tag, _) = parse(&mote.handle(0, robot(1), &con(1, retire)).unwrap());
        assert_eq!((code, tag), (ResponseType::PreconditionFailed, Some(0)));
    }

    #[test]
    fn multicast_answers_reads_and_discovery_only() {
        let mut mote = mote();
        let answer = mote.handle_multicast(0, robot(1), &non(1, Request::Read)).expect("a NON read is answered");
        assert_eq!(parse(&answer).0, ResponseType::Content);
        assert_eq!(mote.handle_multicast(0, robot(1), &con(2, Request::Read)), None, "multicast must be NON");
        assert_eq!(mote.handle_multicast(0, robot(1), &non(3, write(0, 9.0))), None, "no writes by multicast");
        assert_eq!(mote.state().version(), 0);
        let discover = |rt: &str| Request::Discover { resource_type: Some(rt.into()) };
        assert!(mote.handle_multicast(0, robot(1), &non(4, discover("forage.*"))).is_some());
        assert_eq!(mote.handle_multicast(0, robot(1), &non(5, discover("light"))), None, "filtered out: silence");
        let twice = mote.handle_multicast(0, robot(1), &non(4, discover("forage.*")));
        assert_eq!(twice, mote.handle_multicast(0, robot(1), &non(4, discover("forage.*"))), "a double send gets one answer twice");
        let packet = Packet::from_bytes(&mote.handle(0, robot(1), &con(6, Request::Discover { resource_type: None })).unwrap()).unwrap();
        assert_eq!(String::from_utf8(packet.payload).unwrap(), LINKS);
        let packet = Packet::from_bytes(&mote.handle(0, robot(1), &con(7, discover("forage.beacon"))).unwrap()).unwrap();
        assert_eq!(String::from_utf8(packet.payload).unwrap(), "</b>;rt=\"forage.beacon\";ct=60", "only the matching link");
    }

    #[test]
    fn garbage_is_ignored_and_a_bad_payload_gets_bad_request() {
        let mut mote = mote();
        assert_eq!(mote.handle(0, robot(1), b"hello"), None);
        assert_eq!(mote.handle(0, robot(1), &[]), None);
        let mut packet = Packet::from_bytes(&con(1, Request::Lock { holder: RobotId(1), lease: 5 })).unwrap();
        packet.payload = vec![0xa1, 0x07];
        let (code, _, _) = parse(&mote.handle(0, robot(1), &packet.to_bytes().unwrap()).unwrap());
        assert_eq!(code, ResponseType::BadRequest);
        let mut ping = Packet::new();
        ping.header.set_type(MessageType::Confirmable);
        ping.header.message_id = 77;
        ping.header.code = MessageClass::Empty;
        let reset = Packet::from_bytes(&mote.handle(0, robot(1), &ping.to_bytes().unwrap()).unwrap()).unwrap();
        assert_eq!((reset.header.get_type(), reset.header.message_id), (MessageType::Reset, 77), "a ping gets a Reset");
    }

    /// Whatever `handle` returned is silence or a well-formed CoAP answer.
    fn assert_well_formed(reply: Option<Vec<u8>>) -> Result<(), TestCaseError> {
        let Some(bytes) = reply else { return Ok(()) };
        let packet = Packet::from_bytes(&bytes).map_err(|e| TestCaseError::fail(format!("unparseable reply: {e:?}")))?;
        prop_assert_eq!(packet.header.get_version(), 1);
        match packet.header.get_type() {
            MessageType::Reset => prop_assert_eq!(packet.header.code, MessageClass::Empty),
            MessageType::Acknowledgement | MessageType::NonConfirmable => {
                let code = u8::from(packet.header.code) >> 5;
                prop_assert!(matches!(code, 2 | 4 | 5), "reply code {} is not a response", packet.header.code);
                prop_assert!(codec::decode_response(&bytes).is_ok(), "the reply is not one the protocol defines");
            }
            MessageType::Confirmable => prop_assert!(false, "the mote never sends CON"),
        }
        Ok(())
    }

    fn any_request() -> impl Strategy<Value = Request> {
        let float = prop_oneof![any::<f64>(), -10.0..10.0f64];
        prop_oneof![
            Just(Request::Read),
            Just(Request::Touch),
            Just(Request::Discover { resource_type: None }),
            (float.clone(), float.clone(), float, 0u64..4).prop_map(|(foraging, ferrying, wandering, expected_version)| {
                Request::WritePheromones { pheromones: Pheromones { foraging, ferrying, wandering }, expected_version }
            }),
            (0u32..4, 0u64..50).prop_map(|(holder, lease)| Request::Lock { holder: RobotId(holder), lease }),
            (0u64..4).prop_map(|fence| Request::Unlock { fence }),
            (any::<bool>(), proptest::option::of(0u64..4), proptest::option::of(0u64..4)).prop_map(|(deploy, fence, expected_version)| {
                let status = if deploy { Status::Deployed } else { Status::Inactive };
                Request::SetStatus { status, fence, expected_version }
            }),
        ]
    }

    #[derive(Clone, Debug)]
    enum Mutation {
        Flip(usize, u8),
        Truncate(usize),
        Insert(usize, u8),
    }

    fn mutate(mut bytes: Vec<u8>, mutations: &[Mutation]) -> Vec<u8> {
        for mutation in mutations {
            match *mutation {
                Mutation::Flip(at, mask) if !bytes.is_empty() => {
                    let at = at % bytes.len();
                    bytes[at] ^= mask;
                }
                Mutation::Truncate(len) => bytes.truncate(len),
                Mutation::Insert(at, byte) => bytes.insert(at % (bytes.len() + 1), byte),
                Mutation::Flip(..) => {}
            }
        }
        bytes
    }

    fn any_mutation() -> impl Strategy<Value = Mutation> {
        prop_oneof![
            (any::<usize>(), 1u8..).prop_map(|(at, mask)| Mutation::Flip(at, mask)),
            (0usize..40).prop_map(Mutation::Truncate),
            (any::<usize>(), any::<u8>()).prop_map(|(at, byte)| Mutation::Insert(at, byte)),
        ]
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(2000))]

        #[test]
        fn random_bytes_never_crash_the_service(bytes in proptest::collection::vec(any::<u8>(), 0..80), now in 0u64..1000) {
            let mut mote = mote();
            assert_well_formed(mote.handle(now, robot(1), &bytes))?;
            assert_well_formed(mote.handle_multicast(now, robot(1), &bytes))?;
        }

        #[test]
        fn mutated_valid_packets_never_crash_the_service(
            requests in proptest::collection::vec((any_request(), any::<u16>(), any::<bool>()), 1..6),
            mutations in proptest::collection::vec(any_mutation(), 0..4),
            step in 0u64..30,
        ) {
            let mut mote = mote();
            let mut keyed = keyed(false);
            for (i, (request, message_id, confirmable)) in requests.into_iter().enumerate() {
                let kind = if confirmable { Kind::Confirmable } else { Kind::NonConfirmable };
                let bytes = encode_request(&RequestMessage { kind, message_id, token: vec![i as u8], request });
                let now = step * i as u64;
                assert_well_formed(mote.handle(now, robot(1), &bytes))?;
                let signed = signed(&bytes, &KEY);
                assert_well_formed(keyed.handle(now, robot(1), &signed))?;
                let mutated = mutate(bytes, &mutations);
                assert_well_formed(mote.handle(now, robot(2), &mutated))?;
                assert_well_formed(mote.handle_multicast(now, robot(3), &mutated))?;
                let mutated = mutate(signed, &mutations);
                assert_well_formed(keyed.handle(now, robot(2), &mutated))?;
                assert_well_formed(keyed.handle_multicast(now, robot(3), &mutated))?;
            }
        }

        #[test]
        fn a_con_reply_always_echoes_the_message_id_and_token(request in any_request(), message_id in any::<u16>()) {
            let mut mote = mote();
            let bytes = encode_request(&RequestMessage { kind: Kind::Confirmable, message_id, token: vec![1, 2, 3], request });
            let reply = Packet::from_bytes(&mote.handle(0, robot(1), &bytes).expect("a valid CON is answered")).unwrap();
            prop_assert_eq!(reply.header.get_type(), MessageType::Acknowledgement);
            prop_assert_eq!(reply.header.message_id, message_id);
            prop_assert_eq!(reply.get_token(), &[1u8, 2, 3][..]);
        }
    }

    #[test]
    fn the_read_answer_in_the_protocol_document_is_what_the_mote_sends() {
        // docs/protocol.md section 8.
        let pheromones = Pheromones { foraging: 0.5, ferrying: 0.25, wandering: -2.0 };
        let mut mote = Mote::new(
            MoteConfig::new(BeaconId(42), BeaconKind::Regular, CONFIG),
            BeaconMemory::new(Status::Deployed, pheromones, 0),
        );
        let request = encode_request(&RequestMessage { kind: Kind::Confirmable, message_id: 0x1234, token: vec![0x7a], request: Request::Read });
        let expected = "61 45 12 34 7a 48 00 00 00 00 00 00 00 00 81 3c ff \
            aa 00 18 2a 01 02 02 01 03 fb 3f e0 00 00 00 00 00 00 04 fb 3f d0 00 00 00 00 00 00 \
            05 fb c0 00 00 00 00 00 00 00 06 00 09 00 0a f4 0c 19 04 65";
        let expected: Vec<u8> = expected.split_whitespace().map(|byte| u8::from_str_radix(byte, 16).unwrap()).collect();
        assert_eq!(mote.handle(0, robot(1), &request), Some(expected));
    }

    const KEY: [u8; codec::KEY_LEN] = [0x5a; codec::KEY_LEN];

    fn keyed(open_reads: bool) -> Mote {
        let mut config = MoteConfig::new(BeaconId(42), BeaconKind::Regular, CONFIG);
        config.auth = Some(Auth { key: KEY, open_reads });
        Mote::new(config, BeaconMemory::new(Status::Deployed, START, 0))
    }

    fn signed(bytes: &[u8], key: &[u8; codec::KEY_LEN]) -> Vec<u8> {
        codec::sign(bytes, key).expect("an encoded request is CoAP")
    }

    /// The code and diagnostic of an error answer.
    fn error(bytes: &[u8]) -> (ResponseType, String) {
        match codec::decode_response(bytes).expect("a reply the protocol defines").response {
            Response::Error { code, diagnostic } => (code, diagnostic),
            other => panic!("expected an error, got {other:?}"),
        }
    }

    fn lock(holder: u32) -> Request {
        Request::Lock { holder: RobotId(holder), lease: 30 }
    }

    #[test]
    fn a_signed_write_is_applied_once_and_its_replays_change_nothing() {
        let mut mote = keyed(true);
        let request = signed(&con(5, write(0, 0.75)), &KEY);
        let first = mote.handle(1, robot(1), &request).unwrap();
        assert_eq!(parse(&first).0, ResponseType::Changed);
        assert_eq!(mote.state().version(), 1);
        assert_eq!(mote.handle(2, robot(1), &request).unwrap(), first, "a retransmission is answered from the table");
        let (code, tag, _) = parse(&mote.handle(2, robot(9), &request).unwrap());
        assert_eq!((code, tag), (ResponseType::PreconditionFailed, Some(1)), "a replay from elsewhere fails the compare-and-set");
        assert_eq!(mote.state().version(), 1);
    }

    #[test]
    fn every_unsafe_request_without_a_tag_gets_unauthorized_and_changes_nothing() {
        let retire = Request::SetStatus { status: Status::Inactive, fence: None, expected_version: None };
        for (id, request) in [write(0, 0.75), Request::Touch, lock(1), Request::Unlock { fence: 1 }, retire].into_iter().enumerate() {
            let mut mote = keyed(true);
            let (code, diagnostic) = error(&mote.handle(3, robot(1), &con(id as u16, request.clone())).unwrap());
            assert_eq!(code, ResponseType::Unauthorized, "{request:?}");
            assert_eq!(diagnostic, "this beacon needs a swarm-key tag (option 65001)");
            let (_, _, state) = parse(&mote.handle(3, robot(1), &con(100, Request::Read)).unwrap());
            assert_eq!((state.version, state.status, state.holder, state.since_last_use), (Some(0), Some(1), None, Some(3)), "{request:?}");
            assert!((state.foraging.unwrap() - START.foraging * CONFIG.decay.powi(3)).abs() < 1e-12, "{request:?} wrote");
        }
    }

    #[test]
    fn a_tag_made_with_another_key_or_over_other_bytes_is_refused() {
        let mut mote = keyed(true);
        let wrong_key = signed(&con(1, lock(1)), &[0xa5; codec::KEY_LEN]);
        let (code, diagnostic) = error(&mote.handle(0, robot(1), &wrong_key).unwrap());
        assert_eq!((code, diagnostic.as_str()), (ResponseType::Unauthorized, "the swarm-key tag (option 65001) is not valid for this request"));
        let mut tampered = signed(&con(2, lock(1)), &KEY);
        *tampered.last_mut().unwrap() += 1; // the lease, the payload's last byte: 30 -> 31
        assert_eq!(error(&mote.handle(0, robot(1), &tampered).unwrap()).0, ResponseType::Unauthorized);
        let mut packet = Packet::from_bytes(&signed(&con(3, lock(1)), &KEY)).unwrap();
        packet.header.message_id = 4; // the message id is covered too, so a replay cannot pick a fresh one
        assert_eq!(error(&mote.handle(0, robot(1), &packet.to_bytes().unwrap()).unwrap()).0, ResponseType::Unauthorized);
        assert_eq!(mote.state().clone().read(0).1, None, "no lock was taken");
    }

    #[test]
    fn a_tag_must_be_exactly_eight_bytes_and_alone() {
        let mut mote = keyed(true);
        let good = Packet::from_bytes(&signed(&con(1, lock(1)), &KEY)).unwrap();
        let tag = good.get_first_option(CoapOption::Unknown(codec::HMAC_OPTION)).unwrap().clone();
        let with_tags = |id: u16, tags: &[&[u8]]| {
            let mut packet = good.clone();
            packet.header.message_id = id;
            packet.clear_option(CoapOption::Unknown(codec::HMAC_OPTION));
            for tag in tags {
                packet.add_option(CoapOption::Unknown(codec::HMAC_OPTION), tag.to_vec());
            }
            packet.to_bytes().unwrap()
        };
        // Only the full 8 bytes: a shorter prefix of the right tag would be easy to guess.
        let (code, diagnostic) = error(&mote.handle(0, robot(1), &with_tags(1, &[&tag[..4]])).unwrap());
        assert_eq!((code, diagnostic.as_str()), (ResponseType::Unauthorized, "the swarm-key tag (option 65001) must be 8 bytes"));
        let (code, diagnostic) = error(&mote.handle(0, robot(1), &with_tags(1, &[&tag, &tag])).unwrap());
        assert_eq!((code, diagnostic.as_str()), (ResponseType::Unauthorized, "more than one swarm-key tag (option 65001)"));
        assert_eq!(parse(&mote.handle(0, robot(1), &good.to_bytes().unwrap()).unwrap()).0, ResponseType::Created);
    }

    #[test]
    fn reads_are_open_but_a_tag_on_a_read_is_still_checked() {
        let mut mote = keyed(true);
        assert_eq!(parse(&mote.handle(0, robot(1), &con(1, Request::Read)).unwrap()).0, ResponseType::Content);
        let discover = con(2, Request::Discover { resource_type: None });
        assert_eq!(parse(&mote.handle(0, robot(1), &discover).unwrap()).0, ResponseType::Content);
        let wrong_key = signed(&con(3, Request::Read), &[0xa5; codec::KEY_LEN]);
        assert_eq!(error(&mote.handle(0, robot(1), &wrong_key).unwrap()).0, ResponseType::Unauthorized, "a robot with the wrong key learns it at once");
        assert_eq!(parse(&mote.handle(0, robot(1), &signed(&con(4, Request::Read), &KEY)).unwrap()).0, ResponseType::Content);
    }

    #[test]
    fn closed_reads_need_a_tag_too_by_unicast_and_by_multicast() {
        let mut mote = keyed(false);
        for request in [Request::Read, Request::Discover { resource_type: None }] {
            assert_eq!(error(&mote.handle(0, robot(1), &con(1, request.clone())).unwrap()).0, ResponseType::Unauthorized);
            assert_eq!(mote.handle_multicast(0, robot(1), &non(2, request.clone())), None, "a refusal by multicast is silence");
            assert_eq!(parse(&mote.handle(0, robot(1), &signed(&con(3, request.clone()), &KEY)).unwrap()).0, ResponseType::Content);
            let answer = mote.handle_multicast(0, robot(1), &signed(&non(4, request), &KEY)).expect("a signed multicast read is answered");
            assert_eq!(parse(&answer).0, ResponseType::Content);
        }
        let mut open = keyed(true);
        assert!(open.handle_multicast(0, robot(1), &non(1, Request::Read)).is_some(), "open reads are open by multicast");
        assert_eq!(open.handle_multicast(0, robot(1), &signed(&non(2, Request::Read), &[0xa5; codec::KEY_LEN])), None);
    }

    #[test]
    fn an_unknown_method_needs_a_tag_before_it_learns_it_is_unknown() {
        let mut packet = Packet::from_bytes(&con(1, Request::Touch)).unwrap();
        packet.header.code = MessageClass::Reserved(0x08);
        let unsigned = packet.to_bytes().unwrap();
        assert_eq!(error(&keyed(true).handle(0, robot(1), &unsigned).unwrap()).0, ResponseType::Unauthorized);
        assert_eq!(error(&keyed(true).handle(0, robot(1), &signed(&unsigned, &KEY)).unwrap()).0, ResponseType::MethodNotAllowed);
    }

    #[test]
    fn an_unauthorized_answer_is_not_remembered_so_a_forgery_cannot_block_the_real_request() {
        let mut mote = keyed(true);
        let forged = con(7, lock(66));
        assert_eq!(error(&mote.handle(0, robot(1), &forged).unwrap()).0, ResponseType::Unauthorized);
        let real = signed(&con(7, lock(1)), &KEY);
        let (code, _, granted) = parse(&mote.handle(0, robot(1), &real).unwrap());
        assert_eq!((code, granted.fence), (ResponseType::Created, Some(1)), "same sender, same message id, served");
    }

    #[test]
    fn a_mote_without_a_key_refuses_a_signed_request_as_an_unknown_critical_option() {
        let mut mote = mote();
        let (code, diagnostic) = error(&mote.handle(0, robot(1), &signed(&con(1, lock(1)), &KEY)).unwrap());
        assert_eq!((code, diagnostic.as_str()), (ResponseType::BadOption, "unrecognized critical option"));
        assert_eq!(mote.state().version(), 0);
    }

    proptest! {
        #[test]
        fn random_tags_never_authenticate(tag in proptest::collection::vec(any::<u8>(), 0..40), message_id in any::<u16>(), open_reads in any::<bool>()) {
            let mut mote = keyed(open_reads);
            let mut packet = Packet::from_bytes(&con(message_id, lock(1))).unwrap();
            packet.add_option(CoapOption::Unknown(codec::HMAC_OPTION), tag);
            let (code, _) = error(&mote.handle(0, robot(1), &packet.to_bytes().unwrap()).unwrap());
            prop_assert_eq!(code, ResponseType::Unauthorized);
            prop_assert_eq!(mote.state().version(), 0);
        }
    }

    #[test]
    fn the_signed_lock_in_the_protocol_document_is_granted_as_the_document_says() {
        // docs/protocol.md section 9.6: key 00 01 .. 1f, beacon 42 at its tick 0.
        let key: [u8; codec::KEY_LEN] = core::array::from_fn(|i| i as u8);
        let mut config = MoteConfig::new(BeaconId(42), BeaconKind::Regular, CONFIG);
        config.auth = Some(Auth::new(key));
        let mut mote = Mote::new(config, BeaconMemory::new(Status::Deployed, START, 0));
        let hex = |text: &str| -> Vec<u8> { text.split_whitespace().map(|byte| u8::from_str_radix(byte, 16).unwrap()).collect() };
        let request = hex("41 02 12 34 7a b1 62 04 6c 6f 63 6b 11 3c e8 fc d0 b7 4a 15 0d 67 57 c3 fa ff a2 07 07 08 18 3c");
        let granted = hex("61 41 12 34 7a 48 00 00 00 00 00 00 00 01 81 3c ff a2 08 18 3c 0b 01");
        assert_eq!(mote.handle(0, robot(1), &request), Some(granted));
        let unsigned = hex("41 02 12 34 7a b1 62 04 6c 6f 63 6b 11 3c ff a2 07 07 08 18 3c");
        let mut refused = hex("61 81 12 34 7a ff");
        refused.extend_from_slice(b"this beacon needs a swarm-key tag (option 65001)");
        assert_eq!(mote.handle(0, robot(2), &unsigned), Some(refused));
    }

    #[test]
    fn etag_is_eight_bytes_big_endian() {
        assert_eq!(etag(0x0102), vec![0, 0, 0, 0, 0, 0, 1, 2]);
    }
}
