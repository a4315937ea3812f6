"""PDDL text handling before and around tarski: reading, requirements, error locations.

tarski reports syntax errors with a line and column but semantic ones (an
undeclared predicate, a wrong arity, an object of the wrong type) by name only.
This module keeps the source text and finds the place such a name is used, so
every load error points at a line and column.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path

from gideon_cd.errors import PDDLError, UnsupportedRequirementError

SUPPORTED_REQUIREMENTS = frozenset(
    {
        ":strips",
        ":typing",
        ":equality",
        ":negative-preconditions",
        ":disjunctive-preconditions",
        ":existential-preconditions",
        ":universal-preconditions",
        ":quantified-preconditions",
        ":conditional-effects",
        ":adl",
    }
)
UNSUPPORTED_REQUIREMENTS = {
    ":numeric-fluents": ":numeric-fluents",
    ":fluents": ":numeric-fluents",
    ":object-fluents": ":object-fluents",
    ":durative-actions": ":durative-actions",
    ":duration-inequalities": ":durative-actions",
    ":continuous-effects": ":durative-actions",
    ":timed-initial-literals": ":timed-initial-literals",
    ":derived-predicates": ":derived-predicates",
    ":preferences": ":preferences",
    ":constraints": ":constraints",
    ":action-costs": ":action-costs",
}
# Constructs that imply an unsupported requirement even when it is not declared.
UNSUPPORTED_CONSTRUCTS = {
    "(:durative-action": ":durative-actions",
    "(:derived": ":derived-predicates",
    "(:functions": ":numeric-fluents",
}

_COMMENT = re.compile(r";[^\n]*")
_TOKEN = re.compile(r"[()]|[^\s()]+")


@dataclass(frozen=True)
class Source:
    """PDDL text with the name to report it under (a path, or ``<domain>``/``<problem>``)."""

    text: str
    name: str

    def position(self, offset: int) -> tuple[int, int]:
        """1-based line and column of a character offset."""
        line = self.text.count("\n", 0, offset) + 1
        column = offset - (self.text.rfind("\n", 0, offset) + 1) + 1
        return line, column

    def error(self, message: str, offset: int | None = None, cls: type[PDDLError] = PDDLError) -> PDDLError:
        if offset is None:
            return cls(message, file=self.name)
        line, column = self.position(offset)
        return cls(message, file=self.name, line=line, column=column)

    def tokens(self) -> list[tuple[str, int]]:
        """Lower-cased tokens with their offsets, comments removed (computed once per source)."""
        return self._tokens

    @cached_property
    def _tokens(self) -> list[tuple[str, int]]:
        text = _COMMENT.sub(lambda m: " " * len(m.group()), self.text)
        return [(m.group().lower(), m.start()) for m in _TOKEN.finditer(text)]

    def lists(self) -> list[tuple[list[str], int]]:
        """Every parenthesised list as (its direct tokens, offset of its '('); nested lists omitted."""
        found: list[tuple[list[str], int]] = []
        stack: list[tuple[list[str], int]] = []
        for token, offset in self.tokens():
            if token == "(":
                stack.append(([], offset))
            elif token == ")":
                if stack:
                    found.append(stack.pop())
            elif stack:
                stack[-1][0].append(token)
        return sorted(found, key=lambda item: item[1])

    def find_token(self, name: str) -> int | None:
        """Offset of the first use of ``name`` as a whole token (also as ``-name``, a type written unspaced)."""
        name = name.lower()
        for token, offset in self.tokens():
            if token == name:
                return offset
            if token == "-" + name:
                return offset + 1
        return None

    def is_type_position(self, offset: int) -> bool:
        """Whether the token at ``offset`` follows a ``-``, i.e. names a type."""
        tokens = self.tokens()
        for i, (token, start) in enumerate(tokens):
            if start <= offset < start + len(token):
                return token.startswith("-") or (i > 0 and tokens[i - 1][0] == "-")
        return False


def read_source(text_or_path: str | Path, kind: str) -> Source:
    """Accept a path or PDDL text; reject empty, binary and unreadable input with a clear error."""
    text_like = "(" in str(text_or_path) or "\n" in str(text_or_path) or len(str(text_or_path)) >= 4096
    if isinstance(text_or_path, Path) or not text_like:
        path = Path(text_or_path)
        if not path.exists():
            raise PDDLError(f"{kind} file not found", file=str(path))
        if path.is_dir():
            raise PDDLError(f"{kind} path is a directory, not a file", file=str(path))
        data = path.read_bytes()
        name = str(path)
    else:
        data = str(text_or_path).encode("utf-8")
        name = f"<{kind}>"
    if b"\x00" in data:
        raise PDDLError(f"{kind} is a binary file, not PDDL text", file=name)
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as exc:
        source = Source(data.decode("utf-8", errors="replace"), name)
        raise source.error(f"{kind} is not UTF-8 text", exc.start) from None
    if not text.strip() or not _COMMENT.sub("", text).strip():
        raise PDDLError(f"{kind} is empty", file=name)
    return Source(text, name)


def check_requirements(source: Source) -> None:
    """Refuse requirements and constructs the simulator does not implement, naming them."""
    tokens = source.tokens()
    for i, (token, _) in enumerate(tokens):
        if token == ":requirements" and i > 0 and tokens[i - 1][0] == "(":
            for req, req_offset in tokens[i + 1 :]:
                if req == ")":
                    break
                if req in UNSUPPORTED_REQUIREMENTS:
                    raise source.error(
                        f"requirement {UNSUPPORTED_REQUIREMENTS[req]} is not supported (declared as {req})",
                        req_offset,
                        UnsupportedRequirementError,
                    )
                if req not in SUPPORTED_REQUIREMENTS:
                    raise source.error(f"unknown requirement {req}", req_offset)
    for i in range(1, len(tokens)):
        construct = "(" + tokens[i][0]
        if tokens[i - 1][0] == "(" and construct in UNSUPPORTED_CONSTRUCTS:
            raise source.error(
                f"requirement {UNSUPPORTED_CONSTRUCTS[construct]} is not supported ({construct[1:]} found)",
                tokens[i - 1][1],
                UnsupportedRequirementError,
            )


def declared_name(source: Source, keyword: str) -> tuple[str | None, int | None]:
    """The name after ``(domain``, ``(problem`` or ``(:domain`` and its offset."""
    tokens = source.tokens()
    for i in range(1, len(tokens) - 1):
        if tokens[i][0] == keyword and tokens[i - 1][0] == "(":
            return tokens[i + 1][0], tokens[i + 1][1]
    return None, None
