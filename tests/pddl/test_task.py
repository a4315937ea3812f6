"""Loading PDDL into a Task: supported features, quirks of real files, and precise errors."""

from __future__ import annotations

import warnings
from pathlib import Path

import pytest
from hypothesis import HealthCheck, event, example, given, settings
from hypothesis import strategies as st

from gideon_cd.errors import GideonError, PDDLError, UnsupportedRequirementError
from gideon_cd.pddl.logic import TRUE, And, Atom, Equals, Not, Or, Quantified
from gideon_cd.pddl.problem_reader import read_problem
from gideon_cd.pddl.source import Source
from gideon_cd.pddl.task import Domain, Task, load_task, parse_task
from tests.helpers.paths import CORE_FIXTURES

FIXTURES = CORE_FIXTURES
BLOCKS_FILE = FIXTURES / "blocks.pddl"
BLOCKS_P1_FILE = FIXTURES / "blocks-p1.pddl"
BLOCKS = BLOCKS_FILE.read_text()
BLOCKS_P1 = BLOCKS_P1_FILE.read_text()
JB = FIXTURES / "joint_bar"

TASK_FIELDS = ("domain_name", "problem_name", "type_parents", "objects", "domain_constants", "predicates")
TASK_FIELDS += ("actions", "init", "goal")


def same_task(a: Task, b: Task) -> bool:
    return all(getattr(a, f) == getattr(b, f) for f in TASK_FIELDS) and list(a.objects) == list(b.objects)


def load_error(tmp_path: Path, domain: str, problem: str) -> GideonError:
    """Write both texts to files and return the error loading them raises."""
    (tmp_path / "d.pddl").write_text(domain)
    (tmp_path / "p.pddl").write_text(problem)
    with pytest.raises(PDDLError) as info:
        load_task(tmp_path / "d.pddl", tmp_path / "p.pddl")
    return info.value


def test_loads_typed_blocks() -> None:
    task = load_task(FIXTURES / "blocks.pddl", FIXTURES / "blocks-p1.pddl")
    assert task.domain_name == "blocks" and task.problem_name == "blocks-p1"
    assert task.objects == {"a": "block", "b": "block", "t": "table"}
    assert task.predicates == {"on": ("block", "block"), "clear": ("block",), "ontable": ("block", "table")}
    assert task.init == {("clear", "a"), ("clear", "b"), ("ontable", "a", "t"), ("ontable", "b", "t")}
    assert task.goal == Atom("on", ("a", "b"))
    (stack,) = task.actions
    assert stack.parameters == (("?x", "block"), ("?y", "block"))
    assert stack.precondition == And((Atom("clear", ("?x",)), Atom("clear", ("?y",)), Not(Equals("?x", "?y"))))
    assert task.domain_file == str(FIXTURES / "blocks.pddl")


# --- bad input: one error family, with file, line and column -----------------------------------

DOMAIN_ERRORS = [
    # (replace, with, line, column, token at that place, message part)
    ("(clear ?y) (not", "(clear ?y (not", 8, 46, "not", "syntax error"),
    ("(not (clear ?y))", "(not (free ?y))", 9, 35, "free", "undeclared predicate 'free'"),
    ("?y - block) (clear", "?y - blok) (clear", 5, 36, "blok", "undeclared type 'blok'"),
    ("(on ?x ?y)", "(on ?x)", 9, 18, "(on ?x)", "'on' takes 2 argument(s), got 1"),
    ("(?x ?y - block)", "(?x - block ?y - table)", 8, 35, "(clear ?y)", "'?y' is of type table"),
    ("(not (clear ?y))", "(not (clear c))", 9, 41, "c)", "undeclared object 'c'"),
    ("(clear ?x - block)", "(clear ?x - (either block table))", 5, 56, "either", "'either' types are not supported"),
]


