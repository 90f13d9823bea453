"""The web app: the child's tablet page with its on-screen robot, the robot channel and the
researcher dashboard, served by FastAPI on top of the tutoring engine.

``create_app`` (in :mod:`atpomdp.web.app`) builds the application; ``atpomdp serve`` runs it.
Templates and static files ship inside the package (no build step, no external assets).
"""

from __future__ import annotations

from pathlib import Path

from fastapi.responses import Response
from fastapi.templating import Jinja2Templates

PACKAGE_DIR = Path(__file__).resolve().parent
TEMPLATE_DIR = PACKAGE_DIR / "templates"
STATIC_DIR = PACKAGE_DIR / "static"

#: The Jinja environment every page of the app renders with (``base.html`` is shared).
templates = Jinja2Templates(directory=str(TEMPLATE_DIR))

#: For the child's pages: only our own scripts, styles and sockets; no framing; the capability
#: in the URL never leaves in a Referer header; nothing cached.
PAGE_SECURITY_HEADERS = {
    "Content-Security-Policy": (
        "default-src 'none'; script-src 'self'; style-src 'self'; img-src 'self' data:; "
        "connect-src 'self'; base-uri 'none'; form-action 'self'; frame-ancestors 'none'"
    ),
    "Referrer-Policy": "no-referrer",
    "X-Content-Type-Options": "nosniff",
    "X-Frame-Options": "DENY",
    "Cache-Control": "no-store",
}


def secure_page_headers(response: Response) -> Response:
    """``response`` with :data:`PAGE_SECURITY_HEADERS` set."""
    response.headers.update(PAGE_SECURITY_HEADERS)
    return response


__all__ = [
    "PACKAGE_DIR",
    "PAGE_SECURITY_HEADERS",
    "STATIC_DIR",
    "TEMPLATE_DIR",
    "secure_page_headers",
    "templates",
]
