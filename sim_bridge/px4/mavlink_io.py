"""The fake PX4's UDP edge: MAVSDK-style URLs, one non-blocking socket, and injected link faults.

URLs (as MAVSDK 4.1 spells them; `udp://` is deprecated there):

    udpin://IP:PORT    the fake binds IP:PORT and replies to whoever sent last (PORT 0 = ephemeral)
    udpout://HOST:PORT the fake sends to HOST:PORT and listens on an ephemeral loopback port

Faults act on whole datagrams, both directions, on the caller's clock (`now_s`
is passed into every call, so tests are deterministic and the link runs on
simulated time when the simulator does):

- packet loss: each datagram is dropped with probability `packet_loss_pct / 100`,
  from a seeded generator per direction;
- latency: `latency_ms` is added one way, in each direction (RTT grows by
  twice it); datagrams wait in a queue and keep their order;
- link drop: nothing passes either way during [link_drop_at_s, link_drop_at_s + link_drop_s).

The socket does not set SO_REUSEADDR (mavutil's udpin does), so a port already
in use fails loudly instead of silently sharing traffic.
"""

from __future__ import annotations

import errno
import heapq
import math
import random
import re
import select
import socket
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

_URL_RE = re.compile(r"^(udpin|udpout)://(\[[0-9a-fA-F:]+\]|[^:/\s]+):(\d{1,5})$")
_MAX_DATAGRAM = 65535


class PortInUseError(OSError):
    """The requested UDP port is already bound by another socket."""


@dataclass(frozen=True)
class MavlinkUrl:
    mode: str  # "udpin" | "udpout"
    host: str
    port: int

    def __str__(self) -> str:
        return f"{self.mode}://{self.host}:{self.port}"


def parse_mavlink_url(url: str) -> MavlinkUrl:
    """Parse `udpin://IP:PORT` or `udpout://HOST:PORT`; anything else is a ValueError naming the problem."""
    if not isinstance(url, str):
        raise ValueError(f"MAVLink URL must be a string, got {type(url).__name__}")
    text = url.strip()
    if text.startswith("udp://"):
        raise ValueError(f"MAVLink URL {url!r}: udp:// is deprecated; use udpin://IP:PORT or udpout://HOST:PORT")
    match = _URL_RE.match(text)
    if match is None:
        raise ValueError(f"MAVLink URL {url!r}: expected udpin://IP:PORT or udpout://HOST:PORT "
                         f"(IP required, e.g. udpin://127.0.0.1:14540)")
    mode, host, port_txt = match.groups()
    port = int(port_txt)
    if port > 65535:
        raise ValueError(f"MAVLink URL {url!r}: port {port} is out of range 0..65535")
    if mode == "udpout" and port == 0:
        raise ValueError(f"MAVLink URL {url!r}: udpout needs the destination port (not 0)")
    return MavlinkUrl(mode, host.strip("[]"), port)


MAX_LATENCY_MS = 60_000.0  # one minute one way: beyond that no client is still connected
MAX_FAULT_TIME_S = 1e6  # fault onsets, seconds (about 11 days)


FREEZE_MODES = ("stale", "stamped", "silent")


