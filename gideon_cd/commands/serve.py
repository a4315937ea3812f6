"""``gideon-cd serve``: the planning service over HTTP (see :mod:`gideon_cd.service`)."""

from __future__ import annotations

import argparse
import os
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Mapping

from gideon_cd.commands.threads import add_threads_option, use_torch_threads
from gideon_cd.errors import GideonError

API_KEY_ENV = "GIDEON_CD_API_KEY"  # the key without putting it on the command line (where `ps` shows it)
LOOPBACK_HOSTS = ("127.0.0.1", "localhost", "::1")


def _positive(kind):
    def parse(text: str):
        value = kind(text)
        if value <= 0:
            raise argparse.ArgumentTypeError(f"must be > 0, got {text}")
        return value

    return parse


def add_parser(sub) -> argparse.ArgumentParser:
    p = sub.add_parser(
        "serve",
        help="serve plans over HTTP (SSE streaming, replanning, validation, OpenAI-style completions)",
        description="Load the model once and serve POST /v1/plan, /v1/validate, /v1/completions, "
        "GET /health and /v1/models. With an API key (--api-key or $" + API_KEY_ENV + ") every endpoint "
        "but /health needs 'Authorization: Bearer <key>', as OpenAI-compatible servers do; without one, keep it "
        "on loopback or a trusted network.",
    )
    p.add_argument("--model", help="model directory or hub id (default: the bundled model)")
    p.add_argument("--device", help="torch device, e.g. cpu or cuda (default: automatic)")
    p.add_argument("--host", default="127.0.0.1", help="address to listen on (default 127.0.0.1)")
    p.add_argument("--port", type=int, default=8000, help="port (default 8000; 0 picks a free one)")
    _add_request_limits(p)
    _add_access_and_processes(p)
    return p


def _add_request_limits(p: argparse.ArgumentParser) -> None:
    """How much work the server takes on at once, and how large and long one request may be."""
    p.add_argument(
        "--max-concurrency",
        type=_positive(int),
        default=16,
        help="requests in progress at once (default 16); plan requests to a step-format model share batched "
        "generations, other model work (search mode, whole-plan models, completions) takes turns",
    )
    p.add_argument(
        "--batch-size",
        type=_positive(int),
        default=16,
        help="plan rows decoded together in one round (default 16; 1 turns batching off)",
    )
    p.add_argument(
        "--batch-wait-ms",
        type=float,
        default=10.0,
        help="an idle server waits this long for more requests to start them as one batch (default 10)",
    )
    p.add_argument(
        "--queue-size", type=int, default=16, help="requests waiting for a slot; beyond that 429 (default 16)"
    )
    p.add_argument(
        "--request-timeout",
        type=_positive(float),
        default=120.0,
        help="seconds per request, queueing included; caps a request's time_limit (default 120)",
    )
    p.add_argument(
        "--max-body-bytes", type=_positive(int), default=1 << 20, help="larger bodies get 413 (default 1048576)"
    )


def _add_access_and_processes(p: argparse.ArgumentParser) -> None:
    """Who may call the server, how many processes and threads serve, and how much they log."""
    p.add_argument(
        "--api-key",
        default=None,
        help=f"require 'Authorization: Bearer KEY' on every endpoint but /health (default: ${API_KEY_ENV}; "
        "prefer the variable, the command line is visible to other users)",
    )
    p.add_argument(
        "--workers",
        type=_positive(int),
        default=1,
        help="server processes sharing the port, each with its own model copy, batcher and the limits above "
        "(the kernel spreads connections among them, SO_REUSEPORT); one core each is what a small model uses "
        "(default 1; > 1 needs a fixed --port)",
    )
    p.add_argument("--reuse-port", action="store_true", help=argparse.SUPPRESS)  # set for the workers
    add_threads_option(p)
    p.add_argument("--log-level", default="info", choices=["critical", "error", "warning", "info", "debug"])


