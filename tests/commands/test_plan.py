"""``gideon-cd plan``: streamed lines, JSON lines, summary on stderr, exit codes."""

from __future__ import annotations

import json

import pytest

from gideon_cd.cli import main
from gideon_cd.pddl.validate import validate
from gideon_cd.resources import domain_path, domains_dir
from tests.helpers.tiny_models import save_tiny

DOMAIN = str(domain_path("joint_bar"))
PROBLEM = str(domains_dir() / "joint_bar" / "examples" / "problem_00001.pddl")


@pytest.fixture(scope="module")
def model_dir(tmp_path_factory):
    return str(save_tiny(tmp_path_factory.mktemp("model") / "tiny", family="byte_bpe"))


def test_plan_prints_executable_lines_and_summary(model_dir, capsys, tmp_path):
    argv = ["plan", DOMAIN, PROBLEM, "--model", model_dir, "--max-steps", "3", "--temperature", "1"]
    code = main([*argv, "--fallback", "none"])
    out, err = capsys.readouterr()
    assert code == 1  # a random model does not reach the goal in 3 steps
    lines = out.splitlines()
    assert len(lines) == 3 and all(line.startswith("(") for line in lines)
    plan_file = tmp_path / "p.plan"
    plan_file.write_text(out)
    report = validate(DOMAIN, PROBLEM, plan_file)
    assert report.executable_steps == 3 and report.failure is None
    assert err.startswith("step-limit: 3 steps") and "first action" in err
    assert main(argv) == 0  # by default the h_FF search plans on where the walk ended: a whole plan streams
    out, err = capsys.readouterr()
    plan_file.write_text(out)
    assert validate(DOMAIN, PROBLEM, plan_file).valid and len(out.splitlines()) > 3
    assert err.startswith("solved: ") and "found by model+search" in err


def test_plan_help_names_the_default_time_limit_and_the_fallback(capsys):
    with pytest.raises(SystemExit):
        main(["plan", "--help"])
    out = " ".join(capsys.readouterr().out.split())
    assert "seconds the plan may take (default 60; 0: no limit)" in out
    assert "--fallback {builtin,none}" in out and "(default builtin; none: the model alone)" in out


def test_plan_json_lines(model_dir, capsys):
    code = main(["plan", DOMAIN, PROBLEM, "--model", model_dir, "--max-steps", "2", "--json", "--mode", "state"])
    out, _ = capsys.readouterr()
    records = [json.loads(line) for line in out.splitlines()]
    assert [r["type"] for r in records[:3]] == ["action", "action", "action"] and records[-1]["type"] == "result"
    assert records[-1]["status"] == "solved" and records[-1]["actions"] == [r["action"] for r in records[:-1]]
    assert records[-1]["found_by"] == "model+search" and records[-1]["search_steps"] == len(records) - 3
    assert code == 0


def test_plan_free_mode_runs(model_dir, capsys):
    code = main(["plan", DOMAIN, PROBLEM, "--model", model_dir, "--mode", "free", "--max-steps", "1"])
    _, err = capsys.readouterr()
    assert code == 1 and err.startswith("invalid")


@pytest.mark.parametrize(
    "args, message",
    [
        (["plan", DOMAIN, "missing.pddl", "--model", "x"], "file not found"),
        (["plan", DOMAIN, PROBLEM, "--model", "/nonexistent/model"], "model directory not found"),
        (["plan", DOMAIN, PROBLEM, "--max-steps", "-1"], "--max-steps"),
        (["plan", DOMAIN, DOMAIN, "--model", "x"], ""),
    ],
)
def test_bad_input_exits_2_with_one_line(args, message, capsys):
    assert main(args) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and message in err and err.count("\n") == 1


def test_anytime_search_exits_0_and_says_what_it_found(capsys):
    """The bundled model on a bundled example: the best plan on stdout, every plan found on the summary line."""
    argv = ["plan", DOMAIN, PROBLEM, "--mode", "search", "--anytime", "--max-nodes", "30", "--json"]
    assert main(argv) == 0
    out, err = capsys.readouterr()
    records = [json.loads(line) for line in out.splitlines()]
    result = records[-1]
    assert result["type"] == "result" and result["status"] == "solved" and result["valid"]
    assert [r["action"] for r in records[:-1]] == result["actions"]
    search = result["search"]
    assert search["anytime"] and search["nodes_expanded"] == 30 and not search["shortest"]
    lengths = [i["steps"] for i in search["improvements"]]
    assert lengths[-1] == result["steps"] and "; plans found " + " > ".join(map(str, lengths)) in err
    assert "shortest proven" not in err


