"""PDDL text handling before and around tarski: reading, requirements, error locations.

tarski reports syntax errors with a line and column but semantic ones (an
undeclared predicate, a wrong arity, an object of the wrong type) by name only.
This module keeps the source text and finds the place such a name is used, so
every load error points at a line and column.
"""

from __future__ import annotations

import os
import re
import stat
from dataclasses import dataclass
from functools import cached_property

from gideon_cd.errors import GideonError, PDDLError, UnsupportedRequirementError
from gideon_cd.pddl.costs import check_numeric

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
        ":action-costs",  # the cost effects and functions only: gideon_cd.pddl.costs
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
}
# Constructs that imply an unsupported requirement even when it is not declared ((:functions is read where the
# domain declares :action-costs; gideon_cd.pddl.costs then refuses every use of it but action costs).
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

    @classmethod
    def from_file(cls, path: str | os.PathLike, kind: str, max_bytes: int | None = None) -> Source:
        """The PDDL file at ``path`` (``kind``: ``domain`` or ``problem``); unreadable, binary, non-UTF-8
        and empty files, and those that are no regular file or larger than ``max_bytes`` (see
        :func:`read_file_bytes`), are refused with an error naming the file."""
        if not isinstance(path, (str, os.PathLike)):
            raise TypeError(f"a {kind} path must be a str or os.PathLike, not {type(path).__name__}")
        data = read_file_bytes(path, kind, PDDLError, text_reader="parse_task", max_bytes=max_bytes)
        name = str(path)
        if b"\x00" in data:
            raise PDDLError(f"{kind} is a binary file, not PDDL text", file=name)
        try:
            text = data.decode("utf-8")
        except UnicodeDecodeError as exc:
            source = cls(data.decode("utf-8", errors="replace"), name)
            raise source.error(f"{kind} is not UTF-8 text", exc.start) from None
        return cls._checked(text, name, kind)

    @classmethod
    def from_text(cls, text: str, kind: str, name: str | None = None) -> Source:
        """PDDL ``text``, reported under ``name`` (default ``<domain>``/``<problem>``); never opens a file."""
        if not isinstance(text, str):
            raise TypeError(f"{kind} text must be a str, not {type(text).__name__} (files go to load_task)")
        name = name or f"<{kind}>"
        if "\x00" in text:
            raise PDDLError(f"{kind} is binary data, not PDDL text", file=name)
        return cls._checked(text, name, kind)

    @classmethod
    def _checked(cls, text: str, name: str, kind: str) -> Source:
        if not text.strip() or not _COMMENT.sub("", text).strip():
            raise PDDLError(f"{kind} is empty", file=name)
        return cls(text, name)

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


MAX_FILE_BYTES = 16 * 1024 * 1024  # the default limit on one input file (a domain, problem or plan)
MAX_FILE_ENV = "GIDEON_CD_MAX_FILE_MB"  # the environment variable that changes it, in MiB (for the CLI)


def max_file_bytes() -> int:
    """The limit on one input file: :data:`MAX_FILE_ENV` in MiB where it is set to a number, else 16 MiB."""
    value = os.environ.get(MAX_FILE_ENV, "").strip()
    try:
        return max(0, int(float(value) * 1024 * 1024)) if value else MAX_FILE_BYTES
    except ValueError:
        return MAX_FILE_BYTES


def read_file_bytes(
    path: str | os.PathLike, kind: str, error: type[GideonError], text_reader: str, max_bytes: int | None = None
) -> bytes:
    """The bytes of the regular file at ``path``; anything else raises ``error`` naming the file, at once.

    The file is checked first (:func:`check_input_file`: never a device, FIFO or socket, never larger than
    ``max_bytes``), and at most ``max_bytes + 1`` bytes are read, so a file that grows meanwhile is refused too.
    """
    name = str(path)
    limit = max_file_bytes() if max_bytes is None else max_bytes
    check_input_file(path, kind, error, text_reader, limit)
    try:
        fd = os.open(path, os.O_RDONLY | getattr(os, "O_NONBLOCK", 0))  # never waits, should a FIFO replace it
    except OSError as exc:
        raise error(f"{kind} file cannot be read: {exc.strerror}", file=name) from None
    with os.fdopen(fd, "rb") as file:
        mode = os.fstat(fd).st_mode
        if not stat.S_ISREG(mode):
            raise error(f"{kind} path is {_file_kind(mode)}, not a regular file: it is not read", file=name)
        try:
            data = file.read(limit + 1)
        except OSError as exc:
            raise error(f"{kind} file cannot be read: {exc.strerror}", file=name) from None
    if len(data) > limit:
        raise _too_large(kind, name, error, limit)
    return data


