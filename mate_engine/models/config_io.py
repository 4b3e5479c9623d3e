"""Model configs as they are saved in a checkpoint's config.json: plain JSON values out, unknown fields refused in."""

from __future__ import annotations

from dataclasses import asdict, fields
from typing import Any, TypeVar

ConfigT = TypeVar("ConfigT")


def config_to_dict(config: Any) -> dict[str, Any]:
    """A config dataclass (nested ones included) as JSON-ready values: tuples become lists."""
    return _plain(asdict(config))  # type: ignore[no-any-return]


def config_from_dict(cls: type[ConfigT], data: dict[str, Any]) -> ConfigT:
    """`cls(**data)`, refusing fields `cls` does not have (a checkpoint of another layout, or a typo)."""
    unknown = set(data) - {f.name for f in fields(cls)}  # type: ignore[arg-type]
    if unknown:
        raise ValueError(f"unknown {cls.__name__} fields: {sorted(unknown)}")
    return cls(**data)


def _plain(value: Any) -> Any:
    if isinstance(value, dict):
        return {k: _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    return value
