"""dancejax.apps.live_sinks: the live page's server (every frame, in order, to a reading
client beside a stalled one; the page at /, 404 for the rest). The OSC frames and the BVH
recording through the command: tests/apps/test_live.py, tests/test_full_disk.py."""

from __future__ import annotations

import json
import socket
import time

import numpy as np
import pytest

from dancejax.dancing import dancer
from dancejax.apps import live_sinks


def _frames(n: int, joints: int = 43) -> dancer.Frames:
    q = np.tile(np.array([1.0, 0, 0, 0], np.float32), (n, joints, 1))
    idx = np.arange(n)
    return dancer.Frames(index=idx, time=idx / 30.0, root=np.zeros((n, 3), np.float32),
                         quats=q, raw=q, values=np.zeros((n, 132)),
                         lookahead=np.zeros(n))


def test_a_stalled_and_a_closed_client_do_not_hold_up_a_reading_one():
    from websockets.sync.client import connect

    server = live_sinks.WebServer("<html>live</html>", "127.0.0.1", 0, 30.0)
    try:
        url = f"ws://127.0.0.1:{server.port}/ws"
        stalled = socket.create_connection(("127.0.0.1", server.port))
        stalled.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1024)
        stalled.sendall(b"GET /ws HTTP/1.1\r\nHost: x\r\nUpgrade: websocket\r\n"
                        b"Connection: Upgrade\r\nSec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\n"
                        b"Sec-WebSocket-Version: 13\r\n\r\n")
        assert b"101" in stalled.recv(12)  # then it never reads again
        with connect(url):
            pass  # a page that came and went
        with connect(url) as reader:
            deadline = time.monotonic() + 10
            while server.clients < 2 and time.monotonic() < deadline:
                time.sleep(0.01)
            assert server.clients == 2  # the stalled one and the reader; the closed one left
            got = []
            for k in range(400):
                server.send(_frames(1)._replace(index=np.array([k])))
                time.sleep(0.004)
                while True:
                    try:
                        got.append(json.loads(reader.recv(timeout=0))["frame"])
                    except TimeoutError:
                        break
            end = time.monotonic() + 5
            while len(got) < 400 and time.monotonic() < end:
                got.append(json.loads(reader.recv(timeout=5))["frame"])
            assert got == list(range(400))  # every frame, in order, beside a stalled client
        stalled.close()
    finally:
        server.close()


def test_the_server_serves_the_page_and_404s_the_rest():
    import urllib.error
    import urllib.request

    server = live_sinks.WebServer("<html>the page</html>", "127.0.0.1", 0, 30.0)
    try:
        with urllib.request.urlopen(f"http://127.0.0.1:{server.port}/") as r:
            assert r.read() == b"<html>the page</html>"
            assert r.headers["Content-Type"].startswith("text/html")
        with pytest.raises(urllib.error.HTTPError, match="404"):
            urllib.request.urlopen(f"http://127.0.0.1:{server.port}/other")
    finally:
        server.close()
