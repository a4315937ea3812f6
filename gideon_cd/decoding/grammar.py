"""The grammar constraint: syntax and argument types, no simulator.

:func:`plan_grammar` fills ``grammars/actions.lark.template`` for one problem:
one rule per action schema (its name, then one nonterminal per parameter), one
rule per parameter type listing the objects of that type (subtypes included).
:func:`grammar_processor` enforces it through outlines' CFG logits processor
(``outlines.backends.get_cfg_logits_processor`` with the ``llguidance`` backend,
outlines' default for grammars; the ``outlines_core`` backend has no CFG
support). Its per-row matchers advance one token per call and cannot follow
the row reordering of beam search, so grammar mode takes greedy search and
sampling only. The same grammar parses the output afterwards
(:func:`grammar_parser`), so a plan is checked against exactly what was enforced.
"""

from __future__ import annotations

import weakref
from functools import lru_cache
from string import Template

from gideon_cd.errors import GideonError
from gideon_cd.pddl.task import Task
from gideon_cd.resources import grammar_path

TEMPLATE = "actions.lark.template"
_BACKENDS: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def _literal(text: str) -> str:
    return '"' + text.replace("\\", "\\\\").replace('"', '\\"') + '"'


def plan_grammar(task: Task) -> str:
    """The Lark grammar of the canonical plans of ``task`` whose arguments have the right types."""
    type_rule: dict[str, str] = {}
    type_rules: list[str] = []
    actions: list[str] = []
    action_rules: list[str] = []
    for schema in task.actions:
        parts = [_literal(schema.name)]
        ok = True
        for _, typ in schema.parameters:
            objects = task.objects_of(typ)
            if not objects:
                ok = False  # no object of this type: the action can never be written
                break
            if typ not in type_rule:
                name = type_rule[typ] = f"t_{len(type_rule)}"
                type_rules.append(f"{name}: " + " | ".join(_literal(o) for o in sorted(objects)) + f"  // {typ}")
            parts += ['" "', type_rule[typ]]
        if ok:
            rule = f"a_{len(actions)}"
            actions.append(rule)
            action_rules.append(f"{rule}: " + " ".join(parts))
    if not actions:
        raise GideonError("no action of the domain can be applied to the problem's objects (grammar is empty)")
    template = Template(grammar_path(TEMPLATE).read_text())
    return template.substitute(
        problem=f"{task.domain_name} / {task.problem_name}",
        actions=" | ".join(actions),
        action_rules="\n".join(action_rules),
        type_rules="\n".join(type_rules),
    )


@lru_cache(maxsize=32)
def grammar_parser(grammar: str):
    """A Lark (Earley) parser of ``grammar``, to check output against the enforced grammar."""
    from lark import Lark

    return Lark(grammar, parser="earley", lexer="dynamic")


def parses(grammar: str, text: str) -> bool:
    """Whether ``text`` is a sentence of ``grammar`` (never raises on bad text)."""
    from lark.exceptions import LarkError

    try:
        grammar_parser(grammar).parse(text)
        return True
    except LarkError:
        return False


class _TextTokenizer:
    """The vocabulary as llguidance's ``TokenizerWrapper`` expects it, from our decoded token texts.

    Used for tokenizers llguidance cannot read itself (it rejects, for example, a plain
    ``Metaspace`` or ``Fuse`` decoder). Tokens without text (special, partial UTF-8)
    are given llguidance's special-token spelling (a leading 0xFF byte), so a grammar
    never allows them.
    """

    def __init__(self, tokenizer) -> None:
        from gideon_cd.decoding.constraint import eos_id_of
        from gideon_cd.decoding.vocab import vocab_index

        self._index = vocab_index(tokenizer)
        texts = self._index.texts
        self.eos_token_id = eos_id_of(tokenizer)
        self.bos_token_id = tokenizer.bos_token_id
        self.tokens = [b"\xff[%d]" % i if t is None else t.encode() for i, t in enumerate(texts)]
        self.special_token_ids = [i for i, t in enumerate(texts) if t is None]

    def __call__(self, text: str | bytes) -> list[int]:
        """Greedy longest-match tokenization over the token texts.

        llguidance tokenizes forced text with this; a tokenizer's own ``encode`` would not
        do here, since SentencePiece-style ones mark the start of any text with a space.
        """
        if isinstance(text, bytes):
            text = text.decode("utf-8", errors="replace")
        index, ids, i = self._index, [], 0
        while i < len(text):
            lo, hi = index.root
            best = None
            for k in range(i + 1, min(len(text), i + index.max_len) + 1):
                lo, hi = index.child(lo, hi, text[i:k])
                if lo == hi:
                    break
                exact = index.exact(lo, hi, text[i:k])
                if exact:
                    best = (k, exact[0])
            if best is None:  # a character no token spells: skip it
                i += 1
                continue
            i, token = best
            ids.append(token)
        return ids


