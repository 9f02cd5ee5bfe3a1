//! Hardware in the loop: the robots' bodies stay simulated (forage-sim) while every
//! beacon's memory lives in a mote (forage-mote) on a UDP socket of this machine, and each
//! robot's controller reaches the motes through its own [`MoteLink`], the link a real
//! robot uses, over a [`Radio`] that can inject seeded faults.
//!
//! Lock-step (D47): the motes take their clock from the simulation's step, and a link call
//! returns only once its exchange is over (answered or given up), so the simulation never
//! runs ahead of the network. With no faults a run is the in-process run, byte for byte;
//! with faults it is still a pure function of the scenario, the seed and the faults.
//! Exchanges take no simulated time: the radio's retransmission timeouts run on its own
//! virtual clock.

use std::cell::RefCell;
use std::fmt;
use std::io;
use std::net::{IpAddr, Ipv4Addr, SocketAddr};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use forage_core::beacon::{BeaconId, BeaconMemory, Pheromones, RobotId, Status, Tick};
use forage_core::{rng_stream, Controller};
use forage_mote::client::{ClientConfig, LinkStats, MoteLink};
use forage_mote::host::{Clock, Host, HostConfig, Running};
use forage_mote::wire::UdpWire;
use forage_mote::radio::{BeaconClock, Faults, Radio, RadioPort, RadioStats, SharedRadio};
use forage_mote::codec::{Auth, KEY_LEN};
use forage_mote::{Mote, MoteConfig};
use forage_sim::world::RemoteBeacons;
use forage_sim::{Scenario, SetupError, Simulation, World};
use rand::Rng;

/// How the beacons are put on the network. Deserialized as it is from the Python
/// binding's `Network` (what is not given is the default's).
#[derive(Clone, Copy, Debug, PartialEq, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct NetworkOptions {
    /// Faults of the radio between robots and motes.
    pub faults: Faults,
    /// The paper's double send.
    pub double_send: bool,
    /// Where the motes and the robots' sockets listen.
    pub ip: IpAddr,
    /// The swarm key: the motes check tags and the robots sign (docs/protocol.md section 9).
    pub key: Option<[u8; KEY_LEN]>,
}

impl Default for NetworkOptions {
    /// A perfect radio on loopback, no double send.
    fn default() -> Self {
        NetworkOptions { faults: Faults::NONE, double_send: false, ip: IpAddr::V4(Ipv4Addr::LOCALHOST), key: None }
    }
}