@pytest.mark.parametrize("old,new,line,column,token,message", DOMAIN_ERRORS)
def test_domain_errors_are_located(tmp_path, old, new, line, column, token, message) -> None:
    text = BLOCKS.replace(old, new)
    err = load_error(tmp_path, text, BLOCKS_P1)
    assert (err.file, err.line, err.column) == (str(tmp_path / "d.pddl"), line, column)
    assert message in err.message
    assert text.splitlines()[line - 1][column - 1 :].startswith(token)
    assert str(err).startswith(f"{tmp_path / 'd.pddl'}:{line}:{column}: ") and "\n" not in str(err)


PROBLEM_ERRORS = [
    ("(clear b)", "(clear b", 4, 29, "(ontable a t)", "syntax error"),
    ("(clear b)", "(free b)", 4, 21, "free", "undeclared predicate 'free'"),
    ("(ontable b t)", "(ontable c t)", 4, 53, "c t", "undeclared object 'c'"),
    ("t - table", "t - tabel", 3, 29, "tabel", "undeclared type 'tabel'"),
    ("(clear b)", "(clear b a)", 4, 20, "(clear b a)", "'clear' takes 1 argument(s), got 2"),
    ("(ontable b t)", "(ontable b a)", 4, 44, "(ontable b a)", "argument 2 of 'ontable' must be of type table"),
    ("(on a b)", "(on a zz)", 5, 16, "zz", "undeclared object 'zz'"),
]


@pytest.mark.parametrize("old,new,line,column,token,message", PROBLEM_ERRORS)
def test_problem_errors_are_located(tmp_path, old, new, line, column, token, message) -> None:
    text = BLOCKS_P1.replace(old, new)
    parse_task(BLOCKS, BLOCKS_P1)  # the domain is cached: errors must still come out located
    err = load_error(tmp_path, BLOCKS, text)
    assert (err.file, err.line, err.column) == (str(tmp_path / "p.pddl"), line, column)
    assert message in err.message
    assert text.splitlines()[line - 1][column - 1 :].startswith(token)


@pytest.mark.parametrize(
    "content,message",
    [(b"", "problem is empty"), (b"  \n; only a comment\n", "problem is empty"), (b"\x00\x01(define", "binary")],
)
def test_empty_and_binary_files(tmp_path, content, message) -> None:
    (tmp_path / "p.pddl").write_bytes(content)
    with pytest.raises(PDDLError, match=message) as info:
        load_task(FIXTURES / "blocks.pddl", tmp_path / "p.pddl")
    assert info.value.file == str(tmp_path / "p.pddl")


def test_empty_text_and_non_utf8(tmp_path) -> None:
    with pytest.raises(PDDLError, match="problem is empty"):
        parse_task(BLOCKS, "\n ; nothing\n")
    (tmp_path / "p.pddl").write_bytes(b"(define (problem \xff\xfe))")
    with pytest.raises(PDDLError, match="not UTF-8") as info:
        load_task(BLOCKS_FILE, tmp_path / "p.pddl")
    assert (info.value.line, info.value.column) == (1, 18)


def test_missing_file_and_directory(tmp_path) -> None:
    with pytest.raises(PDDLError, match="domain file not found") as info:
        load_task(tmp_path / "nope.pddl", BLOCKS_P1_FILE)
    assert info.value.file == str(tmp_path / "nope.pddl")
    with pytest.raises(PDDLError, match="directory"):
        load_task(BLOCKS_FILE, tmp_path)


# --- what real files contain --------------------------------------------------------------------


def test_letter_case_is_ignored() -> None:
    lower = parse_task(BLOCKS, BLOCKS_P1)
    assert same_task(parse_task(BLOCKS.upper(), BLOCKS_P1.upper()), lower)
    assert same_task(parse_task(BLOCKS.title(), BLOCKS_P1.swapcase(), cache=False), lower)


def test_comments_anywhere() -> None:
    domain = BLOCKS.replace("(clear ?x) (clear ?y)", "(clear ?x) ; (broken (\n (clear ?y)")
    problem = BLOCKS_P1.replace("(:init", "; (:init nothing)\n  (:init ;; facts (\n")
    assert same_task(parse_task(domain, problem), parse_task(BLOCKS, BLOCKS_P1))


