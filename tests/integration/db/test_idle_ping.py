"""PostgreSQL's pooled connections are pinged only after sitting idle (core/db.py
`_ping_when_idle`): a connection the server dropped while it was idle is replaced before a
request sees it, and a connection given back a moment ago is reused without a round trip."""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

import pytest
from sqlalchemy import text

from opencpm.core import db as core_db
from opencpm.core.config import Settings
from opencpm.core.db import Database


@pytest.fixture
def database(settings: Settings) -> Iterator[Database]:
    database = Database.from_settings(settings)
    yield database
    database.dispose()


@pytest.fixture
def pings(database: Database, monkeypatch: pytest.MonkeyPatch) -> list[Any]:
    seen: list[Any] = []
    ping = database.engine.dialect.do_ping

    def counted(dbapi_connection: Any) -> bool:
        seen.append(dbapi_connection)
        return ping(dbapi_connection)

    monkeypatch.setattr(database.engine.dialect, "do_ping", counted)
    return seen


def test_a_connection_given_back_a_moment_ago_is_not_pinged(
    database: Database, pings: list[Any]
) -> None:
    for _ in range(3):
        with database.engine.connect() as connection:
            assert connection.execute(text("SELECT 1")).scalar_one() == 1
    assert pings == []


def test_an_idle_connection_the_server_dropped_is_replaced(
    backend: str, database: Database, pings: list[Any], monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(core_db, "PING_AFTER_IDLE_S", 0.0)  # every checkout counts as idle
    if backend == "sqlite":
        with database.engine.connect() as connection:
            assert connection.execute(text("SELECT 1")).scalar_one() == 1
        assert pings == []  # a file does not go away between two requests
        return
    pid = text("SELECT pg_backend_pid()")
    with database.engine.connect() as other:
        with database.engine.connect() as victim:  # a second pooled connection
            dropped = victim.execute(pid).scalar_one()
        # given back, idle in the pool: the server ends it
        assert other.execute(text("SELECT pg_terminate_backend(:p)"), {"p": dropped}).scalar()
    assert pings == []  # both were new connections when taken
    with database.engine.connect() as one, database.engine.connect() as two:
        # both pooled connections are taken again, each pinged: the dropped one is replaced
        # before it is used, so no statement fails
        pids = {one.execute(pid).scalar_one(), two.execute(pid).scalar_one()}
    assert dropped not in pids and len(pids) == 2
    assert len(pings) >= 2