def _llg_tokenizer(loaded):
    """outlines' llguidance tokenizer for this model (built once per tokenizer, it is costly)."""
    tokenizer = loaded.tokenizer
    try:
        return _BACKENDS[tokenizer]
    except (KeyError, TypeError):
        pass
    try:
        import llguidance
        import outlines
        from outlines.backends.llguidance import LLGuidanceBackend
    except ImportError as exc:
        raise GideonError(f"grammar mode needs outlines with llguidance ({exc}); pip install llguidance") from None
    try:
        llg_tokenizer = LLGuidanceBackend(outlines.from_transformers(loaded.model, tokenizer)).llg_tokenizer
    except ValueError:  # a decoder llguidance does not know: give it the token texts directly
        llg_tokenizer = llguidance.LLTokenizer(llguidance.TokenizerWrapper(_TextTokenizer(tokenizer)))
    try:
        _BACKENDS[tokenizer] = llg_tokenizer
    except TypeError:
        pass
    return llg_tokenizer


def _processor_class():
    from outlines.backends.llguidance import LLGuidanceLogitsProcessor
    from outlines.processors.tensor_adapters import tensor_adapters

    class GrammarProcessor(LLGuidanceLogitsProcessor):
        """outlines' llguidance CFG processor, applying its token bitmask without ``torch.compile``.

        outlines' torch path imports ``torch._dynamo`` (seconds) and applies the mask with
        llguidance's ``torch.compile``-d kernel, which needs a C compiler and compiles for
        seconds on first use; here the bitmask is filled by llguidance's numpy helper and
        unpacked with plain tensor ops. Matching, token consumption and resets are outlines'.
        """

        def __init__(self, grammar: str, llg_tokenizer) -> None:
            self.is_first_token = True
            self.grammar = grammar
            self.llg_tokenizer = llg_tokenizer
            self.tensor_library_name = "torch"
            self.tensor_adapter = tensor_adapters["torch"]()

        def _setup(self, batch_size: int) -> None:
            import llguidance.numpy
            from llguidance import LLMatcher

            self.ll_matchers = [LLMatcher(self.llg_tokenizer, self.grammar) for _ in range(batch_size)]
            self.bitmask = llguidance.numpy.allocate_token_bitmask(batch_size, self.llg_tokenizer.vocab_size)
            self._bias_logits = self._bias_logits_torch

        def _bias_logits_torch(self, input_ids, logits):
            import llguidance.numpy
            import numpy as np
            import torch

            vocab = logits.shape[1]
            for i in range(logits.shape[0]):
                llguidance.numpy.fill_next_token_bitmask(self.ll_matchers[i], self.bitmask, i)
                bits = np.unpackbits(self.bitmask[i].view(np.uint8), bitorder="little")  # bit k of word w
                blocked = np.ones(vocab, dtype=bool)
                size = min(vocab, bits.shape[0])
                blocked[:size] = bits[:size] == 0
                logits[i].masked_fill_(torch.from_numpy(blocked).to(logits.device), float("-inf"))
            return logits

    return GrammarProcessor


def grammar_processor(loaded, task: Task):
    """A fresh outlines CFG logits processor (llguidance) for ``task``'s plan grammar, one per ``generate`` call."""
    import llguidance

    spec = llguidance.grammar_from("lark", plan_grammar(task))
    return _processor_class()(spec, _llg_tokenizer(loaded))
