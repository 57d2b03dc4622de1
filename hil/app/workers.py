"""One engine for "run these tasks on this machine's cores, or on a Dask cluster's workers".

:class:`Workers` maps a module-level function over items, ``fn(shared, item)``, on a local
process pool or on a Dask cluster named by its scheduler's address. ``shared`` (a scenario, a
decoded capture) travels once per worker, never once per task; results come back in the
items' order, and an exception a task raises is raised again in the caller.
"""

from __future__ import annotations

import multiprocessing
import os
import signal
import socket
import struct
import time
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import ProcessPoolExecutor, as_completed
from typing import Any

from hil.app.shutdown import SignalsRaise
from hil.errors import HilError
from hil.io.waiting import resolved

CONNECT_TIMEOUT_S = 10.0  # a scheduler that does not answer in this time is not there
CLIENT_SCHEMES = ("tcp", "tls", "ws", "wss")  # what distributed.Client reaches without extras
MAX_HANDSHAKE_BYTES = 65536  # a Dask handshake is ~100 bytes: a longer one is not Dask's

# What the pool's initializer left in this worker process: the ``shared`` of its Workers.
_shared_in_this_process: Any = None


def _keep_shared(shared: Any, ignore_signals: bool = False) -> None:
    global _shared_in_this_process
    _shared_in_this_process = shared
    if ignore_signals:  # the caller's process takes Ctrl-C (sent to the whole group) and ends the pool
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, signal.SIG_IGN)


def _call_with_shared(fn: Callable[[Any, Any], Any], item: Any) -> Any:
    return fn(_shared_in_this_process, item)


