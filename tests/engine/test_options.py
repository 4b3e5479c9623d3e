"""The extraction contract (mate_engine/options.py): one check for every front end, field names in its errors, and
the engine's implementations agree with its lists."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from mate_engine import options as contract
from mate_engine.cli.common import cli_message, flag_of
from mate_engine.errors import InputError

ROOT = Path(__file__).resolve().parents[2]


@pytest.mark.parametrize(
    ("values", "field"),
    [
        ({"size": 30}, "size"),
        ({"size": True}, "size"),  # a bool is no size, although Python calls it an int
        ({"size": 512.0}, "size"),
        ({"steps": 0}, "steps"),
        ({"seed": 2**63}, "seed"),
        ({"guidance": float("nan")}, "guidance"),
        ({"scheduler": "magic"}, "scheduler"),
        ({"engine": "magic"}, "engine"),
        ({"tileable": 1}, "tileable"),
        ({"fill_highlights": "yes"}, "fill_highlights"),
        ({"d_shift": 101}, "d_shift"),
        ({"fov": 5}, "fov"),  # both ends of the field of view are excluded
        ({"fov": 170.0}, "fov"),
        ({"fov": "wide"}, "fov"),
        ({"reference_size": 8}, "reference_size"),
        ({"stepz": 3}, "stepz"),
    ],
)
def test_bad_values_name_their_field(values: dict[str, object], field: str) -> None:
    with pytest.raises(InputError) as refused:
        contract.check_options(values)
    assert refused.value.field == field
    assert "--" not in refused.value.message  # the engine speaks of fields, not of CLI flags


def test_defaults_pass_and_the_model_raises_the_granularity() -> None:
    contract.check_options(contract.DEFAULTS)
    contract.check_options({"size": 48})
    assert contract.size_multiple(8) == 16 and contract.size_multiple(64) == 64  # no model lowers it below 16
    with pytest.raises(InputError, match="multiple of 64"):
        contract.check_options({"size": 48}, model_multiple=64)


def test_samplers_implement_exactly_the_contract_schedulers() -> None:
    from mate_engine.sampling.sampler import SCHEDULERS

    assert set(SCHEDULERS) == set(contract.SCHEDULERS)


def test_region_rules_are_the_gateways() -> None:
    from mate_engine.geometry import region
    from service.api import validation

    for name in ("QUAD_MARGIN", "MIN_QUAD_AREA", "MIN_BOX_SIDE"):
        assert getattr(region, name) is getattr(contract, name) is getattr(validation, name)


def test_each_front_end_words_the_fields_it_knows() -> None:
    from service.schemas import api_field

    error = InputError("`rectify` quad needs `quad` X1,Y1,...,X4,Y4", field="rectify")
    assert cli_message(error) == "--rectify: --rectify quad needs --quad X1,Y1,...,X4,Y4"
    assert error.worded(api_field) == "options.rectify quad needs quad X1,Y1,...,X4,Y4"
    assert str(error) == "rectify: rectify quad needs quad X1,Y1,...,X4,Y4"
    assert flag_of("depth_model") == "--depth-model" and flag_of("image") == "IMAGE"


def test_engine_messages_name_no_cli_flag() -> None:
    """No InputError raised in the geometry or the pipeline spells a CLI flag (the fronts word fields themselves)."""
    found = subprocess.run(
        ["grep", "-rnE", r"InputError\(.*[\"' (]--[a-z]", "mate_engine/geometry", "mate_engine/pipeline.py"],
        cwd=ROOT,
        capture_output=True,
        text=True,
    )
    assert found.stdout == "", found.stdout


def test_the_contract_is_plain_python() -> None:
    code = "import sys, mate_engine.options; bad = {'torch', 'numpy'} & set(sys.modules); assert not bad, bad"
    result = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True)
    assert result.returncode == 0, result.stderr
