"""Load a causal language model and its tokenizer for planning.

``model`` may be a local directory, a hub id, an already :class:`LoadedModel`, a
``(model, tokenizer)`` pair, or ``None`` for the bundled default
(:func:`gideon_cd.resources.default_model_dir`). The device is CUDA when
available, else CPU; the dtype is the checkpoint's own. The last model loaded
by path is kept (:data:`MODEL_CACHE_SIZE`), so a service or a loop that plans many
problems with ``model="DIR"`` loads it once, while a benchmark over a folder of
checkpoints holds one model at a time: a new one is loaded only after the old
one is dropped from the cache (and its memory collected). :func:`release_model`
forgets one early. A trained gideon-cd model records ``gideon_prompt_format``
and ``gideon_domains`` in its ``config.json`` (newer ones also ``gideon_canonical_names``,
``gideon_constant_facts`` and ``gideon_domain_texts``, kept in :attr:`LoadedModel.extra`);
other models get the ``gideon`` format.

:func:`planning_model` is what ``plan()`` and ``plan_many()`` load a model with: the lite
runtime (:mod:`gideon_cd.lm.lite`, numpy, no torch import) wherever it gives the tokens
transformers gives, else :func:`load_model`. It keeps the last lite model it loaded
(:data:`LITE_CACHE_SIZE`) beside the cache above.
"""

from __future__ import annotations

import gc
import threading
from collections import OrderedDict
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from gideon_cd.decoding.modes import Mode, check_mode
from gideon_cd.errors import GideonError, ModelError
from gideon_cd.lm.options import PlanOptions
from gideon_cd.lm.prompts import DEFAULT_FORMAT, PROMPT_FORMATS, constant_facts_from_config
from gideon_cd.resources import default_model_dir

MODEL_CACHE_SIZE = 1  # models kept by (path, device); one 1.5B checkpoint is several GB
LITE_CACHE_SIZE = 1  # lite models kept by folder, apart from those: at most 50M parameters, 200 MB
RUNTIMES = ("auto", "lite", "torch")  # planning_model's choices: auto picks lite where it gives the same tokens
LITE_MODES = (Mode.STATE, Mode.SEARCH)  # what the lite runtime decodes (greedily) or scores
_CACHE: OrderedDict[tuple[str, str], LoadedModel] = OrderedDict()
_LITE_CACHE: OrderedDict[str, LoadedModel] = OrderedDict()
_LOCK = threading.Lock()
_dropped = False  # a model left the cache since the last load: collect garbage before loading the next


@dataclass(frozen=True)
class LoadedModel:
    """A model ready to plan with: weights, tokenizer, prompt format, and what it was trained on."""

    model: Any
    tokenizer: Any
    prompt_format: str = DEFAULT_FORMAT
    name: str = "<in-memory>"
    domains: tuple[str, ...] = ()
    device: str = "cpu"
    extra: dict = field(default_factory=dict, compare=False, repr=False)


def pad_token_id(tokenizer: Any) -> int | None:
    """The id to pad with: the tokenizer's pad token, else EOS (the usual stand-in). The tokenizer is not changed."""
    return tokenizer.pad_token_id if tokenizer.pad_token_id is not None else tokenizer.eos_token_id


def hide_loading_bars() -> None:
    """Turn off transformers' (and the hub's) progress bars, process-wide.

    For programs that own their process: ``gideon-cd plan`` prints one line per
    action, not loading bars. Library functions never call it.
    """
    from transformers.utils import logging as hf_logging

    hf_logging.disable_progress_bar()


def is_lite(loaded: LoadedModel) -> bool:
    """Whether ``loaded`` runs on the numpy lite runtime (:mod:`gideon_cd.lm.lite`) rather than torch."""
    from gideon_cd.lm.lite import LiteQwen2

    return isinstance(loaded.model, LiteQwen2)


def default_device() -> str:
    import torch

    return "cuda" if torch.cuda.is_available() else "cpu"


def _describe(model, tokenizer, name: str, device: str | None) -> LoadedModel:
    try:
        current = str(next(model.parameters()).device)
    except (StopIteration, AttributeError):
        current = "cpu"
    if device is not None and current != device:
        model = model.to(device)
        current = device
    model.eval()
    return describe_gideon_config(model, tokenizer, name, current)


