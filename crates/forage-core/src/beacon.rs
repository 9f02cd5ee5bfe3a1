//! Beacon memory: what a mote stores and how it answers (SPEC section 1).
//!
//! The same [`BeaconMemory`] runs inside the simulator and inside a mote service, so the
//! rules for decay, disuse, locks and versions are written once. Time is the beacon's own
//! clock in ticks (one tick per simulation step); no global clock is assumed.

use crate::geometry::pow_u64;

/// A beacon's identity: its barcode and mote address in one. Stays valid for the whole
/// run, also after the beacon is removed.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub struct BeaconId(pub u32);

/// A robot's identity, used only as a lock holder id.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub struct RobotId(pub u32);

/// A beacon's clock reading, in ticks.
pub type Tick = u64;

/// What a beacon is: the nest and the food are unique, immobile beacons.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum BeaconKind {
    Nest,
    Food,
    Regular,
}

/// Which gradient a robot follows.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Mode {
    /// Looking for food: follows the `foraging` pheromone.
    Foraging,
    /// Carrying food home: follows the `ferrying` pheromone.
    Ferrying,
}

/// The three pheromones a beacon stores.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Pheromones {
    /// Gradient to the food.
    pub foraging: f64,
    /// Gradient to the nest.
    pub ferrying: f64,
    /// Negative, one less per visit: pushes robots to rarely visited places.
    pub wandering: f64,
}

impl Pheromones {
    /// The pheromone a robot in `mode` follows.
    pub fn gradient(&self, mode: Mode) -> f64 {
        match mode {
            Mode::Foraging => self.foraging,
            Mode::Ferrying => self.ferrying,
        }
    }

    /// What a mote offers its neighbours in mote-to-mote exchange (D56): FORAGING and
    /// FERRYING discounted by `gamma`, as Equation 1 discounts a neighbour's, and 0 below
    /// `epsilon`; no WANDERING (a count of visits, not a value to pass on).
    pub fn offered(self, gamma: f64, epsilon: f64) -> Pheromones {
        let discounted = |value: f64| if gamma * value < epsilon { 0.0 } else { gamma * value };
        Pheromones { foraging: discounted(self.foraging), ferrying: discounted(self.ferrying), wandering: 0.0 }
    }

    fn scaled(self, factor: f64) -> Pheromones {
        Pheromones {
            foraging: self.foraging * factor,
            ferrying: self.ferrying * factor,
            wandering: self.wandering * factor,
        }
    }
}

/// Whether a beacon is part of the network.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Status {
    Deployed,
    Inactive,
}

/// A beacon's answer to a read: its whole state as of the read.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct BeaconReading {
    pub pheromones: Pheromones,
    pub status: Status,
    /// The robot in control of the beacon, if any.
    pub lock: Option<RobotId>,
    /// Not updated for the disuse period.
    pub disused: bool,
    /// Increases with every change; writes name the version they were computed from.
    pub version: u64,
}

/// Why a beacon operation did not take effect.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum LinkError {
    /// No answer: the mote is faulty, out of reach or the message was lost.
    NoReply,
    /// The beacon changed since the version the write was computed from.
    Conflict,
    /// The beacon is locked by another robot.
    Locked,
}

/// How a beacon behaves: its decay factor and disuse period.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct BeaconConfig {
    /// Pheromones are multiplied by this every tick (D1).
    pub decay: f64,
    /// Ticks without an update after which the beacon reports itself disused (D22).
    pub disuse_period: Tick,
}

/// The state a beacon holds, with the operations it answers.
#[derive(Clone, Debug, PartialEq)]
pub struct BeaconMemory {
    /// Pheromones as of `decayed_at`; decay since then is applied on read (lazily).
    pheromones: Pheromones,
    decayed_at: Tick,
    status: Status,
    lock: Option<RobotId>,
    last_used: Tick,
    version: u64,
}

impl BeaconMemory {
    /// A beacon in `status` with the given pheromones, last used at `now`.
    pub fn new(status: Status, pheromones: Pheromones, now: Tick) -> Self {
        BeaconMemory {
            pheromones,
            decayed_at: now,
            status,
            lock: None,
            last_used: now,
            version: 0,
        }
    }

    /// The beacon's state at `now`, pheromones decayed as `decay^elapsed` (D1).
    pub fn read(&self, now: Tick, config: &BeaconConfig) -> BeaconReading {
        BeaconReading {
            pheromones: self.pheromones_at(now, config),
            status: self.status,
            lock: self.lock,
            disused: now.saturating_sub(self.last_used) >= config.disuse_period,
            version: self.version,
        }
    }

    /// Pheromones decayed to `now`.
    pub fn pheromones_at(&self, now: Tick, config: &BeaconConfig) -> Pheromones {
        let elapsed = now.saturating_sub(self.decayed_at);
        self.pheromones.scaled(pow_u64(config.decay, elapsed))
    }

    /// Current status.
    pub fn status(&self) -> Status {
        self.status
    }

    /// Current lock holder.
    pub fn lock_holder(&self) -> Option<RobotId> {
        self.lock
    }

    /// When the beacon was last used (UpdateLastUsed or deployed), by its own clock.
    pub fn last_used(&self) -> Tick {
        self.last_used
    }

    /// Replace the pheromones, if the beacon is still at `expected_version`: a write
    /// computed from a stale read, or replayed, never applies.
    pub fn write_pheromones(
        &mut self,
        now: Tick,
        pheromones: Pheromones,
        expected_version: u64,
    ) -> Result<(), LinkError> {
        if expected_version != self.version {
            return Err(LinkError::Conflict);
        }
        self.pheromones = pheromones;
        self.decayed_at = now;
        self.version += 1;
        Ok(())
    }

