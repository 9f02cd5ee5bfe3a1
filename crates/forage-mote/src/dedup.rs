//! Duplicate detection as RFC 7252 section 4.5 asks: a message is a duplicate when the same
//! sender sent the same message id within the exchange lifetime. A duplicate gets the
//! response cached for the first copy, byte for byte, and is not applied again; this also
//! makes the paper's double send harmless. The token must match too: a retransmission
//! repeats it, so a new request whose message id came round again (a busy client's 16-bit
//! counter wrapping within the lifetime) is served rather than answered from the table.
//!
//! The table is bounded: when it is full the entry closest to expiry is dropped, so its
//! size must cover the requests one beacon sees in an exchange lifetime (a few robots
//! around a beacon send a handful each).

use alloc::vec::Vec;
use core::net::SocketAddr;
use forage_core::beacon::Tick;

#[derive(Clone, Debug)]
struct Entry {
    sender: SocketAddr,
    message_id: u16,
    token: Vec<u8>,
    expires_at: Tick,
    response: Option<Vec<u8>>,
}

/// (sender, message id) -> cached response, for a bounded number of recent messages.
#[derive(Clone, Debug)]
pub struct DuplicateTable {
    entries: Vec<Entry>,
    capacity: usize,
}

impl DuplicateTable {
    /// An empty table holding at most `capacity` messages (at least one).
    pub fn new(capacity: usize) -> Self {
        DuplicateTable { entries: Vec::new(), capacity: capacity.max(1) }
    }

    /// The cached answer if this message was seen before and has not expired at `now`:
    /// `Some(None)` when the first copy got no reply.
    pub fn lookup(&mut self, now: Tick, sender: SocketAddr, message_id: u16, token: &[u8]) -> Option<Option<Vec<u8>>> {
        self.entries.retain(|entry| entry.expires_at > now);
        self.entries
            .iter()
            .find(|entry| entry.sender == sender && entry.message_id == message_id && entry.token == token)
            .map(|entry| entry.response.clone())
    }

    /// Remember the answer to a message for `lifetime` ticks from `now`.
    pub fn insert(&mut self, now: Tick, lifetime: Tick, sender: SocketAddr, message_id: u16, token: &[u8], response: Option<Vec<u8>>) {
        self.entries.retain(|entry| entry.expires_at > now && !(entry.sender == sender && entry.message_id == message_id));
        if self.entries.len() >= self.capacity {
            let soonest = (0..self.entries.len()).min_by_key(|&i| self.entries[i].expires_at);
            if let Some(i) = soonest {
                self.entries.remove(i);
            }
        }
        self.entries.push(Entry { sender, message_id, token: token.to_vec(), expires_at: now.saturating_add(lifetime), response });
    }

    /// Messages remembered now.
    pub fn len(&self) -> usize {
        self.entries.len()
    }

    /// True if no message is remembered.
    pub fn is_empty(&self) -> bool {
        self.entries.is_empty()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn robot(port: u16) -> SocketAddr {
        SocketAddr::from(([10, 0, 0, 1], port))
    }

    #[test]
    fn a_message_is_remembered_for_its_lifetime_only() {
        let mut table = DuplicateTable::new(8);
        table.insert(0, 10, robot(1), 7, &[7], Some(vec![1, 2]));
        assert_eq!(table.lookup(9, robot(1), 7, &[7]), Some(Some(vec![1, 2])));
        assert_eq!(table.lookup(10, robot(1), 7, &[7]), None, "expired at tick 10");
    }

    #[test]
    fn the_same_message_id_from_another_sender_is_not_a_duplicate() {
        let mut table = DuplicateTable::new(8);
        table.insert(0, 10, robot(1), 7, &[7], None);
        assert_eq!(table.lookup(1, robot(2), 7, &[7]), None);
        assert_eq!(table.lookup(1, robot(1), 7, &[7]), Some(None), "a message that got no reply is still a duplicate");
    }

    #[test]
    fn a_new_token_under_a_message_id_seen_before_is_a_new_message() {
        let mut table = DuplicateTable::new(8);
        table.insert(0, 10, robot(1), 7, &[1, 1], Some(vec![1]));
        assert_eq!(table.lookup(1, robot(1), 7, &[2, 2]), None, "the id came round again with another request");
        assert_eq!(table.lookup(1, robot(1), 7, &[1, 1]), Some(Some(vec![1])), "a retransmission repeats its token");
    }

    #[test]
    fn a_full_table_drops_the_entry_closest_to_expiry() {
        let mut table = DuplicateTable::new(2);
        table.insert(0, 5, robot(1), 1, &[1], None);
        table.insert(0, 9, robot(1), 2, &[2], None);
        table.insert(1, 9, robot(1), 3, &[3], None);
        assert_eq!(table.len(), 2);
        assert_eq!(table.lookup(2, robot(1), 1, &[1]), None, "the soonest to expire went first");
        assert!(table.lookup(2, robot(1), 2, &[2]).is_some() && table.lookup(2, robot(1), 3, &[3]).is_some());
    }
}
