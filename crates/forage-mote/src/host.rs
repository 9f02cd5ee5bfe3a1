//! A UDP host for N virtual motes on a PC (cargo feature `host`; the mote itself needs no OS).
//!
//! Each mote gets its own socket, on consecutive ports from a base address (CoAP's 5683 on
//! loopback by default), and its own thread, which answers with [`Mote::handle`] at the
//! beacon tick of a [`Clock`] until a stop flag or deadline. With [`HostConfig::group`] one
//! more thread serves the multicast group (docs/protocol.md section 4): each mote answers
//! from its own socket after its own random delay. Not here: the IPv6 group `ff02::fd`.

use std::cmp::Reverse;
use std::collections::binary_heap::{BinaryHeap, PeekMut};
use std::io;
use std::net::{IpAddr, Ipv4Addr, SocketAddr, SocketAddrV4, UdpSocket};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::thread::{self, JoinHandle};
use std::time::{Duration, Instant};
use std::vec::Vec;
use std::{format, string::ToString};

use forage_core::beacon::{BeaconConfig, BeaconId, BeaconKind, BeaconMemory, Pheromones, Status, Tick};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use socket2::{Domain, Protocol, Socket, Type};

use crate::codec::{Auth, MAX_DATAGRAM};
use crate::timing::{leisure_delay_ms, DEFAULT_LEISURE_MS, DEFAULT_TICK_MS};
use crate::{Mote, MoteConfig};

/// CoAP's default port (RFC 7252 section 6.1).
pub const COAP_PORT: u16 = 5683;

/// IPv4's All-CoAP-Nodes group on CoAP's port (RFC 7252 section 12.8).
pub const ALL_COAP_NODES: SocketAddrV4 = SocketAddrV4::new(Ipv4Addr::new(224, 0, 1, 187), COAP_PORT);

/// How the motes are hosted.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct HostConfig {
    /// Number of motes (beacon ids 0..count).
    pub count: u32,
    /// Address of mote 0; mote i listens on port `base.port() + i`. Port 0 gives every
    /// mote a free port the OS picks (for tests).
    pub base: SocketAddr,
    /// One beacon tick in milliseconds.
    pub tick_ms: u32,
    /// Decay and disuse of every beacon.
    pub beacon: BeaconConfig,
    /// The multicast group for discovery, e.g. [`ALL_COAP_NODES`] (a port of 0: a free port),
    /// joined on the interface that has `base`'s address (0.0.0.0: the interface the system
    /// picks); None: unicast only. IPv4, so `base` must be IPv4 too.
    pub group: Option<SocketAddrV4>,
    /// The fencing tokens of [`Host::spawn`]'s motes are `epoch << 32 | counter`, above
    /// every token of a run with a smaller epoch (see [`crate::epoch::next_epoch`]).
    pub epoch: u32,
    /// How long one receive waits before the loop looks at the stop flag and deadline.
    pub poll: Duration,
    /// The swarm key the motes of [`Host::spawn`] check (docs/protocol.md section 9); None:
    /// no authentication.
    pub auth: Option<Auth>,
}

impl Default for HostConfig {
    fn default() -> Self {
        HostConfig {
            count: 1,
            base: SocketAddr::new(IpAddr::V4(Ipv4Addr::LOCALHOST), COAP_PORT),
            tick_ms: DEFAULT_TICK_MS,
            beacon: BeaconConfig { decay: 0.99, disuse_period: 270 },
            group: None,
            epoch: 0,
            poll: Duration::from_millis(50),
            auth: None,
        }
    }
}

/// The motes' sockets (and the group's), bound and not yet served.
#[derive(Debug)]
pub struct Host {
    config: HostConfig,
    sockets: Vec<UdpSocket>,
    group: Option<UdpSocket>,
}

