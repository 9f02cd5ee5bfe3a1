//! The robot side: [`MoteLink`], the controller's [`BeaconLink`] spoken as CoAP to motes.
//!
//! Every call is one confirmable exchange (RFC 7252 section 4.2), retransmitted with
//! backoff until answered or given up (`LinkError::NoReply`), and sent twice with the
//! paper's double send. The link keeps the fencing token and lease of each lock it holds:
//! it renews a lease at half ([`MoteLink::maintain`] too), and forgets a lock it may have
//! lost, so it never claims one. Datagrams go through a [`Transport`] that knows beacons
//! by id: [`crate::radio`], in front of motes in this process or of [`crate::wire::UdpWire`],
//! or on a real robot forage-robot's own UDP transport.

use std::future::Future;
use std::pin::pin;
use std::sync::{Arc, Mutex, MutexGuard};
use std::task::{Context, Poll, Waker};

use forage_core::beacon::{BeaconId, BeaconReading, LinkError, Pheromones, RobotId, Status, Tick};
use forage_core::BeaconLink;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::codec::{decode_response, encode_request, sign, Kind, Request, RequestMessage, Response, KEY_LEN};
use crate::timing::{ACK_RANDOM_FACTOR, ACK_TIMEOUT_MS, MAX_RETRANSMIT};

/// How datagrams reach beacon motes and come back.
pub trait Transport {
    /// Send `datagram` to `beacon`'s mote (a lost datagram is not an error).
    fn send(&mut self, beacon: BeaconId, datagram: &[u8]);
    /// The next datagram from a mote, waiting until the transport's clock reads `until_ms`
    /// at most.
    fn receive(&mut self, until_ms: u64) -> Option<(BeaconId, Vec<u8>)>;
    /// The transport's clock in milliseconds (retransmission timeouts).
    fn now_ms(&self) -> u64;
    /// The beacon clock as the robot reads it, in ticks (leases).
    fn beacon_now(&self) -> Tick;
}

/// The client's settings.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ClientConfig {
    /// First retransmission timeout in ms; the actual one is random up to 1.5 times it.
    pub ack_timeout_ms: u32,
    /// Retransmissions before giving up.
    pub max_retransmit: u32,
    /// The paper's double send: every transmission goes out twice.
    pub double_send: bool,
    /// Lease asked for with every lock, in ticks (the beacon may shorten it).
    pub lease: Tick,
    /// Ticks a lease is taken to end early, for clock drift between robot and beacon.
    pub lease_margin: Tick,
    /// The swarm key, when the beacons check tags.
    pub key: Option<[u8; KEY_LEN]>,
}

impl Default for ClientConfig {
    /// RFC 7252's transmission parameters, no double send, leases of 270 ticks.
    fn default() -> Self {
        ClientConfig {
            ack_timeout_ms: ACK_TIMEOUT_MS,
            max_retransmit: MAX_RETRANSMIT,
            double_send: false,
            lease: 270,
            lease_margin: 1,
            key: None,
        }
    }
}

/// What a link has done so far.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize)]
pub struct LinkStats {
    /// Requests made (one per exchange).
    pub exchanges: u64,
    /// Datagrams sent, double sends and retransmissions included.
    pub datagrams: u64,
    /// Exchanges that ended without an answer.
    pub no_replies: u64,
    /// Leases renewed by the holder.
    pub renewals: u64,
    /// Locks forgotten because the lease ran out or a renewal was refused.
    pub leases_lost: u64,
}

impl std::iter::Sum for LinkStats {
    fn sum<I: Iterator<Item = LinkStats>>(links: I) -> LinkStats {
        links.fold(LinkStats::default(), |total, link| LinkStats {
            exchanges: total.exchanges + link.exchanges,
            datagrams: total.datagrams + link.datagrams,
            no_replies: total.no_replies + link.no_replies,
            renewals: total.renewals + link.renewals,
            leases_lost: total.leases_lost + link.leases_lost,
        })
    }
}