def check_input_file(
    path: str | os.PathLike,
    kind: str,
    error: type[GideonError] = GideonError,
    text_reader: str = "parse_task",
    max_bytes: int | None = None,
) -> None:
    """Refuse, without opening it, what :func:`read_file_bytes` would not read: ``error`` naming the file.

    A missing file, a folder, a device (``/dev/zero``), a FIFO or a socket (``os.stat``), and a file larger
    than ``max_bytes`` (default :func:`max_file_bytes`). A path that does not exist but reads like text (it
    has a parenthesis or a newline) gets a hint that text goes to ``text_reader``: the loaders never take
    text for a path or a path for text. A command checks its files so before it loads a model.
    """
    name = str(path)
    limit = max_file_bytes() if max_bytes is None else max_bytes
    try:
        info = os.stat(path)
    except (OSError, ValueError):  # missing, a name too long for the file system, or with a NUL in it
        info = None
    if info is None:
        if "(" in name or "\n" in name:
            where = f"<{kind}>"
            raise error(f"{kind} file not found: this is text, not a path (text goes to {text_reader})", file=where)
        raise error(f"{kind} file not found", file=name)
    if stat.S_ISDIR(info.st_mode):
        raise error(f"{kind} path is a directory, not a file", file=name)
    if not stat.S_ISREG(info.st_mode):
        raise error(f"{kind} path is {_file_kind(info.st_mode)}, not a regular file: it is not read", file=name)
    if info.st_size > limit:
        raise _too_large(kind, name, error, limit)


def _file_kind(mode: int) -> str:
    """What a file that is not a regular one is, in words."""
    if stat.S_ISCHR(mode) or stat.S_ISBLK(mode):
        return "a device"
    if stat.S_ISFIFO(mode):
        return "a FIFO (named pipe)"
    if stat.S_ISSOCK(mode):
        return "a socket"
    return "a special file"


def _too_large(kind: str, name: str, error: type[GideonError], limit: int) -> GideonError:
    mib = limit / (1024 * 1024)
    size = f"{mib:g} MiB" if mib >= 1 else f"{limit:,} bytes"
    return error(
        f"{kind} file is larger than {size}, the limit on one input file "
        f"(set the environment variable {MAX_FILE_ENV} to a number of MiB to raise it)",
        file=name,
    )


def check_requirements(source: Source) -> None:
    """Refuse requirements and constructs the simulator does not implement, naming them and their place."""
    tokens = source.tokens()
    declared: set[str] = set()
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
                declared.add(req)
    for i in range(1, len(tokens)):
        construct = "(" + tokens[i][0]
        if construct == "(:functions" and ":action-costs" in declared:
            continue
        if tokens[i - 1][0] == "(" and construct in UNSUPPORTED_CONSTRUCTS:
            hint = "; action costs need the requirement :action-costs" if construct == "(:functions" else ""
            raise source.error(
                f"requirement {UNSUPPORTED_CONSTRUCTS[construct]} is not supported ({construct[1:]} found{hint})",
                tokens[i - 1][1],
                UnsupportedRequirementError,
            )
    check_numeric(source)


def declared_name(source: Source, keyword: str) -> tuple[str | None, int | None]:
    """The name after ``(domain``, ``(problem`` or ``(:domain`` and its offset."""
    tokens = source.tokens()
    for i in range(1, len(tokens) - 1):
        if tokens[i][0] == keyword and tokens[i - 1][0] == "(":
            return tokens[i + 1][0], tokens[i + 1][1]
    return None, None
