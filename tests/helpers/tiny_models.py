"""Small random-weight Qwen2 models and three tokenizer families, built in seconds for tests.

- ``byte_bpe``: byte-level BPE trained with ``tokenizers`` on Qwen2's pre-tokenization
  (its regex split, digits one at a time, then the byte-to-unicode mapping).
- ``sentencepiece``: a SentencePiece-style BPE (``▁`` word prefixes, Metaspace decoder).
- ``char``: one token per character.

Each tokenizer gets EOS and PAD special tokens; ``extra_tokens`` adds ordinary
tokens such as ``)\\n(`` that end one action and start the next. Models record
``gideon_prompt_format`` (default ``compact``, so prompts stay short) in their config.
"""

from __future__ import annotations

from functools import lru_cache
from pathlib import Path

from gideon_cd.resources import domains_dir

EOS = "<|endoftext|>"
PAD = "<|pad|>"
FAMILIES = ("byte_bpe", "sentencepiece", "char")

QWEN2_PATTERN = (
    r"(?i:'s|'t|'re|'ve|'m|'ll|'d)|[^\r\n\p{L}\p{N}]?\p{L}+|\p{N}| ?[^\s\p{L}\p{N}]+[\r\n]*|\s*[\r\n]+|\s+(?!\S)|\s+"
)


@lru_cache(maxsize=1)
def corpus() -> tuple[str, ...]:
    """The bundled domains, problems and plans (lower-cased plans, as the model writes them)."""
    texts = []
    for path in sorted(Path(domains_dir()).glob("*/**/*")):
        if path.suffix in (".pddl", ".plan"):
            text = path.read_text()
            texts.append(text.lower() if path.suffix == ".plan" else text)
    return tuple(texts)


def _wrap(tok, extra_tokens=()):
    from transformers import PreTrainedTokenizerFast

    fast = PreTrainedTokenizerFast(
        tokenizer_object=tok, eos_token=EOS, pad_token=PAD, clean_up_tokenization_spaces=False
    )
    if extra_tokens:
        fast.add_tokens(list(extra_tokens))
    return fast


def build_tokenizer(family: str, vocab_size: int = 600, extra_tokens=()):
    """A trained tokenizer of ``family`` (see the module docstring)."""
    from tokenizers import Regex, Tokenizer, decoders, models, pre_tokenizers, trainers

    if family == "byte_bpe":
        tok = Tokenizer(models.BPE())
        tok.pre_tokenizer = pre_tokenizers.Sequence(
            [
                pre_tokenizers.Split(Regex(QWEN2_PATTERN), behavior="isolated"),
                pre_tokenizers.ByteLevel(add_prefix_space=False, use_regex=False),
            ]
        )
        tok.decoder = decoders.ByteLevel()
        trainer = trainers.BpeTrainer(
            vocab_size=vocab_size,
            special_tokens=[EOS, PAD],
            initial_alphabet=pre_tokenizers.ByteLevel.alphabet(),
            show_progress=False,
        )
    elif family == "sentencepiece":
        tok = Tokenizer(models.BPE())
        tok.pre_tokenizer = pre_tokenizers.Metaspace(replacement="▁", prepend_scheme="first")
        tok.decoder = decoders.Metaspace(replacement="▁", prepend_scheme="first")
        trainer = trainers.BpeTrainer(vocab_size=vocab_size, special_tokens=[EOS, PAD], show_progress=False)
    elif family == "char":
        chars = sorted(set("".join(corpus())) | set("abcdefghijklmnopqrstuvwxyz0123456789()-_ \n?:;"))
        vocab = {EOS: 0, PAD: 1, "<unk>": 2, **{c: i + 3 for i, c in enumerate(chars)}}
        tok = Tokenizer(models.WordLevel(vocab, unk_token="<unk>"))
        tok.pre_tokenizer = pre_tokenizers.Split(Regex(r"[\s\S]"), behavior="isolated")
        tok.decoder = decoders.Fuse()
        from tokenizers import AddedToken

        tok.add_special_tokens([AddedToken(EOS, special=True), AddedToken(PAD, special=True)])
        return _wrap(tok, extra_tokens)
    else:
        raise ValueError(f"unknown tokenizer family {family!r}")
    tok.train_from_iterator(corpus(), trainer=trainer)
    return _wrap(tok, extra_tokens)


SENTENCEPIECE_STYLES = ("llama", "llama_legacy", "t5")