def test_unspaced_type_dash() -> None:
    """``?j -joint`` (as in the reference NO-MACRO domain) and ``a -block`` both parse."""
    task = load_task(JB / "no-macro" / "domain.pddl", JB / "no-macro" / "00001.pddl")
    assert "?j -joint" in task.domain_text
    assert task.predicates["affected"] == ("joint", "link", "joint")
    problem = BLOCKS_P1.replace("a b - block t - table", "a b -block t -table")
    assert same_task(parse_task(BLOCKS.replace("?y - block)", "?y -block)"), problem), parse_task(BLOCKS, BLOCKS_P1))


def test_domain_name_mismatch_warns_but_loads(tmp_path) -> None:
    (tmp_path / "p.pddl").write_text(BLOCKS_P1.replace("(:domain blocks)", "(:domain Tower)"))
    with pytest.warns(UserWarning, match=r"\(:domain tower\) but the domain is named blocks") as record:
        task = load_task(BLOCKS_FILE, tmp_path / "p.pddl")
    assert task.domain_name == "blocks" and task.init == parse_task(BLOCKS, BLOCKS_P1).init
    assert str(record[0].message).startswith(f"{tmp_path / 'p.pddl'}:2:12: ")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        load_task(JB / "no-macro" / "domain.pddl", JB / "no-macro" / "00001.pddl")


@pytest.mark.parametrize(
    "declared,named",
    [
        (":numeric-fluents", ":numeric-fluents"),
        (":fluents", ":numeric-fluents"),
        (":durative-actions", ":durative-actions"),
        (":derived-predicates", ":derived-predicates"),
    ],
)
def test_unsupported_requirements_are_named(declared, named) -> None:
    domain = BLOCKS.replace(":typing)", f":typing {declared})")
    with pytest.raises(UnsupportedRequirementError, match=named) as info:
        parse_task(domain, BLOCKS_P1)
    assert (info.value.line, info.value.column) == (3, 34)


@pytest.mark.parametrize(
    "construct,named",
    [
        ("(:functions (weight ?x - block) - number)", ":numeric-fluents"),
        ("(:derived (above ?x ?y - block) (on ?x ?y))", ":derived-predicates"),
        ("(:durative-action wait :parameters () :duration (= ?duration 1) :condition () :effect ())", ":durative"),
    ],
)
def test_unsupported_constructs_without_requirement(construct, named) -> None:
    domain = BLOCKS.replace("  (:action stack", f"  {construct}\n  (:action stack")
    with pytest.raises(UnsupportedRequirementError, match=named) as info:
        parse_task(domain, BLOCKS_P1)
    assert (info.value.line, info.value.column) == (6, 3)


def test_unknown_requirement() -> None:
    with pytest.raises(PDDLError, match="unknown requirement :teleport"):
        parse_task(BLOCKS.replace(":typing)", ":typing :teleport)"), BLOCKS_P1)


# --- the ADL fixture: every supported construct compiles ----------------------------------------


@pytest.fixture(scope="module")
def adl() -> Task:
    return load_task(FIXTURES / "adl.pddl", FIXTURES / "adl-p1.pddl")


def test_type_hierarchy_and_constants(adl: Task) -> None:
    assert adl.type_parents == {
        "object": None,
        "room": "object",
        "item": "object",
        "key": "item",
        "box": "item",
        "gold-key": "key",
    }
    assert adl.domain_constants == {"hall", "master"}
    assert adl.objects["master"] == "gold-key"
    assert adl.is_subtype("gold-key", "item") and not adl.is_subtype("box", "key")
    assert set(adl.objects_of("key")) == {"master", "k1"}
    assert set(adl.objects_of("item")) == {"master", "k1", "crate"}
    assert set(adl.objects_of("object")) == set(adl.objects)


