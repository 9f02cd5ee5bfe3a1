//! Scheduled events: the strip removal of SPEC section 5 (Figure 7).

use forage_core::{BeaconId, BeaconKind, Vec2};

use crate::motion::is_free;
use crate::scenario::EventSpec;
use crate::world::{Place, World};

/// Stage: apply every event scheduled for the step that has just run (D35: after sensing,
/// before this step's measurement).
pub fn apply_events(world: &mut World, events: &[EventSpec]) {
    for event in events {
        match *event {
            EventSpec::StripRemoval { step, width } if step == world.step => remove_strip(world, width),
            EventSpec::StripRemoval { .. } => {}
        }
    }
}

/// D19, D36: every regular beacon lying in the vertical strip of `width` centred on the field
/// is gone for good (carried ones travel on with their robot), and every robot inside the
/// strip is pushed out to its nearer border.
pub fn remove_strip(world: &mut World, width: f64) {
    if width == 0.0 {
        return; // the control treatment of Figure 7: nothing removed
    }
    let center = world.constants.width / 2.0;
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
    let r = world.constants.robot_radius;
    for i in 0..world.robots.len() {
        let position = world.robots[i].position;
        if !world.robots[i].released || (position.x - center).abs() >= half + r {
            continue;
        }
        let side = if position.x < center { -1.0 } else { 1.0 };
        if let Some(spot) = free_spot_outside(world, i, Vec2::new(center + side * (half + r), position.y), side) {
            world.robot_grid.relocate(i as u32, spot);
            world.robots[i].position = spot;
        }
    }
}

/// The free place nearest `start` on the outer side of the strip border: first along the
/// border (alternating up and down), then one robot diameter further out, and so on.
fn free_spot_outside(world: &World, robot: usize, start: Vec2, side: f64) -> Option<Vec2> {
    let spacing = 2.2 * world.constants.robot_radius;
    let rows = (world.constants.height / spacing).ceil() as i64;
    let columns = (world.constants.width / spacing).ceil() as i64;
    (0..=columns).find_map(|column| {
        let x = start.x + side * column as f64 * spacing;
        (0..=2 * rows).find_map(|k| {
            let offset = if k % 2 == 0 { k / 2 } else { -(k + 1) / 2 };
            let spot = Vec2::new(x, start.y + offset as f64 * spacing);
            is_free(world, spot, Some(robot)).then_some(spot)
        })
    })
}
