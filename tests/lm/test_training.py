"""Training: prompt masking, cut-off, from-scratch and checkpoint fine-tuning, resume, planning with the result."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from gideon_cd.cli import main
from gideon_cd.errors import GideonError
from gideon_cd.lm.loading import load_model
from gideon_cd.lm.planning import plan, prompt_for
from gideon_cd.lm.prompts import build_prompt, fact_order, shared_static_facts, step_samples
from gideon_cd.lm.tokenizer import train_tokenizer
from gideon_cd.lm.training import (
    IGNORE_INDEX,
    LOG_NAME,
    JsonlLog,
    TrainConfig,
    canonical_record,
    encode_sample,
    encode_split,
    load_split,
    own_domains,
    pddl_names,
    record_prompt,
    record_samples,
    record_task,
    spread_indices,
    train,
)
from gideon_cd.pddl.logic import format_atom
from gideon_cd.pddl.matching import match_domain
from gideon_cd.pddl.plan_text import format_plan, parse_plan, read_plan
from gideon_cd.pddl.simulator import Simulator
from gideon_cd.pddl.task import load_task, parse_task
from gideon_cd.resources import domain_path, domains_dir

DOMAINS = ("joint_bar", "joint_bar_25")


def example_records() -> list[dict]:
    """Alpaca records of the bundled example problems (both joint-bar domains), as the pipeline writes them."""
    records = []
    for name in DOMAINS:
        domain_text = domain_path(name).read_text()
        for problem in sorted((domains_dir() / name / "examples").glob("*.pddl")):
            plan_text = format_plan(read_plan(problem.with_suffix(".plan")).actions)
            records.append(
                {
                    "instruction": domain_text,
                    "input": problem.read_text(),
                    "output": plan_text,
                    "domain": name,
                    "id": f"{name}/{problem.stem}",
                }
            )
    return records


@pytest.fixture(scope="module")
def dataset(tmp_path_factory) -> Path:
    records = example_records()
    folder = tmp_path_factory.mktemp("data") / "dataset"
    folder.mkdir()
    (folder / "train.json").write_text(json.dumps(records * 2))
    (folder / "val.json").write_text(json.dumps([records[0], records[3]]))
    (folder / "test.json").write_text(json.dumps([records[1], records[4]]))
    return folder


@pytest.fixture(scope="module")
def tokenizer():
    texts = [record_prompt(r, fmt) + r["output"] for r in example_records() for fmt in ("compact", "gideon")]
    return train_tokenizer(texts, vocab_size=800, min_frequency=1, names=pddl_names(example_records()))


@pytest.fixture(scope="module")
def tiny_model(dataset, tmp_path_factory) -> Path:
    """A ``tiny`` model trained from scratch for a few steps, with validity measured once."""
    out = tmp_path_factory.mktemp("models") / "tiny"
    code = main(
        [
            "train",
            *("--data", str(dataset), "--base", "tiny", "--out", str(out)),
            *("--max-steps", "6", "--batch-size", "4", "--lr", "3e-3"),
            *("--validity-sample", "1", "--validity-max-steps", "4"),
        ]
    )
    assert code == 0
    return out


def test_tokenizer_keeps_pddl_names_whole_up_to_three_times_the_largest_index(tokenizer):
    text = "(increase_angle_first_child link4 link3 joint3 angle240 angle255 gright gleft)\n"
    tokens = tokenizer.tokenize(text)
    assert tokens[:8] == ["(increase_angle_first_child", " link4", " link3", " joint3", " angle240", " angle255"] + [
        " gright",
        " gleft",
    ]
    assert tokenizer.decode(tokenizer(text)["input_ids"]) == text
    # a name inside a longer word is not split out of it
    assert " angle15" not in tokenizer.tokenize("(angle_joint angle150x joint1)")
    # the examples have link1..link4: a problem's link12, three times larger, is one token too
    assert tokenizer.tokenize(" link12") == [" link12"] and tokenizer.tokenize("(link7") == ["(link7"]


def test_saved_tokenizer_reloads_identically_with_autotokenizer(tiny_model, dataset):
    """AutoTokenizer loads a qwen2 model's tokenizer as Qwen2Tokenizer: it must give the training ids."""
    from transformers import AutoTokenizer

    trained = AutoTokenizer.from_pretrained(tiny_model / "scratch_tokenizer")
    loaded = AutoTokenizer.from_pretrained(tiny_model)
    for record in json.loads((dataset / "val.json").read_text()):
        text = record_prompt(record, "compact") + record["output"]
        assert loaded(text)["input_ids"] == trained(text)["input_ids"]
        assert loaded.decode(loaded(text)["input_ids"]) == text


