"""How the tutor's server runs its websockets: the protocol under uvicorn, and the loop that
hands a socket's frames to the hub.

uvicorn's own protocol holds every send, a close included, while more than the transport's
high-water mark waits for the peer to take it, and when a keepalive ping times out it closes the
transport gracefully, which waits for what is buffered to go out. A tablet whose tab froze, or
whose radio fell asleep, with its socket still open, takes nothing: the close never leaves and
the connection stays open for as long as the tablet's operating system keeps it alive. Here a
close or a keepalive timeout on a connection whose writes are backed up drops it at once (the
tablet sees a reset and reconnects); a connection that is not backed up closes as uvicorn
closes it.
"""

from __future__ import annotations

import asyncio
from collections.abc import Awaitable, Callable
from typing import TYPE_CHECKING

from fastapi import WebSocket, WebSocketDisconnect
from starlette.types import Message
from uvicorn.protocols.websockets.websockets_sansio_impl import WebSocketsSansIOProtocol

if TYPE_CHECKING:
    from uvicorn._types import ASGISendEvent


async def receive_frames(
    websocket: WebSocket, handle: Callable[[Message], Awaitable[None]]
) -> None:
    """Hand each frame the socket brings to ``handle``, in order, until the socket closes.

    The loop yields between frames. Frames already received are taken without waiting, so a
    burst of them would otherwise fill the socket's outgoing queue before its sender runs once,
    and a socket that takes its replies would be given up as stuck.
    """
    try:
        while True:
            message = await websocket.receive()
            if message["type"] == "websocket.disconnect":
                return
            await handle(message)
            await asyncio.sleep(0)
    except WebSocketDisconnect:
        return


class WebSocketProtocol(WebSocketsSansIOProtocol):
    """uvicorn's websockets protocol, which drops a connection that has stopped reading when
    the app closes it or its keepalive ping goes unanswered (pass as ``ws=`` to uvicorn)."""

    def _backed_up(self) -> bool:
        """Writes are paused: the peer has left more than the transport's high-water mark
        unread, so nothing sent now would reach it before all of that."""
        return not self.writable.is_set() and not self.transport.is_closing()

    async def send(self, message: ASGISendEvent) -> None:
        if (
            message["type"] == "websocket.close"
            and self.handshake_complete
            and self.initial_response is None
            and not self.close_sent
            and self._backed_up()
        ):
            self.close_sent = True
            self.transport.abort()  # connection_lost tells the app the socket is gone
            return
        await super().send(message)

    def keepalive_timeout(self) -> None:
        backed_up = self._backed_up()
        super().keepalive_timeout()
        if backed_up:
            self.transport.abort()
