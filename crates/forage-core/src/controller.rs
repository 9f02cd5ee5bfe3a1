//! The paper's algorithm (SPEC section 3), one function per function of the paper, in the
//! paper's order and under its names, so that it reads side by side with the pseudo-code.
//!
//! The controller is a coroutine: [`Controller::top_level`] never returns, and every
//! motor program or radio message is an `.await` on the [`Body`] or [`BeaconLink`]. The
//! simulator polls it when a motor program ends; a robot's runtime polls it the same way.
//! The controller never sees the world: only sightings, travel outcomes and beacon readings.

use rand::{Rng, RngCore};
use rand_chacha::ChaCha8Rng;

use crate::beacon::{BeaconId, BeaconKind, BeaconReading, LinkError, Mode, Pheromones, RobotId, Status};
use crate::geometry::{wrap_angle, Vec2};
use crate::interfaces::{BeaconLink, Body, Sighting, Travel, Walk};
use crate::counters::Unmet;
use crate::params::ControllerParams;
use crate::state::RobotState;

/// A surveyed beacon: where it was seen and what it answered.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Neighbor {
    pub id: BeaconId,
    pub kind: BeaconKind,
    /// Position relative to the robot, robot frame, at the survey.
    pub offset: Vec2,
    pub reading: BeaconReading,
}

/// What the last SurveySurroundings found. Buffers are reused from survey to survey.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Survey {
    /// Nearby deployed beacons (nest and food included), never `c`.
    pub neighbors: Vec<Neighbor>,
    /// Nearby inactive beacons lying in the field.
    pub inactive: Vec<Neighbor>,
    /// `c`'s own memory, read over the radio; `None` if it did not answer (D23).
    pub current: Option<BeaconReading>,
    /// Every beacon seen, for the deploy check (D12).
    pub seen: Vec<Sighting>,
    /// The robot moved since the survey (MoveBeacon): its offsets no longer hold (D44).
    pub moved_since: bool,
}

/// One robot's controller: the paper's functions over its state.
pub struct Controller<B: Body, L: BeaconLink> {
    pub body: B,
    pub link: L,
    pub state: RobotState,
    pub survey: Survey,
    pub params: ControllerParams,
    rng: ChaCha8Rng,
    /// The nests and the food sources seen so far (one of each in the paper's world).
    nests: Vec<BeaconId>,
    foods: Vec<BeaconId>,
    /// Scratch for the second look of a deployment.
    looked: Vec<Sighting>,
}

impl<B: Body, L: BeaconLink> Controller<B, L> {
    /// A controller for robot `id`, drawing its randomness from `rng` only.
    pub fn new(id: RobotId, params: ControllerParams, rng: ChaCha8Rng, body: B, link: L) -> Self {
        let capacity = params.max_beacons_held as usize;
        let mut state = RobotState::new(id, params.reward);
        state.carrying.reserve(capacity);
        Controller {
            body,
            link,
            state,
            survey: Survey::default(),
            params,
            rng,
            nests: Vec::new(),
            foods: Vec::new(),
            looked: Vec::new(),
        }
    }

    /// TopLevel: the robot's loop, forever.
    pub async fn top_level(&mut self) -> ! {
        loop {
            self.loop_iteration().await;
        }
    }

    /// One iteration of TopLevel's loop.
    pub async fn loop_iteration(&mut self) {
        self.survey_surroundings().await;
        if self.can_acquire_beacon().await && self.rand(self.params.acquire.p_acquire) {
            self.try_to_acquire_beacon().await;
            // D2: the re-survey is inside the if, as in the paper's listing.
            self.survey_surroundings().await;
        }
        if self.state.c.is_some() {
            self.state.deploy_failed = false;
            self.update_current_beacon().await;
        } else {
            // D5, D45: a reward belongs to the food or nest where it was received; a robot that
            // lost its place before updating there (TryToAcquireBeacon, the initial state)
            // drops it, so no other beacon is ever rewarded.
            self.state.r_foraging = 0.0;
            self.state.r_ferrying = 0.0;
        }
        self.decide_mode();
        self.decide_and_go().await;
        self.state.loop_iterations += 1; // D42: telemetry for the calibration of SPEC 6
    }

    /// Rand(p): true with probability p (never for 0, always for 1).
    pub fn rand(&mut self, p: f64) -> bool {
        rand_with(&mut self.rng, p)
    }

