"""A clinic year's reports: how long the exports take.

    .venv/bin/python benchmarks/bench_reports.py [--backend sqlite|postgresql|both]
        [--therapists 20] [--patients 1000] [--sessions 50000] [--repeat 3] [--keep | --reuse]
        [--no-write]

Seeds the clinic year of `bench_clinic.py` (its own seeding code: `--therapists` therapists,
`--patients` patients, `--sessions` half-hour therapy sessions with their timelines and 10 Hz
position traces, written with bulk COPY / executemany: 1.5-2.5 minutes per database on
the shared 2-core machine) on SQLite and PostgreSQL, then times, after one warm-up each:
- the year's session report as CSV (`GET /api/reports/sessions.csv?from=&to=`: every therapy
  session of the seeded year, the whole streamed body read by a logged-in admin through the
  app), median of `--repeat`;
- the year's clinic summary PDF (`GET /api/reports/clinic-summary.pdf`), median of `--repeat`;
- one patient's progress report PDF for the year (`domain.reports.progress_report
  .build_progress_report`, the busiest patient), median of `--repeat`;
- that patient's FHIR R4 bundle (`domain.reports.fhir.build_fhir_bundle`), median of
  `--repeat`.
Targets: CSV < 5 s on PostgreSQL, progress PDF < 2 s, FHIR bundle < 1 s. Figures go to
benchmarks/results/reports.json, with the moment and the machine's load average of each
backend's run (a run of one backend keeps the other's figures), and beside each median the
median CPU time of this process (the app runs in it). Not a test: it never fails on speed.

`--reuse` keeps the seeded database (one per set of parameters) and measures it again on the
next run instead of seeding anew; the periods are then those of the day it was seeded, and
the results say `"reused_database": true`.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import sys
import tempfile
import time
import warnings
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from datetime import UTC, date, datetime, timedelta
from pathlib import Path
from typing import Any

import bench_clinic
from sqlalchemy import Engine, create_engine, func, inspect, select, text
from sqlalchemy.engine import make_url
from sqlalchemy.orm import Session

with warnings.catch_warnings():
    warnings.simplefilter("ignore")
    from fastapi.testclient import TestClient

from opencpm.core.db import Database, create_db_engine, run_migrations
from opencpm.domain.reports.fhir import build_fhir_bundle
from opencpm.domain.reports.progress_report import build_progress_report
from opencpm.domain.sessions.models import SessionKind, TherapySession
from opencpm.main import create_app

RESULTS = bench_clinic.RESULTS.parent / "reports.json"
REUSED_SQLITE = Path(tempfile.gettempdir()) / "opencpm-bench-reports"
TARGETS_S = {"csv": 5.0, "progress_pdf": 2.0, "fhir": 1.0}


def _median(call: Callable[[], Any], repeat: int) -> tuple[dict[str, float], Any]:
    result = call()  # warm-up: caches, the first query plans, matplotlib's fonts
    samples, cpu = [], []
    for _ in range(repeat):
        start, start_cpu = time.perf_counter(), time.process_time()
        result = call()
        samples.append(time.perf_counter() - start)
        cpu.append(time.process_time() - start_cpu)
    figures = {
        "median_s": round(statistics.median(samples), 3),
        "min_s": round(min(samples), 3),
        "max_s": round(max(samples), 3),
        # This process's CPU time (the app runs in it; the database server's is not counted):
        # on a shared machine it says more than the wall-clock time does.
        "cpu_median_s": round(statistics.median(cpu), 3),
    }
    return figures, result


def measure(url: str, seeded: bench_clinic.Seeded, repeat: int, today: date) -> dict[str, Any]:
    app = create_app(bench_clinic._settings(url))
    since = today - timedelta(days=364)
    # The seeded year: its first courses start on the Monday before it.
    first = since - timedelta(days=since.weekday())
    period = {"from": first.isoformat(), "to": today.isoformat()}
    busiest = max(seeded.patient_sessions, key=lambda p: seeded.patient_sessions[p])
    results: dict[str, Any] = {}
    with TestClient(app) as client:
        admin = bench_clinic._login(app, client, "admin")

        def csv_export() -> bytes:
            response = admin.get("/api/reports/sessions.csv", params=period)
            response.raise_for_status()
            return response.content

        figures, body = _median(csv_export, repeat)
        results["csv"] = {
            **figures,
            "rows": body.count(b"\r\n") - 1,
            "bytes": len(body),
            "target_s": TARGETS_S["csv"],
        }
        print(f"  session report CSV of the year ({results['csv']['rows']} rows, "
              f"{len(body) / 1e6:.1f} MB): median {figures['median_s']} s "
              f"(target < {TARGETS_S['csv']:g} s on PostgreSQL)")  # fmt: skip

        def clinic_summary() -> bytes:
            response = admin.get("/api/reports/clinic-summary.pdf", params=period)
            response.raise_for_status()
            return response.content

        figures, pdf = _median(clinic_summary, repeat)
        results["clinic_summary_pdf"] = {**figures, "bytes": len(pdf)}
        print(f"  clinic summary PDF of the year ({len(pdf) / 1e3:.0f} kB): "
              f"median {figures['median_s']} s")  # fmt: skip

    database: Database = app.state.database
    try:

        def progress_pdf() -> bytes:
            with database.unit_of_work() as db:
                return build_progress_report(db, busiest, since, today)

        figures, pdf = _median(progress_pdf, repeat)
        results["progress_pdf"] = {
            **figures,
            "patient_id": busiest,
            "sessions_in_year": seeded.patient_sessions[busiest],
            "bytes": len(pdf),
            "target_s": TARGETS_S["progress_pdf"],
        }
        print(f"  a patient's progress report PDF for the year "
              f"({seeded.patient_sessions[busiest]} sessions, {len(pdf) / 1e3:.0f} kB): median "
              f"{figures['median_s']} s (target < {TARGETS_S['progress_pdf']:g} s)")  # fmt: skip

        def fhir_bundle() -> dict[str, Any]:
            db: Session
            with database.unit_of_work() as db:
                return build_fhir_bundle(db, busiest)

        figures, bundle = _median(fhir_bundle, repeat)
        entries = len(bundle.get("entry", []))
        results["fhir"] = {
            **figures,
            "patient_id": busiest,
            "entries": entries,
            "bytes": len(json.dumps(bundle)),
            "target_s": TARGETS_S["fhir"],
        }
        print(f"  that patient's FHIR bundle ({entries} resources): median "
              f"{figures['median_s']} s (target < {TARGETS_S['fhir']:g} s)")  # fmt: skip
    finally:
        database.dispose()
    return results


MARKER = "opencpm_bench_seed"  # the reused database's seeding: parameters, day, seconds


def _parameters(args: argparse.Namespace) -> dict[str, int]:
    return {"therapists": args.therapists, "patients": args.patients, "sessions": args.sessions}


def _reusable(engine: Engine, args: argparse.Namespace) -> tuple[date, float] | None:
    """The seeding day and seconds of a database seeded earlier with these parameters."""
    with engine.connect() as db:
        if not inspect(db).has_table(MARKER):
            return None
        row = db.execute(text(f"SELECT parameters, seeded_on, seed_s FROM {MARKER}")).first()
    if row is None or json.loads(row[0]) != _parameters(args):
        return None
    return date.fromisoformat(str(row[1])[:10]), float(row[2])


def _mark(engine: Engine, args: argparse.Namespace, today: date, seconds: float) -> None:
    with engine.begin() as db:
        db.execute(text(f"CREATE TABLE {MARKER} (parameters TEXT, seeded_on TEXT, seed_s FLOAT)"))
        db.execute(
            text(f"INSERT INTO {MARKER} VALUES (:parameters, :seeded_on, :seed_s)"),
            {"parameters": json.dumps(_parameters(args)), "seeded_on": today.isoformat(),
             "seed_s": seconds},
        )  # fmt: skip


def _seeded_earlier(
    engine: Engine, args: argparse.Namespace, seconds: float
) -> bench_clinic.Seeded:
    """What `bench_clinic.seed` returned, read back from the database."""
    s = TherapySession
    with engine.connect() as db:
        counts = db.execute(
            select(s.patient_id, func.count())
            .where(s.kind == SessionKind.THERAPY)
            .group_by(s.patient_id)
        ).all()
    patient_sessions = {int(patient): int(count) for patient, count in counts}
    return bench_clinic.Seeded(
        therapist_ids=list(range(2, args.therapists + 2)), patient_sessions=patient_sessions,
        sessions=sum(patient_sessions.values()), session_minutes=0.0, dry_runs=0,
        measurements=0, seconds=seconds, trace_bytes=0,
    )  # fmt: skip


@contextmanager
def _database(name: str, args: argparse.Namespace) -> Iterator[tuple[str, Engine]]:
    base = os.environ.get("OPENCPM_BENCH_DATABASE_URL") or os.environ.get(
        "OPENCPM_TEST_DATABASE_URL", "postgresql+psycopg://postgres@127.0.0.1:5432/test"
    )
    if not args.reuse:
        context = (
            bench_clinic.sqlite_database()
            if name == "sqlite"
            else bench_clinic.postgresql_database(base, args.keep)
        )
        with context as found:
            yield found
        return
    # One database per set of parameters, kept for the next run.
    label = f"{args.therapists}_{args.patients}_{args.sessions}"
    if name == "sqlite":
        REUSED_SQLITE.mkdir(parents=True, exist_ok=True)
        url = f"sqlite:///{REUSED_SQLITE / f'clinic_{label}.sqlite3'}"
    else:
        schema = f"opencpm_bench_reports_{label}"
        url = (
            make_url(base)
            .update_query_dict({"options": f"-csearch_path={schema}"})
            .render_as_string(hide_password=False)
        )
        admin = create_engine(base, isolation_level="AUTOCOMMIT")
        with admin.connect() as connection:
            connection.execute(text(f'CREATE SCHEMA IF NOT EXISTS "{schema}"'))
        admin.dispose()
    engine = create_db_engine(url)
    try:
        yield url, engine
    finally:
        engine.dispose()


def _drop_everything(engine: Engine) -> None:
    """Empty a half-seeded (or differently seeded) reused database before seeding it anew."""
    with engine.begin() as db:
        if engine.dialect.name == "postgresql":
            schema = db.scalar(text("SELECT current_schema()"))
            db.execute(text(f'DROP SCHEMA "{schema}" CASCADE'))
            db.execute(text(f'CREATE SCHEMA "{schema}"'))
            return
    engine.dispose()
    path = Path(str(engine.url.database))
    for leftover in (path, path.with_name(path.name + "-wal"), path.with_name(path.name + "-shm")):
        leftover.unlink(missing_ok=True)


def run_backend(name: str, args: argparse.Namespace, today: date) -> dict[str, Any]:
    print(f"{name}: {args.therapists} therapists, {args.patients} patients, "
          f"{args.sessions} sessions")  # fmt: skip
    with _database(name, args) as (url, engine):
        earlier = _reusable(engine, args) if args.reuse else None
        if earlier is not None:
            today, seconds = earlier
            seeded = _seeded_earlier(engine, args, seconds)
            print(f"  reusing the database seeded on {today} ({seeded.sessions} sessions)")
        else:
            if args.reuse:
                _drop_everything(engine)
                run_migrations(url)
            seeded = bench_clinic.seed(engine, args, today)
            print(f"  seeded in {seeded.seconds:.0f} s: {seeded.sessions} sessions")
            if args.reuse:
                _mark(engine, args, today, seeded.seconds)
        figures = measure(url, seeded, args.repeat, today)
        return {
            "measured_at": datetime.now(UTC).isoformat(timespec="seconds"),
            "load_average": [round(x, 1) for x in os.getloadavg()],
            "sessions": seeded.sessions,
            "seed_s": round(seeded.seconds, 1),
            "reused_database": earlier is not None,
            **figures,
        }


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--backend", choices=("sqlite", "postgresql", "both"), default="both")
    parser.add_argument("--therapists", type=int, default=20)
    parser.add_argument("--patients", type=int, default=1000)
    parser.add_argument("--sessions", type=int, default=50_000)
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--keep", action="store_true", help="keep the PostgreSQL schema")
    parser.add_argument(
        "--reuse", action="store_true",
        help="seed once into a kept database per set of parameters (SQLite: a file under "
        f"{REUSED_SQLITE}; PostgreSQL: schema opencpm_bench_reports_<parameters>) and measure "
        "that one on later runs",
    )  # fmt: skip
    parser.add_argument("--no-write", action="store_true", help="do not write results/")
    args = parser.parse_args()
    today = datetime.now(UTC).date()
    backends = ("sqlite", "postgresql") if args.backend == "both" else (args.backend,)
    results = {name: run_backend(name, args, today) for name in backends}
    if not args.no_write:
        RESULTS.parent.mkdir(parents=True, exist_ok=True)
        if len(backends) == 1 and RESULTS.exists():  # one backend: keep the other's figures
            results = {**json.loads(RESULTS.read_text()).get("results", {}), **results}
        document = {
            "benchmark": "clinic year reports",
            "parameters": {
                "therapists": args.therapists, "patients": args.patients,
                "sessions": args.sessions, "repeat": args.repeat,
            },
            "targets_s": TARGETS_S,
            "machine": {"python": sys.version.split()[0], "platform": platform.platform(),
                        "cpus": os.cpu_count()},
            "results": results,
        }  # fmt: skip
        RESULTS.write_text(json.dumps(document, indent=2) + "\n")
        print(f"wrote {RESULTS}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
