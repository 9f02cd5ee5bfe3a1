//! Scheduled events: the strip removal of SPEC section 5 (Figure 7), and a food source
//! that moves (beyond the paper).

use forage_core::{BeaconId, BeaconKind, RobotId, Vec2};

use crate::motion::{can_stand, is_free};
use crate::scenario::EventSpec;
use crate::world::{Place, World};

/// Stage: apply every event scheduled for the step that has just run (D35: after sensing,
/// before this step's measurement).
pub fn apply_events(world: &mut World, events: &[EventSpec]) {
    let now = world.step;
    for event in events.iter().filter(|event| event.step() == now) {
        match *event {
            EventSpec::StripRemoval { width, .. } => remove_strip(world, width),
            EventSpec::FoodMove { food, x, y, .. } => move_food(world, food, Vec2::new(x, y)),
        }
    }
}

/// D54: the food source `food` is carried to `to`. Its beacon goes with it, memory and
/// all, so the pheromones that led to it now lead to where it was, until the robots
/// learn the new way. Each robot it now covers is pushed straight out to the nearest
/// free place, and so is each beacon lying there (a robot could reach it no more).
pub fn move_food(world: &mut World, food: u32, to: Vec2) {
    let id = world.beacons.foods[food as usize];
    let beacon = &mut world.beacons.list[id.0 as usize];
    beacon.position = to;
    let clearance = beacon.radius + world.constants.robots.radius;
    for i in world.robots.ids() {
        let position = world.robots[i].position;
        if !world.robots[i].released || position.distance(to) >= clearance {
            continue;
        }
        if let Some(spot) = spot_around(world, to, clearance, position, |world, spot| is_free(world, spot, Some(i))) {
            world.robot_grid.relocate(i.0, spot);
            world.robots[i].position = spot;
        }
    }
    for beacon in 0..world.beacons.list.len() {
        let b = &world.beacons.list[beacon];
        if b.kind != BeaconKind::Regular || b.place != Place::Field || b.position.distance(to) >= clearance {
            continue;
        }
        if let Some(spot) = spot_around(world, to, clearance, b.position, can_stand) {
            world.beacons.grid.relocate(beacon as u32, spot);
            world.beacons.list[beacon].position = spot;
        }
    }
}

/// The place nearest the disk of `clearance` around `centre`, on the side of `from`, that
/// `takes` and that no wall parts from `from`: round the disk's rim (alternating either
/// side), then a robot's diameter further out, and so on.
fn spot_around(world: &World, centre: Vec2, clearance: f64, from: Vec2, takes: impl Fn(&World, Vec2) -> bool) -> Option<Vec2> {
    let outwards = (from - centre).normalized_or(Vec2::new(1.0, 0.0));
    let spacing = 2.2 * world.constants.robots.radius;
    let reach = libm::hypot(world.constants.field.width, world.constants.field.height);
    (0..=(reach / spacing).ceil() as u32).find_map(|ring| {
        let distance = clearance + spacing * (0.05 + f64::from(ring));
        let around = (core::f64::consts::TAU * distance / spacing).floor().max(1.0) as i64;
        (0..around).find_map(|k| {
            let turns = if k % 2 == 0 { k / 2 } else { -(k + 1) / 2 };
            let angle = core::f64::consts::TAU * turns as f64 / around as f64;
            let spot = centre + outwards.turned(Vec2::from_angle(angle)) * distance;
            (takes(world, spot) && !world.walls.between(from, spot)).then_some(spot)
        })
    })
}

/// D19, D36: every regular beacon lying in the vertical strip of `width` centred on the field
/// is gone for good (carried ones travel on with their robot), and every robot inside the
/// strip is pushed out to its nearer border.
pub fn remove_strip(world: &mut World, width: f64) {
    if width == 0.0 {
        return; // the control treatment of Figure 7: nothing removed
    }
    let center = world.constants.field.width / 2.0;
    let half = width / 2.0;
    for id in 0..world.beacons.list.len() {
        let b = &world.beacons.list[id];
        if b.kind == BeaconKind::Regular && b.place == Place::Field && (b.position.x - center).abs() <= half {
            world.beacons.take_from_field(BeaconId(id as u32), Place::Removed);
            if let Some(remote) = &world.beacons.remote {
                remote.remove(BeaconId(id as u32));
            }
        }
    }
    let r = world.constants.robots.radius;
    for i in world.robots.ids() {
        let position = world.robots[i].position;
        if !world.robots[i].released || (position.x - center).abs() >= half + r {
            continue;
        }
        let side = if position.x < center { -1.0 } else { 1.0 };
        if let Some(spot) = free_spot_outside(world, i, Vec2::new(center + side * (half + r), position.y), side) {
            world.robot_grid.relocate(i.0, spot);
            world.robots[i].position = spot;
        }
    }
}

/// The free place nearest `start` on the outer side of the strip border: first along the
/// border (alternating up and down), then one robot diameter further out, and so on.
fn free_spot_outside(world: &World, robot: RobotId, start: Vec2, side: f64) -> Option<Vec2> {
    let spacing = 2.2 * world.constants.robots.radius;
    let rows = (world.constants.field.height / spacing).ceil() as i64;
    let columns = (world.constants.field.width / spacing).ceil() as i64;
    (0..=columns).find_map(|column| {
        let x = start.x + side * column as f64 * spacing;
        (0..=2 * rows).find_map(|k| {
            let offset = if k % 2 == 0 { k / 2 } else { -(k + 1) / 2 };
            let spot = Vec2::new(x, start.y + offset as f64 * spacing);
            is_free(world, spot, Some(robot)).then_some(spot)
        })
    })
}
