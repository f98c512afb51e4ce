"""Accounts and authentication: users, login with throttling, sessions, revocation.

Every function takes the caller's SQLAlchemy session and never commits (the unit of work does;
`login` also takes short transactions of its own for the throttle, see `login`). Login never
raises for a bad password: it returns a `LoginFailure` so the caller can still commit the
audit record before answering 401/429.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from contextlib import AbstractContextManager, nullcontext
from dataclasses import dataclass
from datetime import UTC, datetime, timedelta
from typing import Any, NamedTuple, cast

from sqlalchemy import and_, bindparam, case, delete, literal, or_, select, update
from sqlalchemy.dialects.postgresql import insert as postgresql_insert
from sqlalchemy.dialects.sqlite import insert as sqlite_insert
from sqlalchemy.engine import CursorResult
from sqlalchemy.orm import Session, contains_eager
from sqlalchemy.orm.attributes import set_committed_value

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

from .models import ALL_ADDRESSES, USERNAME_MAX, LoginThrottle, Role, User, UserSession
from .schemas import UserCreate, UserUpdate

log = logging.getLogger(__name__)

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
        db,
        AuditAction.USER_CREATED,
        actor=actor,
        target_type="user",
        target_id=user.id,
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
    was_active_admin = user.role is Role.ADMIN and user.is_active
    if data.role is not None and data.role != user.role:
        _keep_one_admin(db, user, leaving=user.role is Role.ADMIN)
        user.role = data.role
        changed.append("role")
    if data.is_active is not None and data.is_active != user.is_active:
        if not data.is_active:
            _keep_one_admin(db, user, leaving=user.role is Role.ADMIN)
        user.is_active = data.is_active
        changed.append("is_active")
    if was_active_admin and not (user.role is Role.ADMIN and user.is_active):
        # Check again once our change is written. On SQLite the flush takes the database's
        # write lock, so a concurrent demotion has either committed (and is seen here) or
        # waits for us; on PostgreSQL `_keep_one_admin` locked the admin rows.
        db.flush()
        if not any_active_admin(db):
            raise Conflict("this is the last active administrator")
    if data.password is not None:
        user.password_hash = passwords.hash(data.password)
        changed.append("password")
    if changed:
        # A new role, a deactivation or a new password ends every open session of the user.
        if {"role", "is_active", "password"} & set(changed):
            revoke_user_sessions(db, user, reason="account_changed", actor=actor)
        record(
            db,
            AuditAction.USER_UPDATED,
            actor=actor,
            target_type="user",
            target_id=user.id,
            detail={"changed": changed},
        )
    db.flush()
    return user


def _keep_one_admin(db: Session, user: User, *, leaving: bool) -> None:
    if not leaving:
        return
    # FOR UPDATE (PostgreSQL; SQLite ignores it and relies on the re-check after the flush in
    # `update_user`): two requests demoting the last two admins at once would otherwise each
    # see the other still in office and both succeed. The second now waits for the first to
    # commit and then sees it gone. Rows locked in id order, so two such requests cannot
    # deadlock.
    admins = db.scalars(
        select(User.id)
        .where(User.role == Role.ADMIN, User.is_active.is_(True))
        .order_by(User.id)
        .with_for_update()
    ).all()
    if not [admin_id for admin_id in admins if admin_id != user.id]:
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
        # Sessions opened under the old role (and old password) must not carry admin rights.
        revoke_user_sessions(db, existing, reason="bootstrap", actor=Actor.SYSTEM)
        record(
            db,
            AuditAction.USER_UPDATED,
            actor=Actor.SYSTEM,
            target_type="user",
            target_id=existing.id,
            detail={"changed": ["role", "is_active", "password"], "reason": "bootstrap"},
        )
        db.flush()
        return generated
    create_user(
        db,
        passwords,
        UserCreate(
            username=username,
            password=password or generated or "",
            role=Role.ADMIN,
            full_name="Administrator",
        ),
    )
    return generated


# --- login and sessions ---------------------------------------------------------------------
#
# Login throttling (the policy is also in the README's security model).
# - Per (username, client address): `login_max_failures` failed logins within the window lock
#   that address out for that username for `login_lockout_seconds`. Brute force from one
#   address stops there.
# - Per username, all addresses together: `login_max_failures_per_username` failures within
#   the window put the username under lock for `login_lockout_seconds`. While it lasts, every
#   address that has failed for it in the window is refused, and an address with no failure
#   gets one try (a failure makes it a failing address). A distributed attack is slowed to one
#   guess per address per window, while the right password still gets in from an address that
#   has not been failing: nobody can lock the owner (or the admin) out just by failing.
# - Unknown usernames are counted like known ones (nothing tells which accounts exist).
# - Failures are counted, not attempts: a check in flight never counts against another. So
#   that parallel guesses cannot squeeze past the limit, at most (limit - failures so far)
#   checks of one (username, address) run at once in this process; the others wait for them
#   (briefly) and then see their outcome. Concurrent correct logins all get in.
# - The counter of a failure is committed before the next check of the same address starts;
#   a success clears its address's counter. Every attempt leaves an audit row.


@dataclass(frozen=True)
class SessionPolicy:
    idle_timeout: timedelta
    absolute_lifetime: timedelta
    max_failures: int
    max_failures_per_username: int
    failure_window: timedelta
    lockout: timedelta

    @classmethod
    def from_settings(cls, settings: Settings) -> SessionPolicy:
        return cls(
            idle_timeout=timedelta(minutes=settings.session_idle_timeout_minutes),
            absolute_lifetime=timedelta(hours=settings.session_absolute_lifetime_hours),
            max_failures=settings.login_max_failures,
            max_failures_per_username=settings.login_max_failures_per_username,
            failure_window=timedelta(minutes=settings.login_failure_window_minutes),
            lockout=timedelta(seconds=settings.login_lockout_seconds),
        )

    @property
    def touch_interval(self) -> timedelta:
        """How often a live session's idle clock is written: a tenth of the idle timeout, at
        most a minute (a busy page would otherwise turn every read into a database write)."""
        return min(self.idle_timeout / 10, timedelta(minutes=1))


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


TransactionScope = Callable[[], AbstractContextManager[Session]]
"""Opens a short transaction of its own that commits on exit, e.g. `database.unit_of_work`.
`login` reads the throttle in one (so no connection is held while the password is checked)
and counts a failure in one (so the next check of the same address sees it)."""

CHECK_WAIT_S = 10.0
"""How long a login waits for the checks in flight before it (of the same username and
address) to finish; only reached by a flood, which is then refused (429)."""
UNKNOWN_ADDRESS = "unknown"


@dataclass(frozen=True)
class _Counter:
    failures: int  # within the window (0 when the window or the lock has run out)
    locked_until: datetime | None  # a lock still in force


@dataclass(frozen=True)
class _ThrottleState:
    address: _Counter
    username: _Counter

    def refusal(self) -> datetime | None:
        """When the refusal of this attempt ends, or None: the password may be checked."""
        if self.address.locked_until is not None:
            return self.address.locked_until
        if self.username.locked_until is not None and self.address.failures > 0:
            return self.username.locked_until
        return None

    def checks_allowed(self, policy: SessionPolicy) -> int:
        """Checks of this address that may be in flight at once: the failures it has left."""
        if self.username.locked_until is not None:
            return 1 - self.address.failures  # a clean address gets one try
        return policy.max_failures - self.address.failures


@dataclass(frozen=True)
class _Account:
    """The few fields of a user a login needs, read before the (slow) password check."""

    id: int
    password_hash: str
    is_active: bool


class _ChecksInFlight:
    """Password checks under way in this process, per (username, address).

    A check may start when fewer than `allowed` checks of its key are running, where `allowed`
    comes from the throttle read just before. That read is only good if no check finished
    (and committed its outcome) since: `start` takes the `finished` count seen before the
    read and refuses if it moved, and the caller reads again."""

    def __init__(self) -> None:
        self._changed = threading.Condition()
        self._running: dict[tuple[str, str], int] = {}
        self.finished = 0  # bumped on every finish

    def start(self, key: tuple[str, str], allowed: int, seen: int) -> bool:
        with self._changed:
            if self.finished != seen or self._running.get(key, 0) >= allowed:
                return False
            self._running[key] = self._running.get(key, 0) + 1
            return True

    def wait(self, seen: int, timeout: float) -> None:
        """Until a check finishes (at once if one did since `seen`), at most `timeout` s."""
        with self._changed:
            if self.finished == seen:
                self._changed.wait(timeout)

    def finish(self, key: tuple[str, str]) -> None:
        with self._changed:
            left = self._running[key] - 1
            if left:
                self._running[key] = left
            else:
                del self._running[key]
            self.finished += 1
            self._changed.notify_all()


_checks = _ChecksInFlight()


def _aware(moment: datetime | None) -> datetime | None:
    # RETURNING and plain selects bypass the ORM type on some drivers: aware UTC always.
    if moment is not None and moment.tzinfo is None:
        return moment.replace(tzinfo=UTC)
    return moment


def _counter(row: LoginThrottle | None, policy: SessionPolicy, now: datetime) -> _Counter:
    if row is None:
        return _Counter(0, None)
    locked_until = _aware(row.locked_until)
    if locked_until is not None:
        # A lock in force counts; one that ran out starts the count over.
        return _Counter(row.failures, locked_until) if locked_until > now else _Counter(0, None)
    first = _aware(row.first_failure_at)
    if first is None or first < now - policy.failure_window:
        return _Counter(0, None)
    return _Counter(row.failures, None)


def _read_throttle(
    db: Session, policy: SessionPolicy, key: str, address: str, now: datetime
) -> _ThrottleState:
    rows = {
        row.address: row
        for row in db.scalars(
            select(LoginThrottle).where(
                LoginThrottle.username == key, LoginThrottle.address.in_([address, ALL_ADDRESSES])
            )
        )
    }
    return _ThrottleState(
        address=_counter(rows.get(address), policy, now),
        username=_counter(rows.get(ALL_ADDRESSES), policy, now),
    )


def _read_account(db: Session, key: str) -> _Account | None:
    row = db.execute(
        select(User.id, User.password_hash, User.is_active).where(User.username == key)
    ).one_or_none()
    return None if row is None else _Account(row.id, row.password_hash, row.is_active)


def _count_failure(
    db: Session, policy: SessionPolicy, key: str, address: str, limit: int, now: datetime
) -> tuple[int, bool]:
    """Add one failure to a counter row in one atomic statement; returns (failures in the
    window, whether this failure engaged the lock).

    `INSERT ... ON CONFLICT DO UPDATE ... RETURNING` counts in the database, so that parallel
    failures (of several addresses on the per-username row) each get their own number and the
    first insert of a new key cannot race into a unique violation. A window whose first
    failure is too old, or a lock that ran out, starts over at 1. Works on SQLite >= 3.35 and
    PostgreSQL.
    """
    table = LoginThrottle.__table__
    dialect = db.get_bind().dialect.name
    if dialect == "postgresql":
        insert: Any = postgresql_insert
    elif dialect == "sqlite":
        insert = sqlite_insert
    else:  # pragma: no cover - the project supports exactly these two
        raise RuntimeError(f"login throttling does not support the {dialect} dialect")
    c = table.c
    moment = literal(now, type_=c.first_failure_at.type)  # typed: stored like the column
    locked = and_(c.locked_until.is_not(None), c.locked_until > now)
    stale = or_(
        c.locked_until.is_not(None), c.first_failure_at < now - policy.failure_window
    )  # (a lock that is not in force has run out)
    statement = (
        insert(table)
        .values(
            username=key,
            address=address,
            failures=1,
            first_failure_at=now,
            last_failure_at=now,
            locked_until=None,
        )
        .on_conflict_do_update(
            index_elements=[c.username, c.address],
            set_={
                # Every SET expression sees the row as it was before this statement.
                "failures": case((locked, c.failures + 1), (stale, 1), else_=c.failures + 1),
                "first_failure_at": case(
                    (locked, c.first_failure_at), (stale, moment), else_=c.first_failure_at
                ),
                "locked_until": case((locked, c.locked_until), else_=None),
                "last_failure_at": now,
            },
        )
        .returning(c.failures, c.locked_until)
    )
    row = db.execute(statement).one()
    failures = int(row.failures)
    if _aware(row.locked_until) is not None or failures < limit:
        return failures, False
    engaged = db.execute(
        update(LoginThrottle)
        .where(
            LoginThrottle.username == key,
            LoginThrottle.address == address,
            LoginThrottle.locked_until.is_(None),
        )
        .values(locked_until=now + policy.lockout)
        .execution_options(synchronize_session=False)
    )
    return failures, bool(cast(CursorResult[Any], engaged).rowcount)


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
    scope: TransactionScope | None = None,
) -> LoginSuccess | LoginFailure:
    """Check a username and password under the throttling policy above.

    `scope` opens the short transactions of the throttle (default: `db` itself, which is
    correct for one login at a time but counts a failure only when `db` commits). The web
    request passes `database.unit_of_work`: then no connection is held while the password is
    checked, and `db` is used only to record the outcome (session, audit), committed by the
    request's unit of work.
    """
    policy = SessionPolicy.from_settings(settings)
    key = normalize_username(username)[:USERNAME_MAX]
    address = (ip_address or UNKNOWN_ADDRESS)[:64]
    transaction = scope or (lambda: nullcontext(db))
    deadline = time.monotonic() + CHECK_WAIT_S
    while True:
        moment = now or utcnow()
        seen = _checks.finished
        with transaction() as reading:
            state = _read_throttle(reading, policy, key, address, moment)
            account = _read_account(reading, key)
        anonymous = Actor(user_id=None, username=key, ip_address=ip_address)
        refused_until = state.refusal()
        if refused_until is not None:
            return _refuse(db, key, anonymous, account, state, refused_until, moment)
        allowed = state.checks_allowed(policy)
        if allowed <= 0:  # the limit was lowered below the failures counted: a lock in effect
            return _refuse(db, key, anonymous, account, state, moment + policy.lockout, moment)
        if _checks.start((key, address), allowed, seen):
            break
        remaining = deadline - time.monotonic()
        if remaining <= 0:
            return _refuse(db, key, anonymous, account, state, None, moment)
        _checks.wait(seen, remaining)  # a check of this address ends, then look again
    try:
        if account is None:
            passwords.verify(_dummy_hash(passwords), password)
            ok = False
        else:
            ok = passwords.verify(account.password_hash, password) and account.is_active
        if not ok or account is None:
            # Committed before this check's slot is given up (`finally`): the next check of
            # this address sees it. Recorded in `db` only afterwards: on SQLite the count's
            # transaction holds the write lock until it ends.
            with transaction() as counting:
                failures = _count_failures(counting, policy, key, address, moment)
            return _record_failure(db, policy, anonymous, account, failures)
    finally:
        _checks.finish((key, address))
    # Hashed before any write: on SQLite the first write takes the database's write lock.
    rehashed = passwords.hash(password) if passwords.needs_rehash(account.password_hash) else None
    return _open_session(
        db, settings, policy, key, address, account.id, rehashed, ip_address, user_agent, moment
    )


def _open_session(
    db: Session,
    settings: Settings,
    policy: SessionPolicy,
    key: str,
    address: str,
    user_id: int,
    rehashed: str | None,
    ip_address: str | None,
    user_agent: str | None,
    now: datetime,
) -> LoginSuccess:
    """The right password: clear this address's failures and open a session."""
    db.execute(
        delete(LoginThrottle).where(LoginThrottle.username == key, LoginThrottle.address == address)
    )
    user = get_user(db, user_id)
    if rehashed is not None:
        user.password_hash = rehashed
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
    record(
        db,
        AuditAction.LOGIN,
        actor=actor_of(user, ip_address),
        target_type="user",
        target_id=user.id,
        detail={"session_id": session.id},
    )
    return LoginSuccess(user=user, session=session, token=token)


