"""Database plumbing: the declarative `Base`, engines for SQLite and PostgreSQL, the unit of work
and the Alembic migration runner.

- One `Base` whose metadata carries a naming convention, so constraint names are identical on
  SQLite and PostgreSQL and Alembic can alter them later (batch mode on SQLite needs names).
- `UtcDateTime`: timestamps are always timezone-aware UTC in Python, whatever the backend
  stores (SQLite keeps no offset).
- `Database`: one engine + session factory per `Settings`; `UnitOfWork` is the only place
  that commits. Services add and flush; the request (or CLI command) commits once at the end
  (`unit_of_work()` is the `with` form; a web request drives the steps itself, see api/deps.py).
  The connection pool is sized by `core.admission.connections_needed`: every request the
  server admits at once gets a connection without waiting, and a wait that does happen is
  bounded (`database_pool_timeout_s`, then 503).
- `run_migrations(url)`: Alembic configured in code, so it works from any working directory and
  from an installed package; `opencpm migrate`, `opencpm serve` and the tests all call it.

Models live in `opencpm.domain.<feature>.models`; `opencpm.domain.models` imports every one of
them (an explicit list), so that `Base.metadata` is complete for Alembic and the tests. This
module imports nothing above `core`.
"""

from __future__ import annotations

import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from sqlalchemy import DateTime, Engine, MetaData, create_engine, event
from sqlalchemy.engine import URL, make_url
from sqlalchemy.exc import DisconnectionError
from sqlalchemy.orm import DeclarativeBase, Session, sessionmaker
from sqlalchemy.types import TypeDecorator

from .config import Settings

NAMING_CONVENTION: dict[str, str] = {
    "ix": "ix_%(column_0_label)s",
    "uq": "uq_%(table_name)s_%(column_0_name)s",
    "ck": "ck_%(table_name)s_%(constraint_name)s",
    "fk": "fk_%(table_name)s_%(column_0_name)s_%(referred_table_name)s",
    "pk": "pk_%(table_name)s",
}


def utcnow() -> datetime:
    """Now, timezone-aware UTC. Use this, never `datetime.now()` / `utcnow()`."""
    return datetime.now(UTC)


class UtcDateTime(TypeDecorator[datetime]):
    """A timestamp that is stored in UTC and always comes back timezone-aware.

    PostgreSQL stores `timestamptz`; SQLite stores text without an offset, so naive values read
    back are UTC by construction (we only ever write UTC).
    """

    impl = DateTime(timezone=True)
    cache_ok = True

    def process_bind_param(self, value: datetime | None, dialect: Any) -> datetime | None:
        if value is None:
            return None
        if value.tzinfo is None:
            raise ValueError("naive datetime given to a UtcDateTime column; use utcnow()")
        return value.astimezone(UTC)

    def process_result_value(self, value: datetime | None, dialect: Any) -> datetime | None:
        if value is None:
            return None
        if value.tzinfo is None:
            return value.replace(tzinfo=UTC)
        return value.astimezone(UTC)


class Base(DeclarativeBase):
    """Declarative base of every table; typed `Mapped[...]` columns only."""

    metadata = MetaData(naming_convention=NAMING_CONVENTION)
    type_annotation_map = {datetime: UtcDateTime()}


# --- engines --------------------------------------------------------------------------------


def _is_sqlite(url: URL) -> bool:
    return url.get_backend_name() == "sqlite"


@dataclass(frozen=True)
class PoolLimits:
    """How many connections an engine keeps, and how long a checkout may wait for one."""

    size: int = 5
    overflow: int = 10
    timeout_s: float = 30.0


