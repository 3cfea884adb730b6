"""Dance to music as it plays: ``python -m dancejax live``.

    python -m dancejax live --audio song.ogg --genre salsa --serve 8765 --bvh dance.bvh
    ffmpeg -f pulse -i default -f s16le -ac 1 -ar 44100 - \\
        | python -m dancejax live --stdin --rate 44100 --osc 127.0.0.1:9000

Music comes from a file played at its own speed (``--audio``; ``--fast``: as fast as it
can), a sound device (``--input DEVICE``, through ``sounddevice``: ``pip install
'dancejax[live]'`` and PortAudio) or raw PCM on standard input (``--stdin --rate HZ
[--channels N] [--format s16|f32]``, little-endian, interleaved). A :class:`dancejax.dancing.dancer.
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
import collections
import signal
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from dancejax.core import errors, io
from dancejax.formats import files
from dancejax.audio import decode
from dancejax.nn import precision
from dancejax.dancing import post
from dancejax.apps.live_sinks import LiveError, OscSender, Recorder, WebServer, need

__all__ = ["add_arguments", "device_blocks", "file_blocks", "main", "session", "stdin_blocks"]

STATUS_EVERY_S = 2.0
FORMATS = {"s16": np.dtype("<i2"), "f32": np.dtype("<f4")}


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
        y = decode.load(path)
        n = _block_size(block, decode.SAMPLE_RATE)
        blocks = ((y[i:i + n], decode.SAMPLE_RATE) for i in range(0, len(y), n))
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
    sd = need("sounddevice", "--input", "sounddevice and PortAudio")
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
        decode.duration(args.audio)  # AudioError naming the file
    out = None
    if args.bvh is not None:
        out = Path(args.bvh)
        files.check_suffix(out, (".bvh", ".bvh.gz"), "--bvh")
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
    from dancejax.formats import page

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
    from dancejax.dancing import dancer as dancer_lib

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
    """The flags of ``dancejax live`` and ``python -m dancejax live`` (run: :func:`session`)."""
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
    p = argparse.ArgumentParser(prog="python -m dancejax live",
                                description=__doc__.split("\n")[0])
    add_arguments(p)
    return errors.run(session, p.parse_args(argv))


if __name__ == "__main__":
    from dancejax.core import entry

    sys.exit(entry.program(main))