def _refuse(
    db: Session,
    key: str,
    actor: Actor,
    account: _Account | None,
    state: _ThrottleState,
    until: datetime | None,
    now: datetime,
) -> LoginFailure:
    """Refused without looking at the password: this address is locked out for this username
    (or the username is under lock and this address has been failing), or, with `until`
    None, too many checks of this address were in flight for too long."""
    retry = 1 if until is None else max(1, int((until - now).total_seconds() + 0.999))
    if until is None:
        reason = "busy"
    elif state.address.locked_until is not None:
        reason = "address_locked"
    else:
        reason = "username_locked"
    record(
        db,
        AuditAction.LOGIN_BLOCKED,
        actor=actor,
        target_type="user",
        target_id=None if account is None else account.id,
        detail={"retry_after_s": retry, "reason": reason, "failures": state.address.failures},
    )
    db.flush()
    return LoginFailure(
        TooManyRequests("too many failed logins; try again later", retry_after_s=retry)
    )


@dataclass(frozen=True)
class _Failures:
    address: int  # failures of this address (for this username) within the window
    username: int  # failures of this username from every address
    address_locked: bool  # this failure locked the address out
    username_locked: bool  # this failure put the username under lock


def _count_failures(
    db: Session, policy: SessionPolicy, key: str, address: str, now: datetime
) -> _Failures:
    address_failures, address_locked = _count_failure(
        db, policy, key, address, policy.max_failures, now
    )
    total, username_locked = _count_failure(
        db, policy, key, ALL_ADDRESSES, policy.max_failures_per_username, now
    )
    _prune_throttles(db, policy, keep=key, now=now)
    return _Failures(address_failures, total, address_locked, username_locked)


