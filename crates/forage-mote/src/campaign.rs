//! A fault campaign: many robots contend for a few beacons over a faulty [`Radio`], each
//! round taking a lock, writing the pheromones under it and releasing it, while checks
//! watch for what the protocol promises never happens:
//!
//! - two robots that both believe they hold one lock (or one that believes it and is not
//!   the beacon's lease holder under its token);
//! - a pheromone write applied twice, or acknowledged and never applied;
//! - a call that does not return (every wait is bounded, so the campaign ends).
//!
//! Half the rounds are the paper's update of a beacon the robot does not hold: read now,
//! write later, so the compare-and-set meets writes that crossed.
//!
//! The robots are [`MoteLink`]s, the controller's own link; the motes are [`Mote`]s. A
//! scheduler picks a random robot for each next step, so one robot's lock, write and
//! release interleave with others', and datagrams delayed or duplicated in one exchange
//! arrive in later ones. Everything is drawn from the seed: a campaign is reproducible.

use forage_core::beacon::{BeaconConfig, BeaconId, BeaconKind, BeaconMemory, BeaconReading, LinkError, Pheromones, RobotId, Status, Tick};
use forage_core::{rand_with, rng_stream, BeaconLink};
use rand::Rng;

use crate::client::{complete, ClientConfig, HeldLock, LinkStats, MoteLink};
use crate::codec::{decode_request, Request};
use crate::radio::{BeaconClock, Faults, LocalMotes, Radio, RadioPort, RadioStats, SharedRadio, Wire};
use crate::{Mote, MoteConfig};

/// What a campaign runs.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CampaignConfig {
    /// Robots contending.
    pub robots: u32,
    /// Beacons they contend for.
    pub beacons: u32,
    /// The campaign ends after this many granted locks.
    pub rounds: u64,
    /// The radio's faults.
    pub faults: Faults,
    /// Every robot's link.
    pub client: ClientConfig,
    /// One beacon tick in virtual ms.
    pub tick_ms: u32,
    /// Draws the faults, the schedule, and every robot's choices.
    pub seed: u64,
}

impl Default for CampaignConfig {
    /// 8 robots, 3 beacons, 10,000 rounds, 40% loss, 20% duplication, delays up to 40 ms
    /// (so copies overtake each other), a first timeout of 50 ms and leases of 40 ticks
    /// of 10 ms: a lease can run out while its holder's messages are being lost.
    fn default() -> Self {
        CampaignConfig {
            robots: 8,
            beacons: 3,
            rounds: 10_000,
            faults: Faults { loss: 0.4, duplication: 0.2, max_delay_ms: 40 },
            client: ClientConfig { ack_timeout_ms: 50, lease: 40, ..ClientConfig::default() },
            tick_ms: 10,
            seed: 1,
        }
    }
}

/// What a campaign saw.
#[derive(Clone, Debug, Default, PartialEq, serde::Serialize)]
pub struct CampaignReport {
    /// Lock requests made (rounds started).
    pub lock_requests: u64,
    /// Locks granted (rounds completed to the lock).
    pub locks_granted: u64,
    /// Lock requests refused because another robot held the lock.
    pub locks_refused: u64,
    /// Pheromone writes acknowledged to the robot.
    pub writes_acknowledged: u64,
    /// Pheromone writes that changed a beacon.
    pub writes_applied: u64,
    /// Writes refused as stale (4.12).
    pub writes_refused: u64,
    /// Times two robots believed they held the same lock.
    pub double_holders: u64,
    /// Times a robot believed it held a lock the beacon gave to nobody, or to another.
    pub false_holders: u64,
    /// Writes applied more than once.
    pub writes_applied_twice: u64,
    /// Writes acknowledged and not applied.
    pub acknowledged_writes_lost: u64,
    /// Beacons whose pheromones do not count the writes applied to them.
    pub beacons_miscounted: u64,
    /// The longest one robot step took, in virtual ms.
    pub longest_step_ms: u64,
    /// Virtual time the campaign took, in ms.
    pub virtual_ms: u64,
    /// The radio's figures.
    pub radio: RadioStats,
    /// All robots' link figures, summed.
    pub links: LinkStats,
}

impl CampaignReport {
    /// True when no promise was broken.
    pub fn holds(&self) -> bool {
        self.double_holders == 0
            && self.false_holders == 0
            && self.writes_applied_twice == 0
            && self.acknowledged_writes_lost == 0
            && self.beacons_miscounted == 0
    }
}

/// The motes, with a record of which write (by the id it carries) changed which beacon.
#[derive(Debug)]
struct RecordingMotes {
    motes: LocalMotes,
    /// (beacon, write id) of every write that changed a beacon, in order.
    applied: Vec<(u32, u64)>,
}

