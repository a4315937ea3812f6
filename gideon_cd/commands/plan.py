"""``gideon-cd plan``: let a model write a plan, one action per line as soon as it is complete."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from gideon_cd.commands.threads import add_threads_option, use_blas_threads, use_torch_threads
from gideon_cd.decoding.modes import DEFAULT_MODE, MODES, check_mode
from gideon_cd.errors import GideonError
from gideon_cd.lm.options import DEFAULT_MAX_NODES, DEFAULT_TIME_LIMIT, FALLBACKS, PlanOptions
from gideon_cd.pddl.budget import DEFAULT_MAX_GROUNDING
from gideon_cd.pddl.source import check_input_file
from gideon_cd.resources import domain_file

RUNTIMES = ("auto", "lite", "torch")  # gideon_cd.lm.loading.RUNTIMES (not imported here: it loads slowly)


def add_parser(sub) -> argparse.ArgumentParser:
    p = sub.add_parser("plan", help="write a plan with a language model under a decoding constraint")
    p.add_argument("domain", type=domain_file, help="domain file, or the name of a bundled domain (e.g. joint_bar)")
    p.add_argument("problem", type=Path)
    p.add_argument("--model", help="model directory or hub id (default: the bundled model)")
    modes = [m.value for m in MODES]  # plain strings: argparse shows the choices with repr()
    p.add_argument(
        "--mode", choices=modes, default=DEFAULT_MODE.value, help=f"decoding constraint (default {DEFAULT_MODE})"
    )
    p.add_argument("--max-steps", type=int, default=200, help="most actions to write (default 200)")
    p.add_argument("--temperature", type=float, default=0.0, help="0 for greedy (default), >0 to sample")
    _add_limits(p)
    p.add_argument("--device", default=None, help="cpu, cuda, cuda:1... (default: cuda when available)")
    p.add_argument(
        "--runtime",
        choices=RUNTIMES,
        default="auto",
        help="lite: the model through numpy, no torch import (greedy state and search modes, small Qwen2 "
        "models); torch: transformers; auto (default): lite where it can run the model, mode and device, else torch",
    )
    p.add_argument("--json", action="store_true", help="one JSON object per action, then one for the result")
    p.add_argument(
        "--shorten",
        action="store_true",
        help="print the plan once it is complete, without the actions its goal does not need, instead of "
        "streaming each action as it is written (with --json: the result only)",
    )
    p.add_argument(
        "--any-domain",
        action="store_true",
        help="plan even when the model was not trained on this domain (its steps stay executable, not purposeful)",
    )
    add_threads_option(p)
    return p


def _add_limits(p: argparse.ArgumentParser) -> None:
    """The plan's limits (time, nodes, grounding) and what happens within them (the fallback, anytime search)."""
    p.add_argument(
        "--time-limit",
        type=float,
        default=DEFAULT_TIME_LIMIT,
        help=f"seconds the plan may take (default {DEFAULT_TIME_LIMIT:g}; 0: no limit)",
    )
    p.add_argument(
        "--fallback",
        choices=[*FALLBACKS, "none"],
        default=FALLBACKS[0],
        help="state mode: where the model's walk ends short of the goal (step limit, dead end, no progress, half "
        "the time limit spent), the h_FF search plans on in the time left "
        f"(default {FALLBACKS[0]}; none: the model alone)",
    )
    p.add_argument(
        "--max-nodes",
        type=int,
        default=DEFAULT_MAX_NODES,
        help=f"search mode: most nodes to expand ({DEFAULT_MAX_NODES})",
    )
    p.add_argument(
        "--anytime",
        action="store_true",
        help="search mode: after the first plan, search on for shorter ones until --time-limit, --max-nodes "
        "or the end of the search space; prints the shortest",
    )
    p.add_argument(
        "--max-grounding",
        type=int,
        default=DEFAULT_MAX_GROUNDING,
        help=f"most ground actions a problem may have; a larger one is refused at once ({DEFAULT_MAX_GROUNDING:,}; "
        "0: no limit)",
    )


