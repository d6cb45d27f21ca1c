"""Login (OAuth2 password flow), logout, who-am-I; therapist accounts; the audit log."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Depends, HTTPException, Query, Request, Response, status
from fastapi.security import OAuth2PasswordRequestForm

from app.api.deps import (
    COOKIE_NAME,
    AdminDep,
    AuditDep,
    DBDep,
    LimiterDep,
    SettingsDep,
    UserDep,
    oauth2_scheme,
    token_from,
)
from app.api.schemas import (
    AuditOut,
    Page,
    TokenOut,
    UserCreate,
    UserOut,
    error_responses,
)
from app.store import crud
from app.store.credentials import verify_password

router = APIRouter(tags=["auth"])


@router.post("/auth/token", response_model=TokenOut, responses=error_responses(429))
def login(
    request: Request,
    response: Response,
    form: Annotated[OAuth2PasswordRequestForm, Depends()],
    db: DBDep,
    limiter: LimiterDep,
    settings: SettingsDep,
    cookie: Annotated[bool, Query(description="also set the HttpOnly session cookie (dashboard)")] = False,
) -> TokenOut:
    """Exchange username and password (form fields) for a bearer token.

    Failed attempts are limited per username (``REHAB_LOGIN_MAX_FAILURES`` per ``REHAB_LOGIN_WINDOW_S``,
    then a lock-out that doubles each time) and per client address (``REHAB_LOGIN_MAX_FAILURES_PER_ADDRESS``
    failures of any usernames): beyond either, 429 with ``Retry-After`` (``app.api.throttle``). The
    failures are counted in the store, by every API process on it together.
    """
    username = form.username.strip()[:64]
    host = request.client.host if request.client else "?"
    wait = limiter.retry_after(username, host)
    if wait > 0:
        raise HTTPException(
            status.HTTP_429_TOO_MANY_REQUESTS,
            "too many failed logins; try again later",
            headers={"Retry-After": str(int(wait) + 1)},
        )
    user = crud.user_by_name(db, username)
    if not verify_password(user.password_hash if user else None, form.password[:256]) or not user or not user.is_active:
        limiter.failure(username, host)
        crud.audit(db, None, "login_failed", "user", user.id if user else None, {"username": username})
        raise HTTPException(
            status.HTTP_401_UNAUTHORIZED, "wrong username or password", headers={"WWW-Authenticate": "Bearer"}
        )
    limiter.success(username)
    ttl = settings.token_ttl_s
    token = crud.issue_token(db, user, ttl)
    crud.audit(db, user, "login", "user", user.id)
    if cookie:
        response.set_cookie(
            COOKIE_NAME, token, max_age=ttl, httponly=True, samesite="strict", secure=settings.cookie_secure, path="/"
        )
    return TokenOut(access_token=token, expires_in=ttl)


@router.post("/auth/logout", status_code=204)
def logout(
    request: Request,
    response: Response,
    user: UserDep,
    db: DBDep,
    bearer: Annotated[str | None, Depends(oauth2_scheme)],
) -> Response:
    """Revoke the presented token and clear the cookie."""
    token, _ = token_from(request, bearer)
    if token:
        crud.revoke_token(db, token)
    crud.audit(db, user, "logout", "user", user.id)
    out = Response(status_code=204)
    out.delete_cookie(COOKIE_NAME, path="/")
    return out


@router.get("/auth/me", response_model=UserOut)
def me(user: UserDep) -> UserOut:
    """The logged-in therapist."""
    return UserOut.model_validate(user)


@router.get("/users", response_model=Page)
def list_users(_: AdminDep, db: DBDep) -> Page:
    """Every therapist account (administrators only)."""
    from sqlalchemy import select

    from app.store.models import User

    rows = db.scalars(select(User).order_by(User.id)).all()
    return Page(
        total=len(rows),
        offset=0,
        limit=len(rows),
        items=[UserOut.model_validate(u).model_dump(mode="json") for u in rows],
    )


@router.post("/users", response_model=UserOut, status_code=201)
def create_user(body: UserCreate, admin: AdminDep, db: DBDep) -> UserOut:
    """Create a therapist account (administrators only); 409 if the username exists."""
    user = crud.create_user(db, body.username, body.password, body.is_admin)
    crud.audit(db, admin, "create", "user", user.id, {"username": user.username, "is_admin": user.is_admin})
    return UserOut.model_validate(user)


@router.get("/audit", response_model=Page)
def audit_log(
    _: AdminDep,
    db: DBDep,
    audit: AuditDep,
    entity_type: Annotated[str | None, Query(max_length=32)] = None,
    entity_id: Annotated[int | None, Query(ge=1, le=2**31 - 1)] = None,
    offset: Annotated[int, Query(ge=0, le=2**31 - 1)] = 0,
    limit: Annotated[int, Query(ge=1, le=1000)] = 100,
) -> Page:
    """Who read or changed what, newest first (administrators only). Reads are written behind the request
    (within 0.1 s); this process's are written before the answer."""
    audit.flush()
    total, rows = crud.list_audit(db, entity_type, entity_id, offset, limit)
    return Page(
        total=total,
        offset=offset,
        limit=limit,
        items=[AuditOut.model_validate(r).model_dump(mode="json") for r in rows],
    )
