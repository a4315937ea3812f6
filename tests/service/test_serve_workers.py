"""``gideon-cd serve --workers N``: real server processes sharing one loopback port."""

from __future__ import annotations

import concurrent.futures
import os
import signal
import socket
import subprocess
import sys
import time

import httpx
import pytest

from gideon_cd.cli import main
from tests.service.test_serve import _plan_request


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _answering_pids(url: str, attempts: int = 40) -> set[int]:
    """The worker pids that answer ``attempts`` health checks, each on a new connection (none: not up yet)."""
    pids = set()
    try:
        for _ in range(attempts):
            with httpx.Client(timeout=5) as client:
                pids.add(client.get(url + "/health").json()["pid"])
    except httpx.TransportError:
        return set()
    return pids


@pytest.mark.slow
def test_two_workers_share_the_port_answer_with_the_key_and_stop_together(model_dir):
    port = _free_port()
    command = [sys.executable, "-m", "gideon_cd.cli", "serve", "--model", str(model_dir), "--port", str(port)]
    env = {**os.environ, "HF_HUB_OFFLINE": "1", "GIDEON_CD_API_KEY": "sk-workers"}
    proc = subprocess.Popen([*command, "--workers", "2"], stderr=subprocess.PIPE, text=True, env=env)
    url = f"http://127.0.0.1:{port}"
    try:
        deadline = time.monotonic() + 90
        while len(pids := _answering_pids(url)) < 2:  # both up: 40 new connections reach both
            assert proc.poll() is None, proc.stderr.read()
            assert time.monotonic() < deadline, f"two workers did not come up: {pids}"
            time.sleep(0.5)
        assert httpx.post(url + "/v1/plan", json=_plan_request(max_steps=1), timeout=60).status_code == 401
        key = {"Authorization": "Bearer sk-workers"}

        def one(_: int) -> httpx.Response:
            walk = _plan_request(max_steps=2, fallback=None)  # the model alone: two steps
            return httpx.post(url + "/v1/plan", json=walk, headers=key, timeout=120)

        with concurrent.futures.ThreadPoolExecutor(8) as pool:
            answers = list(pool.map(one, range(8)))
        assert [r.status_code for r in answers] == [200] * 8 and all(r.json()["steps"] == 2 for r in answers)
        second = subprocess.run([*command, "--workers", "2"], capture_output=True, text=True, env=env, timeout=60)
        assert second.returncode == 2 and f"cannot listen on 127.0.0.1:{port}" in second.stderr  # no silent sharing
    finally:
        proc.send_signal(signal.SIGTERM)
        code = proc.wait(30)
    assert code == 0
    for pid in pids:  # the parent ended its workers before it exited
        with pytest.raises(ProcessLookupError):
            os.kill(pid, 0)


def test_workers_need_a_fixed_port(capsys):
    assert main(["serve", "--workers", "2", "--port", "0"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and "--workers > 1 needs a fixed --port" in err and err.count("\n") == 1


def test_every_serve_option_reaches_the_workers_but_the_key_and_the_worker_count():
    import argparse

    from gideon_cd.commands import serve

    parser = serve.add_parser(argparse.ArgumentParser().add_subparsers())
    given = {
        "--model": "m", "--device": "cpu", "--host": "127.0.0.2", "--port": "8123", "--max-concurrency": "3",
        "--batch-size": "5", "--batch-wait-ms": "7.0", "--queue-size": "9", "--request-timeout": "11.0",
        "--max-body-bytes": "13", "--api-key": "k", "--workers": "3", "--threads": "2", "--log-level": "debug",
    }  # fmt: skip
    options = {flag for action in parser._actions for flag in action.option_strings if flag.startswith("--")}
    assert options - set(given) == {"--help", "--reuse-port"}  # a new option must be added here, and to the workers
    args = parser.parse_args([item for pair in given.items() for item in pair])
    worker = parser.parse_args(serve._worker_arguments(args))
    assert (worker.workers, worker.reuse_port, worker.api_key) == (1, True, None)  # the key goes by the environment
    for name, value in vars(args).items():
        if name not in ("workers", "reuse_port", "api_key"):
            assert getattr(worker, name) == value, name
