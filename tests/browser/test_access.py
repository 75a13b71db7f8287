"""Who may see what: two annotators never share an image, and a server reachable from
other machines shows nothing to a browser without its token."""

from __future__ import annotations

import pytest

from tests.browser import ui
from tests.browser.store_reads import StoreReader

pytestmark = pytest.mark.slow
TOKEN = "s3cret-token-of-24-chars"


def test_second_annotator_is_told_the_image_is_held_and_gets_the_next(browser, module_server,
                                                                     synth_workspace):
    alice_context = browser.new_context(viewport={"width": 1280, "height": 800})
    bob_context = browser.new_context(viewport={"width": 1280, "height": 800})
    try:
        alice, bob = alice_context.new_page(), bob_context.new_page()
        held = ui.sign_in(alice, module_server.url, "alice")
        first_of_bob = ui.sign_in(bob, module_server.url, "bob")
        assert first_of_bob != held  # the queue never hands out a held image
        ui.close_notifications(bob)
        ui.fill(bob, "Go to image", str(held))
        ui.button(bob, "Open").click()
        ui.wait_text(bob, "held by alice")
        next_of_bob = ui.wait_image(bob, other_than=first_of_bob)
        assert next_of_bob != held
        store = StoreReader(synth_workspace)
        try:
            assert store.image(held).locked_by == "alice"
            assert store.image(next_of_bob).locked_by == "bob"
        finally:
            store.close()
        assert ui.current_image(alice) == held  # alice kept hers
    finally:
        alice_context.close()
        bob_context.close()


def test_public_bind_shows_nothing_without_the_token(start_server, browser, synth_workspace):
    server = start_server(synth_workspace, "--token", TOKEN, host="0.0.0.0")
    server.wait_ready()
    context = browser.new_context(viewport={"width": 1280, "height": 800})
    try:
        page = context.new_page()
        page.goto(server.url)
        ui.wait_text(page, "needs an access token")
        ui.fill(page, "Token", "wrong")
        ui.button(page, "Enter").click()
        ui.wait_text(page, "Wrong token")
        page.wait_for_timeout(1500)
        text = ui.panel_text(page)
        assert "image #" not in text and synth_workspace.name not in text
        assert "Annotator name" not in text
        ui.close_notifications(page)
        drawn = (ui.canvas_shot(page) < 245).any(axis=2).mean()
        assert drawn < 0.05, f"{drawn:.0%} of the canvas is drawn on: an image was sent"
        # With the token, the same page gets in.
        ui.fill(page, "Token", TOKEN)
        ui.button(page, "Enter").click()
        ui.fill(page, "Annotator name", "carol")
        ui.button(page, "Start labelling").click()
        assert ui.wait_image(page) > 0
        page.wait_for_timeout(1500)
        ui.close_notifications(page)
        assert (ui.canvas_shot(page) < 245).any(axis=2).mean() > 0.3  # the check can see one
    finally:
        context.close()
