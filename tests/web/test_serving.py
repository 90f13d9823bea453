"""The server's websocket protocol against a peer over loopback that stops reading: a keepalive
ping it never answers ends the connection instead of leaving it open for as long as its kernel
lives."""

from __future__ import annotations

import base64
import contextlib
import os
import socket
import time

from fastapi import FastAPI, WebSocket

#: An empty ping frame from a client (masked, as the protocol requires of clients).
PING_FRAME = b"\x89\x80" + os.urandom(4)


def _open_and_stop_reading(port: int) -> socket.socket:
    """A websocket opened by hand, whose peer reads the handshake's reply and nothing after."""
    raw = socket.create_connection(("127.0.0.1", port))
    raw.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 65536)
    key = base64.b64encode(os.urandom(16)).decode()
    request = (
        f"GET /ws HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\nUpgrade: websocket\r\n"
        f"Connection: Upgrade\r\nSec-WebSocket-Key: {key}\r\nSec-WebSocket-Version: 13\r\n\r\n"
    )
    raw.sendall(request.encode())
    reply = b""
    while b"\r\n\r\n" not in reply:
        reply += raw.recv(1)  # byte by byte: nothing past the handshake is read
    assert reply.startswith(b"HTTP/1.1 101"), reply
    return raw


def _flooding_app() -> FastAPI:
    """Sends 1-kB messages until the socket goes away."""
    app = FastAPI()

    @app.websocket("/ws")
    async def talk(websocket: WebSocket) -> None:
        await websocket.accept()
        with contextlib.suppress(Exception):
            while True:
                await websocket.send_text("x" * 1000)

    return app


def test_a_peer_that_stopped_reading_and_answers_no_ping_is_dropped(thread_server) -> None:
    """The app's sends back up past the high-water mark, so the keepalive's ping waits behind
    them and times out: the server resets the connection (a graceful close would wait for the
    backed-up bytes to go out, forever)."""
    app = _flooding_app()
    with thread_server(app, send_buffer_bytes=4096, ws_ping_interval_s=0.3) as server:
        raw = _open_and_stop_reading(server.port)
        ended: OSError | None = None
        deadline = time.monotonic() + 10
        try:
            while time.monotonic() < deadline:
                raw.sendall(PING_FRAME)
                time.sleep(0.05)
        except OSError as exc:
            ended = exc
        finally:
            raw.close()
    assert isinstance(ended, ConnectionResetError | BrokenPipeError), ended
