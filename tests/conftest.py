"""Suite-wide fixtures."""

from __future__ import annotations

from collections.abc import Iterator

import pytest
import torch


@pytest.fixture(autouse=True)
def ieee_floats() -> Iterator[None]:
    """The engine flushes subnormal floats to zero for speed (mate_engine/runtime.py), a process-wide CPU flag that a
    command sets once; in the one pytest process it would outlive the test that loaded a pipeline and change what
    later tests compute (hypothesis refuses to run without subnormals). Each test ends with IEEE floats again."""
    yield
    torch.set_flush_denormal(False)
