//! Motor programs and motion: how robots turn, drive, collide and go around each other.
//!
//! Robots move one after another in index order; each move is swept against walls,
//! landmarks and the robots' current positions, so no two robots ever overlap and none
//! leaves the field.

use core::f64::consts::TAU;

use forage_core::{BeaconId, RobotId, Travel, Vec2, Walk};

use crate::contact::{circle_contact, SKIN};
use crate::port::Reply;
use crate::program::{Detour, Program, Route, SpiralState, TravelState};
use crate::world::{Beacon, World};

/// How many robots ahead `advance_programs` asks the cache for a robot's cells. At 25,600
/// robots one did less well; four had the fewest cycles of five turns, two the lower median
/// (benches/RESULTS.md).
const PREFETCH_AHEAD: u32 = 2;

/// What a move ran into first.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Contact {
    /// Unit normal of the obstacle's surface, pointing at the robot.
    pub normal: Vec2,
    /// The robot run into (a bump), or `None` for a wall or landmark.
    pub robot: Option<RobotId>,
    /// A wall inside the field (`field.walls`), not the border or a landmark.
    pub wall: bool,
}

/// Stage: every released robot's motor program advances one step, and the step is
/// booked in the world's time use.
pub fn advance_programs(world: &mut World) {
    for i in world.robots.ids() {
        // The cells robot i + PREFETCH_AHEAD's move will query come into the cache while the
        // robots before it move.
        world.robot_grid.prefetch_around(i.0 + PREFETCH_AHEAD);
        if !world.robots[i].released {
            world.time_use.time_in_nest += 1;
            continue;
        }
        // Each arm books its step, then copies out the state the step changes and writes
        // back only that: copying the whole program out and back, and matching it twice,
        // cost a twentieth of a run (benches/RESULTS.md).
        match world.robots[i].program {
            Program::Look { steps_left } => {
                world.time_use.time_surveying += 1;
                // Turn in place; after the last step the heading is where it started.
                let turn = world.constants.look_turn;
                let robot = &mut world.robots[i];
                robot.heading = robot.heading.turned(turn).normalized_or(robot.heading);
                robot.program = if steps_left <= 1 { Program::Looked } else { Program::Look { steps_left: steps_left - 1 } };
            }
            Program::Travel(TravelState { waiting: None, target, mut route, .. }) => {
                world.time_use.time_travelling += 1;
                let outcome = advance_travel(world, i, target, &mut route);
                match outcome {
                    Some(outcome) => world.robots[i].program = Program::Finished(Reply::Travel(outcome)),
                    None => {
                        let program = &mut world.robots[i].program;
                        debug_assert!(matches!(program, Program::Travel(_)), "a travel step that goes on stays a travel");
                        if let Program::Travel(travel) = program {
                            travel.route = route;
                        }
                    }
                }
            }
            Program::Walk { target, mut route, mut steps } => {
                world.time_use.time_walking += 1;
                let outcome = advance_walk(world, i, target, &mut route, &mut steps);
                world.robots[i].program = match outcome {
                    Some(outcome) => Program::Finished(Reply::Walk(outcome)),
                    None => Program::Walk { target, route, steps },
                };
            }
            Program::Spiral(mut spiral) => {
                world.time_use.time_spiralling += 1;
                advance_spiral(world, i, &mut spiral);
                world.robots[i].program = Program::Spiral(spiral);
            }
            // Standing still, looking for a lost target (the sensing stage counts down).
            Program::Travel(_) => world.time_use.time_waiting_for_sight += 1,
            Program::Idle | Program::Looked | Program::Finished(_) => {}
        }
        book_place(world, i);
    }
}

/// Time use: a step spent at the nest or at the food, within interaction distance of its
/// edge (where a robot interacts with it).
fn book_place(world: &mut World, i: RobotId) {
    let position = world.robots[i].position;
    let reach = world.constants.beacons.interaction_distance + 1e-6;
    let at = |landmarks: &[Beacon]| {
        landmarks.iter().any(|b| {
            let limit = b.radius + reach;
            (position - b.position).length_squared() <= limit * limit
        })
    };
    let (nests, foods) = world.beacons.landmark_list().split_at(world.beacons.nests.len());
    let (at_nest, at_food) = (at(nests), at(foods));
    world.time_use.time_at_nest += u64::from(at_nest);
    world.time_use.time_at_food += u64::from(at_food);
}

/// Turn towards `direction` (a unit vector) at rotation speed; true once facing it.
/// Headings are unit vectors, so driving straight needs no trigonometry.
fn turn_towards(world: &mut World, i: RobotId, direction: Vec2) -> bool {
    let constants = &world.constants;
    let robot = &mut world.robots[i];
    if robot.heading.dot(direction) >= constants.rotation_turn.x {
        robot.heading = direction; // within one step's turn
        return true;
    }
    let turn = constants.rotation_turn;
    // Turn the short way round; exactly behind, turn left.
    let turn = if robot.heading.cross(direction) >= 0.0 { turn } else { Vec2::new(turn.x, -turn.y) };
    robot.heading = robot.heading.turned(turn).normalized_or(direction);
    false
}

