"""Where the package's data lives: grammars, bundled domains, DPGC configs, the default model.

In a source checkout they sit at the top level of the repository; in an
installed wheel they are copied into ``gideon_cd/_data``. Every caller asks here.
"""

from __future__ import annotations

from pathlib import Path

_PACKAGE = Path(__file__).resolve().parent


def data_root() -> Path:
    installed = _PACKAGE / "_data"
    return installed if installed.is_dir() else _PACKAGE.parent


def grammar_path(name: str) -> Path:
    return data_root() / "grammars" / name


def domains_dir() -> Path:
    return data_root() / "domains"


def dpgc_dir() -> Path:
    return data_root() / "dpgc"


def domain_path(name: str) -> Path:
    return domains_dir() / name / "domain.pddl"


def bundled_domains() -> list[str]:
    return sorted(p.parent.name for p in domains_dir().glob("*/domain.pddl"))


def default_model_dir() -> Path:
    return _PACKAGE / "lm" / "default_model"


def domain_file(name_or_path: str | Path) -> Path:
    """A domain given as a file path, or as the name of a bundled domain (``joint_bar``)."""
    path = Path(name_or_path)
    if not path.exists() and str(name_or_path) in bundled_domains():
        return domain_path(str(name_or_path))
    return path