impl Host {
    /// Bind one socket per mote, and join the group. Fails (naming the address) if a port
    /// is taken, the address is not this machine's, the ports would run past 65535, or the
    /// group cannot be joined.
    pub fn bind(config: HostConfig) -> io::Result<Host> {
        if config.count == 0 {
            return Err(io::Error::new(io::ErrorKind::InvalidInput, "the number of motes must be at least 1"));
        }
        if config.tick_ms == 0 {
            return Err(io::Error::new(io::ErrorKind::InvalidInput, "the tick length must be at least 1 ms"));
        }
        let base = config.base.port();
        if base != 0 && u32::from(base) + config.count - 1 > u32::from(u16::MAX) {
            let message = format!("{} motes from port {base} would run past port 65535", config.count);
            return Err(io::Error::new(io::ErrorKind::InvalidInput, message));
        }
        let mut sockets = Vec::with_capacity(config.count as usize);
        for i in 0..config.count {
            let port = if base == 0 { 0 } else { base + i as u16 };
            let address = SocketAddr::new(config.base.ip(), port);
            let socket = UdpSocket::bind(address)
                .map_err(|error| io::Error::new(error.kind(), format!("cannot listen on udp {address}: {error}")))?;
            socket.set_read_timeout(Some(config.poll.max(Duration::from_millis(1))))?;
            sockets.push(socket);
        }
        let group = config.group.map(|group| join_group(group, &config)).transpose()?;
        Ok(Host { config, sockets, group })
    }

    /// The address of each mote, in beacon id order.
    pub fn addresses(&self) -> io::Result<Vec<SocketAddr>> {
        self.sockets.iter().map(UdpSocket::local_addr).collect()
    }

    /// The multicast group with the port it listens on; None: unicast only.
    pub fn group(&self) -> io::Result<Option<SocketAddr>> {
        self.group.as_ref().map(UdpSocket::local_addr).transpose()
    }

    /// Serve beacons 0..N-1 (nest, food, regular ones; deployed, no pheromones), each on
    /// its own thread and clocked from now, until `stop` is set or `deadline` passes.
    pub fn spawn(self, stop: Arc<AtomicBool>, deadline: Option<Instant>) -> io::Result<Running> {
        // The host's own entropy, from the OS (the core takes none).
        let mut entropy = ChaCha8Rng::from_os_rng();
        let motes = (0..self.sockets.len() as u32)
            .map(|id| {
                let kind = match id {
                    0 => BeaconKind::Nest,
                    1 => BeaconKind::Food,
                    _ => BeaconKind::Regular,
                };
                let mut config = MoteConfig::new(BeaconId(id), kind, self.config.beacon);
                config.tick_ms = self.config.tick_ms;
                config.auth = self.config.auth;
                config.first_message_id = entropy.random(); // RFC 7252 4.4: start at random
                config.last_fence = u64::from(self.config.epoch) << 32;
                let memory = BeaconMemory::new(Status::Deployed, Pheromones::default(), 0);
                Arc::new(Mutex::new(Mote::new(config, memory)))
            })
            .collect();
        let clock = Clock::Monotonic { start: Instant::now(), tick_ms: self.config.tick_ms };
        self.spawn_motes(motes, clock, stop, deadline)
    }

    /// Serve `motes`, one per socket in order, each on its own thread (and the group on one
    /// more), at the ticks of `clock`, until `stop` is set or `deadline` passes. The caller
    /// may look at a mote's state between datagrams through its mutex.
    pub fn spawn_motes(
        self,
        motes: Vec<Arc<Mutex<Mote>>>,
        clock: Clock,
        stop: Arc<AtomicBool>,
        deadline: Option<Instant>,
    ) -> io::Result<Running> {
        if motes.len() != self.sockets.len() {
            let message = format!("{} motes for {} sockets", motes.len(), self.sockets.len());
            return Err(io::Error::new(io::ErrorKind::InvalidInput, message));
        }
        let sockets: Vec<Arc<UdpSocket>> = self.sockets.into_iter().map(Arc::new).collect();
        let mut threads = Vec::with_capacity(sockets.len() + 1);
        for (id, (socket, mote)) in sockets.iter().zip(&motes).enumerate() {
            let (socket, mote, stop, clock) = (Arc::clone(socket), Arc::clone(mote), Arc::clone(&stop), clock.clone());
            let thread = thread::Builder::new()
                .name(format!("mote-{id}"))
                .spawn(move || serve_one(&mote, &socket, &clock, &stop, deadline))?;
            threads.push(thread);
        }
        if let Some(group) = self.group {
            let (stop, poll) = (Arc::clone(&stop), self.config.poll);
            let thread = thread::Builder::new()
                .name("mote-group".into())
                .spawn(move || serve_group(&group, &motes, &sockets, &clock, &stop, deadline, poll))?;
            threads.push(thread);
        }
        Ok(Running { stop, threads })
    }
}