@dataclass(frozen=True)
class FaultConfig:
    """Link and autopilot faults for the fake PX4 (all off by default).

    Telemetry freeze: from `freeze_telemetry_at_s` for `freeze_telemetry_s` the state messages
    (LOCAL_POSITION_NED, ATTITUDE*, GLOBAL_POSITION_INT, ALTITUDE) either keep
    streaming the values captured at the onset with fresh timestamps
    (`freeze_mode="stale"`: the estimator-stuck case, which looks healthy to a
    client that only checks message age) or stop (`"silent"`). Heartbeats and
    the rest keep flowing either way. `"stamped"` is `"stale"` with the timestamps frozen too.
    """

    packet_loss_pct: float = 0.0
    latency_ms: float = 0.0
    link_drop_at_s: float | None = None
    link_drop_s: float = 0.0
    reject_commands: bool = False
    reject_command_ids: tuple[int, ...] = ()
    lose_ack_command_ids: tuple[int, ...] = ()  # carried out, but the acknowledgement never leaves
    lose_first_command_ids: tuple[int, ...] = ()  # the first of each is lost on the way in (a retry lands)
    freeze_telemetry_at_s: float | None = None
    freeze_telemetry_s: float = math.inf
    freeze_mode: str = "stale"
    takeover_at_s: float | None = None  # the pilot switches to POSCTL at this time (fake clock)
    no_auto_disarm: bool = False  # the vehicle stays armed on the ground after landing
    seed: int = 0

    def __post_init__(self) -> None:
        def number(name: str, lo: float, hi: float, optional: bool = False) -> None:
            value = getattr(self, name)
            if optional and value is None:
                return
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not lo <= value <= hi:
                raise ValueError(f"{name} must be a number in [{lo:g}, {hi:g}], got {value!r}")

        number("packet_loss_pct", 0.0, 100.0)
        number("latency_ms", 0.0, MAX_LATENCY_MS)
        number("link_drop_at_s", 0.0, MAX_FAULT_TIME_S, optional=True)
        number("link_drop_s", 0.0, math.inf)  # inf: for ever
        number("freeze_telemetry_at_s", 0.0, MAX_FAULT_TIME_S, optional=True)
        number("freeze_telemetry_s", 0.0, math.inf)
        number("takeover_at_s", 0.0, MAX_FAULT_TIME_S, optional=True)
        if self.freeze_mode not in FREEZE_MODES:
            raise ValueError(f"freeze_mode must be one of {', '.join(FREEZE_MODES)}, got {self.freeze_mode!r}")
        if isinstance(self.seed, bool) or not isinstance(self.seed, int) or self.seed < 0:
            raise ValueError(f"seed must be a non-negative integer, got {self.seed!r}")
        for name in ("reject_command_ids", "lose_ack_command_ids", "lose_first_command_ids"):
            ids = getattr(self, name)
            if any(isinstance(c, bool) or not isinstance(c, int) for c in ids):
                raise ValueError(f"{name} must be integers, got {ids!r}")

    def link_down(self, now_s: float) -> bool:
        if self.link_drop_at_s is None:
            return False
        return self.link_drop_at_s <= now_s < self.link_drop_at_s + self.link_drop_s

    def telemetry_frozen(self, now_s: float) -> bool:
        if self.freeze_telemetry_at_s is None:
            return False
        return self.freeze_telemetry_at_s <= now_s < self.freeze_telemetry_at_s + self.freeze_telemetry_s

    def rejects(self, command_id: int) -> bool:
        return self.reject_commands or command_id in self.reject_command_ids

    def loses_ack(self, command_id: int) -> bool:
        """The lossy-link hazard in one rule: the command takes effect and its acknowledgement is lost."""
        return command_id in self.lose_ack_command_ids

    def loses_first(self, command_id: int, seen: int) -> bool:
        """The other lossy-link hazard: the first send never arrives, so the client's retry is what lands."""
        return seen == 1 and command_id in self.lose_first_command_ids


NO_FAULTS = FaultConfig()

Address = tuple[str, int]


@dataclass
class LinkStats:
    sent: int = 0
    received: int = 0
    dropped_out: int = 0  # lost to packet loss or link drop, outgoing
    dropped_in: int = 0
    no_peer: int = 0  # outgoing datagrams with nowhere to go yet (udpin before the first packet)


@dataclass(order=True)
class _Queued:
    due_s: float
    order: int
    data: bytes = field(compare=False)
    addr: Address | None = field(compare=False)


