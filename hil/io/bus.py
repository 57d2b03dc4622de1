"""Opening python-can buses and recording them, with errors a user can act on.

Callers get a plain :class:`can.BusABC` (on udp_multicast, hil.io.multicast's, which does not
receive its own frames back); the one wrapper, :class:`ReopeningBus`, is for the
live service, which must outlive a bus that fails. Interface and channel fall back to
python-can's own configuration (``CAN_INTERFACE``, ``CAN_CHANNEL``, ``~/.canrc``...),
exactly as its command-line tools do.
"""

from __future__ import annotations

import contextlib
import functools
import ipaddress
import threading
import time
from collections.abc import Callable
from pathlib import Path
from types import TracebackType
from typing import Any

import can

from hil.errors import BusError, write_error
from hil.io import multicast
from hil.io.folders import StagedName, check_output_path, claim_output
from hil.io.mf4 import load_asammdf
from hil.io.waiting import breaking_off, wait_until

# What python-can both writes and reads here (.db: SQLite). MF4 (asammdf, python-can's mf4
# extra) is written whole when its writer stops: a recording killed by SIGKILL leaves no MF4 at all.
RECORD_SUFFIXES = (".log", ".blf", ".asc", ".csv", ".trc", ".db", ".mf4")
# How often a recording reaches its file: a SIGKILL loses at most this much (and the frames
# of one instant), whatever the format but MF4.
RECORD_FLUSH_S = 0.5


def resolve_bus_config(interface: str | None, channel: str | None, **extra: Any) -> dict[str, Any]:
    """python-can's merged configuration for this interface and channel."""
    given = {k: v for k, v in {"interface": interface, "channel": channel, **extra}.items() if v is not None}
    try:
        config = dict(can.util.load_config(config=given))
    except (can.CanInterfaceNotImplementedError, ValueError) as exc:
        if interface is None:
            config = {}
        else:
            raise BusError(f"CAN configuration: {exc}") from None
    if not config.get("interface"):
        raise BusError(
            "no CAN interface given: pass --interface (e.g. virtual, socketcan) "
            "or set CAN_INTERFACE or a python-can config file"
        )
    if config["interface"] == "virtual":
        config.setdefault("channel", "hil")
    if config["interface"] == multicast.INTERFACE:
        config = multicast.with_user_defaults(config)
    return config


def bus_name(config: dict[str, Any]) -> str:
    """The bus as the commands name it: ``interface:channel``, and udp_multicast's port (which
    a peer must give too)."""
    name = f"{config.get('interface')}:{config.get('channel')}"
    if config.get("interface") == multicast.INTERFACE and config.get("port") is not None:
        name += f" port {config['port']}"
    return name


def open_bus(config: dict[str, Any], *, preserve_timestamps: bool = False) -> can.BusABC:
    """Open a bus; on the virtual bus, optionally keep the sender's timestamps; udp_multicast
    on the user's group and port unless the config names them (hil.io.multicast)."""
    kwargs = dict(config)
    if kwargs.get("interface") == "virtual":
        kwargs["preserve_timestamps"] = preserve_timestamps
    if kwargs.get("interface") == multicast.INTERFACE:
        kwargs = multicast.with_user_defaults(kwargs)  # as resolve_bus_config gives it
    where = bus_name(kwargs)
    try:
        # A driver's open may block (socketcand waits for its server's greeting forever): a
        # signal breaks it off.
        with breaking_off():
            if kwargs.get("interface") == multicast.INTERFACE:
                return multicast.OwnFramesDroppedBus(**{k: v for k, v in kwargs.items() if k != "interface"})
            return can.Bus(**kwargs)
    except (can.CanError, OSError, ValueError, ImportError) as exc:
        raise BusError(f"cannot open CAN bus {where}: {exc}{_what_to_do(kwargs, exc)}") from None


VIRTUAL_NOTE = (
    "python-can's virtual bus reaches only this process: for another process on this machine "
    "use -i udp_multicast (docs/cli.md)"
)


def _what_to_do(config: dict[str, Any], exc: BaseException) -> str:
    """What to do about the errors a machine without CAN gives (docs/cli.md, buses)."""
    errno = getattr(exc, "errno", None) or getattr(getattr(exc, "__cause__", None), "errno", None)
    if config.get("interface") == "socketcan" and (errno == 97 or "Address family" in str(exc)):
        return (
            "; this kernel has no SocketCAN (AF_CAN): use -i udp_multicast between processes, "
            "or -i virtual within one"
        )
    if config.get("interface") == multicast.INTERFACE and errno == 19:  # ENODEV: no route to the group
        return "; no network interface here carries multicast (none is up): use -i virtual within one process"
    return ""