/// A lock this robot holds, as far as it knows.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct HeldLock {
    /// The beacon.
    pub beacon: BeaconId,
    /// The token of the acquisition.
    pub fence: u64,
    /// The beacon tick before which the lease surely runs (the robot's estimate, early
    /// rather than late: it counts from the first transmission of the request).
    pub expires_at: Tick,
    /// The lease granted, in ticks.
    pub lease: Tick,
}

struct Endpoint<T> {
    robot: RobotId,
    transport: T,
    config: ClientConfig,
    rng: ChaCha8Rng,
    next_message_id: u16,
    next_token: u32,
    held: Vec<HeldLock>,
    stats: LinkStats,
}

/// One robot's beacon link over CoAP. Clones share the link: a robot's radio loop can
/// hold one to call [`MoteLink::maintain`] while the controller holds another.
pub struct MoteLink<T> {
    endpoint: Arc<Mutex<Endpoint<T>>>,
}

impl<T> Clone for MoteLink<T> {
    fn clone(&self) -> Self {
        MoteLink { endpoint: Arc::clone(&self.endpoint) }
    }
}

impl<T: Transport> MoteLink<T> {
    /// The link of robot `robot` over `transport`; `seed` draws the first message id and
    /// token (RFC 7252 section 4.4: start at random) and the timeout jitter.
    pub fn new(robot: RobotId, transport: T, config: ClientConfig, seed: u64) -> Self {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let endpoint = Endpoint {
            robot,
            next_message_id: rng.random(),
            next_token: rng.random(),
            rng,
            transport,
            config,
            held: Vec::new(),
            stats: LinkStats::default(),
        };
        MoteLink { endpoint: Arc::new(Mutex::new(endpoint)) }
    }

    /// Renew leases that are half gone and forget those that ran out. Call it regularly
    /// while the robot carries beacons (every link call does it too).
    pub fn maintain(&self) {
        self.open().renew_leases(None);
    }

    /// The locks this robot holds, as far as it knows.
    pub fn held(&self) -> Vec<HeldLock> {
        self.open().held.clone()
    }

    /// Mote-to-mote exchange (D56): give `beacon` a neighbour's discounted pheromones,
    /// as a mote's radio does (`POST /b/offer`); whether its own changed.
    pub fn offer(&self, beacon: BeaconId, offer: Pheromones) -> Result<bool, LinkError> {
        self.call(None, |endpoint| match endpoint.exchange(beacon, Request::Offer { pheromones: offer }) {
            Some(Response::Changed { .. }) => Ok(true),
            Some(Response::Valid { .. }) => Ok(false),
            other => Err(link_error(other)),
        })
    }

    /// What the link has done so far.
    pub fn stats(&self) -> LinkStats {
        self.open().stats
    }

    fn open(&self) -> MutexGuard<'_, Endpoint<T>> {
        // One robot's link is used from one thread at a time; a poisoned lock means a
        // panic there, which is reported there.
        self.endpoint.lock().expect("beacon link poisoned by an earlier panic")
    }

    /// One call of the controller: renew what is due but `except`, then `operation`.
    fn call<R>(&self, except: Option<BeaconId>, operation: impl FnOnce(&mut Endpoint<T>) -> R) -> R {
        let mut endpoint = self.open();
        endpoint.renew_leases(except);
        operation(&mut endpoint)
    }
}

impl<T: Transport> Endpoint<T> {
    /// One exchange: the answer to `request`, or None when none came back in time.
    fn exchange(&mut self, beacon: BeaconId, request: Request) -> Option<Response> {
        let message_id = self.next_message_id;
        let token = self.next_token.to_be_bytes().to_vec();
        self.next_message_id = message_id.wrapping_add(1);
        self.next_token = self.next_token.wrapping_add(1);
        let mut datagram = encode_request(&RequestMessage { kind: Kind::Confirmable, message_id, token: token.clone(), request });
        if let Some(key) = &self.config.key {
            // Signed once: retransmissions repeat the same bytes.
            datagram = sign(&datagram, key).expect("a request of this protocol is far below the size limit");
        }
        self.stats.exchanges += 1;
        // RFC 7252 section 4.8: the first wait is random in [ACK_TIMEOUT, ACK_TIMEOUT x 1.5].
        let (numerator, denominator) = ACK_RANDOM_FACTOR;
        let base = u64::from(self.config.ack_timeout_ms.max(1));
        let mut wait = self.rng.random_range(base..=base * u64::from(numerator) / u64::from(denominator));
        for _ in 0..=self.config.max_retransmit {
            for _ in 0..if self.config.double_send { 2 } else { 1 } {
                self.transport.send(beacon, &datagram);
                self.stats.datagrams += 1;
            }
            let until = self.transport.now_ms() + wait;
            while let Some((from, bytes)) = self.transport.receive(until) {
                // Late answers to earlier exchanges and second copies are dropped here.
                match decode_response(&bytes) {
                    Ok(reply) if from == beacon && reply.piggybacked && reply.message_id == message_id && reply.token == token => {
                        return Some(reply.response);
                    }
                    _ => {}
                }
            }
            wait *= 2;
        }
        self.stats.no_replies += 1;
        None
    }

