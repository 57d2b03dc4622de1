"""Whether a rerun viewer answers at a ``--rerun connect:URL``, asked before the run.

rerun's SDK connects in the background and says nothing until the run's last flush, which
then fails with a gRPC traceback 15 s after a refused connection. Here one plain connection
says at once: refused, no such host, silent, or not a gRPC (HTTP/2) server. The waits are in
slices with a stop flag checked between them (hil.io.waiting), so a signal ends them.
"""

from __future__ import annotations

import os
import select
import socket
import time
from collections.abc import Callable
from urllib.parse import urlsplit

from hil.errors import HilError
from hil.io.waiting import SLICE_S, resolved

DEFAULT_URL = "rerun+http://127.0.0.1:9876/proxy"  # the SDK's own default, for connect: alone
CHECK_TIMEOUT_S = 5.0  # a viewer on this machine or the next answers in milliseconds
SCHEMES = {"rerun+http": 9876, "rerun+https": 443, "rerun": 443}  # rerun:// is TLS, as rerun+https
# An HTTP/2 client's first bytes (RFC 9113 §3.4) and an empty SETTINGS frame: a gRPC server
# answers with a SETTINGS frame of its own, frame type 4 in the fourth byte of its header.
HTTP2_PREFACE = b"PRI * HTTP/2.0\r\n\r\nSM\r\n\r\n" + b"\x00\x00\x00\x04\x00\x00\x00\x00\x00"
HTTP2_SETTINGS = 4


class Stopped(Exception):
    """A stop (a signal) came while the viewer was being asked."""


def check_viewer(
    url: str | None, should_stop: Callable[[], bool] = lambda: False, timeout_s: float = CHECK_TIMEOUT_S
) -> None:
    """One line naming ``url`` (None: rerun's default) and why no viewer answers there, or
    nothing; :class:`Stopped` when ``should_stop()`` became true first."""
    url = url or DEFAULT_URL
    try:
        parts = urlsplit(url)
        host, port = parts.hostname, parts.port or SCHEMES.get(parts.scheme)
    except ValueError as exc:  # a port that is not a number, a bracket left open
        raise HilError(f"--rerun connect:{url}: not a viewer's URL ({exc})") from None
    if parts.scheme not in SCHEMES or not host:
        raise HilError(
            f"--rerun connect:{url}: not a viewer's URL such as {DEFAULT_URL} "
            f"(rerun's schemes: {', '.join(s + '://' for s in SCHEMES)})"
        )
    deadline = time.monotonic() + timeout_s
    try:
        with _connected(host, int(port), deadline, should_stop) as sock:
            if parts.scheme == "rerun+http":  # plain gRPC: its HTTP/2 answer checked too
                sock.sendall(HTTP2_PREFACE)
                header = _received(sock, 9, deadline, should_stop)
                if header[3] != HTTP2_SETTINGS:
                    raise HilError(f"--rerun connect:{url}: not a rerun viewer (it does not answer as gRPC)")
    except TimeoutError:
        raise HilError(f"--rerun connect:{url}: no viewer answers there in {timeout_s:g} s") from None
    except socket.gaierror as exc:
        raise HilError(f"--rerun connect:{url}: no viewer there (host {host}: {exc.strerror})") from None
    except OSError as exc:
        raise HilError(f"--rerun connect:{url}: no viewer there ({exc.strerror or exc})") from None


def _connected(host: str, port: int, deadline: float, should_stop: Callable[[], bool]) -> socket.socket:
    """A TCP connection to the first of ``host``'s addresses that takes one, made in slices."""
    addresses = resolved(host, port, deadline, should_stop)
    if addresses is None:
        raise Stopped
    error: OSError = ConnectionRefusedError("no address")
    for family, kind, proto, _, where in addresses:
        sock = socket.socket(family, kind, proto)
        sock.setblocking(False)
        try:
            sock.connect_ex(where)  # EINPROGRESS: its end is seen as the socket's being writable
            _wait(sock, deadline, should_stop, write=True)
            if code := sock.getsockopt(socket.SOL_SOCKET, socket.SO_ERROR):
                raise OSError(code, os.strerror(code))
            return sock
        except OSError as exc:
            sock.close()
            if isinstance(exc, TimeoutError):
                raise
            error = exc
        except BaseException:
            sock.close()
            raise
    raise error


def _received(sock: socket.socket, n: int, deadline: float, should_stop: Callable[[], bool]) -> bytes:
    """Exactly ``n`` bytes, or ConnectionError at the peer's end."""
    data = b""
    while len(data) < n:
        _wait(sock, deadline, should_stop, write=False)
        chunk = sock.recv(n - len(data))
        if not chunk:
            raise ConnectionResetError("it closed the connection without a word")
        data += chunk
    return data


def _wait(sock: socket.socket, deadline: float, should_stop: Callable[[], bool], *, write: bool) -> None:
    """Until ``sock`` is ready, in slices: TimeoutError at ``deadline``, Stopped at a stop."""
    while True:
        if should_stop():
            raise Stopped
        left_s = deadline - time.monotonic()
        if left_s <= 0:
            raise TimeoutError
        wanted = ([], [sock], []) if write else ([sock], [], [])
        if any(select.select(*wanted, min(left_s, SLICE_S))):
            return