def _record_failure(
    db: Session,
    policy: SessionPolicy,
    actor: Actor,
    account: _Account | None,
    failures: _Failures,
) -> LoginFailure:
    reason = (
        "unknown_user"
        if account is None
        else ("inactive" if not account.is_active else "wrong_password")
    )
    target_id = None if account is None else account.id
    record(
        db,
        AuditAction.LOGIN_FAILED,
        actor=actor,
        target_type="user",
        target_id=target_id,
        detail={
            "reason": reason,
            "failures": failures.address,
            "failures_all_addresses": failures.username,
        },
    )
    for scope, engaged, count in (
        ("address", failures.address_locked, failures.address),
        ("username", failures.username_locked, failures.username),
    ):
        if not engaged:
            continue
        record(
            db,
            AuditAction.LOGIN_LOCKED,
            actor=actor,
            target_type="user",
            target_id=target_id,
            detail={
                "scope": scope,
                "failures": count,
                "locked_for_s": int(policy.lockout.total_seconds()),
            },
        )
        # Operators watch logs, not only the audit table. Never log the password.
        log.warning(
            "login locked for %r %s after %d failed attempts (for %d s)",
            actor.username,
            f"from {actor.ip_address or 'an unknown address'}"
            if scope == "address"
            else "from every address that has been failing",
            count,
            int(policy.lockout.total_seconds()),
        )
    db.flush()
    return LoginFailure(Unauthorized(INVALID_CREDENTIALS))