def run(args: argparse.Namespace) -> int:
    if args.max_steps < 0:
        raise GideonError(f"--max-steps must be >= 0, got {args.max_steps}")
    if args.max_nodes < 0:
        raise GideonError(f"--max-nodes must be >= 0, got {args.max_nodes}")
    if args.temperature < 0:
        raise GideonError(f"--temperature must be >= 0, got {args.temperature}")
    if args.max_grounding < 0:
        raise GideonError(f"--max-grounding must be >= 0, got {args.max_grounding}")
    options = plan_options(args)
    options.check(check_mode(args.mode))  # before loading the model
    for path, kind in ((args.domain, "domain"), (args.problem, "problem")):
        check_input_file(path, kind)  # before the model loads: missing, a device or FIFO, too large
    loaded = _load(args, options)
    from gideon_cd.lm.planning import PlannedStep, stream_plan

    result = None
    for item in stream_plan(
        args.domain,
        args.problem,
        loaded,
        args.mode,
        options=options,
    ):
        if not isinstance(item, PlannedStep):
            result = item
        elif not args.shorten:
            print(json.dumps({"type": "action", **item.to_dict()}) if args.json else str(item.action), flush=True)
    assert result is not None
    if args.shorten and not args.json:
        print(result.plan_text, end="", flush=True)
    if args.json:
        print(json.dumps({"type": "result", **result.to_dict()}), flush=True)
    first = "-" if result.time_to_first_action_s is None else f"{result.time_to_first_action_s:.3f}s"
    print(
        f"{result.status}: {len(result.actions)} steps"
        + (f", cost {result.report.plan_cost}" if result.report.action_costs else "")
        + ("" if result.shortened_from is None else f" (shortened from {result.shortened_from})")
        + ("" if result.found_by is None else f", found by {result.found_by}")
        + f", {result.tokens_generated} tokens, "
        f"first action {first}, total {result.total_time_s:.3f}s ({result.mode} mode, {loaded.name})"
        + ("" if result.report.valid else f"; {result.report.summary()}")
        + _anytime_note(result),
        file=sys.stderr,
    )
    return 0 if result.status == "solved" else 1


def plan_options(args: argparse.Namespace) -> PlanOptions:
    """The plan's options as the command line sets them."""
    return PlanOptions(
        max_steps=args.max_steps,
        temperature=args.temperature,
        time_limit=args.time_limit or None,
        any_domain=args.any_domain,
        max_nodes=args.max_nodes,
        anytime=args.anytime,
        max_grounding=args.max_grounding or None,
        shorten=args.shorten,
        fallback=None if args.fallback == "none" else args.fallback,
        restart_search=args.shorten,  # the plan printed whole: a walk into a dead end may be searched from the start
    )


def _load(args: argparse.Namespace, options: PlanOptions):
    """The model on the runtime ``--runtime`` asks for (``auto``: lite where it gives transformers' tokens for this
    request, as ``plan()`` chooses: :func:`gideon_cd.lm.loading.planning_model`)."""
    use_blas_threads(args.threads)  # before numpy loads its BLAS
    refusal = _lite_refusal(args, options)
    if args.runtime == "lite" and refusal is not None:
        raise GideonError(refusal)
    from gideon_cd.lm.loading import hide_loading_bars, planning_model, runs_on_lite

    where = {"runtime": args.runtime, "device": args.device}
    if not runs_on_lite(args.model, args.mode, options, **where):
        hide_loading_bars()  # one line per action on the terminal, no loading bars
        use_torch_threads(args.threads)
    return planning_model(args.model, args.mode, options, **where)


def _lite_refusal(args: argparse.Namespace, options: PlanOptions) -> str | None:
    """Why the lite runtime cannot plan this request, whatever the model (``None``: it can), in the flags' words."""
    from gideon_cd.lm.loading import lite_request_refusal

    if lite_request_refusal(args.mode, options) is not None:
        return "--runtime lite plans greedily in state or search mode: use --runtime torch otherwise"
    if lite_request_refusal(args.mode, options, args.device) is not None:
        return f"--runtime lite runs on the CPU: use --runtime torch for --device {args.device}"
    return None


def _anytime_note(result) -> str:
    """The summary line's account of an anytime search: the plans it found, and whether the last is proven shortest."""
    stats = result.search
    if stats is None or not stats.anytime:
        return ""
    lengths = " > ".join(str(i.steps) for i in stats.improvements) or "none"
    return f"; plans found {lengths}" + (", shortest proven" if stats.shortest else "")
