"""Who is at the keyboard: the access token (when the server is reachable from other
machines) and the annotator's name, both kept in the browser's local storage.

The check runs in ``on_client_connect``: a client without the token gets a prompt for it
and nothing else, no image and no store data. Everything is event-driven: reading the
browser's local storage sends the request and returns, and the answer's handler carries
on, so a client that never answers holds no server thread (a blocking read held one of
viser's 32 for up to 10 s, and 64 silent sockets delayed an honest sign-in by 19.6 s).
Wrong tokens from one address are slowed down (:class:`Throttle`).
"""

from __future__ import annotations

import hmac
import math
import re
import threading
import time
import traceback
import uuid
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor

import viser
from viser import _messages

TOKEN_KEY = "teelab-token"
NAME_KEY = "teelab-annotator"
NAME_PATTERN = re.compile(r"^[\w .@-]{1,64}$")
# Continuations of answered reads: they build a session (store reads), so off the event loop.
_POOL = ThreadPoolExecutor(max_workers=8, thread_name_prefix="teelab-auth")


class Throttle:
    """Wrong tokens per client address: the first ``free`` are answered at once; after
    that each further try must wait ``2 ** (n - free)`` seconds (at most ``cap``) since the
    last wrong one, and a try inside that wait is not checked at all."""

    def __init__(self, free: int = 3, cap: float = 300.0) -> None:
        self.free, self.cap = free, cap
        self.lock = threading.Lock()
        self.failures: dict[str, tuple[int, float]] = {}

    def wait_s(self, address: str) -> float:
        with self.lock:
            count, last = self.failures.get(address, (0, 0.0))
        if count < self.free:
            return 0.0
        return max(0.0, last + min(self.cap, 2.0 ** (count - self.free)) - time.monotonic())

    def failed(self, address: str) -> int:
        """Records a wrong token; returns how many in a row ``address`` has given."""
        with self.lock:
            count = self.failures.get(address, (0, 0.0))[0] + 1
            self.failures[address] = (count, time.monotonic())
        return count

    def passed(self, address: str) -> None:
        with self.lock:
            self.failures.pop(address, None)


THROTTLE = Throttle()


def client_address(client: viser.ClientHandle) -> str:
    """The client's IP address (viser keeps it on the websocket), or ``"unknown"``.
    viser 1.1 has no public accessor for it, hence the private fields (checked: the
    ``ClientHandle`` API is ``client_id``, ``scene``, ``gui``, ``camera``,
    ``local_storage``, ``flush``, ``atomic``, notifications, renders, downloads)."""
    try:
        server = client._viser_server._websock_server
        return str(server._live_connections[client.client_id].remote_address[0])
    except (AttributeError, KeyError, IndexError, TypeError):
        return "unknown"


def read_storage(client: viser.ClientHandle, key: str,
                 then: Callable[[str | None], None]) -> None:
    """Asks the browser for local-storage ``key`` and returns at once; ``then(value)`` runs
    on a worker thread when the answer comes (None where the key is missing or storage is
    blocked). Nothing waits for a browser that never answers: its handler goes with its
    connection. (viser's own ``get_item`` blocks the calling thread until the answer, and
    is its only public read, so this registers a handler on the connection itself.)"""
    request = uuid.uuid4().hex
    connection = client._websock_connection

    def answered(_client_id, message: _messages.LocalStorageGetItemResponseMessage) -> None:
        if message.request_uuid != request:
            return
        connection.unregister_handler(_messages.LocalStorageGetItemResponseMessage, answered)
        _POOL.submit(then, message.value if message.error is None else None) \
            .add_done_callback(_print_error)

    connection.register_handler(_messages.LocalStorageGetItemResponseMessage, answered)
    connection.queue_message(_messages.LocalStorageGetItemRequestMessage(
        key=key, request_uuid=request))
    client.flush()


def _print_error(future) -> None:
    """A failing continuation is a bug: show it in the server's log, as viser does."""
    error = future.exception()
    if error is not None:
        traceback.print_exception(error)


def token_matches(given: str | None, token: str) -> bool:
    return isinstance(given, str) and hmac.compare_digest(given.encode(), token.encode())


def clean_name(raw: str) -> str | None:
    name = raw.strip()
    return name if NAME_PATTERN.match(name) else None


def admit(client: viser.ClientHandle, token: str | None,
          then: Callable[[viser.ClientHandle, str], None],
          throttle: Throttle = THROTTLE) -> None:
    """Checks the token, asks for a name if none is stored, then calls ``then(client, name)``."""
    if not token:
        _ask_name(client, then)
        return
    address = client_address(client)

    def stored_token(value: str | None) -> None:
        if value is not None and throttle.wait_s(address) == 0.0:
            if token_matches(value, token):
                throttle.passed(address)
                _ask_name(client, then)
                return
            throttle.failed(address)  # a stored guess counts like a typed one
        _ask_token(client, token, then, address, throttle)

    read_storage(client, TOKEN_KEY, stored_token)


def _ask_token(client: viser.ClientHandle, token: str, then, address: str,
               throttle: Throttle) -> None:
    with client.gui.add_folder("Access token") as folder:
        client.gui.add_markdown("This teelab server needs an access token. Ask whoever "
                                "started it (`TEELAB_TOKEN`).")
        field = client.gui.add_text("Token", "")
        status = client.gui.add_markdown("")
        button = client.gui.add_button("Enter")

    @button.on_click
    def _(_event) -> None:
        wait = throttle.wait_s(address)
        if wait > 0:
            status.content = f"**Too many wrong tokens: try again in {math.ceil(wait)} s.**"
            return
        if not token_matches(field.value, token):
            status.content = f"**Wrong token** ({throttle.failed(address)} in a row)."
            return
        throttle.passed(address)
        client.local_storage.set_item(TOKEN_KEY, field.value)
        folder.remove()
        _ask_name(client, then)


def _ask_name(client: viser.ClientHandle, then) -> None:
    def stored_name(value: str | None) -> None:
        name = clean_name(value) if value else None
        if name:
            then(client, name)
            return
        _name_prompt(client, then)

    read_storage(client, NAME_KEY, stored_name)


def _name_prompt(client: viser.ClientHandle, then) -> None:
    with client.gui.add_folder("Who is labelling?") as folder:
        field = client.gui.add_text("Annotator name", "")
        status = client.gui.add_markdown("Your name goes with every edit you make.")
        button = client.gui.add_button("Start labelling")

    @button.on_click
    def _(_event) -> None:
        chosen = clean_name(field.value)
        if chosen is None:
            status.content = "**Use 1 to 64 letters, digits, spaces or `.@-_`.**"
            return
        client.local_storage.set_item(NAME_KEY, chosen)
        folder.remove()
        then(client, chosen)
