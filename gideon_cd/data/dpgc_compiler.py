"""A DPGC file's third layer of checks, against the domain, and its compilation into a :class:`DPGC`.

Predicate names, arities, argument types, sync tags, mutex capacity, mutex probabilities,
the structures (:mod:`gideon_cd.data.samplers`) and the constant PDDL text are checked;
each error is a :class:`~gideon_cd.errors.ConfigError` that names its JSON path.
"""

from __future__ import annotations

import re
from typing import Any

from gideon_cd.data.dpgc_types import (
    DPGC,
    ArgRef,
    ObjectPool,
    PredicatePool,
    PredicateSpec,
    StateSpec,
    tag_offsets,
)
from gideon_cd.data.samplers import SAMPLERS, SamplerKind, Structure
from gideon_cd.errors import ConfigError, PDDLError
from gideon_cd.pddl.logic import Atom, Equals, Formula, GroundAtom, Not, Quantified, conjuncts, is_variable
from gideon_cd.pddl.task import Task, parse_task

# ``pool``, ``pool$tag``, ``pool$tag+k``, ``pool$tag-k``
_ARG = re.compile(r"^(?P<pool>[A-Za-z_][A-Za-z0-9_-]*)(?:\$(?P<tag>[A-Za-z0-9_]+)(?P<offset>[+-][0-9]+)?)?$")


def _range(value: Any) -> tuple[int, int]:
    """A count (int, or an integral float that JSON Schema also calls an integer) as ``(min, max)``."""
    return (int(value), int(value)) if isinstance(value, (int, float)) else (int(value[0]), int(value[1]))


