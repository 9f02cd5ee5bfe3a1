//! One beacon as a mote holds it: [`BeaconMemory`] plus a lease on its lock.
//!
//! The lock itself stays `BeaconMemory`'s; this module adds what a radio needs on top: a
//! lease measured by the beacon's own clock (a robot that dies or walks away does not hold
//! the beacon forever) and a fencing token per acquisition, larger than every token issued
//! before, that protected writes must carry (a holder whose lease ran out cannot write
//! after the next holder took over).

use forage_core::beacon::{BeaconConfig, BeaconMemory, BeaconReading, RobotId, Status, Tick};
use forage_core::beacon::Pheromones;

/// The lease on the current lock.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Lease {
    /// Who holds the lock.
    pub holder: RobotId,
    /// The token of this acquisition.
    pub fence: u64,
    /// First tick at which the lock is free again.
    pub expires_at: Tick,
}

/// Why a state change was refused.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Refusal {
    /// The beacon's version is not the one the request names.
    VersionMismatch {
        /// The beacon's version now.
        current: u64,
    },
    /// Another holder's lease is running, or the fencing token is not the current one.
    Locked {
        /// The current holder, if any.
        holder: Option<RobotId>,
        /// Ticks left on its lease.
        lease_left: Tick,
    },
}

/// How a lock request ended.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Grant {
    /// True for a new acquisition, false for a renewal by the holder.
    pub new: bool,
    /// The token protected writes must carry.
    pub fence: u64,
    /// Ticks the lease runs from now.
    pub lease: Tick,
}

/// One beacon's whole state on its mote.
#[derive(Clone, Debug, PartialEq)]
pub struct BeaconState {
    memory: BeaconMemory,
    config: BeaconConfig,
    lease: Option<Lease>,
    /// The last fencing token issued; the next is one more.
    last_fence: u64,
    /// Longest lease granted, in ticks; longer requests are shortened to it.
    max_lease: Tick,
}

impl BeaconState {
    /// A beacon with `memory` and `config`. `last_fence` is the last token issued before
    /// (0 for a fresh mote; firmware that reboots must restore a value at least as large).
    /// A lock already in `memory` has no lease or token a robot knows, so it is released.
    pub fn new(mut memory: BeaconMemory, config: BeaconConfig, max_lease: Tick, last_fence: u64) -> Self {
        if let Some(holder) = memory.lock_holder() {
            memory.unlock(holder);
        }
        BeaconState { memory, config, lease: None, last_fence, max_lease: max_lease.max(1) }
    }

    /// The beacon's whole state at `now`, with the running lease, if any.
    pub fn read(&mut self, now: Tick) -> (BeaconReading, Option<Lease>) {
        self.expire_lease(now);
        (self.memory.read(now, &self.config), self.lease)
    }

    /// The beacon's memory, as stored (for observers: a host showing it, a simulation
    /// measuring it).
    pub fn memory(&self) -> &BeaconMemory {
        &self.memory
    }

    /// Ticks since the beacon was last used.
    pub fn since_last_use(&self, now: Tick) -> Tick {
        now.saturating_sub(self.memory.last_used())
    }

    /// The beacon's version now.
    pub fn version(&self) -> u64 {
        // The version does not depend on the time a read is made for.
        self.memory.read(self.memory.last_used(), &self.config).version
    }

    /// The last fencing token issued (to persist across reboots).
    pub fn last_fence(&self) -> u64 {
        self.last_fence
    }

    /// The paper's pheromone update, applied only if the beacon is at `expected_version`.
    /// Returns the new version.
    pub fn write_pheromones(&mut self, now: Tick, pheromones: Pheromones, expected_version: u64) -> Result<u64, Refusal> {
        self.expire_lease(now);
        let current = self.version();
        self.memory
            .write_pheromones(now, pheromones, expected_version)
            .map_err(|_| Refusal::VersionMismatch { current })?;
        Ok(self.version())
    }

    /// Mote-to-mote exchange (D56): a neighbour's discounted `offer`, of which the beacon
    /// keeps the larger of each pheromone; only a deployed beacon takes one. True if its
    /// pheromones changed.
    pub fn take_offer(&mut self, now: Tick, offer: Pheromones) -> bool {
        self.expire_lease(now);
        self.memory.status() == Status::Deployed && self.memory.take_offer(now, offer, &self.config)
    }

    /// UpdateLastUsed.
    pub fn touch(&mut self, now: Tick) {
        self.memory.touch(now);
    }