class FaultyUdpLink:
    """One UDP socket with loss / latency / drop faults applied on the caller's clock."""

    def __init__(self, url: str | MavlinkUrl, faults: FaultConfig = NO_FAULTS) -> None:
        self.url = parse_mavlink_url(url) if isinstance(url, str) else url
        self.faults = faults
        self.stats = LinkStats()
        self._rng_out = random.Random(faults.seed * 2 + 1)
        self._rng_in = random.Random(faults.seed * 2 + 2)
        self._out_q: list[_Queued] = []
        self._in_q: list[_Queued] = []
        self._order = 0
        self.peer: Address | None = None
        self._sock = self._open()

    def _open(self) -> socket.socket:
        url = self.url
        try:
            infos = socket.getaddrinfo(url.host, url.port, type=socket.SOCK_DGRAM)
        except socket.gaierror as exc:
            raise ValueError(f"MAVLink URL {url}: cannot resolve host {url.host!r}: {exc.strerror}") from None
        family, _, _, _, sockaddr = infos[0]
        sock = socket.socket(family, socket.SOCK_DGRAM)
        try:
            if url.mode == "udpin":
                sock.bind(sockaddr[:2])
            else:
                # Ephemeral local port; loopback when the destination is loopback, else any interface.
                loopback = {socket.AF_INET: "127.0.0.1", socket.AF_INET6: "::1"}[family]
                is_loop = sockaddr[0].startswith("127.") or sockaddr[0] == "::1"
                sock.bind((loopback if is_loop else "", 0))
                self.peer = (sockaddr[0], sockaddr[1])
        except OSError as exc:
            sock.close()
            if exc.errno == errno.EADDRINUSE:
                raise PortInUseError(exc.errno, f"{url}: UDP port {url.port} is already in use "
                                                f"(another fake PX4, PX4 SITL or MAVSDK udpin?)") from None
            if exc.errno == errno.EADDRNOTAVAIL:
                raise ValueError(f"MAVLink URL {url}: {url.host} is not an address of this machine") from None
            raise
        sock.setblocking(False)
        return sock

    @property
    def local_address(self) -> Address:
        host, port = self._sock.getsockname()[:2]
        return host, port

    @property
    def bound_port(self) -> int:
        return self.local_address[1]

    def fileno(self) -> int:
        return self._sock.fileno()

    def close(self) -> None:
        self._sock.close()

    # ------------------------------------------------------------------ outgoing
    def send(self, data: bytes, now_s: float, addr: Address | None = None) -> None:
        """Queue one datagram to `addr` (default: the peer). Faults decide whether and when it leaves."""
        target = addr if addr is not None else self.peer
        if target is None:
            self.stats.no_peer += 1
            return
        if self.faults.link_down(now_s) or self._lost(self._rng_out):
            self.stats.dropped_out += 1
            return
        delay_s = self.faults.latency_ms / 1000.0
        if delay_s <= 0.0 and not self._out_q:
            self._sendto(data, target)
            return
        self._order += 1
        heapq.heappush(self._out_q, _Queued(now_s + delay_s, self._order, data, target))

    def flush(self, now_s: float) -> None:
        """Send every queued datagram that is due."""
        while self._out_q and self._out_q[0].due_s <= now_s:
            item = heapq.heappop(self._out_q)
            assert item.addr is not None
            self._sendto(item.data, item.addr)

    def _sendto(self, data: bytes, addr: Address) -> None:
        try:
            self._sock.sendto(data, addr)
            self.stats.sent += 1
        except (BlockingIOError, ConnectionRefusedError, OSError):
            # Nobody listening (ICMP unreachable) or a full buffer: UDP semantics, the datagram is gone.
            self.stats.dropped_out += 1

    # ------------------------------------------------------------------ incoming
    def wait(self, timeout_s: float, now_s: float) -> None:
        """Block up to timeout_s for readable data, or until a queued datagram falls due."""
        timeout_s = max(0.0, min(timeout_s, self.next_due_s() - now_s))
        select.select([self._sock], [], [], timeout_s)

    def next_due_s(self) -> float:
        """When the earliest queued datagram (either direction) is due; inf when none waits."""
        return min([q[0].due_s for q in (self._out_q, self._in_q) if q], default=math.inf)

    def receive(self, now_s: float) -> list[tuple[bytes, Address]]:
        """Drain the socket, apply incoming faults, return the datagrams due by now_s in arrival order."""
        delay_s = self.faults.latency_ms / 1000.0
        while True:
            try:
                data, addr = self._sock.recvfrom(_MAX_DATAGRAM)
            except (BlockingIOError, InterruptedError):
                break
            except OSError:
                # e.g. ECONNREFUSED reported for an earlier sendto on some platforms: not an incoming packet.
                break
            if self.faults.link_down(now_s) or self._lost(self._rng_in):
                self.stats.dropped_in += 1
                continue
            self.stats.received += 1
            self._order += 1
            heapq.heappush(self._in_q, _Queued(now_s + delay_s, self._order, data, (addr[0], addr[1])))
        out: list[tuple[bytes, Address]] = []
        while self._in_q and self._in_q[0].due_s <= now_s:
            item = heapq.heappop(self._in_q)
            assert item.addr is not None
            if self.url.mode == "udpin":
                self.peer = item.addr  # reply to the last sender, as PX4 SITL and MAVSDK udpin do
            out.append((item.data, item.addr))
        return out

    def _lost(self, rng: random.Random) -> bool:
        return self.faults.packet_loss_pct > 0.0 and rng.random() * 100.0 < self.faults.packet_loss_pct