    /// SurveySurroundings: look around, then ask each beacon seen for its state. A beacon
    /// that does not answer (P_unreliable) is left out; `c` is read but never listed.
    pub async fn survey_surroundings(&mut self) {
        self.body.report(&self.state);
        self.body.look(&mut self.survey.seen).await;
        self.survey.neighbors.clear();
        self.survey.inactive.clear();
        self.survey.current = None;
        self.survey.moved_since = false;
        if let Some(c) = self.state.c {
            // D23: a current beacon that is no longer deployed (retired, or gone in a strip
            // removal) counts as not answering.
            self.survey.current =
                self.link.read(c).await.ok().filter(|reading| reading.status == Status::Deployed);
        }
        for i in 0..self.survey.seen.len() {
            let sighting = self.survey.seen[i];
            self.learn_landmark(&sighting);
            if Some(sighting.beacon) == self.state.c {
                continue;
            }
            let Ok(reading) = self.link.read(sighting.beacon).await else { continue };
            let neighbor =
                Neighbor { id: sighting.beacon, kind: sighting.kind, offset: sighting.offset, reading };
            match reading.status {
                Status::Deployed => self.survey.neighbors.push(neighbor),
                Status::Inactive if sighting.kind == BeaconKind::Regular => self.survey.inactive.push(neighbor),
                Status::Inactive => {}
            }
        }
    }

    fn learn_landmark(&mut self, sighting: &Sighting) {
        let known = match sighting.kind {
            BeaconKind::Nest => &mut self.nests,
            BeaconKind::Food => &mut self.foods,
            BeaconKind::Regular => return,
        };
        if !known.contains(&sighting.beacon) {
            known.push(sighting.beacon);
        }
    }

    fn is_nest(&self, beacon: Option<BeaconId>) -> bool {
        beacon.is_some_and(|b| self.nests.contains(&b))
    }

    fn is_food(&self, beacon: Option<BeaconId>) -> bool {
        beacon.is_some_and(|b| self.foods.contains(&b))
    }

    fn at_nest(&self) -> bool {
        self.is_nest(self.state.c)
    }

    fn can_carry_another(&self) -> bool {
        self.state.carrying.len() < self.params.max_beacons_held as usize
    }

    /// CanAcquireBeacon(inactive): room in the gripper, and an inactive beacon in sight
    /// (`survey.inactive`) or `c` is the nest with a non-empty dispenser (D4: looking into
    /// the dispenser is the body's job).
    pub async fn can_acquire_beacon(&mut self) -> bool {
        if !self.can_carry_another() {
            return false;
        }
        !self.survey.inactive.is_empty() || (self.at_nest() && self.body.dispenser_has_beacons().await)
    }

    /// TryToAcquireBeacon: lock a random inactive beacon in sight, go and pick it up
    /// (then `c` is unknown); with none in sight, take one from the nest's dispenser.
    pub async fn try_to_acquire_beacon(&mut self) {
        if self.survey.inactive.is_empty() {
            let mut acquired = false;
            if let Some(beacon) = self.body.take_from_dispenser().await {
                acquired = self.link.lock(beacon).await == Ok(true);
                if acquired {
                    self.state.carrying.push(beacon); // c stays the nest it was taken at
                } else {
                    self.body.return_to_dispenser(beacon).await;
                }
            }
            let counters = &mut self.state.counters;
            *if acquired { &mut counters.acquired_from_dispenser } else { &mut counters.acquire_failed } += 1;
            return;
        }
        let pick = self.rng.random_range(0..self.survey.inactive.len());
        let beacon = self.survey.inactive[pick].id;
        // D33: a carried beacon stays locked by its carrier until deployed or returned.
        if self.link.lock(beacon).await != Ok(true) {
            self.state.counters.acquire_failed += 1;
            return;
        }
        self.body.report(&self.state);
        let picked = self.body.travel_to(beacon).await == Travel::Arrived && self.body.pick_up(beacon).await;
        if picked {
            self.state.carrying.push(beacon);
            self.state.counters.acquired_in_field += 1;
        } else {
            let _ = self.link.unlock(beacon).await;
            self.state.counters.acquire_failed += 1;
        }
        self.state.c = None;
    }