/// One step along `route` towards `goal`: turn, or drive (sliding along what it touches).
/// Returns `None` while turning, else what the move ran into.
// Inlined, as `move_robot` is: each is called once every travel step, and the calls passed
// their answers through memory (2% of a run's instructions each; benches/RESULTS.md).
#[inline(always)]
fn drive(world: &mut World, i: RobotId, route: &mut Route, goal: Vec2) -> Option<Option<Contact>> {
    let (position, heading) = (world.robots[i].position, world.robots[i].heading);
    // The goal's distance, once: `normalized_or` and `distance` would each take this root.
    let to_goal = goal - position;
    let distance = to_goal.length();
    let direction = match route.detour {
        Some(detour) => detour.direction,
        None if distance > 0.0 => to_goal / distance,
        None => heading,
    };
    if !turn_towards(world, i, direction) {
        return None;
    }
    let speed = world.constants.robots.forward_speed;
    let length = match &mut route.detour {
        Some(detour) => {
            let length = speed.min(detour.distance_left);
            detour.distance_left -= length;
            length
        }
        None => speed.min(distance),
    };
    let contact = move_robot(world, i, direction * length, true);
    // A sidestep ends when done, or at once when it runs into something.
    if route.detour.is_some_and(|d| d.distance_left <= 0.0 || contact.is_some()) {
        route.detour = None;
        return Some(None);
    }
    Some(contact)
}

/// After a move towards the goal that ran into a robot (a bump), or that a wall inside
/// the field held back to less than half a step (D53): give up with P_give_up (true)
/// where `may_give_up`, or sidestep to the left for one detour distance, then head for the
/// goal again (D25). Pressing on into a robot that does not move is a bump each time.
fn gives_up_after_bump(world: &mut World, i: RobotId, route: &mut Route, contact: Option<Contact>, moved: f64, may_give_up: bool) -> bool {
    let held_by_wall = |c: Contact| c.wall && moved < 0.5 * world.constants.robots.forward_speed;
    if contact.is_none_or(|c| c.robot.is_none() && !held_by_wall(c)) {
        return false;
    }
    if may_give_up && world.rand(world.constants.probabilities.p_give_up) {
        return true;
    }
    let direction = world.robots[i].heading.perpendicular();
    route.detour = Some(Detour { direction, distance_left: world.constants.world.detour_distance });
    false
}

fn advance_travel(world: &mut World, i: RobotId, target: BeaconId, route: &mut Route) -> Option<Travel> {
    let (goal, from) = (world.beacons.get(target).position, world.robots[i].position);
    let contact = drive(world, i, route, goal)?;
    if world.arrived_at(i, target, contact.is_some()) {
        return Some(Travel::Arrived);
    }
    // How far the move got matters only after a contact (a wall holding it back).
    if contact.is_some() {
        let moved = world.robots[i].position.distance(from);
        if gives_up_after_bump(world, i, route, contact, moved, true) {
            return Some(Travel::GaveUp);
        }
    }
    None
}

/// D30: the deploy walk and the carry of MoveBeacon. "An obstacle (such as a robot) in the
/// way of deploying at a given location" (the paper) is one at the location: a robot
/// touched while it stands on the spot, or a wall or landmark touched on the straight way
/// there. Robots met on the way are gone around as in GoTo (D25), without P_give_up, which
/// the paper defines for GoTo; `walk_gives_up` restores D30's first reading, which gave up
/// there too. A walk not there after `walk_max_steps` ends (D51).
fn advance_walk(world: &mut World, i: RobotId, target: Vec2, route: &mut Route, steps: &mut u64) -> Option<Walk> {
    if world.robots[i].position.distance(target) <= SKIN {
        return Some(Walk::Arrived);
    }
    *steps += 1;
    let Some(contact) = drive(world, i, route, target) else {
        return (*steps >= world.constants.world.walk_max_steps).then_some(Walk::TooLong);
    };
    match contact {
        Some(Contact { robot: None, .. }) => return Some(Walk::Wall),
        Some(Contact { robot: Some(other), .. })
            if world.robots[other].position.distance(target) < 2.0 * world.constants.robots.radius =>
        {
            return Some(Walk::RobotOnSpot);
        }
        // Walls and landmarks ended the walk above: only robots are left to go around.
        _ if gives_up_after_bump(world, i, route, contact, f64::INFINITY, world.constants.world.walk_gives_up) => {
            return Some(Walk::GaveUp);
        }
        _ => {}
    }
    if world.robots[i].position.distance(target) <= SKIN {
        Some(Walk::Arrived)
    } else {
        (*steps >= world.constants.world.walk_max_steps).then_some(Walk::TooLong)
    }
}

