"""MAVLink endpoint URLs (pure; no sockets, no pymavlink, so the command line stays light).

`scheme:host:port` or `scheme://host:port`, the host defaulting to 127.0.0.1 (loopback unless
the user names another address); see bridge/links.py for what each kind does. Defaults, as PX4
SITL: udpout:127.0.0.1:14540 (APIs) and udpout:127.0.0.1:14550 (ground stations). Vehicle i of
`--count N` adds i to every port, except the default ground-station port, which all share.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, replace

KINDS = ("udpout", "udpin", "tcp", "tcpin")
ALIASES = {"udp": "udpin", "tcpout": "tcp"}
DEFAULT_HOST = "127.0.0.1"
API_PORT = 14540
GCS_PORT = 14550
_URL = re.compile(r"^(?P<kind>[a-z]+):(?://)?(?:(?P<host>\[[^\]]*\]|[^:/]*):)?(?P<port>\d+)/?$")


@dataclass(frozen=True)
class Endpoint:
    kind: str
    host: str
    port: int
    shared: bool = False  # not offset per vehicle (the default ground-station port)

    def __post_init__(self) -> None:
        if self.kind not in KINDS:
            raise ValueError(f"unknown link kind {self.kind!r} (known: {', '.join(KINDS)})")
        if not 1 <= self.port <= 65535:
            raise ValueError(f"port {self.port} outside 1..65535")

    def offset(self, index: int) -> "Endpoint":
        """The endpoint of vehicle `index` (PX4 SITL's port + instance convention)."""
        return self if self.shared else replace(self, port=self.port + index)

    @property
    def url(self) -> str:
        return f"{self.kind}:{self.host}:{self.port}"


def parse_endpoint(url: str) -> Endpoint:
    """An Endpoint from a URL (see the module docstring); ValueError with the reason if bad."""
    m = _URL.match(url.strip())
    if m is None:
        raise ValueError(f"bad MAVLink URL {url!r}: expected KIND:HOST:PORT, KIND is one of {', '.join(KINDS)}")
    kind = ALIASES.get(m["kind"], m["kind"])
    host = (m["host"] or "").strip("[]") or DEFAULT_HOST
    return Endpoint(kind, host, int(m["port"]))


DEFAULT_ENDPOINTS = (Endpoint("udpout", DEFAULT_HOST, API_PORT), Endpoint("udpout", DEFAULT_HOST, GCS_PORT, shared=True))


def vehicle_endpoints(urls: list[str] | None, index: int) -> list[Endpoint]:
    """The endpoints of vehicle `index`: the given URLs (or PX4 SITL's defaults), ports + index."""
    base = DEFAULT_ENDPOINTS if not urls else tuple(parse_endpoint(u) for u in urls)
    return [e.offset(index) for e in base]
