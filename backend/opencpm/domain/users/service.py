"""Accounts and authentication: users, login with throttling, sessions, revocation.

Every function takes the caller's SQLAlchemy session and never commits (the unit of work does).
Login never raises for a bad password: it returns a `LoginFailure` so the caller can still
commit the failure counter and the audit record before answering 401/429.
"""

from __future__ import annotations

from dataclasses import dataclass
from datetime import datetime, timedelta

from sqlalchemy import func, select, update
from sqlalchemy.orm import Session

from opencpm.core.config import Settings
from opencpm.core.db import utcnow
from opencpm.core.errors import AppError, Conflict, NotFound, TooManyRequests, Unauthorized
from opencpm.core.security import (
    Passwords,
    generate_password,
    hash_session_token,
    new_token,
)
from opencpm.domain.audit.service import Actor, AuditAction, record

from .models import LoginThrottle, Role, User, UserSession
from .schemas import UserCreate, UserUpdate

INVALID_CREDENTIALS = "invalid username or password"


def normalize_username(username: str) -> str:
    return username.strip().lower()


def actor_of(user: User, ip_address: str | None = None) -> Actor:
    return Actor(user_id=user.id, username=user.username, ip_address=ip_address)


# --- users ----------------------------------------------------------------------------------


def get_user(db: Session, user_id: int) -> User:
    user = db.get(User, user_id)
    if user is None:
        raise NotFound(f"no user with id {user_id}")
    return user


def find_user(db: Session, username: str) -> User | None:
    return db.scalar(select(User).where(User.username == normalize_username(username)))


def list_users(db: Session, *, role: Role | None = None) -> list[User]:
    query = select(User).order_by(User.username)
    if role is not None:
        query = query.where(User.role == role)
    return list(db.scalars(query))


def create_user(
    db: Session, passwords: Passwords, data: UserCreate, *, actor: Actor = Actor.SYSTEM
) -> User:
    if find_user(db, data.username) is not None:
        raise Conflict(f"username {data.username!r} is taken")
    user = User(
        username=normalize_username(data.username),
        full_name=data.full_name,
        role=data.role,
        password_hash=passwords.hash(data.password),
        is_active=True,
    )
    db.add(user)
    db.flush()
    record(
        db, AuditAction.USER_CREATED, actor=actor, target_type="user", target_id=user.id,
        detail={"username": user.username, "role": user.role.value},
    )
    return user


def update_user(
    db: Session, passwords: Passwords, user: User, data: UserUpdate, *, actor: Actor
) -> User:
    changed: list[str] = []
    if data.full_name is not None and data.full_name != user.full_name:
        user.full_name = data.full_name
        changed.append("full_name")
    if data.role is not None and data.role != user.role:
        _keep_one_admin(db, user, leaving=user.role is Role.ADMIN)
        user.role = data.role
        changed.append("role")
    if data.is_active is not None and data.is_active != user.is_active:
        if not data.is_active:
            _keep_one_admin(db, user, leaving=user.role is Role.ADMIN)
        user.is_active = data.is_active
        changed.append("is_active")
    if data.password is not None:
        user.password_hash = passwords.hash(data.password)
        changed.append("password")
    if changed:
        # A new role, a deactivation or a new password ends every open session of the user.
        if {"role", "is_active", "password"} & set(changed):
            revoke_user_sessions(db, user, reason="account_changed", actor=actor)
        record(
            db, AuditAction.USER_UPDATED, actor=actor, target_type="user", target_id=user.id,
            detail={"changed": changed},
        )
    db.flush()
    return user


def _keep_one_admin(db: Session, user: User, *, leaving: bool) -> None:
    if not leaving:
        return
    others = db.scalar(
        select(func.count()).select_from(User).where(
            User.role == Role.ADMIN, User.is_active.is_(True), User.id != user.id
        )
    )
    if not others:
        raise Conflict("this is the last active administrator")