def test_formulas_compile(adl: Task) -> None:
    move = adl.action_by_name["move"]
    holding_key = And((Atom("holding", ("?k",)), Atom("opens", ("?k", "?to"))))
    assert move.precondition.parts[3] == Or(
        (Not(Atom("locked", ("?to",))), Quantified("exists", (("?k", "key"),), holding_key))
    )
    pick = adl.action_by_name["pick"]  # imply becomes (or (not a) b); a constant appears in it
    assert pick.precondition.parts[3] == Or((Not(Atom("locked", ("?r",))), Atom("holding", ("master",))))
    light = adl.action_by_name["light"]
    assert light.precondition.parts[1].kind == "forall"
    drop = adl.action_by_name["drop-all"]  # nested forall/when flatten into variables + condition
    inner = drop.effects[1]
    assert inner.variables == (("?i", "item"), ("?b", "box"))
    assert inner.adds == (Atom("inside", ("?i", "?b")),)
    assert Not(Equals("?b", "?i")) in inner.condition.parts


def test_sibling_foralls_over_one_condition_compile_as_one_group() -> None:
    """UP's PDDLWriter writes one ``forall``/``when`` per literal: the split effect must compile alike."""
    cond = "(and (on ?x ?y) (clear ?x))"
    whole = f"(forall (?x ?y - block) (when {cond} (and (ontable ?x) (not (on ?x ?y)))))"
    split = (
        f"(forall (?x ?y - block) (when {cond} (ontable ?x)))(forall (?x ?y - block) (when {cond} (not (on ?x ?y))))"
    )
    domain = (
        "(define (domain sweep) (:requirements :typing :conditional-effects)"
        " (:types block) (:predicates (on ?x ?y - block) (clear ?x - block) (ontable ?x - block) (done))"
        " (:action sweep :parameters () :precondition (and) :effect (and (done) EFFECT)))"
    )
    problem = "(define (problem p) (:domain sweep) (:objects a b - block) (:init (on a b) (clear a)) (:goal (done)))"
    original = parse_task(domain.replace("EFFECT", whole), problem).action_by_name["sweep"]
    copy = parse_task(domain.replace("EFFECT", split), problem).action_by_name["sweep"]
    assert copy == original and len(original.effects) == 2


def test_goal_is_an_arbitrary_formula(adl: Task) -> None:
    exists, forall, either, negated = adl.goal.parts
    assert isinstance(exists, Quantified) and exists.kind == "exists"
    assert forall == Quantified("forall", (("?r", "room"),), Or((Not(Atom("locked", ("?r",))), Atom("lit", ("?r",)))))
    assert either == Or((Atom("robot-at", ("vault",)), Atom("robot-at", ("hall",))))
    assert negated == Not(Atom("holding", ("k1",)))
    assert parse_task(BLOCKS, BLOCKS_P1.replace("(on a b)", "(and)")).goal == TRUE


# --- the fast problem reader agrees with tarski ---------------------------------------------------


def problem_pairs(reference: Path | None = None) -> list[tuple[Path, Path]]:
    pairs = [(FIXTURES / "blocks.pddl", FIXTURES / "blocks-p1.pddl"), (FIXTURES / "adl.pddl", FIXTURES / "adl-p1.pddl")]
    pairs += [
        (FIXTURES.parent / "costs" / "domain.pddl", FIXTURES.parent / "costs" / f"{p}.pddl") for p in ("p1", "p2")
    ]
    pairs += [(JB / "no-macro" / "domain.pddl", p) for p in sorted((JB / "no-macro").glob("0*.pddl"))]
    pairs += [(JB / "macro" / "domain.pddl", p) for p in sorted((JB / "macro").glob("0*.pddl"))]
    return pairs


def test_fast_reader_matches_tarski_on_fixtures() -> None:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        for domain, problem in problem_pairs():
            slow = load_task(domain, problem, cache=False)
            load_task(domain, problem)  # fills the cache
            fast = load_task(domain, problem)
            assert same_task(fast, slow), problem
            assert fast.problem_file == str(problem) and fast.domain_file == str(domain)
            parts = read_problem(Source.from_file(problem, "problem"), slow.domain)
            assert parts is not None, f"fast reader fell back on {problem}"


def test_fast_reader_matches_tarski_on_reference(reference_dir: Path) -> None:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        for domain, folder in (("domain_m_0.pddl", "no-macro"), ("domain_m_25_B.pddl", "macro")):
            problems = sorted((reference_dir / folder / "problems").glob("*.pddl"))
            assert len(problems) == 100
            for problem in problems[::10]:
                slow = load_task(reference_dir / "domains" / domain, problem, cache=False)
                load_task(reference_dir / "domains" / domain, problem)
                assert same_task(load_task(reference_dir / "domains" / domain, problem), slow)