    /// DecideMode: out of trail at the edge of the graph with no beacon to extend it, head
    /// home for one. Needs `c`'s FORAGING value; unknown (D23) means no switch.
    pub fn decide_mode(&mut self) {
        let trail_ends_here = self.state.c.is_some()
            && self.survey.current.is_some_and(|reading| reading.pheromones.foraging == 0.0);
        if self.state.mode == Mode::Foraging && self.state.carrying.is_empty() && trail_ends_here {
            self.state.mode = Mode::Ferrying;
        }
    }

    /// UpdateCurrentBeacon (SPEC 3, section 3.1 of the paper).
    pub async fn update_current_beacon(&mut self) {
        self.update_pheromones().await;
        self.state.n = self.next_beacon(&self.survey.neighbors, self.state.mode);
        let can_move = self.can_move_beacon(&self.survey.neighbors);
        self.state.counters.tally_can_move(can_move);
        if can_move.is_ok() && self.rand(self.params.p_optimize) {
            self.move_beacon().await;
        }
        let can_remove = self.can_remove_beacon(&self.survey.neighbors);
        self.state.counters.tally_can_remove(can_remove);
        if can_remove.is_ok() && self.rand(self.params.p_remove) {
            self.remove_beacon().await;
            return; // D7: c is gone, nothing to mark as used.
        }
        self.update_last_used().await;
    }

    /// UpdatePheromones: Equation 1 at `c`, written back as a compare-and-set on the
    /// version read. Fails outright if `c` did not answer (P_unreliable).
    pub async fn update_pheromones(&mut self) {
        let rewards = (self.state.r_foraging, self.state.r_ferrying);
        // D5: a reward is consumed by the update that uses it, also by one that fails, so
        // that only the beacon at the food or nest itself is ever rewarded.
        self.state.r_foraging = 0.0;
        self.state.r_ferrying = 0.0;
        let Some(c) = self.state.c else { return };
        let Some(mut current) = self.survey.current else { return };
        let updated = self.updated_pheromones(current.pheromones, rewards);
        match self.link.write_pheromones(c, updated, current.version).await {
            Ok(()) => {
                current.pheromones = updated;
                current.version += 1;
                self.survey.current = Some(current);
            }
            // Another robot wrote first (possible over a real radio): keep our view, the next
            // visit recomputes from fresh values.
            Err(LinkError::Conflict | LinkError::NoReply | LinkError::Locked) => {}
        }
    }

    /// Equation 1 applied to `here` with rewards `(R_foraging, R_ferrying)`.
    pub fn updated_pheromones(&self, here: Pheromones, (r_foraging, r_ferrying): (f64, f64)) -> Pheromones {
        let gamma = self.params.gamma;
        let best = |gradient: fn(&Pheromones) -> f64| {
            self.survey.neighbors.iter().map(|b| gradient(&b.reading.pheromones)).fold(0.0, f64::max)
        };
        let zero_if_tiny = |value: f64| if value < self.params.epsilon { 0.0 } else { value };
        Pheromones {
            foraging: zero_if_tiny(here.foraging.max(r_foraging + gamma * best(|p| p.foraging))),
            ferrying: zero_if_tiny(here.ferrying.max(r_ferrying + gamma * best(|p| p.ferrying))),
            wandering: here.wandering - 1.0,
        }
    }

    /// NextBeacon: the neighbor highest on the mode's gradient, if higher than `c` (D23:
    /// than 0 when `c` did not answer). D32: ties go to the lowest id, surveys list by id.
    pub fn next_beacon(&self, neighbors: &[Neighbor], mode: Mode) -> Option<BeaconId> {
        let here = self.survey.current.map_or(0.0, |reading| reading.pheromones.gradient(mode));
        let best = best_by(neighbors, |b| b.reading.pheromones.gradient(mode))?;
        (best.reading.pheromones.gradient(mode) > here).then_some(best.id)
    }