/// Why a run with beacons on the network could not start.
#[derive(Debug, thiserror::Error)]
pub enum NetworkError {
    /// The scenario cannot be set up (as for an in-process run).
    #[error("{0}")]
    Setup(#[from] SetupError),
    /// The scenario asks for something the network replaces.
    #[error("{0}")]
    Scenario(String),
    /// A socket or thread could not be had.
    #[error("{0}")]
    Io(#[from] io::Error),
}

/// What went over the network in a run.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize)]
pub struct NetworkStats {
    /// The radio's figures (datagrams sent, lost, duplicated, delivered).
    pub radio: RadioStats,
    /// All robots' links, summed (exchanges, retransmissions, no replies, leases); the
    /// motes' broadcasts are in the radio's figures, not here.
    pub links: LinkStats,
}

/// The motes of a run, their host threads, the radio and every robot's link.
pub struct BeaconsOnNetwork {
    clock: Arc<AtomicU64>,
    motes: Vec<Arc<Mutex<Mote>>>,
    addresses: Vec<SocketAddr>,
    radio: SharedRadio<UdpWire>,
    links: Vec<MoteLink<RadioPort<UdpWire>>>,
    /// The motes' own radio, for mote-to-mote exchange (D56): the world decides who hears
    /// a broadcast, and this link delivers it to each hearer's mote as `POST /b/offer`.
    broadcasts: NetworkLink,
    running: Mutex<Option<Running>>,
}

/// Link type of a robot on the network.
type NetworkLink = MoteLink<RadioPort<UdpWire>>;

/// Set up `scenario` with `seed` with its beacons on the network: the simulation, and the
/// network to ask for figures (dropping both stops the motes).
pub fn simulation(
    scenario: &Scenario,
    seed: u64,
    options: &NetworkOptions,
) -> Result<(Simulation, Arc<BeaconsOnNetwork>), NetworkError> {
    if scenario.probabilities.p_unreliable > 0.0 {
        // D48: the radio's faults are the unreliability on the network.
        return Err(NetworkError::Scenario(format!(
            "probabilities.p_unreliable = {}: with the beacons on the network the radio is real; \
             give its faults (loss, duplication, delay) instead",
            scenario.probabilities.p_unreliable
        )));
    }
    let faults = options.faults.checked().map_err(NetworkError::Scenario)?;
    let network: RefCell<Option<Arc<BeaconsOnNetwork>>> = RefCell::new(None);
    let simulation = Simulation::with_remote_beacons(
        scenario,
        seed,
        |world| {
            let started = Arc::new(BeaconsOnNetwork::start(world, scenario, seed, faults, options)?);
            *network.borrow_mut() = Some(Arc::clone(&started));
            Ok::<Arc<dyn RemoteBeacons>, NetworkError>(started)
        },
        |robot| {
            let link: NetworkLink = network.borrow().as_ref().expect("connected first").links[robot.id.0 as usize].clone();
            let mut controller = Controller::new(robot.id, robot.params, robot.rng, robot.body, link);
            Box::pin(async move { controller.top_level().await })
        },
    )?;
    let network = network.into_inner().expect("connected");
    Ok((simulation, network))
}

impl BeaconsOnNetwork {
    fn start(world: &World, scenario: &Scenario, seed: u64, faults: Faults, options: &NetworkOptions) -> Result<Self, NetworkError> {
        let beacons = &world.beacons.list;
        let robots = world.robots.len() as u32;
        let config = world.constants.beacon;
        // Streams 0 (world) and 1..=robots (controllers) are the simulation's.
        let mut draws = rng_stream(seed, u64::from(robots) + 2);
        let motes: Vec<Arc<Mutex<Mote>>> = (0..beacons.len())
            .map(|id| {
                let beacon = BeaconId(id as u32);
                let mut mote = MoteConfig::new(beacon, beacons[id].kind, config);
                mote.first_message_id = draws.random();
                mote.auth = options.key.map(Auth::new);
                Arc::new(Mutex::new(Mote::new(mote, world.beacons.memory(beacon))))
            })
            .collect();
        let host = Host::bind(HostConfig {
            count: motes.len() as u32,
            base: SocketAddr::new(options.ip, 0),
            beacon: config,
            ..HostConfig::default()
        })?;
        let addresses = host.addresses()?;
        let clock = Arc::new(AtomicU64::new(world.step));
        let running = host.spawn_motes(motes.clone(), Clock::Shared(Arc::clone(&clock)), Arc::new(AtomicBool::new(false)), None)?;
        // A live mote on this machine answers in microseconds; ten seconds means it is gone
        // (waiting less would make a loaded machine's run depend on its load). One socket a
        // robot, and one last for the motes' broadcasts.
        let wire = UdpWire::bind(options.ip, robots + 1, addresses.clone(), Duration::from_secs(10))?;
        let radio = Radio::shared(wire, robots + 1, faults, BeaconClock::Shared(Arc::clone(&clock)), rng_stream(seed, u64::from(robots) + 1));
        let client = ClientConfig {
            double_send: options.double_send,
            // D50: leases as long as the disuse period; the link renews them at half.
            lease: scenario.beacons.disuse_period,
            key: options.key,
            ..ClientConfig::default()
        };
        let links = (0..robots).map(|i| MoteLink::new(RobotId(i), Radio::port(&radio, i), client, draws.random())).collect();
        // It takes no lock, so the id it would lock as is no robot's; drawn last, so that the
        // robots' links are seeded as before.
        let broadcasts = MoteLink::new(RobotId(robots), Radio::port(&radio, robots), client, draws.random());
        Ok(BeaconsOnNetwork { clock, motes, addresses, radio, links, broadcasts, running: Mutex::new(Some(running)) })
    }

    /// The motes' addresses, in beacon id order.
    pub fn addresses(&self) -> &[SocketAddr] {
        &self.addresses
    }

    /// What went over the network so far.
    pub fn stats(&self) -> NetworkStats {
        let radio = self.radio.lock().expect("radio poisoned by an earlier panic").stats();
        NetworkStats { radio, links: self.links.iter().map(MoteLink::stats).sum() }
    }

    fn mote(&self, beacon: BeaconId) -> std::sync::MutexGuard<'_, Mote> {
        self.motes[beacon.0 as usize].lock().expect("a mote poisoned by an earlier panic")
    }
}

impl RemoteBeacons for BeaconsOnNetwork {
    fn tick(&self, now: Tick) {
        // Nothing sent in an earlier step arrives later: the motes' duplicate tables count
        // steps, and a copy held back for many would be taken for a new request.
        self.radio.lock().expect("radio poisoned by an earlier panic").settle();
        self.clock.store(now, Ordering::SeqCst);
        for link in &self.links {
            link.maintain();
        }
    }

