"""Dance to music as it plays: ``python -m dancejax.live``.

    python -m dancejax.live --audio song.ogg --genre salsa --serve 8765 --bvh dance.bvh
    ffmpeg -f pulse -i default -f s16le -ac 1 -ar 44100 - \\
        | python -m dancejax.live --stdin --rate 44100 --osc 127.0.0.1:9000

Music comes from a file played at its own speed (``--audio``; ``--fast``: as fast as it
can), a sound device (``--input DEVICE``, through ``sounddevice``: ``pip install
'dancejax[live]'`` and PortAudio) or raw PCM on standard input (``--stdin --rate HZ
[--channels N] [--format s16|f32]``, little-endian, interleaved). A :class:`dancejax.dancer.
Dancer` turns it into frames as it arrives; each frame goes to

* ``--osc HOST:PORT``: one OSC message per frame over UDP, ``/dancejax/frame`` with the
  arguments ``frame (int32), time (float32, s), root x y z, then per joint w x y z``
  (float32; the joints in the order of ``/dancejax/skeleton``, a message of the joint
  names sent at the start and every 5 s);
* ``--serve PORT``: the viewer page in live mode at ``http://HOST:PORT/`` and the frames
  as JSON over a WebSocket at ``/ws`` (a client that stalls or goes loses only its own
  frames: each has a queue of 2 s, the oldest dropped when it is full);
* ``--bvh OUT``: recorded (written as it comes into a hidden file beside OUT, so a long
  session's memory stays flat; made whole and moved to OUT at the end, or on Ctrl-C or
  SIGTERM; 7 significant digits). A full disk stops the session: OUT holds the frames
  recorded up to the last whole one, and the one error line says how many.

It prints its latency (the audio a frame waits for, its look-ahead, plus the compute)
and its real-time factor (audio seconds per second of compute) every few seconds.
"""

from __future__ import annotations

import argparse
import asyncio
import collections
import contextlib
import json
import math
import os
import signal
import sys
import threading
import time
from collections.abc import Iterator
from http import HTTPStatus
from pathlib import Path

import numpy as np

from dancejax import audio, bvh, errors, gltf, io, post, precision
from dancejax.errors import DancejaxError

__all__ = ["LiveError", "OscSender", "Recorder", "WebServer", "add_arguments", "main",
           "osc_frame", "session"]

OSC_FRAME = "/dancejax/frame"
OSC_SKELETON = "/dancejax/skeleton"
NAMES_EVERY_S = 5.0
CLIENT_QUEUE_S = 2.0  # frames a stalled page may fall behind before its oldest drop
STATUS_EVERY_S = 2.0
FORMATS = {"s16": np.dtype("<i2"), "f32": np.dtype("<f4")}


class LiveError(DancejaxError, ValueError):
    """A live session that cannot start (a bad flag, a missing optional package), or a
    recording stopped by a full disk."""


def _need(module: str, what: str, package: str):
    """Import an optional package, or a one-line LiveError saying how to get it."""
    import importlib

    try:
        return importlib.import_module(module)
    except (ImportError, OSError) as e:  # sounddevice raises OSError without PortAudio
        raise LiveError(f"{what} needs {package} ({str(e).splitlines()[0]}): pip install "
                        f"'dancejax[live]'") from None


# ----------------------------------------------------------------------------- sources