@lru_cache(maxsize=4)
def build_sentencepiece_tokenizer(style: str, vocab_size: int = 600):
    """A SentencePiece-style tokenizer laid out as ``transformers`` converts real ones, trained on :func:`corpus`.

    - ``llama``: BPE, ``Metaspace`` pre-tokenizer prepending ``▁`` to the text (newer Llama,
      Mistral), a BOS ``<s>`` before every text, EOS ``</s>``.
    - ``llama_legacy``: the same BPE through legacy Llama's normalizers (``Prepend("▁")``,
      spaces replaced by ``▁``), no pre-tokenizer.
    - ``t5``: Unigram, ``Metaspace`` prepending always, ``</s>`` appended to every text.
    """
    from tokenizers import Tokenizer, decoders, models, normalizers, pre_tokenizers, processors, trainers
    from transformers import PreTrainedTokenizerFast

    specials = ["<unk>", "<s>", "</s>", PAD]
    if style == "t5":
        tok = Tokenizer(models.Unigram())
        trainer = trainers.UnigramTrainer(
            vocab_size=vocab_size, special_tokens=specials, unk_token="<unk>", show_progress=False
        )
    elif style in ("llama", "llama_legacy"):
        tok = Tokenizer(models.BPE(unk_token="<unk>"))
        trainer = trainers.BpeTrainer(vocab_size=vocab_size, special_tokens=specials, show_progress=False)
    else:
        raise ValueError(f"unknown SentencePiece style {style!r}")
    if style == "llama_legacy":
        tok.normalizer = normalizers.Sequence([normalizers.Prepend("▁"), normalizers.Replace(" ", "▁")])
        tok.decoder = decoders.Sequence([decoders.Replace("▁", " "), decoders.Fuse(), decoders.Strip(" ", 1, 0)])
    else:
        scheme = "always" if style == "t5" else "first"
        tok.pre_tokenizer = pre_tokenizers.Metaspace(replacement="▁", prepend_scheme=scheme)
        tok.decoder = decoders.Metaspace(replacement="▁", prepend_scheme=scheme)
    tok.train_from_iterator(corpus(), trainer=trainer)
    bos, eos = tok.token_to_id("<s>"), tok.token_to_id("</s>")
    if style == "t5":
        tok.post_processor = processors.TemplateProcessing(single="$A </s>", special_tokens=[("</s>", eos)])
    else:
        tok.post_processor = processors.TemplateProcessing(single="<s> $A", special_tokens=[("<s>", bos)])
    return PreTrainedTokenizerFast(
        tokenizer_object=tok,
        bos_token=None if style == "t5" else "<s>",
        eos_token="</s>",
        pad_token=PAD,
        unk_token="<unk>",
        clean_up_tokenization_spaces=False,
    )


def build_model(
    tokenizer, seed: int = 0, prompt_format: str = "compact", hidden: int = 32, layers: int = 2, **config_options
):
    """A random-weight ``Qwen2ForCausalLM`` sized for ``tokenizer``; ``config_options`` override its ``Qwen2Config``."""
    import torch
    from transformers import Qwen2Config, Qwen2ForCausalLM

    torch.manual_seed(seed)
    options = {
        "intermediate_size": 2 * hidden,
        "num_attention_heads": 4,
        "num_key_value_heads": 2,
        "max_position_embeddings": 16384,
        "tie_word_embeddings": True,
        **config_options,
    }
    config = Qwen2Config(
        vocab_size=len(tokenizer),
        hidden_size=hidden,
        num_hidden_layers=layers,
        eos_token_id=tokenizer.eos_token_id,
        pad_token_id=tokenizer.pad_token_id,
        bos_token_id=None,
        **options,
    )
    config.gideon_prompt_format = prompt_format
    model = Qwen2ForCausalLM(config).eval()
    model.generation_config.pad_token_id = tokenizer.pad_token_id
    model.generation_config.eos_token_id = tokenizer.eos_token_id
    return model


@lru_cache(maxsize=8)
def tiny(family: str, extra: bool = True, seed: int = 0):
    """(model, tokenizer) for ``family``, cached; ``extra`` adds cross-action tokens like ``)\\n(``."""
    extra_tokens = (")\n(", ")\n", "\n(") if extra else ()
    tokenizer = build_tokenizer(family, extra_tokens=extra_tokens)
    return build_model(tokenizer, seed=seed), tokenizer


def save_tiny(path: Path, family: str = "byte_bpe", seed: int = 0, prompt_format: str = "compact") -> Path:
    """Save a tiny model and tokenizer to ``path`` (a directory ``load_model`` accepts)."""
    tokenizer = build_tokenizer(family, extra_tokens=(")\n(",))
    model = build_model(tokenizer, seed=seed, prompt_format=prompt_format)
    model.save_pretrained(path)
    tokenizer.save_pretrained(path)
    return Path(path)


# --- problems to plan in tests ----------------------------------------------------------------


@lru_cache(maxsize=4)
def planning_problems(generated: int = 2, seed: int = 11) -> tuple[tuple[str, str, str], ...]:
    """(domain name, domain text, problem text) for every bundled domain: its examples plus generated ones."""
    from gideon_cd.data.generator import generate_problems
    from gideon_cd.resources import bundled_domains, domain_path, dpgc_dir

    out = []
    for name in bundled_domains():
        domain, text = domain_path(name), domain_path(name).read_text()
        for problem in sorted((Path(domains_dir()) / name / "examples").glob("*.pddl")):
            out.append((name, text, problem.read_text()))
        config = Path(dpgc_dir()) / f"{name}.json"
        if generated and config.is_file():
            out.extend((name, text, g.text) for g in generate_problems(domain, config, generated, seed=seed))
    return tuple(out)


def near_goal_states(domain: str, problem: str, plan: str, steps_left: int = 1):
    """(task, state) where ``steps_left`` actions of the reference ``plan`` still reach the goal."""
    from gideon_cd.pddl.plan_text import parse_plan
    from gideon_cd.pddl.simulator import Simulator
    from gideon_cd.pddl.task import load_task

    task = load_task(domain, problem)
    sim = Simulator(task)
    state = sim.initial_state
    actions = parse_plan(plan).actions
    for action in actions[: len(actions) - steps_left]:
        state = sim.apply(state, action)
    return task, state, actions[len(actions) - steps_left :]
