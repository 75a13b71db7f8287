"""Sending GUI updates ahead of scene updates, in a message window of their own.

viser's browser client applies a window that holds only GUI messages at once, but holds a
window with any scene message until its next frame. Where a frame costs hundreds of
milliseconds (software WebGL), a panel update that shares a window with the outline it
belongs to waits for that frame. ``client.flush()`` only asks the server's window loop
to send now; the loop runs on viser's event-loop thread, and a handler thread that goes
straight on queueing scene messages usually gets them into the same window. So after the
flush this waits until the loop has taken the queued messages.
"""

from __future__ import annotations

import time

import viser

SEND_WAIT_S = 0.05  # the most a handler waits for its GUI window to leave


def send_apart(client: viser.ClientHandle, timeout_s: float = SEND_WAIT_S) -> None:
    """Sends every message queued so far for ``client`` in its own window, before any that
    follow. Waits at most ``timeout_s`` (a window that has not left by then still goes
    first; it may only share its window with what comes next)."""
    client.flush()
    # viser 1.1's message buffer keeps a per-connection cursor of the last message its
    # window loop took; where a viser version lacks it, a short sleep lets the loop run.
    buffer = getattr(getattr(client, "_websock_connection", None), "get_message_buffer", None)
    buffer = buffer() if buffer is not None else None
    cursors = getattr(buffer, "generator_cursors", None)
    if cursors is None or not hasattr(buffer, "message_counter"):
        time.sleep(min(timeout_s, 0.005))
        return
    last = buffer.message_counter - 1
    deadline = time.monotonic() + timeout_s
    while cursors.get(client.client_id, last) < last and time.monotonic() < deadline:
        time.sleep(0.001)