class DPGCCompiler:
    """Checks one schema-valid config against the domain and builds the :class:`DPGC`."""

    def __init__(self, data: dict, file: str, domain: Task) -> None:
        self.data = data
        self.file = file
        self.domain = domain

    def error(self, message: str, path: str) -> ConfigError:
        return ConfigError(message, file=self.file, json_path=path)

    def compile(self, digest: str) -> DPGC:
        data = self.data
        self._check_reserved()
        if data["domain_name"].lower() != self.domain.domain_name:
            raise self.error(
                f"domain_name '{data['domain_name']}' does not match the domain, which is named "
                f"'{self.domain.domain_name}'",
                "domain_name",
            )
        objects = self._object_pools()
        predicates = self._predicate_pools(objects)
        structures = _StructureCompiler(self, objects).compile(self.data.get("structures", {}))
        init_state = self._state("init_state", predicates, structures)
        goal_state = self._state("goal_state", predicates, structures)
        self._check_capacity(objects, predicates, init_state, goal_state)
        const_init_text = data.get("constant_initial_state", "")
        const_goal_text = data.get("constant_goal_state", "")
        const_init, const_goal = self._constants(objects, const_init_text, const_goal_text)
        constraints = data.get("constraints", {})
        return DPGC(
            file=self.file,
            sha256=digest,
            raw=data,
            problem_prefix=data["problem_prefix"].lower(),
            domain_name=self.domain.domain_name,
            objects_pools=objects,
            object_types=self.object_types,
            predicates_pools=predicates,
            constant_initial_state=const_init_text,
            constant_goal_state=const_goal_text,
            constant_init=const_init,
            constant_goal=const_goal,
            init_state=init_state,
            goal_state=goal_state,
            structures=structures,
            allow_trivial=bool(constraints.get("allow_trivial", False)),
            require_solvable=bool(constraints.get("require_solvable", True)),
            domain=self.domain,
        )

    def _check_reserved(self) -> None:
        reserved = [("functions_pools", "functions_pools")]
        reserved += [(f"{s}.functions", s) for s in ("init_state", "goal_state")]
        for path, where in reserved:
            node = self.data.get(where) if "." in path else self.data
            if isinstance(node, dict) and path.rsplit(".", 1)[-1] in node:
                raise self.error("numeric fluents ('functions') are not supported yet", path)

    # objects

    def _object_pools(self) -> dict[str, ObjectPool]:
        pools: dict[str, ObjectPool] = {}
        declared: dict[str, tuple[str, str]] = {}  # object -> (type, pool)
        for name, spec in self.data["objects_pools"].items():
            pools[name] = self._object_pool(name, spec, pools)
            self._declare(pools[name], declared, "names" in spec)
        self.object_types = {obj: typ for obj, (typ, _) in declared.items()}
        return pools

    def _object_pool(self, name: str, spec: dict, pools: dict[str, ObjectPool]) -> ObjectPool:
        path = f"objects_pools.{name}"
        typ = spec["object_type"].lower()
        if typ not in self.domain.type_parents:
            known = ", ".join(t for t in self.domain.type_parents if t != "object")
            raise self.error(f"unknown type '{typ}' (the domain declares: {known})", f"{path}.object_type")
        count_of, count_add, count = None, (0, 0), None
        if isinstance(spec.get("count"), dict):
            count_of, count_add, count = self._relative_count(spec["count"], pools, f"{path}.count")
        if "names" in spec:
            names = [n.lower() for n in spec["names"]]
            count = count or _range(spec.get("count", len(names)))
            if count[1] > len(names):
                raise self.error(f"count {count[1]} is larger than the {len(names)} names given", f"{path}.count")
        else:
            count = count or _range(spec["count"])
            start, step = (int(x) for x in spec.get("name_pattern", (1, 1)))
            prefix = spec["name_prefix"].lower()
            names = [f"{prefix}{start + i * step}" for i in range(count[1])]
        if count[0] > count[1]:
            raise self.error(f"count range [{count[0]}, {count[1]}] has min > max", f"{path}.count")
        if len(set(names)) != len(names):
            raise self.error("the pool names the same object twice", path)
        return ObjectPool(
            name=name,
            object_type=typ,
            names=tuple(names[: count[1]]),
            count=count,
            mutex=bool(spec.get("mutex", False)),
            sequential=bool(spec.get("sequential", False)),
            ring=bool(spec.get("ring", True)),
            path=path,
            count_of=count_of,
            count_add=count_add,
        )

    def _declare(self, pool: ObjectPool, declared: dict[str, tuple[str, str]], named: bool) -> None:
        """Record each object's type; overlapping pools may give it a type and a subtype (the subtype wins)."""
        where = f"{pool.path}.names" if named else f"{pool.path}.name_prefix"
        typ = pool.object_type
        for obj in pool.names:
            if obj in self.domain.domain_constants:
                raise self.error(f"object '{obj}' is a constant of the domain", where)
            other_type, other_pool = declared.get(obj, (typ, pool.name))
            if self.domain.is_subtype(typ, other_type):
                declared[obj] = (typ, pool.name)  # the most specific type is the one declared
            elif not self.domain.is_subtype(other_type, typ):
                raise self.error(f"object '{obj}' has type {typ} here but {other_type} in pool '{other_pool}'", where)

    def _relative_count(self, spec: dict, pools: dict[str, ObjectPool], path: str) -> tuple[str, tuple[int, int]]:
        """``{"pool": other, "add": k or [lo, hi]}``: the other pool's size plus ``k`` (a range is drawn)."""
        other = pools.get(spec["pool"])
        if other is None:
            raise self.error(
                f"count follows pool '{spec['pool']}', which is not declared before this pool", f"{path}.pool"
            )
        add = _range(spec.get("add", 0))
        if add[0] > add[1]:
            raise self.error(f"add range [{add[0]}, {add[1]}] has min > max", f"{path}.add")
        low = other.count[0] + add[0]
        if low < 0:
            raise self.error(f"the pool may get {low} objects", f"{path}.add")
        return other.name, add, (low, other.count[1] + add[1])

    # predicates

    def _predicate_pools(self, objects: dict[str, ObjectPool]) -> dict[str, PredicatePool]:
        result: dict[str, PredicatePool] = {}
        for pool_name, preds in self.data.get("predicates_pools", {}).items():
            specs = []
            for pred, spec in preds.items():
                path = f"predicates_pools.{pool_name}.{pred}"
                specs.append(self._predicate(pred.lower(), spec, path, objects))
            result[pool_name] = PredicatePool(pool_name, tuple(specs))
            self._check_tags(result[pool_name], objects)
        return result

    def _predicate(self, pred: str, spec: dict, path: str, objects: dict[str, ObjectPool]) -> PredicateSpec:
        if pred not in self.domain.predicates:
            known = ", ".join(self.domain.predicates)
            raise self.error(f"unknown predicate '{pred}' (the domain has: {known})", path)
        types = self.domain.predicates[pred]
        if len(spec["args"]) != len(types):
            raise self.error(f"'{pred}' takes {len(types)} argument(s), got {len(spec['args'])}", f"{path}.args")
        count = _range(spec.get("count", 1))
        if count[0] > count[1]:
            raise self.error(f"count range [{count[0]}, {count[1]}] has min > max", f"{path}.count")
        args = []
        for i, (text, want) in enumerate(zip(spec["args"], types)):
            arg_path = f"{path}.args[{i}]"
            match = _ARG.match(text)
            if not match:
                what = "a bad sync tag" if "$" in text else "not an object-pool reference"
                raise self.error(f"'{text}' is {what} (write pool, pool$tag, pool$tag+k or pool$tag-k)", arg_path)
            pool = objects.get(match.group("pool"))
            if pool is None:
                raise self.error(
                    f"unknown object pool '{match.group('pool')}' (declared: {', '.join(objects)})", arg_path
                )
            if not self.domain.is_subtype(pool.object_type, want):
                raise self.error(
                    f"pool '{pool.name}' holds objects of type {pool.object_type}, but argument {i + 1} of "
                    f"'{pred}' must be of type {want}",
                    arg_path,
                )
            if pool.count[0] == 0 and count[1] > 0:
                raise self.error(f"pool '{pool.name}' may hold no objects (count min 0) but is drawn here", arg_path)
            offset = int(match.group("offset") or 0)
            args.append(ArgRef(pool.name, match.group("tag"), offset, arg_path))
        return PredicateSpec(pred, count, tuple(args), float(spec.get("probability", 1.0)), path)

    def _check_tags(self, pool: PredicatePool, objects: dict[str, ObjectPool]) -> None:
        """A sync tag on a non-ring pool must fit its span of shifted indices into the pool."""
        for tag, per_pool in tag_offsets(pool, objects, {s.path: s.count[1] for s in pool.predicates}).items():
            for obj_pool, (offsets, ref) in per_pool.items():
                op = objects[obj_pool]
                width = max(offsets) - min(offsets) + 1
                if not op.ring and width > op.count[0]:
                    raise self.error(
                        f"sync tag '{tag}' spans {width} consecutive objects of pool '{obj_pool}', which is not a "
                        f"ring and may hold only {op.count[0]}",
                        ref,
                    )

    # init_state / goal_state

    def _state(self, key: str, pools: dict[str, PredicatePool], structures: tuple[Structure, ...]) -> StateSpec:
        known = {s.name for s in structures}
        listed = self.data.get(key, {}).get("structures", [])
        for i, name in enumerate(listed):
            if name not in known:
                raise self.error(
                    f"unknown structure '{name}' (declared: {', '.join(known) or 'none'})", f"{key}.structures[{i}]"
                )
        spec = self.data.get(key, {}).get("predicates", {})
        base = f"{key}.predicates"
        for i, name in enumerate(spec.get("pools", [])):
            if name not in pools:
                raise self.error(f"unknown predicate pool '{name}'", f"{base}.pools[{i}]")
        groups = spec.get("mutex_pools", [])
        probs = spec.get("mutex_prob", [])
        if len(probs) > len(groups):
            raise self.error(
                f"{len(probs)} probability lists for {len(groups)} mutex group(s)", f"{base}.mutex_prob[{len(groups)}]"
            )
        compiled = []
        for g, group in enumerate(groups):
            for i, name in enumerate(group):
                if name not in pools:
                    raise self.error(f"unknown predicate pool '{name}'", f"{base}.mutex_pools[{g}][{i}]")
            weights = probs[g] if g < len(probs) and probs[g] else [1.0 / len(group)] * len(group)
            if len(weights) != len(group):
                raise self.error(
                    f"{len(weights)} probabilities for a group of {len(group)} pools", f"{base}.mutex_prob[{g}]"
                )
            if abs(sum(weights) - 1.0) > 1e-6:
                raise self.error(f"probabilities sum to {sum(weights):g}, not 1", f"{base}.mutex_prob[{g}]")
            compiled.append((tuple(group), tuple(float(w) for w in weights)))
        return StateSpec(tuple(spec.get("pools", [])), tuple(compiled), tuple(listed))

    def _check_capacity(
        self,
        objects: dict[str, ObjectPool],
        predicates: dict[str, PredicatePool],
        init_state: StateSpec,
        goal_state: StateSpec,
    ) -> None:
        """A mutex object pool must hold enough objects for the most draws one problem can make.

        Mutex is per problem, so init and goal add up; of a mutex group the member
        drawing most from the pool counts.
        """
        totals: dict[str, int] = {}
        for state in (init_state, goal_state):
            demands = [_draws(predicates[p], objects) for p in state.pools]
            for group, _ in state.mutex_groups:
                members = [_draws(predicates[p], objects) for p in group]
                worst: dict[str, tuple[int, str]] = {}
                for member in members:
                    for obj_pool, (n, ref) in member.items():
                        if n > worst.get(obj_pool, (0, ""))[0]:
                            worst[obj_pool] = (n, ref)
                demands.append(worst)
            for demand in demands:
                for obj_pool, (n, ref) in demand.items():
                    totals[obj_pool] = totals.get(obj_pool, 0) + n
                    size = objects[obj_pool].count[0]
                    if totals[obj_pool] > size:
                        raise self.error(
                            f"mutex pool '{obj_pool}' may hold only {size} object(s), but one problem can draw "
                            f"{totals[obj_pool]} of them",
                            ref,
                        )

    # constant PDDL text

    def _constants(
        self, objects: dict[str, ObjectPool], init_text: str, goal_text: str
    ) -> tuple[tuple[GroundAtom, ...], tuple[Formula, ...]]:
        """Parse the constant facts with the real PDDL loader, so types and arities are checked too."""
        declared = self.object_types
        always: set[str] = set()
        for pool in objects.values():
            always.update(pool.names[: pool.count[0]])
        for key, text in (("constant_initial_state", init_text), ("constant_goal_state", goal_text)):
            _check_balanced(text, self.file, key)
        by_type: dict[str, list[str]] = {}
        for obj, typ in declared.items():
            by_type.setdefault(typ, []).append(obj)
        object_text = " ".join(f"{' '.join(objs)} - {typ}" for typ, objs in by_type.items())
        head = f"(define (problem dpgc-check) (:domain {self.domain.domain_name}) (:objects {object_text})"
        init_task = self._probe(f"{head} (:init\n{init_text}\n) (:goal (and)))", "constant_initial_state")
        goal_task = self._probe(f"{head} (:init) (:goal (and\n{goal_text}\n)))", "constant_goal_state")
        init_atoms = tuple(sorted(init_task.init))
        for atom in init_atoms:
            self._check_always(atom[1:], always, objects, "constant_initial_state")
        goal_parts = tuple(conjuncts(goal_task.goal))
        for part in goal_parts:
            self._check_always(_formula_objects(part), always, objects, "constant_goal_state")
        return init_atoms, goal_parts

    def _probe(self, text: str, key: str) -> Task:
        try:
            return parse_task(self.domain.domain_text, text, domain_file=self.domain.domain_file)
        except PDDLError as exc:
            where = f"line {exc.line - 1}, column {exc.column}: " if exc.line and exc.line > 1 else ""
            raise self.error(f"{where}{exc.message}", key) from None

    def _check_always(self, names, always: set[str], objects: dict[str, ObjectPool], key: str) -> None:
        for name in names:
            if name in always or name in self.domain.domain_constants:
                continue
            pools = [p.name for p in objects.values() if name in p.names]
            raise self.error(
                f"'{name}' is not declared in every problem (pool '{pools[0]}' may hold fewer objects)", key
            )


