//! Requests and responses <-> CoAP messages (RFC 7252) with CBOR payloads (RFC 8949).
//!
//! Every name and number here is fixed by `docs/protocol.md`: resources, the integer keys
//! of the CBOR maps ([`key`]), option numbers and response codes. A firmware author works
//! from that document; this module is one implementation of it.

use alloc::format;
use alloc::string::String;
use alloc::vec::Vec;
use coap_lite::option_value::OptionValueU32;
use coap_lite::{CoapOption, ContentFormat, MessageClass, MessageType, Packet, RequestType, ResponseType};
use core::fmt;
use forage_core::beacon::{BeaconKind, Pheromones, RobotId, Status, Tick};
use hmac::{Hmac, KeyInit, Mac};
use minicbor::{Decode, Encode};
use sha2::Sha256;

/// Option number of the swarm-key tag (experimental range, critical: a beacon without a
/// key refuses a signed request with 4.02 instead of taking it unauthenticated).
pub const HMAC_OPTION: u16 = 65001;
/// Length of a swarm key in bytes.
pub const KEY_LEN: usize = 32;
/// The longest datagram a beacon takes (the IPv6 minimum MTU; RFC 7252 section 4.6 keeps
/// messages under 1,152 bytes): a longer one is dropped unanswered, its content untrusted.
pub const MAX_DATAGRAM: usize = 1280;
/// Length of a tag: the leftmost bytes of the HMAC-SHA-256.
pub const TAG_LEN: usize = 8;
/// The resource type beacons advertise in `/.well-known/core`.
pub const RESOURCE_TYPE: &str = "forage.beacon";
/// The link-format description of a beacon's resources (docs/protocol.md section 3.3).
// Spelled out, not written with coap-lite's `LinkFormatWrite` (which quotes by its own
// rules): this text is the protocol's, and a filtered discovery copies its links unchanged.
pub const LINKS: &str = "</b>;rt=\"forage.beacon\";ct=60,</b/ph>;ct=60,</b/lock>;ct=60,</b/status>;ct=60,</b/touch>,</b/offer>;ct=60";

/// The integer keys of the CBOR maps; one table for all payloads.
pub mod key {
    /// Beacon id (barcode), uint.
    pub const ID: u8 = 0;
    /// Beacon kind: 0 nest, 1 food, 2 regular.
    pub const KIND: u8 = 1;
    /// Status: 0 inactive, 1 deployed.
    pub const STATUS: u8 = 2;
    /// Foraging pheromone, float.
    pub const FORAGING: u8 = 3;
    /// Ferrying pheromone, float.
    pub const FERRYING: u8 = 4;
    /// Wandering pheromone, float.
    pub const WANDERING: u8 = 5;
    /// Version, uint.
    pub const VERSION: u8 = 6;
    /// Lock holder (robot id), uint; absent when free.
    pub const HOLDER: u8 = 7;
    /// Lease in ticks: requested, granted, or left.
    pub const LEASE: u8 = 8;
    /// Ticks since last use, uint.
    pub const SINCE_LAST_USE: u8 = 9;
    /// Disused flag, bool.
    pub const DISUSED: u8 = 10;
    /// Fencing token, uint.
    pub const FENCE: u8 = 11;
    /// Length of one beacon tick in milliseconds, uint.
    pub const TICK_MS: u8 = 12;
}

/// CoAP message type of a request.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Kind {
    /// Confirmable: answered in a piggybacked ACK, retransmitted by the client.
    Confirmable,
    /// Non-confirmable: answered in a NON response (the only kind for multicast).
    NonConfirmable,
}

/// What a robot asks of a beacon.
#[derive(Clone, Debug, PartialEq)]
pub enum Request {
    /// `GET /.well-known/core`, optionally filtered by `?rt=`.
    Discover {
        /// The `rt` query value, if any.
        resource_type: Option<String>,
    },
    /// `GET /b`: the whole state.
    Read,
    /// `PUT /b/ph` with If-Match: the paper's pheromone update as a compare-and-set.
    WritePheromones {
        /// The new pheromones.
        pheromones: Pheromones,
        /// The version they were computed from (the If-Match ETag).
        expected_version: u64,
    },
    /// `POST /b/touch`: UpdateLastUsed.
    Touch,
    /// `POST /b/lock`: acquire or renew.
    Lock {
        /// Who asks.
        holder: RobotId,
        /// Requested lease in ticks.
        lease: Tick,
    },
    /// `DELETE /b/lock`: release the acquisition with this token.
    Unlock {
        /// The token of the acquisition to release.
        fence: u64,
    },
    /// `POST /b/offer`: a neighbouring mote's pheromones, discounted (mote-to-mote
    /// exchange, D56); the beacon keeps the larger of each.
    Offer {
        /// FORAGING and FERRYING offered (WANDERING is not exchanged).
        pheromones: Pheromones,
    },
    /// `PUT /b/status`: deploy or retire.
    SetStatus {
        /// New status.
        status: Status,
        /// The current fencing token; required while the beacon is locked.
        fence: Option<u64>,
        /// Optional If-Match version.
        expected_version: Option<u64>,
    },
}

impl Request {
    /// True for requests that change nothing (the only ones a beacon answers by multicast).
    pub fn is_safe(&self) -> bool {
        matches!(self, Request::Discover { .. } | Request::Read)
    }
}

/// A request with its message-layer fields.
#[derive(Clone, Debug, PartialEq)]
pub struct RequestMessage {
    /// CON or NON.
    pub kind: Kind,
    /// Message id, for duplicate detection and the ACK.
    pub message_id: u16,
    /// Token (0-8 bytes), echoed in the response.
    pub token: Vec<u8>,
    /// The request itself.
    pub request: Request,
}

