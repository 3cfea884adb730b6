"""Where a live session's frames go (:mod:`dancejax.apps.live`): OSC messages over UDP
(:class:`OscSender`), the live page and its WebSocket (:class:`WebServer`), a BVH recording
(:class:`Recorder`); and :class:`LiveError`, the one error of a live session, with
:func:`need`, its optional packages imported or named.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import math
import os
import threading
from http import HTTPStatus
from pathlib import Path

import numpy as np

from dancejax.core import io
from dancejax.core.errors import DancejaxError
from dancejax.motion import bvh

__all__ = ["CLIENT_QUEUE_S", "LiveError", "NAMES_EVERY_S", "OSC_FRAME", "OSC_SKELETON",
           "OscSender", "Recorder", "WebServer", "need", "osc_frame"]

OSC_FRAME = "/dancejax/frame"
OSC_SKELETON = "/dancejax/skeleton"
NAMES_EVERY_S = 5.0
CLIENT_QUEUE_S = 2.0  # frames a stalled page may fall behind before its oldest drop


class LiveError(DancejaxError, ValueError):
    """A live session that cannot start (a bad flag, a missing optional package), or a
    recording stopped by a full disk."""


def need(module: str, what: str, package: str):
    """Import an optional package, or a one-line LiveError saying how to get it."""
    import importlib

    try:
        return importlib.import_module(module)
    except (ImportError, OSError) as e:  # sounddevice raises OSError without PortAudio
        raise LiveError(f"{what} needs {package} ({str(e).splitlines()[0]}): pip install "
                        f"'dancejax[live]'") from None


def osc_frame(index: int, t: float, root, quats) -> list:
    """The arguments of one ``/dancejax/frame`` message: ``[frame, time, root x, y, z,
    w0, x0, y0, z0, w1, ...]`` (see :mod:`dancejax.apps.live`)."""
    return [int(index), float(t), *map(float, np.ravel(root)), *map(float, np.ravel(quats))]


class OscSender:
    """Frames as OSC messages over UDP to ``host:port`` (python-osc)."""

    def __init__(self, target: str, names):
        host, _, port = target.rpartition(":")
        if not host or not port.isdigit() or not 0 < int(port) < 65536:
            raise LiveError(f"--osc {target}: expected HOST:PORT, e.g. 127.0.0.1:9000")
        udp = need("pythonosc.udp_client", "--osc", "python-osc")
        self.client = udp.SimpleUDPClient(host, int(port))
        self.names, self._names_at = list(names), -math.inf

    def send(self, frames) -> None:
        for i, t, root, q in zip(frames.index, frames.time, frames.root, frames.quats):
            if t - self._names_at >= NAMES_EVERY_S:
                self.client.send_message(OSC_SKELETON, self.names)
                self._names_at = t
            try:
                self.client.send_message(OSC_FRAME, osc_frame(i, t, root, q))
            except OSError:  # nobody listening yet (ICMP refused): the dance goes on
                pass


class WebServer:
    """The live page at ``/`` and the frames at ``/ws`` (websockets, in a thread of its
    own, so a slow client never holds up the dance)."""

    def __init__(self, page_html: str, host: str, port: int, fps: float):
        self._ws = need("websockets.asyncio.server", "--serve", "websockets")
        self.page, self.host, self.port = page_html, host, port
        self._clients: set[asyncio.Queue] = set()
        self._size = max(1, int(CLIENT_QUEUE_S * fps))
        self._loop = asyncio.new_event_loop()
        self._ready = threading.Event()
        self._stop: asyncio.Future | None = None
        self._error: BaseException | None = None
        self._thread = threading.Thread(target=self._main, daemon=True, name="dancejax-web")
        self._thread.start()
        self._ready.wait(10)
        if self._error is not None:
            raise LiveError(f"--serve {port}: {self._error}") from None

    @property
    def clients(self) -> int:
        return len(self._clients)

    def _main(self) -> None:
        asyncio.set_event_loop(self._loop)
        try:
            self._loop.run_until_complete(self._serve())
        except OSError as e:
            self._error = e.strerror or e
            self._ready.set()

    async def _serve(self) -> None:
        self._stop = self._loop.create_future()
        async with self._ws.serve(self._client, self.host, self.port,
                                  process_request=self._http, compression=None) as server:
            self.port = server.sockets[0].getsockname()[1]  # port 0: the one chosen
            self._ready.set()
            await self._stop

    def _http(self, connection, request):
        if request.path.split("?")[0] == "/ws":
            return None  # the WebSocket handshake goes on
        if request.path.split("?")[0] not in ("/", "/index.html"):
            return connection.respond(HTTPStatus.NOT_FOUND, "not found: the page is at /\n")
        response = connection.respond(HTTPStatus.OK, self.page)
        del response.headers["Content-Type"]
        response.headers["Content-Type"] = "text/html; charset=utf-8"
        return response

    async def _client(self, ws) -> None:
        """One page: its queue's frames sent in order until it goes (noticed at once,
        not at the next frame)."""
        mine: asyncio.Queue = asyncio.Queue(self._size)
        self._clients.add(mine)
        closed = asyncio.ensure_future(ws.wait_closed())
        try:
            while True:
                nxt = asyncio.ensure_future(mine.get())
                await asyncio.wait({nxt, closed}, return_when=asyncio.FIRST_COMPLETED)
                if closed.done():
                    nxt.cancel()
                    return
                await ws.send(nxt.result())
        except Exception:  # noqa: BLE001 - a client gone is no error for the dance
            pass
        finally:
            self._clients.discard(mine)
            closed.cancel()

    def _publish(self, messages: list[str]) -> None:
        for q in list(self._clients):
            for m in messages:
                if q.full():  # stalled: drop its oldest frame, not anyone else's
                    q.get_nowait()
                q.put_nowait(m)

    def send(self, frames) -> None:
        if not len(frames.index) or not self._clients:
            return
        messages = [json.dumps({"frame": int(i), "time": round(float(t), 4),
                                "root": np.round(r, 4).tolist(),
                                "quats": np.round(q.ravel(), 5).tolist()})
                    for i, t, r, q in zip(frames.index, frames.time, frames.root,
                                          frames.quats)]
        self._loop.call_soon_threadsafe(self._publish, messages)

    def close(self) -> None:
        if self._stop is not None:
            self._loop.call_soon_threadsafe(
                lambda: self._stop.done() or self._stop.set_result(None))
        self._thread.join(5)


class Recorder:
    """The frames as BVH, written as they come into a hidden file beside ``path`` (on the
    disk the recording goes to, so that a long session's memory stays flat) and moved into
    place by :meth:`close`: the header first, its frame count left open
    (:func:`dancejax.motion.bvh.header`'s room, filled in at the end), then each frame's channel
    row (7 significant digits). ``.bvh.gz``: compressed into ``path`` at the end.

    A full disk: :meth:`send` keeps the rows written whole (the file is cut after the last
    one), stops recording and raises :class:`dancejax.core.io.DiskFullError`; :meth:`close`
    still makes a whole BVH of what was kept and returns where (a ``.bvh.gz`` there is no
    room to compress stays an uncompressed ``.bvh`` beside it)."""

    _COUNT_WIDTH = 12  # characters kept for the frame count in the header

    def __init__(self, path: Path, hierarchy: bvh.Motion, overwrite: bool):
        import secrets

        self.path, self.overwrite = path, overwrite
        self.frames = 0
        self.full: io.DiskFullError | None = None
        self._tmp = path.with_name(f".{path.name}.{secrets.token_hex(4)}.rec")
        head = bvh.header(hierarchy, 0, count_width=self._COUNT_WIDTH).encode("utf-8")
        self._count_at = head.rindex(b"\nFrames: ") + len(b"\nFrames: ")
        self._size = 0
        self._fd: int | None = os.open(self._tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666)
        try:
            with io.disk_full(path):
                self._append(head)
        except BaseException:
            self.discard()
            raise

    def _append(self, data: bytes) -> None:
        """Write ``data`` at the end of the file; an OSError carries ``.landed``, the bytes
        of ``data`` that were written before it."""
        done = 0
        while done < len(data):
            try:
                done += os.write(self._fd, data[done:])
            except OSError as e:
                e.landed = done
                raise
        self._size += done

    def send(self, frames) -> None:
        if self.full is not None or not len(frames.index):
            return
        block = bvh.frame_lines(frames.values, 7).encode("utf-8")
        try:
            self._append(block)
        except OSError as e:
            code = io.full_disk_errno(e)
            if code is None:
                raise
            whole = block[:e.landed].rfind(b"\n") + 1  # the rows that landed whole
            self.frames += block[:whole].count(b"\n")
            self._size += whole
            os.ftruncate(self._fd, self._size)
            self.full = io.DiskFullError(self.path, code)
            raise self.full from e
        self.frames += len(frames.index)

    def close(self) -> Path | None:
        """Fill in the frame count and move the BVH into place; returns where the recording
        is (``path``, or the plain ``.bvh`` a full disk left), or None when no frame came."""
        try:
            if self._fd is None or not self.frames:
                return None
            os.pwrite(self._fd, f"{self.frames:<{self._COUNT_WIDTH}d}".encode(),
                      self._count_at)  # in place: needs no new space
            os.fsync(self._fd)
            os.close(self._fd)
            self._fd = None
            if self.path.suffix.lower() != ".gz":
                return self._move(self.path, self.overwrite)
            try:
                with open(self._tmp, "rb") as f:
                    io.write_chunks(self.path, iter(lambda: f.read(1 << 20), b""),
                                    overwrite=self.overwrite, gzip_level=6)
            except io.DiskFullError as e:  # no room to compress it: keep it plain
                self.full = self.full or e
                return self._move(self.path.with_suffix(""), False)
            return self.path
        finally:
            self.discard()

    def _move(self, path: Path, overwrite: bool) -> Path:
        """The finished file to ``path``, as :func:`dancejax.core.io.atomic_path` moves one."""
        with io.atomic_path(path, overwrite=overwrite) as final:
            os.replace(self._tmp, final)
        return path

    def discard(self) -> None:
        """Drop the recording (the hidden file too)."""
        if self._fd is not None:
            os.close(self._fd)
            self._fd = None
        with contextlib.suppress(OSError):
            self._tmp.unlink()
