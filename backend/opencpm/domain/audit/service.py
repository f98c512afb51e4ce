"""Writing and reading the audit trail. `record` is the only way in; there is no way to change
or remove an event. Callers pass the acting user (or, for failed logins, just a name)."""

from __future__ import annotations

from dataclasses import dataclass
from datetime import UTC, datetime
from enum import StrEnum
from typing import Any, ClassVar

from sqlalchemy import func, select
from sqlalchemy.orm import Session

from opencpm.core.db import utcnow

from .models import AuditEvent


class AuditAction(StrEnum):
    """Actions of the foundation. Other features may record their own action strings
    (e.g. "routine.created", "session.started"); use `<record>.<verb>` names."""

    LOGIN = "auth.login"
    LOGOUT = "auth.logout"
    LOGIN_FAILED = "auth.login_failed"
    LOGIN_LOCKED = "auth.login_locked"
    LOGIN_BLOCKED = "auth.login_blocked"
    SESSIONS_REVOKED = "auth.sessions_revoked"
    USER_CREATED = "user.created"
    USER_UPDATED = "user.updated"
    PATIENT_VIEWED = "patient.viewed"
    PATIENT_CREATED = "patient.created"
    PATIENT_UPDATED = "patient.updated"
    PATIENT_ARCHIVED = "patient.archived"
    PATIENT_RESTORED = "patient.restored"
    EXPORT = "export"


@dataclass(frozen=True)
class Actor:
    """Who acted: a user id and name, or only a name (failed login), or nobody (system)."""

    user_id: int | None
    username: str | None
    ip_address: str | None = None

    SYSTEM: ClassVar[Actor]


Actor.SYSTEM = Actor(user_id=None, username="system")


def record(
    db: Session,
    action: str,
    *,
    actor: Actor,
    target_type: str | None = None,
    target_id: int | str | None = None,
    detail: dict[str, Any] | None = None,
    at: datetime | None = None,
) -> AuditEvent:
    """Append one event to the trail (flushed with the unit of work)."""
    event = AuditEvent(
        at=at or utcnow(),
        actor_id=actor.user_id,
        actor_username=actor.username,
        action=str(action),
        target_type=target_type,
        target_id=None if target_id is None else str(target_id),
        detail=dict(detail or {}),
        ip_address=actor.ip_address,
    )
    db.add(event)
    return event


@dataclass(frozen=True)
class AuditQuery:
    action: str | None = None
    actor_id: int | None = None
    target_type: str | None = None
    target_id: str | None = None
    since: datetime | None = None
    until: datetime | None = None
    limit: int = 50
    offset: int = 0


def _aware(moment: datetime | None) -> datetime | None:
    """Filters given without an offset are taken as UTC."""
    if moment is not None and moment.tzinfo is None:
        return moment.replace(tzinfo=UTC)
    return moment


def list_events(db: Session, query: AuditQuery) -> tuple[list[AuditEvent], int]:
    """Newest first, filtered; returns the page and the total number of matches."""
    since, until = _aware(query.since), _aware(query.until)
    conditions = []
    if query.action:
        conditions.append(AuditEvent.action == query.action)
    if query.actor_id is not None:
        conditions.append(AuditEvent.actor_id == query.actor_id)
    if query.target_type:
        conditions.append(AuditEvent.target_type == query.target_type)
    if query.target_id:
        conditions.append(AuditEvent.target_id == query.target_id)
    if since:
        conditions.append(AuditEvent.at >= since)
    if until:
        conditions.append(AuditEvent.at < until)
    total = db.scalar(select(func.count()).select_from(AuditEvent).where(*conditions)) or 0
    rows = db.scalars(
        select(AuditEvent)
        .where(*conditions)
        .order_by(AuditEvent.at.desc(), AuditEvent.id.desc())
        .limit(query.limit)
        .offset(query.offset)
    ).all()
    return list(rows), int(total)