    fn read(&mut self, beacon: BeaconId) -> Result<BeaconReading, LinkError> {
        match self.exchange(beacon, Request::Read) {
            // An answer from a mote of another barcode is no answer from this beacon.
            Some(Response::State(view)) if view.id == beacon.0 => Ok(BeaconReading {
                pheromones: view.pheromones,
                status: view.status,
                lock: view.holder,
                disused: view.disused,
                version: view.version,
            }),
            other => Err(link_error(other)),
        }
    }

    fn changed(&mut self, beacon: BeaconId, request: Request) -> Result<(), LinkError> {
        match self.exchange(beacon, request) {
            Some(Response::Changed { .. }) => Ok(()),
            other => Err(link_error(other)),
        }
    }

    /// Acquire, or renew a lock held; a refusal means the lock is someone else's now.
    fn lock(&mut self, beacon: BeaconId) -> Result<bool, LinkError> {
        let sent_at = self.transport.beacon_now();
        let held_before = self.held.iter().any(|held| held.beacon == beacon);
        // Room for a renewal between the half and the margin, however short the lease.
        let lease = self.config.lease.max(2 * (self.config.lease_margin + 1));
        match self.exchange(beacon, Request::Lock { holder: self.robot, lease }) {
            Some(Response::Granted { new: true, fence, .. }) if held_before => {
                // The lease ran out at the beacon before this renewal arrived, and others
                // may have held it since: the lock was lost. Let the new one go too.
                self.forget(beacon);
                self.stats.leases_lost += 1;
                let _ = self.exchange(beacon, Request::Unlock { fence });
                Ok(false)
            }
            Some(Response::Granted { new, fence, lease, .. }) => {
                let expires_at = sent_at.saturating_add(lease).saturating_sub(self.config.lease_margin);
                self.forget(beacon);
                self.held.push(HeldLock { beacon, fence, expires_at, lease });
                self.stats.renewals += u64::from(!new);
                Ok(true)
            }
            Some(Response::Held { .. }) => {
                if held_before {
                    self.forget(beacon);
                    self.stats.leases_lost += 1;
                }
                Ok(false)
            }
            other => Err(link_error(other)),
        }
    }

    fn unlock(&mut self, beacon: BeaconId) -> Result<(), LinkError> {
        let Some(held) = self.held.iter().find(|held| held.beacon == beacon).copied() else {
            return Ok(()); // nothing of ours to release
        };
        // D50: forgotten whatever the answer; an unanswered release lapses with its lease.
        self.forget(beacon);
        match self.exchange(beacon, Request::Unlock { fence: held.fence }) {
            Some(Response::Released) => Ok(()),
            other => Err(link_error(other)),
        }
    }

    fn set_status(&mut self, beacon: BeaconId, status: Status) -> Result<(), LinkError> {
        let fence = self.held.iter().find(|held| held.beacon == beacon).map(|held| held.fence);
        self.changed(beacon, Request::SetStatus { status, fence, expected_version: None })
    }

