"""``gideon-cd serve``: the planning service over HTTP (see :mod:`gideon_cd.service`)."""

from __future__ import annotations

import argparse
import os
import sys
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
    p.add_argument(
        "--api-key",
        default=None,
        help=f"require 'Authorization: Bearer KEY' on every endpoint but /health (default: ${API_KEY_ENV}; "
        "prefer the variable, the command line is visible to other users)",
    )
    add_threads_option(p)
    p.add_argument("--log-level", default="info", choices=["critical", "error", "warning", "info", "debug"])
    return p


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
    config = ServiceConfig(
        max_concurrency=args.max_concurrency,
        queue_size=args.queue_size,
        request_timeout=args.request_timeout,
        max_body_bytes=args.max_body_bytes,
        batch_size=args.batch_size,
        batch_wait_s=args.batch_wait_ms / 1000,
        api_key=api_key,
    )
    hide_loading_bars()
    threads = use_torch_threads(args.threads)
    loaded = load_model(args.model, device=args.device)
    if args.host not in LOOPBACK_HOSTS and not api_key:
        print(f"warning: listening on {args.host} without authentication (see --api-key)", file=sys.stderr)
    server = uvicorn_server(create_app(loaded, config), args.host, args.port, args.log_level)
    print(
        f"gideon-cd serve: model {model_id(loaded.name)} ({loaded.name}) on http://{args.host}:{args.port} "
        f"(max-concurrency {config.max_concurrency}, batch {config.batch_size}, queue {config.queue_size}, "
        f"timeout {config.request_timeout:g} s, body limit {config.max_body_bytes} bytes, "
        f"{threads} torch thread(s), {'API key required' if api_key else 'no authentication'})",
        file=sys.stderr,
        flush=True,
    )
    server.run()
    return 0


def api_key_from(flag: str | None, environ: Mapping[str, str]) -> str | None:
    """The key from ``--api-key``, else from ``$GIDEON_CD_API_KEY`` (an empty variable counts as unset)."""
    if flag is not None:
        if not flag.strip():
            raise GideonError("--api-key must not be empty")
        return flag.strip()
    return environ.get(API_KEY_ENV, "").strip() or None
