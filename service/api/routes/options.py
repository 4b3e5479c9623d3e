"""GET /v1/options: the extraction contract as this deployment applies it, so clients (the web page) need not
copy its ranges."""

from __future__ import annotations

from fastapi import APIRouter

from mate_engine import options as contract
from service.api.deps import Owner, State
from service.api.problems import responses
from service.schemas import ExtractionOptions, OptionRule, OptionsContract

router = APIRouter(prefix="/v1/options", tags=["extractions"])


@router.get(
    "",
    response_model=OptionsContract,
    summary="The options an extraction takes: types, defaults, ranges and choices",
    description="The extraction contract (the same rules as `mate extract`), with this deployment's caps "
    "(MATE_MAX_SIZE, MATE_MAX_STEPS) and defaults (MATE_DEFAULT_SIZE, MATE_DEFAULT_STEPS) applied.",
    responses=responses(401),
)
def get_options(state: State, owner: Owner) -> OptionsContract:
    settings = state.settings
    # The options this API takes (the contract also holds the engine's Python-only ones).
    rules = {n: OptionRule(**rule) for n, rule in contract.describe().items() if n in ExtractionOptions.model_fields}
    size, steps = rules["size"], rules["steps"]
    size.default, steps.default = settings.default_size, settings.default_steps
    # The operator's caps only lower the contract's maxima; a size cap rounds down to the granularity.
    size.maximum = min(contract.SIZE_MAX, settings.max_size // contract.SIZE_MULTIPLE * contract.SIZE_MULTIPLE)
    steps.maximum = min(contract.STEPS_MAX, settings.max_steps)
    return OptionsContract(options=rules)