def check_record_path(path: str | Path) -> Path:
    """A capture path whose extension python-can can write, in a folder that exists (made),
    and not a link (hil.io.folders)."""
    p = Path(path)
    check_output_path(p)
    if p.suffix.lower() not in RECORD_SUFFIXES:
        raise BusError(
            f"{p}: unknown capture format {p.suffix!r} (expected one of {', '.join(RECORD_SUFFIXES)})"
        )
    try:
        p.parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise BusError(f"{p.parent}: cannot create folder ({exc.strerror})") from None
    return p


class FlushingBLFWriter(can.BLFWriter):
    """python-can's BLF writer with a flush that reaches the file.

    python-can packs the frames into a container when 128 KiB of them have gathered, or when
    it stops, so a flush of the file alone leaves them in memory and a SIGKILL loses them
    all. :meth:`flush` packs what has gathered into a container now and brings the file's
    header up to date (size, object count, last stamp), as :meth:`stop` does.
    """

    def flush(self) -> None:
        self._flush()  # python-can's own packing of the buffer into one container
        end = self.file.tell()
        self.file.seek(0)
        self._write_header(end)
        self.file.seek(end)
        self.file.flush()


class CheckedSqliteWriter(can.SqliteWriter):
    """python-can's SQLite writer, whose thread keeps its error (a full disk, a size limit)
    for the writer's owner instead of printing a traceback and leaving the rows unwritten:
    the next frame or the stop raises it. And whose stop writes every frame given: python-can's
    thread writes one batch (501 frames) after the stop and drops the rest of its queue."""

    failure: Exception | None = None

    def _db_writer_thread(self) -> None:
        try:
            super()._db_writer_thread()
        except Exception as exc:  # sqlite3.OperationalError ("database or disk is full"), OSError
            self.failure = exc
            self._stop_running_event.set()

    def raise_failure(self) -> None:
        if self.failure is not None:
            raise OSError(getattr(self.failure, "errno", None), str(self.failure))

    def on_message_received(self, msg: can.Message) -> None:
        self.raise_failure()
        super().on_message_received(msg)

    def stop(self) -> None:
        while not self.buffer.empty() and self._writer_thread.is_alive():
            time.sleep(0.01)  # the thread writes the queue out before it is told to stop
        super().stop()
        self.raise_failure()


def _open_writer(path: Path, flush_interval_s: float) -> can.Listener:
    """python-can's writer for the file's extension, made to reach the file every
    ``flush_interval_s``: BLF packs its container then (FlushingBLFWriter), SQLite writes its
    rows at that interval at most (python-can's default is 5 s) into a fresh database
    (python-can's would add them to a database already there; every other format starts
    its file afresh too)."""
    suffix = path.suffix.lower()
    if suffix == ".blf":
        return FlushingBLFWriter(path)
    if suffix == ".db":
        open(path, "wb").close()  # an empty file is an empty SQLite database
        writer = CheckedSqliteWriter(path)
        writer.MAX_TIME_BETWEEN_WRITES = flush_interval_s
        return writer
    if suffix == ".mf4":
        load_asammdf()
    return can.Logger(path)


@functools.lru_cache(maxsize=64)  # a capture has a few names, each on every frame
def _is_multicast_group(name: str) -> bool:
    try:
        return ipaddress.ip_address(name).is_multicast
    except ValueError:
        return False


