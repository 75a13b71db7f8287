"""Who is at the keyboard: the access token (when the server is reachable from other
machines) and the annotator's name, both kept in the browser's local storage.

The check runs in ``on_client_connect``: a client without the token gets a prompt for it
and nothing else, no image and no store data. Prompts are event-driven (the button's
callback carries on), so a waiting browser holds no thread.
"""

from __future__ import annotations

import hmac
import re
from collections.abc import Callable

import viser

TOKEN_KEY = "teelab-token"
NAME_KEY = "teelab-annotator"
STORAGE_TIMEOUT_S = 10.0
NAME_PATTERN = re.compile(r"^[\w .@-]{1,64}$")


def _read(client: viser.ClientHandle, key: str) -> str | None:
    try:
        return client.local_storage.get_item(key, timeout=STORAGE_TIMEOUT_S)
    except (RuntimeError, TimeoutError):
        return None  # storage blocked or the tab left: ask instead


def token_matches(given: str | None, token: str) -> bool:
    return given is not None and hmac.compare_digest(given.encode(), token.encode())


def clean_name(raw: str) -> str | None:
    name = raw.strip()
    return name if NAME_PATTERN.match(name) else None


def admit(client: viser.ClientHandle, token: str | None,
          then: Callable[[viser.ClientHandle, str], None]) -> None:
    """Checks the token, asks for a name if none is stored, then calls ``then(client, name)``."""
    if token and not token_matches(_read(client, TOKEN_KEY), token):
        _ask_token(client, token, then)
        return
    _ask_name(client, then)


def _ask_token(client: viser.ClientHandle, token: str, then) -> None:
    with client.gui.add_folder("Access token") as folder:
        client.gui.add_markdown("This teelab server needs an access token. Ask whoever "
                                "started it (`teelab serve --token`).")
        field = client.gui.add_text("Token", "")
        status = client.gui.add_markdown("")
        button = client.gui.add_button("Enter")

    @button.on_click
    def _(_event) -> None:
        if not token_matches(field.value, token):
            status.content = "**Wrong token.**"
            return
        client.local_storage.set_item(TOKEN_KEY, field.value)
        folder.remove()
        _ask_name(client, then)


def _ask_name(client: viser.ClientHandle, then) -> None:
    stored = _read(client, NAME_KEY)
    name = clean_name(stored) if stored else None
    if name:
        then(client, name)
        return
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