@pytest.mark.parametrize(
    "old,new",
    [
        ("a b - block t - table", "t - table b a - block"),  # declaration order
        ("a b - block t - table", "a b - block t - table extra"),  # untyped object
        ("(on a b)", "(and (on a b))"),
        ("(on a b)", "(and (and (on a b)) (not (= a b)))"),
        ("(on a b)", "(forall (?x ?y - block) (imply (on ?x ?y) (exists (?t - table) (ontable ?y ?t))))"),
        ("(on a b)", "(exists (?x) (clear ?x))"),  # wrong type for a variable: tarski's error
        ("(:init", "(:init (= a b)"),
        ("a b - block", "a b a - block"),  # duplicate object
        ("a b - block", "a b block - block"),  # object named like a type
        ("a b - block", "a b define - block"),  # keywords of tarski's grammar
        ("a b - block", "a b number - block"),
        ("a b - block", "a b int - block"),
        ("a b - block", "a b stack - block"),  # an object may share an action's name
    ],
)
def test_fast_reader_agrees_or_falls_back(old, new) -> None:
    problem = BLOCKS_P1.replace(old, new)
    try:
        slow = parse_task(BLOCKS, problem, cache=False)
    except GideonError as exc:
        parse_task(BLOCKS, BLOCKS_P1)
        with pytest.raises(GideonError) as info:
            parse_task(BLOCKS, problem)
        assert str(info.value) == str(exc)
        return
    parse_task(BLOCKS, BLOCKS_P1)
    assert same_task(parse_task(BLOCKS, problem), slow)


# --- robustness: truncated and mutated inputs never give anything but a GideonError -------------

TEXTS = [BLOCKS, (FIXTURES / "adl.pddl").read_text()]
PROBLEMS = [BLOCKS_P1, (FIXTURES / "adl-p1.pddl").read_text()]


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    which=st.integers(0, 1),
    cut=st.floats(0, 1),
    problem_side=st.booleans(),
    mutation=st.sampled_from(["cut", "drop-paren", "dup-paren", "swap"]),
)
def test_truncated_and_mutated_inputs(which, cut, problem_side, mutation) -> None:
    domain, problem = TEXTS[which], PROBLEMS[which]
    text = problem if problem_side else domain
    at = int(cut * len(text))
    if mutation == "cut":
        text = text[:at]
    elif mutation == "drop-paren":
        i = text.find(")", at)
        text = text if i < 0 else text[:i] + text[i + 1 :]
    elif mutation == "dup-paren":
        text = text[:at] + "(" + text[at:]
    else:
        words = text[at:].split(maxsplit=2)
        if len(words) >= 2:
            text = text[:at] + text[at:].replace(words[0], words[1], 1)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            parse_task(domain, text) if problem_side else parse_task(text, problem)
    except GideonError as exc:
        assert "\n" not in str(exc)