    /// CanMoveBeacon: may `c` be moved to straighten the path p -> c -> n?
    pub fn can_move_beacon(&self, neighbors: &[Neighbor]) -> Result<(), Unmet> {
        self.c_is_regular()?;
        // (1) Room to carry c.
        if !self.can_carry_another() {
            return Err(Unmet(1));
        }
        // (2) A path to optimise: c, p, n exist, p and n are in sight, and the mode's
        // pheromone is strictly monotone along p -> c -> n.
        let mode = self.state.mode;
        // D23: a silent c, like a p or n out of sight, leaves no path to optimise.
        let (Some(here), Some(p), Some(n)) = (self.survey.current, self.seen_p(neighbors), self.seen_n(neighbors))
        else {
            return Err(Unmet(2));
        };
        if !strictly_monotone(p.reading.pheromones.gradient(mode), here.pheromones.gradient(mode), n.reading.pheromones.gradient(mode)) {
            return Err(Unmet(2));
        }
        // (3) Nobody else holds c, p or n.
        let others_lock = |reading: &BeaconReading| reading.lock.is_some_and(|holder| holder != self.state.id);
        if others_lock(&here) || others_lock(&p.reading) || others_lock(&n.reading) {
            return Err(Unmet(3));
        }
        // (4) The swarm is not expanding the network here.
        if !both_zero_or_both_not(&here.pheromones) {
            return Err(Unmet(4));
        }
        // (5) Moving c breaks no other path y -> c -> z, unless y and z reach each other.
        for (i, y) in neighbors.iter().enumerate() {
            for z in &neighbors[i + 1..] {
                let is_p_n = (y.id == p.id && z.id == n.id) || (y.id == n.id && z.id == p.id);
                let through_c = [Mode::Foraging, Mode::Ferrying].into_iter().any(|gradient| {
                    let value = |b: &BeaconReading| b.pheromones.gradient(gradient);
                    strictly_monotone(value(&y.reading), value(&here), value(&z.reading))
                });
                if through_c && !is_p_n && !self.in_range(y, z) {
                    return Err(Unmet(5));
                }
            }
        }
        Ok(())
    }

    /// MoveBeacon: lock c, p and n (or give up), carry c to the midpoint of p and n; if an
    /// obstacle is in the way, put it down where the robot is (the paper's option 2).
    pub async fn move_beacon(&mut self) {
        let (Some(c), Some(p), Some(n)) = (self.state.c, self.seen_p(&self.survey.neighbors), self.seen_n(&self.survey.neighbors))
        else {
            return;
        };
        let midpoint = (p.offset + n.offset) / 2.0;
        let mut locked = [None; 3];
        for (slot, beacon) in [c, p.id, n.id].into_iter().enumerate() {
            if self.link.lock(beacon).await != Ok(true) {
                self.state.counters.move_locks_refused += 1;
                self.release(&locked).await;
                return;
            }
            locked[slot] = Some(beacon);
        }
        if self.body.pick_up(c).await {
            self.state.carrying.push(c);
            self.state.counters.moves += 1;
            self.body.report(&self.state);
            let _ = self.body.walk_to(midpoint).await; // Blocked or not, c goes down here.
            self.body.put_down(c).await;
            self.survey.moved_since = true;
            self.state.carrying.retain(|&b| b != c);
        }
        self.release(&locked).await;
    }

    async fn release(&mut self, locked: &[Option<BeaconId>]) {
        for beacon in locked.iter().flatten() {
            let _ = self.link.unlock(*beacon).await;
        }
    }

    /// CanRemoveBeacon: may `c` safely leave the network?
    pub fn can_remove_beacon(&self, neighbors: &[Neighbor]) -> Result<(), Unmet> {
        self.c_is_regular()?;
        // (1) Nobody is using this path: no lock on c, and p and n unlocked or none. A p
        // or n not in sight cannot be checked, so it fails (D24).
        let Some(here) = self.survey.current else { return Err(Unmet(1)) }; // D23: c is silent
        let unlocked = |id: Option<BeaconId>| match id {
            None => true,
            Some(id) => neighbors.iter().find(|b| b.id == id).is_some_and(|b| b.reading.lock.is_none()),
        };
        if here.lock.is_some() || !unlocked(self.state.p) || !unlocked(self.state.n) {
            return Err(Unmet(1));
        }
        // (2) FERRYING and FORAGING at c both non-zero or both zero.
        if !both_zero_or_both_not(&here.pheromones) {
            return Err(Unmet(2));
        }
        // (3) A heavily used but occluded path is not likely broken.
        let both_zero = here.pheromones.foraging == 0.0 && here.pheromones.ferrying == 0.0;
        if !(here.disused || neighbors.len() > 1 || both_zero) {
            return Err(Unmet(3));
        }
        // (4) p and n, if they exist, reach each other (D24: both must be in sight).
        if let (Some(_), Some(_)) = (self.state.p, self.state.n) {
            match (self.seen_p(neighbors), self.seen_n(neighbors)) {
                (Some(p), Some(n)) if self.in_range(&p, &n) => {}
                _ => return Err(Unmet(4)),
            }
        }
        // (5) (a) an island with no gradient, or (b) alone and disused, or (c) a redundant
        // beacon: some b higher in both gradients that reaches every other neighbor.
        let island = both_zero;
        let alone_and_disused = neighbors.is_empty() && here.disused;
        let redundant = neighbors.iter().any(|b| {
            b.reading.pheromones.ferrying > here.pheromones.ferrying
                && b.reading.pheromones.foraging > here.pheromones.foraging
                && neighbors.iter().all(|other| other.id == b.id || self.in_range(b, other))
        });
        if !(island || alone_and_disused || redundant) {
            return Err(Unmet(5));
        }
        Ok(())
    }

