"""Sending GUI updates ahead of scene updates, in a message window of their own.

viser's browser client applies a window that holds only GUI messages at once, but holds a
window with any scene message until its next frame. Where a frame costs hundreds of
milliseconds (software WebGL), a panel update that shares a window with the outline it
belongs to waits for that frame. ``client.flush()`` only asks the server's window loop
to send now; the loop runs on viser's event-loop thread, and a handler thread that goes
straight on queueing scene messages usually gets them into the same window. So after the
flush this waits until the event loop has run a few turns: the loop wakes on the flush
and takes what is queued within those turns.

Only viser's public API: ``ClientHandle.flush`` and ``ViserServer.get_event_loop``.
"""

from __future__ import annotations

import asyncio
import concurrent.futures

import viser

SEND_WAIT_S = 0.05  # the most a handler waits for its GUI window to leave
# Turns of the event loop to wait: the flush wakes a waiter, which wakes the window loop,
# which takes the queued messages; a few spare turns cover a loop that was busy sending.
LOOP_TURNS = 8


async def _turns(count: int) -> None:
    for _ in range(count):
        await asyncio.sleep(0)


def send_apart(client: viser.ClientHandle, loop: asyncio.AbstractEventLoop | None,
               timeout_s: float = SEND_WAIT_S) -> None:
    """Sends every message queued so far for ``client`` in its own window, before any that
    follow. Waits at most ``timeout_s`` for viser's event ``loop`` (a window that has not
    left by then still goes first; it may only share its window with what comes next)."""
    client.flush()
    if loop is None or not loop.is_running() or _on_loop(loop):
        return
    future = asyncio.run_coroutine_threadsafe(_turns(LOOP_TURNS), loop)
    try:
        future.result(timeout_s)
    except concurrent.futures.TimeoutError:
        future.cancel()


def _on_loop(loop: asyncio.AbstractEventLoop) -> bool:
    """True when called from the loop's own thread, which must never wait for itself."""
    try:
        return asyncio.get_running_loop() is loop
    except RuntimeError:
        return False