impl Wire for RecordingMotes {
    fn deliver(&mut self, now: Tick, robot: u32, beacon: BeaconId, datagram: &[u8]) -> Option<Vec<u8>> {
        // A write applied when it moved the version. A lease ending moves it too, so let
        // the beacon notice an ended lease first, as the request would.
        let version = |motes: &mut LocalMotes| motes.0.get_mut(beacon.0 as usize).map(|mote| mote.state_mut().read(now).0.version);
        let before = version(&mut self.motes);
        let answer = self.motes.deliver(now, robot, beacon, datagram);
        if let Ok(Request::WritePheromones { pheromones, .. }) = decode_request(datagram, None).map(|message| message.request) {
            if version(&mut self.motes) != before {
                self.applied.push((beacon.0, write_id(pheromones)));
            }
        }
        answer
    }
}

// Each write carries its id in the wandering pheromone (exact in an f64 below 2^53).
fn write_id(pheromones: Pheromones) -> u64 {
    -pheromones.wandering as u64
}

#[derive(Clone, Copy, Debug, PartialEq)]
enum Stage {
    Idle,
    /// Locked: read and write under the lock.
    Write(BeaconId),
    Release(BeaconId),
    /// The paper's update of a beacon one does not hold: write what was read, later.
    Update(BeaconId, BeaconReading),
}

struct Robot {
    link: MoteLink<RadioPort<RecordingMotes>>,
    stage: Stage,
}

/// Run a campaign.
pub fn run(config: &CampaignConfig) -> CampaignReport {
    run_until(config, || false)
}

/// Run a campaign, or as much of it as passes before `stop` says so (it is asked every
/// thousand robot steps).
pub fn run_until(config: &CampaignConfig, mut stop: impl FnMut() -> bool) -> CampaignReport {
    // No decay and no disuse: the foraging pheromone counts the writes applied.
    let beacon = BeaconConfig { decay: 1.0, disuse_period: 1_000_000 };
    let motes = (0..config.beacons)
        .map(|id| {
            let mut mote = MoteConfig::new(BeaconId(id), BeaconKind::Regular, beacon);
            mote.tick_ms = config.tick_ms;
            Mote::new(mote, BeaconMemory::new(Status::Deployed, Pheromones::default(), 0))
        })
        .collect();
    let wire = RecordingMotes { motes: LocalMotes(motes), applied: Vec::new() };
    let clock = BeaconClock::Virtual { tick_ms: config.tick_ms };
    let radio: SharedRadio<RecordingMotes> = Radio::shared(wire, config.robots, config.faults, clock, rng_stream(config.seed, 0));
    let mut rng = rng_stream(config.seed, 1); // the schedule and the robots' choices
    let mut robots: Vec<Robot> = (0..config.robots)
        .map(|i| Robot {
            link: MoteLink::new(RobotId(i), Radio::port(&radio, i), config.client, rng.random()),
            stage: Stage::Idle,
        })
        .collect();
    let mut report = CampaignReport::default();
    let mut acknowledged: Vec<(u32, u64)> = Vec::new();
    let mut next_write = 1u64;
    let clock_ms = || radio.lock().expect("radio").now_ms();
    let mut steps = 0u64;
    while report.locks_granted < config.rounds && !(steps % 1000 == 0 && steps > 0 && stop()) {
        steps += 1;
        let started = clock_ms();
        let robot = &mut robots[rng.random_range(0..config.robots as usize)];
        robot.stage = match robot.stage {
            Stage::Idle if rand_with(&mut rng, 0.5) => {
                let beacon = BeaconId(rng.random_range(0..config.beacons));
                match complete(robot.link.read(beacon)) {
                    Ok(reading) => Stage::Update(beacon, reading),
                    Err(_) => Stage::Idle,
                }
            }
            Stage::Update(beacon, reading) => {
                write(&robot.link, beacon, reading, &mut next_write, &mut acknowledged, &mut report);
                Stage::Idle
            }
            Stage::Idle => {
                let beacon = BeaconId(rng.random_range(0..config.beacons));
                report.lock_requests += 1;
                match complete(robot.link.lock(beacon)) {
                    Ok(true) => {
                        report.locks_granted += 1;
                        Stage::Write(beacon)
                    }
                    Ok(false) => {
                        report.locks_refused += 1;
                        Stage::Idle
                    }
                    Err(_) => Stage::Idle,
                }
            }
            Stage::Write(beacon) => {
                if let Ok(reading) = complete(robot.link.read(beacon)) {
                    write(&robot.link, beacon, reading, &mut next_write, &mut acknowledged, &mut report);
                }
                Stage::Release(beacon)
            }
            Stage::Release(beacon) => {
                let _ = complete(robot.link.unlock(beacon));
                Stage::Idle
            }
        };
        report.longest_step_ms = report.longest_step_ms.max(clock_ms() - started);
        check_holders(&radio, &robots, &mut report);
    }
    let mut radio = radio.lock().expect("radio");
    let now = radio.beacon_now();
    report.virtual_ms = radio.now_ms();
    report.radio = radio.stats();
    let wire = radio.wire();
    report.writes_acknowledged = acknowledged.len() as u64;
    report.writes_applied = wire.applied.len() as u64;
    let mut applied = wire.applied.clone();
    applied.sort_unstable();
    report.writes_applied_twice = applied.windows(2).filter(|pair| pair[0] == pair[1]).count() as u64;
    report.acknowledged_writes_lost = acknowledged.iter().filter(|write| applied.binary_search(write).is_err()).count() as u64;
    for (id, mote) in wire.motes.0.iter().enumerate() {
        let count = applied.iter().filter(|(beacon, _)| *beacon == id as u32).count() as f64;
        if mote.state().clone().read(now).0.pheromones.foraging != count {
            report.beacons_miscounted += 1;
        }
    }
    report.links = robots.iter().map(|robot| robot.link.stats()).sum();
    report
}