def create_db_engine(
    url: str,
    *,
    echo: bool = False,
    foreign_keys: bool = True,
    pool: PoolLimits | None = None,
    busy_timeout_s: float = 5.0,
) -> Engine:
    """An engine for `url`. SQLite gets foreign keys on, a busy timeout and WAL journaling
    (readers never wait for the writer; writers wait for each other at most
    `busy_timeout_s`), and its file's folder is created; PostgreSQL pings a connection that
    sat idle before reusing it (`_ping_when_idle`), so a restarted server is survived.
    `foreign_keys=False` is for migrations (batch table rebuilds on SQLite)."""
    parsed = make_url(url)
    pool = pool or PoolLimits()
    pooling = {
        "pool_size": pool.size,
        "max_overflow": pool.overflow,
        "pool_timeout": pool.timeout_s,
    }
    if _is_sqlite(parsed):
        database = parsed.database or ""
        in_memory = not database or database == ":memory:"
        if not in_memory and not database.startswith("file:"):
            Path(database).expanduser().parent.mkdir(parents=True, exist_ok=True)
        engine = create_engine(
            parsed,
            echo=echo,
            connect_args={"check_same_thread": False, "timeout": busy_timeout_s},
            **({} if in_memory else pooling),  # an in-memory database is one connection
        )

        @event.listens_for(engine, "connect")
        def _sqlite_pragmas(dbapi_connection: Any, _record: Any) -> None:
            cursor = dbapi_connection.cursor()
            cursor.execute(f"PRAGMA foreign_keys={'ON' if foreign_keys else 'OFF'}")
            if database and database != ":memory:":
                cursor.execute("PRAGMA journal_mode=WAL")
            cursor.execute("PRAGMA synchronous=NORMAL")
            cursor.close()

        return engine
    engine = create_engine(parsed, echo=echo, **pooling)
    _ping_when_idle(engine)
    return engine


PING_AFTER_IDLE_S = 1.0
"""A pooled PostgreSQL connection idle this long is pinged when it is taken again."""


def _ping_when_idle(engine: Engine) -> None:
    """Pre-ping, but only for connections that sat idle: a restarted server is survived as
    with `pool_pre_ping` (a dead connection is replaced before the request sees it), without
    a round trip on each of a request's checkouts while the server is busy (two a request:
    most of the pings' cost was paid under load, where connections are seconds old at most
    and a restart cannot have slipped in unseen)."""

    @event.listens_for(engine, "checkin")
    def _idle_from(_dbapi_connection: Any, record: Any) -> None:
        record.info["idle_since"] = time.monotonic()

    @event.listens_for(engine, "checkout")
    def _ping_if_idle(dbapi_connection: Any, record: Any, _proxy: Any) -> None:
        idle_since = record.info.get("idle_since")
        if idle_since is None or time.monotonic() - idle_since < PING_AFTER_IDLE_S:
            return
        try:
            alive = engine.dialect.do_ping(dbapi_connection)
        except engine.dialect.loaded_dbapi.Error as exc:
            raise DisconnectionError("the pooled connection is gone") from exc
        if not alive:
            raise DisconnectionError("the pooled connection is gone")


class UnitOfWork:
    """One request's (or command's) database work: a session, committed once at the end.

    The steps are methods rather than one `with` block because a web request takes them at
    different moments and in different threads (api/deps.py). No connection is taken until
    the first statement runs, and none is held between the steps:
    - `release()` ends a transaction early (after the login restarted the session's idle
      clock, before a long export is built): what was executed is committed, the
      connection goes back to the pool, and the objects loaded so far stay usable
      (`expire_on_commit=False`). Pending ORM changes are refused: only `commit()` writes
      the request's changes;
    - `commit()` flushes and commits everything, once; `rollback()` discards it;
    - `close()` ends the session (no database I/O once committed or rolled back).
    This class holds the application's only commit.
    """

    def __init__(self, session_factory: sessionmaker[Session]) -> None:
        self.session = session_factory()
        self.finished = False

    @property
    def in_transaction(self) -> bool:
        """True while a transaction is open (it may hold a pooled connection)."""
        return self.session.in_transaction()

    def release(self) -> None:
        session = self.session
        if session.new or session.dirty or session.deleted:
            raise RuntimeError("release() would write pending changes: only commit() does")
        session.commit()

    def commit(self) -> None:
        self.session.commit()
        self.finished = True

    def rollback(self) -> None:
        self.session.rollback()
        self.finished = True

    def close(self) -> None:
        self.session.close()


