//! Sensing: what a robot sees, with occlusion by other robots (P_occlude, D14) and
//! motes that fail to answer (P_unreliable, D21).
//!
//! D21: occlusion and unreliability are drawn where the paper puts them, when a robot
//! looks around (a survey, the deploy spot check, the panic spiral's search); a robot on
//! its way to a target only checks that the target is still there, unless
//! `world.occlusion_in_travel` (D21's first reading) draws them again on the way.

use forage_core::{BeaconId, RobotId, Sighting, Status, Travel, Vec2};

use crate::program::{Program, TravelState};
use crate::port::Reply;
use crate::world::{Place, World};

/// What a travelling robot's sight check found (D21).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Sight {
    Seen,
    /// In the field and in range, but occluded or silent (D21's first reading only).
    Hidden,
    /// No longer in the field within range: carried off, removed or moved away.
    Gone,
}

impl Sight {
    /// How a GoTo ends when its target stays out of sight.
    fn failure(self) -> Travel {
        if self == Sight::Gone { Travel::TargetGone } else { Travel::LostSight }
    }
}

impl World {
    /// D14: each other robot next to the beacon (within interaction distance + robot
    /// radius of its edge) hides it from `observer` with probability P_occlude; with
    /// `occlusion_per_robot` off, one draw hides it when any robot is next to it.
    pub fn occluded(&mut self, observer: RobotId, beacon: BeaconId) -> bool {
        let p = self.constants.probabilities.p_occlude;
        if p == 0.0 {
            return false;
        }
        let b = self.beacons.get(beacon);
        let (center, reach) = (b.position, b.radius + self.constants.beacons.interaction_distance + self.constants.robots.radius);
        let next_to = |j: u32, other: Vec2| RobotId(j) != observer && other.distance(center) <= reach;
        let World { robot_grid, rng, .. } = self;
        // The search ends at the first robot that hides the beacon: no draw follows it.
        if self.constants.world.occlusion_per_robot {
            robot_grid.any_near(center, reach, |j, other| next_to(j, other) && forage_core::rand_with(rng, p))
        } else {
            robot_grid.any_near(center, reach, next_to) && forage_core::rand_with(rng, p)
        }
    }

    /// Another robot within interaction distance of this one's edge: an obstacle its
    /// sensors notice (D43).
    pub fn robot_alongside(&self, robot: RobotId) -> bool {
        let position = self.robots[robot].position;
        let reach = 2.0 * self.constants.robots.radius + self.constants.beacons.interaction_distance;
        self.robot_grid.any_near(position, reach, |j, other| RobotId(j) != robot && other.distance(position) <= reach)
    }

    /// Is the beacon lying in the field within range of the robot (from its edge), and
    /// not behind a wall that blocks sight (D53)?
    fn in_range(&self, robot: RobotId, beacon: BeaconId) -> bool {
        let b = self.beacons.get(beacon);
        b.place == Place::Field
            && self.gap_to(robot, beacon) <= self.constants.beacons.range
            && self.walls.sight(self.robots[robot].position, b.position)
    }

    /// In sight as a look sees it: in range, not occluded, and answering.
    pub fn target_in_sight(&mut self, robot: RobotId, beacon: BeaconId) -> bool {
        self.in_range(robot, beacon) && !self.occluded(robot, beacon) && !self.rand(self.constants.probabilities.p_unreliable)
    }

    /// D21: a travelling robot's check of its target: still in the field within range,
    /// and, in D21's first reading only, not occluded and answering.
    fn travel_sight(&mut self, robot: RobotId, beacon: BeaconId) -> Sight {
        if !self.in_range(robot, beacon) {
            Sight::Gone
        } else if self.constants.world.occlusion_in_travel && !self.target_in_sight(robot, beacon) {
            Sight::Hidden
        } else {
            Sight::Seen
        }
    }