class _StructureCompiler:
    """Checks the ``structures`` entries against the pools, earlier structures and the domain's predicates."""

    def __init__(self, owner: DPGCCompiler, objects: dict[str, ObjectPool]) -> None:
        self.owner = owner
        self.domain = owner.domain
        self.pool_types = {name: (pool.object_type,) for name, pool in objects.items()}  # derived pools: several
        self.partitions: dict[str, tuple[str, ...]] = {}  # partition structure -> its items' types

    def compile(self, entries: dict) -> tuple[Structure, ...]:
        return tuple(self._structure(name, spec, f"structures.{name}") for name, spec in entries.items())

    def _structure(self, name: str, spec: dict, path: str) -> Structure:
        kind = SAMPLERS[spec["sampler"]]
        params = {k: v for k, v in spec.items() if k not in ("sampler", "description")}
        for key in kind.pool_params:
            if key in params:
                self._types(params[key], f"{path}.{key}")
        if kind.uses_partition and params["partition"] not in self.partitions:
            known = ", ".join(self.partitions) or "none"
            raise self.owner.error(
                f"'{params['partition']}' is not a partition structure declared before this one (declared: {known})",
                f"{path}.partition",
            )
        for key, sources in kind.arguments.items():
            if key in params:
                params[key] = params[key].lower()
                self._check_predicate(params[key], sources, params, f"{path}.{key}")
        if spec["sampler"] == "partition":
            self.partitions[name] = self._types(params["items"], f"{path}.items")
        if kind.defines_pool:
            self._define_pool(kind, params, f"{path}.{kind.defines_pool}")
        return Structure(name, spec["sampler"], params, path)

    def _define_pool(self, kind: SamplerKind, params: dict, path: str) -> None:
        pool = params[kind.defines_pool]
        if pool in self.pool_types:
            raise self.owner.error(f"pool '{pool}' is already declared", path)
        self.pool_types[pool] = self.partitions[params["partition"]]  # picked from the items: any of their types

    def _types(self, pools: str | list[str], path: str) -> tuple[str, ...]:
        """The object types of the pools a parameter names (every pool must be declared by now)."""
        names = [pools] if isinstance(pools, str) else pools
        for i, pool in enumerate(names):
            if pool not in self.pool_types:
                where = path if isinstance(pools, str) else f"{path}[{i}]"
                known = ", ".join(self.pool_types)
                raise self.owner.error(f"unknown object pool '{pool}' (declared before here: {known})", where)
        return tuple(typ for pool in names for typ in self.pool_types[pool])

    def _check_predicate(self, pred: str, sources: tuple[str, ...], params: dict, path: str) -> None:
        if pred not in self.domain.predicates:
            raise self.owner.error(
                f"unknown predicate '{pred}' (the domain has: {', '.join(self.domain.predicates)})", path
            )
        want = self.domain.predicates[pred]
        if len(want) != len(sources):
            raise self.owner.error(f"'{pred}' takes {len(want)} argument(s), this sampler gives {len(sources)}", path)
        for i, (source, typ) in enumerate(zip(sources, want)):
            if source == "partition":
                types = self.partitions[params["partition"]]
            else:
                types = self._types(params[source], f"{path.rsplit('.', 1)[0]}.{source}")
            bad = next((t for t in types if not self.domain.is_subtype(t, typ)), None)
            if bad is not None:
                raise self.owner.error(
                    f"argument {i + 1} of '{pred}' must be of type {typ}, but '{source}' holds objects of type {bad}",
                    path,
                )


