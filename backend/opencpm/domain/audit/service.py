"""Writing and reading the audit trail. `record` is the only way in; there is no way to change
or remove an event. Callers pass the acting user (or, for failed logins, just a name)."""

from __future__ import annotations

from dataclasses import dataclass
from datetime import UTC, datetime
from enum import StrEnum
from typing import Any, ClassVar, cast

from sqlalchemy import Table, event, func, insert, select
from sqlalchemy.orm import ORMExecuteState, Session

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
    PATIENT_LISTED = "patient.listed"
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
) -> None:
    """Append one event to the trail, in the caller's unit of work: written with the rest of
    its changes, or not at all if they are rolled back.

    The rows of one unit of work are gathered and inserted in one statement (no ORM object
    each: a page that records what was viewed pays for one INSERT), before the next query
    in that session (so it sees them) and at the latest just before the commit."""
    db.info.setdefault(_PENDING, []).append(
        {
            "at": at or utcnow(),
            "actor_id": actor.user_id,
            "actor_username": actor.username,
            "action": str(action),
            "target_type": target_type,
            "target_id": None if target_id is None else str(target_id),
            "detail": dict(detail or {}),
            "ip_address": actor.ip_address,
        }
    )


_PENDING = "opencpm_audit_pending"


def _write_pending(db: Session) -> None:
    rows = db.info.pop(_PENDING, None)  # popped first: the INSERT below is a statement too
    if rows:
        # On the session's connection, not through the ORM: the rows are plain values, and
        # the ORM's bulk-insert path cost more than the statement (a tenth of a list page).
        db.connection().execute(_INSERT_EVENTS, rows)


_INSERT_EVENTS = insert(cast(Table, AuditEvent.__table__))


@event.listens_for(Session, "do_orm_execute")
def _before_a_statement(state: ORMExecuteState) -> None:
    if state.session.info.get(_PENDING):
        _write_pending(state.session)


@event.listens_for(Session, "before_commit")
def _before_the_commit(db: Session) -> None:
    _write_pending(db)


@event.listens_for(Session, "after_rollback")
def _after_a_rollback(db: Session) -> None:
    db.info.pop(_PENDING, None)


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