    /// Take or renew the lock for `holder` for `lease` ticks (at most the maximum lease).
    /// A renewal keeps the token; a new acquisition gets a token larger than any before.
    pub fn lock(&mut self, now: Tick, holder: RobotId, lease: Tick) -> Result<Grant, Refusal> {
        self.expire_lease(now);
        let lease = lease.clamp(1, self.max_lease);
        let expires_at = now.saturating_add(lease);
        match self.lease {
            Some(current) if current.holder == holder => {
                self.lease = Some(Lease { expires_at, ..current });
                Ok(Grant { new: false, fence: current.fence, lease })
            }
            Some(_) => Err(self.locked(now)),
            None => {
                if !self.memory.try_lock(holder) {
                    // A lock without a lease: `new` and this type rule it out; refuse
                    // rather than steal it.
                    return Err(self.locked(now));
                }
                self.last_fence += 1;
                self.lease = Some(Lease { holder, fence: self.last_fence, expires_at });
                Ok(Grant { new: true, fence: self.last_fence, lease })
            }
        }
    }

    /// Release the lock acquired with `fence`. Idempotent: releasing a lock that has
    /// expired, was released or belongs to another acquisition does nothing.
    pub fn unlock(&mut self, now: Tick, fence: u64) {
        self.expire_lease(now);
        if let Some(lease) = self.lease.filter(|lease| lease.fence == fence) {
            self.memory.unlock(lease.holder);
            self.lease = None;
        }
    }

    /// Deploy or retire the beacon. While it is locked the request must carry the current
    /// fencing token; `expected_version`, when given, must match too. Returns the new version.
    pub fn set_status(
        &mut self,
        now: Tick,
        status: Status,
        fence: Option<u64>,
        expected_version: Option<u64>,
    ) -> Result<u64, Refusal> {
        self.expire_lease(now);
        if let Some(lease) = self.lease {
            if fence != Some(lease.fence) {
                return Err(self.locked(now));
            }
        }
        let current = self.version();
        if expected_version.is_some_and(|expected| expected != current) {
            return Err(Refusal::VersionMismatch { current });
        }
        self.memory.set_status(status, now);
        Ok(self.version())
    }

    fn locked(&self, now: Tick) -> Refusal {
        Refusal::Locked {
            holder: self.lease.map(|lease| lease.holder),
            lease_left: self.lease.map_or(0, |lease| lease.expires_at.saturating_sub(now)),
        }
    }

