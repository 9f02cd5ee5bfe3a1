"""Socket addresses as users write them (the command line, robot.toml), read the way
Rust's `SocketAddr` reads them: `a.b.c.d:port` or `[v6]:port`."""

from __future__ import annotations

import ipaddress
from ipaddress import IPv4Address, IPv6Address

__all__ = ["COAP_PORT", "socket_address"]

COAP_PORT = 5683
"""CoAP's port (RFC 7252), the motes' default."""


def socket_address(text: str) -> tuple[IPv4Address | IPv6Address, int] | None:
    """The address and port of `a.b.c.d:port` or `[v6]:port`; None for anything else (a
    scope id, a host name, a port that is not a number of 0-65535 in digits)."""
    host, colon, port = text.rpartition(":")
    if not colon or not port.isascii() or not port.isdigit() or int(port) > 2**16 - 1:
        return None
    bracketed = host.startswith("[") and host.endswith("]")
    host = host[1:-1] if bracketed else host
    try:
        address = ipaddress.ip_address(host)
    except ValueError:
        return None
    if address.version == 6 and (not bracketed or "%" in host):
        return None
    if address.version == 4 and bracketed:
        return None
    return address, int(port)