    /// RemoveBeacon: retire `c` (its pheromones reset) and take it along if there is room;
    /// otherwise it stays in the field for later robots. Then `c` is unknown (D7).
    pub async fn remove_beacon(&mut self) {
        let Some(c) = self.state.c else { return };
        let retired = self.link.set_status(c, Status::Inactive).await.is_ok();
        self.state.counters.removes += u64::from(retired);
        // D33: taking c along means locking it, as any acquired beacon.
        if retired && self.can_carry_another() && self.link.lock(c).await == Ok(true) {
            if self.body.pick_up(c).await {
                self.state.carrying.push(c);
                self.state.counters.removes_taken_along += 1;
            } else {
                let _ = self.link.unlock(c).await;
            }
        }
        self.state.c = None;
    }

    /// UpdateLastUsed: `c` will not report disuse for a while.
    pub async fn update_last_used(&mut self) {
        if let Some(c) = self.state.c {
            let _ = self.link.touch(c).await;
        }
    }

    /// DecideAndGo (section 3.2 of the paper).
    pub async fn decide_and_go(&mut self) {
        let neighbors = &self.survey.neighbors;
        let landmark = |kind| neighbors.iter().find(|b| b.kind == kind).map(|b| b.id);
        let goal = match self.state.mode {
            Mode::Foraging => landmark(BeaconKind::Food),
            Mode::Ferrying => landmark(BeaconKind::Nest),
        };
        if let Some(goal) = goal {
            self.go_to(goal).await;
            return;
        }
        if self.state.countdown == 0 && self.rand(self.params.explore.p_explore) {
            self.state.countdown = self.params.explore.countdown;
        }
        let has_neighbors = !self.survey.neighbors.is_empty();
        if self.state.countdown > 0 && has_neighbors {
            let pick = self.rng.random_range(0..self.survey.neighbors.len());
            self.go_to(self.survey.neighbors[pick].id).await;
            self.state.countdown -= 1;
        } else if self.state.n.is_some() && self.rand(self.params.p_follow) {
            let n = self.state.n.expect("checked above");
            self.go_to(n).await;
        } else if self.can_deploy(&self.survey.neighbors).is_ok()
            && (self.rand(self.params.deploy.p_deploy) || !has_neighbors)
        {
            self.deploy().await;
        } else if has_neighbors {
            self.state.n = self.next_wander_beacon(&self.survey.neighbors);
            let n = self.state.n.expect("neighbors is non-empty");
            self.go_to(n).await;
        } else {
            self.panic().await;
        }
    }

    /// GoTo: travel to `beacon`; on arrival it becomes `c` (D8: the old `c` becomes `p`),
    /// with the food or the nest handled as the paper says. On failure `c` and `n` are lost.
    pub async fn go_to(&mut self, beacon: BeaconId) {
        self.body.report(&self.state);
        let outcome = self.body.travel_to(beacon).await;
        let counters = &mut self.state.counters;
        *match outcome {
            Travel::Arrived => &mut counters.goto_arrived,
            Travel::LostSight => &mut counters.goto_lost_sight,
            Travel::GaveUp => &mut counters.goto_gave_up,
            Travel::TargetGone => &mut counters.goto_target_gone,
        } += 1;
        if outcome != Travel::Arrived {
            self.state.c = None;
            self.state.n = None;
            return;
        }
        self.state.p = self.state.c;
        self.state.c = Some(beacon);
        self.state.n = None;
        if self.is_food(Some(beacon)) {
            self.body.pick_up_food().await;
            self.state.food = true;
            self.state.r_foraging = self.params.reward;
            self.state.mode = Mode::Ferrying;
        } else if self.is_nest(Some(beacon)) {
            let arrived_with_food = self.body.drop_food().await;
            self.state.food = false;
            self.state.r_ferrying = self.params.reward;
            self.state.mode = Mode::Foraging;
            if arrived_with_food && !self.state.carrying.is_empty() && self.rand(self.params.acquire.p_return) {
                let returned = self.state.carrying.pop().expect("checked non-empty");
                let _ = self.link.unlock(returned).await; // D33: the carrier's lock ends here
                self.body.return_to_dispenser(returned).await;
                self.state.counters.beacons_returned += 1;
            }
        }
    }