def test_labels_mask_exactly_the_prompt(tokenizer):
    record = example_records()[0]
    prompt = record_prompt(record, "compact")
    sample = encode_sample(tokenizer, prompt, record["output"], cutoff=10_000)
    n_prompt = len(tokenizer(prompt)["input_ids"])
    labels, ids = sample["labels"], sample["input_ids"]
    assert labels[:n_prompt] == [IGNORE_INDEX] * n_prompt
    assert IGNORE_INDEX not in labels[n_prompt:]
    assert labels[n_prompt:] == ids[n_prompt:]
    assert ids[-1] == tokenizer.eos_token_id
    assert tokenizer.decode(ids[n_prompt:-1]) == record["output"]
    assert tokenizer.decode(ids[:n_prompt]) == prompt


def test_prompt_is_the_shared_definition():
    record = example_records()[0]
    task = parse_task(record["instruction"], record["input"])
    assert record_prompt(record, "compact") == build_prompt(task, "compact")
    assert record_prompt(record, "gideon") == build_prompt(task, "gideon")


def test_step_samples_follow_the_plan_state_by_state():
    record = example_records()[0]
    task = parse_task(record["instruction"], record["input"])
    actions = parse_plan(record["output"]).actions
    pairs = step_samples(task, actions)
    sim, state = Simulator(task), Simulator(task).initial_state
    assert len(pairs) == len(actions)
    for (prompt, answer), action in zip(pairs, actions):
        assert prompt == prompt_for(task, "step", state) and answer == f"{action}\n"
        state = sim.apply(state, action)
    assert pairs[0][0] == build_prompt(task, "step")
    assert pairs[0][0].replace(f"todo: {' '.join(sim.unmet_goals(sim.initial_state))}\n", "") == build_prompt(
        task, "compact"
    )
    assert "".join(a for _, a in pairs) == record["output"]
    records = example_records()
    prompts, answers, owners = record_samples(records, "step")
    assert len(prompts) == len(answers) == sum(len(parse_plan(r["output"]).actions) for r in records)
    assert owners == sorted(owners) and set(owners) == set(range(len(records)))
    assert record_samples(records, "compact") == (
        [record_prompt(r, "compact") for r in records],
        [r["output"] for r in records],
        list(range(len(records))),
    )


@pytest.mark.parametrize("fmt", ["step", "helpful", "ranked", "ranked-todo"])
def test_stepwise_training_records_its_format_and_plans(dataset, tmp_path, fmt):
    out = tmp_path / fmt
    summary = train(
        TrainConfig(
            data=dataset,
            base="tiny",
            out=out,
            max_steps=3,
            batch_size=8,
            prompt_format=fmt,
            validity_sample=1,
            validity_max_steps=3,
        )
    )
    records = json.loads((dataset / "train.json").read_text())
    assert summary.prompt_format == fmt == json.loads((out / "config.json").read_text())["gideon_prompt_format"]
    assert summary.train_samples == sum(len(parse_plan(r["output"]).actions) for r in records)
    assert "state_valid" in summary.validity
    problem = domains_dir() / "joint_bar" / "examples" / "problem_00002.pddl"
    result = plan(domain_path("joint_bar"), problem, model=str(out), mode="state", max_steps=3, fallback=None)
    assert result.report.failure is None and len(result.actions) == 3