class Workers:
    """A pool of workers for :meth:`map`: ``local_workers`` processes of this machine
    (default: all its cores), or the workers of the Dask cluster whose scheduler is at
    ``scheduler`` (e.g. ``tcp://10.0.0.5:8786``). A context manager: the pool is shut, or
    the cluster let go (not stopped), on exit. ``ignore_signals``: the local processes ignore
    SIGINT and SIGTERM, so that a Ctrl-C is the caller's to handle, not a traceback from each
    (the pool then ends when the tasks running finish)."""

    def __init__(
        self,
        scheduler: str | None = None,
        *,
        shared: object = None,
        local_workers: int | None = None,
        connect_timeout_s: float = CONNECT_TIMEOUT_S,
        ignore_signals: bool = False,
    ) -> None:
        self.scheduler = scheduler
        self._pool: ProcessPoolExecutor | None = None
        self._client: Any = None
        if scheduler is None:
            self._n_workers = max(1, local_workers or os.cpu_count() or 1)
            # fork: the initializer's argument is the parent's memory in the child, not pickled
            # at all, and numba's compiled kernels already loaded in the parent come along.
            self._pool = ProcessPoolExecutor(
                self._n_workers,
                mp_context=multiprocessing.get_context("fork"),
                initializer=_keep_shared,
                initargs=(shared, ignore_signals),
            )
        else:
            # A signal ends the waits for the scheduler and its workers at once (Interrupted),
            # whatever the caller does with signals meanwhile.
            with SignalsRaise():
                self._client, self._n_workers = _connect(scheduler, connect_timeout_s)
                try:
                    # In a list: scatter spreads a list's or a dict's items as separate pieces of
                    # data, which a shared dict must not be. hash=False: a key of its own, without
                    # hashing a capture of megabytes to make it.
                    [self._shared_future] = self._client.scatter([shared], broadcast=True, hash=False)
                except BaseException:
                    self._client.close()
                    raise

    @property
    def n_workers(self) -> int:
        """The pool's processes, or the cluster's workers when it was connected to."""
        return self._n_workers

    @property
    def where(self) -> str:
        """Where the tasks run, in a few words: '2 local processes', 'tcp://…: 2 workers'."""
        if self.scheduler is None:
            return f"{self._n_workers} local process{'es' if self._n_workers != 1 else ''}"
        return f"{self.scheduler}: {self._n_workers} worker{'s' if self._n_workers != 1 else ''}"

    def map(
        self,
        fn: Callable[[Any, Any], Any],
        items: Iterable[Any],
        on_result: Callable[[int, int], None] | None = None,
        on_each: Callable[[int, Any], None] | None = None,
    ) -> list[Any]:
        """``fn(shared, item)`` for each item, on the workers: the results in the items' order.
        ``fn`` is a module-level function (it is pickled by name). ``on_result`` is told
        (results so far, tasks in all), once before the first ends and as each ends;
        ``on_each`` (the item's index, its result) as each ends, in the order they end. The
        first task to fail (in the order they end) stops the rest and its exception is raised
        here."""
        items = list(items)
        futures = self._submit(fn, items)
        index = {future: i for i, future in enumerate(futures)}
        try:
            if on_result is not None:
                on_result(0, len(futures))
            for done, future in enumerate(self._as_completed(futures), 1):
                result = future.result()  # raises a task's exception now, not after the slowest task
                if on_each is not None:
                    on_each(index[future], result)
                if on_result is not None:
                    on_result(done, len(futures))
            return [f.result() for f in futures]
        except BaseException:
            self._cancel(futures)  # a task left after a failure (or Ctrl-C) is not run
            raise

    def _cancel(self, futures: list[Any]) -> None:
        if self._pool is not None:
            for f in futures:
                f.cancel()
        else:
            self._client.cancel(futures)  # one message to the scheduler, not one per task

    def _submit(self, fn: Callable[[Any, Any], Any], items: list[Any]) -> list[Any]:
        if self._pool is not None:
            return [self._pool.submit(_call_with_shared, fn, item) for item in items]
        # pure=False: every task its own key. A pure task of equal arguments would run once,
        # but hashing the items costs time and the tasks this runs write files (a run's
        # folder), which Dask must not skip or run twice into one folder.
        return [self._client.submit(fn, self._shared_future, item, pure=False) for item in items]

    def _as_completed(self, futures: list[Any]) -> Iterator[Any]:
        if self._pool is not None:
            return as_completed(futures)
        import distributed  # in-function: a local run need not import Dask

        # loop=: without it as_completed looks for a default client, which ours is not.
        return iter(distributed.as_completed(futures, loop=self._client.loop))

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown(wait=True, cancel_futures=True)
        if self._client is not None:
            self._client.close()

    def __enter__(self) -> Workers:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _connect(address: str, timeout_s: float) -> tuple[Any, int]:
    """A Dask client of the scheduler at ``address`` and its number of workers, or one line
    naming the address and what went wrong."""
    import distributed  # in-function, for start-up time: Dask imports tornado, msgpack, …

    _check_scheduler(address, timeout_s)
    try:
        # set_as_default=False: no dask.compute elsewhere in the process goes to this cluster.
        client = distributed.Client(address, timeout=timeout_s, set_as_default=False)
    except (OSError, ValueError, TimeoutError) as exc:
        raise HilError(f"{address}: cannot connect to the Dask scheduler ({exc})") from None
    try:
        client.wait_for_workers(1, timeout=timeout_s)
        n_workers = len(client.nthreads())
    except (OSError, TimeoutError):
        client.close()
        raise HilError(
            f"{address}: the Dask scheduler has no workers after {timeout_s:g} s "
            f"(start `dask worker {address}` on the machines that are to run the tasks)"
        ) from None
    except BaseException:  # a signal (hil.app.shutdown.Interrupted): let go of the cluster, then say it
        client.close()
        raise
    return client, n_workers