def _formula_objects(formula: Formula) -> list[str]:
    """Object names a constant goal formula mentions (variables excluded)."""
    if isinstance(formula, Atom):
        return [a for a in formula.args if not is_variable(a)]
    if isinstance(formula, Equals):
        return [a for a in (formula.left, formula.right) if not is_variable(a)]
    if isinstance(formula, Not):
        return _formula_objects(formula.arg)
    if isinstance(formula, Quantified):
        return _formula_objects(formula.body)
    return [name for part in formula.parts for name in _formula_objects(part)]


def _check_balanced(text: str, file: str, key: str) -> None:
    """Constant text is pasted into the problem, so a stray parenthesis would change its structure."""
    depth = 0
    line, column = 1, 0
    for ch in re.sub(r";[^\n]*", lambda m: " " * len(m.group()), text):
        column += 1
        if ch == "\n":
            line, column = line + 1, 0
        elif ch == "(":
            depth += 1
        elif ch == ")":
            depth -= 1
            if depth < 0:
                raise ConfigError(f"line {line}, column {column}: unbalanced ')'", file=file, json_path=key)
    if depth:
        raise ConfigError(f"{depth} unclosed '(' in the PDDL text", file=file, json_path=key)


def _draws(pool: PredicatePool, objects: dict[str, ObjectPool]) -> dict[str, tuple[int, str]]:
    """The most distinct objects one instantiation of ``pool`` takes from each mutex object pool."""
    result: dict[str, tuple[int, str]] = {}
    for spec in pool.predicates:
        for ref in spec.args:
            if ref.tag is None and objects[ref.pool].mutex:
                n, first = result.get(ref.pool, (0, ref.path))
                result[ref.pool] = (n + spec.count[1], first if n else ref.path)
    counts = {s.path: s.count[1] for s in pool.predicates}
    for per_pool in tag_offsets(pool, objects, counts).values():
        for obj_pool, (offsets, ref) in per_pool.items():
            if objects[obj_pool].mutex:
                n, first = result.get(obj_pool, (0, ref))
                result[obj_pool] = (n + len(offsets), first if n else ref)
    return result
