"""Optional bearer token for the API (HETSLAM_API_TOKEN, or a file named by HETSLAM_API_TOKEN_FILE).

With a token configured every route except /health (and the OpenAPI schema and docs, which hold no
data) needs `Authorization: Bearer <token>`; a request without it, or with another token, is answered
401 with `WWW-Authenticate: Bearer` (RFC 6750) and counted like any response in /metrics. Without a
token the API is open, as before, and its schema declares no security.
"""

from __future__ import annotations

import hmac

from fastapi import Depends, HTTPException
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer


def _unauthorized(detail: str, error: str | None = None) -> HTTPException:
    challenge = 'Bearer realm="hetslam"' + (f', error="{error}"' if error else "")
    return HTTPException(status_code=401, detail=detail, headers={"WWW-Authenticate": challenge})


def bearer_dependency(token: str):
    """A FastAPI dependency that lets through requests carrying `token` (compared in constant time).
    Its HTTPBearer sub-dependency makes the OpenAPI schema declare the scheme on every route it guards."""
    expected = token.encode()
    scheme = HTTPBearer(auto_error=False, description="the API token (HETSLAM_API_TOKEN)")

    async def require_token(creds: HTTPAuthorizationCredentials | None = Depends(scheme)) -> None:
        if creds is None:
            raise _unauthorized("missing bearer token (Authorization: Bearer <token>)")
        if not hmac.compare_digest(creds.credentials.encode(), expected):
            raise _unauthorized("invalid bearer token", "invalid_token")

    return require_token
