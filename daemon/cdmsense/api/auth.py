"""The access token of DESIGN §7: where it comes from, how requests carry it, how it is checked.

A request carries the token as ``Authorization: Bearer <token>``, an ``X-CDMSense-Token`` header,
the HttpOnly cookie set by opening the dashboard URL, or (for WebSockets and download links, which
cannot set headers) a ``token`` query parameter. Comparison is constant-time.
"""

from __future__ import annotations

import hmac
import os
import secrets
from pathlib import Path
from urllib.parse import urlsplit

from cdmsense.config import Settings

COOKIE_NAME = "cdmsense_token"
HEADER_NAME = "x-cdmsense-token"
LOOPBACK_HOSTS = ("127.0.0.1", "localhost", "::1", "[::1]")


class TokenError(RuntimeError):
    """The daemon cannot run with this token configuration."""


def load_or_create_token(settings: Settings) -> str:
    """The configured token, else the one kept in the data directory, else a new one kept there."""
    if settings.token is not None and settings.token.get_secret_value():
        token = settings.token.get_secret_value()
        if len(token) < 16:
            raise TokenError("CDMSENSE_TOKEN must be at least 16 characters long")
        return token
    if not settings.loopback_only:
        raise TokenError(
            f"refusing to listen on {settings.host}, which is not a loopback address, without an "
            "explicit access token: set CDMSENSE_TOKEN (at least 16 characters) or bind to "
            "127.0.0.1"
        )
    path = token_path(settings.data_dir)
    if path.exists():
        token = path.read_text().strip()
        if len(token) >= 16:
            return token
    path.parent.mkdir(parents=True, exist_ok=True)
    token = secrets.token_urlsafe(24)
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "w") as handle:
        handle.write(token + "\n")
    return token


def token_path(data_dir: Path) -> Path:
    return data_dir / "token"


def token_matches(candidate: str | None, token: str) -> bool:
    if not candidate:
        return False
    return hmac.compare_digest(candidate.encode(), token.encode())


def bearer(authorization: str | None) -> str | None:
    if authorization and authorization[:7].lower() == "bearer ":
        return authorization[7:].strip()
    return None


def allowed_hosts(settings: Settings) -> list[str]:
    hosts = [*LOOPBACK_HOSTS, *settings.allowed_hosts]
    if settings.host not in ("0.0.0.0", "::", ""):
        hosts.append(settings.host)
    return hosts


def origin_allowed(origin: str | None, settings: Settings) -> bool:
    """Browsers always send ``Origin`` on a WebSocket; non-browser clients may omit it."""
    if origin is None:
        return True
    if origin in settings.allowed_origins:
        return True
    parts = urlsplit(origin)
    return parts.scheme in ("http", "https") and (parts.hostname or "") in {
        h.strip("[]") for h in allowed_hosts(settings)
    }


def dashboard_url(settings: Settings, token: str, port: int | None = None) -> str:
    host = settings.host if settings.host not in ("0.0.0.0", "::", "") else "127.0.0.1"
    if ":" in host and not host.startswith("["):
        host = f"[{host}]"
    return f"http://{host}:{port or settings.port}/?token={token}"
