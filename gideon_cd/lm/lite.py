"""The lite runtime: a small Qwen2 checkpoint run with numpy alone, for greedy state-mode planning on a CPU.

Why: importing torch and transformers' Qwen2 takes most of ``gideon-cd plan``'s
start-up (about 8 of its 9 CPU seconds on a 2-core machine), and for a model of a few
million parameters ``generate``'s per-call set-up costs more than the forward pass
itself. The forward pass of a Qwen2 decoder (RMSNorm, rotary positions,
grouped-query attention with q/k/v biases, a SwiGLU MLP, tied or separate output
embeddings) is a few matrix products, so this module runs it with numpy from the
checkpoint's ``model.safetensors``, and its ``tokenizer.json`` through ``tokenizers``.

It serves exactly one job: greedy decoding under the state constraint
(:class:`gideon_cd.decoding.constraint.TokenConstraint`), one token at a time with a
key/value cache, as :class:`gideon_cd.lm.generation.GenerationRun` asks of it, for one sequence
(:class:`LiteGeneration`) or for many decoded together (:class:`LiteRows`, what
``plan_many`` runs: their tokens packed into the same matrix products, and each
plan's cache kept from one step to the next). Every other mode
(sampling, beams, free, grammar, search) and every other architecture stays with
transformers: :func:`load_lite_model` refuses what it cannot run. Its logits agree
with transformers' to float32 rounding, and its greedy plans are the same
(``tests/lm/test_lite.py``); where two tokens' logits tie to the last bit the
lower id wins, as ``torch.argmax`` picks. ``plan()`` and ``plan_many()`` run a model folder
(the bundled one included) here by default wherever that gives transformers' tokens
(:func:`gideon_cd.lm.loading.planning_model`). Its forward passes run numpy's OpenBLAS on
one thread (:mod:`gideon_cd.lm.blas`).
"""

from __future__ import annotations

import json
import struct
from collections.abc import Hashable
from dataclasses import dataclass
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import numpy as np

from gideon_cd.errors import ModelError
from gideon_cd.lm.blas import with_one_blas_thread

LITE_MAX_PARAMETERS = 50_000_000  # above this the numpy forward pass loses to torch's kernels
_DTYPES = {"F32": np.float32, "F16": np.float16, "F64": np.float64}  # BF16 is read apart: numpy has no bfloat16


def read_safetensors(path: Path) -> dict[str, np.ndarray]:
    """The tensors of a ``.safetensors`` file as float32 numpy arrays (the format: a JSON header, then raw data)."""
    data = path.read_bytes()
    size, header = _safetensors_header(data[:8], lambda n: data[8 : 8 + n], path)
    body = memoryview(data)[8 + size :]
    tensors = {}
    for name, spec in header.items():
        if name == "__metadata__":
            continue
        begin, end = spec["data_offsets"]
        raw = body[begin:end]
        if spec["dtype"] == "BF16":  # the upper half of a float32
            bits = np.frombuffer(raw, dtype="<u2").astype(np.uint32) << 16
            array = bits.view(np.float32)
        elif spec["dtype"] in _DTYPES:
            array = np.frombuffer(raw, dtype=_DTYPES[spec["dtype"]]).astype(np.float32)
        else:
            raise ModelError(f"tensor {name}: dtype {spec['dtype']} is not a float type", file=str(path))
        tensors[name] = array.reshape(spec["shape"])
    return tensors


def stored_dtypes(path: Path) -> set[str]:
    """The dtypes (``"F32"``, ``"BF16"``...) of the tensors in a ``.safetensors`` file, from its header alone."""
    with path.open("rb") as stream:
        _, header = _safetensors_header(stream.read(8), stream.read, path)
    return {spec["dtype"] for name, spec in header.items() if name != "__metadata__"}


def _safetensors_header(first: bytes, read, path: Path) -> tuple[int, dict]:
    """The header's size and the header of a ``.safetensors`` file whose first 8 bytes are ``first``; ``read(n)``
    gives the next ``n`` bytes."""
    try:
        (size,) = struct.unpack("<Q", first)
        return size, json.loads(read(size))
    except (struct.error, ValueError) as exc:
        raise ModelError(f"not a safetensors file: {exc}", file=str(path)) from None


