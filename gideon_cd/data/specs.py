"""What a dataset is built from: domain specs as the command line gives them (``NAME``,
``DOMAIN.pddl:CONFIG.json``, optionally ``=COUNT``) and the quota of items each domain gets."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from gideon_cd.errors import ConfigError
from gideon_cd.resources import bundled_domains, domain_path, dpgc_dir


@dataclass(frozen=True)
class DomainSpec:
    """One domain of a dataset: where its PDDL and DPGC files are, and an optional fixed quota."""

    name: str
    domain_file: Path
    config_file: Path
    count: int | None = None


def parse_spec(text: str) -> DomainSpec:
    """``NAME``, ``NAME=COUNT``, ``DOMAIN.pddl:CONFIG.json`` or ``DOMAIN.pddl:CONFIG.json=COUNT``."""
    body, count = text, None
    if "=" in text:
        body, _, raw = text.rpartition("=")
        try:
            count = int(raw)
        except ValueError:
            raise ConfigError(f"bad quota in spec {text!r}: {raw!r} is not a whole number") from None
        if count < 0:
            raise ConfigError(f"bad quota in spec {text!r}: it must be >= 0")
    if ":" in body:
        dom, _, cfg = body.partition(":")
        domain_file, config_file = Path(dom), Path(cfg)
        for path, what in ((domain_file, "domain"), (config_file, "DPGC config")):
            if not path.is_file():
                raise ConfigError(f"{what} file not found (in spec {text!r})", file=str(path))
        name = None
    else:
        if body not in bundled_domains():
            raise ConfigError(
                f"unknown domain {body!r}; give a bundled one ({', '.join(bundled_domains())}) "
                "or DOMAIN.pddl:CONFIG.json"
            )
        domain_file, config_file, name = domain_path(body), dpgc_dir() / f"{body}.json", body
        if not config_file.is_file():
            raise ConfigError(f"bundled domain {body!r} has no DPGC config", file=str(config_file))
    if name is None:
        from gideon_cd.data.dpgc import load_dpgc

        name = load_dpgc(config_file, domain_file).domain_name
    return DomainSpec(name, domain_file.resolve(), config_file.resolve(), count)


def domain_quotas(specs: list[DomainSpec], total: int | None, flag: str = "--total") -> dict[str, int]:
    """Items per domain: fixed ``=count`` quotas, the rest of ``total`` split evenly (leftovers to the first).

    ``flag`` is the option that gave ``total`` (``--add`` for a batch that grows a dataset), for the error.
    """
    fixed = sum(s.count for s in specs if s.count is not None)
    free = [s for s in specs if s.count is None]
    if total is None:
        if free:
            raise ConfigError("give --total N, or a quota for every domain (NAME=COUNT)")
        total = fixed
    if fixed > total or (not free and fixed != total):
        hint = " (with --add, a NAME=COUNT quota counts the items that batch adds)" if flag == "--add" else ""
        raise ConfigError(f"the domain quotas add up to {fixed}, but {flag} is {total}{hint}")
    rest = total - fixed
    quotas = {}
    for spec in specs:
        if spec.count is not None:
            quotas[spec.name] = spec.count
        else:
            k = free.index(spec)
            quotas[spec.name] = rest // len(free) + (1 if k < rest % len(free) else 0)
    return quotas


def quota_text(quotas: dict[str, int]) -> str:
    """Quotas as the command line writes them: ``joint_bar=10 gripper=5``."""
    return " ".join(f"{name}={count}" for name, count in quotas.items())