NAMES = st.sampled_from(["a", "b", "c", "t", "u", "x-1", "block", "Q"])
TYPES = st.sampled_from(["block", "table", "object", "tabel", ""])
BLOCKISH = st.sampled_from(["block", "block", "block", "table", "object", ""])
PREDICATES = st.sampled_from(["on", "clear", "ontable", "free", "="])
RANDOM_ATOMS = st.builds(
    lambda pred, args: "(" + " ".join([pred, *args]) + ")",
    PREDICATES,
    st.lists(st.one_of(NAMES, st.sampled_from(["?v", "?w"])), max_size=3),
)
GOOD_GROUND = st.sampled_from(["(clear a)", "(clear b)", "(on a b)", "(on b a)", "(ontable a t)", "(= a b)"])
GOOD_LIFTED = st.sampled_from(["(clear ?v)", "(on ?v ?w)", "(ontable ?v t)", "(= ?v ?w)", "(on ?v a)"])
# Mostly well-formed atoms, sometimes anything: both the fast path and tarski's errors get exercised.
ATOMS = st.one_of(GOOD_GROUND, GOOD_LIFTED, GOOD_GROUND, GOOD_LIFTED, RANDOM_ATOMS)
GROUND_ATOMS = st.one_of(
    GOOD_GROUND,
    GOOD_GROUND,
    GOOD_GROUND,
    st.builds(lambda pred, args: "(" + " ".join([pred, *args]) + ")", PREDICATES, st.lists(NAMES, max_size=3)),
)
FORMULAS = st.recursive(
    ATOMS,
    lambda inner: st.one_of(
        st.lists(inner, max_size=3).map(lambda fs: "(and " + " ".join(fs) + ")"),
        st.lists(inner, min_size=1, max_size=3).map(lambda fs: "(or " + " ".join(fs) + ")"),
        inner.map(lambda f: f"(not {f})"),
        st.tuples(inner, inner).map(lambda fs: f"(imply {fs[0]} {fs[1]})"),
        st.tuples(st.sampled_from(["exists", "forall"]), st.sampled_from(["?v", "?w", "?v ?w"]), BLOCKISH, inner).map(
            lambda q: f"({q[0]} ({q[1]}{' - ' + q[2] if q[2] else ''}) {q[3]})"
        ),
    ),
    max_leaves=6,
)


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    objects=st.lists(st.tuples(st.lists(NAMES, min_size=1, max_size=3), TYPES), max_size=2),
    init=st.lists(GROUND_ATOMS, max_size=5),
    goal=FORMULAS,
)
@example(objects=[], init=[], goal="(not (or (clear a)))")  # found by this test: tarski refuses one-part or
def test_fast_reader_equals_tarski_on_random_problems(objects, init, goal) -> None:
    """Random (often wrong) problems: the cached fast path gives tarski's task, or tarski's exact error."""
    groups = " ".join(" ".join(names) + (f" - {typ}" if typ else "") for names, typ in objects)
    groups = "a b - block t - table " + groups if len(objects) < 2 else groups  # mostly well-formed
    problem = f"(define (problem r) (:domain blocks) (:objects {groups}) (:init {' '.join(init)}) (:goal {goal}))"
    outcomes = []
    for cache in (False, True):
        try:
            outcomes.append(parse_task(BLOCKS, problem, cache=cache))
        except GideonError as exc:
            outcomes.append(str(exc))
    slow, fast = outcomes
    event("error" if isinstance(slow, str) else "loads")
    if isinstance(slow, str) or isinstance(fast, str):
        assert slow == fast
    else:
        assert same_task(fast, slow)


def bundled_examples() -> list[tuple[str, Path, Path]]:
    from gideon_cd.resources import bundled_domains, domain_path

    found = []
    for name in bundled_domains():
        for problem in sorted((domain_path(name).parent / "examples").glob("*.pddl")):
            found.append((name, domain_path(name), problem))
    return found


@pytest.mark.parametrize("name,domain,problem", bundled_examples(), ids=lambda x: getattr(x, "name", x))
def test_bundled_examples_load(name, domain, problem) -> None:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        task = load_task(domain, problem)
        assert same_task(task, load_task(domain, problem, cache=False))
    assert task.actions and task.objects


@pytest.mark.parametrize("name", sorted({name for name, _, _ in bundled_examples()}))
def test_truncated_bundled_domains_and_problems(name) -> None:
    """Every bundled domain and its first example, cut at a few places: a GideonError or a task."""
    _, domain, problem = next(x for x in bundled_examples() if x[0] == name)
    domain_text, problem_text = domain.read_text(), problem.read_text()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        for fraction in (0.1, 0.45, 0.8, 0.99):
            for cut_domain in (True, False):
                text = domain_text if cut_domain else problem_text
                cut = text[: int(len(text) * fraction)]
                try:
                    parse_task(cut, problem_text) if cut_domain else parse_task(domain_text, cut)
                except GideonError as exc:
                    assert "\n" not in str(exc)


# --- files and text are separate APIs --------------------------------------------------------------


