//! Mote-to-mote exchange (beyond the paper, D56): the paper's future work, "sensor motes can
//! also easily communicate with one another". Deployed beacons broadcast their pheromones,
//! and the deployed beacons in range take Equation 1 from them without a reward, so the
//! network runs value iteration by itself between the robots' visits. The world is the
//! motes' radio: it knows who is in range of whom. With the beacons on the network each
//! offer goes to the hearer's mote as `POST /b/offer` (docs/protocol.md 3.10).
//!
//! Off in the paper's scenarios: the stage then returns at once and draws nothing.

use forage_core::{BeaconId, Status};

use crate::world::{Place, World};

/// Stage: each deployed mote in the field whose turn it is (every `exchange.period` steps,
/// phased by its id so the radio's load is spread) and that has budget left broadcasts its
/// pheromones; each deployed mote in range hears it, unless the message is lost, and
/// absorbs it. Motes broadcast in id order, each what it holds at its turn.
pub fn exchange_pheromones(world: &mut World) {
    let spec = world.constants.exchange;
    if spec.period == 0 {
        return;
    }
    let now = world.step;
    let mut hearers = std::mem::take(&mut world.scratch);
    for id in 0..world.beacons.list.len() {
        let sender = &world.beacons.list[id];
        let due = (now + id as u64) % spec.period == 0;
        let afford = spec.budget == 0 || sender.broadcasts < spec.budget;
        if !due || !afford || sender.place != Place::Field || world.beacons.status(BeaconId(id as u32)) != Status::Deployed {
            continue;
        }
        let (from, reach) = (sender.position, spec.range + sender.radius);
        let held = world.beacons.memory(BeaconId(id as u32)).pheromones_at(now, &world.constants.beacon);
        let offer = held.offered(world.constants.controller.gamma, world.constants.controller.epsilon);
        world.beacons.list[id].broadcasts += 1;
        world.radio.mote_broadcasts += 1;
        hearers.clear();
        let beacons = &world.beacons;
        let in_range = |hearer: BeaconId| {
            let b = beacons.get(hearer);
            hearer.0 as usize != id && from.distance(b.position) - b.radius <= reach
        };
        hearers.extend(beacons.landmarks().filter(|&landmark| in_range(landmark)));
        beacons.grid.for_each_near(from, reach, |hearer, _| {
            if in_range(BeaconId(hearer)) && beacons.status(BeaconId(hearer)) == Status::Deployed {
                hearers.push(BeaconId(hearer));
            }
        });
        // The grid visits cells, not ids: hear in id order, so that losses are drawn alike.
        hearers.sort_unstable();
        for &hearer in &hearers {
            if world.rand(spec.loss) {
                continue;
            }
            let config = world.constants.beacon;
            if world.beacons.take_offer(hearer, now, offer, &config) {
                world.radio.exchange_updates += 1;
            }
        }
    }
    world.scratch = hearers;
}
