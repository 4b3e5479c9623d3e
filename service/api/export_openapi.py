"""Write the gateway's OpenAPI spec: `python -m service.api.export_openapi openapi/openapi.json` (`make openapi`).

A test regenerates it and fails when the committed file differs, so the spec in the repository is the app's.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Any

from service.settings import Settings


def spec() -> dict[str, Any]:
    from service.api.app import create_app

    # Defaults, not the environment: the spec must not depend on who runs the export.
    return create_app(Settings(_env_file=None)).openapi()  # type: ignore[call-arg]


def render() -> str:
    return json.dumps(spec(), indent=2, sort_keys=False) + "\n"


def main(argv: list[str]) -> int:
    if len(argv) != 1:
        print("usage: python -m service.api.export_openapi OUT.json", file=sys.stderr)
        return 2
    out = Path(argv[0])
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(render())
    print(f"wrote {out}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
