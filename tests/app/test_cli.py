"""The command-line contract: every command parses, bad input is one line and exit 2."""

import pytest

from app.commands import COMMANDS
from tests.conftest import run_teelab


def test_top_level_help_lists_every_command():
    result = run_teelab("--help")
    assert result.returncode == 0
    for name in COMMANDS:
        assert name in result.stdout


@pytest.mark.parametrize("name", sorted(COMMANDS))
def test_every_command_has_help(name):
    result = run_teelab(name, "--help")
    assert result.returncode == 0, result.stderr
    assert result.stdout.startswith("usage: teelab " + name)


def _assert_one_line_error(result, *fragments):
    assert result.returncode == 2
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1, result.stderr
    assert lines[0].startswith("teelab: error: ")
    assert "Traceback" not in result.stderr
    for fragment in fragments:
        assert fragment in lines[0]


def test_negative_epochs_is_one_clear_line():
    _assert_one_line_error(run_teelab("train", "--epochs", "-3"), "--epochs", "positive")


def test_image_size_must_be_a_multiple_of_32():
    _assert_one_line_error(run_teelab("info", "--imgsz", "100"), "multiple of 32")


def test_unknown_command_is_one_clear_line():
    _assert_one_line_error(run_teelab("frobnicate"), "frobnicate")
