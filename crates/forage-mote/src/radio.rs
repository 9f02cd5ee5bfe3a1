//! A simulated radio between robots and motes, with seeded faults, in virtual time.
//!
//! Every datagram, robot to mote and mote to robot, is lost with probability `loss`,
//! otherwise sent once more with probability `duplication`, and each copy arrives after a
//! delay drawn uniformly from `[0, max_delay_ms]`, so copies overtake each other
//! (reordering). Time is virtual: a robot that waits for an answer moves the radio's clock
//! to the next arrival or to the end of its wait, whichever is first, so a campaign of
//! thousands of exchanges takes no wall time and a run is a pure function of its seed.
//!
//! The motes sit behind a [`Wire`], which hands one datagram to one mote and returns its
//! answer: [`LocalMotes`] calls [`Mote::handle`] in this process; the `host` feature's
//! UDP wire sends it over a socket to a mote thread and waits for the reply.

use std::cmp::Reverse;
use std::collections::{BinaryHeap, VecDeque};
use std::net::{Ipv4Addr, SocketAddr, SocketAddrV4};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex, MutexGuard};

use forage_core::beacon::{BeaconId, Tick};
use forage_core::rand_with;
use rand::Rng;
use rand_chacha::ChaCha8Rng;

use crate::client::Transport;
use crate::Mote;
use crate::timing::EXCHANGE_LIFETIME_MS;

/// The faults the radio injects.
#[derive(Clone, Copy, Debug, PartialEq, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Faults {
    /// Probability that a datagram is lost, in [0, 1).
    pub loss: f64,
    /// Probability that a datagram that got through arrives twice, in [0, 1].
    pub duplication: f64,
    /// Longest delay of a datagram, in ms; delays are uniform from 0.
    pub max_delay_ms: u32,
}

impl Faults {
    /// A perfect radio: everything arrives at once, once, in order.
    pub const NONE: Faults = Faults { loss: 0.0, duplication: 0.0, max_delay_ms: 0 };

    /// These faults, or what is wrong with them.
    pub fn checked(self) -> Result<Faults, String> {
        if !(0.0..1.0).contains(&self.loss) {
            return Err(format!("loss {} is not a probability below 1", self.loss));
        }
        if !(0.0..=1.0).contains(&self.duplication) {
            return Err(format!("duplication {} is not a probability", self.duplication));
        }
        if self.max_delay_ms > EXCHANGE_LIFETIME_MS {
            // A copy that late would pass the motes' duplicate table as a new request, and
            // no exchange could end in time: a campaign would wait for ever.
            return Err(format!(
                "delay {} ms is longer than the exchange lifetime ({EXCHANGE_LIFETIME_MS} ms, RFC 7252)",
                self.max_delay_ms
            ));
        }
        Ok(self)
    }
}

/// How one datagram reaches one mote.
pub trait Wire {
    /// Hand `datagram` from robot `robot` to `beacon`'s mote at beacon tick `now`; the
    /// mote's answer, if it gives one.
    fn deliver(&mut self, now: Tick, robot: u32, beacon: BeaconId, datagram: &[u8]) -> Option<Vec<u8>>;
}

/// Motes in this process, indexed by beacon id. Robot `i` sends from [`robot_address`]`(i)`.
#[derive(Debug)]
pub struct LocalMotes(pub Vec<Mote>);

impl Wire for LocalMotes {
    fn deliver(&mut self, now: Tick, robot: u32, beacon: BeaconId, datagram: &[u8]) -> Option<Vec<u8>> {
        self.0.get_mut(beacon.0 as usize)?.handle(now, robot_address(robot), datagram)
    }
}

/// The address robot `robot` sends from on a [`LocalMotes`] wire (10.0.0.0/8, port 5683).
pub fn robot_address(robot: u32) -> SocketAddr {
    let [_, a, b, c] = robot.to_be_bytes();
    SocketAddr::V4(SocketAddrV4::new(Ipv4Addr::new(10, a, b, c), 5683))
}

/// Where the beacons' clock comes from.
#[derive(Clone, Debug)]
pub enum BeaconClock {
    /// From the radio's virtual milliseconds, `tick_ms` a tick.
    Virtual {
        /// Length of a tick in virtual ms.
        tick_ms: u32,
    },
    /// Set from outside (hardware in the loop: the simulation's step).
    Shared(Arc<AtomicU64>),
}

/// What went over the radio.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize)]
pub struct RadioStats {
    /// Datagrams handed to the radio.
    pub sent: u64,
    /// Of those, lost.
    pub lost: u64,
    /// Extra copies delivered.
    pub duplicated: u64,
}

#[derive(Debug, PartialEq, Eq, PartialOrd, Ord)]
struct InFlight {
    at_ms: u64,
    /// Sending order, so datagrams due at the same time arrive in the order sent.
    sequence: u64,
    robot: u32,
    beacon: BeaconId,
    to_mote: bool,
    bytes: Vec<u8>,
}

/// The radio: datagrams in flight, the robots' inboxes, the clock.
#[derive(Debug)]
pub struct Radio<W> {
    wire: W,
    faults: Faults,
    clock: BeaconClock,
    rng: ChaCha8Rng,
    now_ms: u64,
    sequence: u64,
    in_flight: BinaryHeap<Reverse<InFlight>>,
    inboxes: Vec<VecDeque<(BeaconId, Vec<u8>)>>,
    stats: RadioStats,
}