    /// Beacons lying in the field within range of the robot, landmarks included, in id
    /// order; only deployed ones with `deployed_only`. Fills (and hands back) the world's
    /// scratch buffer, so surveys allocate nothing once warmed up.
    fn beacons_in_range(&mut self, robot: RobotId, deployed_only: bool) -> Vec<BeaconId> {
        let mut found = std::mem::take(&mut self.scratch);
        found.clear();
        found.extend(self.beacons.landmarks().filter(|&l| self.in_range(robot, l)));
        let (position, range) = (self.robots[robot].position, self.constants.beacons.range);
        let (beacons, walls) = (&self.beacons, &self.walls);
        beacons.grid.for_each_near(position, range, |id, at| {
            let wanted = !deployed_only || beacons.status(BeaconId(id)) == Status::Deployed;
            if wanted && at.distance(position) <= range && walls.sight(position, at) {
                found.push(BeaconId(id));
            }
        });
        found.sort_unstable();
        found
    }

    /// The end of a survey (D3, D32): every beacon in range and not occluded, in id order, as
    /// offsets in the robot's frame.
    pub fn look_around(&mut self, robot: RobotId, sightings: &mut Vec<Sighting>) {
        sightings.clear();
        let (position, heading) = (self.robots[robot].position, self.robots[robot].heading);
        let candidates = self.beacons_in_range(robot, false);
        for &beacon in &candidates {
            if !self.occluded(robot, beacon) {
                let b = self.beacons.get(beacon);
                sightings.push(Sighting { beacon, kind: b.kind, offset: (b.position - position).in_frame(heading) });
            }
        }
        self.scratch = candidates;
    }

    /// During a panic spiral (D38, checked every step): a deployed beacon other than
    /// `ignore` in sight?
    fn sees_network(&mut self, robot: RobotId, ignore: Option<BeaconId>) -> bool {
        let candidates = self.beacons_in_range(robot, true);
        let found = candidates.iter().any(|&beacon| Some(beacon) != ignore && self.target_in_sight(robot, beacon));
        self.scratch = candidates;
        found
    }
}

/// Stage: sight checks of travelling robots (D21) and the search of panicking ones (D13).
pub fn check_sight(world: &mut World) {
    // Copied out (plain numbers): the loop below changes the world.
    let (spec, interval) = (world.constants.world, world.constants.sight_check_interval);
    for i in world.robots.ids() {
        if !world.robots[i].released {
            continue;
        }
        // Most steps of a travel only count down to the next check: done in place.
        if let Program::Travel(TravelState { waiting: None, until_sight_check, .. }) = &mut world.robots[i].program {
            if *until_sight_check > 1 {
                *until_sight_check -= 1;
                continue;
            }
        }
        let next = match world.robots[i].program {
            Program::Travel(mut travel) => {
                let outcome = match travel.waiting {
                    Some(left) if left > 1 => {
                        travel.waiting = Some(left - 1);
                        None
                    }
                    Some(_) => {
                        // The wait is over: one more look, then give up.
                        match world.travel_sight(i, travel.target) {
                            Sight::Seen => {
                                travel.waiting = None;
                                travel.until_sight_check = interval;
                                None
                            }
                            lost => Some(lost.failure()),
                        }
                    }
                    None => {
                        travel.until_sight_check = interval;
                        match world.travel_sight(i, travel.target) {
                            Sight::Seen => None,
                            // D43 (the paper, over SPEC's first D21): where robots can hide the
                            // target on the way, sight lost with a robot sensed next to this one
                            // means going around it and on.
                            _ if spec.occlusion_in_travel && world.robot_alongside(i) => None,
                            lost if spec.lost_sight_wait == 0 => Some(lost.failure()),
                            _ => {
                                travel.waiting = Some(spec.lost_sight_wait);
                                None
                            }
                        }
                    }
                };
                match outcome {
                    Some(outcome) => Program::Finished(Reply::Travel(outcome)),
                    None => Program::Travel(travel),
                }
            }
            Program::Spiral(spiral) => {
                if world.sees_network(i, spiral.ignore) {
                    Program::Finished(Reply::Flag(true))
                } else if spiral.steps >= spec.panic_max_steps {
                    Program::Finished(Reply::Flag(false))
                } else {
                    continue;
                }
            }
            _ => continue,
        };
        world.robots[i].program = next;
    }
}