class SafeWriter(can.Listener):
    """A python-can writer that tolerates the virtual bus's free-form channel names and
    reaches its file at least every ``flush_interval_s``.

    BLF stores the channel as a small integer and python-can takes the digits of a
    channel name as its number: ``hil-demo-1734`` would overflow it. Such names are
    recorded as the default channel; so is a udp_multicast group, but in a candump log
    (.log), which writes names, where it is the frame's channel. Frames may come from one
    thread and :meth:`maybe_flush` from another (a live service's receive thread, and its
    main loop while the bus is quiet). A context manager: the file is closed on exit.
    """

    def __init__(
        self, path: str | Path, flush_interval_s: float = RECORD_FLUSH_S, *, staged: bool = False
    ) -> None:
        """``staged``: written under a temporary name, renamed over ``path`` when stopped (a
        capture made from files; a live recording is written at its name, hil.io.folders)."""
        # python-can opens it by name: a file of ours, never a link's target.
        self._staged = StagedName(path) if staged else None
        if self._staged is None:
            claim_output(path)
        self.path = path
        self.writer = _open_writer(
            Path(path) if self._staged is None else self._staged.temp, flush_interval_s
        )
        self.file = getattr(self.writer, "file", None)
        self._stopped = False
        self._writes_names = Path(path).suffix.lower() == ".log"
        self._flush_interval_s = flush_interval_s
        self._last_flush = time.monotonic()
        self._lock = threading.Lock()  # python-can's writers are not thread-safe (BLF's buffer)

    def on_message_received(self, msg: can.Message) -> None:
        if (
            isinstance(msg.channel, str)
            and not msg.channel.isdigit()
            and not msg.channel.startswith(("can", "vcan"))
            and not (self._writes_names and _is_multicast_group(msg.channel))
        ):
            msg.channel = None
        with self._lock:
            try:
                self.writer.on_message_received(msg)
            except OSError as exc:
                raise write_error(self.path, exc) from None
            self._flush_if_due()

    def maybe_flush(self) -> None:
        """Flush if a flush interval has passed: a SIGKILL loses at most the last one. Also
        to be called when no frame comes, or the last ones before a quiet bus stay in memory."""
        with self._lock:
            self._flush_if_due()

    def _flush_if_due(self) -> None:
        now = time.monotonic()
        if now - self._last_flush >= self._flush_interval_s:
            self._last_flush = now
            if self.file is None or getattr(self.file, "closed", True):
                return  # SQLite writes from its own thread; a closed file has nothing to flush
            try:
                if isinstance(self.writer, FlushingBLFWriter):
                    self.writer.flush()
                elif hasattr(self.file, "flush"):
                    self.file.flush()
            except OSError as exc:
                raise write_error(self.path, exc) from None

    def stop(self) -> None:
        """Close the file; safe to call twice (a Notifier stops its listeners itself)."""
        with self._lock:
            if not self._stopped:
                self._stopped = True
                try:
                    self.writer.stop()
                except OSError as exc:
                    if self._staged is not None:
                        self._staged.discard()
                    raise write_error(self.path, exc) from None
                if self._staged is not None:
                    self._staged.commit()

    def __enter__(self) -> SafeWriter:
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        if exc_type is None or self._staged is None:
            self.stop()
            return
        with contextlib.suppress(Exception):  # the run failed: a file that was there stays
            self.writer.stop()
        self._stopped = True
        self._staged.abandon()


class Recorder:
    """Records everything on a bus with python-can's writer for the file's extension.

    By default it listens on a bus of its own, so it sees the traffic as any other
    node does (with kernel timestamps on SocketCAN). Given ``node``, it shares that
    node's bus instead, recording what the node sends (:meth:`sent`, held until the
    next drain) and what it receives, written in timestamp order: on python-can's
    virtual bus every receiving node costs a deep copy of every frame, so the
    in-process demo runs one node fewer. It is drained synchronously by its owner:
    ``drain()`` between sends, ``wait(timeout)`` instead of a sleep. A context manager:
    closed (:meth:`close`) on exit.
    """

    def __init__(
        self,
        config: dict[str, Any],
        path: str | Path,
        flush_interval_s: float = RECORD_FLUSH_S,
        listeners: tuple[can.Listener, ...] = (),
        node: can.BusABC | None = None,
    ) -> None:
        self.path = check_record_path(path)
        self.listeners = listeners  # other listeners on the same node
        self.shares_node = node is not None
        self.bus = node if node is not None else open_bus(config, preserve_timestamps=True)
        try:
            self.writer = SafeWriter(self.path, flush_interval_s)
        except (OSError, ValueError, NotImplementedError) as exc:
            if not self.shares_node:
                self.bus.shutdown()
            raise BusError(
                f"{self.path}: cannot write capture ({getattr(exc, 'strerror', None) or exc})"
            ) from None
        self.count = 0
        self.receive_errors = 0  # the bus errored or was down (bus-off) while it was read
        self._held: list[can.Message] = []
        self._closed = False

    def drain(self) -> None:
        """Write every frame already received."""
        self.wait(0.0)

    def sent(self, msg: can.Message) -> None:
        """A frame the shared node has just sent (a bus does not receive its own)."""
        self._held.append(msg)

    def wait(self, timeout_s: float) -> None:
        """Write frames as they arrive until ``timeout_s`` has passed."""
        deadline = time.monotonic() + timeout_s
        received = []
        while True:
            try:
                msg = self.bus.recv(timeout=max(0.0, deadline - time.monotonic()))
            except (
                can.CanError,
                OSError,
            ):  # nothing to record while it is down; the socket serves again after
                self.receive_errors += 1
                time.sleep(max(0.0, deadline - time.monotonic()))
                break
            if msg is None:
                break
            received.append(msg)
        if self._held:  # what the shared node sent, merged in (a stable sort: sent first on a tie)
            received = sorted(self._held + received, key=lambda m: m.timestamp)
            self._held = []
        for msg in received:
            self.writer.on_message_received(msg)
            for listener in self.listeners:
                listener.on_message_received(msg)
        self.count += len(received)
        self.writer.maybe_flush()  # also when nothing came: what came before reaches the disk

    def close(self, quiet_s: float = 0.05) -> None:
        """Take the last frames in flight (until the bus is quiet), then close the file;
        safe to call twice."""
        if self._closed:
            return
        self._closed = True
        try:
            self.wait(quiet_s)
        finally:
            try:
                self.writer.stop()
            finally:  # also when the file cannot be written: the bus is not left open
                if not self.shares_node:
                    self.bus.shutdown()

    def __enter__(self) -> Recorder:
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()


