//! A UDP host for N virtual motes on a PC (cargo feature `host`; the core needs no OS).
//!
//! Each mote gets its own `std::net::UdpSocket`, on consecutive ports from a base address
//! (CoAP's 5683 on loopback by default), and its own thread: receive with a short
//! timeout, [`Mote::handle`] at the beacon tick read from a [`Clock`], send the reply. A
//! stop flag and an optional deadline end every loop. [`Host::spawn`] serves beacons
//! 0..N-1: 0 the nest, 1 the food, the rest regular; all deployed, with zero pheromones;
//! [`Host::spawn_motes`] serves motes set up by the caller (hardware in the loop).
//!
//! [`UdpWire`] is the robots' side: a socket per robot, one datagram to a mote and its
//! reply, as the [`Wire`] under a [`crate::radio::Radio`].
//!
//! Not here: multicast discovery (the group `224.0.1.187`; robots find these motes by
//! their unicast addresses), the random multicast delay, persisting fencing tokens.

use std::collections::hash_map::RandomState;
use std::hash::{BuildHasher, Hasher};
use std::io;
use std::net::{IpAddr, Ipv4Addr, SocketAddr, UdpSocket};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::thread::{self, JoinHandle};
use std::time::{Duration, Instant};
use std::vec::Vec;
use std::{format, string::ToString};

use forage_core::beacon::{BeaconConfig, BeaconId, BeaconKind, BeaconMemory, Pheromones, Status, Tick};

use crate::codec::Auth;
use crate::radio::Wire;
use crate::timing::DEFAULT_TICK_MS;
use crate::{Mote, MoteConfig};

/// CoAP's default port (RFC 7252 section 6.1).
pub const COAP_PORT: u16 = 5683;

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
            poll: Duration::from_millis(50),
            auth: None,
        }
    }
}

/// The motes' sockets, bound and not yet served.
#[derive(Debug)]
pub struct Host {
    config: HostConfig,
    sockets: Vec<UdpSocket>,
}

impl Host {
    /// Bind one socket per mote. Fails (naming the address) if a port is taken, the
    /// address is not this machine's, or the ports would run past 65535.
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
        Ok(Host { config, sockets })
    }

    /// The address of each mote, in beacon id order.
    pub fn addresses(&self) -> io::Result<Vec<SocketAddr>> {
        self.sockets.iter().map(UdpSocket::local_addr).collect()
    }

    /// Serve beacons 0..N-1 (nest, food, regular ones; deployed, no pheromones), each on
    /// its own thread and clocked from now, until `stop` is set or `deadline` passes.
    pub fn spawn(self, stop: Arc<AtomicBool>, deadline: Option<Instant>) -> io::Result<Running> {
        let seeds = RandomState::new();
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
                config.first_message_id = random_u16(&seeds, id); // RFC 7252 4.4: start at random
                let memory = BeaconMemory::new(Status::Deployed, Pheromones::default(), 0);
                Arc::new(Mutex::new(Mote::new(config, memory)))
            })
            .collect();
        let clock = Clock::Monotonic { start: Instant::now(), tick_ms: self.config.tick_ms };
        self.spawn_motes(motes, clock, stop, deadline)
    }

    /// Serve `motes`, one per socket in order, each on its own thread, at the ticks of
    /// `clock`, until `stop` is set or `deadline` passes. The caller may look at a mote's
    /// state between datagrams through its mutex.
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
        let mut threads = Vec::with_capacity(self.sockets.len());
        for (id, (socket, mote)) in self.sockets.into_iter().zip(motes).enumerate() {
            let (stop, clock) = (Arc::clone(&stop), clock.clone());
            let thread = thread::Builder::new()
                .name(format!("mote-{id}"))
                .spawn(move || serve_one(&mote, &socket, &clock, &stop, deadline))?;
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
            Clock::Shared(tick) => tick.load(Ordering::Relaxed),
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

fn serve_one(mote: &Mutex<Mote>, socket: &UdpSocket, clock: &Clock, stop: &AtomicBool, deadline: Option<Instant>) {
    // RFC 7252 section 4.6: a datagram fits in 1152 bytes; larger ones are truncated and
    // then fail to parse, which the mote answers with silence.
    let mut buffer = [0u8; 1280];
    while !stop.load(Ordering::Relaxed) && deadline.is_none_or(|deadline| Instant::now() < deadline) {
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

/// The robots' side of motes on UDP: robot `i` sends from its own socket (the motes tell
/// robots apart by address, RFC 7252 section 4.5) and waits for the one reply.
#[derive(Debug)]
pub struct UdpWire {
    sockets: Vec<UdpSocket>,
    motes: Vec<SocketAddr>,
    silenced: Vec<bool>,
}

impl UdpWire {
    /// Sockets for `robots` robots on `ip`, to the motes at `motes` (in beacon id order).
    /// A reply that takes longer than `patience` is taken as lost (a dead mote; on loopback
    /// a live one answers in microseconds).
    pub fn bind(ip: IpAddr, robots: u32, motes: Vec<SocketAddr>, patience: Duration) -> io::Result<UdpWire> {
        let sockets = (0..robots)
            .map(|_| {
                let socket = UdpSocket::bind(SocketAddr::new(ip, 0))?;
                socket.set_read_timeout(Some(patience.max(Duration::from_millis(1))))?;
                Ok(socket)
            })
            .collect::<io::Result<Vec<_>>>()?;
        let silenced = vec![false; motes.len()];
        Ok(UdpWire { sockets, motes, silenced })
    }

    /// Beacon `beacon` is out of every robot's reach from now on.
    pub fn silence(&mut self, beacon: BeaconId) {
        if let Some(silenced) = self.silenced.get_mut(beacon.0 as usize) {
            *silenced = true;
        }
    }
}

impl Wire for UdpWire {
    fn deliver(&mut self, _now: Tick, robot: u32, beacon: BeaconId, datagram: &[u8]) -> Option<Vec<u8>> {
        // The motes read their own clock; `now` is the radio's reading of the same one.
        let index = beacon.0 as usize;
        let (&mote, socket) = (self.motes.get(index)?, self.sockets.get(robot as usize)?);
        if self.silenced[index] || socket.send_to(datagram, mote).is_err() {
            return None;
        }
        let mut buffer = [0u8; 1280];
        loop {
            match socket.recv_from(&mut buffer) {
                Ok((len, from)) if from == mote => return Some(buffer[..len].to_vec()),
                Ok(_) => continue, // a late reply from a mote that was given up on
                Err(_) => return None,
            }
        }
    }
}

fn random_u16(seeds: &RandomState, id: u32) -> u16 {
    let mut hasher = seeds.build_hasher();
    hasher.write_u32(id);
    hasher.finish() as u16
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::codec::{decode_response, encode_request, Kind, Request, RequestMessage, Response};
    use forage_core::beacon::RobotId;

    fn exchange(client: &UdpSocket, to: SocketAddr, message_id: u16, request: Request) -> Response {
        let bytes = encode_request(&RequestMessage { kind: Kind::Confirmable, message_id, token: vec![9, message_id as u8], request });
        client.send_to(&bytes, to).unwrap();
        let mut buffer = [0u8; 1280];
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

    #[test]
    fn ticks_come_from_elapsed_time() {
        assert_eq!(tick_at(Duration::from_millis(1124), 1125), 0);
        assert_eq!(tick_at(Duration::from_millis(2250), 1125), 2);
    }
}