/// Where the motes' beacon clock comes from.
#[derive(Clone, Debug)]
pub enum Clock {
    /// Ticks of `tick_ms` since `start`, from the host's monotonic clock.
    Monotonic {
        /// Tick 0.
        start: Instant,
        /// One tick in milliseconds.
        tick_ms: u32,
    },
    /// Set from outside: hardware in the loop, where the motes take the simulation's step.
    Shared(Arc<AtomicU64>),
}

impl Clock {
    /// The tick now.
    pub fn now(&self) -> Tick {
        match self {
            Clock::Monotonic { start, tick_ms } => tick_at(start.elapsed(), *tick_ms),
            // SeqCst: the tick set for a step is seen by the datagrams sent in it.
            Clock::Shared(tick) => tick.load(Ordering::SeqCst),
        }
    }
}

/// Motes being served.
#[derive(Debug)]
pub struct Running {
    stop: Arc<AtomicBool>,
    threads: Vec<JoinHandle<()>>,
}

impl Running {
    /// True once every mote's loop has ended (stop flag or deadline).
    pub fn is_finished(&self) -> bool {
        self.threads.iter().all(JoinHandle::is_finished)
    }

    /// Set the stop flag.
    pub fn stop(&self) {
        self.stop.store(true, Ordering::Relaxed);
    }

    /// Wait for every mote's loop to end.
    pub fn join(self) -> io::Result<()> {
        let mut result = Ok(());
        for thread in self.threads {
            if thread.join().is_err() {
                result = Err(io::Error::other("a mote's thread panicked".to_string()));
            }
        }
        result
    }
}

/// Bind, serve until `stop` is set or `deadline` passes, and return.
pub fn serve(config: HostConfig, stop: Arc<AtomicBool>, deadline: Option<Instant>) -> io::Result<()> {
    Host::bind(config)?.spawn(stop, deadline)?.join()
}

/// The beacon tick `elapsed` after the host started.
pub fn tick_at(elapsed: Duration, tick_ms: u32) -> Tick {
    (elapsed.as_millis() / u128::from(tick_ms.max(1))) as Tick
}

fn serving(stop: &AtomicBool, deadline: Option<Instant>) -> bool {
    !stop.load(Ordering::Relaxed) && deadline.is_none_or(|deadline| Instant::now() < deadline)
}

fn serve_one(mote: &Mutex<Mote>, socket: &UdpSocket, clock: &Clock, stop: &AtomicBool, deadline: Option<Instant>) {
    // One byte more than a mote takes: a longer datagram arrives cut to that length, and
    // the mote drops it unanswered (codec::MAX_DATAGRAM).
    let mut buffer = [0u8; MAX_DATAGRAM + 1];
    while serving(stop, deadline) {
        let (len, sender) = match socket.recv_from(&mut buffer) {
            Ok(received) => received,
            // A timeout, or an ICMP error from an earlier send: look at the flags again.
            Err(_) => continue,
        };
        let reply = mote.lock().expect("a mote's state poisoned by a panic").handle(clock.now(), sender, &buffer[..len]);
        if let Some(reply) = reply {
            // UDP: a lost reply is the client's retransmission to deal with.
            let _ = socket.send_to(&reply, sender);
        }
    }
}