    /// Forget the locks whose lease ran out and renew those half gone, but `except` (the
    /// beacon about to be locked, which renews it, or released, which needs no renewal).
    fn renew_leases(&mut self, except: Option<BeaconId>) {
        let now = self.transport.beacon_now();
        let before = self.held.len();
        self.held.retain(|held| now < held.expires_at);
        self.stats.leases_lost += (before - self.held.len()) as u64;
        let due: Vec<BeaconId> = self
            .held
            .iter()
            .filter(|held| Some(held.beacon) != except && held.expires_at - now <= held.lease / 2)
            .map(|held| held.beacon)
            .collect();
        for beacon in due {
            let _ = self.lock(beacon); // a lost lock is counted there
        }
    }

    fn forget(&mut self, beacon: BeaconId) {
        self.held.retain(|held| held.beacon != beacon);
    }
}

/// The result of a [`MoteLink`] call made outside a controller (a test, a campaign, a
/// tool): its transport blocks, so the call is done when it returns and its future is
/// ready at the first poll.
pub fn complete<F: Future>(call: F) -> F::Output {
    match pin!(call).poll(&mut Context::from_waker(Waker::noop())) {
        Poll::Ready(output) => output,
        Poll::Pending => unreachable!("a MoteLink call over a blocking transport never waits"),
    }
}

/// The controller's view of an answer that is not the one asked for. A refusal it has no
/// name for (4.00, 4.01, 4.04, ...) counts as no answer: the beacon did not do it.
fn link_error(response: Option<Response>) -> LinkError {
    match response {
        Some(Response::PreconditionFailed { .. }) => LinkError::Conflict,
        Some(Response::Held { .. }) => LinkError::Locked,
        _ => LinkError::NoReply,
    }
}