@dataclass(frozen=True)
class _Layer:
    """One decoder layer's weights, transposed for ``x @ w`` and with q/k/v and gate/up fused."""

    norm_in: np.ndarray
    qkv: np.ndarray
    qkv_bias: np.ndarray
    out: np.ndarray
    norm_post: np.ndarray
    gate_up: np.ndarray
    down: np.ndarray


class LiteQwen2:
    """A Qwen2 causal language model's forward pass in numpy, float32: one sequence, or several packed together."""

    def __init__(self, config: dict[str, Any], tensors: dict[str, np.ndarray]) -> None:
        self.config = SimpleNamespace(**config)
        self.hidden = int(config["hidden_size"])
        self.heads = int(config["num_attention_heads"])
        self.kv_heads = int(config.get("num_key_value_heads") or self.heads)
        self.head_dim = int(config.get("head_dim") or self.hidden // self.heads)
        self.eps = float(config.get("rms_norm_eps", 1e-6))
        rope = config.get("rope_parameters") or {}
        theta = float(rope.get("rope_theta", config.get("rope_theta", 10000.0)))
        if rope.get("rope_type", "default") != "default" or config.get("rope_scaling"):
            raise ModelError("the lite runtime runs default rotary positions only")
        self.inv_freq = 1.0 / theta ** (np.arange(0, self.head_dim, 2, dtype=np.float32) / self.head_dim)
        try:
            self.embed = tensors["model.embed_tokens.weight"]
            head = tensors.get("lm_head.weight")
            self.unembed = np.ascontiguousarray((self.embed if head is None else head).T)
            self.norm = tensors["model.norm.weight"]
            self.layers = [self._layer(tensors, i) for i in range(int(config["num_hidden_layers"]))]
        except KeyError as exc:
            raise ModelError(f"checkpoint lacks tensor {exc.args[0]}") from None
        self.parameters = sum(t.size for t in tensors.values())

    @staticmethod
    def _layer(t: dict[str, np.ndarray], i: int) -> _Layer:
        p = f"model.layers.{i}."
        attn, mlp = p + "self_attn.", p + "mlp."
        qkv = np.concatenate([t[attn + f"{n}_proj.weight"] for n in "qkv"]).T
        bias = np.concatenate([t[attn + f"{n}_proj.bias"] for n in "qkv"])
        gate_up = np.concatenate([t[mlp + "gate_proj.weight"], t[mlp + "up_proj.weight"]]).T
        return _Layer(
            norm_in=t[p + "input_layernorm.weight"],
            qkv=np.ascontiguousarray(qkv),
            qkv_bias=bias,
            out=np.ascontiguousarray(t[attn + "o_proj.weight"].T),
            norm_post=t[p + "post_attention_layernorm.weight"],
            gate_up=np.ascontiguousarray(gate_up),
            down=np.ascontiguousarray(t[mlp + "down_proj.weight"].T),
        )

    def new_cache(self, capacity: int = 128) -> KVCache:
        return KVCache(len(self.layers), self.kv_heads, self.head_dim, capacity)

    @with_one_blas_thread
    def forward(self, ids: list[int], cache: KVCache) -> np.ndarray:
        """Logits (float32) of the token after ``ids``, which continue the sequence in ``cache`` (extended in place)."""
        positions = np.arange(cache.length, cache.length + len(ids))
        x = self._decode(ids, positions, cache, None)
        cache.length += len(ids)
        return self._logits(x[-1:])[0]

    @with_one_blas_thread
    def forward_rows(self, new: list[list[int]], rows: np.ndarray, cache: RowsCache) -> np.ndarray:
        """Logits (rows x vocabulary) of the token after each ``new[i]``, which continues row ``rows[i]`` of ``cache``.

        The rows' tokens are packed into one matrix for every position-wise product (no
        padding); only attention pads them, to the longest row's new tokens, masked.
        """
        counts = np.array([len(ids) for ids in new])
        ends = np.cumsum(counts)
        row_of = np.repeat(np.arange(len(new)), counts)  # each packed token's index in ``rows``
        offset = np.arange(int(ends[-1])) - np.repeat(ends - counts, counts)  # its index among its row's new tokens
        starts = cache.lengths[rows]
        positions = starts[row_of] + offset
        width, span = int(counts.max()), int((starts + counts).max())
        if span > cache.keys.shape[3]:
            raise ModelError(f"the rows outgrew their cache of {cache.keys.shape[3]} positions")
        sees = np.arange(span)[None, None, :] <= (starts[:, None] + np.arange(width)[None, :])[:, :, None]
        mask = np.where(sees, np.float32(0.0), np.float32(-np.inf))[:, None, None]
        where = _RowsLayout(rows, row_of, offset, positions, starts, width, span, mask)
        x = self._decode(np.concatenate(new), positions, cache, where)
        cache.lengths[rows] += counts
        return self._logits(x[ends - 1])

    @with_one_blas_thread
    def packed_logits(self, ids: list[int], positions: list[int], visible: np.ndarray, keep: int) -> np.ndarray:
        """Logits of the last ``keep`` tokens of one packed row: token ``i`` at ``positions[i]`` sees the tokens
        ``j`` with ``visible[i, j]`` (search mode's tree of candidate answers after a shared prompt)."""
        x = self._decode(ids, np.asarray(positions), self.new_cache(capacity=len(ids)), visible)
        return self._logits(x[-keep:])

    def _logits(self, x: np.ndarray) -> np.ndarray:
        return _rms_norm(x, self.norm, self.eps) @ self.unembed

    def _decode(self, ids, positions: np.ndarray, cache, visible) -> np.ndarray:
        """The last layer's hidden states of ``ids``: one sequence's (``cache`` a :class:`KVCache`, ``visible`` (new x
        all) replacing the causal mask), or packed rows' (``cache`` a :class:`RowsCache`, ``visible`` their layout)."""
        x = self.embed[ids]
        angles = positions.astype(np.float32)[:, None] * self.inv_freq[None, :]
        cos, sin = np.cos(angles), np.sin(angles)
        q_size, kv_size, n = self.heads * self.head_dim, self.kv_heads * self.head_dim, len(ids)
        if visible is None and n > 1:
            visible = np.arange(cache.length + n)[None, :] <= (cache.length + np.arange(n))[:, None]
        for index, layer in enumerate(self.layers):
            qkv = _rms_norm(x, layer.norm_in, self.eps) @ layer.qkv + layer.qkv_bias
            q = _rotate(qkv[:, :q_size].reshape(n, self.heads, self.head_dim), cos, sin)
            k = _rotate(qkv[:, q_size : q_size + kv_size].reshape(n, self.kv_heads, self.head_dim), cos, sin)
            v = qkv[:, q_size + kv_size :].reshape(n, self.kv_heads, self.head_dim)
            if isinstance(visible, _RowsLayout):
                attended = self._rows_attention(q, k, v, cache, index, visible)
            else:
                keys, values = cache.extend(index, k, v)
                attended = self._attention(q, keys, values, visible)
            x = x + attended @ layer.out
            hidden = _rms_norm(x, layer.norm_post, self.eps) @ layer.gate_up
            gate, up = hidden[:, : hidden.shape[1] // 2], hidden[:, hidden.shape[1] // 2 :]
            x = x + _silu_times(gate, up) @ layer.down
        return x

    def _attention(self, q: np.ndarray, keys: np.ndarray, values: np.ndarray, visible: np.ndarray | None) -> np.ndarray:
        """Grouped-query attention of the new positions ``q`` over the cached keys they may see (``None``: all)."""
        new = q.shape[0]
        group = self.heads // self.kv_heads
        # per key/value head, its group of query heads' new positions as rows: (kv_heads, group * new, dim)
        q = q.reshape(new, self.kv_heads, group, self.head_dim).transpose(1, 2, 0, 3)
        q = q.reshape(self.kv_heads, group * new, self.head_dim)
        scores = (q @ keys.transpose(0, 2, 1)) * np.float32(1.0 / np.sqrt(self.head_dim))
        if visible is not None:
            scores = scores.reshape(self.kv_heads, group, new, -1)
            scores = np.where(visible, scores, np.float32(-np.inf)).reshape(self.kv_heads, group * new, -1)
        _softmax_in_place(scores)
        out = (scores @ values).reshape(self.kv_heads, group, new, self.head_dim)
        return out.transpose(2, 0, 1, 3).reshape(new, self.heads * self.head_dim)

    def _rows_attention(self, q, k, v, cache: RowsCache, layer: int, at: _RowsLayout) -> np.ndarray:
        """Causal grouped-query attention of packed rows' new positions, each over its own row's cache."""
        rows_of = at.rows[at.row_of]
        cache.keys[layer][rows_of, :, at.positions] = k
        cache.values[layer][rows_of, :, at.positions] = v
        keys = cache.keys[layer][at.rows, :, : at.span]  # (rows, kv_heads, span, dim)
        values = cache.values[layer][at.rows, :, : at.span]
        count, group, width, dim = len(at.rows), self.heads // self.kv_heads, at.width, self.head_dim
        padded = np.zeros((count, width, self.heads, dim), dtype=np.float32)
        padded[at.row_of, at.offset] = q * np.float32(1.0 / np.sqrt(dim))
        padded = padded.reshape(count, width, self.kv_heads, group, dim).transpose(0, 2, 3, 1, 4)
        padded = padded.reshape(count, self.kv_heads, group * width, dim)
        scores = (padded @ keys.transpose(0, 1, 3, 2)).reshape(count, self.kv_heads, group, width, at.span)
        scores += at.mask
        _softmax_in_place(scores)
        out = scores.reshape(count, self.kv_heads, group * width, at.span) @ values
        out = out.reshape(count, self.kv_heads, group, width, dim).transpose(0, 3, 1, 2, 4)
        return out.reshape(count, width, self.heads * dim)[at.row_of, at.offset]


@dataclass(frozen=True)
class _RowsLayout:
    """Where packed tokens sit: ``rows`` (cache rows), each token's index in them, its offset among its row's new
    tokens and its position; each row's cached length before them; the most new tokens and positions of a row."""

    rows: np.ndarray
    row_of: np.ndarray
    offset: np.ndarray
    positions: np.ndarray
    starts: np.ndarray
    width: int
    span: int
    mask: np.ndarray  # (rows, 1, 1, width, span): 0 where a new position sees a key, minus infinity where not


class RowsCache:
    """Keys and values of several sequences, per layer: (layers, rows, heads, capacity, dim), each row's length."""

    def __init__(self, layers: int, rows: int, heads: int, dim: int, capacity: int) -> None:
        self.lengths = np.zeros(rows, dtype=np.int64)
        self.keys = np.zeros((layers, rows, heads, capacity, dim), dtype=np.float32)
        self.values = np.zeros_like(self.keys)

    def fit(self, rows: int, capacity: int) -> None:
        """Grow to at least ``rows`` rows of ``capacity`` positions (doubling), keeping what is held."""
        have_rows, have = self.keys.shape[1], self.keys.shape[3]
        if rows <= have_rows and capacity <= have:
            return
        more_rows = 0 if rows <= have_rows else max(rows, 2 * have_rows) - have_rows
        more = 0 if capacity <= have else max(capacity, 2 * have) - have
        pad = ((0, 0), (0, more_rows), (0, 0), (0, more), (0, 0))
        self.keys, self.values = np.pad(self.keys, pad), np.pad(self.values, pad)
        self.lengths = np.pad(self.lengths, (0, more_rows))


class KVCache:
    """Keys and values of one sequence, per layer, grown in place (capacity doubles)."""

    def __init__(self, layers: int, heads: int, dim: int, capacity: int = 128) -> None:
        self.length = 0
        self.keys = np.zeros((layers, heads, capacity, dim), dtype=np.float32)
        self.values = np.zeros_like(self.keys)

    def extend(self, layer: int, k: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Add the new positions' keys and values of ``layer``; return all of that layer's so far."""
        end = self.length + k.shape[0]
        if end > self.keys.shape[2]:
            grow = max(end, 2 * self.keys.shape[2]) - self.keys.shape[2]
            pad = ((0, 0), (0, 0), (0, grow), (0, 0))
            self.keys, self.values = np.pad(self.keys, pad), np.pad(self.values, pad)
        self.keys[layer, :, self.length : end] = k.transpose(1, 0, 2)
        self.values[layer, :, self.length : end] = v.transpose(1, 0, 2)
        return self.keys[layer, :, :end], self.values[layer, :, :end]


def _softmax_in_place(scores: np.ndarray) -> None:
    """Softmax over the last axis, in place (minus infinity: weight 0; every row has a finite entry)."""
    scores -= scores.max(axis=-1, keepdims=True)
    np.exp(scores, out=scores)
    scores /= scores.sum(axis=-1, keepdims=True)


def _silu_times(gate: np.ndarray, up: np.ndarray) -> np.ndarray:
    """SwiGLU's ``silu(gate) * up`` in one buffer (these temporaries cost as much as the MLP's products)."""
    out = np.negative(gate)
    np.exp(out, out=out)
    out += 1.0
    np.divide(gate, out, out=out)
    out *= up
    return out


def _rms_norm(x: np.ndarray, weight: np.ndarray, eps: float) -> np.ndarray:
    return x / np.sqrt(np.mean(x * x, axis=-1, keepdims=True) + np.float32(eps)) * weight


def _rotate(x: np.ndarray, cos: np.ndarray, sin: np.ndarray) -> np.ndarray:
    """Rotary positions on (positions, heads, dim): the halves of each head rotated by the position's angles."""
    half = x.shape[-1] // 2
    first, second = x[..., :half], x[..., half:]
    c, s = cos[:, None, :], sin[:, None, :]
    return np.concatenate([first * c - second * s, second * c + first * s], axis=-1)


class LiteTokenizer:
    """The parts of a transformers fast tokenizer that planning reads, over a ``tokenizers`` backend.

    ``__call__``, ``decode``, ``convert_tokens_to_ids``, the EOS/PAD/UNK tokens and ids,
    ``len``, ``vocab_size``, ``added_tokens_decoder``, ``all_special_ids`` and
    ``backend_tokenizer``: what :func:`gideon_cd.lm.prompts.prompt_ids`,
    :func:`gideon_cd.decoding.vocab.token_texts` and the constraint use.
    """

    def __init__(self, folder: Path) -> None:
        from tokenizers import Tokenizer

        try:
            self.backend_tokenizer = Tokenizer.from_file(str(folder / "tokenizer.json"))
            config = json.loads((folder / "tokenizer_config.json").read_text())
        except Exception as exc:  # OSError, ValueError, or the tokenizers library's own exception type
            raise ModelError(f"cannot read the tokenizer: {exc}", file=str(folder)) from None
        self.added_tokens_decoder = self.backend_tokenizer.get_added_tokens_decoder()
        self.eos_token = _token_text(config.get("eos_token"))
        self.pad_token = _token_text(config.get("pad_token"))
        self.unk_token = _token_text(config.get("unk_token"))
        self.eos_token_id = self._id(self.eos_token)
        self.pad_token_id = self._id(self.pad_token)
        self.unk_token_id = self._id(self.unk_token)
        named = {self.eos_token_id, self.pad_token_id, self.unk_token_id} - {None}
        self.all_special_ids = sorted(named | {i for i, t in self.added_tokens_decoder.items() if t.special})
        self.vocab_size = self.backend_tokenizer.get_vocab_size(with_added_tokens=False)

    def _id(self, token: str | None) -> int | None:
        return None if token is None else self.backend_tokenizer.token_to_id(token)

    def __len__(self) -> int:
        return self.backend_tokenizer.get_vocab_size(with_added_tokens=True)

    def __call__(self, text: str, add_special_tokens: bool = True) -> dict[str, list[int]]:
        return {"input_ids": self.backend_tokenizer.encode(text, add_special_tokens=add_special_tokens).ids}

    def decode(self, ids: list[int], skip_special_tokens: bool = False, **_: Any) -> str:
        return self.backend_tokenizer.decode(list(ids), skip_special_tokens=skip_special_tokens)

    def convert_tokens_to_ids(self, tokens: list[str]) -> list[int | None]:
        return [self.backend_tokenizer.token_to_id(t) for t in tokens]


def _token_text(value: Any) -> str | None:
    """A special token as ``tokenizer_config.json`` writes it: a string, or an AddedToken record."""
    if isinstance(value, dict):
        return value.get("content")
    return value


def lite_supported(folder: Path) -> str | None:
    """Why the lite runtime cannot run the checkpoint in ``folder`` (``None``: it can)."""
    try:
        _lite_config(folder)
    except ModelError as exc:
        return exc.message
    return None


def _lite_config(folder: Path) -> dict[str, Any]:
    """The checkpoint's ``config.json``, once it is known the lite runtime can run it (else a ModelError why not)."""
    try:
        config = json.loads((folder / "config.json").read_text())
    except (OSError, ValueError):
        raise ModelError("no readable config.json", file=str(folder)) from None
    if config.get("model_type") != "qwen2":
        raise ModelError(f"model type {config.get('model_type')!r}, not qwen2", file=str(folder))
    for name in ("model.safetensors", "tokenizer.json", "tokenizer_config.json"):
        if not (folder / name).is_file():
            raise ModelError(f"no {name}", file=str(folder))
    size = (folder / "model.safetensors").stat().st_size
    if size > 4 * LITE_MAX_PARAMETERS:
        too_big = f"{size / 1e6:.0f} MB of weights: more than the lite runtime's {LITE_MAX_PARAMETERS:,} parameters"
        raise ModelError(too_big, file=str(folder))
    return config


def load_lite_model(folder: str | Path | None = None):
    """The checkpoint in ``folder`` (``None``: the bundled model) as a :class:`~gideon_cd.lm.loading.LoadedModel`
    whose model is a :class:`LiteQwen2` and whose tokenizer a :class:`LiteTokenizer`; a ModelError if it cannot be."""
    from gideon_cd.lm.loading import describe_gideon_config
    from gideon_cd.resources import default_model_dir

    path = default_model_dir() if folder is None else Path(folder)
    try:
        config = _lite_config(path)
    except ModelError as exc:
        raise ModelError(f"the lite runtime cannot run this model: {exc.message}", file=str(path)) from None
    model = LiteQwen2(config, read_safetensors(path / "model.safetensors"))
    return describe_gideon_config(model, LiteTokenizer(path), name=str(folder or path), device="cpu")


class LiteGeneration:
    """Greedy decoding under the state constraint, token by token, in the caller's thread.

    The same interface as :class:`gideon_cd.lm.generation._GenerateThread` (``tokens``,
    ``error``, ``ids``, ``join``), so a :class:`~gideon_cd.lm.generation.GenerationRun` streams its
    actions the same way: ``should_stop`` is asked after each token, as ``generate``'s
    stopping criterion is, and generation also ends at EOS/PAD or after ``max_new_tokens``.
    """

    def __init__(self, model: LiteQwen2, prompt: list[int], row: GreedyRow, reuse: PromptCache | None = None):
        self.model, self.prompt, self.row, self.reuse = model, prompt, row, reuse
        self.error: BaseException | None = None
        self.ids = None  # generate's output tensor; every token is streamed here, so none is needed

    def tokens(self):
        """Each chosen token id (:class:`GreedyRow`'s choice), from a key/value cache of this sequence.

        A failure of the model itself ends the tokens and is kept in :attr:`error`, as a
        failure inside ``generate``'s thread is (the run reports it as an internal error).
        """
        row = self.row
        reuse = self.reuse if self.reuse is not None else PromptCache()
        cache, ids = reuse.start(self.model, self.prompt)
        while not row.done:
            try:
                logits = self.model.forward(ids, cache)
            except Exception as exc:  # noqa: BLE001 -- handed to the run, which reports it
                reuse.held = []  # the cache may hold part of this call: read the next prompt whole
                self.error = exc
                return
            reuse.held.extend(ids)
            token = row.choose(logits)
            yield token
            ids = [token]

    def join(self) -> None:
        pass


class PromptCache:
    """The key/value cache of one plan's consecutive generations, and the token ids it holds.

    Each step of a stepwise plan prompts the model again. The prompt's first lines (the domain and the
    unmet goals: 1,214 of 1,415 tokens at 120 blocks) change less often than its helpful line, so a step
    re-reads only the tokens after those it shares with what the cache holds, as :class:`LiteRows` does for
    batched plans. Positions are those of reading the whole prompt again. One plan's steps run one after
    another, so one cache serves them all.
    """

    def __init__(self) -> None:
        self.cache: KVCache | None = None
        self.held: list[int] = []

    def start(self, model: LiteQwen2, prompt: list[int]) -> tuple[KVCache, list[int]]:
        """The cache cut to what ``prompt`` can reuse of it (:func:`_reusable`), and the ids still to read."""
        if self.cache is None:
            self.cache = model.new_cache()
        keep = _reusable(self.held, prompt)
        self.cache.length, self.held = keep, self.held[:keep]
        return self.cache, prompt[keep:]


class GreedyRow:
    """One sequence's greedy choices under the state constraint: the allowed id with the highest logit (the
    lowest id among equal ones, as ``torch.argmax`` picks), until EOS/PAD, ``should_stop``, or ``max_new_tokens``."""

    def __init__(self, constraint, tree, should_stop, max_new_tokens: int) -> None:
        self.constraint, self.should_stop, self.max_new_tokens = constraint, should_stop, max_new_tokens
        self.cursor = constraint.start(tree)
        self.tokens: list[int] = []
        self.done = max_new_tokens < 1

    def choose(self, logits: np.ndarray) -> int:
        """The next token after these logits (recorded in :attr:`tokens`; :attr:`done` says whether it was the last)."""
        allowed = self.constraint.allowed(self.cursor)
        scores = logits[allowed]
        token = int(allowed[scores == scores.max()].min())
        self.tokens.append(token)
        self.cursor = self.constraint.advance(self.cursor, token)
        stop = token in self.constraint.end_ids or self.should_stop(token)
        self.done = stop or len(self.tokens) >= self.max_new_tokens
        return token


class LiteRows:
    """Rows decoded together on the lite runtime, each keeping its key/value cache from one call to the next.

    A row is named by a key (a plan in a batch, say): its next prompt re-reads only the
    tokens after those it shares with what its cache holds, so consecutive step prompts
    of one plan (the same header, a state line that changes from its first changed fact
    on) cost only their new part. Positions and keys are those of reading the whole
    prompt again, so the choices are the same (up to float rounding).
    """

    def __init__(self, model: LiteQwen2) -> None:
        self.model = model
        self.cache = RowsCache(len(model.layers), 0, model.kv_heads, model.head_dim, 0)
        self.slots: dict[Hashable, int] = {}  # key -> its row of the cache
        self.held: list[list[int]] = []  # each row's token ids in the cache
        self.free: list[int] = []

    def decode(
        self, prompts: list[list[int]], rows: list[GreedyRow], keys: list[Hashable] | None = None
    ) -> list[list[int]]:
        """Each row's greedy tokens after its prompt, one forward pass a token for all the rows not done yet; with
        no ``keys`` the rows are new ones, released after."""
        temporary = keys is None
        keys = [object() for _ in prompts] if temporary else keys
        slots = [self._slot(key) for key in keys]
        self.cache.fit(len(self.held), max(len(p) for p in prompts) + max(r.max_new_tokens for r in rows))
        pending: dict[int, list[int]] = {}
        for i, (slot, prompt) in enumerate(zip(slots, prompts)):
            keep = _reusable(self.held[slot], prompt)
            self.held[slot] = self.held[slot][:keep]
            self.cache.lengths[slot] = keep
            if not rows[i].done:
                pending[i] = prompt[keep:]
        while pending:
            active = list(pending)
            logits = self.model.forward_rows(list(pending.values()), np.array([slots[i] for i in active]), self.cache)
            for i in active:
                self.held[slots[i]].extend(pending.pop(i))
            for i, row_logits in zip(active, logits):
                token = rows[i].choose(row_logits)
                if not rows[i].done:
                    pending[i] = [token]
        if temporary:
            for key in keys:
                self.release(key)
        return [r.tokens for r in rows]

    def release(self, key: Hashable) -> None:
        """Free ``key``'s row for another (a plan that ended)."""
        slot = self.slots.pop(key, None)
        if slot is not None:
            self.held[slot] = []
            self.free.append(slot)

    def _slot(self, key: Hashable) -> int:
        if key not in self.slots:
            if self.free:
                self.slots[key] = self.free.pop()
            else:
                self.slots[key] = len(self.held)
                self.held.append([])
        return self.slots[key]


def _reusable(held: list[int], prompt: list[int]) -> int:
    """How many of a cache's ``held`` ids serve ``prompt``: those it shares from the start, less its last token
    at least, which is read again for the logits of the token after it."""
    return min(_shared_prefix(held, prompt), len(prompt) - 1)


def _shared_prefix(a: list[int], b: list[int]) -> int:
    """How many ids ``a`` and ``b`` share from their start."""
    n = 0
    for x, y in zip(a, b):
        if x != y:
            break
        n += 1
    return n