/// Where a response goes at the message layer.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct ReplyTo {
    /// The request's message type.
    pub kind: Kind,
    /// The request's message id.
    pub message_id: u16,
    /// The request's token.
    pub token: Vec<u8>,
}

/// Why bytes did not decode into a request.
#[derive(Clone, Debug, PartialEq)]
pub enum DecodeError {
    /// Not something to answer: garbage, another CoAP version, an ACK, RST or response.
    Ignore,
    /// A confirmable message the beacon cannot process (a ping or a stray response):
    /// answer with a Reset carrying this message id (RFC 7252 section 4.2).
    Reset(u16),
    /// A well-formed CoAP request the beacon refuses with an error response.
    Reject {
        /// Where the error goes.
        reply_to: ReplyTo,
        /// A 4.xx code.
        code: ResponseType,
        /// Diagnostic payload (RFC 7252 section 5.5.2).
        diagnostic: &'static str,
    },
}

/// What a beacon's whole state looks like on the wire (`GET /b`).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct StateView {
    /// Beacon id.
    pub id: u32,
    /// Nest, food or regular.
    pub kind: BeaconKind,
    /// Deployed or inactive.
    pub status: Status,
    /// Pheromones, decayed to the time of the read.
    pub pheromones: Pheromones,
    /// Version.
    pub version: u64,
    /// Lock holder.
    pub holder: Option<RobotId>,
    /// Ticks left on the holder's lease (0 when free).
    pub lease_left: Tick,
    /// Ticks since last use.
    pub since_last_use: Tick,
    /// Not used for the disuse period.
    pub disused: bool,
    /// One tick in milliseconds.
    pub tick_ms: u32,
}

/// What a beacon answers.
#[derive(Clone, Debug, PartialEq)]
pub enum Response {
    /// 2.05 Content, link format.
    Links(String),
    /// 2.05 Content, the whole state, with ETag.
    State(StateView),
    /// 2.04 Changed, with the ETag of the new version.
    Changed {
        /// Version after the change.
        version: u64,
    },
    /// 2.03 Valid: an offer that changed nothing, with the ETag of the version as it stays.
    Valid {
        /// The beacon's version.
        version: u64,
    },
    /// 2.01 Created (new acquisition) or 2.04 Changed (renewal), with ETag.
    Granted {
        /// True for a new acquisition.
        new: bool,
        /// Fencing token.
        fence: u64,
        /// Lease granted, in ticks from now.
        lease: Tick,
        /// Version after the change.
        version: u64,
    },
    /// 2.02 Deleted: the lock is released (or was not held by this acquisition).
    Released,
    /// 4.09 Conflict: another holder's lease runs, or the fencing token is stale.
    Held {
        /// The current holder.
        holder: Option<RobotId>,
        /// Ticks left on its lease.
        lease_left: Tick,
    },
    /// 4.12 Precondition Failed, with the ETag of the current version.
    PreconditionFailed {
        /// The beacon's version now.
        version: u64,
    },
    /// Any other error, with a diagnostic text.
    Error {
        /// The code.
        code: ResponseType,
        /// Diagnostic payload.
        diagnostic: String,
    },
}

impl Response {
    /// True for 4.xx and 5.xx responses.
    pub fn is_error(&self) -> bool {
        matches!(self, Response::Held { .. } | Response::PreconditionFailed { .. } | Response::Error { .. })
    }
}

/// Every payload map: one struct, one key table, absent keys are `None`.
#[derive(Encode, Decode, Default, Debug, PartialEq)]
#[cbor(map)]
pub(crate) struct Body {
    #[n(0)]
    pub(crate) id: Option<u32>,
    #[n(1)]
    pub(crate) kind: Option<u8>,
    #[n(2)]
    pub(crate) status: Option<u8>,
    #[n(3)]
    pub(crate) foraging: Option<f64>,
    #[n(4)]
    pub(crate) ferrying: Option<f64>,
    #[n(5)]
    pub(crate) wandering: Option<f64>,
    #[n(6)]
    pub(crate) version: Option<u64>,
    #[n(7)]
    pub(crate) holder: Option<u32>,
    #[n(8)]
    pub(crate) lease: Option<u64>,
    #[n(9)]
    pub(crate) since_last_use: Option<u64>,
    #[n(10)]
    pub(crate) disused: Option<bool>,
    #[n(11)]
    pub(crate) fence: Option<u64>,
    #[n(12)]
    pub(crate) tick_ms: Option<u32>,
}

/// The ETag (and If-Match value) of a version: 8 bytes, big-endian.
pub fn etag(version: u64) -> Vec<u8> {
    version.to_be_bytes().to_vec()
}

fn status_code(status: Status) -> u8 {
    match status {
        Status::Inactive => 0,
        Status::Deployed => 1,
    }
}

fn kind_code(kind: BeaconKind) -> u8 {
    match kind {
        BeaconKind::Nest => 0,
        BeaconKind::Food => 1,
        BeaconKind::Regular => 2,
    }
}

fn cbor(body: &Body) -> Vec<u8> {
    minicbor::to_vec(body).expect("encoding into a vector cannot fail")
}

/// Option numbers this beacon understands; any other critical (odd) option is refused.
const KNOWN_CRITICAL: [u16; 6] = [1, 3, 7, 11, 12, 15];

fn header(packet: &mut Packet, kind: MessageType, code: MessageClass, message_id: u16, token: &[u8]) {
    packet.header.set_version(1);
    packet.header.set_type(kind);
    packet.header.code = code;
    packet.header.message_id = message_id;
    packet.set_token(token.to_vec());
}

/// The (first) Content-Format of `packet`; None if it has none, or one coap-lite cannot name.
/// Read as a u32 rather than with `Packet::get_content_format`, which takes at most 2
/// bytes: a format sent with leading zero bytes (`00 00 00 3c`) is still CBOR here.
fn content_format(packet: &Packet) -> Option<ContentFormat> {
    let value = packet.get_first_option_as::<OptionValueU32>(CoapOption::ContentFormat)?.ok()?;
    ContentFormat::try_from(usize::try_from(value.0).ok()?).ok()
}

