"""Which addresses a webhook may reach: the IANA special-purpose address registries as data.

Sources: the IANA IPv4 and IPv6 Special-Purpose Address Registries (RFC 6890), with IPv4
multicast (RFC 5771) and the IPv6 address space outside 2000::/3 (RFC 4291) added. An address
is refused if any block that contains it is not globally reachable (so 192.0.0.9, an anycast
address inside the non-global 192.0.0.0/24, is refused too: anycast service addresses are
never webhook receivers). Addresses that carry an IPv4 address (IPv4-mapped, NAT64 well-known
prefix, 6to4) are judged by the IPv4 address they carry; Teredo and IPv4-compatible addresses
are refused and name what they carry.
"""

from __future__ import annotations

import ipaddress
import socket
from dataclasses import dataclass

IP = ipaddress.IPv4Address | ipaddress.IPv6Address
Net = ipaddress.IPv4Network | ipaddress.IPv6Network


@dataclass(frozen=True)
class Block:
    """One registry entry: the block, its name, its RFC, whether it is globally reachable."""

    net: Net
    name: str
    rfc: str
    globally_reachable: bool | None  # None: the registry says N/A


_ROWS: tuple[tuple[str, str, str, bool | None], ...] = (
    # IANA IPv4 Special-Purpose Address Registry
    ("0.0.0.0/8", '"This network"', "RFC 791", False),
    ("0.0.0.0/32", '"This host on this network"', "RFC 1122", False),
    ("10.0.0.0/8", "Private-Use", "RFC 1918", False),
    ("100.64.0.0/10", "Shared Address Space", "RFC 6598", False),
    ("127.0.0.0/8", "Loopback", "RFC 1122", False),
    ("169.254.0.0/16", "Link Local", "RFC 3927", False),
    ("172.16.0.0/12", "Private-Use", "RFC 1918", False),
    ("192.0.0.0/24", "IETF Protocol Assignments", "RFC 6890", False),
    ("192.0.0.0/29", "IPv4 Service Continuity Prefix", "RFC 7335", False),
    ("192.0.0.8/32", "IPv4 dummy address", "RFC 7600", False),
    ("192.0.0.9/32", "Port Control Protocol Anycast", "RFC 7723", True),
    ("192.0.0.10/32", "Traversal Using Relays around NAT Anycast", "RFC 8155", True),
    ("192.0.0.170/32", "NAT64/DNS64 Discovery", "RFC 8880", False),
    ("192.0.0.171/32", "NAT64/DNS64 Discovery", "RFC 8880", False),
    ("192.0.2.0/24", "Documentation (TEST-NET-1)", "RFC 5737", False),
    ("192.31.196.0/24", "AS112-v4", "RFC 7535", True),
    ("192.52.193.0/24", "AMT", "RFC 7450", True),
    ("192.88.99.0/24", "Deprecated (6to4 Relay Anycast)", "RFC 7526", False),
    ("192.168.0.0/16", "Private-Use", "RFC 1918", False),
    ("192.175.48.0/24", "Direct Delegation AS112 Service", "RFC 7534", True),
    ("198.18.0.0/15", "Benchmarking", "RFC 2544", False),
    ("198.51.100.0/24", "Documentation (TEST-NET-2)", "RFC 5737", False),
    ("203.0.113.0/24", "Documentation (TEST-NET-3)", "RFC 5737", False),
    ("240.0.0.0/4", "Reserved", "RFC 1112", False),
    ("255.255.255.255/32", "Limited Broadcast", "RFC 919", False),
    # IANA IPv4 Multicast Address Space Registry
    ("224.0.0.0/4", "Multicast", "RFC 5771", False),
    # IANA IPv6 Special-Purpose Address Registry
    ("::1/128", "Loopback Address", "RFC 4291", False),
    ("::/128", "Unspecified Address", "RFC 4291", False),
    ("::ffff:0:0/96", "IPv4-mapped Address", "RFC 4291", False),
    ("64:ff9b::/96", "IPv4-IPv6 Translation", "RFC 6052", True),
    ("64:ff9b:1::/48", "IPv4-IPv6 Translation (local use)", "RFC 8215", False),
    ("100::/64", "Discard-Only Address Block", "RFC 6666", False),
    ("2001::/23", "IETF Protocol Assignments", "RFC 2928", False),
    ("2001::/32", "TEREDO", "RFC 4380", None),
    ("2001:1::1/128", "Port Control Protocol Anycast", "RFC 7723", True),
    ("2001:1::2/128", "Traversal Using Relays around NAT Anycast", "RFC 8155", True),
    ("2001:2::/48", "Benchmarking", "RFC 5180", False),
    ("2001:3::/32", "AMT", "RFC 7450", True),
    ("2001:4:112::/48", "AS112-v6", "RFC 7535", True),
    ("2001:10::/28", "Deprecated (previously ORCHID)", "RFC 4843", False),
    ("2001:20::/28", "ORCHIDv2", "RFC 7343", True),
    ("2001:30::/28", "Drone Remote ID Protocol Entity Tags (DETs) Prefix", "RFC 9374", True),
    ("2001:db8::/32", "Documentation", "RFC 3849", False),
    ("2002::/16", "6to4", "RFC 3056", None),
    ("2620:4f:8000::/48", "Direct Delegation AS112 Service", "RFC 7534", True),
    ("3fff::/20", "Documentation", "RFC 9637", False),
    ("5f00::/16", "Segment Routing (SRv6) SIDs", "RFC 9602", False),
    ("fc00::/7", "Unique-Local", "RFC 4193", False),
    ("fe80::/10", "Link-Local Unicast", "RFC 4291", False),
    # IANA IPv6 Address Space Registry
    ("::/96", "IPv4-compatible IPv6 address (deprecated)", "RFC 4291", False),
    ("fec0::/10", "Site-local (deprecated)", "RFC 3879", False),
    ("ff00::/8", "Multicast", "RFC 4291", False),
)
BLOCKS: tuple[Block, ...] = tuple(
    Block(ipaddress.ip_network(n), name, rfc, g) for n, name, rfc, g in _ROWS
)
# most specific first, so a refusal names the narrowest block
_BY_PREFIX = sorted(BLOCKS, key=lambda b: -b.net.prefixlen)
GLOBAL_UNICAST = ipaddress.ip_network("2000::/3")  # RFC 4291: the rest is reserved
_NAT64 = ipaddress.ip_network("64:ff9b::/96")
_COMPAT = ipaddress.ip_network("::/96")
_TEREDO = ipaddress.ip_network("2001::/32")
_CARRIERS = {  # judged by the IPv4 address they carry
    ipaddress.ip_network("::ffff:0:0/96"): "IPv4-mapped",
    ipaddress.ip_network("64:ff9b::/96"): "NAT64",
    ipaddress.ip_network("2002::/16"): "6to4",
}