    /// CanDeploy: (1) the last deployment did not fail, or nothing is in sight; (2) a
    /// beacon to deploy; (3) a reasonable place: fewer than four neighbors, or a gap of
    /// more than 90 degrees between angularly consecutive ones.
    pub fn can_deploy(&self, neighbors: &[Neighbor]) -> Result<(), Unmet> {
        if self.state.deploy_failed && !neighbors.is_empty() {
            return Err(Unmet(1));
        }
        if self.state.carrying.is_empty() {
            return Err(Unmet(2));
        }
        // D44: after MoveBeacon the survey's bearings were taken elsewhere: no place known.
        let surrounded = neighbors.len() >= 4 && largest_gap(neighbors).1 <= core::f64::consts::FRAC_PI_2;
        if surrounded || self.survey.moved_since {
            return Err(Unmet(3));
        }
        Ok(())
    }

    /// Deploy: walk to the middle of the largest angular gap (any direction with nothing in
    /// sight, D10) at `fraction` of range (D11); fail if blocked, or if a beacon not seen
    /// before is now in sight close to the spot (D12). On success the beacon joins the
    /// network, unlocked, and becomes `c`; on failure the robot keeps it and `c` is unknown.
    pub async fn deploy(&mut self) {
        let direction = if self.survey.neighbors.is_empty() {
            self.rng.random::<f64>() * core::f64::consts::TAU
        } else {
            largest_gap(&self.survey.neighbors).0
        };
        let spot = Vec2::from_angle(direction) * (self.params.deploy.fraction * self.params.beacon_range);
        self.state.counters.deploy_tries += 1;
        self.body.report(&self.state);
        let walk = self.body.walk_to(spot).await;
        let placed = walk == Walk::Arrived && self.spot_is_clear().await;
        let counters = &mut self.state.counters;
        *match walk {
            Walk::Arrived if placed => &mut counters.deploys,
            Walk::Arrived => &mut counters.deploy_failed_spot_check,
            Walk::RobotOnSpot => &mut counters.deploy_failed_robot_on_spot,
            Walk::Wall => &mut counters.deploy_failed_wall,
            Walk::GaveUp => &mut counters.deploy_failed_gave_up,
            Walk::TooLong => &mut counters.deploy_failed_too_long,
        } += 1;
        let beacon = self.state.carrying.last().copied();
        match beacon {
            Some(beacon) if placed => {
                self.body.put_down(beacon).await;
                self.state.carrying.pop();
                let _ = self.link.set_status(beacon, Status::Deployed).await;
                let _ = self.link.unlock(beacon).await; // D33: deployed beacons are free
                self.state.p = self.state.c;
                self.state.c = Some(beacon);
            }
            _ => {
                self.state.c = None;
                self.state.deploy_failed = true;
            }
        }
    }

    /// The deploy check (D12, D31): look again from the spot; a beacon not in the survey's
    /// sightings within `min_spacing` of range means the place was misjudged.
    async fn spot_is_clear(&mut self) -> bool {
        self.body.report(&self.state);
        self.body.look(&mut self.looked).await;
        let too_close = self.params.deploy.min_spacing * self.params.beacon_range;
        let seen_before = &self.survey.seen;
        !self.looked.iter().any(|s| {
            s.offset.length() < too_close && !seen_before.iter().any(|before| before.beacon == s.beacon)
        })
    }

    /// NextWanderBeacon: the neighbor with the highest WANDERING value (D32: ties go to the
    /// lowest id).
    pub fn next_wander_beacon(&self, neighbors: &[Neighbor]) -> Option<BeaconId> {
        best_by(neighbors, |b| b.reading.pheromones.wandering).map(|b| b.id)
    }