/// The host's one socket on `group`, joined on the interface of the motes' address.
fn join_group(group: SocketAddrV4, config: &HostConfig) -> io::Result<UdpSocket> {
    let invalid = |message: String| io::Error::new(io::ErrorKind::InvalidInput, message);
    if !group.ip().is_multicast() {
        return Err(invalid(format!("the group {group} is not a multicast address")));
    }
    let SocketAddr::V4(base) = config.base else {
        return Err(invalid(format!("the multicast group {group} is IPv4, the motes' address {} is not", config.base)));
    };
    let ports = u32::from(base.port())..u32::from(base.port()) + config.count;
    if base.ip().is_unspecified() && base.port() != 0 && ports.contains(&u32::from(group.port())) {
        let (ip, port) = (base.ip(), group.port());
        let advice = "bind them to one address or give the group another port";
        return Err(invalid(format!("the motes on {ip} hold port {port} on every address, the group {group}'s too: {advice}")));
    }
    let join = || -> io::Result<UdpSocket> {
        let socket = Socket::new(Domain::IPV4, Type::DGRAM, Some(Protocol::UDP))?;
        // Other programs of this machine may listen on the group too, and each gets every
        // datagram; some set SO_REUSEADDR, others (aiocoap) only SO_REUSEPORT.
        socket.set_reuse_address(true)?;
        #[cfg(unix)]
        socket.set_reuse_port(true)?;
        // The group's address, not 0.0.0.0: the socket gets the group's datagrams only, and
        // a mote may hold the same port on a unicast address (127.0.0.1:5683).
        socket.bind(&SocketAddr::V4(group).into())?;
        socket.join_multicast_v4(group.ip(), base.ip())?;
        Ok(socket.into())
    };
    join().map_err(|error| io::Error::new(error.kind(), format!("cannot join the multicast group {group} on {}: {error}", base.ip())))
}

/// A multicast answer waiting for its time; the earliest first in a heap of `Reverse`s.
#[derive(Debug, PartialEq, Eq, PartialOrd, Ord)]
struct Answer {
    due: Instant,
    mote: usize,
    to: SocketAddr,
    bytes: Vec<u8>,
}

