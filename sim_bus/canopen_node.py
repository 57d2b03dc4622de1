"""The emulated boards as the CANopen node a CANopen bus profile describes (CiA 301 NMT).

The boards' readings are already the node's TPDOs (the profile's codec encodes them); what a
CANopen node adds is its network management, played here by the canopen library's slave side
(``canopen.LocalNode`` and its ``NmtSlave``) on the emulator's own bus: the boot-up frame
(0x700 + id, data 0x00), the heartbeat at the EDS's producer heartbeat time (0x1017), the NMT
commands on COB-ID 0x000, an SDO server (a master may read 0x1017, or write it to change the
heartbeat). :meth:`CanopenNode.may_send` tells the emulator whether a frame may go: CiA 301
lets TPDOs out only in OPERATIONAL. The TIME frames are the flight computer's, not the node's,
and always go.
"""

from __future__ import annotations

import threading
import time
from collections import Counter
from collections.abc import Callable
from types import TracebackType
from typing import TYPE_CHECKING, Any

import can
import canopen
from can.broadcastmanager import ThreadBasedCyclicSendTask
from canopen.network import PeriodicMessageTask

from hil.icd.canopen_layouts import load_od

if TYPE_CHECKING:
    from hil.icd.profile import BusProfile

COMMANDS = {0x01: "start", 0x02: "stop", 0x80: "pre-operational", 0x81: "reset node", 0x82: "reset communication"}  # fmt: skip
COMMUNICATION_AREA = range(0x1000, 0x2000)  # what a reset communication sets back to the EDS's values
NOTIFIER_CYCLE_S = 0.1  # the receive thread's poll: closing waits for one at most


class _StampingNetwork(canopen.Network):
    """canopen's Network on a bus it does not own, each frame of the node's stamped by ``clock``.

    Only where the bus sends the sender's stamps (python-can's virtual bus with
    ``preserve_timestamps``, as the emulator opens it) does a stamp matter: canopen leaves it 0
    (1970 in a capture). The heartbeat runs as python-can's thread-based cyclic task, stamped at
    each send, on every bus: SocketCAN's own (the kernel's broadcast manager) needs the can-bcm
    module, which a kernel with vcan and can-raw need not have ("Protocol not supported")."""

    NOTIFIER_CYCLE = NOTIFIER_CYCLE_S

    def __init__(self, bus: can.BusABC, clock: Callable[[], float]) -> None:
        super().__init__(bus)
        self.clock = clock

    def send_message(self, can_id: int, data: bytes, remote: bool = False) -> None:
        msg = can.Message(
            timestamp=self.clock(),
            arbitration_id=can_id,
            is_extended_id=can_id > 0x7FF,
            data=data,
            is_remote_frame=remote,
        )
        with self.send_lock:
            self.bus.send(msg)
        self.check()

    def send_periodic(
        self, can_id: int, data: bytes, period: float, remote: bool = False
    ) -> PeriodicMessageTask:
        return _StampedTask(can_id, data, period, self.bus, remote, self.clock, self.send_lock)


class _StampedTask(PeriodicMessageTask):
    def __init__(
        self,
        can_id: int,
        data: bytes,
        period: float,
        bus: can.BusABC,
        remote: bool,
        clock: Callable[[], float],
        send_lock: threading.Lock,
    ) -> None:
        self.clock = clock
        self.send_lock = send_lock  # the network's: one frame at a time from the node
        super().__init__(can_id, data, period, bus, remote)

    def _start(self) -> None:
        clock = self.clock

        def stamp(msg: can.Message) -> None:
            msg.timestamp = clock()

        self._task = ThreadBasedCyclicSendTask(
            self.bus, self.send_lock, self.msg, self.period, modifier_callback=stamp
        )


