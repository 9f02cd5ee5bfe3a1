//! The robot's beacon link (`forage_robot::link`) over real UDP: a call is a future the
//! control loop polls, pending while the radio thread waits and retransmits, and every
//! poll returns at once; against a mote it reads, writes and locks, and the idle radio
//! thread keeps the lock's lease alive.

use std::collections::HashMap;
use std::future::Future;
use std::net::{SocketAddr, UdpSocket};
use std::pin::pin;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::task::{Context, Poll, Waker};
use std::thread;
use std::time::{Duration, Instant};

use forage_core::{BeaconConfig, BeaconId, BeaconKind, BeaconLink, BeaconMemory, LinkError, Pheromones, RobotId, Status};
use forage_mote::client::ClientConfig;
use forage_mote::{Mote, MoteConfig};
use forage_robot::link::{RadioLink, UdpTransport};

const TICK_MS: u32 = 20;
const LOOPBACK: &str = "127.0.0.1:0";

/// Poll `call` every 5 ms, as a control loop would, until it is ready; its output, how
/// long it took, and the longest single poll.
fn poll_until_ready<F: Future>(call: F) -> (F::Output, Duration, Duration) {
    let mut call = pin!(call);
    let mut context = Context::from_waker(Waker::noop());
    let (started, mut longest) = (Instant::now(), Duration::ZERO);
    loop {
        let poll_started = Instant::now();
        let poll = call.as_mut().poll(&mut context);
        longest = longest.max(poll_started.elapsed());
        if let Poll::Ready(output) = poll {
            return (output, started.elapsed(), longest);
        }
        assert!(started.elapsed() < Duration::from_secs(20), "the call never ended");
        thread::sleep(Duration::from_millis(5));
    }
}

fn link_to(mote: SocketAddr, config: ClientConfig) -> RadioLink {
    let motes = HashMap::from([(BeaconId(0), mote)]);
    let transport = UdpTransport::bind(LOOPBACK.parse().unwrap(), motes, TICK_MS).unwrap();
    RadioLink::spawn(RobotId(7), transport, config, 1).unwrap()
}

/// Beacon 0's mote on a socket of its own thread, until `stop`.
fn serve_mote(stop: Arc<AtomicBool>) -> (SocketAddr, Arc<Mutex<Mote>>) {
    let socket = UdpSocket::bind(LOOPBACK).unwrap();
    socket.set_read_timeout(Some(Duration::from_millis(10))).unwrap();
    let address = socket.local_addr().unwrap();
    let mut config = MoteConfig::new(BeaconId(0), BeaconKind::Regular, BeaconConfig { decay: 1.0, disuse_period: 100 });
    config.tick_ms = TICK_MS;
    let mote = Arc::new(Mutex::new(Mote::new(config, BeaconMemory::new(Status::Deployed, Pheromones::default(), 0))));
    let serving = Arc::clone(&mote);
    let started = Instant::now();
    thread::spawn(move || {
        let mut buffer = [0u8; 2048];
        while !stop.load(Ordering::SeqCst) {
            if let Ok((len, from)) = socket.recv_from(&mut buffer) {
                let now = started.elapsed().as_millis() as u64 / u64::from(TICK_MS);
                if let Some(reply) = serving.lock().unwrap().handle(now, from, &buffer[..len]) {
                    let _ = socket.send_to(&reply, from);
                }
            }
        }
    });
    (address, mote)
}

#[test]
fn a_call_to_a_silent_mote_stays_pending_through_its_retransmissions_and_never_stalls_a_poll() {
    let silent = UdpSocket::bind(LOOPBACK).unwrap(); // takes datagrams, answers none
    let config = ClientConfig { ack_timeout_ms: 60, max_retransmit: 2, ..ClientConfig::default() };
    let mut link = link_to(silent.local_addr().unwrap(), config);
    let (answer, took, longest_poll) = poll_until_ready(link.read(BeaconId(0)));
    assert_eq!(answer, Err(LinkError::NoReply));
    // 60 + 120 + 240 ms at least (RFC 7252's doubling), while every poll came back at once.
    assert!(took >= Duration::from_millis(420), "given up after {took:?}");
    assert!(longest_poll < Duration::from_millis(20), "a poll took {longest_poll:?}");
    let stats = link.finish(Duration::from_secs(1)).expect("the radio was idle");
    assert_eq!((stats.exchanges, stats.datagrams, stats.no_replies), (1, 3, 1));
}

#[test]
fn against_a_mote_the_link_reads_writes_and_locks_renews_the_lease_while_idle_and_lets_go_at_the_end() {
    let stop = Arc::new(AtomicBool::new(false));
    let (address, mote) = serve_mote(Arc::clone(&stop));
    let config = ClientConfig { ack_timeout_ms: 200, lease: 25, ..ClientConfig::default() };
    let mut link = link_to(address, config);
    let (reading, _, _) = poll_until_ready(link.read(BeaconId(0)));
    let reading = reading.unwrap();
    assert_eq!((reading.status, reading.version, reading.lock), (Status::Deployed, 0, None));
    assert_eq!(link.readings().borrow().get(&BeaconId(0)), Some(&reading), "kept for telemetry");
    let written = Pheromones { foraging: 0.5, ferrying: 0.25, wandering: -1.0 };
    assert_eq!(poll_until_ready(link.write_pheromones(BeaconId(0), written, 0)).0, Ok(()));
    assert_eq!(poll_until_ready(link.lock(BeaconId(0))).0, Ok(true));
    // A lease of 25 ticks is 500 ms: a second idle is two leases, kept by renewals alone.
    thread::sleep(Duration::from_secs(1));
    let (after, _, _) = poll_until_ready(link.read(BeaconId(0)));
    let after = after.unwrap();
    assert_eq!((after.pheromones, after.lock), (written, Some(RobotId(7))));
    assert_eq!(mote.lock().unwrap().state().memory().lock_holder(), Some(RobotId(7)));
    // Stopping, the robot releases the lock it holds rather than have the beacon wait.
    let stats = link.finish(Duration::from_secs(2)).expect("the radio was idle");
    assert_eq!(mote.lock().unwrap().state().memory().lock_holder(), None);
    assert!(stats.renewals >= 2, "{stats:?}");
    assert_eq!((stats.no_replies, stats.leases_lost), (0, 0), "{stats:?}");
    stop.store(true, Ordering::SeqCst);
}