/// A beacon's swarm key and what it guards (docs/protocol.md section 9).
#[derive(Clone, Copy, PartialEq, Eq)]
pub struct Auth {
    /// The key every robot and beacon of the swarm shares.
    pub key: [u8; KEY_LEN],
    /// Whether GET (reads and discovery) is served without a tag.
    pub open_reads: bool,
}

impl Auth {
    /// Guard with `key`; reads stay open.
    pub fn new(key: [u8; KEY_LEN]) -> Self {
        Auth { key, open_reads: true }
    }
}

// Debug output ends up in logs: it must not show the key.
impl fmt::Debug for Auth {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("Auth").field("key", &"(not shown)").field("open_reads", &self.open_reads).finish()
    }
}

/// The bytes the tag authenticates (section 9.2): header, token, payload length, every
/// option but the tag's as (number, length, value) in ascending order, payload.
fn mac_input(packet: &Packet) -> Vec<u8> {
    let mut input = Vec::with_capacity(64 + packet.payload.len());
    packet.header.to_raw().serialize_into(&mut input).expect("the capacity exceeds the 4 header bytes");
    input.extend_from_slice(packet.get_token());
    // Two bytes suffice for lengths: a UDP datagram is shorter than 64 KiB.
    input.extend_from_slice(&(packet.payload.len() as u16).to_be_bytes());
    for (&number, values) in packet.options().filter(|(&number, _)| number != HMAC_OPTION) {
        for value in values {
            input.extend_from_slice(&number.to_be_bytes());
            input.extend_from_slice(&(value.len() as u16).to_be_bytes());
            input.extend_from_slice(value);
        }
    }
    input.extend_from_slice(&packet.payload);
    input
}

fn swarm_mac(key: &[u8; KEY_LEN], packet: &Packet) -> Hmac<Sha256> {
    let mut mac = Hmac::<Sha256>::new_from_slice(key).expect("HMAC takes keys of any length");
    mac.update(&mac_input(packet));
    mac
}

/// Add the swarm-key tag (option 65001) to an encoded request, replacing any tag it has:
/// what a robot does to every request it sends to a keyed beacon. None if `datagram` is
/// not a CoAP message, or the signed message would exceed coap-lite's 1280 bytes.
pub fn sign(datagram: &[u8], key: &[u8; KEY_LEN]) -> Option<Vec<u8>> {
    let mut packet = Packet::from_bytes(datagram).ok()?;
    packet.clear_option(CoapOption::Unknown(HMAC_OPTION));
    let tag = swarm_mac(key, &packet).finalize().into_bytes();
    packet.add_option(CoapOption::Unknown(HMAC_OPTION), tag[..TAG_LEN].to_vec());
    packet.to_bytes().ok()
}

/// Check a request's tag: Ok if it carries one valid tag, or none and `open` allows that;
/// otherwise the diagnostic of the 4.01. The comparison takes constant time.
fn authenticate(packet: &Packet, auth: &Auth, open: bool) -> Result<(), &'static str> {
    let tags: Vec<&Vec<u8>> = packet.get_option(CoapOption::Unknown(HMAC_OPTION)).map(|tags| tags.iter().collect()).unwrap_or_default();
    let tag = match tags.as_slice() {
        [] if open => return Ok(()),
        [] => return Err("this beacon needs a swarm-key tag (option 65001)"),
        [tag] => tag,
        _ => return Err("more than one swarm-key tag (option 65001)"),
    };
    if tag.len() != TAG_LEN {
        return Err("the swarm-key tag (option 65001) must be 8 bytes");
    }
    swarm_mac(&auth.key, packet).verify_truncated_left(tag).map_err(|_| "the swarm-key tag (option 65001) is not valid for this request")
}

/// Encode a request as a client sends it.
pub fn encode_request(message: &RequestMessage) -> Vec<u8> {
    let mut packet = Packet::new();
    let kind = match message.kind {
        Kind::Confirmable => MessageType::Confirmable,
        Kind::NonConfirmable => MessageType::NonConfirmable,
    };
    let (method, path, query, if_match, body): (_, &[&str], _, _, _) = match &message.request {
        Request::Discover { resource_type } => {
            (RequestType::Get, &[".well-known", "core"], resource_type.as_ref().map(|rt| format!("rt={rt}")), None, None)
        }
        Request::Read => (RequestType::Get, &["b"], None, None, None),
        Request::WritePheromones { pheromones, expected_version } => {
            let body = Body {
                foraging: Some(pheromones.foraging),
                ferrying: Some(pheromones.ferrying),
                wandering: Some(pheromones.wandering),
                ..Body::default()
            };
            (RequestType::Put, &["b", "ph"], None, Some(*expected_version), Some(body))
        }
        Request::Touch => (RequestType::Post, &["b", "touch"], None, None, None),
        Request::Offer { pheromones } => {
            let body = Body { foraging: Some(pheromones.foraging), ferrying: Some(pheromones.ferrying), ..Body::default() };
            (RequestType::Post, &["b", "offer"], None, None, Some(body))
        }
        Request::Lock { holder, lease } => {
            let body = Body { holder: Some(holder.0), lease: Some(*lease), ..Body::default() };
            (RequestType::Post, &["b", "lock"], None, None, Some(body))
        }
        Request::Unlock { fence } => {
            (RequestType::Delete, &["b", "lock"], None, None, Some(Body { fence: Some(*fence), ..Body::default() }))
        }
        Request::SetStatus { status, fence, expected_version } => {
            let body = Body { status: Some(status_code(*status)), fence: *fence, ..Body::default() };
            (RequestType::Put, &["b", "status"], None, *expected_version, Some(body))
        }
    };
    header(&mut packet, kind, MessageClass::Request(method), message.message_id, &message.token);
    if let Some(version) = if_match {
        packet.add_option(CoapOption::IfMatch, etag(version));
    }
    for segment in path {
        packet.add_option(CoapOption::UriPath, segment.as_bytes().to_vec());
    }
    if let Some(body) = body {
        packet.set_content_format(ContentFormat::ApplicationCBOR);
        packet.payload = cbor(&body);
    }
    if let Some(query) = query {
        packet.add_option(CoapOption::UriQuery, query.into_bytes());
    }
    packet.to_bytes().expect("a request is far below the size limit")
}

