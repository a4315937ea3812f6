"""The name a served model goes by in ``/v1/models``, ``/health`` and every response: never a server path.

``default`` for the bundled model, the folder's name for a local checkpoint
folder, the hub id for a hub model. A request may name the model by this id
(OpenAI clients always send one); any other name gets 404, as OpenAI-compatible
servers answer an unknown model. The service holds its model under this id
(:func:`named_by_id`), so a message the planner builds from the model's name
(an unknown domain's, say) names it as clients know it.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

from gideon_cd.resources import default_model_dir

DEFAULT_MODEL_ID = "default"
IN_MEMORY_MODEL_ID = "gideon-cd"  # a model handed over as objects, with no path or hub id


class UnknownModel(Exception):
    """A request named a model this server does not serve (404)."""

    def __init__(self, requested: str, served: str) -> None:
        super().__init__(f"model {requested!r} is not served here; this server serves {served!r}")
        self.message = str(self)


def model_id(name: str | None) -> str:
    """The public id of a model loaded as ``name`` (:attr:`gideon_cd.lm.loading.LoadedModel.name`)."""
    if not name or name.startswith("<"):  # "<in-memory>"
        return IN_MEMORY_MODEL_ID
    path = Path(name)
    if not path.exists():
        return name  # a hub id: already a name
    resolved = path.resolve()
    if resolved == default_model_dir().resolve():
        return DEFAULT_MODEL_ID
    return resolved.name


def named_by_id(model: Any, served: str) -> Any:
    """``model`` (a :class:`~gideon_cd.lm.loading.LoadedModel`) under the name ``served``; anything else as it is."""
    if dataclasses.is_dataclass(model) and not isinstance(model, type) and hasattr(model, "name"):
        return dataclasses.replace(model, name=served)
    return model


def check_requested_model(requested: str | None, served: str) -> None:
    """Raise :class:`UnknownModel` unless ``requested`` is absent or the served model's id."""
    if requested is not None and requested != served:
        raise UnknownModel(requested, served)