def test_overlong_samples_are_dropped_whole_and_counted(tokenizer):
    records = example_records()
    prompts = [record_prompt(r, "compact") for r in records]
    answers = [r["output"] for r in records]
    lengths = [len(encode_sample(tokenizer, p, a, 10_000)["input_ids"]) for p, a in zip(prompts, answers)]
    cutoff = sorted(lengths)[len(lengths) // 2]
    split = encode_split(tokenizer, prompts, answers, cutoff)
    assert split.dropped_too_long == sum(n > cutoff for n in lengths) > 0
    assert len(split.samples) == sum(n <= cutoff for n in lengths)
    assert all(len(s["input_ids"]) == lengths[i] for s, i in zip(split.samples, split.kept))


def test_tiny_model_loads_records_metadata_and_logs(tiny_model):
    from transformers import AutoConfig, AutoModelForCausalLM, AutoTokenizer

    config = AutoConfig.from_pretrained(tiny_model)
    assert config.gideon_prompt_format == "compact"
    assert list(config.gideon_domains) == list(DOMAINS)
    assert set(config.gideon_length_check) == set(DOMAINS)  # every domain's plans against h_FF
    assert all(c["problems"] > 0 and c["ratio"] >= 1.0 for c in config.gideon_length_check.values())
    tok = AutoTokenizer.from_pretrained(tiny_model)
    assert tok.eos_token is not None and tok.pad_token is not None
    AutoModelForCausalLM.from_pretrained(tiny_model)
    events = JsonlLog(tiny_model / LOG_NAME).read()
    data = next(e for e in events if e["event"] == "data")
    assert data["train_samples"] == 12 and data["dropped_too_long"] == {"train": 0, "val": 0}
    validity = [e for e in events if e["event"] == "validity"]
    assert validity and validity[-1]["step"] == 6 and "val_loss" in validity[-1]


def test_plan_with_trained_tiny_model(tiny_model):
    problem = domains_dir() / "joint_bar" / "examples" / "problem_00001.pddl"
    result = plan(domain_path("joint_bar"), problem, model=str(tiny_model), mode="state", max_steps=5)
    assert result.actions, "state mode always emits applicable actions"
    assert result.report.executable_steps == len(result.actions)
    events = JsonlLog(tiny_model / LOG_NAME).read()
    last = [e for e in events if e["event"] == "validity"][-1]
    for mode in ("free", "state"):  # the logged fraction is the solved share of the planned sample
        statuses = last[f"{mode}_statuses"]
        assert sum(statuses.values()) == last["n"] == 1
        assert last[f"{mode}_valid"] == statuses.get("solved", 0) / last["n"]


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory, tokenizer) -> Path:
    """A small random Qwen2 checkpoint with its own tokenizer: the stand-in for a hub folder.

    Its tokenizer has no pad token, as many base models' do not: training must pad with EOS
    without adding one to the saved tokenizer.
    """
    import copy

    import torch
    from transformers import Qwen2Config, Qwen2ForCausalLM

    tokenizer = copy.deepcopy(tokenizer)
    tokenizer.pad_token = None
    folder = tmp_path_factory.mktemp("base") / "qwen-stand-in"
    torch.manual_seed(0)
    config = Qwen2Config(
        vocab_size=len(tokenizer),
        hidden_size=32,
        intermediate_size=64,
        num_hidden_layers=1,
        num_attention_heads=2,
        num_key_value_heads=1,
        eos_token_id=tokenizer.eos_token_id,
        pad_token_id=tokenizer.pad_token_id,
        max_position_embeddings=4096,
    )
    Qwen2ForCausalLM(config).save_pretrained(folder)
    tokenizer.save_pretrained(folder)
    return folder


def test_finetune_checkpoint_and_plan(dataset, checkpoint, tmp_path):
    from transformers import AutoTokenizer

    out = tmp_path / "ft"
    summary = train(
        TrainConfig(data=dataset, base=str(checkpoint), out=out, max_steps=2, grad_accum=2, validity_modes=())
    )
    assert summary.prompt_format == "gideon"  # the paper's format is the default for checkpoints
    assert summary.config["learning_rate"] == 5e-5 and summary.config["cutoff"] == 3096
    assert summary.steps == 2
    assert AutoTokenizer.from_pretrained(out).pad_token is None  # the base's tokenizer, unchanged
    problem = domains_dir() / "joint_bar_25" / "examples" / "problem_00001.pddl"
    result = plan(domain_path("joint_bar_25"), problem, model=str(out), mode="state", max_steps=3)
    assert result.report.executable_steps == len(result.actions) > 0