/// Decode a datagram into a request, or say how to refuse it. With `auth`, the tag is
/// checked before anything else of the request (section 9.3).
pub fn decode_request(bytes: &[u8], auth: Option<&Auth>) -> Result<RequestMessage, DecodeError> {
    let packet = Packet::from_bytes(bytes).map_err(|_| DecodeError::Ignore)?;
    if packet.header.get_version() != 1 {
        return Err(DecodeError::Ignore);
    }
    let message_id = packet.header.message_id;
    let kind = match packet.header.get_type() {
        MessageType::Confirmable => Kind::Confirmable,
        MessageType::NonConfirmable => Kind::NonConfirmable,
        MessageType::Acknowledgement | MessageType::Reset => return Err(DecodeError::Ignore),
    };
    let not_processed = || match kind {
        Kind::Confirmable => DecodeError::Reset(message_id),
        Kind::NonConfirmable => DecodeError::Ignore,
    };
    let code = u8::from(packet.header.code);
    let reply_to = ReplyTo { kind, message_id, token: packet.get_token().to_vec() };
    let reject = |code, diagnostic| DecodeError::Reject { reply_to: reply_to.clone(), code, diagnostic };
    let method = match packet.header.code {
        MessageClass::Request(method) => Some(method),
        // An empty CON is a ping; a stray response cannot be processed: both get a Reset.
        _ if code >> 5 != 0 || code == 0 => return Err(not_processed()),
        // An unknown method code: 4.05 below, once it has passed the tag check (it is no GET).
        _ => None,
    };
    if let Some(auth) = auth {
        let open = auth.open_reads && method == Some(RequestType::Get);
        authenticate(&packet, auth, open).map_err(|diagnostic| reject(ResponseType::Unauthorized, diagnostic))?;
    }
    let method = method.ok_or_else(|| reject(ResponseType::MethodNotAllowed, "unknown method"))?;
    let known = |number: u16| KNOWN_CRITICAL.contains(&number) || (number == HMAC_OPTION && auth.is_some());
    if packet.options().any(|(&number, _)| number % 2 == 1 && !known(number)) {
        return Err(reject(ResponseType::BadOption, "unrecognized critical option"));
    }
    let path: Vec<&[u8]> = packet
        .get_option(CoapOption::UriPath)
        .map(|values| values.iter().map(Vec::as_slice).collect())
        .unwrap_or_default();
    let if_match = match packet.get_option(CoapOption::IfMatch) {
        None => None,
        Some(values) => match values.iter().collect::<Vec<_>>().as_slice() {
            [value] if value.len() == 8 => Some(u64::from_be_bytes(value.as_slice().try_into().expect("8 bytes"))),
            _ => return Err(reject(ResponseType::BadRequest, "If-Match must be one 8-byte ETag")),
        },
    };
    let body = || -> Result<Body, DecodeError> {
        if let Some(values) = packet.get_option(CoapOption::ContentFormat) {
            if values.len() != 1 || content_format(&packet) != Some(ContentFormat::ApplicationCBOR) {
                return Err(reject(ResponseType::UnsupportedContentFormat, "payload must be application/cbor (60)"));
            }
        }
        let mut decoder = minicbor::Decoder::new(&packet.payload);
        let body: Body = decoder.decode().map_err(|_| reject(ResponseType::BadRequest, "payload is not the expected CBOR map"))?;
        if decoder.position() != packet.payload.len() {
            return Err(reject(ResponseType::BadRequest, "bytes after the CBOR map"));
        }
        Ok(body)
    };
    let missing = |what| reject(ResponseType::BadRequest, what);
    let request = match (path.as_slice(), method) {
        ([b".well-known", b"core"], RequestType::Get) => {
            let query = packet.get_option(CoapOption::UriQuery).and_then(|values| values.front());
            let resource_type = match query.map(|value| value.strip_prefix(b"rt=")) {
                None => None,
                Some(Some(rt)) => Some(String::from_utf8(rt.to_vec()).map_err(|_| missing("query is not UTF-8"))?),
                Some(None) => return Err(missing("only the rt= query is supported")),
            };
            Request::Discover { resource_type }
        }
        ([b"b"], RequestType::Get) => Request::Read,
        ([b"b", b"ph"], RequestType::Put) => {
            let expected_version = if_match.ok_or_else(|| missing("If-Match with the version read is required"))?;
            let body = body()?;
            let (Some(foraging), Some(ferrying), Some(wandering)) = (body.foraging, body.ferrying, body.wandering) else {
                return Err(missing("pheromones 3, 4 and 5 are required"));
            };
            Request::WritePheromones { pheromones: Pheromones { foraging, ferrying, wandering }, expected_version }
        }
        ([b"b", b"touch"], RequestType::Post) => Request::Touch,
        ([b"b", b"offer"], RequestType::Post) => {
            let body = body()?;
            let (Some(foraging), Some(ferrying), None) = (body.foraging, body.ferrying, body.wandering) else {
                return Err(missing("pheromones 3 and 4 are required, and 5 is not exchanged"));
            };
            if !(foraging >= 0.0 && ferrying >= 0.0 && foraging.is_finite() && ferrying.is_finite()) {
                return Err(missing("pheromones 3 and 4 must be finite and at least 0"));
            }
            Request::Offer { pheromones: Pheromones { foraging, ferrying, wandering: 0.0 } }
        }
        ([b"b", b"lock"], RequestType::Post) => {
            let body = body()?;
            let (Some(holder), Some(lease)) = (body.holder, body.lease) else {
                return Err(missing("holder 7 and lease 8 are required"));
            };
            Request::Lock { holder: RobotId(holder), lease }
        }
        ([b"b", b"lock"], RequestType::Delete) => {
            let fence = body()?.fence.ok_or_else(|| missing("fence 11 is required"))?;
            Request::Unlock { fence }
        }
        ([b"b", b"status"], RequestType::Put) => {
            let body = body()?;
            let status = match body.status {
                Some(0) => Status::Inactive,
                Some(1) => Status::Deployed,
                _ => return Err(missing("status 2 must be 0 (inactive) or 1 (deployed)")),
            };
            Request::SetStatus { status, fence: body.fence, expected_version: if_match }
        }
        ([b".well-known", b"core"] | [b"b"] | [b"b", b"ph" | b"touch" | b"lock" | b"status" | b"offer"], _) => {
            return Err(reject(ResponseType::MethodNotAllowed, "method not allowed on this resource"));
        }
        _ => return Err(reject(ResponseType::NotFound, "no such resource")),
    };
    Ok(RequestMessage { kind, message_id, token: reply_to.token.clone(), request })
}