def _prune_throttles(db: Session, policy: SessionPolicy, *, keep: str, now: datetime) -> None:
    """Forget counters that no longer count: window over and no lock in force. Without this,
    every name ever tried (most of them unknown) would keep a row forever."""
    db.execute(
        delete(LoginThrottle).where(
            LoginThrottle.username != keep,
            LoginThrottle.first_failure_at < now - policy.failure_window,
            or_(LoginThrottle.locked_until.is_(None), LoginThrottle.locked_until <= now),
        )
    )


class _TouchClaims:
    """The sessions whose idle clock this process wrote lately, by token hash (unique across
    databases), so that of many parallel requests on one cookie only one writes it: the rest
    neither write nor wait for that row."""

    MAX_ENTRIES = 10_000

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._claimed: dict[str, float] = {}

    def claim(self, token_hash: str, interval_s: float) -> bool:
        now = time.monotonic()
        with self._lock:
            last = self._claimed.get(token_hash)
            if last is not None and now - last < interval_s:
                return False
            self._claimed[token_hash] = now
            if len(self._claimed) > self.MAX_ENTRIES:
                self._claimed = {k: t for k, t in self._claimed.items() if now - t < interval_s}
            return True


_touches = _TouchClaims()


# Built once: every authenticated request runs it, and building a statement (and its cache
# key) again each time cost more than running it.
_SESSION_BY_TOKEN = (
    select(UserSession)
    .join(UserSession.user)
    .options(contains_eager(UserSession.user))
    .where(UserSession.token_hash == bindparam("token_hash"))
)