def test_lora_adapters_are_merged_into_a_plain_model(dataset, checkpoint, tmp_path):
    pytest.importorskip("peft")
    from transformers import AutoModelForCausalLM

    out = tmp_path / "lora"
    train(
        TrainConfig(
            data=dataset,
            base=str(checkpoint),
            out=out,
            max_steps=1,
            grad_accum=1,
            lora=True,
            prompt_format="compact",
            validity_modes=(),
        )
    )
    assert not (out / "adapter_config.json").exists()
    model = AutoModelForCausalLM.from_pretrained(out)
    assert model.config.gideon_prompt_format == "compact"


def test_resume_continues_from_the_last_checkpoint(dataset, tmp_path):
    out = tmp_path / "resume"
    base = {"data": dataset, "base": "tiny", "out": out, "batch_size": 4, "save_steps": 1, "validity_modes": ()}
    first = train(TrainConfig(max_steps=1, **base))
    assert first.steps == 1 and (out / "checkpoints" / "checkpoint-1").is_dir()
    with pytest.raises(GideonError, match="--resume"):
        train(TrainConfig(max_steps=2, **base))
    second = train(TrainConfig(max_steps=2, resume=True, **base))
    assert second.steps == 2 and (out / "checkpoints" / "checkpoint-2").is_dir()
    data_events = [e for e in JsonlLog(out / LOG_NAME).read() if e["event"] == "data"]
    assert [e["resume"] for e in data_events] == [False, True]


def test_training_ends_at_stop_at_with_its_model_saved(dataset, tmp_path):
    """A deadline already passed (``stop_at``, what ``gideon-cd learn``'s budget sets) ends training after its
    first step of the ten asked for, and the model is saved and plans as at a normal end."""
    out = tmp_path / "deadline"
    summary = train(
        TrainConfig(data=dataset, base="tiny", out=out, max_steps=10, batch_size=4, validity_modes=(), stop_at=0.0)
    )
    assert summary.steps == 1
    problem = domains_dir() / "joint_bar" / "examples" / "problem_00001.pddl"
    result = plan(domain_path("joint_bar"), problem, model=str(out), mode="state", max_steps=3, fallback=None)
    assert result.actions and result.report.executable_steps == len(result.actions)


def test_bad_dataset_is_reported_with_its_json_path(tmp_path):
    split = tmp_path / "train.json"
    split.write_text(json.dumps([{"instruction": "x", "input": "y"}]))
    with pytest.raises(GideonError) as err:
        load_split(split)
    assert err.value.json_path == "$[0].output"
    split.write_text("[{")
    with pytest.raises(GideonError) as err:
        load_split(split)
    assert err.value.line == 1
    assert main(["train", "--data", str(tmp_path / "missing"), "--base", "tiny", "--out", str(tmp_path / "m")]) == 2


def test_train_config_comes_from_the_command_line_in_one_place():
    """Every train option is the TrainConfig field of its name, and its default is the field's own."""
    from gideon_cd.cli import build_parser
    from gideon_cd.commands.train import train_config

    parser = build_parser()
    required = ["train", "--data", "d", "--base", "tiny", "--out", "o"]
    assert train_config(parser.parse_args(required)) == TrainConfig(data=Path("d"), base="tiny", out=Path("o"))
    given = parser.parse_args([*required, "--lr", "0.1", "--validity-modes", "state", "--lora", "--seed", "3"])
    expected = TrainConfig(
        data=Path("d"), base="tiny", out=Path("o"), learning_rate=0.1, validity_modes=("state",), lora=True, seed=3
    )
    assert train_config(given) == expected
    assert train_config(parser.parse_args([*required, "--validity-modes", ""])).validity_modes == ()


# --- canonical names and constant facts (from-scratch models for many domains) -------------------

NEW_DOMAINS = ("logistics", "miconic")


