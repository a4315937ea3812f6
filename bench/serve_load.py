"""Planning service under load: throughput and latency percentiles for N concurrent clients on loopback.

Starts the real service (uvicorn, in this process, on a free 127.0.0.1 port;
with ``--workers N``, ``gideon-cd serve --workers N`` in processes of its own, so
that the clients here do not share the server's interpreter) over one model and
sends streamed ``POST /v1/plan`` requests from N clients at once, each client
sending its requests one after another. For every request it records the time to
the first action event and to the final result event, as the client sees them.
Two baselines are measured in the same run: one client (the ratios of every row,
throughput and time to first action, are against it), and ``stream_plan`` called
directly in-process without HTTP (the service's own overhead). Each row also
records the server's batching counters (rounds, rows decoded, the largest round)
when the server runs in this process.

The model is the bundled one by default (a ``step``-format model: concurrent
requests share batched generations); ``--random-tiny`` builds a random-weight
``tiny`` Qwen2 (``gideon_cd.lm.sizes``, whole-plan ``compact`` prompts, so it is not
batched) with a BPE trained on the bundled domains. Torch runs one thread, as
``gideon-cd serve`` does. Prints a table; writes
``bench/results/serve_load/serve_load.json`` and ``.md``.

    python3 bench/serve_load.py [--model DIR | --random-tiny] [--clients 1 4 16] [--requests 1] [--max-steps 10]
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import platform
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import httpx
from common import RESULTS, command_line, percentile, text_table, write_results

from gideon_cd.resources import domain_path, domains_dir
from gideon_cd.service import BackgroundServer, ServiceConfig, create_app
from gideon_cd.service.model_ids import model_id

PROBLEM = domains_dir() / "joint_bar" / "examples" / "problem_00001.pddl"


def random_tiny_model(folder: Path) -> Path:
    """A random-weight ``tiny`` Qwen2 and a BPE trained on the bundled PDDL, saved to ``folder``."""
    import torch
    from transformers import Qwen2ForCausalLM

    from gideon_cd.lm.sizes import build_scratch_config
    from gideon_cd.lm.tokenizer import train_tokenizer

    texts = [p.read_text().lower() for p in sorted(domains_dir().glob("*/**/*")) if p.suffix in (".pddl", ".plan")]
    tokenizer = train_tokenizer(texts, vocab_size=1024)
    torch.manual_seed(0)
    config = build_scratch_config("tiny", tokenizer)
    config.gideon_prompt_format = "compact"  # short prompts: the domain text would not fit 2048 positions
    Qwen2ForCausalLM(config).save_pretrained(folder)
    tokenizer.save_pretrained(folder)
    return folder


async def one_request(client: httpx.AsyncClient, body: dict) -> dict:
    """Send one streamed plan request; the client-side times of the first action and of the result."""
    start = time.perf_counter()
    first = None
    try:
        async with client.stream("POST", "/v1/plan", json=body, headers={"Accept": "text/event-stream"}) as r:
            if r.status_code != 200:
                await r.aread()
                return {"http": r.status_code, "total_s": time.perf_counter() - start}
            async for line in r.aiter_lines():
                if not line.startswith("data:"):
                    continue
                event = json.loads(line[5:])
                if event["type"] == "action" and first is None:
                    first = time.perf_counter() - start
                elif event["type"] in ("result", "error"):
                    return {
                        "http": 200,
                        "status": event.get("status", "error"),
                        "steps": event.get("steps", 0),
                        "ttfa_s": first,
                        "total_s": time.perf_counter() - start,
                        "server_ttfa_s": event.get("time_to_first_action_s"),
                    }
    except httpx.HTTPError as exc:
        return {"http": f"transport: {type(exc).__name__}", "total_s": time.perf_counter() - start}
    return {"http": 200, "status": "no-result", "total_s": time.perf_counter() - start}


async def load(url: str, clients: int, requests: int, body: dict) -> tuple[list[dict], float]:
    """``clients`` concurrent clients, ``requests`` each in sequence; all results and the wall time."""
    limits = httpx.Limits(max_connections=clients + 4, max_keepalive_connections=clients + 4)
    async with httpx.AsyncClient(base_url=url, timeout=600, limits=limits) as client:

        async def run_client() -> list[dict]:
            return [await one_request(client, body) for _ in range(requests)]

        start = time.perf_counter()
        per_client = await asyncio.gather(*(run_client() for _ in range(clients)))
        wall = time.perf_counter() - start
    return [r for rs in per_client for r in rs], wall


def summarise(label: str, clients: int, results: list[dict], wall: float) -> dict:
    ok = [r for r in results if r.get("http") == 200 and r.get("status") not in (None, "error", "no-result")]
    ttfa = [r["ttfa_s"] for r in ok if r.get("ttfa_s") is not None]
    total = [r["total_s"] for r in ok]
    row = {
        "run": label,
        "clients": clients,
        "requests": len(results),
        "ok": len(ok),
        "refused": sum(1 for r in results if r.get("http") in (429, 503)),
        "other_failures": len(results) - len(ok) - sum(1 for r in results if r.get("http") in (429, 503)),
        "wall_s": round(wall, 3),
        "plans_per_s": round(len(ok) / wall, 4) if wall else None,
        "actions_per_s": round(sum(r["steps"] for r in ok) / wall, 3) if wall else None,
    }
    for name, values in (("ttfa", ttfa), ("total", total)):
        for q in (50, 90, 99):
            v = percentile(values, q)
            row[f"{name}_p{q}_s"] = None if v is None else round(v, 4)
    row["raw"] = [{k: round(v, 4) if isinstance(v, float) else v for k, v in r.items()} for r in results]
    return row


def direct_baseline(model, requests: int, body: dict) -> dict:
    """``stream_plan`` in-process, no HTTP: the same measurements without the service."""
    from gideon_cd.lm.planning import stream_plan
    from gideon_cd.pddl.task import parse_task

    domain_text = domain_path(body["domain_name"]).read_bytes().decode("utf-8")  # as the service reads it
    results = []
    start = time.perf_counter()
    for _ in range(requests):
        t0 = time.perf_counter()
        first = None
        task = parse_task(domain_text, body["problem"])  # the service parses each request's text too
        for item in stream_plan(task, None, model=model, max_steps=body["max_steps"]):
            if hasattr(item, "status"):
                results.append(
                    {"http": 200, "status": item.status, "steps": len(item.actions), "ttfa_s": first,
                     "total_s": time.perf_counter() - t0}
                )  # fmt: skip
            elif first is None:
                first = time.perf_counter() - t0
    return summarise("direct stream_plan (no HTTP)", 1, results, time.perf_counter() - start)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--model", help="model directory (default: the bundled model)")
    parser.add_argument("--random-tiny", action="store_true", help="a random-weight tiny Qwen2 built now instead")
    parser.add_argument("--clients", type=int, nargs="+", default=[1, 4, 16], help="concurrent clients per row")
    parser.add_argument("--requests", type=int, default=1, help="requests per client (default 1)")
    parser.add_argument("--baseline-requests", type=int, default=3, help="requests of the 1-client baselines")
    parser.add_argument("--max-steps", type=int, default=10, help="max_steps of every plan request (default 10)")
    parser.add_argument("--max-concurrency", type=int, default=16, help="the server's --max-concurrency (16)")
    parser.add_argument("--batch-size", type=int, default=16, help="the server's --batch-size (16; 1: no batching)")
    parser.add_argument(
        "--workers",
        type=int,
        default=0,
        help="0 (default): the server in this process; N >= 1: a `gideon-cd serve --workers N` process",
    )
    parser.add_argument("--out", type=Path, default=RESULTS / "serve_load")
    args = parser.parse_args()

    from gideon_cd.commands.threads import use_torch_threads
    from gideon_cd.lm.loading import hide_loading_bars, load_model

    hide_loading_bars()
    threads = use_torch_threads(None)
    with tempfile.TemporaryDirectory() as tmp:
        model_dir = random_tiny_model(Path(tmp) / "tiny") if args.random_tiny else args.model
        model = load_model(model_dir, device="cpu")
        body = {"domain_name": "joint_bar", "problem": PROBLEM.read_text(), "max_steps": args.max_steps}
        direct_baseline(model, 1, body)  # warm-up: imports, vocabulary index, caches
        rows = [direct_baseline(model, args.baseline_requests, body)]
        config = ServiceConfig(
            max_concurrency=args.max_concurrency,
            batch_size=args.batch_size,
            queue_size=max(args.clients) * args.requests,
            request_timeout=600,
        )
        if args.workers:
            server = ServerProcess(model_dir, config, args.workers, threads)
        else:
            server = BackgroundServer(create_app(model, config))
        with server:
            asyncio.run(load(server.url, 1, 1, body))  # warm-up through HTTP
            runs = [("service, 1 client (baseline)", 1, args.baseline_requests)]
            runs += [(f"service, {n} clients", n, args.requests) for n in args.clients]
            for label, clients, requests in runs:
                before = httpx.get(server.url + "/health").json()["batching"]
                results, wall = asyncio.run(load(server.url, clients, requests, body))
                rows.append(summarise(label, clients, results, wall))
                if not args.workers:  # a worker process's counters are its own: one /health shows one worker
                    after = httpx.get(server.url + "/health").json()["batching"]
                    rows[-1]["batching"] = _batching_delta(before, after)
    base = rows[1]
    for row in rows:
        for key in ("plans_per_s", "ttfa_p50_s", "total_p50_s"):
            row[f"{key}_ratio"] = round(row[key] / base[key], 3) if row[key] and base[key] else None

    table = format_table(rows)
    print(table)
    record = {
        "command": command_line(),
        "model": "random-weight tiny Qwen2 ('tiny', BPE 1024)" if args.random_tiny else model_id(model.name),
        "torch_threads": threads,
        "problem": "joint_bar/examples/problem_00001.pddl, mode state, streamed /v1/plan",
        "max_steps": args.max_steps,
        "server": {
            "process": f"gideon-cd serve --workers {args.workers}" if args.workers else "this one (uvicorn, a thread)",
            "max_concurrency": config.max_concurrency,
            "batch_size": config.batch_size,
            "queue_size": config.queue_size,
        },
        "machine": {"python": platform.python_version(), "cpus": os.cpu_count(), "load_avg": os.getloadavg()},
        "baseline": base["run"],
        "rows": rows,
    }
    write_results(args.out, {"serve_load.json": record, "serve_load.md": _markdown(record, table)})
    print(f"wrote {args.out}/serve_load.json and serve_load.md")
    return 0


class ServerProcess:
    """``with ServerProcess(...) as srv:`` ``gideon-cd serve`` in its own process(es) on a free loopback port."""

    def __init__(self, model_dir, config: ServiceConfig, workers: int, threads: int) -> None:
        with socket.socket() as s:
            s.bind(("127.0.0.1", 0))
            port = s.getsockname()[1]
        self.url = f"http://127.0.0.1:{port}"
        self.command = [sys.executable, "-m", "gideon_cd.cli", "serve", "--port", str(port), "--workers", str(workers)]
        self.command += ["--max-concurrency", str(config.max_concurrency), "--batch-size", str(config.batch_size)]
        self.command += ["--queue-size", str(config.queue_size), "--request-timeout", str(config.request_timeout)]
        self.command += ["--threads", str(threads), "--log-level", "warning"]
        self.command += ["--model", str(model_dir)] if model_dir else []
        self.workers = workers

    def __enter__(self) -> ServerProcess:
        self.process = subprocess.Popen(self.command)
        deadline, seen = time.monotonic() + 120, set()
        while len(seen) < self.workers:  # every worker answers: new connections reach each in turn
            if self.process.poll() is not None or time.monotonic() > deadline:
                raise RuntimeError(f"the server did not come up: {' '.join(self.command)}")
            try:
                with httpx.Client(timeout=5) as client:
                    seen.add(client.get(self.url + "/health").json()["pid"])
            except httpx.TransportError:
                time.sleep(0.3)
        return self

    def __exit__(self, *exc) -> None:
        self.process.send_signal(signal.SIGTERM)
        self.process.wait(30)


def _batching_delta(before: dict, after: dict) -> dict:
    """The batcher's rounds and rows during one row of the benchmark, and the largest round so far."""
    return {
        "rounds": after["rounds"] - before["rounds"],
        "rows_decoded": after["rows_decoded"] - before["rows_decoded"],
        "largest_round_so_far": after["largest_round"],
    }


