"""The operator token: who may command the vehicle over REST.

Read-only views (state, history, events, the push plan) are open on 127.0.0.1 (from
the network they need a viewer or operator token: ``gcs.server.users``); every
operator action (excitation, fault, push, adaptive mode, export) needs
``Authorization: Bearer <token>``. The station makes one token per run (``new_token``)
and prints it to the operator's terminal; the dashboard asks for the same token.

The comparison is constant-time (``hmac.compare_digest``) so the token cannot be
guessed a character at a time from response timings, and a weak token is refused at
start-up (``check_token_strength``) rather than accepted silently. The REST server checks
the token before it reads a request's body, and locks out an address that keeps
guessing (``gcs.server.http_guard``); the dependency below checks it again on every
action route and puts the scheme in the OpenAPI document.
"""

from __future__ import annotations

import secrets
from collections.abc import Callable
from typing import TYPE_CHECKING

from fastapi import Depends, HTTPException, status
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer

if TYPE_CHECKING:
    from gcs.server.users import Credentials

MIN_TOKEN_CHARS = 16
"""Shorter tokens are refused: 16 URL-safe characters carry about 96 bits."""

TOKEN_BYTES = 24
"""``new_token``'s entropy: 24 random bytes, 32 URL-safe characters."""


def new_token() -> str:
    """A fresh random operator token (URL-safe, so it pastes into a header or a URL)."""
    return secrets.token_urlsafe(TOKEN_BYTES)


def check_token_strength(token: str) -> str:
    """``token`` if it is usable as an operator token; ValueError otherwise.

    Refuses anything shorter than ``MIN_TOKEN_CHARS``, and characters an HTTP header
    cannot carry intact (whitespace, control or non-ASCII characters): such a token
    could never be presented, so every action would be locked out.
    """
    if not isinstance(token, str):
        raise ValueError(f"the operator token must be a string, got {type(token).__name__}")
    if len(token) < MIN_TOKEN_CHARS:
        raise ValueError(
            f"the operator token is {len(token)} characters; at least {MIN_TOKEN_CHARS} "
            "are needed (make one with gcs.server.auth.new_token())"
        )
    if not all(33 <= ord(c) <= 126 for c in token):
        raise ValueError("the operator token must be printable ASCII without spaces")
    return token


UNAUTHORIZED_DETAIL = "operator token required: send 'Authorization: Bearer <token>'"
"""The 401 message: no token was presented (no header, or another scheme)."""
FORBIDDEN_DETAIL = ("wrong operator token: this one is refused (wrong tokens count towards a "
                    "lockout); the token is printed where the station was started")
"""The 403 message: a Bearer token was presented, and it is not the operator token."""
VIEWER_CANNOT_ACT = ("{who} reads but cannot act: actions need an operator token (this "
                     "refusal does not count towards the lockout)")
"""The 403 message for a valid viewer token on an action route (``.format(who=...)``)."""
TOKEN_REQUIRED = ("a token is required from the network: send 'Authorization: Bearer "
                  "<token>' (a viewer token to read, an operator token to act)")
"""The 401 message for a read from the network without a token."""


def presents_bearer(authorization: str | None) -> bool:
    """Whether an ``Authorization`` header presents a Bearer token at all."""
    scheme, _, presented = (authorization or "").partition(" ")
    return scheme.lower() == "bearer" and bool(presented.strip())


def bearer_token(authorization: str | None) -> str | None:
    """The token of an ``Authorization: Bearer <token>`` header (the scheme in any case,
    as RFC 7235 allows); None for no header or another scheme."""
    scheme, _, presented = (authorization or "").partition(" ")
    if scheme.lower() != "bearer" or not presented.strip():
        return None
    return presented.strip()


_bearer = HTTPBearer(
    auto_error=False,  # we answer 401 (no token) and 403 (a wrong one) ourselves
    scheme_name="operator token",
    description="The station's operator token, printed when the station starts.",
)


def operator_dependency(token: str | Credentials) -> Callable[..., None]:
    """A FastAPI dependency that lets a request through only with ``Bearer <token>``
    (with ``Credentials``: any operator's token; a viewer's is 403, it cannot act).

    Use it as ``dependencies=[Depends(operator_dependency(token))]`` on the action
    routes. No token (a missing header, another scheme) is 401 with
    ``WWW-Authenticate: Bearer``; a wrong Bearer token is 403 (RFC 6750: the client
    authenticated and is refused). A client learns only which of the two it sent,
    which it knows already; never anything of the token.
    """
    if isinstance(token, str):
        from gcs.server.users import Credentials

        token = Credentials(token)
    known = token

    def require_operator(
        credentials: HTTPAuthorizationCredentials | None = Depends(_bearer),  # noqa: B008
    ) -> None:
        if credentials is None or not credentials.credentials:
            raise HTTPException(
                status_code=status.HTTP_401_UNAUTHORIZED,
                detail=UNAUTHORIZED_DETAIL,
                headers={"WWW-Authenticate": "Bearer"},
            )
        person = known.identify(credentials.credentials)
        if person is None:
            raise HTTPException(status_code=status.HTTP_403_FORBIDDEN, detail=FORBIDDEN_DETAIL)
        if not person.can_act:
            raise HTTPException(status_code=status.HTTP_403_FORBIDDEN,
                                detail=VIEWER_CANNOT_ACT.format(who=person.describe()))

    return require_operator
