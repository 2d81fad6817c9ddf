"""FastAPI dependencies shared by every router: the services and the access-token check."""

from __future__ import annotations

from typing import Annotated

from fastapi import Depends, HTTPException, Request, WebSocket, status

from cdmsense.api.auth import COOKIE_NAME, HEADER_NAME, bearer, token_matches
from cdmsense.service import Services


def get_services(request: Request) -> Services:
    services: Services = request.app.state.services
    return services


ServicesDep = Annotated[Services, Depends(get_services)]


def presented_token(request: Request | WebSocket) -> str | None:
    return (
        bearer(request.headers.get("authorization"))
        or request.headers.get(HEADER_NAME)
        or request.cookies.get(COOKIE_NAME)
        or request.query_params.get("token")
    )


def require_token(request: Request) -> None:
    """Every state-changing route depends on this: 401 without the token, 403 with a wrong one."""
    token: str = request.app.state.token
    candidate = presented_token(request)
    if candidate is None:
        raise HTTPException(
            status.HTTP_401_UNAUTHORIZED,
            "this request changes state and needs the access token (Authorization: Bearer "
            "<token>, the X-CDMSense-Token header, or the dashboard cookie)",
            headers={"WWW-Authenticate": "Bearer"},
        )
    if not token_matches(candidate, token):
        raise HTTPException(status.HTTP_403_FORBIDDEN, "wrong access token")


TokenDep = Depends(require_token)
