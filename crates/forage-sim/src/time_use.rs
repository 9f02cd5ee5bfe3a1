//! Where the robots' time went: the world's own tally, which the measurements count in
//! windows and views show, in a module of its own so that the world need not know them.

use forage_core::tallies;

tallies! {
    /// Where the robots' time went, in robot-steps summed over robots, and their trips.
    pub struct TimeUse {
        /// Robot-steps waiting in the nest to be released (D37).
        time_in_nest,
        /// Robot-steps turning to survey (D3), the deploy spot check included.
        time_surveying,
        /// Robot-steps on the way to a beacon (GoTo, or to an inactive beacon to pick up).
        time_travelling,
        /// Robot-steps standing, waiting for a lost target to reappear (D9, D21).
        time_waiting_for_sight,
        /// Robot-steps walking to a point: a deploy, or MoveBeacon's carry (D30).
        time_walking,
        /// Robot-steps in a panic spiral (D13).
        time_spiralling,
        /// Robot-steps whose move ran into another robot (a bump, D25).
        time_bumping,
        /// Robot-steps within interaction distance of the nest's edge.
        time_at_nest,
        /// Robot-steps within interaction distance of the food's edge.
        time_at_food,
        /// Pellets picked up at the food.
        pellets_picked_up,
        /// Steps from leaving the nest (a delivery, or the release) to picking up a pellet,
        /// summed over the pellets picked up.
        trip_steps_to_food,
        /// Steps from picking up a pellet to delivering it, summed over the pellets delivered.
        trip_steps_to_nest,
    }
}
