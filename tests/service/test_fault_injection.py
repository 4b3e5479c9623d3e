"""The one test-only fault setting, MATE_FAULT_INJECTION: off unless set, and then only what it names."""

from __future__ import annotations

import json
import time
from pathlib import Path

import pytest
from pydantic import ValidationError

from service.settings import FaultInjection, Settings
from service.worker import faults

ROOT = Path(__file__).resolve().parents[2]


def test_off_unless_set(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv("MATE_FAULT_INJECTION", raising=False)
    assert Settings().fault_injection is None
    monkeypatch.setenv("MATE_FAULT_INJECTION", "")  # set but blank, as compose passes an unset variable
    assert Settings().fault_injection is None


def test_read_as_json_and_typos_refused(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("MATE_FAULT_INJECTION", json.dumps({"step_delay_s": 0.2, "crash_seed": 4242}))
    assert Settings().fault_injection == FaultInjection(step_delay_s=0.2, crash_seed=4242)
    for bad in ('{"step_delay": 0.2}', '{"step_delay_s": -1}', "not json"):
        monkeypatch.setenv("MATE_FAULT_INJECTION", bad)
        with pytest.raises(ValidationError):
            Settings()


def test_without_the_setting_the_worker_runs_the_product_path() -> None:
    def progress(stage: str, step: int, total: int) -> None:
        pass

    assert faults.slowed(None, progress) is progress
    assert faults.slowed(FaultInjection(crash_seed=1), progress) is progress
    faults.crash_if_poisoned(None, 4242)  # returns: nothing to crash for
    faults.crash_if_poisoned(FaultInjection(crash_seed=1), 4242)


def test_the_step_delay_makes_each_diffusion_step_last_at_least_that_long() -> None:
    seen: list[tuple[str, int, int]] = []
    progress = faults.slowed(FaultInjection(step_delay_s=0.05), lambda *a: seen.append(a))
    started = time.monotonic()
    progress("encoding", 0, 1)
    progress("sampling", 0, 4)
    for step in range(1, 5):
        progress("sampling", step, 4)
    # A lower bound only: it holds on any machine, fast or loaded.
    assert time.monotonic() - started >= 4 * 0.05
    assert seen == [("encoding", 0, 1), ("sampling", 0, 4), *[("sampling", s, 4) for s in range(1, 5)]]


def test_no_other_way_to_inject_faults() -> None:
    """The service reads no MATE_TEST_* variable of its own: the setting above is the one switch."""
    for path in (ROOT / "service").rglob("*.py"):
        assert "MATE_TEST_" not in path.read_text(), path
