//! Protocol timing: RFC 7252's transmission parameters (section 4.8) and the beacon tick.
//!
//! Lease durations and ages travel in beacon ticks (the unit in which decay is defined);
//! the de-duplication windows are fixed in milliseconds by RFC 7252 and converted to ticks
//! with the beacon's tick length.

/// RFC 7252 ACK_TIMEOUT: the client's first retransmission wait, in milliseconds.
pub const ACK_TIMEOUT_MS: u32 = 2_000;
/// RFC 7252 ACK_RANDOM_FACTOR, as a fraction (1.5).
pub const ACK_RANDOM_FACTOR: (u32, u32) = (3, 2);
/// RFC 7252 MAX_RETRANSMIT.
pub const MAX_RETRANSMIT: u32 = 4;
/// RFC 7252 EXCHANGE_LIFETIME: how long a CON message id stays in the duplicate table.
pub const EXCHANGE_LIFETIME_MS: u32 = 247_000;
/// RFC 7252 NON_LIFETIME: how long a NON message id stays in the duplicate table.
pub const NON_LIFETIME_MS: u32 = 145_000;
/// The upper end of a beacon's random answer delay to a multicast request (RFC 7252
/// section 8.2 "Leisure"); shorter than the RFC's 5 s default because a robot surveys its
/// neighbours while it waits.
pub const DEFAULT_LEISURE_MS: u32 = 500;
/// One beacon tick in milliseconds by default: the paper's 800 steps are about 15 minutes.
pub const DEFAULT_TICK_MS: u32 = 1_125;

/// `ms` rounded up to whole ticks of `tick_ms` each (at least one tick).
pub fn ms_to_ticks(ms: u32, tick_ms: u32) -> u64 {
    u64::from(ms).div_ceil(u64::from(tick_ms.max(1))).max(1)
}

/// The delay before answering a multicast request, uniform in `[0, leisure_ms]` given a
/// uniformly random `random` from the host (the core has no entropy of its own).
pub fn leisure_delay_ms(random: u32, leisure_ms: u32) -> u32 {
    ((u64::from(random) * (u64::from(leisure_ms) + 1)) >> 32) as u32
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn windows_round_up_to_whole_ticks() {
        assert_eq!(ms_to_ticks(EXCHANGE_LIFETIME_MS, DEFAULT_TICK_MS), 220, "247 s / 1.125 s, rounded up");
        assert_eq!(ms_to_ticks(1, 1_000), 1);
        assert_eq!(ms_to_ticks(0, 1_000), 1, "a window is never empty");
    }

    #[test]
    fn leisure_delay_stays_within_the_leisure() {
        assert_eq!(leisure_delay_ms(0, 500), 0);
        assert_eq!(leisure_delay_ms(u32::MAX, 500), 500);
        assert!(leisure_delay_ms(u32::MAX / 2, 500).abs_diff(250) <= 1);
    }
}
