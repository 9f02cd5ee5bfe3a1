//! Snapshots: what a view (the browser viewer, a recording, a rendered frame) needs of the
//! world at one step, as plain numbers. Taking one reads the world and changes nothing, so
//! a run is the same watched or not (DESIGN 1.2).

use forage_core::{BeaconId, BeaconKind, Counters, Mode, Status};

use crate::measure::Totals;
use crate::time_use::TimeUse;
use crate::program::Program;
use crate::world::{Place, World};

/// The parts of a run that never change: the stage a view draws on, and the names of the
/// codes a snapshot uses. Serialized as it is for views (the Python binding's `layout`).
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct Layout {
    pub width: f64,
    pub height: f64,
    pub robot_radius: f64,
    pub beacon_range: f64,
    pub interaction_distance: f64,
    /// (x, y, radius) of each nest and each food source, where they stand when the layout
    /// is taken: beacons 0, 1, ... in this order. A food source may move (`food_move`):
    /// views draw the landmarks where each snapshot's beacons are, with these radii.
    pub nests: Vec<(f64, f64, f64)>,
    pub foods: Vec<(f64, f64, f64)>,
    /// The walls inside the field, as segments (x1, y1, x2, y2), and the closed ones
    /// also as the solid polygons they bound.
    pub walls: Vec<(f64, f64, f64, f64)>,
    pub solid_walls: Vec<Vec<(f64, f64)>>,
    /// Names of [`Snapshot::activity`]'s values, in order.
    pub activity: Vec<&'static str>,
    /// Names of [`RobotColumns::program`]'s codes ([`PROGRAMS`]).
    pub programs: &'static [&'static str],
    /// Names of [`BeaconColumns::place`]'s codes ([`PLACES`]).
    pub places: &'static [&'static str],
}

/// The robots as a view sees them, a column per field, a row per robot (a view draws
/// columns; serialized as they are, the Python binding's `snapshot`).
#[derive(Clone, Debug, Default, PartialEq, serde::Serialize)]
pub struct RobotColumns {
    pub x: Vec<f64>,
    pub y: Vec<f64>,
    /// Radians from the x axis.
    pub heading: Vec<f64>,
    pub released: Vec<bool>,
    pub ferrying: Vec<bool>,
    pub food: Vec<bool>,
    pub beacons_carried: Vec<u32>,
    /// Current, previous and next beacon ids, -1 for none.
    pub c: Vec<i64>,
    pub p: Vec<i64>,
    pub n: Vec<i64>,
    /// What the body is doing: see [`PROGRAMS`].
    pub program: Vec<u8>,
}

/// Names of [`RobotColumns::program`] values, in order.
pub const PROGRAMS: [&str; 6] = ["starting", "surveying", "travelling", "walking", "spiralling", "deciding"];

/// Names of [`BeaconColumns::place`] values, in order.
pub const PLACES: [&str; 4] = ["field", "carried", "dispenser", "removed"];

/// The beacons as a view sees them, a column per field, a row per beacon.
#[derive(Clone, Debug, Default, PartialEq, serde::Serialize)]
pub struct BeaconColumns {
    pub id: Vec<u32>,
    /// 0 nest, 1 food, 2 regular.
    pub kind: Vec<u8>,
    pub x: Vec<f64>,
    pub y: Vec<f64>,
    /// See [`PLACES`].
    pub place: Vec<u8>,
    pub deployed: Vec<bool>,
    /// Lock holder (robot index), -1 for none.
    pub lock: Vec<i64>,
    pub disused: Vec<bool>,
    pub foraging: Vec<f64>,
    pub ferrying: Vec<f64>,
    pub wandering: Vec<f64>,
}

/// The world at one step.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct Snapshot {
    pub step: u64,
    pub pellets_delivered: u64,
    pub robots: RobotColumns,
    pub beacons: BeaconColumns,
    /// What the robots did so far: the time use, then the controllers' counters summed
    /// over robots (the measurement series' window columns, counted from step 0).
    pub activity: Vec<u64>,
}

fn id_or_none(id: Option<forage_core::BeaconId>) -> i64 {
    id.map_or(-1, |b| i64::from(b.0))
}

impl World {
    /// The stage.
    pub fn layout(&self) -> Layout {
        let c = &self.constants;
        let disk = |id| {
            let b = self.beacons.get(id);
            (b.position.x, b.position.y, b.radius)
        };
        Layout {
            width: c.field.width,
            height: c.field.height,
            robot_radius: c.robots.radius,
            beacon_range: c.beacons.range,
            interaction_distance: c.beacons.interaction_distance,
            nests: self.beacons.nests.iter().map(|&id| disk(id)).collect(),
            foods: self.beacons.foods.iter().map(|&id| disk(id)).collect(),
            walls: self.walls.segments.iter().map(|s| (s.a.x, s.a.y, s.b.x, s.b.y)).collect(),
            solid_walls: self.walls.solids.iter().map(|polygon| polygon.iter().map(|p| (p.x, p.y)).collect()).collect(),
            activity: [&TimeUse::NAMES[..], &Counters::NAMES[..]].concat(),
            programs: &PROGRAMS,
            places: &PLACES,
        }
    }

    /// Everything a view draws, now.
    pub fn snapshot(&self) -> Snapshot {
        let mut robots = RobotColumns::default();
        for r in self.robots.iter() {
            robots.x.push(r.position.x);
            robots.y.push(r.position.y);
            robots.heading.push(r.heading.angle());
            robots.released.push(r.released);
            robots.ferrying.push(r.telemetry.mode == Mode::Ferrying);
            robots.food.push(r.food);
            robots.beacons_carried.push(r.beacons_carried);
            robots.c.push(id_or_none(r.telemetry.c));
            robots.p.push(id_or_none(r.telemetry.p));
            robots.n.push(id_or_none(r.telemetry.n));
            robots.program.push(match r.program {
                Program::Idle => 0,
                Program::Look { .. } => 1,
                Program::Travel(_) => 2,
                Program::Walk { .. } => 3,
                Program::Spiral(_) => 4,
                Program::Looked | Program::Finished(_) => 5,
            });
        }
        let mut beacons = BeaconColumns::default();
        for (id, b) in self.beacons.list.iter().enumerate() {
            let reading = self.beacons.memory(BeaconId(id as u32)).read(self.step, &self.constants.beacon);
            let at = match b.place {
                Place::Carried(robot) => self.robots[robot].position,
                _ => b.position,
            };
            beacons.id.push(id as u32);
            beacons.kind.push(match b.kind {
                BeaconKind::Nest => 0,
                BeaconKind::Food => 1,
                BeaconKind::Regular => 2,
            });
            beacons.x.push(at.x);
            beacons.y.push(at.y);
            beacons.place.push(match b.place {
                Place::Field => 0,
                Place::Carried(_) => 1,
                Place::Dispenser => 2,
                Place::Removed => 3,
            });
            beacons.deployed.push(reading.status == Status::Deployed);
            beacons.lock.push(reading.lock.map_or(-1, |holder| i64::from(holder.0)));
            beacons.disused.push(reading.disused);
            beacons.foraging.push(reading.pheromones.foraging);
            beacons.ferrying.push(reading.pheromones.ferrying);
            beacons.wandering.push(reading.pheromones.wandering);
        }
        let totals = Totals::of(self);
        let activity = [&totals.time_use.values()[..], &totals.counters.values()[..]].concat();
        Snapshot { step: self.step, pellets_delivered: self.pellets_delivered, robots, beacons, activity }
    }
}