fn advance_spiral(world: &mut World, i: RobotId, spiral: &mut SpiralState) {
    let constants = &world.constants;
    let radius = 2.0 * constants.robots.radius * spiral.turned / TAU;
    let turn = constants.robots.rotation_speed.min(constants.robots.forward_speed / radius.max(f64::MIN_POSITIVE));
    let speed = constants.robots.forward_speed;
    spiral.turned += turn;
    spiral.steps += 1;
    let robot = &mut world.robots[i];
    robot.heading = robot.heading.turned(Vec2::from_angle(turn)).normalized_or(robot.heading);
    let heading = robot.heading;
    move_robot(world, i, heading * speed, true);
}

/// Move robot `i` by `displacement`, stopping at the first contact; with `slide`, the rest
/// of the move continues along the obstacle's surface. Returns the first contact.
#[inline(always)]
pub fn move_robot(world: &mut World, i: RobotId, displacement: Vec2, slide: bool) -> Option<Contact> {
    let from = world.robots[i].position;
    let (t, contact) = sweep(world, i, from, displacement);
    let mut to = from + displacement * t;
    if let (true, Some(first)) = (slide, contact) {
        let rest = displacement * (1.0 - t);
        let into = rest.dot(first.normal);
        if into < 0.0 {
            let along = rest - first.normal * into;
            let (t2, _) = sweep(world, i, to, along);
            to = to + along * t2;
        }
    }
    world.robot_grid.relocate(i.0, to);
    world.robots[i].position = to;
    world.time_use.time_bumping += u64::from(contact.is_some_and(|c| c.robot.is_some()));
    contact
}

/// The fraction of `displacement` robot `i` can move from `from` before touching
/// anything, and what it would touch.
fn sweep(world: &World, i: RobotId, from: Vec2, displacement: Vec2) -> (f64, Option<Contact>) {
    let length = displacement.length();
    if length == 0.0 {
        return (0.0, None);
    }
    let constants = &world.constants;
    let r = constants.robots.radius;
    let mut best = (1.0, None);
    let mut consider = |t: f64, normal: Vec2, robot: Option<RobotId>, wall: bool| {
        if t < best.0 {
            best = (t, Some(Contact { normal, robot, wall }));
        }
    };
    // Walls: the robot's centre stays within [r, size - r] on both axes. A wall more than
    // two moves away is skipped: its fraction would be at least 2, whatever the rounding.
    let walls = [
        (displacement.x < 0.0, from.x - r, -displacement.x, Vec2::new(1.0, 0.0)),
        (displacement.x > 0.0, constants.field.width - r - from.x, displacement.x, Vec2::new(-1.0, 0.0)),
        (displacement.y < 0.0, from.y - r, -displacement.y, Vec2::new(0.0, 1.0)),
        (displacement.y > 0.0, constants.field.height - r - from.y, displacement.y, Vec2::new(0.0, -1.0)),
    ];
    for (moving_towards, room, speed, normal) in walls {
        if moving_towards && room <= 2.0 * (length + SKIN) {
            consider((room / speed - SKIN / length).max(0.0), normal, None, false);
        }
    }
    for landmark in world.beacons.landmarks() {
        let b = world.beacons.get(landmark);
        if let Some((t, normal)) = circle_contact(from, displacement, length, b.position, b.radius + r) {
            consider(t, normal, None, false);
        }
    }
    if let Some((t, normal)) = world.walls.contact(from, displacement, length, r) {
        consider(t, normal, None, true);
    }
    world.robot_grid.for_each_near(from, 2.0 * r + length, |j, other| {
        if RobotId(j) != i {
            if let Some((t, normal)) = circle_contact(from, displacement, length, other, 2.0 * r) {
                consider(t, normal, Some(RobotId(j)), false);
            }
        }
    });
    best
}

/// Is `point` a free place for a robot: where one can stand, and clear of every robot in
/// the field but `except`?
pub fn is_free(world: &World, point: Vec2, except: Option<RobotId>) -> bool {
    if !can_stand(world, point) {
        return false;
    }
    let r = world.constants.robots.radius;
    !world.robot_grid.any_near(point, 2.0 * r, |j, other| Some(RobotId(j)) != except && other.distance(point) < 2.0 * r + SKIN)
}

/// Can a robot stand at `point`: inside the field, clear of the landmarks and the walls?
/// (Also where a beacon can lie for robots to reach it.)
pub fn can_stand(world: &World, point: Vec2) -> bool {
    let constants = &world.constants;
    let r = constants.robots.radius;
    let inside = point.x >= r && point.x <= constants.field.width - r && point.y >= r && point.y <= constants.field.height - r;
    let clear_of_landmarks = || {
        world.beacons.landmarks().all(|landmark| {
            let b = world.beacons.get(landmark);
            point.distance(b.position) >= b.radius + r + SKIN
        })
    };
    inside && clear_of_landmarks() && world.walls.clear(point, r)
}
