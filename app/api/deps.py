"""Dependencies shared by the routers: the store session, the current user, and this process's objects the
lifespan sets on ``app.state`` (settings, live hub, store guard, emergency-stop journal, ...): the routes get them
as typed parameters, never by reading ``app.state``. They take the ``HTTPConnection``, so the WebSocket routes
get them too.

Authentication: ``Authorization: Bearer <token>`` (OAuth2 password flow at
``POST /api/v1/auth/token``) or the HttpOnly cookie ``rehab_session`` set by
``POST /api/v1/auth/token?cookie=true``. A cookie-authenticated request that
changes something (POST, PUT, PATCH, DELETE) must also carry the header
``X-Requested-With`` (any value): a cross-site form cannot set it, so the
cookie cannot be used for cross-site request forgery.
"""

from __future__ import annotations

from typing import Annotated, Any, Callable, Iterator

from fastapi import Depends, HTTPException, Request, status
from fastapi.security import OAuth2PasswordBearer
from starlette.requests import HTTPConnection
from sqlalchemy.orm import Session as DB

from app.api.throttle import LoginRateLimiter
from app.live.hub import LiveHub
from app.settings import Settings
from app.store import crud
from app.store.audit import ReadAudit
from app.store.guard import EstopJournal, StoreGuard
from app.store.models import User

#: The dashboard's HttpOnly session cookie (holds the same token as the bearer header).
COOKIE_NAME = "rehab_session"
oauth2_scheme = OAuth2PasswordBearer(tokenUrl="/api/v1/auth/token", auto_error=False)
UNSAFE = {"POST", "PUT", "PATCH", "DELETE"}


def get_db(request: Request) -> Iterator[DB]:
    """A store session for one request."""
    with request.app.state.sessionmaker() as db:
        yield db


def token_from(request: Request, bearer: str | None) -> tuple[str | None, bool]:
    """The presented token and whether it came from the cookie."""
    if bearer:
        return bearer, False
    cookie = request.cookies.get(COOKIE_NAME)
    return (cookie, True) if cookie else (None, False)


def current_user(
    request: Request, bearer: Annotated[str | None, Depends(oauth2_scheme)], db: Annotated[DB, Depends(get_db)]
) -> User:
    """The authenticated therapist, else 401."""
    token, from_cookie = token_from(request, bearer)
    user = crud.user_for_token(db, token) if token and len(token) < 512 else None
    if user is None:
        raise HTTPException(status.HTTP_401_UNAUTHORIZED, "not authenticated", headers={"WWW-Authenticate": "Bearer"})
    if from_cookie and request.method in UNSAFE and "x-requested-with" not in request.headers:
        raise HTTPException(
            status.HTTP_403_FORBIDDEN, "cookie-authenticated requests that change data need the X-Requested-With header"
        )
    request.state.user = user
    request.state.via_cookie = from_cookie
    return user


def via_dashboard(request: Request, user: Annotated[User, Depends(current_user)]) -> bool:
    """Whether the request came from a dashboard page (the session cookie) rather than an API client (a
    bearer token): a page has a person in front of it."""
    return bool(getattr(request.state, "via_cookie", False))


def admin_user(user: Annotated[User, Depends(current_user)]) -> User:
    """The authenticated therapist if an administrator, else 403."""
    if not user.is_admin:
        raise HTTPException(status.HTTP_403_FORBIDDEN, "administrator rights needed")
    return user


def get_read_audit(conn: HTTPConnection) -> ReadAudit:
    """This process's :class:`app.store.audit.ReadAudit` (who read what, written behind the request)."""
    return conn.app.state.read_audit


def get_live(conn: HTTPConnection) -> LiveHub:
    """This process's :class:`app.live.hub.LiveHub` (bus, station, housekeeping)."""
    return conn.app.state.live


def get_live_if_started(conn: HTTPConnection) -> LiveHub | None:
    """This process's :class:`app.live.hub.LiveHub`, ``None`` while the service is starting."""
    return getattr(conn.app.state, "live", None)


def get_settings(conn: HTTPConnection) -> Settings:
    """The service's :class:`app.settings.Settings`."""
    return conn.app.state.settings


def get_sessionmaker(conn: HTTPConnection) -> Callable[[], DB]:
    """The store's session factory, for work outside one request's session (a WebSocket, an export, a probe)."""
    return conn.app.state.sessionmaker


def get_store_guard(conn: HTTPConnection) -> StoreGuard:
    """This process's :class:`app.store.guard.StoreGuard` (whether the store works)."""
    return conn.app.state.store_guard


def get_estop_journal(conn: HTTPConnection) -> EstopJournal:
    """This process's :class:`app.store.guard.EstopJournal` (the emergency stops the store did not take)."""
    return conn.app.state.estop_journal


def get_limiter(conn: HTTPConnection) -> LoginRateLimiter:
    """The failed-login limiter (``app.api.throttle``)."""
    return conn.app.state.limiter


def get_viewer(conn: HTTPConnection) -> Any | None:
    """The 3D viewer's handle (``app.viewer.hook``), ``None`` if the service did not start one."""
    return getattr(conn.app.state, "viewer", None)


DBDep = Annotated[DB, Depends(get_db)]
UserDep = Annotated[User, Depends(current_user)]
AdminDep = Annotated[User, Depends(admin_user)]
LiveDep = Annotated[LiveHub, Depends(get_live)]
AuditDep = Annotated[ReadAudit, Depends(get_read_audit)]
SettingsDep = Annotated[Settings, Depends(get_settings)]
LiveIfStartedDep = Annotated[LiveHub | None, Depends(get_live_if_started)]
SessionmakerDep = Annotated[Callable[[], DB], Depends(get_sessionmaker)]
StoreGuardDep = Annotated[StoreGuard, Depends(get_store_guard)]
JournalDep = Annotated[EstopJournal, Depends(get_estop_journal)]
LimiterDep = Annotated[LoginRateLimiter, Depends(get_limiter)]
ViewerDep = Annotated[Any, Depends(get_viewer)]
DashboardDep = Annotated[bool, Depends(via_dashboard)]