    /// Panic: forget `p`, spiral until a deployed beacon other than `c` is in sight (or the
    /// search gives up, D13), then `c` is unknown.
    pub async fn panic(&mut self) {
        self.state.p = None;
        self.body.report(&self.state);
        let found = self.body.spiral_search(self.state.c).await;
        let counters = &mut self.state.counters;
        *if found { &mut counters.panics_found_network } else { &mut counters.panics_gave_up } += 1;
        self.state.c = None;
    }

    /// D26: the nest and the food are immobile beacons: never moved, never removed.
    /// Reported as condition 0, ahead of the paper's numbered ones.
    fn c_is_regular(&self) -> Result<(), Unmet> {
        let landmark = self.is_nest(self.state.c) || self.is_food(self.state.c);
        if landmark { Err(Unmet(0)) } else { Ok(()) }
    }

    fn seen_p(&self, neighbors: &[Neighbor]) -> Option<Neighbor> {
        let p = self.state.p?;
        neighbors.iter().find(|b| b.id == p).copied()
    }

    fn seen_n(&self, neighbors: &[Neighbor]) -> Option<Neighbor> {
        let n = self.state.n?;
        neighbors.iter().find(|b| b.id == n).copied()
    }

    /// Are two surveyed beacons within range of each other? D41: computed from where the
    /// robot saw them, in its own frame.
    fn in_range(&self, a: &Neighbor, b: &Neighbor) -> bool {
        a.offset.distance(b.offset) <= self.params.beacon_range
    }
}

/// The first element with the greatest `key`.
fn best_by(neighbors: &[Neighbor], key: impl Fn(&Neighbor) -> f64) -> Option<&Neighbor> {
    neighbors.iter().fold(None, |best: Option<&Neighbor>, b| match best {
        Some(best) if key(best) >= key(b) => Some(best),
        _ => Some(b),
    })
}

fn strictly_monotone(a: f64, b: f64, c: f64) -> bool {
    (a < b && b < c) || (a > b && b > c)
}

fn both_zero_or_both_not(pheromones: &Pheromones) -> bool {
    (pheromones.foraging == 0.0) == (pheromones.ferrying == 0.0)
}

/// The largest angular gap between angularly consecutive neighbors as seen from the robot:
/// (bearing of its middle, its width). One neighbor leaves a full turn. Each neighbor's
/// gap runs to the nearest bearing counter-clockwise of it: quadratic, with no limit on
/// the number of neighbors, and called once or twice per deploy decision.
fn largest_gap(neighbors: &[Neighbor]) -> (f64, f64) {
    use core::f64::consts::TAU;
    // Each bearing taken once: on the stack for the usual few dozen neighbors, so a
    // warm run allocates nothing here.
    let (mut stack, mut heap) = ([0.0; 64], Vec::new());
    let bearings: &mut [f64] = if neighbors.len() <= stack.len() {
        &mut stack[..neighbors.len()]
    } else {
        heap.resize(neighbors.len(), 0.0);
        &mut heap
    };
    for (bearing, neighbor) in bearings.iter_mut().zip(neighbors) {
        *bearing = wrap_angle(neighbor.offset.angle());
    }
    let mut best = (0.0, -1.0);
    for (i, &start) in bearings.iter().enumerate() {
        let width = bearings
            .iter()
            .enumerate()
            .filter(|&(j, _)| j != i)
            .map(|(_, &to)| {
                let turn = to - start;
                if turn <= 0.0 { turn + TAU } else { turn }
            })
            .fold(TAU, f64::min);
        if width > best.1 {
            best = (wrap_angle(start + width / 2.0), width);
        }
    }
    best
}

/// Seeds for robot controllers and the world, all from one run seed (DESIGN 1.4): stream
/// 0 is the world's, stream `i + 1` robot `i`'s.
pub fn rng_stream(seed: u64, stream: u64) -> ChaCha8Rng {
    use rand::SeedableRng;
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    rng.set_stream(stream);
    rng
}

/// Rand(p) on any generator: one uniform draw in [0, 1), true when below `p`. The world's
/// random events use it too, so every probability means the same everywhere.
pub fn rand_with(rng: &mut impl RngCore, p: f64) -> bool {
    rng.random::<f64>() < p
}