class Database:
    """The engine and session factory of one configured database."""

    def __init__(
        self,
        url: str,
        *,
        echo: bool = False,
        pool: PoolLimits | None = None,
        busy_timeout_s: float = 5.0,
    ) -> None:
        self.url = url
        self.engine = create_db_engine(url, echo=echo, pool=pool, busy_timeout_s=busy_timeout_s)
        self.session_factory = sessionmaker(self.engine, expire_on_commit=False)

    @classmethod
    def from_settings(cls, settings: Settings) -> Database:
        from .admission import connections_needed

        connections = connections_needed(settings)
        return cls(
            settings.effective_database_url,
            echo=settings.database_echo,
            pool=PoolLimits(
                size=connections,
                overflow=max(4, connections // 2),
                timeout_s=settings.database_pool_timeout_s,
            ),
            busy_timeout_s=settings.sqlite_busy_timeout_s,
        )

    @property
    def dialect(self) -> str:
        return self.engine.dialect.name

    def begin(self) -> UnitOfWork:
        """A new unit of work (no connection taken yet); the caller drives its steps."""
        return UnitOfWork(self.session_factory)

    @contextmanager
    def unit_of_work(self) -> Iterator[Session]:
        """A session that commits when the block ends normally and rolls back on any error:
        one CLI command, background write or WebSocket check is one unit of work."""
        with self.work() as work:
            yield work.session

    @contextmanager
    def work(self) -> Iterator[UnitOfWork]:
        """`unit_of_work` as the UnitOfWork itself, for a caller that also uses its steps
        (`release()`)."""
        work = self.begin()
        try:
            yield work
            work.commit()
        except BaseException:
            work.rollback()
            raise
        finally:
            work.close()

    def dispose(self) -> None:
        self.engine.dispose()


# --- migrations -----------------------------------------------------------------------------


def migrations_dir(settings: Settings | None = None) -> Path:
    """The Alembic script directory: the setting if given, else the repository's migrations/.

    The package lives in `<repo>/backend/opencpm`, so the scripts are two folders up.
    """
    if settings is not None and settings.migrations_dir is not None:
        return settings.migrations_dir
    import os

    override = os.environ.get("OPENCPM_MIGRATIONS_DIR")
    if override:
        return Path(override)
    return Path(__file__).resolve().parents[3] / "migrations"


def alembic_config(url: str, *, script_location: Path | None = None) -> Any:
    """An Alembic `Config` built in code: no alembic.ini or working directory required."""
    from alembic.config import Config

    location = script_location or migrations_dir()
    if not (location / "env.py").is_file():
        raise FileNotFoundError(f"Alembic migrations not found in {location}")
    config = Config()
    config.set_main_option("script_location", str(location))
    # `%` is ConfigParser's interpolation character; URL-encoded passwords contain it.
    config.set_main_option("sqlalchemy.url", url.replace("%", "%%"))
    config.attributes["opencpm_url"] = url
    return config


def run_migrations(
    url: str, revision: str = "head", *, script_location: Path | None = None
) -> None:
    """Upgrade the database at `url` to `revision` (default: the newest)."""
    from alembic import command

    command.upgrade(alembic_config(url, script_location=script_location), revision)


def downgrade_migrations(
    url: str, revision: str = "base", *, script_location: Path | None = None
) -> None:
    """Downgrade the database at `url` to `revision` (default: empty)."""
    from alembic import command

    command.downgrade(alembic_config(url, script_location=script_location), revision)


def current_revision(url: str) -> str | None:
    """The revision the database is at, or None when it has never been migrated."""
    from alembic.runtime.migration import MigrationContext

    engine = create_db_engine(url)
    try:
        with engine.connect() as connection:
            return MigrationContext.configure(connection).get_current_revision()
    finally:
        engine.dispose()