    /// Mote-to-mote exchange (beyond the paper, D56): a neighbour's `offer`
    /// ([`Pheromones::offered`]) taken as Equation 1 takes a neighbour's, without a reward:
    /// FORAGING and FERRYING each become the offer's where that is larger. WANDERING, the
    /// lock and the last use stay. True if the pheromones changed; then the version goes
    /// up, as for any change.
    pub fn take_offer(&mut self, now: Tick, offer: Pheromones, config: &BeaconConfig) -> bool {
        let here = self.pheromones_at(now, config);
        let absorbed = Pheromones {
            foraging: here.foraging.max(offer.foraging),
            ferrying: here.ferrying.max(offer.ferrying),
            wandering: here.wandering,
        };
        if absorbed == here {
            return false;
        }
        self.pheromones = absorbed;
        self.decayed_at = now;
        self.version += 1;
        true
    }

    /// UpdateLastUsed: the beacon will not report disuse for a while.
    pub fn touch(&mut self, now: Tick) {
        self.last_used = now;
    }

    /// Take the lock for `robot`; true if `robot` now holds it (also when it already did).
    pub fn try_lock(&mut self, robot: RobotId) -> bool {
        match self.lock {
            None => {
                self.lock = Some(robot);
                self.version += 1;
                true
            }
            Some(holder) => holder == robot,
        }
    }

    /// Release the lock if `robot` holds it; releasing a lock one does not hold is a no-op,
    /// so a repeated release is harmless.
    pub fn unlock(&mut self, robot: RobotId) {
        if self.lock == Some(robot) {
            self.lock = None;
            self.version += 1;
        }
    }

    /// Set the status; a beacon taken out of the network forgets its pheromones
    /// (RemoveBeacon), one put into it counts as used now.
    pub fn set_status(&mut self, status: Status, now: Tick) {
        self.status = status;
        if status == Status::Inactive {
            self.pheromones = Pheromones::default();
            self.decayed_at = now;
        } else {
            self.last_used = now;
        }
        self.version += 1;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const CONFIG: BeaconConfig = BeaconConfig { decay: 0.99, disuse_period: 270 };

    fn beacon_with(foraging: f64) -> BeaconMemory {
        let pheromones = Pheromones { foraging, ferrying: 0.0, wandering: -2.0 };
        BeaconMemory::new(Status::Deployed, pheromones, 0)
    }

    #[test]
    fn pheromones_decay_by_gamma_every_tick() {
        let beacon = beacon_with(1.0);
        let mut expected = 1.0;
        for _ in 0..10 {
            expected *= 0.99;
        }
        let read = beacon.read(10, &CONFIG).pheromones;
        assert!((read.foraging - expected).abs() < 1e-15, "foraging {} != {expected}", read.foraging);
        assert!((read.wandering + 2.0 * expected).abs() < 1e-15, "wandering decays too");
    }

    #[test]
    fn beacon_reports_disuse_after_the_disuse_period() {
        let mut beacon = beacon_with(1.0);
        assert!(!beacon.read(269, &CONFIG).disused);
        assert!(beacon.read(270, &CONFIG).disused);
        beacon.touch(270);
        assert!(!beacon.read(300, &CONFIG).disused, "touch resets the disuse clock");
    }

    #[test]
    fn stale_or_replayed_write_is_refused() {
        let mut beacon = beacon_with(0.0);
        let version = beacon.read(0, &CONFIG).version;
        let new = Pheromones { foraging: 0.5, ..Pheromones::default() };
        assert_eq!(beacon.write_pheromones(5, new, version), Ok(()));
        let replay = beacon.write_pheromones(6, Pheromones::default(), version);
        assert_eq!(replay, Err(LinkError::Conflict));
        assert_eq!(beacon.read(5, &CONFIG).pheromones.foraging, 0.5);
    }

    #[test]
    fn two_robots_contending_for_one_lock_never_both_hold_it() {
        let (a, b) = (RobotId(1), RobotId(2));
        let mut beacon = beacon_with(0.0);
        // Every interleaving of two lock/unlock sequences: the holder is always unique.
        for pattern in 0u32..256 {
            let mut holds = [false, false];
            for bit in 0..8 {
                let (robot, who) = if pattern >> bit & 1 == 0 { (a, 0) } else { (b, 1) };
                if holds[who] {
                    beacon.unlock(robot);
                    holds[who] = false;
                } else {
                    holds[who] = beacon.try_lock(robot);
                }
                assert!(!(holds[0] && holds[1]), "both robots hold the lock (pattern {pattern:08b})");
                let holder = beacon.lock_holder();
                assert_eq!(holder.is_some(), holds[0] || holds[1], "lock holder out of sync");
            }
            beacon.unlock(a);
            beacon.unlock(b);
        }
    }

    #[test]
    fn releasing_a_lock_held_by_another_robot_does_nothing() {
        let mut beacon = beacon_with(0.0);
        assert!(beacon.try_lock(RobotId(1)));
        beacon.unlock(RobotId(2));
        assert_eq!(beacon.lock_holder(), Some(RobotId(1)));
        assert!(!beacon.try_lock(RobotId(2)));
    }

    #[test]
    fn retiring_a_beacon_resets_its_pheromones() {
        let mut beacon = beacon_with(0.7);
        beacon.set_status(Status::Inactive, 3);
        let read = beacon.read(3, &CONFIG);
        assert_eq!(read.status, Status::Inactive);
        assert_eq!(read.pheromones, Pheromones::default());
    }
}