def test_load_task_reads_files_and_parse_task_reads_text() -> None:
    from_files = load_task(BLOCKS_FILE, BLOCKS_P1_FILE)
    from_text = parse_task(BLOCKS, BLOCKS_P1)
    assert same_task(from_files, from_text)
    assert (from_files.domain_file, from_files.problem_file) == (str(BLOCKS_FILE), str(BLOCKS_P1_FILE))
    assert (from_text.domain_file, from_text.problem_file) == ("<domain>", "<problem>")
    named = parse_task(BLOCKS, BLOCKS_P1, domain_file="request.domain", problem_file="request.problem")
    assert (named.domain_file, named.problem_file) == ("request.domain", "request.problem")


def test_text_is_never_opened_and_a_path_is_never_parsed() -> None:
    # a path given as text is parsed as (bad) PDDL text: the file is never read
    with pytest.raises(PDDLError) as info:
        parse_task(str(BLOCKS_FILE), BLOCKS_P1)
    assert info.value.file == "<domain>"
    # PDDL text given as a path is a missing file, with a hint; it is never parsed
    with pytest.raises(PDDLError, match="this is text, not a path") as info:
        load_task(BLOCKS, BLOCKS_P1_FILE)
    assert info.value.file == "<domain>"
    # short text without parentheses or newlines, and very long text: still files, still missing
    for name in ("(clear a)"[1:-1], "x" * 5000):
        with pytest.raises(PDDLError, match="problem file not found"):
            load_task(BLOCKS_FILE, name)
    with pytest.raises(TypeError, match="load_task"):
        parse_task(BLOCKS_FILE, BLOCKS_P1)  # type: ignore[arg-type]


def test_errors_in_text_name_the_given_name() -> None:
    with pytest.raises(PDDLError) as info:
        parse_task(BLOCKS, BLOCKS_P1.replace("(clear b)", "(free b)"), problem_file="req.pddl")
    assert (info.value.file, info.value.line) == ("req.pddl", 4)


def test_domain_is_the_compiled_domain_half_shared_by_its_tasks() -> None:
    one = parse_task(BLOCKS, BLOCKS_P1)
    other = parse_task(BLOCKS, BLOCKS_P1.replace("(on a b)", "(on b a)"))
    assert isinstance(one.domain, Domain) and one.domain is other.domain  # compiled once, cached by text
    domain = one.domain
    assert (domain.name, domain.text) == ("blocks", BLOCKS)
    assert domain.predicates == one.predicates and domain.actions == one.actions
    assert domain.type_parents == {"object": None, "block": "object", "table": "object"}
    assert domain.constants == {} and domain.static_predicates == one.static_predicates == frozenset({"ontable"})
    assert domain.action_by_name["stack"] is one.action_by_name["stack"]


def test_concurrent_loads_leave_the_root_logger_alone() -> None:
    """Loading silences tarski with a filter on its records, never by changing a logger's level."""
    import logging
    import threading

    root = logging.getLogger()
    before = root.level
    root.setLevel(logging.INFO)
    try:
        failures: list[BaseException] = []

        def load_all() -> None:
            try:
                for _ in range(4):
                    parse_task(BLOCKS, BLOCKS_P1, cache=False)  # tarski parses every one
            except BaseException as exc:  # reported below
                failures.append(exc)

        threads = [threading.Thread(target=load_all) for _ in range(6)]
        for thread in threads:
            thread.start()
        for thread in threads:
            thread.join()
        assert not failures
        assert root.level == logging.INFO
    finally:
        root.setLevel(before)


def test_tarski_records_are_dropped_and_others_kept(caplog) -> None:
    import logging

    problem = BLOCKS_P1.replace("(:domain blocks)", "(:domain tower)")
    with caplog.at_level(logging.DEBUG), warnings.catch_warnings():
        warnings.simplefilter("ignore")
        parse_task(BLOCKS, problem, cache=False)  # tarski logs the domain-name mismatch as a warning
        parse_task(BLOCKS, problem, cache=False)  # installing the filter again changes nothing
        logging.getLogger().warning("ours")
    assert [r.getMessage() for r in caplog.records] == ["ours"]
    assert sum(type(f).__name__ == "_BelowError" for f in logging.getLogger().filters) == 1