def any_active_admin(db: Session) -> bool:
    return bool(
        db.scalar(select(User.id).where(User.role == Role.ADMIN, User.is_active.is_(True)).limit(1))
    )


def ensure_admin(
    db: Session, passwords: Passwords, *, username: str, password: str | None
) -> str | None:
    """First-run bootstrap: when no active admin exists, create one.

    Uses `password` if given, else generates one and returns it (the caller prints it once).
    Returns None when nothing was generated (an admin existed, or the password was given).
    """
    if any_active_admin(db):
        return None
    generated = None if password else generate_password()
    existing = find_user(db, username)
    if existing is not None:
        # The name is taken by a non-admin or inactive account: make it the admin again.
        existing.role = Role.ADMIN
        existing.is_active = True
        existing.password_hash = passwords.hash(password or generated or "")
        record(
            db, AuditAction.USER_UPDATED, actor=Actor.SYSTEM, target_type="user",
            target_id=existing.id, detail={"changed": ["role", "is_active", "password"],
                                           "reason": "bootstrap"},
        )
        db.flush()
        return generated
    create_user(
        db, passwords,
        UserCreate(username=username, password=password or generated or "", role=Role.ADMIN,
                   full_name="Administrator"),
    )
    return generated


# --- login and sessions ---------------------------------------------------------------------


@dataclass(frozen=True)
class SessionPolicy:
    idle_timeout: timedelta
    absolute_lifetime: timedelta
    max_failures: int
    failure_window: timedelta
    lockout: timedelta

    @classmethod
    def from_settings(cls, settings: Settings) -> SessionPolicy:
        return cls(
            idle_timeout=timedelta(minutes=settings.session_idle_timeout_minutes),
            absolute_lifetime=timedelta(hours=settings.session_absolute_lifetime_hours),
            max_failures=settings.login_max_failures,
            failure_window=timedelta(minutes=settings.login_failure_window_minutes),
            lockout=timedelta(seconds=settings.login_lockout_seconds),
        )


@dataclass(frozen=True)
class LoginSuccess:
    user: User
    session: UserSession
    token: str


@dataclass(frozen=True)
class LoginFailure:
    error: AppError


# A real hash of a random password, verified when the username is unknown so that a wrong
# name costs the same time as a wrong password.
_dummy_hashes: dict[int, str] = {}


def _dummy_hash(passwords: Passwords) -> str:
    key = id(passwords.hasher)
    if key not in _dummy_hashes:
        _dummy_hashes[key] = passwords.hash(generate_password())
    return _dummy_hashes[key]


def login(
    db: Session,
    settings: Settings,
    passwords: Passwords,
    *,
    username: str,
    password: str,
    ip_address: str | None = None,
    user_agent: str | None = None,
    now: datetime | None = None,
) -> LoginSuccess | LoginFailure:
    now = now or utcnow()
    policy = SessionPolicy.from_settings(settings)
    key = normalize_username(username)[:64]
    anonymous = Actor(user_id=None, username=key, ip_address=ip_address)

    throttle = db.get(LoginThrottle, key)
    if throttle is not None and throttle.locked_until is not None and throttle.locked_until > now:
        retry = max(1, int((throttle.locked_until - now).total_seconds() + 0.999))
        record(db, AuditAction.LOGIN_BLOCKED, actor=anonymous, target_type="user",
               detail={"retry_after_s": retry})
        return LoginFailure(
            TooManyRequests("too many failed logins; try again later", retry_after_s=retry)
        )

    user = find_user(db, key)
    if user is None:
        passwords.verify(_dummy_hash(passwords), password)
        ok = False
    else:
        ok = passwords.verify(user.password_hash, password) and user.is_active

    if not ok or user is None:
        return _register_failure(db, policy, throttle, key, anonymous, user, now)

    if throttle is not None:
        db.delete(throttle)
    if passwords.needs_rehash(user.password_hash):
        user.password_hash = passwords.hash(password)
    token = new_token()
    session = UserSession(
        token_hash=hash_session_token(settings, token),
        user_id=user.id,
        created_at=now,
        last_seen_at=now,
        expires_at=now + policy.absolute_lifetime,
        ip_address=ip_address,
        user_agent=(user_agent or "")[:255] or None,
    )
    db.add(session)
    db.flush()
    record(db, AuditAction.LOGIN, actor=actor_of(user, ip_address), target_type="user",
           target_id=user.id, detail={"session_id": session.id})
    return LoginSuccess(user=user, session=session, token=token)


