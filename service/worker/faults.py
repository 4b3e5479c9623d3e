"""Test-only fault injection in a worker, driven by MATE_FAULT_INJECTION (`service.settings.FaultInjection`).

Off unless that setting is given: with it unset, `crash_if_poisoned` does nothing and `slowed` hands back the
progress callback it was given, so a deployed worker runs exactly the product path.
"""

from __future__ import annotations

import logging
import os
import signal
import time
from collections.abc import Callable

from service.settings import FaultInjection

log = logging.getLogger(__name__)

ProgressCallback = Callable[[str, int, int], None]


def announce(faults: FaultInjection | None) -> None:
    """A warning in the worker's log whenever faults are on, so a misconfigured deployment is seen at once."""
    if faults is not None:
        log.warning("MATE_FAULT_INJECTION is set (%s): this worker injects test faults", faults.model_dump_json())


def crash_if_poisoned(faults: FaultInjection | None, seed: int) -> None:
    """SIGKILL this worker process when the job's seed is the configured crash seed (what the OOM killer does), so
    the redelivery limit can be shown on real processes."""
    if faults is not None and faults.crash_seed is not None and seed == faults.crash_seed:
        os.kill(os.getpid(), signal.SIGKILL)


def slowed(faults: FaultInjection | None, progress: ProgressCallback) -> ProgressCallback:
    """`progress`, sleeping `step_delay_s` before each diffusion step is reported (the engine reports every step),
    so a job's sampling lasts at least steps x delay whatever the device."""
    if faults is None or faults.step_delay_s <= 0:
        return progress
    delay_s = faults.step_delay_s

    def report(stage: str, step: int, total: int) -> None:
        if stage == "sampling" and step > 0:
            time.sleep(delay_s)
        progress(stage, step, total)

    return report
