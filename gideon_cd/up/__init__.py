"""gideon-cd as a `unified-planning <https://github.com/aiplan4eu/unified-planning>`_ engine.

One engine, ``"gideon-cd"``, is both a ``OneshotPlanner`` and a ``PlanValidator``
(:class:`~gideon_cd.up.engine.GideonEngine`). unified-planning 1.3 finds engines in
its own hard-coded list, in ``up.ini`` files and through ``Factory.add_engine``; it
has no entry-point discovery, so an installed gideon-cd is made known either by
:func:`register` (once per process)::

    import gideon_cd.up
    from unified_planning.shortcuts import OneshotPlanner

    gideon_cd.up.register()
    with OneshotPlanner(name="gideon-cd", params={"mode": "search"}) as planner:
        result = planner.solve(problem)

or, with no code at all, by an ``up.ini`` (or ``~/.up.ini``) that UP reads itself::

    [engine gideon-cd]
    module_name = gideon_cd.up.engine
    class_name = GideonEngine

Needs the ``up`` extra (``pip install 'gideon-cd[up]'``).
"""

from __future__ import annotations

from typing import Any

ENGINE_NAME = "gideon-cd"
ENGINE_MODULE = "gideon_cd.up.engine"
ENGINE_CLASS = "GideonEngine"
UP_INI = f"[engine {ENGINE_NAME}]\nmodule_name = {ENGINE_MODULE}\nclass_name = {ENGINE_CLASS}\n"


def register(environment: Any = None) -> None:
    """Add the ``gideon-cd`` engine to UP's factory (of ``environment``, default UP's global one).

    Calling it again does nothing, so a library may call it without knowing whether its user did.
    """
    if environment is None:
        from unified_planning.environment import get_environment

        environment = get_environment()
    factory = environment.factory
    if ENGINE_NAME not in factory.engines:
        factory.add_engine(ENGINE_NAME, ENGINE_MODULE, ENGINE_CLASS)


__all__ = ["ENGINE_NAME", "UP_INI", "register"]