/// Encode a response. A CON request is answered in a piggybacked ACK with its message id;
/// a NON request with a NON response carrying `own_message_id`.
pub fn encode_response(reply_to: &ReplyTo, own_message_id: u16, response: &Response) -> Vec<u8> {
    let mut packet = Packet::new();
    let (kind, message_id) = match reply_to.kind {
        Kind::Confirmable => (MessageType::Acknowledgement, reply_to.message_id),
        Kind::NonConfirmable => (MessageType::NonConfirmable, own_message_id),
    };
    let (code, tag, format, payload) = match response {
        Response::Links(links) => (ResponseType::Content, None, Some(ContentFormat::ApplicationLinkFormat), links.as_bytes().to_vec()),
        Response::State(view) => {
            let body = Body {
                id: Some(view.id),
                kind: Some(kind_code(view.kind)),
                status: Some(status_code(view.status)),
                foraging: Some(view.pheromones.foraging),
                ferrying: Some(view.pheromones.ferrying),
                wandering: Some(view.pheromones.wandering),
                version: Some(view.version),
                holder: view.holder.map(|holder| holder.0),
                lease: view.holder.map(|_| view.lease_left),
                since_last_use: Some(view.since_last_use),
                disused: Some(view.disused),
                fence: None,
                tick_ms: Some(view.tick_ms),
            };
            (ResponseType::Content, Some(view.version), Some(ContentFormat::ApplicationCBOR), cbor(&body))
        }
        Response::Changed { version } => (ResponseType::Changed, Some(*version), None, Vec::new()),
        Response::Valid { version } => (ResponseType::Valid, Some(*version), None, Vec::new()),
        Response::Granted { new, fence, lease, version } => {
            let code = if *new { ResponseType::Created } else { ResponseType::Changed };
            let body = Body { fence: Some(*fence), lease: Some(*lease), ..Body::default() };
            (code, Some(*version), Some(ContentFormat::ApplicationCBOR), cbor(&body))
        }
        Response::Released => (ResponseType::Deleted, None, None, Vec::new()),
        Response::Held { holder, lease_left } => {
            let body = Body { holder: holder.map(|holder| holder.0), lease: Some(*lease_left), ..Body::default() };
            (ResponseType::Conflict, None, Some(ContentFormat::ApplicationCBOR), cbor(&body))
        }
        Response::PreconditionFailed { version } => (ResponseType::PreconditionFailed, Some(*version), None, Vec::new()),
        Response::Error { code, diagnostic } => (*code, None, None, diagnostic.as_bytes().to_vec()),
    };
    header(&mut packet, kind, MessageClass::Response(code), message_id, &reply_to.token);
    if let Some(version) = tag {
        packet.add_option(CoapOption::ETag, etag(version));
    }
    if let Some(format) = format {
        packet.set_content_format(format);
    }
    packet.payload = payload;
    packet.to_bytes().expect("a response is far below the size limit")
}

/// A response with its message-layer fields, as a client receives it.
#[derive(Clone, Debug, PartialEq)]
pub struct ResponseMessage {
    /// True for a piggybacked ACK, false for a NON response.
    pub piggybacked: bool,
    /// The ACK's (request's) or the NON response's message id.
    pub message_id: u16,
    /// The request's token.
    pub token: Vec<u8>,
    /// The response itself.
    pub response: Response,
}

/// Why bytes did not decode into a response.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ResponseError {
    /// Not a CoAP ACK or NON response.
    NotAResponse,
    /// A response code or payload this protocol does not define.
    Malformed,
}

