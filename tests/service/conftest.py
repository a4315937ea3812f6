"""What the service tests share: one tiny random Qwen2 on disk, loaded once per session; one torch thread."""

from __future__ import annotations

import pytest

from tests.helpers.tiny_models import save_tiny


@pytest.fixture(scope="session", autouse=True)
def one_torch_thread():
    """One torch thread, as ``gideon-cd serve`` runs (gideon_cd.commands.threads): on a busy 2-core machine a
    second thread makes small models' steps many times slower, and a concurrency test would time out."""
    import torch

    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


@pytest.fixture(scope="session")
def model_dir(tmp_path_factory):
    return save_tiny(tmp_path_factory.mktemp("tiny-model"))


@pytest.fixture(scope="session")
def loaded(model_dir):
    from gideon_cd.lm.loading import load_model

    return load_model(model_dir, device="cpu")
