//! The robots' side of motes on UDP (cargo feature `client`): a socket per robot, one
//! datagram to a mote and its reply, as the [`Wire`] under a [`crate::radio::Radio`].

use std::io;
use std::net::{IpAddr, SocketAddr, UdpSocket};
use std::time::Duration;
use std::vec::Vec;

use forage_core::beacon::{BeaconId, Tick};

use crate::codec::MAX_DATAGRAM;
use crate::radio::Wire;

/// The robots' side of motes on UDP: robot `i` sends from its own socket (the motes tell
/// robots apart by address, RFC 7252 section 4.5) and waits for the one reply.
#[derive(Debug)]
pub struct UdpWire {
    sockets: Vec<UdpSocket>,
    motes: Vec<SocketAddr>,
    silenced: Vec<bool>,
}

impl UdpWire {
    /// Sockets for `robots` robots on `ip`, to the motes at `motes` (in beacon id order).
    /// A reply that takes longer than `patience` is taken as lost (a dead mote; on loopback
    /// a live one answers in microseconds).
    pub fn bind(ip: IpAddr, robots: u32, motes: Vec<SocketAddr>, patience: Duration) -> io::Result<UdpWire> {
        let sockets = (0..robots)
            .map(|_| {
                let socket = UdpSocket::bind(SocketAddr::new(ip, 0))?;
                socket.set_read_timeout(Some(patience.max(Duration::from_millis(1))))?;
                Ok(socket)
            })
            .collect::<io::Result<Vec<_>>>()?;
        let silenced = vec![false; motes.len()];
        Ok(UdpWire { sockets, motes, silenced })
    }

    /// Beacon `beacon` is out of every robot's reach from now on.
    pub fn silence(&mut self, beacon: BeaconId) {
        if let Some(silenced) = self.silenced.get_mut(beacon.0 as usize) {
            *silenced = true;
        }
    }
}

impl Wire for UdpWire {
    fn deliver(&mut self, _now: Tick, robot: u32, beacon: BeaconId, datagram: &[u8]) -> Option<Vec<u8>> {
        // The motes read their own clock; `now` is the radio's reading of the same one.
        let index = beacon.0 as usize;
        let (&mote, socket) = (self.motes.get(index)?, self.sockets.get(robot as usize)?);
        if self.silenced[index] || socket.send_to(datagram, mote).is_err() {
            return None;
        }
        let sent = exchange_of(datagram);
        let mut buffer = [0u8; MAX_DATAGRAM];
        loop {
            match socket.recv_from(&mut buffer) {
                Ok((len, from)) if from == mote && exchange_of(&buffer[..len]) == sent => return Some(buffer[..len].to_vec()),
                Ok(_) => continue, // a late reply to a datagram given up on
                Err(_) => return None,
            }
        }
    }
}

/// The message id and token of a CoAP message: what pairs a reply with its request.
fn exchange_of(bytes: &[u8]) -> Option<(u16, Vec<u8>)> {
    let packet = coap_lite::Packet::from_bytes(bytes).ok()?;
    Some((packet.header.message_id, packet.get_token().to_vec()))
}