class CanopenNode:
    """The boards' CANopen node ``node_id`` of object dictionary ``od`` on ``bus`` (shared with
    the emulator, which keeps owning it: closing the node never shuts the bus down).

    It boots as CiA 301 says (INITIALISING: the boot-up frame; then PRE-OPERATIONAL, the heartbeat
    started at 0x1017's period) and, with ``auto_start`` (the default), then starts itself. CiA 301
    leaves a node in PRE-OPERATIONAL until an NMT master starts it, and a bench often has none: the
    estimator only listens, and a board on a test bench (many real ones have a "self-starting"
    setting for the purpose) must send its readings without a flight computer running NMT. With
    ``auto_start=False`` it waits for the start command as the standard's node would.

    NMT commands addressed to ``node_id`` or to all (0) are obeyed: start 0x01, stop 0x02,
    pre-operational 0x80, reset node 0x81 and reset communication 0x82 (both: the object
    dictionary's communication area, reset node also the rest, back to the EDS's values; the
    boot-up frame again; then PRE-OPERATIONAL, or OPERATIONAL with ``auto_start``). In STOPPED
    the node answers no SDO (only NMT and the heartbeat run). Its frames are stamped with the
    emulation's time: the stamp of the last frame :meth:`may_send` saw (wall time before any).
    A context manager: :meth:`close` on exit.
    """

    def __init__(
        self, bus: can.BusABC, od: canopen.ObjectDictionary, node_id: int, *, auto_start: bool = True
    ) -> None:
        self.node_id = node_id
        self.auto_start = auto_start
        self.commands: Counter[str] = Counter()  # the NMT commands obeyed, by name
        self.boots = 0
        self._stamp: float | None = None
        self._lock = threading.Lock()
        self.network = _StampingNetwork(bus, self._now)
        self.node = canopen.LocalNode(node_id, od)
        self.network.add_node(self.node)  # subscribes canopen's own NMT and SDO handlers
        # canopen's NmtSlave.on_command sets the state of a reset to INITIALISING and stays there,
        # its heartbeat then saying 0x00 (boot-up) forever: the commands are taken here instead.
        self.network.unsubscribe(0, self.node.nmt.on_command)
        self.network.subscribe(0, self._on_nmt)
        self.network.unsubscribe(self.node.sdo.rx_cobid, self.node.sdo.on_request)
        self.network.subscribe(self.node.sdo.rx_cobid, self._on_sdo)
        self.node.tpdo.read(from_od=True)  # the TPDO maps of the EDS: their COB-IDs
        self.tpdo_cob_ids = frozenset(m.cob_id for m in self.node.tpdo.map.values() if m.enabled)
        self.network.connect()  # the receive thread (a Notifier) on the shared bus
        try:
            with self._lock:
                self._boot(reset_node=True)
        except BaseException:  # a bus that fails at the boot-up leaves no thread behind
            self.close()
            raise

    @classmethod
    def for_profile(cls, bus: can.BusABC, profile: BusProfile, **kwargs: Any) -> CanopenNode:
        """The node of a CANopen profile (``profile.canopen_node_id`` set): its EDS as the
        profile names it, ``$NODEID`` resolved."""
        if profile.canopen_node_id is None:
            raise ValueError(f"{profile.path}: not a CANopen profile")
        assert profile.canopen_eds is not None  # set with canopen_node_id
        od = load_od(profile.canopen_eds, profile.canopen_node_id, f"{profile.path}: canopen.eds")
        return cls(bus, od, profile.canopen_node_id, **kwargs)

    # -- state

    @property
    def state(self) -> str:
        """canopen's name of the NMT state: OPERATIONAL, PRE-OPERATIONAL, STOPPED, INITIALISING."""
        return self.node.nmt.state

    @property
    def operational(self) -> bool:
        return self.node.nmt.state == "OPERATIONAL"

    def may_send(self, msg: can.Message) -> bool:
        """Whether the boards' frame ``msg`` may go on the bus now: not one of the node's TPDOs
        while it is not OPERATIONAL. Its stamp becomes the node's clock."""
        self._stamp = msg.timestamp
        return msg.is_extended_id or msg.arbitration_id not in self.tpdo_cob_ids or self.operational

    def _now(self) -> float:
        return time.time() if self._stamp is None else self._stamp

    # -- NMT and SDO (in the receive thread)

    def _on_nmt(self, can_id: int, data: bytearray, timestamp: float) -> None:
        if len(data) != 2 or data[1] not in (0, self.node_id) or data[0] not in COMMANDS:
            return  # CiA 301's NMT frame is two bytes; canopen's SLEEP/STANDBY are not CiA 301's
        cmd = data[0]
        with self._lock:
            if cmd in (0x81, 0x82):
                self._boot(reset_node=cmd == 0x81)
            else:
                self.node.nmt.send_command(cmd)  # the state, and the heartbeat's data with it
            self.commands[COMMANDS[cmd]] += 1

    def _on_sdo(self, can_id: int, data: bytearray, timestamp: float) -> None:
        if self.node.nmt.state != "STOPPED":
            self.node.sdo.on_request(can_id, data, timestamp)

    def _boot(self, *, reset_node: bool) -> None:
        """Power-on or a reset: back to the EDS's values, boot-up, PRE-OPERATIONAL (the
        heartbeat from 0x1017), and OPERATIONAL with ``auto_start``. Under ``self._lock``."""
        nmt = self.node.nmt
        nmt.stop_heartbeat()  # not one heartbeat of the old state after the boot-up
        for index in list(self.node.data_store):
            if reset_node or index in COMMUNICATION_AREA:
                del self.node.data_store[index]
        nmt.send_command(0x81 if reset_node else 0x82)  # INITIALISING: canopen sends the boot-up frame
        nmt.send_command(0x80)  # INITIALISING → PRE-OPERATIONAL: canopen starts the heartbeat
        if self.auto_start:
            nmt.send_command(0x01)
        self.boots += 1

    # -- the end

    def close(self) -> None:
        """Stop the heartbeat and the receive thread; the bus stays open (the emulator's).
        Safe to call twice."""
        with self._lock:
            self.node.nmt.stop_heartbeat()
        if self.network.notifier is not None:
            self.network.notifier.stop(self.network.NOTIFIER_SHUTDOWN_TIMEOUT)
            self.network.notifier = None
        # Not Network.disconnect (it shuts the bus down) nor del network[id] (canopen's
        # remove_network unsubscribes the handlers replaced above): the network is dropped whole.

    def __enter__(self) -> CanopenNode:
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()
