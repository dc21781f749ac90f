"""Numeric socket addresses: the shell never resolves a host name, because a lookup blocks."""

from __future__ import annotations

import socket


def numeric_sockaddr(host: str, port: int, socktype: int) -> tuple[int, tuple]:
    """(address family, socket address) of a numeric IPv4/IPv6 ``host`` (IPv6 with or without
    brackets) and ``port`` (0..65535); ``ValueError`` for a name or a bad port."""
    if not 0 <= port <= 65535:
        raise ValueError(f"port {port} outside 0..65535")
    host = host.removeprefix("[").removesuffix("]")
    try:
        info = socket.getaddrinfo(host, port, type=socktype, flags=socket.AI_NUMERICHOST)
    except socket.gaierror as error:
        raise ValueError(f"host {host!r} is not a numeric IP address ({error})") from None
    family, _, _, _, address = info[0]
    return family, address