/// Every datagram to the group goes to every mote; each answer leaves from that mote's own
/// socket (so the robot learns its address) after its own random delay in [0, Leisure]
/// (docs/protocol.md section 4). The answers wait here, not in the motes' loops, which go
/// on serving unicast meanwhile.
fn serve_group(
    group: &UdpSocket,
    motes: &[Arc<Mutex<Mote>>],
    sockets: &[Arc<UdpSocket>],
    clock: &Clock,
    stop: &AtomicBool,
    deadline: Option<Instant>,
    poll: Duration,
) {
    // The host's own entropy for the delays, from the OS (the core takes none).
    let mut entropy = ChaCha8Rng::from_os_rng();
    let mut waiting = BinaryHeap::new();
    let mut buffer = [0u8; MAX_DATAGRAM + 1];
    while serving(stop, deadline) {
        while let Some(next) = waiting.peek_mut().filter(|next: &PeekMut<'_, Reverse<Answer>>| next.0.due <= Instant::now()) {
            let Reverse(answer) = PeekMut::pop(next);
            let _ = sockets[answer.mote].send_to(&answer.bytes, answer.to); // UDP: the robot asks again
        }
        let wait = waiting.peek().map_or(poll, |Reverse(next)| next.due.saturating_duration_since(Instant::now()).min(poll));
        // A zero timeout is refused; an answer 1 ms late is well within the leisure.
        group.set_read_timeout(Some(wait.max(Duration::from_millis(1)))).expect("a non-zero timeout is accepted");
        let Ok((len, sender)) = group.recv_from(&mut buffer) else { continue };
        let received = Instant::now();
        for (index, mote) in motes.iter().enumerate() {
            let answer = mote.lock().expect("a mote's state poisoned by a panic").handle_multicast(clock.now(), sender, &buffer[..len]);
            if let Some(bytes) = answer {
                let delay = leisure_delay_ms(entropy.random(), DEFAULT_LEISURE_MS);
                waiting.push(Reverse(Answer { due: received + Duration::from_millis(delay.into()), mote: index, to: sender, bytes }));
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::epoch::next_epoch;
    use crate::epoch::tests::scratch;
    use std::fs;
    use std::path::Path;
    use crate::codec::{decode_response, encode_request, Kind, Request, RequestMessage, Response, ResponseMessage};
    use forage_core::beacon::RobotId;

    fn exchange(client: &UdpSocket, to: SocketAddr, message_id: u16, request: Request) -> Response {
        let bytes = encode_request(&RequestMessage { kind: Kind::Confirmable, message_id, token: vec![9, message_id as u8], request });
        client.send_to(&bytes, to).unwrap();
        let mut buffer = [0u8; MAX_DATAGRAM];
        let (len, from) = client.recv_from(&mut buffer).expect("the mote answers within the timeout");
        assert_eq!(from, to);
        let reply = decode_response(&buffer[..len]).expect("a reply the protocol defines");
        assert!(reply.piggybacked, "a CON request is answered in an ACK");
        assert_eq!((reply.message_id, reply.token), (message_id, vec![9, message_id as u8]));
        reply.response
    }

    #[test]
    fn motes_answer_a_read_and_a_lock_over_loopback_and_stop_on_the_flag() {
        let config = HostConfig { count: 3, base: "127.0.0.1:0".parse().unwrap(), tick_ms: 10, ..HostConfig::default() };
        let host = Host::bind(config).unwrap();
        let addresses = host.addresses().unwrap();
        assert_eq!(addresses.len(), 3);
        let stop = Arc::new(AtomicBool::new(false));
        let running = host.spawn(Arc::clone(&stop), Some(Instant::now() + Duration::from_secs(30))).unwrap();
        let client = UdpSocket::bind("127.0.0.1:0").unwrap();
        client.set_read_timeout(Some(Duration::from_secs(5))).unwrap();

        for (id, address) in addresses.iter().enumerate() {
            let Response::State(state) = exchange(&client, *address, 1, Request::Read) else { panic!("GET /b is not a state") };
            let kind = [BeaconKind::Nest, BeaconKind::Food, BeaconKind::Regular][id];
            assert_eq!((state.id, state.kind, state.status, state.holder), (id as u32, kind, Status::Deployed, None));
            assert_eq!(state.tick_ms, 10);
        }
        let lock = Request::Lock { holder: RobotId(7), lease: 1000 };
        let Response::Granted { new: true, fence, lease, .. } = exchange(&client, addresses[2], 2, lock) else { panic!("no lock") };
        assert_eq!((fence, lease), (1, 1000));
        let Response::State(state) = exchange(&client, addresses[2], 3, Request::Read) else { panic!() };
        assert_eq!(state.holder, Some(RobotId(7)), "the lock is held between datagrams");
        assert_eq!(exchange(&client, addresses[2], 4, Request::Unlock { fence }), Response::Released);

        running.stop();
        let stopped = Instant::now();
        running.join().unwrap();
        assert!(stopped.elapsed() < Duration::from_secs(2), "the loops end within a poll of the stop flag");
    }

    #[test]
    fn a_deadline_ends_the_host_and_a_taken_port_is_an_error_naming_it() {
        let taken = UdpSocket::bind("127.0.0.1:0").unwrap();
        let base = taken.local_addr().unwrap();
        let error = Host::bind(HostConfig { base, ..HostConfig::default() }).unwrap_err();
        assert_eq!(error.kind(), io::ErrorKind::AddrInUse);
        assert!(error.to_string().contains(&base.to_string()), "{error}");

        let config = HostConfig { base: "127.0.0.1:0".parse().unwrap(), ..HostConfig::default() };
        let started = Instant::now();
        serve(config, Arc::new(AtomicBool::new(false)), Some(started + Duration::from_millis(200))).unwrap();
        assert!(started.elapsed() < Duration::from_secs(2));

        let past_the_end = HostConfig { count: 3, base: "127.0.0.1:65534".parse().unwrap(), ..HostConfig::default() };
        assert_eq!(Host::bind(past_the_end).unwrap_err().kind(), io::ErrorKind::InvalidInput);
    }

    /// How long a test waits for multicast answers: the leisure and a margin.
    const ANSWERS_WITHIN: Duration = Duration::from_millis(DEFAULT_LEISURE_MS as u64 + 300);

    /// `count` motes on loopback and their group on a free port: the motes' addresses, the
    /// group's, and the running host.
    fn serve_with_group(count: u32, base: SocketAddr, group_port: u16) -> (Vec<SocketAddr>, SocketAddr, Running) {
        let group = Some(SocketAddrV4::new(*ALL_COAP_NODES.ip(), group_port));
        let host = Host::bind(HostConfig { count, base, tick_ms: 10, group, ..HostConfig::default() }).unwrap();
        let (addresses, group) = (host.addresses().unwrap(), host.group().unwrap().expect("the host joined the group"));
        assert_eq!(group.ip(), IpAddr::V4(*ALL_COAP_NODES.ip()));
        let running = host.spawn(Arc::new(AtomicBool::new(false)), Some(Instant::now() + Duration::from_secs(30))).unwrap();
        (addresses, group, running)
    }

    /// A robot's socket on loopback. Bound to 127.0.0.1, its datagrams to the group leave by
    /// loopback (the kernel sends a multicast from a bound address out of that address's
    /// interface), where the host joined the group; nothing leaves the machine.
    fn robot() -> UdpSocket {
        UdpSocket::bind("127.0.0.1:0").unwrap()
    }

    fn send(client: &UdpSocket, to: SocketAddr, kind: Kind, message_id: u16, request: Request) -> Instant {
        client.send_to(&encode_request(&RequestMessage { kind, message_id, token: vec![message_id as u8], request }), to).unwrap();
        Instant::now()
    }

    /// Every datagram that reaches `client` within [`ANSWERS_WITHIN`] of `sent`: how long
    /// after `sent` it came, from where, and what it says.
    fn answers(client: &UdpSocket, sent: Instant) -> Vec<(Duration, SocketAddr, ResponseMessage)> {
        let mut answers = Vec::new();
        let mut buffer = [0u8; MAX_DATAGRAM];
        while let Some(left) = (sent + ANSWERS_WITHIN).checked_duration_since(Instant::now()).filter(|left| !left.is_zero()) {
            client.set_read_timeout(Some(left)).unwrap();
            if let Ok((len, from)) = client.recv_from(&mut buffer) {
                answers.push((sent.elapsed(), from, decode_response(&buffer[..len]).expect("an answer the protocol defines")));
            }
        }
        answers
    }

    #[test]
    fn every_mote_answers_a_multicast_from_its_own_address_after_its_own_delay() {
        let (addresses, group, running) = serve_with_group(4, "127.0.0.1:0".parse().unwrap(), 0);
        let client = robot();

        let discover = Request::Discover { resource_type: Some("forage.beacon".into()) };
        let discovered = answers(&client, send(&client, group, Kind::NonConfirmable, 1, discover));
        let mut from: Vec<SocketAddr> = discovered.iter().map(|(_, from, _)| *from).collect();
        let mut motes = addresses.clone();
        from.sort();
        motes.sort();
        assert_eq!(from, motes, "one answer from each mote's own address");
        for (_, _, reply) in &discovered {
            assert!(!reply.piggybacked, "a NON answer");
            assert_eq!(reply.token, vec![1]);
            assert_eq!(reply.response, Response::Links("</b>;rt=\"forage.beacon\";ct=60".into()));
        }
        let delays: Vec<Duration> = discovered.iter().map(|(delay, _, _)| *delay).collect();
        let (first, last) = (delays.iter().min().unwrap(), delays.iter().max().unwrap());
        assert!(*last - *first > Duration::from_millis(1), "the motes drew one delay: {delays:?}");

        let sent = send(&client, group, Kind::NonConfirmable, 2, Request::Read);
        // Unicast is served at once while the multicast answers wait for their delays.
        let started = Instant::now();
        let Response::State(state) = exchange(&robot(), addresses[3], 7, Request::Read) else { panic!("GET /b is not a state") };
        assert_eq!(state.id, 3);
        assert!(started.elapsed() < Duration::from_millis(250), "unicast waited {:?}", started.elapsed());
        let read = answers(&client, sent);
        assert_eq!(read.len(), addresses.len());
        for (_, from, reply) in read {
            let Response::State(state) = reply.response else { panic!("GET /b is not a state: {reply:?}") };
            assert_eq!(addresses[state.id as usize], from, "key 0 pairs an answer with its beacon");
        }

        let confirmable = answers(&client, send(&client, group, Kind::Confirmable, 3, Request::Read));
        assert!(confirmable.is_empty(), "a CON to the group is dropped: {confirmable:?}");
        running.stop();
        running.join().unwrap();
    }

    #[test]
    fn mote_0_and_the_group_can_share_a_port() {
        let port = robot().local_addr().unwrap().port(); // free a moment ago
        let (addresses, group, running) = serve_with_group(1, SocketAddr::from((Ipv4Addr::LOCALHOST, port)), port);
        assert_eq!((addresses[0].port(), group.port()), (port, port));
        let client = robot();
        let discovered = answers(&client, send(&client, group, Kind::NonConfirmable, 1, Request::Discover { resource_type: None }));
        assert_eq!(discovered.len(), 1, "the group's datagram reaches the group's socket only: {discovered:?}");
        assert_eq!(discovered[0].1, addresses[0]);
        let Response::State(state) = exchange(&client, addresses[0], 2, Request::Read) else { panic!("GET /b is not a state") };
        assert_eq!(state.id, 0, "unicast to mote 0 still reaches mote 0");
        running.stop();
        running.join().unwrap();
    }

    #[test]
    fn a_group_must_be_multicast_ipv4_and_clear_of_ports_held_on_every_address() {
        let bind = |base: &str, group: SocketAddrV4| {
            Host::bind(HostConfig { count: 2, base: base.parse().unwrap(), group: Some(group), ..HostConfig::default() }).unwrap_err()
        };
        let unicast = SocketAddrV4::new(Ipv4Addr::LOCALHOST, 0);
        for (error, what) in [
            (bind("127.0.0.1:0", unicast), "127.0.0.1:0 is not a multicast address"),
            (bind("[::1]:0", ALL_COAP_NODES), "the motes' address [::1]:0 is not"),
            (bind("0.0.0.0:5682", ALL_COAP_NODES), "hold port 5683 on every address"),
        ] {
            assert_eq!(error.kind(), io::ErrorKind::InvalidInput);
            assert!(error.to_string().contains(what), "{error}");
        }
    }

    #[test]
    fn a_host_restarted_with_its_state_file_issues_tokens_above_the_last_run_s() {
        let state = scratch("epoch");
        let run = |robots: &[u32]| -> Vec<u64> {
            let config = HostConfig { base: "127.0.0.1:0".parse().unwrap(), epoch: next_epoch(&state).unwrap(), ..HostConfig::default() };
            let host = Host::bind(config).unwrap();
            let mote = host.addresses().unwrap()[0];
            let running = host.spawn(Arc::new(AtomicBool::new(false)), Some(Instant::now() + Duration::from_secs(30))).unwrap();
            let client = robot();
            let fences = (robots.iter().enumerate())
                .map(|(i, &robot)| {
                    let lock = Request::Lock { holder: RobotId(robot), lease: 1000 };
                    let Response::Granted { fence, .. } = exchange(&client, mote, 2 * i as u16, lock) else { panic!("no lock") };
                    assert_eq!(exchange(&client, mote, 2 * i as u16 + 1, Request::Unlock { fence }), Response::Released);
                    fence
                })
                .collect();
            running.stop();
            running.join().unwrap();
            fences
        };
        assert_eq!(run(&[7, 8]), [1 << 32 | 1, 1 << 32 | 2], "a missing file is epoch 0, so this run's is 1");
        assert_eq!(run(&[9]), [2 << 32 | 1], "above every token of the first run");
        assert_eq!(fs::read_to_string(&state).unwrap(), "2\n");
        let mut temporary = state.clone().into_os_string();
        temporary.push(".tmp");
        assert!(!Path::new(&temporary).exists(), "the temporary file was renamed");
        fs::remove_file(&state).unwrap();
    }

    #[test]
    fn ticks_come_from_elapsed_time() {
        assert_eq!(tick_at(Duration::from_millis(1124), 1125), 0);
        assert_eq!(tick_at(Duration::from_millis(2250), 1125), 2);
    }
}
