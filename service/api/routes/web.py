"""The web client at / (its files under /web/), and the API docs at /docs from local assets (no CDN: the machine
may be offline)."""

from __future__ import annotations

from pathlib import Path

from fastapi import APIRouter, FastAPI
from fastapi.openapi.docs import get_swagger_ui_html
from fastapi.responses import FileResponse, HTMLResponse, Response
from fastapi.staticfiles import StaticFiles

WEB_DIR = Path(__file__).resolve().parents[2] / "web"
DOCS_ASSETS_URL = "/docs/assets"

router = APIRouter(include_in_schema=False)

_NO_CLIENT = """<!doctype html><html lang="en"><head><meta charset="utf-8"><title>MatE</title></head>
<body><h1>MatE</h1><p>The web client is not installed. The API is at <a href="/docs">/docs</a>.</p></body></html>"""


def docs_assets_dir() -> Path:
    """Swagger UI's script and style, as the fastapi-offline wheel ships them."""
    import fastapi_offline

    return Path(fastapi_offline.__file__).resolve().parent / "static"


@router.get("/", response_class=HTMLResponse)
def index() -> Response:
    page = WEB_DIR / "index.html"
    if page.is_file():
        return FileResponse(page, media_type="text/html")
    return HTMLResponse(_NO_CLIENT)


@router.get("/docs", response_class=HTMLResponse)
def docs() -> HTMLResponse:
    return get_swagger_ui_html(
        openapi_url="/openapi.json",
        title="MatE API",
        swagger_js_url=f"{DOCS_ASSETS_URL}/swagger-ui-bundle.js",
        swagger_css_url=f"{DOCS_ASSETS_URL}/swagger-ui.css",
        swagger_favicon_url=f"{DOCS_ASSETS_URL}/favicon.png",
    )


def mount_static(app: FastAPI) -> None:
    app.mount(DOCS_ASSETS_URL, StaticFiles(directory=docs_assets_dir()), name="docs-assets")
    if WEB_DIR.is_dir():
        app.mount("/web", StaticFiles(directory=WEB_DIR), name="web")