def classic_records() -> list[dict]:
    """Records of the logistics and miconic examples, under the generator's names (``loc3``, ``f2``, ``p1``)."""
    records = []
    for name in NEW_DOMAINS:
        domain_text = domain_path(name).read_text()
        for problem in sorted((domains_dir() / name / "examples").glob("*.pddl")):
            plan_text = format_plan(read_plan(problem.with_suffix(".plan")).actions)
            records.append({"instruction": domain_text, "input": problem.read_text(), "output": plan_text})
    return records


def test_a_canonical_record_is_the_problem_plan_and_domain_in_canonical_names():
    from gideon_cd.pddl.validate import validate_text

    for record in classic_records():
        canonical = canonical_record(record)
        task = record_task(canonical)
        assert (
            canonical["domain"] in NEW_DOMAINS
            and canonical["instruction"] == domain_path(canonical["domain"]).read_text()
        )
        assert validate_text(task, plan=canonical["output"]).valid
        assert not {"f1", "p1", "loc1", "pkg1", "plane1"} & set(task.objects)
    mine = mine_records()[0]
    assert match_domain(record_task(mine)) is None
    assert canonical_record(mine) == {**mine, "domain": "mine"}, "a domain that is not bundled keeps its names"


def test_spread_copies_are_the_same_plans_with_indices_redrawn_in_order_up_to_the_headroom():
    import random

    from gideon_cd.lm.tokenizer import INDEX_HEADROOM
    from gideon_cd.pddl.logic import conjuncts, format_formula, name_index
    from gideon_cd.pddl.validate import validate_text

    records = [canonical_record(r) for r in classic_records()]
    largest: dict[str, int] = {}
    for record in records:
        for stem, index in map(name_index, record_task(record).objects):
            largest[stem] = max(largest.get(stem, 0), index or 0)
    copies = spread_indices(records, random.Random(0))
    assert len(copies) == len(records)
    moved = 0
    for record, copy in zip(records, copies):
        task, copied = record_task(record), record_task(copy)
        assert validate_text(copied, plan=copy["output"]).valid, "the same plan, in the copy's names"
        assert len(parse_plan(copy["output"]).actions) == len(parse_plan(record["output"]).actions)
        stems = {}
        for name in copied.objects:
            stem, index = name_index(name)
            if index is not None:
                assert index <= INDEX_HEADROOM * largest[stem]
                stems.setdefault(stem, []).append(index)
        assert sorted(map(len, stems.values())) == sorted(
            len([o for o in task.objects if name_index(o)[0] == stem]) for stem in stems
        )
        moved += set(copied.objects) != set(task.objects)
        goals = [format_formula(g) for g in conjuncts(copied.goal)]
        assert goals == sorted(goals), "the goal in canonical_task's order, as plan() writes such a problem"
        renaming = {}
        for old, new in zip(*(parse_plan(r["output"]).actions for r in (record, copy))):
            assert old.name == new.name
            for a, b in zip(old.args, new.args):
                assert renaming.setdefault(a, b) == b and name_index(a)[0] == name_index(b)[0]
        pairs = sorted((name_index(a), name_index(b)) for a, b in renaming.items())
        assert all(b1 < b2 for (a1, b1), (a2, b2) in zip(pairs, pairs[1:]) if a1[0] == a2[0]), "order kept"
    assert moved == len(records), "every copy has other names"


def mine_records() -> list[dict]:
    """Logistics records under a domain that is not bundled: ``mine``, logistics with one predicate more."""
    records = []
    for record in classic_records()[:3]:
        text = record["instruction"].replace("(domain logistics)", "(domain mine)")
        problem = record["input"].replace("(:domain logistics)", "(:domain mine)")
        records.append(
            {**record, "instruction": text.replace("(:predicates", "(:predicates (unused ?x)"), "input": problem}
        )
    return records


def test_a_domain_that_is_not_bundled_gets_canonical_names_from_its_own_text():
    from gideon_cd.pddl.validate import validate_text

    own = own_domains(classic_records() + mine_records())
    assert list(own) == ["mine"] and own["mine"] == mine_records()[0]["instruction"]
    canonical = canonical_record(mine_records()[0], own)
    task = record_task(canonical)
    assert canonical["domain"] == "mine" and canonical["instruction"] == own["mine"]
    assert validate_text(task, plan=canonical["output"]).valid
    assert not {"loc1", "pkg1", "plane1"} & set(task.objects), "canonical object names, as for a bundled domain"


