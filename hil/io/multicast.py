"""python-can's ``udp_multicast`` bus as the project opens it: the bus between processes on a
machine without CAN, no root needed (docs/cli.md, buses).

Two things differ from python-can's own:

- **A group and port per user** by default (:func:`user_group_port`). On Linux a socket bound
  to a port receives every group any socket of the machine has joined on that port, so the
  group alone does not keep two users' traffic apart: the port does. python-can's defaults
  (one group and port 43113 for everyone, a group that leaves by the default route) mixed two
  users' runs. An explicit channel or port wins, each on its own.
- **A bus does not receive its own frames.** The multicast loops every datagram back to each
  socket of the machine in the group, the sender's included (it must: that is how another
  process of the machine receives it). Each bus marks what it sends (python-can's ``channel``
  field on the wire) and drops what comes back with its mark, as a CAN controller does not
  receive its own frames: a service that records what it publishes and what it receives
  records each of its frames once. Received frames are labelled with the group, as
  SocketCAN labels them with the interface.
"""

from __future__ import annotations

import getpass
import itertools
import os
import secrets
import zlib
from typing import Any

import can
from can.interfaces.udp_multicast import UdpMulticastBus

INTERFACE = "udp_multicast"
# The per-user port: PORT_BASE + uid % PORT_SPAN, below Linux's ephemeral ports (32768-60999), so
# that no client socket of the machine holds it. Users whose uids are PORT_SPAN apart share a
# port (and then only their groups differ, which Linux does not keep apart): give them -c or a port.
PORT_BASE = 20000
PORT_SPAN = 10000
# An interface-local IPv6 group (ff11::/16): the kernel loops it back to the machine's own
# sockets and sends it on no network. 0x4849 is "HI"; the last 32 bits are the uid.
GROUP_PREFIX = "ff11::4849"

_buses = itertools.count(1)


def user_group_port(uid: int) -> tuple[str, int]:
    """The group and port ``-i udp_multicast`` defaults to for the user ``uid``: the group
    ``ff11::4849:<uid, high 16 bits>:<low 16 bits>`` in hex (uid 1000: ``ff11::4849:0:3e8``),
    the port ``20000 + uid % 10000`` (uid 1000: 21000)."""
    if not 0 <= uid < 2**32:
        raise ValueError(f"a uid is 0 to 2**32 - 1, got {uid}")
    return f"{GROUP_PREFIX}:{uid >> 16:x}:{uid & 0xFFFF:x}", PORT_BASE + uid % PORT_SPAN


def current_uid() -> int:
    """The user's uid; where there is none (Windows), a number from the user's name."""
    if hasattr(os, "getuid"):
        return os.getuid()
    return zlib.crc32(getpass.getuser().encode())


def with_user_defaults(config: dict[str, Any], uid: int | None = None) -> dict[str, Any]:
    """``config`` (python-can's, interface udp_multicast, which has made a port of a config
    file's text a number) with the user's group and port where it gives none."""
    group, port = user_group_port(current_uid() if uid is None else uid)
    out = dict(config)
    if not out.get("channel"):
        out["channel"] = group
    if out.get("port") is None:
        out["port"] = port
    return out


class OwnFramesDroppedBus(UdpMulticastBus):
    """python-can's udp_multicast bus that drops its own frames when the multicast loops them
    back, and labels the frames it receives with its group (python-can leaves the sender's
    ``channel`` there)."""

    def __init__(self, channel: str = UdpMulticastBus.DEFAULT_GROUP_IPv6, **kwargs: Any) -> None:
        super().__init__(channel, **kwargs)
        self.group = channel
        # Unique among the buses of every machine in the group: a pid and a random part.
        self.mark = f"hil-{os.getpid()}-{next(_buses)}-{secrets.token_hex(4)}"

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        channel = msg.channel
        msg.channel = self.mark  # what goes on the wire; the caller's frame is left as it was
        try:
            super().send(msg, timeout)
        finally:
            msg.channel = channel

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        msg, filtered = super()._recv_internal(timeout)
        if msg is None:
            return None, filtered
        if msg.channel == self.mark:
            return None, False  # our own, looped back: python-can's recv waits on for the rest of its timeout
        msg.channel = self.group
        return msg, filtered