def _check_scheduler(address: str, timeout_s: float) -> None:
    """One line, before Dask's client is made, for an address that is not a Dask scheduler's:
    malformed, of a scheme the client cannot reach, refused, silent, not Dask or a Dask
    worker. Dask's client would wait for a silent peer's handshake forever, allocate what a
    stranger's first 8 bytes say (3 EiB), and leave its half-made self to time out at exit."""
    from distributed.comm.addressing import parse_address, parse_host_port

    try:
        scheme, location = parse_address(address, strict=True)
        if scheme not in CLIENT_SCHEMES:
            raise ValueError(f"Dask's client connects by {', '.join(s + '://' for s in CLIENT_SCHEMES)}")
        host, port = parse_host_port(location, default_port=8786)  # dask scheduler's own default
    except ValueError as exc:
        raise HilError(
            f"{address}: not a Dask scheduler address such as tcp://10.0.0.5:8786 ({exc})"
        ) from None
    deadline = time.monotonic() + timeout_s
    try:
        if scheme == "tcp":  # read plainly first: Dask's reader trusts a length prefix
            with _connection(host, port, deadline) as sock:
                if _dask_handshake(sock, deadline) is None:
                    raise HilError(
                        f"{address}: not a Dask scheduler (what it sent first is not Dask's handshake)"
                    )
        kind = _identity(address, deadline)
    except socket.gaierror as exc:
        raise HilError(
            f"{address}: cannot connect to the Dask scheduler (host {host}: {exc.strerror})"
        ) from None
    except TimeoutError:
        raise HilError(
            f"{address}: no Dask scheduler there (no Dask handshake and answer in {timeout_s:g} s)"
        ) from None
    except OSError as exc:
        raise HilError(f"{address}: cannot connect to the Dask scheduler ({exc.strerror or exc})") from None
    except (ValueError, TypeError) as exc:  # Dask's connectors: a TLS address with no TLS set up, …
        raise HilError(f"{address}: cannot connect to the Dask scheduler ({exc})") from None
    if kind != "Scheduler":
        raise HilError(
            f"{address}: a Dask {str(kind).lower()}, not a scheduler (give the address `dask scheduler` printed)"
            if kind in ("Worker", "Nanny")
            else f"{address}: not a Dask scheduler (it answers as {kind!r:.40})"
        )


def _identity(address: str, deadline: float) -> object:
    """What the Dask peer at ``address`` says it is ('Scheduler', 'Worker', …), asked as
    Dask's own client asks, by ``deadline`` (TimeoutError); in an event loop of its own,
    here, so that a signal breaks it off."""
    import asyncio

    from distributed.comm import connect
    from distributed.security import Security

    async def ask() -> object:
        left_s = max(0.001, deadline - time.monotonic())
        comm = await connect(address, timeout=left_s, **Security().get_connection_args("client"))
        try:
            await comm.write({"op": "identity", "reply": True})
            answer = await comm.read()
        finally:
            comm.abort()
        return answer.get("type") if isinstance(answer, dict) else type(answer).__name__

    async def bounded() -> object:
        return await asyncio.wait_for(ask(), max(0.001, deadline - time.monotonic()))

    return asyncio.run(bounded())


def _connection(host: str, port: int, deadline: float) -> socket.socket:
    """A TCP connection to ``host``:``port``, the name resolved in a thread of its own: a
    resolver that does not answer cannot be broken off by a signal, a thread's join can."""
    addresses = resolved(host, port, deadline)  # never None: no stop flag, a signal raises
    assert addresses is not None
    error: OSError = ConnectionRefusedError("no address")
    for family, kind, proto, _, where in addresses:
        sock = socket.socket(family, kind, proto)
        try:
            sock.settimeout(max(0.001, deadline - time.monotonic()))
            sock.connect(where)
            return sock
        except TimeoutError:
            sock.close()
            raise
        except OSError as exc:
            sock.close()
            error = exc
    raise error


def _dask_handshake(sock: socket.socket, deadline: float) -> dict[str, Any] | None:
    """What a Dask peer sends first on a connection (its Python and pickle protocol, its
    compression), or None when the bytes are not that. A scheduler sends it unasked; read
    within MAX_HANDSHAKE_BYTES, whatever its length prefix says."""
    from distributed.protocol.core import loads
    from distributed.protocol.utils import unpack_frames

    (length,) = struct.unpack("<Q", _receive(sock, 8, deadline))
    if not 0 < length <= MAX_HANDSHAKE_BYTES:
        return None
    try:
        frames, missing = unpack_frames(_receive(sock, length, deadline), partial=True)
        hello = loads(frames, deserialize=False)
    except (OSError, TimeoutError):
        raise
    except Exception:  # whatever unpacking a stranger's bytes raises: not Dask's
        return None
    return hello if not missing and isinstance(hello, dict) and "pickle-protocol" in hello else None


def _receive(sock: socket.socket, n: int, deadline: float) -> bytes:
    """Exactly ``n`` bytes by ``deadline`` (TimeoutError), or ConnectionError at the peer's end."""
    data = bytearray()
    while len(data) < n:
        sock.settimeout(max(0.001, deadline - time.monotonic()))
        chunk = sock.recv(n - len(data))
        if not chunk:
            raise ConnectionResetError("the peer closed the connection before a Dask handshake")
        data += chunk
    return bytes(data)