class SessionLookup(NamedTuple):
    """A cookie's live session (None: no live session) and whether its idle clock was just
    restarted (`touched`: an UPDATE the caller's transaction has not committed yet)."""

    session: UserSession | None
    touched: bool


def look_up_session(
    db: Session,
    settings: Settings,
    token: str | None,
    *,
    now: datetime | None = None,
    touch: bool = True,
) -> SessionLookup:
    """The live session for a cookie token (its user loaded with it, in one query); None when
    unknown, revoked, idle, too old, or the account deactivated.

    A live session's idle clock restarts (`touch`): at most every `touch_interval`, by one
    request per session in this process, with a conditional UPDATE that only moves it forward
    (another process may have written it already). It is not an ORM change: the caller
    commits it at once when `touched` (api/deps.py does, before the endpoint runs), so no
    request holds that row, or SQLite's write lock, while it does its own work.
    """
    if not token or len(token) > 128:
        return SessionLookup(None, False)
    now = now or utcnow()
    token_hash = hash_session_token(settings, token)
    session = db.scalar(_SESSION_BY_TOKEN, {"token_hash": token_hash})
    if session is None or session.revoked_at is not None:
        return SessionLookup(None, False)
    policy = SessionPolicy.from_settings(settings)
    if now >= session.expires_at or now - session.last_seen_at >= policy.idle_timeout:
        return SessionLookup(None, False)
    if not session.user.is_active:
        return SessionLookup(None, False)
    interval = policy.touch_interval
    if (
        touch
        and now - session.last_seen_at >= interval
        and _touches.claim(token_hash, interval.total_seconds())
    ):
        db.execute(
            update(UserSession)
            .where(UserSession.id == session.id, UserSession.last_seen_at < now)
            .values(last_seen_at=now)
            .execution_options(synchronize_session=False)
        )
        set_committed_value(session, "last_seen_at", now)
        return SessionLookup(session, True)
    return SessionLookup(session, False)