    fn memory(&self, beacon: BeaconId) -> BeaconMemory {
        // An ended lease frees the lock now, as the mote's next request would notice.
        let mut mote = self.mote(beacon);
        mote.state_mut().read(self.clock.load(Ordering::SeqCst));
        mote.state().memory().clone()
    }

    fn retire(&self, beacon: BeaconId, now: Tick) {
        // D49: the dispenser resets the beacon by hand, whoever's lease is running (as the
        // in-process dispenser does).
        let mut mote = self.mote(beacon);
        let state = mote.state_mut();
        let fence = state.read(now).1.map(|lease| lease.fence);
        let _ = state.set_status(now, Status::Inactive, fence, None);
    }

    fn remove(&self, beacon: BeaconId) {
        self.radio.lock().expect("radio poisoned by an earlier panic").wire().silence(beacon);
    }

    fn offer(&self, beacon: BeaconId, offer: Pheromones) -> bool {
        // An offer unanswered on the radio counts as no change (with faults the mote may
        // have taken it and its answer been lost: `exchange_updates` then counts short).
        self.broadcasts.offer(beacon, offer).unwrap_or(false)
    }
}

impl fmt::Debug for BeaconsOnNetwork {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("BeaconsOnNetwork").field("motes", &self.addresses).field("step", &self.clock).finish_non_exhaustive()
    }
}