def _carried(ip: ipaddress.IPv6Address) -> list[ipaddress.IPv4Address]:
    """The IPv4 addresses an IPv6 address carries (mapped, NAT64, 6to4, Teredo, compatible)."""
    out: list[ipaddress.IPv4Address] = []
    if ip.ipv4_mapped:
        out.append(ip.ipv4_mapped)
    if ip.sixtofour:
        out.append(ip.sixtofour)
    if ip.teredo:
        out.extend(ip.teredo)  # (server, client)
    if ip in _NAT64 or ip in _COMPAT:
        out.append(ipaddress.IPv4Address(int(ip) & 0xFFFFFFFF))
    return out


def why_blocked(ip: IP) -> str | None:
    """Why a webhook may not connect to this address, or None if it is globally reachable."""
    if isinstance(ip, ipaddress.IPv6Address):
        ip = ipaddress.IPv6Address(int(ip))  # drop a %zone
        for net, kind in _CARRIERS.items():
            if ip in net:
                inner = _carried(ip)[0]
                why = why_blocked(inner)
                return f"{ip} carries {inner} ({kind}): {why}" if why else None
    for b in _BY_PREFIX:  # a global block inside a non-global one stays refused
        if ip in b.net and b.globally_reachable is not True:
            carried = _carried(ip) if b.net in (_TEREDO, _COMPAT) else []
            also = f", carrying {', '.join(map(str, carried))}" if carried else ""
            return f"{ip} is in {b.net} ({b.name}, {b.rfc}{also}), not globally reachable"
    if isinstance(ip, ipaddress.IPv6Address) and ip not in GLOBAL_UNICAST:
        return f"{ip} is outside the global unicast space {GLOBAL_UNICAST} (RFC 4291)"
    return None


def resolve(host: str, port: int | None = None) -> list[str]:
    """Every address the host resolves to, in the resolver's order, each once."""
    infos = socket.getaddrinfo(host, port, type=socket.SOCK_STREAM)
    return list(dict.fromkeys(str(info[4][0]) for info in infos))


def why_refused(host: str, addresses: list[str]) -> str | None:
    """Why a host may not be called, given what it resolved to (every address is checked)."""
    for a in addresses:
        why = why_blocked(ipaddress.ip_address(a))
        if why:
            return f"{host} resolves to {a}, a non-public address ({why})"
    return None
