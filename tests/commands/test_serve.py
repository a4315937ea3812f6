"""``gideon-cd serve``: the API key's source, the shared port of the workers, and the checks made before any
model is loaded.

A real server started by this command, answering with the key from the environment, is checked in
``tests/service/test_serve.py``; ``--workers`` sharing one port in ``tests/service/test_serve_workers.py``.
"""

from __future__ import annotations

import socket

import pytest

from gideon_cd.cli import main
from gideon_cd.commands.serve import API_KEY_ENV, api_key_from, reuse_port_socket
from gideon_cd.errors import GideonError


def test_the_key_comes_from_the_flag_else_the_environment():
    assert api_key_from(" k1 ", {API_KEY_ENV: "k2"}) == "k1"
    assert api_key_from(None, {API_KEY_ENV: " k2\n"}) == "k2"
    assert api_key_from(None, {API_KEY_ENV: "  "}) is None and api_key_from(None, {}) is None
    with pytest.raises(GideonError, match="--api-key must not be empty"):
        api_key_from("  ", {API_KEY_ENV: "k2"})


def test_workers_share_a_port_that_a_lone_binder_cannot_take():
    first = reuse_port_socket("127.0.0.1", 0)
    port = first.getsockname()[1]
    try:
        second = reuse_port_socket("127.0.0.1", port)  # a second worker on the same port
        second.close()
        first.listen()
        with pytest.raises(GideonError, match=f"cannot listen on 127.0.0.1:{port}: "):
            reuse_port_socket("127.0.0.1", port, shared=False)
    finally:
        first.close()


@pytest.fixture
def busy_port():
    """A port another server listens on."""
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        sock.listen()
        yield sock.getsockname()[1]


@pytest.mark.parametrize(
    "options, message",
    [
        (["--queue-size", "-1"], "error: --queue-size must be >= 0\n"),
        (["--batch-wait-ms", "-5"], "error: --batch-wait-ms must be >= 0\n"),
        (["--port", "70000"], "error: --port must be 0..65535, got 70000\n"),
        (["--api-key", " "], "error: --api-key must not be empty\n"),
        (["--workers", "2", "--port", "0"], "error: --workers > 1 needs a fixed --port: every worker listens on it\n"),
        (["--workers", "2", "--port", "{busy}"], "error: cannot listen on 127.0.0.1:{busy}: "),
        (["--port", "{busy}"], "error: cannot listen on 127.0.0.1:{busy}: "),  # before the model is loaded
    ],
)
def test_bad_options_exit_2_with_one_line_and_start_nothing(capsys, busy_port, options, message):
    options = [o.replace("{busy}", str(busy_port)) for o in options]
    assert main(["serve", *options]) == 2
    stdout, err = capsys.readouterr()
    assert stdout == "" and err.startswith("error: ") and err.count("\n") == 1
    assert message.replace("{busy}", str(busy_port)) in err


@pytest.mark.parametrize("option", ["--max-concurrency", "--batch-size", "--request-timeout", "--workers"])
def test_counts_and_limits_must_be_positive(capsys, option):
    with pytest.raises(SystemExit) as exit_:
        main(["serve", option, "0"])
    assert exit_.value.code == 2
    assert f"argument {option}: must be > 0, got 0" in capsys.readouterr().err