/// Decode a beacon's answer (the robot side of [`encode_response`]).
pub fn decode_response(bytes: &[u8]) -> Result<ResponseMessage, ResponseError> {
    use ResponseError::{Malformed, NotAResponse};
    let packet = Packet::from_bytes(bytes).map_err(|_| NotAResponse)?;
    let piggybacked = match packet.header.get_type() {
        _ if packet.header.get_version() != 1 => return Err(NotAResponse),
        MessageType::Acknowledgement => true,
        MessageType::NonConfirmable => false,
        MessageType::Confirmable | MessageType::Reset => return Err(NotAResponse),
    };
    let MessageClass::Response(code) = packet.header.code else { return Err(NotAResponse) };
    let tag = match packet.get_first_option(CoapOption::ETag) {
        None => None,
        Some(value) => Some(u64::from_be_bytes(value.as_slice().try_into().map_err(|_| Malformed)?)),
    };
    let format = content_format(&packet);
    let body = || -> Result<Body, ResponseError> {
        if format != Some(ContentFormat::ApplicationCBOR) {
            return Err(Malformed);
        }
        let mut decoder = minicbor::Decoder::new(&packet.payload);
        let body: Body = decoder.decode().map_err(|_| Malformed)?;
        if decoder.position() != packet.payload.len() {
            return Err(Malformed);
        }
        Ok(body)
    };
    let response = match code {
        ResponseType::Content if format == Some(ContentFormat::ApplicationLinkFormat) => {
            Response::Links(String::from_utf8(packet.payload.clone()).map_err(|_| Malformed)?)
        }
        ResponseType::Content => {
            let body = body()?;
            let kind = match body.kind {
                Some(0) => BeaconKind::Nest,
                Some(1) => BeaconKind::Food,
                Some(2) => BeaconKind::Regular,
                _ => return Err(Malformed),
            };
            let status = match body.status {
                Some(0) => Status::Inactive,
                Some(1) => Status::Deployed,
                _ => return Err(Malformed),
            };
            let view = StateView {
                id: body.id.ok_or(Malformed)?,
                kind,
                status,
                pheromones: Pheromones {
                    foraging: body.foraging.ok_or(Malformed)?,
                    ferrying: body.ferrying.ok_or(Malformed)?,
                    wandering: body.wandering.ok_or(Malformed)?,
                },
                version: body.version.ok_or(Malformed)?,
                holder: body.holder.map(RobotId),
                lease_left: body.lease.unwrap_or(0),
                since_last_use: body.since_last_use.ok_or(Malformed)?,
                disused: body.disused.ok_or(Malformed)?,
                tick_ms: body.tick_ms.ok_or(Malformed)?,
            };
            Response::State(view)
        }
        ResponseType::Created | ResponseType::Changed if !packet.payload.is_empty() => {
            let body = body()?;
            Response::Granted {
                new: code == ResponseType::Created,
                fence: body.fence.ok_or(Malformed)?,
                lease: body.lease.ok_or(Malformed)?,
                version: tag.ok_or(Malformed)?,
            }
        }
        ResponseType::Changed => Response::Changed { version: tag.ok_or(Malformed)? },
        ResponseType::Valid => Response::Valid { version: tag.ok_or(Malformed)? },
        ResponseType::Deleted => Response::Released,
        ResponseType::Conflict => {
            let body = body()?;
            Response::Held { holder: body.holder.map(RobotId), lease_left: body.lease.ok_or(Malformed)? }
        }
        ResponseType::PreconditionFailed => Response::PreconditionFailed { version: tag.ok_or(Malformed)? },
        code if code.is_error() => {
            Response::Error { code, diagnostic: String::from_utf8_lossy(&packet.payload).into_owned() }
        }
        _ => return Err(Malformed),
    };
    Ok(ResponseMessage { piggybacked, message_id: packet.header.message_id, token: packet.get_token().to_vec(), response })
}

/// An empty Reset for `message_id` (RFC 7252 section 4.2).
pub fn encode_reset(message_id: u16) -> Vec<u8> {
    let mut packet = Packet::new();
    header(&mut packet, MessageType::Reset, MessageClass::Empty, message_id, &[]);
    packet.to_bytes().expect("an empty message always encodes")
}

#[cfg(test)]
mod tests {
    use super::*;

    fn every_request() -> Vec<Request> {
        vec![
            Request::Discover { resource_type: None },
            Request::Discover { resource_type: Some(RESOURCE_TYPE.into()) },
            Request::Read,
            Request::WritePheromones {
                pheromones: Pheromones { foraging: 0.25, ferrying: 1e-300, wandering: -3.0 },
                expected_version: u64::MAX,
            },
            Request::Touch,
            Request::Lock { holder: RobotId(7), lease: 40 },
            Request::Unlock { fence: 12 },
            Request::SetStatus { status: Status::Deployed, fence: None, expected_version: None },
            Request::SetStatus { status: Status::Inactive, fence: Some(3), expected_version: Some(9) },
        ]
    }

    #[test]
    fn an_offer_carries_foraging_and_ferrying_only_and_nothing_negative() {
        let offer = Request::Offer { pheromones: Pheromones { foraging: 0.5, ferrying: 0.25, wandering: 0.0 } };
        let bytes = encode_request(&RequestMessage { kind: Kind::Confirmable, message_id: 9, token: vec![1], request: offer.clone() });
        assert_eq!(decode_request(&bytes, None).unwrap().request, offer);
        let mut packet = Packet::from_bytes(&bytes).unwrap();
        for bad in [Body { wandering: Some(-1.0), ..Body::default() }, Body { foraging: Some(-0.5), ferrying: Some(0.0), ..Body::default() }] {
            packet.payload = cbor(&Body { foraging: bad.foraging.or(Some(0.5)), ferrying: bad.ferrying.or(Some(0.25)), ..bad });
            let refused = decode_request(&packet.to_bytes().unwrap(), None);
            assert!(matches!(refused, Err(DecodeError::Reject { code: ResponseType::BadRequest, .. })), "{refused:?}");
        }
    }

    #[test]
    fn every_request_type_round_trips_through_bytes() {
        for (i, request) in every_request().into_iter().enumerate() {
            for kind in [Kind::Confirmable, Kind::NonConfirmable] {
                let message = RequestMessage { kind, message_id: 0xBEE0 + i as u16, token: vec![1, 2, i as u8], request: request.clone() };
                let bytes = encode_request(&message);
                assert_eq!(decode_request(&bytes, None), Ok(message), "request {i} did not survive encode/decode");
            }
        }
    }