@pytest.fixture(scope="module")
def canonical_model(tmp_path_factory) -> Path:
    """A tiny step-format model trained from scratch on logistics and miconic under the generator's names."""
    records = classic_records() + mine_records()
    folder = tmp_path_factory.mktemp("classic") / "dataset"
    folder.mkdir()
    (folder / "train.json").write_text(json.dumps(records * 2))
    (folder / "val.json").write_text(json.dumps([records[0], records[-1]]))
    out = folder.parent / "model"
    options = {"max_steps": 2, "batch_size": 8, "validity_sample": 1, "validity_max_steps": 2}
    train(TrainConfig(data=folder, base="tiny", out=out, prompt_format="step", **options))
    return out


@pytest.mark.slow
def test_a_from_scratch_model_records_canonical_names_domains_and_constant_facts(canonical_model):
    from transformers import AutoConfig, AutoTokenizer

    config = AutoConfig.from_pretrained(canonical_model)
    assert config.gideon_canonical_names is True
    assert list(config.gideon_domains) == sorted([*NEW_DOMAINS, "mine"])
    assert config.gideon_domain_texts == own_domains(mine_records()), "the domain that is not bundled, as text"
    constants = config.gideon_constant_facts
    assert set(constants) == {*NEW_DOMAINS, "mine"}
    tasks = [record_task(canonical_record(r)) for r in classic_records()]
    miconic = [t for t in tasks if t.domain_name == "miconic"]
    assert constants["miconic"] == [format_atom(a) for a in sorted(shared_static_facts(miconic), key=fact_order)]
    assert "(above floor1 floor2)" in constants["miconic"]
    tokenizer = AutoTokenizer.from_pretrained(canonical_model)
    assert tokenizer.tokenize(" floor2 passenger1 airport1") == [" floor2", " passenger1", " airport1"]
    assert "f1" not in tokenizer.get_vocab() and " loc3" not in tokenizer.get_vocab(), "the data's own names"
    loaded = load_model(str(canonical_model), device="cpu")
    assert loaded.extra["canonical_names"] and set(loaded.extra["constant_facts"]) == {*NEW_DOMAINS, "mine"}


@pytest.mark.slow
def test_plan_with_a_canonical_model_on_a_renamed_copy(canonical_model, tmp_path):
    import random

    from gideon_cd.pddl.obfuscation import random_copy

    original = load_task(domain_path("miconic"), domains_dir() / "miconic" / "examples" / "problem_00001.pddl")
    copy = random_copy(original, random.Random(5))
    (tmp_path / "d.pddl").write_text(copy.domain)
    (tmp_path / "p.pddl").write_text(copy.problem)
    renamed = load_task(tmp_path / "d.pddl", tmp_path / "p.pddl")
    result = plan(renamed, None, model=str(canonical_model), mode="state", max_steps=3, fallback=None)
    assert len(result.actions) == 3 and result.report.failure is None, "executable in the user's own files"
    assert {a.name for a in result.actions} <= {a.name for a in renamed.actions}
    assert all(arg in renamed.objects for a in result.actions for arg in a.args)
    from gideon_cd.pddl.plan_text import parse_plan

    assert parse_plan(result.text).actions == result.actions, "the text too is in the user's names (bench reads it)"


