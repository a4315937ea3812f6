"""What the service tests share: one tiny random Qwen2 on disk, loaded once per session."""

from __future__ import annotations

import pytest

from tests.helpers.tiny_models import save_tiny


@pytest.fixture(scope="session")
def model_dir(tmp_path_factory):
    return save_tiny(tmp_path_factory.mktemp("tiny-model"))


@pytest.fixture(scope="session")
def loaded(model_dir):
    from gideon_cd.lm.loading import load_model

    return load_model(model_dir, device="cpu")