impl Drop for BeaconsOnNetwork {
    fn drop(&mut self) {
        if let Some(running) = self.running.lock().ok().and_then(|mut running| running.take()) {
            running.stop();
            let _ = running.join();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use forage_sim::fixtures::{defaults, validation};

    fn in_process(scenario: &Scenario, seed: u64) -> Simulation {
        let mut simulation = Simulation::new(scenario, seed).unwrap();
        simulation.run_to_end();
        simulation
    }

    fn memories(simulation: &Simulation) -> Vec<BeaconMemory> {
        let beacons = &simulation.world().beacons;
        (0..beacons.list.len() as u32).map(|id| beacons.memory(BeaconId(id))).collect()
    }

    /// `mote serve` serves its motes on the host's defaults, with no scenario, and a link
    /// leases as long as the disuse period by default (D50): both are the paper's (D1, D22).
    #[test]
    fn the_host_and_link_defaults_are_the_papers_beacon_defaults() {
        let beacons = defaults().beacons;
        let host = HostConfig::default().beacon;
        assert_eq!((host.decay, host.disuse_period), (beacons.decay, beacons.disuse_period));
        assert_eq!(ClientConfig::default().lease, beacons.disuse_period);
    }

    #[test]
    fn validation_with_8_robots_on_the_network_is_the_in_process_run() {
        let scenario = validation();
        let expected = in_process(&scenario, 1);
        let (mut simulation, network) = simulation(&scenario, 1, &NetworkOptions::default()).unwrap();
        simulation.run_to_end();
        assert_eq!(simulation.measurements(), expected.measurements());
        assert_eq!(memories(&simulation), memories(&expected), "every beacon's memory, version and all");
        let stats = network.stats();
        assert!(stats.links.exchanges > 1_000, "the controllers talked to the motes: {stats:?}");
        assert_eq!((stats.links.no_replies, stats.links.leases_lost, stats.radio.lost), (0, 0, 0));
    }

    #[test]
    fn deploying_and_carrying_beacons_over_the_network_matches_in_process() {
        // The defaults deploy beacons from the dispenser: locks held while carrying,
        // renewals, deploys, returns to the dispenser.
        let mut scenario = defaults();
        scenario.robots.count = 20;
        scenario.steps = 4_000;
        let expected = in_process(&scenario, 3);
        let (mut simulation, network) = simulation(&scenario, 3, &NetworkOptions::default()).unwrap();
        simulation.run_to_end();
        assert_eq!(simulation.measurements(), expected.measurements());
        assert_eq!(memories(&simulation), memories(&expected));
        assert!(expected.measurements().last().unwrap().beacons_deployed > 5, "the run deployed beacons");
        assert!(network.stats().links.renewals > 0, "{:?}", network.stats());
    }

    #[test]
    fn faults_degrade_the_run_and_it_stays_a_function_of_its_seed() {
        let scenario = validation();
        let lossy = NetworkOptions { faults: Faults { loss: 0.6, duplication: 0.2, max_delay_ms: 500 }, ..NetworkOptions::default() };
        let run = |seed| {
            let (mut simulation, network) = simulation(&scenario, seed, &lossy).unwrap();
            simulation.run_to_end();
            (simulation.measurements().to_vec(), network.stats())
        };
        let (first, stats) = run(1);
        assert_eq!(first, run(1).0, "same scenario, seed and faults: same run");
        assert!(stats.radio.lost > 0 && stats.links.no_replies > 0, "{stats:?}");
        let pellets = |rows: &[forage_sim::Measurement]| rows.last().unwrap().pellets_delivered;
        let perfect: u64 = (1..=4).map(|seed| pellets(in_process(&scenario, seed).measurements())).sum();
        let faulty: u64 = (1..=4).map(|seed| pellets(&run(seed).0)).sum();
        assert!(2 * faulty <= perfect, "60% loss should cost at least half the pellets: {faulty} of {perfect}");
    }

    #[test]
    fn with_a_swarm_key_every_robot_signs_and_the_run_is_unchanged() {
        let scenario = validation();
        let options = NetworkOptions { key: Some([9; KEY_LEN]), ..NetworkOptions::default() };
        let (mut simulation, network) = simulation(&scenario, 2, &options).unwrap();
        simulation.run_to_end();
        assert_eq!(simulation.measurements(), in_process(&scenario, 2).measurements());
        assert_eq!(network.stats().links.no_replies, 0, "no request was refused");
    }

    #[test]
    fn motes_exchanging_over_the_network_is_the_in_process_run() {
        // D56: every offer a mote's broadcast makes goes to the hearer's mote as POST /b/offer,
        // signed with the swarm key; and lost offers (exchange.loss) are the world's draws.
        let mut scenario = defaults();
        scenario.robots.count = 20;
        scenario.steps = 3_000;
        scenario.exchange = forage_sim::scenario::ExchangeSpec { period: 5, range: 20.0, loss: 0.2, budget: 0 };
        let expected = in_process(&scenario, 4);
        let options = NetworkOptions { key: Some([3; KEY_LEN]), ..NetworkOptions::default() };
        let (mut simulation, network) = simulation(&scenario, 4, &options).unwrap();
        simulation.run_to_end();
        assert_eq!(simulation.measurements(), expected.measurements());
        assert_eq!(memories(&simulation), memories(&expected), "every beacon's memory, version and all");
        let (radio, expected_radio) = (simulation.world().radio, expected.world().radio);
        assert_eq!((radio.mote_broadcasts, radio.exchange_updates), (expected_radio.mote_broadcasts, expected_radio.exchange_updates));
        assert!(expected_radio.exchange_updates > 100, "the motes changed each other's pheromones: {expected_radio:?}");
        assert_eq!(network.stats().radio.lost, 0);
    }

    #[test]
    fn unreliable_motes_are_the_radios_business_on_the_network() {
        let mut scenario = validation();
        scenario.probabilities.p_unreliable = 0.1;
        let Err(error) = simulation(&scenario, 1, &NetworkOptions::default()) else { panic!("p_unreliable was accepted") };
        assert!(error.to_string().contains("p_unreliable = 0.1"), "{error}");
    }
}