class ReopeningBus:
    """A live service's bus and its receive thread, reopened with back-off when the bus
    errors or disappears (an adapter unplugged, an interface taken down, bus-off).

    The owner calls :meth:`check` from its main loop. A failure is said once through
    ``say``; the bus is then reopened after 0.1, 0.2, 0.4 … up to 5 s, as often as it
    fails again (a SocketCAN interface that is down opens fine and fails at the first
    read), and only the first frame received after that is said, once, as its return.
    ``reopens`` counts the outages that ended. A context manager: the receive thread is
    stopped and the bus shut down on exit.
    """

    BACKOFF_S = (0.1, 5.0)  # first delay, longest delay

    def __init__(
        self, config: dict[str, Any], listeners: list[can.Listener], say: Callable[[str], None]
    ) -> None:
        self.config = config
        self.listeners = listeners
        self.say = say
        self.where = bus_name(config)
        self.reopens = 0
        self.received = 0
        self._outage_since: float | None = None
        self._received_at_open = 0
        self._attempts = 0
        self._delay = self.BACKOFF_S[0]
        self.bus: can.BusABC = open_bus(config, preserve_timestamps=True)
        try:
            self.notifier = can.Notifier(self.bus, [self._forward])
        except Exception:  # no receive thread: the bus is not left open behind the error
            self.bus.shutdown()
            raise

    def _forward(self, msg: can.Message) -> None:
        """The listeners behind one plain callable: the Notifier then neither stops them
        with a bus it replaces nor takes their on_error as handling a dead bus."""
        self.received += 1
        for listener in self.listeners:
            listener.on_message_received(msg)

    def send(self, msg: can.Message) -> None:
        self.bus.send(msg)

    def check(self, should_stop: Callable[[], bool]) -> None:
        """Say the bus is back if a frame came since it was reopened; if the receive thread
        died, reopen the bus (until it opens or ``should_stop``)."""
        if self._outage_since is not None and self.received > self._received_at_open:
            took = time.monotonic() - self._outage_since
            self.say(f"bus {self.where} reopened after {took:.1f} s ({self._attempts} attempts)")
            self.reopens += 1
            self._outage_since = None
            self._delay = self.BACKOFF_S[0]
        exc = self.notifier.exception
        if exc is None:
            return
        if self._outage_since is None:
            self.say(f"bus {self.where} failed ({type(exc).__name__}: {exc}); reopening it, with back-off")
            self._outage_since = time.monotonic()
            self._attempts = 0
        self._close()
        while not wait_until(time.monotonic() + self._delay, should_stop):  # a signal ends the back-off
            self._delay = min(2 * self._delay, self.BACKOFF_S[1])
            self._attempts += 1
            try:
                self.bus = open_bus(self.config, preserve_timestamps=True)
            except BusError:
                continue
            self.notifier = can.Notifier(self.bus, [self._forward])
            self._received_at_open = self.received
            return

    def _close(self) -> None:
        with contextlib.suppress(Exception):  # a bus that died may complain on the way out too
            self.notifier.stop()
        with contextlib.suppress(Exception):
            self.bus.shutdown()

    def close(self) -> None:
        """Stop the receive thread and shut the bus down; safe to call twice."""
        self._close()

    def __enter__(self) -> ReopeningBus:
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()