impl<T: Transport> BeaconLink for MoteLink<T> {
    async fn read(&mut self, beacon: BeaconId) -> Result<BeaconReading, LinkError> {
        self.call(None, |endpoint| endpoint.read(beacon))
    }
    async fn write_pheromones(
        &mut self,
        beacon: BeaconId,
        pheromones: Pheromones,
        expected_version: u64,
    ) -> Result<(), LinkError> {
        self.call(None, |endpoint| endpoint.changed(beacon, Request::WritePheromones { pheromones, expected_version }))
    }
    async fn touch(&mut self, beacon: BeaconId) -> Result<(), LinkError> {
        self.call(None, |endpoint| endpoint.changed(beacon, Request::Touch))
    }
    async fn lock(&mut self, beacon: BeaconId) -> Result<bool, LinkError> {
        self.call(Some(beacon), |endpoint| endpoint.lock(beacon))
    }
    async fn unlock(&mut self, beacon: BeaconId) -> Result<(), LinkError> {
        self.call(Some(beacon), |endpoint| endpoint.unlock(beacon))
    }
    async fn set_status(&mut self, beacon: BeaconId, status: Status) -> Result<(), LinkError> {
        self.call(None, |endpoint| endpoint.set_status(beacon, status))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::codec::Auth;
    use crate::radio::{BeaconClock, Faults, LocalMotes, Radio, RadioPort, SharedRadio, Wire};
    use crate::{Mote, MoteConfig};
    use forage_core::beacon::{BeaconConfig, BeaconKind, BeaconMemory};
    use forage_core::rng_stream;

    const TICK_MS: u32 = 100;

    /// Two beacons, guarded by `auth`.
    fn motes(auth: Option<Auth>) -> LocalMotes {
        let beacon = BeaconConfig { decay: 0.5, disuse_period: 100 };
        let motes = (0..2)
            .map(|id| {
                let mut config = MoteConfig::new(BeaconId(id), BeaconKind::Regular, beacon);
                config.tick_ms = TICK_MS;
                config.auth = auth;
                let pheromones = Pheromones { foraging: 1.0, ferrying: 2.0, wandering: -1.0 };
                Mote::new(config, BeaconMemory::new(Status::Deployed, pheromones, 0))
            })
            .collect();
        LocalMotes(motes)
    }

    /// `wire` behind a perfect radio, clocked in virtual time.
    fn radio_to<W: Wire>(wire: W, robots: u32) -> SharedRadio<W> {
        Radio::shared(wire, robots, Faults::NONE, BeaconClock::Virtual { tick_ms: TICK_MS }, rng_stream(1, 0))
    }

    /// Two beacons behind a perfect radio.
    fn radio(robots: u32) -> SharedRadio<LocalMotes> {
        radio_to(motes(None), robots)
    }

    fn link(radio: &SharedRadio<LocalMotes>, robot: u32, config: ClientConfig) -> MoteLink<RadioPort<LocalMotes>> {
        MoteLink::new(RobotId(robot), Radio::port(radio, robot), config, u64::from(robot))
    }

    /// Let `ms` of virtual time pass on the radio.
    fn wait(radio: &SharedRadio<LocalMotes>, ms: u64) {
        let mut port = Radio::port(radio, 99);
        let until = port.now_ms() + ms;
        assert!(port.receive(until).is_none());
    }

    #[test]
    fn a_read_is_the_beacons_state_and_writes_are_compare_and_set() {
        let radio = radio(1);
        let mut robot = link(&radio, 0, ClientConfig::default());
        let reading = complete(robot.read(BeaconId(1))).unwrap();
        assert_eq!((reading.status, reading.version, reading.lock), (Status::Deployed, 0, None));
        assert_eq!(reading.pheromones.ferrying, 2.0);
        let new = Pheromones { foraging: 3.0, ..reading.pheromones };
        assert_eq!(complete(robot.write_pheromones(BeaconId(1), new, 0)), Ok(()));
        assert_eq!(complete(robot.write_pheromones(BeaconId(1), new, 0)), Err(LinkError::Conflict), "stale version");
        assert_eq!(complete(robot.read(BeaconId(1))).unwrap().pheromones.foraging, 3.0);
        assert_eq!(complete(robot.read(BeaconId(0))).unwrap().version, 0, "beacon 0 untouched");
    }

    #[test]
    fn a_lock_is_held_with_its_fence_and_another_robot_is_refused() {
        let radio = radio(2);
        let (mut a, mut b) = (link(&radio, 0, ClientConfig::default()), link(&radio, 1, ClientConfig::default()));
        assert_eq!(complete(a.lock(BeaconId(0))), Ok(true));
        assert_eq!(complete(b.lock(BeaconId(0))), Ok(false));
        assert_eq!(complete(b.set_status(BeaconId(0), Status::Inactive)), Err(LinkError::Locked), "b has no token");
        assert_eq!(complete(a.set_status(BeaconId(0), Status::Inactive)), Ok(()), "a's token goes with its write");
        assert_eq!(a.held().iter().map(|held| (held.beacon, held.fence)).collect::<Vec<_>>(), [(BeaconId(0), 1)]);
        assert_eq!(complete(a.unlock(BeaconId(0))), Ok(()));
        assert!(a.held().is_empty());
        assert_eq!(complete(b.lock(BeaconId(0))), Ok(true));
        assert_eq!(b.held()[0].fence, 2);
    }

    #[test]
    fn a_lease_is_renewed_once_half_gone_and_kept_past_its_first_end() {
        let radio = radio(2);
        let config = ClientConfig { lease: 10, ..ClientConfig::default() };
        let (a, mut b) = (link(&radio, 0, config), link(&radio, 1, config));
        assert_eq!(complete(a.clone().lock(BeaconId(0))), Ok(true));
        for _ in 0..6 {
            wait(&radio, 3 * u64::from(TICK_MS)); // 18 ticks in all, past the first lease
            a.maintain();
        }
        assert!(a.stats().renewals >= 3, "{:?}", a.stats());
        assert_eq!(a.held()[0].fence, 1, "a renewal keeps the token");
        assert_eq!(complete(b.lock(BeaconId(0))), Ok(false), "the beacon still counts a as its holder");
    }

    #[test]
    fn a_lease_that_runs_out_unrenewed_is_forgotten_and_its_writes_carry_no_token() {
        let radio = radio(2);
        let config = ClientConfig { lease: 10, ..ClientConfig::default() };
        let (mut a, mut b) = (link(&radio, 0, config), link(&radio, 1, config));
        assert_eq!(complete(a.lock(BeaconId(0))), Ok(true));
        wait(&radio, 11 * u64::from(TICK_MS));
        assert_eq!(complete(b.lock(BeaconId(0))), Ok(true), "the lease ended at the beacon");
        a.maintain();
        assert!(a.held().is_empty(), "a gave up the lock it lost");
        assert_eq!(a.stats().leases_lost, 1);
        assert_eq!(complete(a.set_status(BeaconId(0), Status::Inactive)), Err(LinkError::Locked));
    }

    #[test]
    fn an_unanswered_request_is_retransmitted_with_backoff_then_given_up() {
        let radio = radio(1);
        let config = ClientConfig { double_send: true, ..ClientConfig::default() };
        let mut robot = link(&radio, 0, config);
        let started = Radio::port(&radio, 0).now_ms();
        assert_eq!(complete(robot.read(BeaconId(7))), Err(LinkError::NoReply), "no mote has barcode 7");
        let waited = Radio::port(&radio, 0).now_ms() - started;
        // 1 + 2 + 4 + 8 + 16 times a first timeout in [2 s, 3 s].
        assert!((62_000..=93_000).contains(&waited), "waited {waited} ms");
        assert_eq!(robot.stats().datagrams, 10, "five transmissions, each sent twice");
        assert_eq!(robot.stats().no_replies, 1);
    }

    /// Motes behind a wire that drops the next `drop` datagrams to them.
    struct Dropping {
        motes: LocalMotes,
        drop: usize,
    }

    impl Wire for Dropping {
        fn deliver(&mut self, now: Tick, robot: u32, beacon: BeaconId, datagram: &[u8]) -> Option<Vec<u8>> {
            if self.drop > 0 {
                self.drop -= 1;
                return None;
            }
            self.motes.deliver(now, robot, beacon, datagram)
        }
    }

    #[test]
    fn a_renewal_that_arrives_after_the_lease_ran_out_gives_the_lock_up() {
        let radio = radio_to(Dropping { motes: motes(None), drop: 0 }, 2);
        let config = ClientConfig { lease: 10, ..ClientConfig::default() };
        let a = MoteLink::new(RobotId(0), Radio::port(&radio, 0), config, 0);
        let mut b = MoteLink::new(RobotId(1), Radio::port(&radio, 1), config, 1);
        assert_eq!(complete(a.clone().lock(BeaconId(0))), Ok(true));
        let mut idle = Radio::port(&radio, 9);
        assert!(idle.receive(idle.now_ms() + 5 * u64::from(TICK_MS)).is_none());
        radio.lock().unwrap().wire().drop = 1; // the renewal's first transmission is lost
        a.maintain(); // its retransmission, seconds later, finds the lease ended
        assert!(a.held().is_empty(), "{:?}", a.held());
        assert_eq!(a.stats().leases_lost, 1);
        assert_eq!(complete(b.lock(BeaconId(0))), Ok(true), "the lock a got back unasked was let go");
        assert_eq!(b.held()[0].fence, 3, "fence 2 was a's second acquisition");
    }

    #[test]
    fn with_the_swarm_key_a_link_is_served_and_without_it_refused() {
        let key = [7u8; KEY_LEN];
        let radio = radio_to(motes(Some(Auth::new(key))), 2);
        let mut signed = MoteLink::new(RobotId(0), Radio::port(&radio, 0), ClientConfig { key: Some(key), ..ClientConfig::default() }, 0);
        let mut unsigned = MoteLink::new(RobotId(1), Radio::port(&radio, 1), ClientConfig::default(), 1);
        assert!(complete(unsigned.read(BeaconId(0))).is_ok(), "reads are open");
        assert_eq!(complete(unsigned.lock(BeaconId(0))), Err(LinkError::NoReply), "4.01: the beacon did not do it");
        assert_eq!(complete(signed.lock(BeaconId(0))), Ok(true));
        assert_eq!(complete(signed.read(BeaconId(0))).unwrap().lock, Some(RobotId(0)));
    }

    #[test]
    fn releasing_a_lock_one_does_not_hold_sends_nothing() {
        let radio = radio(1);
        let mut robot = link(&radio, 0, ClientConfig::default());
        assert_eq!(complete(robot.unlock(BeaconId(0))), Ok(()));
        assert_eq!(robot.stats().datagrams, 0);
    }
}