TOWER = """(define (problem rebuild) (:domain blocksworld) (:objects b1 b2 b3 b4 b5 b6)
  (:init (handempty) (ontable b1) (on b5 b1) (clear b5) (ontable b2) (on b6 b2) (on b3 b6) (on b4 b3) (clear b4))
  (:goal (and (on b4 b3) (on b1 b4) (on b2 b1) (on b5 b2))))"""


def test_shorten_prints_the_shortened_plan_once_it_is_complete(capsys, tmp_path):
    problem = tmp_path / "tower.pddl"
    problem.write_text(TOWER)
    assert main(["plan", "blocksworld", str(problem), "--max-steps", "300"]) == 0
    streamed, _ = capsys.readouterr()
    assert main(["plan", "blocksworld", str(problem), "--max-steps", "300", "--shorten"]) == 0
    out, err = capsys.readouterr()
    plan_file = tmp_path / "p.plan"
    plan_file.write_text(out)
    assert validate(str(domain_path("blocksworld")), str(problem), plan_file).valid
    written, short = streamed.splitlines(), out.splitlines()
    assert len(short) < len(written) and f"solved: {len(short)} steps (shortened from {len(written)})" in err


def test_anytime_outside_search_mode_exits_2(model_dir, capsys):
    assert main(["plan", DOMAIN, PROBLEM, "--model", model_dir, "--mode", "state", "--anytime"]) == 2
    out, err = capsys.readouterr()
    assert out == "" and err == "error: anytime applies to search mode only, not state mode\n"


def test_max_grounding_refuses_a_problem_that_grounds_to_more_and_zero_lifts_the_limit(capsys):
    """The bundled model's helpful line grounds the task: ``--max-grounding`` bounds it, and names itself."""
    problem = str(domains_dir() / "blocksworld" / "examples" / "problem_00001.pddl")
    assert main(["plan", "blocksworld", problem, "--max-grounding", "1"]) == 2
    out, err = capsys.readouterr()
    assert out == "" and "--max-grounding" in err and len(err.strip().splitlines()) == 1
    assert main(["plan", "blocksworld", problem, "--max-grounding", "0", "--shorten"]) == 0
    assert capsys.readouterr().err.startswith("solved:")


@pytest.fixture(scope="module")
def broken_model_dir(tmp_path_factory):
    """A model whose embedding table is smaller than its tokenizer: its first forward pass fails inside generate."""
    from tests.helpers.tiny_models import build_model, build_tokenizer

    tokenizer = build_tokenizer("byte_bpe", extra_tokens=(")\n(",))
    model = build_model(tokenizer)
    model.resize_token_embeddings(16)
    folder = tmp_path_factory.mktemp("broken") / "model"
    model.save_pretrained(folder)
    tokenizer.save_pretrained(folder)
    return str(folder)


def test_an_internal_crash_exits_3_not_2(broken_model_dir, capsys):
    """Exit 2 means the user's input was bad; a crash inside generation is not that (the real CLI, a real crash)."""
    assert main(["plan", DOMAIN, PROBLEM, "--model", broken_model_dir]) == 3
    out, err = capsys.readouterr()
    assert err.startswith("internal error: generation failed: IndexError: ") and err.count("\n") == 1
    assert out == ""


def test_an_unexpected_exception_exits_3_with_its_traceback(monkeypatch, capsys):
    """A bug anywhere in a command is reported as one (exit 3), never as exit 1, which means "not solved"."""
    import gideon_cd.commands.plan as command

    def buggy(args):
        raise KeyError("oops")

    monkeypatch.setattr(command, "run", buggy)
    assert main(["plan", DOMAIN, PROBLEM]) == 3
    err = capsys.readouterr().err
    assert err.startswith("Traceback") and err.endswith("internal error: KeyError: 'oops'\n")


def test_the_runtime_flag_offers_what_planning_model_takes():
    """The flag's choices are listed apart (the loading module is slow to import for the parser); they must agree."""
    from gideon_cd.commands.plan import RUNTIMES
    from gideon_cd.lm import loading

    assert RUNTIMES == loading.RUNTIMES