def resolve_session(
    db: Session,
    settings: Settings,
    token: str | None,
    *,
    now: datetime | None = None,
    touch: bool = True,
) -> UserSession | None:
    """The live session for a cookie token, or None (`look_up_session` without `touched`;
    the caller commits its unit of work soon, as a WebSocket's short checks do)."""
    return look_up_session(db, settings, token, now=now, touch=touch).session


def logout(db: Session, session: UserSession, *, actor: Actor) -> None:
    session.revoked_at = utcnow()
    session.revoked_reason = "logout"
    record(
        db,
        AuditAction.LOGOUT,
        actor=actor,
        target_type="user",
        target_id=session.user_id,
        detail={"session_id": session.id},
    )
    db.flush()


def revoke_user_sessions(db: Session, user: User, *, reason: str, actor: Actor) -> int:
    """End every open session of `user`; returns how many were open."""
    now = utcnow()
    result = db.execute(
        update(UserSession)
        .where(
            UserSession.user_id == user.id,
            UserSession.revoked_at.is_(None),
            UserSession.expires_at > now,
        )
        .values(revoked_at=now, revoked_reason=reason[:64])
        .execution_options(synchronize_session="fetch")
    )
    count = int(cast(CursorResult[Any], result).rowcount or 0)  # an UPDATE gives a cursor result
    record(
        db,
        AuditAction.SESSIONS_REVOKED,
        actor=actor,
        target_type="user",
        target_id=user.id,
        detail={"revoked": count, "reason": reason},
    )
    return count