COLUMNS = (
    ("ok", "ok", 4, "d"),
    ("refused", "refused", 8, "d"),
    ("plans_per_s", "plans/s", 9, ".3f"),
    ("plans_per_s_ratio", "x base", 8, ".2f"),
    ("ttfa_p50_s", "ttfa p50", 10, ".2f"),
    ("ttfa_p50_s_ratio", "x base", 8, ".2f"),
    ("ttfa_p90_s", "p90", 8, ".2f"),
    ("ttfa_p99_s", "p99", 8, ".2f"),
    ("total_p50_s", "total p50", 11, ".2f"),
    ("total_p90_s", "p90", 8, ".2f"),
    ("total_p99_s", "p99", 8, ".2f"),
)


def format_table(rows: list[dict]) -> str:
    return text_table(rows, ("run", 32), COLUMNS)


def _markdown(record: dict, table: str) -> str:
    return (
        f"# Planning service under load\n\n`{record['command']}`\n\n"
        f"Model: {record['model']}. {record['problem']}, max_steps {record['max_steps']}. "
        f"Server: max_concurrency {record['server']['max_concurrency']}, batch size "
        f"{record['server']['batch_size']}, queue {record['server']['queue_size']}, "
        f"{record['torch_threads']} torch thread(s). "
        f"Machine: {record['machine']['cpus']} CPUs, load average {record['machine']['load_avg']} at the end "
        "(other work was running).\nTimes in seconds, seen by the client; ratios against the 1-client service row.\n\n"
        f"```\n{table}\n```\n"
    )


if __name__ == "__main__":
    sys.exit(main())