    /// An expired lease frees the lock (through `BeaconMemory`, so its version moves).
    fn expire_lease(&mut self, now: Tick) {
        if let Some(lease) = self.lease.filter(|lease| now >= lease.expires_at) {
            self.memory.unlock(lease.holder);
            self.lease = None;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const CONFIG: BeaconConfig = BeaconConfig { decay: 0.99, disuse_period: 270 };
    const A: RobotId = RobotId(1);
    const B: RobotId = RobotId(2);

    fn beacon() -> BeaconState {
        let pheromones = Pheromones { foraging: 1.0, ferrying: 0.5, wandering: -1.0 };
        BeaconState::new(BeaconMemory::new(Status::Deployed, pheromones, 0), CONFIG, 100, 0)
    }

    #[test]
    fn compare_and_set_refuses_a_stale_version() {
        let mut beacon = beacon();
        let version = beacon.read(0).0.version;
        let new = Pheromones { foraging: 2.0, ..Pheromones::default() };
        let next = beacon.write_pheromones(1, new, version).expect("write at the read version applies");
        assert_eq!(next, version + 1);
        let stale = beacon.write_pheromones(2, Pheromones::default(), version);
        assert_eq!(stale, Err(Refusal::VersionMismatch { current: next }), "a stale write must not apply");
        assert_eq!(beacon.read(1).0.pheromones.foraging, 2.0);
    }

    #[test]
    fn decay_is_applied_lazily_from_the_beacon_clock() {
        let mut beacon = beacon();
        let read = beacon.read(10).0.pheromones.foraging;
        let expected = 0.99f64.powi(10);
        assert!((read - expected).abs() < 1e-12, "foraging after 10 ticks {read} != {expected}");
        assert_eq!(beacon.read(0).0.pheromones.foraging, 1.0, "reading does not change the stored state");
    }

    #[test]
    fn a_held_lock_refuses_another_robot_until_the_lease_expires() {
        let mut beacon = beacon();
        let first = beacon.lock(0, A, 10).expect("a free beacon can be locked");
        assert!(first.new);
        assert_eq!(beacon.lock(9, B, 10), Err(Refusal::Locked { holder: Some(A), lease_left: 1 }));
        let second = beacon.lock(10, B, 10).expect("the lease ran out at tick 10");
        assert!(second.fence > first.fence, "the new holder's token {} must exceed {}", second.fence, first.fence);
        assert_eq!(beacon.read(10).1.map(|lease| lease.holder), Some(B));
    }

    #[test]
    fn renewal_keeps_the_token_and_extends_the_lease() {
        let mut beacon = beacon();
        let first = beacon.lock(0, A, 10).unwrap();
        let renewed = beacon.lock(8, A, 10).unwrap();
        assert_eq!((renewed.new, renewed.fence), (false, first.fence));
        assert!(beacon.lock(15, B, 10).is_err(), "the renewed lease runs to tick 18");
    }

    #[test]
    fn a_write_with_an_old_fencing_token_is_refused_after_a_new_holder_locked() {
        let mut beacon = beacon();
        let old = beacon.lock(0, A, 5).unwrap().fence;
        let new = beacon.lock(5, B, 5).unwrap().fence;
        let refused = beacon.set_status(6, Status::Inactive, Some(old), None);
        assert!(matches!(refused, Err(Refusal::Locked { holder: Some(B), .. })), "got {refused:?}");
        assert!(beacon.set_status(6, Status::Inactive, None, None).is_err(), "no token, locked: refused");
        assert!(beacon.set_status(6, Status::Inactive, Some(new), None).is_ok());
    }

    #[test]
    fn release_is_idempotent_and_ignores_other_acquisitions() {
        let mut beacon = beacon();
        let old = beacon.lock(0, A, 5).unwrap().fence;
        beacon.unlock(1, old);
        beacon.unlock(2, old);
        assert_eq!(beacon.read(2).1, None);
        beacon.lock(3, A, 5).unwrap();
        beacon.unlock(4, old);
        assert!(beacon.read(4).1.is_some(), "a delayed release of an earlier acquisition must not free the lock");
    }

    #[test]
    fn an_expired_lease_frees_the_lock_in_beacon_memory() {
        let mut beacon = beacon();
        beacon.lock(0, A, 3).unwrap();
        assert_eq!(beacon.read(2).0.lock, Some(A));
        assert_eq!(beacon.read(3).0.lock, None);
    }

    #[derive(Clone, Debug)]
    enum Op {
        Lock(u32, Tick),
        Unlock(u64),
        Retire(Option<u64>),
        Wait(Tick),
    }

    fn any_op() -> impl proptest::strategy::Strategy<Value = Op> {
        use proptest::prelude::*;
        prop_oneof![
            (0u32..3, 1u64..20).prop_map(|(robot, lease)| Op::Lock(robot, lease)),
            (0u64..6).prop_map(Op::Unlock),
            proptest::option::of(0u64..6).prop_map(Op::Retire),
            (0u64..15).prop_map(Op::Wait),
        ]
    }

    proptest::proptest! {
        #[test]
        fn leases_and_fences_hold_under_any_interleaving(ops in proptest::collection::vec(any_op(), 1..60)) {
            let mut beacon = beacon();
            let mut now = 0;
            let mut last_granted = 0;
            for op in ops {
                let (_, before) = beacon.read(now);
                let version = beacon.version();
                match op {
                    Op::Lock(robot, lease) => match beacon.lock(now, RobotId(robot), lease) {
                        Ok(grant) if grant.new => {
                            proptest::prop_assert!(before.is_none(), "granted while {before:?} ran");
                            proptest::prop_assert!(grant.fence > last_granted, "token {} not above {last_granted}", grant.fence);
                            last_granted = grant.fence;
                        }
                        Ok(grant) => proptest::prop_assert_eq!(before.map(|lease| (lease.holder, lease.fence)), Some((RobotId(robot), grant.fence))),
                        Err(_) => proptest::prop_assert!(before.is_some_and(|lease| lease.holder != RobotId(robot))),
                    },
                    Op::Unlock(fence) => beacon.unlock(now, fence),
                    Op::Retire(fence) => {
                        let result = beacon.set_status(now, Status::Inactive, fence, None);
                        let allowed = before.is_none_or(|lease| Some(lease.fence) == fence);
                        proptest::prop_assert_eq!(result.is_ok(), allowed, "retire with {:?} under {:?}", fence, before);
                        if !allowed {
                            proptest::prop_assert_eq!(beacon.version(), version, "a refused write changed the beacon");
                        }
                    }
                    Op::Wait(ticks) => now += ticks,
                }
                let (reading, lease) = beacon.read(now);
                proptest::prop_assert_eq!(reading.lock, lease.map(|lease| lease.holder), "BeaconMemory's lock and the lease disagree");
            }
        }
    }

    #[test]
    fn a_lock_left_in_memory_without_a_lease_is_released_at_start() {
        let mut memory = BeaconMemory::new(Status::Deployed, Pheromones::default(), 0);
        assert!(memory.try_lock(A));
        let mut beacon = BeaconState::new(memory, CONFIG, 100, 7);
        assert_eq!(beacon.read(0).0.lock, None);
        assert_eq!(beacon.lock(0, B, 5).map(|grant| grant.fence), Ok(8), "tokens continue after the restored one");
    }

    #[test]
    fn leases_are_capped_at_the_maximum() {
        let mut beacon = beacon();
        assert_eq!(beacon.lock(0, A, 10_000).unwrap().lease, 100);
        assert_eq!(beacon.lock(0, A, 0).unwrap().lease, 1, "a zero lease still lasts one tick");
    }
}
