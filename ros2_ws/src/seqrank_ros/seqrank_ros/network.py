"""Which hosts the nodes of ``seqrank up`` talk to: ``--network`` and the environment it builds.

Our Fast DDS wheels are built without the security plugins, so there is no SROS2: any DDS
participant whose traffic reaches a node on the same ``ROS_DOMAIN_ID`` can discover it, publish
a trajectory to the arm and answer queries. ``seqrank up`` therefore keeps every node on this
host unless ``--network`` says otherwise:

- ``local`` (the default): ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` and the Fast DDS profile
  ``config/fastdds_this_host_only.xml`` (UDP bound to 127.0.0.1, plus shared memory). LOCALHOST
  alone is not a boundary with Jazzy's rmw_fastrtps: it stops multicast discovery, but the
  participants still listen for unicast on every interface, so a host that names this one in
  its ``ROS_STATIC_PEERS`` finds the nodes. The profile closes that (tests/ros/test_multihost.py).
- ``subnet``: ``ROS_AUTOMATIC_DISCOVERY_RANGE=SUBNET``, multicast discovery on every interface.
- ``peers HOST[,HOST...]``: ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` with ``ROS_STATIC_PEERS``:
  no multicast; the named hosts are found by unicast (list this host on theirs too).
- ``discovery-server HOST[:PORT][,...]``: ``ROS_DISCOVERY_SERVER``: every node is a client of
  the Fast DDS discovery server(s) (port 11811 by default; the list's order is the server id).

``--network`` alone decides the discovery variables of the nodes. The shell's own values never
open the nodes by themselves: without ``--network``, a SUBNET range, static peers or a discovery
server in the environment are overridden, with a warning that names them, so an old ``export``
in a shell profile cannot expose the arm unnoticed. A profile file of the user's own
(``FASTRTPS_DEFAULT_PROFILES_FILE``) is kept, with a warning that it then decides the interfaces.

Pure (no rclpy): the launcher and the CLI use it before any node or folder exists, so a bad
value changes nothing.
"""

from __future__ import annotations

import socket
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Mapping, Sequence

__all__ = ["MODES", "LOCAL_PROFILE", "MANAGED_VARIABLES", "Network", "NetworkError", "parse_network"]

#: The values of ``--network``.
MODES = ("local", "subnet", "peers", "discovery-server")
#: The Fast DDS profile of ``local``: UDP on the loopback interface only, plus shared memory.
LOCAL_PROFILE = Path(__file__).resolve().parents[1] / "config" / "fastdds_this_host_only.xml"
#: Discovery variables that ``--network`` sets or clears in the nodes' environment.
MANAGED_VARIABLES = ("ROS_AUTOMATIC_DISCOVERY_RANGE", "ROS_STATIC_PEERS", "ROS_DISCOVERY_SERVER",
                     "ROS_LOCALHOST_ONLY")
#: Variables naming a Fast DDS XML profile file (Fast DDS 2.x reads the first, 3.x the second).
_PROFILE_VARIABLES = ("FASTRTPS_DEFAULT_PROFILES_FILE", "FASTDDS_DEFAULT_PROFILES_FILE")
#: The port of a Fast DDS discovery server when none is given (``fast-discovery-server``'s).
DEFAULT_SERVER_PORT = 11811
_USAGE = ("--network local | subnet | peers HOST[,HOST...] | discovery-server HOST[:PORT][,HOST[:PORT]...]")


class NetworkError(ValueError):
    """A ``--network`` value that cannot be used; the message says why and what is accepted."""


def _ipv4_of(host: str) -> str | None:
    """The first IPv4 address of ``host`` (rmw_fastrtps uses the first IPv4 too), or None."""
    try:
        infos = socket.getaddrinfo(host, None, socket.AF_INET, socket.SOCK_DGRAM)
    except (socket.gaierror, UnicodeError, OSError):
        return None
    return infos[0][4][0] if infos else None