def describe_gideon_config(model, tokenizer, name: str, device: str) -> LoadedModel:
    """A :class:`LoadedModel` of ``model`` on ``device``, with what its ``config`` records of its gideon-cd training."""
    config = getattr(model, "config", None)
    fmt = getattr(config, "gideon_prompt_format", None) or DEFAULT_FORMAT
    if fmt not in PROMPT_FORMATS:
        raise ModelError(f"model config names prompt format {fmt!r}; known: {', '.join(PROMPT_FORMATS)}", file=name)
    domains = tuple(getattr(config, "gideon_domains", None) or ())
    extra = {
        "canonical_names": bool(getattr(config, "gideon_canonical_names", False)),
        "constant_facts": constant_facts_from_config(getattr(config, "gideon_constant_facts", None)),
        "domain_texts": dict(getattr(config, "gideon_domain_texts", None) or {}),
        "pruning_check": getattr(config, "gideon_pruning_check", None),
        "length_check": getattr(config, "gideon_length_check", None),
    }
    return LoadedModel(model, tokenizer, fmt, name, domains, device, extra=extra)


def load_model(model: Any = None, device: str | None = None) -> LoadedModel:
    """Resolve ``model`` (see the module docstring) to a :class:`LoadedModel`; errors are one-line ModelErrors."""
    if isinstance(model, LoadedModel):
        if device is None or model.device == device:
            return model
        return _describe(model.model, model.tokenizer, model.name, device)
    if isinstance(model, tuple | list) and len(model) == 2:
        return _describe(model[0], model[1], "<in-memory>", device)
    if model is None:
        path = default_model_dir()
        if not (path / "config.json").is_file():
            raise ModelError(
                "no bundled model yet: pass --model / model= with a trained model directory or hub id", file=str(path)
            )
        model = path
    if not isinstance(model, str | Path):
        raise ModelError(f"cannot use {type(model).__name__} as a model: give a path, hub id or (model, tokenizer)")
    name = str(model)
    device = device or default_device()
    key = (str(Path(name).resolve()) if Path(name).exists() else name, device)
    global _dropped
    with _LOCK:
        cached = _CACHE.get(key)
        if cached is not None:
            _CACHE.move_to_end(key)
            return cached
        while len(_CACHE) >= MODEL_CACHE_SIZE:
            _CACHE.popitem(last=False)
            _dropped = True
        if _dropped:  # a model in a reference cycle is freed only by a collection: do it before the next arrives
            gc.collect()
            _dropped = False
        loaded = _CACHE[key] = _load(name, device)
        return loaded


def release_model(model: LoadedModel | None = None) -> None:
    """Forget ``model`` (every model when ``None``) from the cache, so it is freed once the caller drops it too."""
    global _dropped
    with _LOCK:
        for cache in (_CACHE, _LITE_CACHE):
            for key in [k for k, v in cache.items() if model is None or v is model]:
                del cache[key]
                _dropped = True


def planning_model(
    model: Any,
    mode: Mode | str,
    options: PlanOptions | None = None,
    *,
    runtime: str = "auto",
    device: str | None = None,
) -> LoadedModel:
    """The model to plan ``mode`` with ``options``: ``model`` (as :func:`load_model` takes it) on ``runtime``.

    ``auto``: a model folder (``None``: the bundled one) runs on the lite runtime where that gives
    the tokens transformers gives (:func:`runs_on_lite`); anything else (sampling, beams, free and
    grammar modes, a GPU, a large model, a hub id) goes to :func:`load_model`. ``lite`` insists on
    the lite runtime (a :class:`GideonError` says why it cannot), ``torch`` is :func:`load_model`. A
    :class:`LoadedModel` or ``(model, tokenizer)`` pair is used as given, whatever ``runtime``: its
    runtime was chosen when it was loaded.
    """
    if runtime == "lite" and not isinstance(model, LoadedModel | tuple | list):
        refusal = lite_request_refusal(mode, options or PlanOptions(), device)
        if refusal is not None:
            raise GideonError(refusal)
        if not isinstance(model, str | Path | None):
            raise ModelError(f"the lite runtime loads a model folder, not a {type(model).__name__}")
        return _cached_lite(default_model_dir() if model is None else Path(model))
    if runs_on_lite(model, mode, options, runtime=runtime, device=device) and not isinstance(model, LoadedModel):
        return _cached_lite(default_model_dir() if model is None else Path(model))
    return load_model(model, device=device)