    fn from_hex(text: &str) -> Vec<u8> {
        text.split_whitespace().map(|byte| u8::from_str_radix(byte, 16).unwrap()).collect()
    }

    #[test]
    fn the_examples_in_the_protocol_document_are_what_the_encoder_sends() {
        // docs/protocol.md section 8, byte for byte.
        let pheromones = Pheromones { foraging: 0.5, ferrying: 0.25, wandering: -2.0 };
        let examples = [
            (Request::Read, "41 01 12 34 7a b1 62"),
            (
                Request::WritePheromones { pheromones, expected_version: 3 },
                "41 03 12 34 7a 18 00 00 00 00 00 00 00 03 a1 62 02 70 68 11 3c ff \
                 a3 03 fb 3f e0 00 00 00 00 00 00 04 fb 3f d0 00 00 00 00 00 00 05 fb c0 00 00 00 00 00 00 00",
            ),
            (Request::Lock { holder: RobotId(7), lease: 60 }, "41 02 12 34 7a b1 62 04 6c 6f 63 6b 11 3c ff a2 07 07 08 18 3c"),
            (Request::Unlock { fence: 5 }, "41 04 12 34 7a b1 62 04 6c 6f 63 6b 11 3c ff a1 0b 05"),
            (
                Request::SetStatus { status: Status::Inactive, fence: Some(5), expected_version: None },
                "41 03 12 34 7a b1 62 06 73 74 61 74 75 73 11 3c ff a2 02 00 0b 05",
            ),
            (Request::Touch, "41 02 12 34 7a b1 62 05 74 6f 75 63 68"),
        ];
        for (request, hex) in examples {
            let message = RequestMessage { kind: Kind::Confirmable, message_id: 0x1234, token: vec![0x7a], request };
            let expected = from_hex(hex);
            assert_eq!(encode_request(&message), expected, "{:?} differs from the document", message.request);
            assert_eq!(decode_request(&expected, None), Ok(message), "the document's bytes must decode");
        }
    }

    #[test]
    fn the_signed_lock_in_the_protocol_document_is_what_sign_makes() {
        // docs/protocol.md section 9.6: the MAC input and the signed request, byte for byte.
        let key: [u8; KEY_LEN] = core::array::from_fn(|i| i as u8);
        let message = RequestMessage {
            kind: Kind::Confirmable,
            message_id: 0x1234,
            token: vec![0x7a],
            request: Request::Lock { holder: RobotId(7), lease: 60 },
        };
        let unsigned = encode_request(&message);
        let input = "41 02 12 34 7a 00 06 00 0b 00 01 62 00 0b 00 04 6c 6f 63 6b 00 0c 00 01 3c a2 07 07 08 18 3c";
        assert_eq!(mac_input(&Packet::from_bytes(&unsigned).unwrap()), from_hex(input));
        let signed = from_hex("41 02 12 34 7a b1 62 04 6c 6f 63 6b 11 3c e8 fc d0 b7 4a 15 0d 67 57 c3 fa ff a2 07 07 08 18 3c");
        assert_eq!(sign(&unsigned, &key), Some(signed.clone()));
        assert_eq!(decode_request(&signed, Some(&Auth::new(key))), Ok(message));
        assert_eq!(sign(&signed, &key), Some(signed.clone()), "signing again replaces the tag");
        assert_eq!(mac_input(&Packet::from_bytes(&signed).unwrap()), from_hex(input), "the tag is not in its own input");
        assert_eq!(sign(b"hello", &key), None, "not CoAP");
    }

    #[test]
    fn the_tag_covers_options_the_beacon_ignores_and_repeated_options_in_order() {
        let auth = Auth::new([1; KEY_LEN]);
        let with = |options: &[(u16, &[u8])]| {
            let mut packet = Packet::from_bytes(&raw(RequestType::Post, &["b", "touch"], &[])).unwrap();
            for &(number, value) in options {
                packet.add_option(CoapOption::from(number), value.to_vec());
            }
            packet.to_bytes().unwrap()
        };
        let elective = with(&[(65002, b"x")]);
        let mut packet = Packet::from_bytes(&sign(&elective, &auth.key).unwrap()).unwrap();
        assert!(decode_request(&packet.to_bytes().unwrap(), Some(&auth)).is_ok());
        packet.set_option(CoapOption::from(65002), [b"y".to_vec()].into());
        assert_eq!(rejected_with(&packet.to_bytes().unwrap(), &auth), ResponseType::Unauthorized, "an ignored option is still covered");
        // Uri-Path b/touch and touch/b are different requests: repeats keep their order.
        let swapped = Packet::from_bytes(&raw(RequestType::Post, &["touch", "b"], &[])).unwrap();
        let mut packet = Packet::from_bytes(&sign(&raw(RequestType::Post, &["b", "touch"], &[]), &auth.key).unwrap()).unwrap();
        packet.set_option(CoapOption::UriPath, swapped.get_option(CoapOption::UriPath).unwrap().clone());
        assert_eq!(rejected_with(&packet.to_bytes().unwrap(), &auth), ResponseType::Unauthorized);
    }

    fn rejected_with(bytes: &[u8], auth: &Auth) -> ResponseType {
        match decode_request(bytes, Some(auth)) {
            Err(DecodeError::Reject { code, .. }) => code,
            other => panic!("expected a rejection, got {other:?}"),
        }
    }

    fn reply_to() -> ReplyTo {
        ReplyTo { kind: Kind::Confirmable, message_id: 5, token: vec![9] }
    }

    fn raw(method: RequestType, path: &[&str], payload: &[u8]) -> Vec<u8> {
        let mut packet = Packet::new();
        header(&mut packet, MessageType::Confirmable, MessageClass::Request(method), 5, &[9]);
        for segment in path {
            packet.add_option(CoapOption::UriPath, segment.as_bytes().to_vec());
        }
        packet.payload = payload.to_vec();
        packet.to_bytes().unwrap()
    }

