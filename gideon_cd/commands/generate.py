"""``gideon-cd generate``: write N distinct random problems of a domain from a DPGC config."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from gideon_cd.errors import ConfigError, GideonError


def add_parser(sub) -> argparse.ArgumentParser:
    p = sub.add_parser(
        "generate",
        help="generate random problems from a DPGC config",
        description="Write N distinct problems <prefix>_<i>.pddl into --out. The same arguments always give the "
        "same files; a re-run into the same folder keeps the files already there and writes the missing ones.",
    )
    p.add_argument("domain", help="domain file, or the name of a bundled domain (e.g. joint_bar)")
    p.add_argument("--dpgc", type=Path, help="DPGC config (default for a bundled domain: dpgc/<name>.json)")
    p.add_argument("-n", "--count", dest="n", type=int, required=True, help="number of problems")
    p.add_argument("--out", type=Path, required=True, help="output folder (created if missing)")
    p.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    p.add_argument("--start-index", type=int, default=1, help="index of the first problem (default 1)")
    p.add_argument(
        "--exclude",
        type=Path,
        action="append",
        default=[],
        metavar="DIR",
        help="never generate a problem equal to one of the *.pddl problems in DIR (repeatable)",
    )
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    return p


def resolve_domain(domain: str, dpgc: Path | None) -> tuple[Path, Path]:
    """A domain path or bundled name, and its config (``dpgc/<name>.json`` by default)."""
    from gideon_cd.data.dpgc import bundled_config
    from gideon_cd.resources import bundled_domains, domain_file

    path = domain_file(domain)
    if path != Path(domain):
        return path, dpgc or bundled_config(domain)
    if dpgc is None:
        raise GideonError(f"give --dpgc CONFIG for domain {domain} (bundled domains: {', '.join(bundled_domains())})")
    return path, dpgc


def run(args: argparse.Namespace) -> int:
    from gideon_cd.data.generator import ProblemGenerator
    from gideon_cd.data.progress import progress_bar

    if args.n < 0:
        raise GideonError(f"-n must be >= 0, not {args.n}")
    domain, config = resolve_domain(args.domain, args.dpgc)
    generator = ProblemGenerator(domain, config, args.seed)
    seen = excluded_keys(domain, args.exclude)
    args.out.mkdir(parents=True, exist_ok=True)
    written = kept = 0
    with progress_bar(not args.quiet and sys.stderr.isatty(), transient=True) as progress:
        bar = progress.add_task("generate", total=args.n)
        for index in range(args.start_index, args.start_index + args.n):
            problem = generator.problem(index, seen)
            seen.add(problem.key)
            if write_new(args.out / f"{problem.name}.pddl", problem.text):
                written += 1
            else:
                kept += 1
            progress.advance(bar)
    summary = f"{written} problem(s) written to {args.out}" + (f", {kept} already there" if kept else "")
    if generator.duplicates + generator.trivial:
        summary += f" ({generator.duplicates} duplicate and {generator.trivial} trivial draw(s) redrawn)"
    print(summary)
    return 0


def excluded_keys(domain: Path, folders: list[Path]) -> set[str]:
    """The problem keys of every ``*.pddl`` in ``folders`` (the problems ``--exclude`` keeps out)."""
    from gideon_cd.data.generator import problem_key_from_file

    keys: set[str] = set()
    for folder in folders:
        if not folder.is_dir():
            raise GideonError("not a folder", file=str(folder))
        keys.update(problem_key_from_file(domain, p) for p in sorted(folder.glob("*.pddl")))
    return keys


def write_new(path: Path, text: str) -> bool:
    """Write ``text`` to ``path`` atomically; ``False`` when the file is already there with that text.

    A file there with other text is an error: it was generated with another config or seed.
    """
    from gideon_cd.data.storage import atomic_write_text

    if not path.exists():
        atomic_write_text(path, text)
        return True
    if path.read_text(encoding="utf-8") != text:
        raise ConfigError(
            "exists with other content (generated with another config or seed?); use a new --out folder or remove it",
            file=str(path),
        )
    return False
