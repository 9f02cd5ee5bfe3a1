//! The algorithm's own counters: what a robot's controller tried, and how each try ended.
//!
//! Telemetry, not state: nothing in the algorithm reads them. The controller counts as it
//! goes and hands them to the body with its state (`Body::report`), so a simulation sums
//! them into its measurements and a real robot logs them, from the same code.

/// The number of the paper's first condition that does not hold, for `can_*` checks.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Unmet(pub u8);

/// Declares a struct of `u64` tallies with their names in the same order, so that a name
/// and its value can never drift apart.
#[macro_export]
macro_rules! tallies {
    ($(#[$meta:meta])* $vis:vis struct $name:ident { $($(#[doc = $doc:expr])+ $field:ident,)+ }) => {
        $(#[$meta])*
        #[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
        $vis struct $name {
            $($(#[doc = $doc])+ pub $field: u64,)+
        }

        impl $name {
            /// Every tally zero.
            pub const ZERO: Self = Self { $($field: 0,)+ };

            /// The tallies' names, in the order of [`Self::values`].
            pub const NAMES: [&'static str; [$(stringify!($field)),+].len()] = [$(stringify!($field)),+];

            /// The tallies, in the order of [`Self::NAMES`].
            pub fn values(&self) -> [u64; Self::NAMES.len()] {
                [$(self.$field),+]
            }

            /// Tally by tally, `self` plus `other`.
            pub fn plus(&self, other: &Self) -> Self {
                Self { $($field: self.$field + other.$field,)+ }
            }

            /// Tally by tally, what was added since `earlier` (an earlier total of the same
            /// counts).
            pub fn since(&self, earlier: &Self) -> Self {
                Self { $($field: self.$field - earlier.$field,)+ }
            }
        }
    };
}

tallies! {
    /// One robot's counts since its start, each a count of events of the paper's functions.
    pub struct Counters {
        /// TryToAcquireBeacon took a beacon from the nest's dispenser.
        acquired_from_dispenser,
        /// TryToAcquireBeacon picked up an inactive beacon lying in the field.
        acquired_in_field,
        /// TryToAcquireBeacon got nothing: the lock was refused, the trip failed, or the
        /// dispenser was empty.
        acquire_failed,
        /// GoTo at the nest gave a carried beacon back to the dispenser (P_return).
        beacons_returned,
        /// Deploy was called.
        deploy_tries,
        /// Deploy put the beacon into the network.
        deploys,
        /// Deploy failed: a robot stood on the spot (D30).
        deploy_failed_robot_on_spot,
        /// Deploy failed: a wall or a landmark was in the way (D30).
        deploy_failed_wall,
        /// Deploy failed: gave up after bumping into a robot on the way (P_give_up; D30's
        /// first reading only).
        deploy_failed_gave_up,
        /// Deploy failed: the walk did not get there within `world.walk_max_steps` (D51).
        deploy_failed_too_long,
        /// Deploy failed: from the spot, a beacon not seen before was very close (D12).
        deploy_failed_spot_check,
        /// CanMoveBeacon held.
        can_move_ok,
        /// CanMoveBeacon failed at D26 (c is the nest or the food).
        can_move_unmet_0,
        /// CanMoveBeacon failed at its condition (1): no room to carry c.
        can_move_unmet_1,
        /// CanMoveBeacon failed at its condition (2): no monotone path p -> c -> n in sight.
        can_move_unmet_2,
        /// CanMoveBeacon failed at its condition (3): another robot holds c, p or n.
        can_move_unmet_3,
        /// CanMoveBeacon failed at its condition (4): the network is expanding here.
        can_move_unmet_4,
        /// CanMoveBeacon failed at its condition (5): moving c would break another path.
        can_move_unmet_5,
        /// MoveBeacon gave up: a lock on c, p or n was refused.
        move_locks_refused,
        /// MoveBeacon carried c towards the midpoint of p and n and put it down.
        moves,
        /// CanRemoveBeacon held.
        can_remove_ok,
        /// CanRemoveBeacon failed at D26 (c is the nest or the food).
        can_remove_unmet_0,
        /// CanRemoveBeacon failed at its condition (1): a lock on c, p or n (or p or n not in sight).
        can_remove_unmet_1,
        /// CanRemoveBeacon failed at its condition (2): one gradient zero at c, the other not.
        can_remove_unmet_2,
        /// CanRemoveBeacon failed at its condition (3): a used path might only be occluded.
        can_remove_unmet_3,
        /// CanRemoveBeacon failed at its condition (4): p and n do not reach each other.
        can_remove_unmet_4,
        /// CanRemoveBeacon failed at its condition (5): c is neither an island, alone and
        /// disused, nor redundant.
        can_remove_unmet_5,
        /// RemoveBeacon retired c.
        removes,
        /// RemoveBeacon retired c and took it along.
        removes_taken_along,
        /// GoTo arrived.
        goto_arrived,
        /// GoTo failed: the target stayed out of sight through the lost-sight wait (D9, D21).
        goto_lost_sight,
        /// GoTo failed: gave up after bumping into a robot (P_give_up).
        goto_gave_up,
        /// GoTo failed: the target was gone from the field or out of range (D21).
        goto_target_gone,
        /// Panic's spiral found the network.
        panics_found_network,
        /// Panic's spiral gave up (D13).
        panics_gave_up,
    }
}

impl Counters {
    /// Count the outcome of a CanMoveBeacon check.
    pub fn tally_can_move(&mut self, outcome: Result<(), Unmet>) {
        let c = self;
        tally(outcome, &mut c.can_move_ok, [
            &mut c.can_move_unmet_0,
            &mut c.can_move_unmet_1,
            &mut c.can_move_unmet_2,
            &mut c.can_move_unmet_3,
            &mut c.can_move_unmet_4,
            &mut c.can_move_unmet_5,
        ]);
    }

    /// Count the outcome of a CanRemoveBeacon check.
    pub fn tally_can_remove(&mut self, outcome: Result<(), Unmet>) {
        let c = self;
        tally(outcome, &mut c.can_remove_ok, [
            &mut c.can_remove_unmet_0,
            &mut c.can_remove_unmet_1,
            &mut c.can_remove_unmet_2,
            &mut c.can_remove_unmet_3,
            &mut c.can_remove_unmet_4,
            &mut c.can_remove_unmet_5,
        ]);
    }
}

/// One more held, or one more failed at its first unmet condition (0 to 5).
fn tally(outcome: Result<(), Unmet>, held: &mut u64, unmet: [&mut u64; 6]) {
    match outcome {
        Ok(()) => *held += 1,
        Err(Unmet(condition)) => *unmet.into_iter().nth(usize::from(condition)).expect("conditions run from 0 to 5") += 1,
    }
}
