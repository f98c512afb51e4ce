"""The audit trail, read-only, for admins."""

from __future__ import annotations

from datetime import datetime
from typing import Annotated

from fastapi import APIRouter, Query
from pydantic import StringConstraints

from opencpm.core.validation import MAX_DB_INT, SingleLine
from opencpm.domain.audit.schemas import AuditEventOut, AuditPage
from opencpm.domain.audit.service import AuditQuery, list_events

from .deps import AdminUser, SessionDep

router = APIRouter(prefix="/api/audit", tags=["audit"])

Filter = Annotated[str, StringConstraints(max_length=64), SingleLine]


@router.get("", response_model=AuditPage)
def list_audit_events(
    _admin: AdminUser,
    db: SessionDep,
    action: Filter | None = None,
    actor_id: Annotated[int | None, Query(ge=1, le=MAX_DB_INT)] = None,
    target_type: Filter | None = None,
    target_id: Filter | None = None,
    since: datetime | None = None,
    until: datetime | None = None,
    limit: Annotated[int, Query(ge=1, le=500)] = 50,
    offset: Annotated[int, Query(ge=0, le=10_000_000)] = 0,
) -> AuditPage:
    items, total = list_events(
        db,
        AuditQuery(action=action, actor_id=actor_id, target_type=target_type,
                   target_id=target_id, since=since, until=until, limit=limit, offset=offset),
    )
    return AuditPage(items=[AuditEventOut.model_validate(e) for e in items], total=total,
                     limit=limit, offset=offset)