def run(args: argparse.Namespace) -> int:
    from gideon_cd.lm.loading import hide_loading_bars, load_model
    from gideon_cd.service import ServiceConfig, create_app, uvicorn_server
    from gideon_cd.service.model_ids import model_id

    if args.queue_size < 0:
        raise GideonError("--queue-size must be >= 0")
    if args.batch_wait_ms < 0:
        raise GideonError("--batch-wait-ms must be >= 0")
    if not 0 <= args.port <= 65535:
        raise GideonError(f"--port must be 0..65535, got {args.port}")
    api_key = api_key_from(args.api_key, os.environ)
    if args.workers > 1:
        return run_workers(args, api_key)
    config = ServiceConfig(
        max_concurrency=args.max_concurrency,
        queue_size=args.queue_size,
        request_timeout=args.request_timeout,
        max_body_bytes=args.max_body_bytes,
        batch_size=args.batch_size,
        batch_wait_s=args.batch_wait_ms / 1000,
        api_key=api_key,
    )
    # the port first: a busy one fails at once, in one line, not after the model's load (8 s) in uvicorn's log
    sock = reuse_port_socket(args.host, args.port, shared=args.reuse_port)
    with sock:
        hide_loading_bars()
        threads = use_torch_threads(args.threads)
        loaded = load_model(args.model, device=args.device)
        if args.host not in LOOPBACK_HOSTS and not api_key:
            print(f"warning: listening on {args.host} without authentication (see --api-key)", file=sys.stderr)
        port = sock.getsockname()[1]  # --port 0: the one the system chose
        server = uvicorn_server(create_app(loaded, config), args.host, port, args.log_level)
        print(
            f"gideon-cd serve{f' (worker {os.getpid()})' if args.reuse_port else ''}: "
            f"model {model_id(loaded.name)} ({loaded.name}) on http://{args.host}:{port} "
            f"(max-concurrency {config.max_concurrency}, batch {config.batch_size}, queue {config.queue_size}, "
            f"timeout {config.request_timeout:g} s, body limit {config.max_body_bytes} bytes, "
            f"{threads} torch thread(s), {'API key required' if api_key else 'no authentication'})",
            file=sys.stderr,
            flush=True,
        )
        server.run(sockets=[sock])
    return 0


def run_workers(args: argparse.Namespace, api_key: str | None) -> int:
    """``--workers N``: N ``gideon-cd serve`` processes on one port; ends them all when one ends or on a signal."""
    if args.port == 0:
        raise GideonError("--workers > 1 needs a fixed --port: every worker listens on it")
    if not hasattr(socket, "SO_REUSEPORT"):
        raise GideonError("--workers > 1 needs SO_REUSEPORT, which this system lacks")
    reuse_port_socket(args.host, args.port, shared=False).close()  # in use, even by another server's workers: stop
    command = [sys.executable, "-m", "gideon_cd.cli", "serve", *_worker_arguments(args)]
    env = {**os.environ, **({API_KEY_ENV: api_key} if api_key else {})}  # the key never on a command line
    print(f"gideon-cd serve: {args.workers} worker processes on http://{args.host}:{args.port}", file=sys.stderr)
    workers = [subprocess.Popen(command, env=env) for _ in range(args.workers)]
    before = signal.signal(signal.SIGTERM, lambda *_: _terminate(workers))
    try:
        while all(w.poll() is None for w in workers):
            time.sleep(0.2)
    except KeyboardInterrupt:  # Ctrl-C reached the workers too: they stop as a single server does
        pass
    finally:
        _terminate(workers)
        signal.signal(signal.SIGTERM, before)
    codes = [w.returncode for w in workers]
    return next((code for code in codes if code not in (0, -signal.SIGTERM, -signal.SIGINT)), 0)


def _worker_arguments(args: argparse.Namespace) -> list[str]:
    """The options of one worker: this command's, as one process that binds the shared port itself."""
    values = {
        "--host": args.host,
        "--port": args.port,
        "--max-concurrency": args.max_concurrency,
        "--batch-size": args.batch_size,
        "--batch-wait-ms": args.batch_wait_ms,
        "--queue-size": args.queue_size,
        "--request-timeout": args.request_timeout,
        "--max-body-bytes": args.max_body_bytes,
        "--log-level": args.log_level,
        "--model": args.model,
        "--device": args.device,
        "--threads": args.threads,
    }
    options = [item for flag, value in values.items() if value is not None for item in (flag, str(value))]
    return [*options, "--reuse-port"]


def _terminate(workers: list[subprocess.Popen]) -> None:
    for worker in workers:
        if worker.poll() is None:
            worker.terminate()
    for worker in workers:
        try:
            worker.wait(timeout=15)
        except subprocess.TimeoutExpired:
            worker.kill()
            worker.wait()


def reuse_port_socket(host: str, port: int, shared: bool = True) -> socket.socket:
    """A socket bound to ``host:port`` that other processes may bind too (SO_REUSEPORT): the workers' shared port.

    ``shared=False`` binds it alone, which fails while any process, another server's
    workers included, listens there.
    """
    family, kind, proto, _, address = socket.getaddrinfo(host, port, type=socket.SOCK_STREAM)[0]
    sock = socket.socket(family, kind, proto)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    if shared:
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEPORT, 1)
    try:
        sock.bind(address)
    except OSError as exc:
        sock.close()
        raise GideonError(f"cannot listen on {host}:{port}: {exc.strerror}") from None
    return sock


def api_key_from(flag: str | None, environ: Mapping[str, str]) -> str | None:
    """The key from ``--api-key``, else from ``$GIDEON_CD_API_KEY`` (an empty variable counts as unset)."""
    if flag is not None:
        if not flag.strip():
            raise GideonError("--api-key must not be empty")
        return flag.strip()
    return environ.get(API_KEY_ENV, "").strip() or None