def _register_failure(
    db: Session,
    policy: SessionPolicy,
    throttle: LoginThrottle | None,
    key: str,
    actor: Actor,
    user: User | None,
    now: datetime,
) -> LoginFailure:
    if throttle is None:
        throttle = LoginThrottle(username=key, failures=0, first_failure_at=now,
                                 last_failure_at=now)
        db.add(throttle)
    elif now - throttle.first_failure_at > policy.failure_window or throttle.locked_until:
        # Old failures (or a lock that has run out) no longer count.
        throttle.failures = 0
        throttle.first_failure_at = now
        throttle.locked_until = None
    throttle.failures += 1
    throttle.last_failure_at = now
    reason = "unknown_user" if user is None else (
        "inactive" if not user.is_active else "wrong_password"
    )
    record(db, AuditAction.LOGIN_FAILED, actor=actor, target_type="user",
           target_id=None if user is None else user.id,
           detail={"reason": reason, "failures": throttle.failures})
    if throttle.failures >= policy.max_failures:
        throttle.locked_until = now + policy.lockout
        record(db, AuditAction.LOGIN_LOCKED, actor=actor, target_type="user",
               target_id=None if user is None else user.id,
               detail={"failures": throttle.failures,
                       "locked_for_s": int(policy.lockout.total_seconds())})
    db.flush()
    return LoginFailure(Unauthorized(INVALID_CREDENTIALS))


def resolve_session(
    db: Session, settings: Settings, token: str | None, *, now: datetime | None = None,
    touch: bool = True,
) -> UserSession | None:
    """The live session for a cookie token, or None (unknown, revoked, idle, too old, or
    the account deactivated). A live session's idle clock restarts (`touch`)."""
    if not token or len(token) > 128:
        return None
    now = now or utcnow()
    session = db.scalar(
        select(UserSession).where(UserSession.token_hash == hash_session_token(settings, token))
    )
    if session is None or session.revoked_at is not None:
        return None
    policy = SessionPolicy.from_settings(settings)
    if now >= session.expires_at or now - session.last_seen_at >= policy.idle_timeout:
        return None
    if not session.user.is_active:
        return None
    # Restart the idle clock, but write at most every tenth of the idle timeout (capped at a
    # minute): a busy page would otherwise turn every read into a database write.
    if touch and now - session.last_seen_at >= min(policy.idle_timeout / 10,
                                                   timedelta(minutes=1)):
        session.last_seen_at = now
    return session


def logout(db: Session, session: UserSession, *, actor: Actor) -> None:
    session.revoked_at = utcnow()
    session.revoked_reason = "logout"
    record(db, AuditAction.LOGOUT, actor=actor, target_type="user", target_id=session.user_id,
           detail={"session_id": session.id})
    db.flush()


def revoke_user_sessions(db: Session, user: User, *, reason: str, actor: Actor) -> int:
    """End every open session of `user`; returns how many were open."""
    now = utcnow()
    result = db.execute(
        update(UserSession)
        .where(UserSession.user_id == user.id, UserSession.revoked_at.is_(None),
               UserSession.expires_at > now)
        .values(revoked_at=now, revoked_reason=reason[:64])
        .execution_options(synchronize_session="fetch")
    )
    count = int(result.rowcount or 0)  # type: ignore[attr-defined]
    record(db, AuditAction.SESSIONS_REVOKED, actor=actor, target_type="user", target_id=user.id,
           detail={"revoked": count, "reason": reason})
    return count