def _block_size(block: int | None, rate: int) -> int:
    """Samples per block: ``block``, or 10 ms at ``rate``."""
    return block if block else max(1, rate // 100)


def file_blocks(path: str, block: int | None, realtime: bool
                ) -> Iterator[tuple[np.ndarray, int]]:
    """A song's samples in blocks of ``block`` native samples (default 10 ms; soundfile's
    decoder; other files decoded whole at 16 kHz first), at the song's own speed when
    ``realtime``."""
    import soundfile as sf

    try:
        f = sf.SoundFile(path)
    except Exception:  # noqa: BLE001 - not for libsndfile: the offline decoder reads it
        y = audio.load(path)
        n = _block_size(block, audio.SAMPLE_RATE)
        blocks = ((y[i:i + n], audio.SAMPLE_RATE) for i in range(0, len(y), n))
    else:
        n = _block_size(block, int(f.samplerate))

        def read():
            with f:
                while len(piece := f.read(n, dtype="float32", always_2d=True)):
                    yield piece, int(f.samplerate)
        blocks = read()
    start, done = time.monotonic(), 0.0
    for piece, sr in blocks:
        if realtime:  # a block is handed over once it would have been heard
            done += len(piece) / sr
            time.sleep(max(0.0, start + done - time.monotonic()))
        yield piece, sr


def stdin_blocks(stream, rate: int, channels: int, fmt: str, block: int | None
                 ) -> Iterator[tuple[np.ndarray, int]]:
    """Raw little-endian PCM from a binary stream, up to ``block`` frames at a time
    (default 10 ms; a cut-off sample at the very end is dropped)."""
    block = _block_size(block, rate)
    dtype = FORMATS[fmt]
    size = dtype.itemsize * channels
    scale = 32768.0 if fmt == "s16" else 1.0  # soundfile's int16 -> float rule
    rest = b""
    while True:
        data = stream.read1(block * size) if hasattr(stream, "read1") else stream.read(
            block * size)
        if not data:
            break
        data = rest + data
        whole = len(data) - len(data) % size
        rest = data[whole:]
        if whole:
            y = np.frombuffer(data[:whole], dtype).reshape(-1, channels)
            yield (y.astype(np.float32) / np.float32(scale)), rate


def device_blocks(device: str, block: int | None) -> Iterator[tuple[np.ndarray, int]]:
    """A sound device's input (``sounddevice``), mono blocks (default 10 ms) at its
    default rate."""
    sd = _need("sounddevice", "--input", "sounddevice and PortAudio")
    dev = int(device) if device.isdigit() else (None if device == "default" else device)
    try:
        sr = int(sd.query_devices(dev, "input")["default_samplerate"])
    except Exception as e:  # noqa: BLE001 - its errors are several types
        raise LiveError(f"--input {device}: {str(e).splitlines()[0]}") from None
    # A deque polled with short sleeps, not a queue.Queue: Ctrl-C inside a Condition's
    # wait can leave its lock broken (RuntimeError) instead of stopping cleanly.
    got: collections.deque = collections.deque()
    with sd.InputStream(device=dev, channels=1, samplerate=sr,
                        blocksize=_block_size(block, sr),
                        dtype="float32", callback=lambda x, *_: got.append(x.copy())):
        while True:
            while not got:
                time.sleep(0.002)
            yield got.popleft(), sr


# ----------------------------------------------------------------------------- sinks


def osc_frame(index: int, t: float, root, quats) -> list:
    """The arguments of one ``/dancejax/frame`` message: ``[frame, time, root x, y, z,
    w0, x0, y0, z0, w1, ...]`` (see the module docstring)."""
    return [int(index), float(t), *map(float, np.ravel(root)), *map(float, np.ravel(quats))]


class OscSender:
    """Frames as OSC messages over UDP to ``host:port`` (python-osc)."""

    def __init__(self, target: str, names):
        host, _, port = target.rpartition(":")
        if not host or not port.isdigit() or not 0 < int(port) < 65536:
            raise LiveError(f"--osc {target}: expected HOST:PORT, e.g. 127.0.0.1:9000")
        udp = _need("pythonosc.udp_client", "--osc", "python-osc")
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
        self._ws = _need("websockets.asyncio.server", "--serve", "websockets")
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
    (:func:`dancejax.bvh.header`'s room, filled in at the end), then each frame's channel
    row (7 significant digits). ``.bvh.gz``: compressed into ``path`` at the end.

    A full disk: :meth:`send` keeps the rows written whole (the file is cut after the last
    one), stops recording and raises :class:`dancejax.io.DiskFullError`; :meth:`close`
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
        """The finished file to ``path``, as :func:`dancejax.io.atomic_path` moves one."""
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


# ----------------------------------------------------------------------------- the session


class Meter:
    """Latency and real-time factor over the last status interval, and over the run."""

    def __init__(self):
        self.worst = self.sum = 0.0
        self.count = 0
        self.all_worst = 0.0

    def add(self, lookahead: np.ndarray, compute: float) -> None:
        if len(lookahead):
            lat = lookahead + compute
            self.worst = max(self.worst, float(lat.max()))
            self.all_worst = max(self.all_worst, float(lat.max()))
            self.sum += float(lat.sum())
            self.count += len(lat)

    def line(self, dancer, clients: int | None) -> str:
        mean = 1000 * self.sum / max(self.count, 1)
        rtf = dancer.received_s / max(dancer.compute_s, 1e-9)
        who = "" if clients is None else f", {clients} page(s)"
        out = (f"live: {dancer.received_s:7.1f} s, {dancer.frames} frames, latency "
               f"{mean:.0f} ms (max {1000 * self.worst:.0f}), real-time x{rtf:.1f}{who}")
        self.worst = self.sum = 0.0
        self.count = 0
        return out


def _check(args: argparse.Namespace) -> Path | None:
    """Everything that can be checked before the model loads; the BVH path or None."""
    if args.stdin and not args.rate:
        raise LiveError("--stdin needs --rate HZ (the PCM's sample rate)")
    for flag in ("rate", "channels", "block"):
        v = getattr(args, flag)
        if v is not None and v <= 0:
            raise LiveError(f"--{flag} must be positive, got {v}")
    if args.serve is not None and not 0 <= args.serve < 65536:
        raise LiveError(f"--serve {args.serve}: a port is 0..65535")
    if args.audio is not None:
        audio.duration(args.audio)  # AudioError naming the file
    out = None
    if args.bvh is not None:
        out = Path(args.bvh)
        gltf.check_suffix(out, (".bvh", ".bvh.gz"), "--bvh")
        if (out.exists() or out.is_symlink()) and not args.overwrite:
            raise LiveError(f"{out}: file exists; pass --overwrite to replace it")
        if not out.parent.is_dir():
            raise LiveError(f"{out}: its folder {out.parent} does not exist")
    return out


def _blocks(args) -> Iterator[tuple[np.ndarray, int]]:
    if args.audio is not None:
        return file_blocks(args.audio, args.block, realtime=not args.fast)
    if args.stdin:
        return stdin_blocks(sys.stdin.buffer, args.rate, args.channels, args.format,
                            args.block)
    return device_blocks(args.input, args.block)


def _sinks(args, d, out: Path | None) -> list:
    """The outputs asked for (each checked and opened before the music starts)."""
    from dancejax import page

    sinks: list = []
    start = d.start_motion()
    if out is not None:  # first: a disk with no room for its header stops before the rest
        sinks.append(Recorder(out, start, args.overwrite))
    try:
        if args.osc is not None:
            sinks.append(OscSender(args.osc, start.names))
        if args.serve is not None:
            html = page.page_html(start, title="dancejax live", live="/ws")
            sinks.append(WebServer(html, args.host, args.serve, d.fps))
            print(f"live page: http://{args.host}:{sinks[-1].port}/", file=sys.stderr,
                  flush=True)
    except BaseException:
        for s in sinks:
            if isinstance(s, Recorder):
                s.discard()
        raise
    return sinks


def session(args: argparse.Namespace) -> int:
    """The live loop: blocks in, frames out to every sink, until the music ends or
    Ctrl-C; then the recording is written whole."""
    out = _check(args)
    main = threading.current_thread() is threading.main_thread()
    # SIGTERM stops it as Ctrl-C does; and Ctrl-C (SIGINT) stops it even where the shell
    # started it with SIGINT ignored (a script's `cmd &`), where Python would not listen.
    stops = (signal.SIGINT, signal.SIGTERM)
    before = [signal.signal(s, signal.default_int_handler) for s in stops] if main else []
    try:
        return _session(args, out)
    finally:
        for s, handler in zip(stops, before):
            signal.signal(s, handler)


def _session(args: argparse.Namespace, out: Path | None) -> int:
    from dancejax import dancer as dancer_lib

    d = dancer_lib.Dancer.load(args.model, genre=args.genre, seed=args.seed,
                               temperature=args.temperature, precision=args.precision,
                               cutoff=args.cutoff, filter_order=args.filter_order)
    if args.debug:
        print(f"precision: {d.precision} ({d.precision_why})", file=sys.stderr, flush=True)
    d.warm_up()
    sinks = _sinks(args, d, out)
    web = next((s for s in sinks if isinstance(s, WebServer)), None)
    recorder = next((s for s in sinks if isinstance(s, Recorder)), None)
    meter, last_status, stopped = Meter(), time.monotonic(), False
    try:
        try:
            for samples, sr in _blocks(args):
                before = d.compute_s
                frames = d.feed(samples, sr)
                meter.add(frames.lookahead, d.compute_s - before)
                for s in sinks:
                    s.send(frames)
                if not args.quiet and time.monotonic() - last_status >= STATUS_EVERY_S:
                    print(meter.line(d, web.clients if web else None), file=sys.stderr,
                          flush=True)
                    last_status = time.monotonic()
            before, seconds, total = d.compute_s, d.received_s, d.frames
            frames = d.flush()
            meter.add(frames.lookahead, d.compute_s - before)
            total += len(frames.index)
            for s in sinks:
                s.send(frames)
        except KeyboardInterrupt:
            stopped, seconds, total = True, d.received_s, d.frames
        except io.DiskFullError as e:  # the recording's disk: it stops the session
            if recorder is None or e is not recorder.full:
                raise
        if recorder is None or recorder.full is None:
            print(f"{'stopped (Ctrl-C)' if stopped else 'done'}: {seconds:.1f} s of music, "
                  f"{total} frames; worst latency {1000 * meter.all_worst:.0f} ms",
                  file=sys.stderr)
    finally:
        for s in sinks:
            if isinstance(s, WebServer):
                s.close()
        written = recorder.close() if recorder is not None else None
    if recorder is not None and recorder.full is not None:
        kept = (f"{written} holds its first {recorder.frames} frames "
                f"({recorder.frames / d.fps:.1f} s)" if written is not None
                else "no frame was recorded")
        raise LiveError(f"{recorder.full}; the recording stopped there: {kept}")
    if written is not None:
        print(f"wrote {written} ({recorder.frames} frames at {d.fps:g} fps)", file=sys.stderr)
    return 0


def add_arguments(p: argparse.ArgumentParser) -> None:
    """The flags of ``dancejax live`` and ``python -m dancejax.live`` (run: :func:`session`)."""
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--audio", metavar="SONG", help="a song file, played at its own speed")
    src.add_argument("--input", metavar="DEVICE", help="a sound device (name, index or "
                                                       "'default'; needs sounddevice)")
    src.add_argument("--stdin", action="store_true", help="raw PCM on standard input")
    p.add_argument("--rate", type=int, help="--stdin: sample rate in Hz")
    p.add_argument("--channels", type=int, default=1, help="--stdin: channels (default 1)")
    p.add_argument("--format", choices=sorted(FORMATS), default="s16",
                   help="--stdin: s16 (16-bit) or f32 (float), little-endian (default s16)")
    p.add_argument("--fast", action="store_true", help="--audio: as fast as it goes")
    p.add_argument("--block", type=int, help="samples read at a time (default 10 ms' worth)")
    p.add_argument("--model", help="the trained model (default: the bundled model)")
    p.add_argument("--genre", help="the genre to dance (default: the model's unknown genre "
                                   "or an even blend)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--temperature", type=float, default=1.0,
                   help="a sampling model's noise (0 = its most likely dance)")
    p.add_argument("--cutoff", type=float, default=post.DEFAULT_CUTOFF_HZ,
                   help="low-pass cutoff, Hz, as sample.py's (0 = off; default %(default)s)")
    p.add_argument("--filter-order", type=int, default=post.DEFAULT_FILTER_ORDER)
    p.add_argument("--precision", default="auto", choices=precision.PRECISIONS)
    p.add_argument("--osc", metavar="HOST:PORT", help="send each frame as OSC over UDP")
    p.add_argument("--serve", type=int, metavar="PORT", help="the live page and WebSocket")
    p.add_argument("--host", default="127.0.0.1", help="--serve: the address to listen on")
    p.add_argument("--bvh", metavar="OUT", help="record the dance as BVH")
    p.add_argument("--overwrite", action="store_true", help="replace an existing --bvh")
    p.add_argument("--quiet", action="store_true", help="no status lines")
    p.add_argument("--debug", action="store_true",
                   help="show tracebacks, and the precision chosen")


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m dancejax.live",
                                description=__doc__.split("\n")[0])
    add_arguments(p)
    return errors.run(session, p.parse_args(argv))


if __name__ == "__main__":
    from dancejax import entry

    sys.exit(entry.program(main))