@dataclass(frozen=True)
class Network:
    """What the nodes may reach (see the module docstring). ``peers``: host names or addresses;
    ``servers``: ``(host, port)`` of each discovery server, in server-id order."""

    mode: str = "local"
    peers: tuple[str, ...] = ()
    servers: tuple[tuple[str, int], ...] = ()

    def __post_init__(self) -> None:
        if self.mode not in MODES:
            raise NetworkError(f"unknown network {self.mode!r}; use {_USAGE}")
        if (self.mode == "peers") != bool(self.peers):
            raise NetworkError(f"peers are given with (and only with) 'peers', got mode {self.mode!r} "
                               f"and peers {list(self.peers)}")
        if (self.mode == "discovery-server") != bool(self.servers):
            raise NetworkError(f"servers are given with (and only with) 'discovery-server', got mode "
                               f"{self.mode!r} and servers {list(self.servers)}")

    @property
    def opens(self) -> bool:
        """Whether other hosts can reach the nodes."""
        return self.mode != "local"

    def environment(self, base: Mapping[str, str]) -> tuple[dict[str, str], list[str]]:
        """The nodes' environment (``base`` with the discovery variables of this network) and
        warnings about what of ``base`` was overridden or kept."""
        env = {k: v for k, v in base.items() if k not in MANAGED_VARIABLES}
        wanted: dict[str, str] = {}
        if self.mode == "local":
            wanted["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
        elif self.mode == "subnet":
            wanted["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "SUBNET"
        elif self.mode == "peers":
            wanted["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
            wanted["ROS_STATIC_PEERS"] = ";".join(self.peers)
        else:
            wanted["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
            wanted["ROS_DISCOVERY_SERVER"] = ";".join(f"{h}:{p}" for h, p in self.servers)
        env.update(wanted)
        option = "" if self.mode == "local" else f" (--network {self.mode})"
        warnings = []
        for name in MANAGED_VARIABLES:
            old = base.get(name, "")
            # ROS_LOCALHOST_ONLY is deprecated in Jazzy; dropping it only matters when opening.
            if name == "ROS_LOCALHOST_ONLY" and (old == "0" or not self.opens):
                continue
            if old and old != wanted.get(name, ""):
                now = f"{name}={wanted[name]}" if name in wanted else "unset"
                warnings.append(f"{name}={old} from the environment is overridden{option}: the nodes "
                                f"get {now}" + ("; --network decides who may reach them" if not self.opens
                                                else ""))
        # Our own profile file (a nested launcher inherits it) is not the user's.
        own = {k: base[k] for k in _PROFILE_VARIABLES
               if base.get(k) and Path(base[k]).expanduser().resolve() != LOCAL_PROFILE}
        if self.mode == "local":
            if not own and not LOCAL_PROFILE.is_file():
                raise NetworkError(f"{LOCAL_PROFILE} is missing: without it the nodes would listen on every "
                                   f"interface (reinstall seqrank_ros, or pass --network explicitly)")
            if own:
                name, value = next(iter(own.items()))
                warnings.append(f"{name}={value} is the environment's own Fast DDS profile and is kept: "
                                f"it, not seqrank, decides which interfaces the nodes listen on")
            else:
                env["FASTRTPS_DEFAULT_PROFILES_FILE"] = str(LOCAL_PROFILE)
        else:
            for name in _PROFILE_VARIABLES:
                if base.get(name) and name not in own:
                    del env[name]  # this host's loopback profile would keep the network out
        return env, warnings

    def describe(self, env: Mapping[str, str]) -> str:
        """One line saying what the nodes can be reached from (printed by ``seqrank up``)."""
        domain = env.get("ROS_DOMAIN_ID") or "0"
        domain_note = (f"ROS_DOMAIN_ID={domain}" if env.get("ROS_DOMAIN_ID")
                       else "ROS_DOMAIN_ID=0 (unset: pick your own with export ROS_DOMAIN_ID=N)")
        if self.mode == "local":
            return (f"network: this host only (discovery LOCALHOST, UDP on 127.0.0.1 and shared memory), "
                    f"ROS_DOMAIN_ID={domain}; --network opens it to other hosts")
        who = "and answer queries"
        if self.mode == "subnet":
            return (f"network: OPEN to every subnet of this host (multicast discovery on all interfaces), "
                    f"{domain_note}: anyone on those networks can command the arm {who}")
        if self.mode == "peers":
            return (f"network: OPEN to the static peers {', '.join(self.peers)} (unicast discovery, no "
                    f"multicast), {domain_note}: the nodes listen on every interface, so those hosts, and "
                    f"any host that lists this one as its peer, can command the arm {who}")
        servers = ", ".join(f"{h}:{p}" for h, p in self.servers)
        return (f"network: OPEN through the discovery server {servers}, {domain_note}: every participant "
                f"of that server can command the arm {who}")


def parse_network(tokens: Sequence[str] | None,
                  resolve: Callable[[str], str | None] = _ipv4_of) -> Network:
    """The ``Network`` of ``--network`` tokens: ``None`` or ``["local"]``, ``["subnet"]``,
    ``["peers", "HOST[,HOST...]"]``, ``["discovery-server", "HOST[:PORT][,...]"]``; ``MODE=VALUE``
    as one token works too. Hosts must resolve to an IPv4 address (``resolve``), ports be 1..65535.

    Raises:
        NetworkError: anything else, with the accepted forms.
    """
    if not tokens:
        return Network()
    words = list(tokens)
    if "=" in words[0]:
        words = words[0].split("=", 1) + words[1:]
    mode, args = words[0].strip().lower(), [w for w in words[1:] if w.strip()]
    if mode not in MODES:
        raise NetworkError(f"unknown network {words[0]!r}; use {_USAGE}")
    if mode in ("local", "subnet"):
        if args:
            raise NetworkError(f"--network {mode} takes no addresses, got {args}")
        return Network(mode)
    if len(args) != 1:
        what = "HOST[,HOST...]" if mode == "peers" else "HOST[:PORT][,HOST[:PORT]...]"
        raise NetworkError(f"--network {mode} takes one comma-separated list {what}, got {args or 'none'}")
    items = [item.strip() for item in args[0].split(",")]
    if not all(items):
        raise NetworkError(f"--network {mode}: empty entry in {args[0]!r}")
    if mode == "peers":
        for host in items:
            _check_host(host, resolve, "peer")
        return Network(mode, peers=tuple(items))
    servers = []
    for item in items:
        host, sep, port_text = item.rpartition(":")
        if not sep:
            host, port_text = item, str(DEFAULT_SERVER_PORT)
        if not port_text.isdigit() or not 1 <= int(port_text) <= 65535:
            raise NetworkError(f"--network discovery-server: port {port_text!r} of {item!r} is not 1..65535")
        # Fast DDS takes addresses here: a name is resolved now, so the nodes get what was checked.
        servers.append((_check_host(host, resolve, "discovery server"), int(port_text)))
    return Network(mode, servers=tuple(servers))


def _check_host(host: str, resolve: Callable[[str], str | None], what: str) -> str:
    if any(c.isspace() for c in host) or ";" in host or not host:
        raise NetworkError(f"--network: {what} {host!r} is not a host name or IPv4 address")
    address = resolve(host)
    if address is None:
        raise NetworkError(f"--network: {what} {host!r} does not resolve to an IPv4 address "
                           f"(the nodes would fail to start)")
    return address