class UdpMavClient:
    """A minimal MAVLink 2 ground station on one loopback UDP socket: for tests and the benchmark.

    Every received message gets `recv_mono_s` (time.monotonic() at the datagram's arrival).
    """

    def __init__(self, fake_addr: Address, system_id: int = 255, component_id: int = 190) -> None:
        from pymavlink.dialects.v20 import common as mavlink2  # noqa: PLC0415 - only clients need it

        self._mavlink2 = mavlink2
        self.addr = fake_addr
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.setblocking(False)
        self.mav = mavlink2.MAVLink(None, srcSystem=system_id, srcComponent=component_id)
        self.mav.robust_parsing = True
        self.t0_mono_s = time.monotonic()
        self._backlog: list[Any] = []
        self.last_send_mono_s = math.nan

    def close(self) -> None:
        self.sock.close()

    def send(self, msg: Any) -> None:
        self.sock.sendto(msg.pack(self.mav), self.addr)
        self.mav.seq = (self.mav.seq + 1) % 256
        self.last_send_mono_s = time.monotonic()

    def heartbeat(self) -> None:
        m = self._mavlink2
        self.send(self.mav.heartbeat_encode(m.MAV_TYPE_GCS, m.MAV_AUTOPILOT_INVALID, 0, 0,
                                            m.MAV_STATE_ACTIVE))

    def send_position_target(self, pos_ned_m: Any, yaw_rad: float = 0.0) -> None:
        """Position + yaw setpoint (type_mask 0x9F8: velocity, acceleration, yaw rate ignored)."""
        m = self._mavlink2
        t_ms = int((time.monotonic() - self.t0_mono_s) * 1000) & 0xFFFFFFFF
        self.send(self.mav.set_position_target_local_ned_encode(
            t_ms, 1, 1, m.MAV_FRAME_LOCAL_NED, 0x9F8, float(pos_ned_m[0]), float(pos_ned_m[1]),
            float(pos_ned_m[2]), 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, yaw_rad, 0.0))

    def receive(self, timeout_s: float) -> list[Any]:
        """Messages that arrive within timeout_s (returns as soon as one datagram is in)."""
        out: list[Any] = list(self._backlog)
        self._backlog.clear()
        if not out:
            select.select([self.sock], [], [], max(0.0, timeout_s))
        while True:
            try:
                data, _ = self.sock.recvfrom(_MAX_DATAGRAM)
            except (BlockingIOError, InterruptedError, ConnectionRefusedError):
                break
            now = time.monotonic()
            for msg in self.mav.parse_buffer(data) or []:
                if msg.get_type() != "BAD_DATA":
                    msg.recv_mono_s = now
                    out.append(msg)
        return out

    def wait_for(self, kind: str, timeout_s: float, condition: Callable[[Any], bool] | None = None,
                 on_message: Callable[[Any], None] | None = None) -> Any | None:
        """The first message of type `kind` (meeting condition) within timeout_s, else None."""
        end = time.monotonic() + timeout_s
        while (left := end - time.monotonic()) > 0:
            batch = self.receive(min(left, 0.05))
            for i, msg in enumerate(batch):
                if on_message is not None:
                    on_message(msg)
                if msg.get_type() == kind and (condition is None or condition(msg)):
                    self._backlog.extend(batch[i + 1:])  # later messages stay for the next call
                    return msg
        return None

    def command(self, command: int, *params: float, timeout_s: float = 2.0,
                use_int: bool = False) -> Any | None:
        """Send COMMAND_LONG (or COMMAND_INT) to the autopilot; the matching COMMAND_ACK or None."""
        p = list(params) + [0.0] * (7 - len(params))
        if use_int:
            msg = self.mav.command_int_encode(1, 1, 0, command, 0, 0, p[0], p[1], p[2], p[3], int(p[4]),
                                              int(p[5]), p[6])
        else:
            msg = self.mav.command_long_encode(1, 1, command, 0, *p)
        self.send(msg)
        return self.wait_for("COMMAND_ACK", timeout_s, lambda a: a.command == command)