def runs_on_lite(
    model: Any,
    mode: Mode | str,
    options: PlanOptions | None = None,
    *,
    runtime: str = "auto",
    device: str | None = None,
) -> bool:
    """Whether :func:`planning_model` plans this request on the lite runtime (without loading anything).

    On ``auto``: a folder (``None``: the bundled model) holding a float32 Qwen2 checkpoint the lite
    runtime can run (:func:`~gideon_cd.lm.lite.lite_supported`), for a request it can plan
    (:func:`lite_request_refusal`: greedy state or search mode, no ``generate`` options, the CPU).
    A :class:`LoadedModel` runs where it was loaded.
    """
    if runtime not in RUNTIMES:
        raise GideonError(f"runtime must be one of {', '.join(RUNTIMES)}, got {runtime!r}")
    if isinstance(model, LoadedModel):
        return is_lite(model)
    if runtime == "torch" or not isinstance(model, str | Path | None):
        return False
    if runtime == "lite":
        return True
    if lite_request_refusal(mode, options or PlanOptions(), device) is not None:
        return False
    return _lite_gives_same_tokens(default_model_dir() if model is None else Path(model))


def lite_request_refusal(mode: Mode | str, options: PlanOptions, device: str | None = None) -> str | None:
    """Why the lite runtime cannot plan a request in ``mode`` with ``options`` on ``device``, whatever the model
    (``None``: it can): it decodes greedily in state mode and scores in search mode, on the CPU."""
    if check_mode(mode) not in LITE_MODES or (options.temperature and options.temperature > 0) or options.generate:
        return (
            "the lite runtime plans greedily in state or search mode, with no generate options: "
            "use transformers (runtime torch, or load_model) for other modes, sampling or beams"
        )
    if device not in (None, "cpu"):
        return f"the lite runtime runs on the CPU: use transformers (runtime torch, or load_model) for {device}"
    return None


def _lite_gives_same_tokens(folder: Path) -> bool:
    """Whether the lite runtime can run the checkpoint in ``folder`` in transformers' own dtype (float32)."""
    from gideon_cd.lm.lite import lite_supported, stored_dtypes

    if not folder.is_dir() or lite_supported(folder) is not None:
        return False
    try:
        return stored_dtypes(folder / "model.safetensors") == {"F32"}
    except (ModelError, OSError, KeyError, TypeError, AttributeError):  # a damaged file: transformers says what
        return False


def _cached_lite(folder: Path) -> LoadedModel:
    """The lite model of ``folder``, loaded once while it stays among the last :data:`LITE_CACHE_SIZE`."""
    from gideon_cd.lm.lite import load_lite_model

    key = str(folder.resolve())
    with _LOCK:
        cached = _LITE_CACHE.get(key)
        if cached is not None:
            _LITE_CACHE.move_to_end(key)
            return cached
        while len(_LITE_CACHE) >= LITE_CACHE_SIZE:
            _LITE_CACHE.popitem(last=False)
        loaded = _LITE_CACHE[key] = load_lite_model(folder)
        return loaded


def _load(name: str, device: str) -> LoadedModel:
    path = Path(name)
    if path.exists() and not (path / "config.json").is_file():
        raise ModelError("not a model directory (no config.json)", file=name)
    if not path.exists() and (name.startswith((".", "/", "~")) or name.count("/") > 1):
        raise ModelError("model directory not found", file=name)
    from transformers import AutoModelForCausalLM, AutoTokenizer

    local_only = path.exists() or _hub_cached(name) or not _hub_reachable()
    try:
        tokenizer = AutoTokenizer.from_pretrained(name, local_files_only=local_only)
        weights = AutoModelForCausalLM.from_pretrained(name, dtype="auto", local_files_only=local_only)
    except OSError as exc:
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        if path.exists():
            where = "local directory"
        elif local_only:
            where = "hub model: not in the local cache and the hub is unreachable (offline?)"
        else:
            where = "hub model (unknown id?)"
        raise ModelError(f"cannot load {where}: {first}", file=name) from None
    except (ValueError, KeyError) as exc:
        raise ModelError(f"cannot load model: {str(exc).splitlines()[0] if str(exc) else exc!r}", file=name) from None
    return _describe(weights.to(device), tokenizer, name, device)


def _hub_cached(name: str) -> bool:
    """Whether the hub model's config is already in the local cache (then no network is needed)."""
    try:
        from huggingface_hub import try_to_load_from_cache

        return isinstance(try_to_load_from_cache(name, "config.json"), str)
    except Exception:  # an id the cache cannot even parse
        return False


def _hub_reachable(timeout: float = 3.0) -> bool:
    """A quick probe, so an offline machine gets one clear error instead of minutes of retries."""
    import os
    import socket
    from urllib.parse import urlparse

    if os.environ.get("HF_HUB_OFFLINE", "0") not in ("0", "", "false", "False"):
        return False
    host = urlparse(os.environ.get("HF_ENDPOINT", "https://huggingface.co")).hostname or "huggingface.co"
    try:
        with socket.create_connection((host, 443), timeout=timeout):
            return True
    except OSError:
        return False