/// Count one more on the beacon's foraging pheromone, from `reading`, as a compare-and-set.
fn write(
    link: &MoteLink<RadioPort<RecordingMotes>>,
    beacon: BeaconId,
    reading: BeaconReading,
    next_write: &mut u64,
    acknowledged: &mut Vec<(u32, u64)>,
    report: &mut CampaignReport,
) {
    let id = *next_write;
    *next_write += 1;
    let pheromones = Pheromones { foraging: reading.pheromones.foraging + 1.0, ferrying: 0.0, wandering: -(id as f64) };
    match complete(link.clone().write_pheromones(beacon, pheromones, reading.version)) {
        Ok(()) => acknowledged.push((beacon.0, id)),
        Err(LinkError::Conflict) => report.writes_refused += 1,
        Err(_) => {}
    }
}

/// Count robots that believe they hold a lock they do not hold.
fn check_holders(radio: &SharedRadio<RecordingMotes>, robots: &[Robot], report: &mut CampaignReport) {
    // Beliefs first: a link takes its own lock, then the radio's, never the other way.
    let beliefs: Vec<Vec<HeldLock>> = robots.iter().map(|robot| robot.link.held()).collect();
    let mut radio = radio.lock().expect("radio");
    let now = radio.beacon_now();
    let motes = &radio.wire().motes.0;
    for (id, mote) in motes.iter().enumerate() {
        let beacon = BeaconId(id as u32);
        let lease = mote.state().clone().read(now).1;
        let believers: Vec<(u32, u64)> = beliefs
            .iter()
            .enumerate()
            .flat_map(|(i, held)| {
                held.iter().filter(|held| held.beacon == beacon && now < held.expires_at).map(move |held| (i as u32, held.fence))
            })
            .collect();
        if believers.len() > 1 {
            report.double_holders += 1;
        }
        let truth = lease.map(|lease| (lease.holder.0, lease.fence));
        report.false_holders += believers.iter().filter(|&&believer| Some(believer) != truth).count() as u64;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ten_thousand_contended_lock_rounds_under_heavy_faults_break_no_promise() {
        let report = run(&CampaignConfig::default());
        assert!(report.holds(), "{report:#?}");
        assert!(report.locks_granted >= 10_000);
        // The campaign must have met the faults it is about, or it proves nothing.
        let lost = report.radio.lost as f64 / report.radio.sent as f64;
        assert!((0.38..0.42).contains(&lost), "loss {lost}");
        assert!(report.radio.duplicated > 1_000 && report.locks_refused > 1_000, "{report:#?}");
        assert!(report.links.no_replies > 100 && report.links.leases_lost > 10 && report.links.renewals > 100, "{report:#?}");
        assert!(report.writes_applied > report.writes_acknowledged, "some applied writes lost their answer: {report:#?}");
    }

    #[test]
    fn without_faults_every_round_is_granted_and_every_write_acknowledged() {
        let config = CampaignConfig { faults: Faults::NONE, rounds: 500, ..CampaignConfig::default() };
        let report = run(&config);
        assert!(report.holds(), "{report:#?}");
        assert_eq!(report.links.no_replies, 0);
        assert_eq!(report.writes_applied, report.writes_acknowledged);
        assert_eq!(report.radio.sent, 2 * report.links.datagrams, "one answer per request");
    }

    #[test]
    fn the_double_send_applies_nothing_twice() {
        let mut config = CampaignConfig { rounds: 2_000, seed: 7, ..CampaignConfig::default() };
        config.client.double_send = true;
        let report = run(&config);
        assert!(report.holds(), "{report:#?}");
    }

    #[test]
    fn a_campaign_is_a_pure_function_of_its_seed() {
        let config = CampaignConfig { rounds: 300, ..CampaignConfig::default() };
        assert_eq!(run(&config), run(&config));
        assert_ne!(run(&config), run(&CampaignConfig { seed: 2, ..config }));
    }
}