@pytest.mark.slow
def test_a_renamed_copy_of_a_domain_the_model_was_trained_on_but_we_do_not_bundle_is_recognised(
    canonical_model, tmp_path
):
    import random

    from gideon_cd.lm.loading import load_model as load
    from gideon_cd.lm.recognition import model_view
    from gideon_cd.pddl.obfuscation import random_copy

    mine = record_task(mine_records()[0])
    copy = random_copy(mine, random.Random(3))
    (tmp_path / "d.pddl").write_text(copy.domain)
    (tmp_path / "p.pddl").write_text(copy.problem)
    renamed = load_task(tmp_path / "d.pddl", tmp_path / "p.pddl")
    view = model_view(renamed, load(str(canonical_model), device="cpu"))
    assert view.task.domain_name == "mine" and view.renaming is not None
    trained_on = record_task(canonical_record(mine_records()[0], own_domains(mine_records())))
    assert (view.task.objects, view.task.init) == (trained_on.objects, trained_on.init), "the problem it was trained on"
    result = plan(renamed, None, model=str(canonical_model), mode="state", max_steps=3, fallback=None)
    assert len(result.actions) == 3 and result.report.failure is None, "executable in the user's own files"
    assert {a.name for a in result.actions} <= {a.name for a in renamed.actions}


@pytest.mark.slow
@pytest.mark.parametrize("prompt_format", ["step", "compact"])
def test_validity_during_training_is_batched_with_the_plans_of_one_at_a_time(prompt_format):
    from gideon_cd.lm.planning import plan
    from gideon_cd.lm.training import ModelMetadata, measure_validity
    from tests.helpers.tiny_models import build_model, tiny

    tokenizer = tiny("byte_bpe")[1]
    model = build_model(tokenizer, seed=3, prompt_format=prompt_format)
    records = example_records()
    metadata = ModelMetadata(prompt_format, DOMAINS)
    loaded = metadata.loaded(model, tokenizer)
    modes = ("free", "state")
    alone = {
        mode: [plan(record_task(r), None, loaded, mode, max_steps=3, fallback=None) for r in records] for mode in modes
    }
    model.train()  # as the trainer leaves it: measure_validity plans in eval mode and gives the mode back
    for batch_size in (1, 4):
        measured = measure_validity(model, tokenizer, records, metadata, max_steps=3, batch_size=batch_size)
        assert model.training
        for mode, results in alone.items():
            assert measured[f"{mode}_valid"] == sum(r.report.valid for r in results) / len(records)
            statuses = {}
            for r in results:
                statuses[r.status] = statuses.get(r.status, 0) + 1
            assert measured[f"{mode}_statuses"] == statuses


def test_the_pruning_check_walks_each_domains_first_problems_with_and_without_the_line():
    from gideon_cd.lm.training import pruning_check

    records = _example_records("gripper", "ferry")
    check = pruning_check(records, "ranked-best", per_domain=2)
    assert set(check) == {"gripper", "ferry"}
    for counts in check.values():
        assert counts["problems"] == 2 and 0 <= counts["unpruned"] <= counts["pruned"] <= 2
    assert pruning_check(records, "compact") is None  # no helpful line, nothing to prune to


def _example_records(*names: str) -> list[dict[str, str]]:
    """Records of the bundled ``names``' example problems with their plans, as a dataset holds them."""
    from gideon_cd.resources import domain_path

    records = []
    for name in names:
        domain = domain_path(name)
        for problem in sorted(domain.parent.glob("examples/*.pddl")):
            plan_text = problem.with_suffix(".plan").read_text()
            records.append({"instruction": domain.read_text(), "input": problem.read_text(), "output": plan_text})
    return records


def test_the_length_check_records_a_domains_plan_lengths_against_h_ff_of_their_initial_states():
    from gideon_cd.lm.training import length_check, record_domain, record_task
    from gideon_cd.planners.helpful import evaluation

    records = _example_records("miconic", "blocksworld")
    ratios: dict[str, list[float]] = {}
    for record in records:  # what each record's plan and initial state give
        sim = Simulator(record_task(record))
        ratio = len(parse_plan(record["output"]).actions) / evaluation(sim, sim.initial_state)[0]
        ratios.setdefault(record_domain(record), []).append(round(ratio, 3))
    one = length_check(records, per_domain=1)
    assert {d: c["ratio"] for d, c in one.items()} == {d: r[0] for d, r in ratios.items()}  # the first problem's
    every = length_check(records)
    for domain, found in ratios.items():
        assert every[domain]["problems"] == len(found)
        assert every[domain]["ratio"] in found and every[domain]["ratio"] <= max(found)
        assert sum(r <= every[domain]["ratio"] for r in found) >= 0.9 * len(found) - 1  # the 90th percentile
