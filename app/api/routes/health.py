"""``GET /api/v1/health`` - no authentication."""

from __future__ import annotations

from fastapi import APIRouter, Request

router = APIRouter(tags=["health"])


@router.get("/health")
def health(request: Request) -> dict:
    """200 once the service is ready (store migrated, runner manager up)."""
    mgr = getattr(request.app.state, "manager", None)
    return {"status": "ok" if mgr is not None else "starting", "live_sessions": mgr.live_count() if mgr else 0}
