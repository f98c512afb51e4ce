"""Session reports over REST (what the rows hold: `domain.reports.session_rows`; the filters
and who may ask: `domain.reports.filters`).

    GET /api/reports/sessions.csv    the session report, streamed as CSV (UTF-8, header row)
    GET /api/reports/sessions.xlsx   the same rows as an XLSX workbook
    GET /api/reports/clinic-summary.pdf?from=&to=
                                     the period's totals per therapist and machine,
                                     completion, adherence per week, a chart

Query parameters of the session report: `from`, `to` (ISO dates, inclusive), `therapist_id`,
`patient_id`, `machine_id`, `routine_id`, `status` (repeatable: end states),
`include_dry_runs`, `deidentified`. Admins may export every session; therapists their own
patients' sessions (403 for another therapist or a patient who is not theirs); patient logins
get 403. The clinic summary follows the same rule (a therapist's covers their own patients).

Each export leaves one audit row (`export`, target type `session_report`) with the format,
the filters and the number of rows. The CSV is streamed, so that row is written when the
stream ends; a stream that broke off (the client went away, an error) is recorded with
`complete: false` and the rows sent until then.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from datetime import UTC, datetime
from typing import IO, Annotated, Any

import anyio
from fastapi import Depends, Query
from starlette.concurrency import run_in_threadpool
from starlette.responses import Response, StreamingResponse
from starlette.types import Send

from opencpm.core.errors import ValidationFailed
from opencpm.core.validation import MAX_DB_INT, IsoDate
from opencpm.domain.reports import clinic_summary, csv_export, xlsx_export
from opencpm.domain.reports.filters import (
    SessionFilters,
    pseudonym_key,
    record_export,
    resolve_scope,
)
from opencpm.domain.reports.session_rows import SessionRows, columns, count_rows
from opencpm.domain.sessions.models import SessionStatus

from .contract import errors
from .deps import DatabaseDep, RequestActor, SessionDep, SettingsDep, StaffUser, UnitOfWorkDep
from .routing import APIRouter

router = APIRouter(prefix="/api/reports", tags=["reports"], responses=errors(404))

SESSION_REPORT = "sessions"
CHUNK_BYTES = 64 * 1024

Id = Annotated[int | None, Query(ge=1, le=MAX_DB_INT)]


async def session_filters(
    date_from: Annotated[
        IsoDate | None, Query(alias="from", description="first day (ISO date, inclusive)")
    ] = None,
    date_to: Annotated[
        IsoDate | None, Query(alias="to", description="last day (ISO date, inclusive)")
    ] = None,
    therapist_id: Annotated[Id, Query(description="who ran the session")] = None,
    patient_id: Id = None,
    machine_id: Id = None,
    routine_id: Annotated[Id, Query(description="any version of this routine")] = None,
    status: Annotated[
        list[SessionStatus] | None, Query(description="end states (repeat for several)")
    ] = None,
    include_dry_runs: bool = False,
    deidentified: Annotated[
        bool, Query(description="patients under a stable pseudonym, never by name or id")
    ] = False,
) -> SessionFilters:
    return SessionFilters(
        date_from=date_from,
        date_to=date_to,
        therapist_id=therapist_id,
        patient_id=patient_id,
        machine_id=machine_id,
        routine_id=routine_id,
        statuses=tuple(dict.fromkeys(status or ())),
        include_dry_runs=include_dry_runs,
        deidentified=deidentified,
    )


Filters = Annotated[SessionFilters, Depends(session_filters)]


def _attachment(stem: str, extension: str) -> dict[str, str]:
    day = datetime.now(UTC).strftime("%Y%m%d")
    return {"Content-Disposition": f'attachment; filename="{stem}-{day}.{extension}"'}


def _file_content(media_type: str, description: str) -> dict[int | str, dict[str, Any]]:
    return {
        200: {
            "description": description,
            "content": {media_type: {"schema": {"type": "string", "format": "binary"}}},
        }
    }


class AuditedStream(StreamingResponse):
    """A response streamed from a blocking iterator of byte chunks (each `next` in a worker
    thread), that calls `finish(complete, error)` (in a worker thread too, shielded from
    cancellation) once the stream is over: complete, broken by an error, or abandoned by the
    client."""

    def __init__(
        self,
        chunks: Iterator[bytes],
        finish: Callable[[bool, str | None], None],
        *,
        media_type: str,
        headers: dict[str, str],
    ) -> None:
        super().__init__(iter(()), media_type=media_type, headers=headers)
        self.chunks = chunks
        self.finish = finish

    async def stream_response(self, send: Send) -> None:
        complete, error = False, None
        try:
            await send(
                {"type": "http.response.start", "status": self.status_code,
                 "headers": self.raw_headers}
            )  # fmt: skip
            while (chunk := await run_in_threadpool(next, self.chunks, None)) is not None:
                await send({"type": "http.response.body", "body": chunk, "more_body": True})
            await send({"type": "http.response.body", "body": b"", "more_body": False})
            complete = True
        except Exception as exc:
            error = type(exc).__name__
            raise
        finally:
            with anyio.CancelScope(shield=True):
                await run_in_threadpool(self._finish, complete, error)

    def _finish(self, complete: bool, error: str | None) -> None:
        close = getattr(self.chunks, "close", None)
        if close is not None:
            close()
        self.finish(complete, error)


@router.get(
    "/sessions.csv",
    response_class=StreamingResponse,
    responses=_file_content(csv_export.MEDIA_TYPE, "The session report as CSV (streamed)"),
)
def sessions_csv(
    user: StaffUser,
    actor: RequestActor,
    db: SessionDep,
    database: DatabaseDep,
    settings: SettingsDep,
    filters: Filters,
) -> StreamingResponse:
    """One row per session (see the columns in the project's docs), streamed."""
    scope = resolve_scope(db, user, filters)
    rows = SessionRows(database, scope, pseudonym_key(settings.secret_key.get_secret_value()))

    def finish(complete: bool, error: str | None) -> None:
        with database.unit_of_work() as audit_db:
            record_export(
                audit_db, actor, report=SESSION_REPORT, export_format="csv", filters=filters,
                rows=rows.count, complete=complete, error=error,
            )  # fmt: skip

    return AuditedStream(
        csv_export.csv_chunks(columns(filters.deidentified), rows.pages()),
        finish,
        media_type=csv_export.MEDIA_TYPE,
        headers=_attachment("sessions", "csv"),
    )


def _file_chunks(file: IO[bytes]) -> Iterator[bytes]:
    try:
        while chunk := file.read(CHUNK_BYTES):
            yield chunk
    finally:
        file.close()


@router.get(
    "/sessions.xlsx",
    response_class=StreamingResponse,
    responses=_file_content(xlsx_export.MEDIA_TYPE, "The session report as an XLSX workbook"),
)
def sessions_xlsx(
    user: StaffUser,
    actor: RequestActor,
    db: SessionDep,
    work: UnitOfWorkDep,
    database: DatabaseDep,
    settings: SettingsDep,
    filters: Filters,
) -> StreamingResponse:
    """The rows of the CSV in one sheet (at most 1,048,575 sessions: a sheet's limit)."""
    scope = resolve_scope(db, user, filters)
    total = count_rows(db, scope)
    if total > xlsx_export.MAX_ROWS:
        raise ValidationFailed.field(
            "to", f"{total} sessions are more than a sheet holds: narrow the period or use CSV"
        )
    work.release()  # no transaction stays open while the workbook is built
    rows = SessionRows(database, scope, pseudonym_key(settings.secret_key.get_secret_value()))
    workbook = xlsx_export.write_workbook(columns(filters.deidentified), rows.pages())
    record_export(db, actor, report=SESSION_REPORT, export_format="xlsx", filters=filters,
                  rows=rows.count)  # fmt: skip
    return StreamingResponse(
        _file_chunks(workbook),
        media_type=xlsx_export.MEDIA_TYPE,
        headers=_attachment("sessions", "xlsx"),
    )


@router.get(
    "/clinic-summary.pdf",
    response_class=Response,
    responses=_file_content(clinic_summary.MEDIA_TYPE, "The clinic summary as PDF"),
)
def clinic_summary_pdf(
    user: StaffUser,
    actor: RequestActor,
    db: SessionDep,
    date_from: Annotated[
        IsoDate | None, Query(alias="from", description="first day (default: 12 weeks back)")
    ] = None,
    date_to: Annotated[
        IsoDate | None, Query(alias="to", description="last day (default: today)")
    ] = None,
) -> Response:
    """Totals per therapist and machine, completion, adherence week by week, with a chart
    (admins: the whole clinic; therapists: their own patients)."""
    pdf = clinic_summary.clinic_summary_pdf(db, user, since=date_from, until=date_to, actor=actor)
    return Response(
        pdf, media_type=clinic_summary.MEDIA_TYPE, headers=_attachment("clinic-summary", "pdf")
    )