    fn rejected(bytes: &[u8]) -> ResponseType {
        match decode_request(bytes, None) {
            Err(DecodeError::Reject { code, reply_to: to, .. }) => {
                assert_eq!(to, reply_to(), "the error must go back to the request's exchange");
                code
            }
            other => panic!("expected a rejection, got {other:?}"),
        }
    }

    #[test]
    fn bad_requests_get_the_protocol_error_codes() {
        assert_eq!(rejected(&raw(RequestType::Get, &["nope"], &[])), ResponseType::NotFound);
        assert_eq!(rejected(&raw(RequestType::Delete, &["b"], &[])), ResponseType::MethodNotAllowed);
        assert_eq!(rejected(&raw(RequestType::Put, &["b", "ph"], &[0xa0])), ResponseType::BadRequest, "no If-Match");
        assert_eq!(rejected(&raw(RequestType::Post, &["b", "lock"], &[0xff, 0x00])), ResponseType::BadRequest, "not CBOR");
        assert_eq!(rejected(&raw(RequestType::Post, &["b", "lock"], &[0xa1, 0x07, 0x01])), ResponseType::BadRequest, "no lease");
        let mut packet = Packet::from_bytes(&raw(RequestType::Get, &["b"], &[])).unwrap();
        packet.add_option(CoapOption::Unknown(HMAC_OPTION), vec![0; 8]);
        assert_eq!(rejected(&packet.to_bytes().unwrap()), ResponseType::BadOption, "without a key, the tag is an unknown critical option");
        let mut packet = Packet::from_bytes(&raw(RequestType::Post, &["b", "lock"], &[0xa0])).unwrap();
        packet.set_content_format(ContentFormat::ApplicationJSON);
        assert_eq!(rejected(&packet.to_bytes().unwrap()), ResponseType::UnsupportedContentFormat);
    }

    #[test]
    fn a_firmware_may_send_floats_of_any_width_and_unknown_keys() {
        // {3: 1.5 as f16, 4: 0.5 as f32, 5: -1.0 as f64, 99: "x"}
        let mut payload = vec![0xa4, 0x03, 0xf9, 0x3e, 0x00, 0x04, 0xfa, 0x3f, 0x00, 0x00, 0x00, 0x05, 0xfb];
        payload.extend((-1.0f64).to_be_bytes());
        payload.extend([0x18, 99, 0x61, b'x']);
        let mut packet = Packet::from_bytes(&raw(RequestType::Put, &["b", "ph"], &payload)).unwrap();
        packet.add_option(CoapOption::IfMatch, etag(4));
        let decoded = decode_request(&packet.to_bytes().unwrap(), None).expect("a valid write");
        let expected = Pheromones { foraging: 1.5, ferrying: 0.5, wandering: -1.0 };
        assert_eq!(decoded.request, Request::WritePheromones { pheromones: expected, expected_version: 4 });
    }

    #[test]
    fn pings_get_a_reset_and_responses_are_ignored() {
        let mut packet = Packet::new();
        header(&mut packet, MessageType::Confirmable, MessageClass::Empty, 77, &[]);
        assert_eq!(decode_request(&packet.to_bytes().unwrap(), None), Err(DecodeError::Reset(77)));
        let ack = encode_response(&reply_to(), 0, &Response::Released);
        assert_eq!(decode_request(&ack, None), Err(DecodeError::Ignore));
        assert_eq!(decode_request(&[0x40], None), Err(DecodeError::Ignore), "a truncated header is garbage");
    }

    #[test]
    fn every_response_type_round_trips_through_bytes() {
        let view = StateView {
            id: 9,
            kind: BeaconKind::Food,
            status: Status::Inactive,
            pheromones: Pheromones { foraging: 0.1, ferrying: -0.0, wandering: -7.5 },
            version: 1 << 40,
            holder: Some(RobotId(3)),
            lease_left: 17,
            since_last_use: 300,
            disused: true,
            tick_ms: 1125,
        };
        let responses = [
            Response::Links(LINKS.into()),
            Response::State(view),
            Response::State(StateView { holder: None, lease_left: 0, ..view }),
            Response::Changed { version: 4 },
            Response::Granted { new: true, fence: 8, lease: 60, version: 5 },
            Response::Granted { new: false, fence: 8, lease: 60, version: 5 },
            Response::Released,
            Response::Held { holder: Some(RobotId(2)), lease_left: 3 },
            Response::PreconditionFailed { version: 6 },
            Response::Error { code: ResponseType::BadOption, diagnostic: "unrecognized critical option".into() },
        ];
        for response in responses {
            for (kind, piggybacked) in [(Kind::Confirmable, true), (Kind::NonConfirmable, false)] {
                let to = ReplyTo { kind, message_id: 5, token: vec![9] };
                let bytes = encode_response(&to, 77, &response);
                let message_id = if piggybacked { 5 } else { 77 };
                let expected = ResponseMessage { piggybacked, message_id, token: vec![9], response: response.clone() };
                assert_eq!(decode_response(&bytes), Ok(expected), "{response:?} did not survive encode/decode");
            }
        }
    }

    #[test]
    fn a_con_request_is_answered_in_a_piggybacked_ack() {
        let bytes = encode_response(&reply_to(), 1234, &Response::Changed { version: 3 });
        let packet = Packet::from_bytes(&bytes).unwrap();
        assert_eq!(packet.header.get_type(), MessageType::Acknowledgement);
        assert_eq!(packet.header.message_id, 5, "an ACK carries the request's message id");
        assert_eq!(packet.get_token(), &[9]);
        assert_eq!(packet.get_first_option(CoapOption::ETag), Some(&etag(3)));
    }
}