/// A radio shared by the robots' transports.
pub type SharedRadio<W> = Arc<Mutex<Radio<W>>>;

impl<W: Wire> Radio<W> {
    /// A radio for `robots` robots in front of `wire`, faults drawn from `rng`.
    pub fn shared(wire: W, robots: u32, faults: Faults, clock: BeaconClock, rng: ChaCha8Rng) -> SharedRadio<W> {
        Arc::new(Mutex::new(Radio {
            wire,
            faults,
            clock,
            rng,
            now_ms: 0,
            sequence: 0,
            in_flight: BinaryHeap::new(),
            inboxes: (0..robots).map(|_| VecDeque::new()).collect(),
            stats: RadioStats::default(),
        }))
    }

    /// Robot `robot`'s end of the radio (robots are numbered from 0; a port past them
    /// hears nothing, a clock to wait on).
    pub fn port(radio: &SharedRadio<W>, robot: u32) -> RadioPort<W> {
        RadioPort { radio: Arc::clone(radio), robot }
    }

    /// Deliver every datagram still in flight, whenever due, and drop the answers nobody
    /// waits for: after this no delayed copy of an earlier exchange is left to arrive
    /// later. With the beacons' clock outside the radio (hardware in the loop) call it
    /// each step, or a copy could outlive the beacons' duplicate table.
    pub fn settle(&mut self) {
        while let Some(Reverse(next)) = self.in_flight.peek() {
            let until = next.at_ms;
            let _ = self.run_until(u32::MAX, until);
        }
        self.inboxes.iter_mut().for_each(VecDeque::clear);
    }

    /// What went over the radio so far.
    pub fn stats(&self) -> RadioStats {
        self.stats
    }

    /// The radio's clock in virtual ms.
    pub fn now_ms(&self) -> u64 {
        self.now_ms
    }

    /// The motes' side, for checks after a campaign.
    pub fn wire(&mut self) -> &mut W {
        &mut self.wire
    }

    /// The beacons' clock now.
    pub fn beacon_now(&self) -> Tick {
        match &self.clock {
            BeaconClock::Virtual { tick_ms } => self.now_ms / u64::from((*tick_ms).max(1)),
            BeaconClock::Shared(tick) => tick.load(Ordering::SeqCst),
        }
    }

    fn transmit(&mut self, robot: u32, beacon: BeaconId, to_mote: bool, bytes: Vec<u8>) {
        self.stats.sent += 1;
        if rand_with(&mut self.rng, self.faults.loss) {
            self.stats.lost += 1;
            return;
        }
        let copies = if rand_with(&mut self.rng, self.faults.duplication) { 2 } else { 1 };
        self.stats.duplicated += copies - 1;
        for _ in 0..copies {
            let at_ms = self.now_ms + u64::from(self.rng.random_range(0..=self.faults.max_delay_ms));
            self.sequence += 1;
            let datagram = InFlight { at_ms, sequence: self.sequence, robot, beacon, to_mote, bytes: bytes.clone() };
            self.in_flight.push(Reverse(datagram));
        }
    }

    /// Run the radio until a datagram for `robot` arrives or the clock reads `until_ms`.
    fn run_until(&mut self, robot: u32, until_ms: u64) -> Option<(BeaconId, Vec<u8>)> {
        loop {
            if let Some(arrived) = self.inboxes.get_mut(robot as usize).and_then(VecDeque::pop_front) {
                return Some(arrived);
            }
            let due = self.in_flight.peek().is_some_and(|Reverse(next)| next.at_ms <= until_ms);
            if !due {
                self.now_ms = self.now_ms.max(until_ms);
                return None;
            }
            let Reverse(datagram) = self.in_flight.pop().expect("peeked");
            self.now_ms = self.now_ms.max(datagram.at_ms);
            if datagram.to_mote {
                let now = self.beacon_now();
                if let Some(answer) = self.wire.deliver(now, datagram.robot, datagram.beacon, &datagram.bytes) {
                    self.transmit(datagram.robot, datagram.beacon, false, answer);
                }
            } else if let Some(inbox) = self.inboxes.get_mut(datagram.robot as usize) {
                inbox.push_back((datagram.beacon, datagram.bytes));
            }
        }
    }
}

/// One robot's [`Transport`] on a shared [`Radio`].
#[derive(Debug)]
pub struct RadioPort<W> {
    radio: SharedRadio<W>,
    robot: u32,
}

impl<W> RadioPort<W> {
    fn open(&self) -> MutexGuard<'_, Radio<W>> {
        self.radio.lock().expect("radio poisoned by an earlier panic")
    }
}

impl<W: Wire> Transport for RadioPort<W> {
    fn send(&mut self, beacon: BeaconId, datagram: &[u8]) {
        let robot = self.robot;
        self.open().transmit(robot, beacon, true, datagram.to_vec());
    }
    fn receive(&mut self, until_ms: u64) -> Option<(BeaconId, Vec<u8>)> {
        let robot = self.robot;
        self.open().run_until(robot, until_ms)
    }
    fn now_ms(&self) -> u64 {
        self.open().now_ms
    }
    fn beacon_now(&self) -> Tick {
        self.open().beacon_now()
    }
}
