"""The rows of the session report: one per session, read page by page in constant memory.

Columns (`columns(deidentified)`; units in the names):
- `session_id`, `kind` (therapy / dry_run);
- `patient_id`, `patient` (the name; for an anonymised patient the anonymisation's
  pseudonym), or in a de-identified report one `patient_pseudonym` instead of both;
- `therapist_id`, `therapist` (who ran it: full name, else login name);
- `machine_id`, `machine`; `routine_id`, `routine` (the name of what ran), `routine_version`;
  `prescription_id`, `side`;
- `prescribed_cycles`: the cycles of every movement of the routine that ran;
  `completed_cycles`: all of them for a completed session; otherwise the cycles finished
  before the one the machine was in when the session ended (from the recorded progress),
  blank when the progress does not say (e.g. ended during a rest between movements);
- `created_at`, `started_at` (first byte streamed), `ended_at` (ISO 8601, UTC),
  `duration_s` (started -> ended, holds included), `planned_duration_s` (the planner's);
- `end_state`, `end_reason`, `pain_before`, `pain_after` (0-10);
- `holds`, `comfort_requests`: how many times the machine was held and the patient asked
  to stop (timeline events);
- `max_<movement>_deg` for every movement of either machine: the largest angle reached in
  that direction, from the extremes of the recorded trace (blank: not a movement of this
  machine, or no trace).

How it stays cheap for any size: keyset pagination on the session id (`PAGE_ROWS` sessions a
query, each page in its own short read transaction, so no transaction stays open while a slow
client reads), bounded by the highest id when the export began (sessions started meanwhile
are left for the next export). One query per page gives every cell: the joins for the names,
the counts of holds and comfort requests as subqueries on the timeline's (session, seq) index,
and the session's stored angle extremes (`TherapySession.x_deg_min`..., kept by the recorder).
The stored G-code and the trace are never read; the routine, progress and proof are read as
their JSON text and decoded in Python once per distinct text (`_routine_facts`,
`_directions`: the sessions of one program share them), which costs PostgreSQL far less than
extracting fields from a `json` document per row (it parses the whole document each time). On
PostgreSQL a page carries only a hash of the routine's and the proof's text, and each distinct
text is read once per export (`_texts`).
Only for a session recorded before the extremes were kept is its trace decoded, one chunk at
a time (`_trace_extremes`).
"""

from __future__ import annotations

import json
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass
from datetime import datetime
from functools import lru_cache
from typing import Any, Literal, NamedTuple

from sqlalchemy import String, Text, bindparam, cast, func, select, type_coerce
from sqlalchemy.orm import Session

from opencpm.core.db import Database
from opencpm.domain.machines.models import Machine
from opencpm.domain.patients.models import Patient
from opencpm.domain.privacy.models import PatientAnonymisation
from opencpm.domain.routines.models import RoutineVersion
from opencpm.domain.sessions.models import (
    EventKind,
    SessionEvent,
    SessionStatus,
    SessionTraceChunk,
    TherapySession,
)
from opencpm.domain.sessions.trace import decode_samples
from opencpm.domain.users.models import User
from opencpm.motion.geometry import Movement, Side

from .filters import Scope, pseudonym

PAGE_ROWS = 500
ROUTINE, PROOF = 11, 26  # positions of the routine's and the proof's text (or key) in a row
MOVEMENTS = tuple(Movement)
MOVEMENT_SLOTS = {movement: slot for slot, movement in enumerate(MOVEMENTS)}

CellKind = Literal["int", "float", "text", "datetime"]
Cell = int | float | str | datetime | None


@dataclass(frozen=True)
class Column:
    name: str
    kind: CellKind


def _movement_column(movement: Movement) -> str:
    return f"max_{movement.value}_deg"


def columns(deidentified: bool) -> list[Column]:
    """The report's columns, in order (see the module docstring)."""
    who = (
        [Column("patient_pseudonym", "text")]
        if deidentified
        else [Column("patient_id", "int"), Column("patient", "text")]
    )
    return [
        Column("session_id", "int"),
        Column("kind", "text"),
        *who,
        Column("therapist_id", "int"),
        Column("therapist", "text"),
        Column("machine_id", "int"),
        Column("machine", "text"),
        Column("routine_id", "int"),
        Column("routine", "text"),
        Column("routine_version", "int"),
        Column("prescription_id", "int"),
        Column("side", "text"),
        Column("prescribed_cycles", "int"),
        Column("completed_cycles", "int"),
        Column("created_at", "datetime"),
        Column("started_at", "datetime"),
        Column("ended_at", "datetime"),
        Column("duration_s", "float"),
        Column("planned_duration_s", "float"),
        Column("end_state", "text"),
        Column("end_reason", "text"),
        Column("pain_before", "int"),
        Column("pain_after", "int"),
        Column("holds", "int"),
        Column("comfort_requests", "int"),
        *(Column(_movement_column(m), "float") for m in Movement),
    ]


# --- the pieces of a row ----------------------------------------------------------------------


def _cycles(movements: Any) -> list[int]:
    if not isinstance(movements, list):
        return []
    return [int(m.get("cycles", 1)) if isinstance(m, dict) else 1 for m in movements]


def completed_cycles(
    status: SessionStatus, cycles: Sequence[int], progress: Mapping[str, Any] | None
) -> int | None:
    """Cycles finished by the end of the session (see the module docstring)."""
    if status == SessionStatus.COMPLETED:
        return sum(cycles)
    if not isinstance(progress, Mapping):
        return None
    index, cycle = progress.get("movement_index"), progress.get("cycle")
    if not isinstance(index, int) or not isinstance(cycle, int) or not 0 <= index < len(cycles):
        return None
    return sum(cycles[:index]) + max(0, cycle - 1)


class Extremes(NamedTuple):
    """The extremes of a trace's signed axis angles, in degrees (a named tuple: one is made
    per row, and a frozen dataclass costs several times as much to make)."""

    x_min: float
    x_max: float
    y_min: float
    y_max: float


@lru_cache(maxsize=256)
def _directions(proof_text: str | None, side: Side) -> tuple[Movement, ...] | None:
    """(X positive, X negative, Y positive, Y negative) movements of the axis mapping of the
    profile in a proof (JSON text) for a limb side: a left limb mirrors X (as
    `motion.kinematics.joint_angles`)."""
    proof: Any = None if proof_text is None else json.loads(proof_text)
    try:
        axes = proof["profile"]["axes"]
        x_positive = Movement(axes["x"]["positive"])
        x_negative = Movement(axes["x"]["negative"])
        y_positive = Movement(axes["y"]["positive"])
        y_negative = Movement(axes["y"]["negative"])
    except (KeyError, TypeError, ValueError):
        return None
    if side == Side.LEFT:
        x_positive, x_negative = x_negative, x_positive
    return (x_positive, x_negative, y_positive, y_negative)


@lru_cache(maxsize=256)
def _angle_slots(proof_text: str | None, side: str) -> tuple[int, int, int, int] | None:
    """`_directions` as positions in `MOVEMENTS` (a row's angle cells are filled by position:
    hashing enum members per row costs more than the rest of the row)."""
    directions = _directions(proof_text, Side(side))
    if directions is None:
        return None
    xp, xn, yp, yn = (MOVEMENT_SLOTS[m] for m in directions)
    return (xp, xn, yp, yn)


def _trace_extremes(db: Session, session_id: int) -> Extremes | None:
    """The extremes of one session's trace, decoding its chunks one at a time."""
    found: Extremes | None = None
    chunks = db.execute(
        select(SessionTraceChunk.data, SessionTraceChunk.samples)
        .where(SessionTraceChunk.session_id == session_id)
        .order_by(SessionTraceChunk.seq)
        .execution_options(yield_per=20)
    )
    for data, count in chunks:
        samples = decode_samples(data, count)
        if not samples:
            continue
        xs = [s.x_deg for s in samples]
        ys = [s.y_deg for s in samples]
        chunk = Extremes(min(xs), max(xs), min(ys), max(ys))
        found = (
            chunk
            if found is None
            else Extremes(
                min(found.x_min, chunk.x_min),
                max(found.x_max, chunk.x_max),
                min(found.y_min, chunk.y_min),
                max(found.y_max, chunk.y_max),
            )
        )
    chunks.close()
    return found


def _seconds(start: datetime | None, end: datetime | None) -> float | None:
    if start is None or end is None:
        return None
    return round((end - start).total_seconds(), 1)


# --- pages ------------------------------------------------------------------------------------


@dataclass(frozen=True)
class RoutineFacts:
    """What a row shows of the routine that ran."""

    name: str
    cycles: tuple[int, ...]  # per movement
    prescribed: int | None  # all of them; None for a routine without movements


@lru_cache(maxsize=256)
def _routine_facts(text: str | None) -> RoutineFacts:
    routine = None if text is None else json.loads(text)
    if not isinstance(routine, dict):
        return RoutineFacts("", (), None)
    cycles = tuple(_cycles(routine.get("movements")))
    return RoutineFacts(str(routine.get("name") or ""), cycles, sum(cycles) if cycles else None)


def _event_count(kind: EventKind) -> Any:
    return (
        select(func.count())
        .where(SessionEvent.session_id == TherapySession.id, SessionEvent.kind == kind)
        .correlate(TherapySession)
        .scalar_subquery()
    )


def _text_key(column: Any, keyed: bool) -> Any:
    """A JSON column as its text, or (`keyed`, on PostgreSQL) as a 64-bit hash of its text (a
    bigint instead of the document, whose text is then read once: `_texts`). PostgreSQL's
    `hashtextextended` (the hash of its hash indexes and partitions) costs it far less than
    md5, which measured slower than sending the text; a collision among the few hundred
    distinct texts of an export has odds of about 1e-14."""
    text = cast(column, Text)
    return func.hashtextextended(text, 0) if keyed else text


def _page_query(scope: Scope, last: int, keyed: bool) -> Any:
    """The query of the page after the session id bound as `after` (built once per export:
    building and compiling it per page would cost more than reading the page)."""
    s = TherapySession
    return (
        select(
            s.id,
            # The enum columns as their stored text: the row shows the text anyway.
            type_coerce(s.kind, String).label("kind"),
            s.patient_id,
            # An anonymised patient is named by the pseudonym of the anonymisation.
            func.coalesce(PatientAnonymisation.pseudonym, Patient.name).label("patient"),
            s.therapist_id,
            User.full_name,
            User.username,
            s.machine_id,
            Machine.name.label("machine"),
            RoutineVersion.routine_id,
            RoutineVersion.version.label("routine_version"),
            _text_key(s.routine, keyed).label("routine"),
            s.prescription_id,
            type_coerce(s.side, String).label("side"),
            cast(s.progress, Text).label("progress"),
            s.created_at,
            s.started_at,
            s.ended_at,
            s.planned_duration_s,
            type_coerce(s.status, String).label("status"),
            s.end_reason,
            s.pain_before,
            s.pain_after,
            _event_count(EventKind.HOLD).label("holds"),
            _event_count(EventKind.COMFORT_REQUEST).label("comfort_requests"),
            s.sample_count,
            _text_key(s.proof, keyed).label("proof"),
            s.x_deg_min,
            s.x_deg_max,
            s.y_deg_min,
            s.y_deg_max,
        )
        .join(Patient, Patient.id == s.patient_id)
        .outerjoin(PatientAnonymisation, PatientAnonymisation.patient_id == s.patient_id)
        .join(User, User.id == s.therapist_id)
        .join(Machine, Machine.id == s.machine_id)
        .outerjoin(RoutineVersion, RoutineVersion.id == s.routine_version_id)
        .where(*scope.conditions, s.id > bindparam("after"), s.id <= last)
        .order_by(s.id)
        .limit(PAGE_ROWS)
    )


def _texts(db: Session, rows: Sequence[Any], known: dict[int, str]) -> None:
    """Adds to `known` (key -> text) the routine and proof texts of a page's rows whose keys
    it lacks, in one query by the id of one session per new key."""
    wanted: dict[int, None] = {}
    for r in rows:
        for key in (r[ROUTINE], r[PROOF]):
            if key is not None and key not in known:
                known[key] = ""  # claimed: one session per key is enough (sessions are never
                # deleted, so it is there for the next statement)
                wanted[r[0]] = None
    if not wanted:
        return
    s = TherapySession
    found = db.connection().execute(
        select(
            _text_key(s.routine, True),
            cast(s.routine, Text),
            _text_key(s.proof, True),
            cast(s.proof, Text),
        ).where(s.id.in_(list(wanted)))
    )
    for routine_key, routine, proof_key, proof in found:
        known[routine_key] = routine
        known[proof_key] = proof


def _row(
    r: Any, extremes: Extremes | None, who: list[Cell], known: dict[int, str] | None
) -> list[Cell]:
    # Unpacked by position (in `_page_query`'s order): much cheaper than a lookup by name.
    (sid, kind, _patient_id, _patient, therapist_id, full_name, username, machine_id, machine,
     routine_id, routine_version, routine_text, prescription_id, side, progress, created_at,
     started_at, ended_at, planned_duration_s, status, end_reason, pain_before, pain_after,
     holds, comfort_requests, _samples, proof, *_extremes) = r  # fmt: skip
    if known is not None:  # keys of the texts (see `SessionRows.pages`)
        routine_text = None if routine_text is None else known[routine_text]
        proof = None if proof is None else known[proof]
    routine = _routine_facts(routine_text)
    angles: list[Cell] = [None] * len(MOVEMENTS)
    slots = _angle_slots(proof, side) if extremes is not None else None
    if extremes is not None and slots is not None:
        x_positive, x_negative, y_positive, y_negative = slots
        angles[x_positive] = round(max(0.0, extremes.x_max), 2)
        angles[x_negative] = round(max(0.0, -extremes.x_min), 2)
        angles[y_positive] = round(max(0.0, extremes.y_max), 2)
        angles[y_negative] = round(max(0.0, -extremes.y_min), 2)
    # The progress is only needed (and only decoded) for a session that did not complete.
    completed = status == SessionStatus.COMPLETED
    progress = None if completed else json.loads(progress or "null")
    return [
        sid,
        kind,
        *who,
        therapist_id,
        full_name or username,
        machine_id,
        machine,
        routine_id,
        routine.name,
        routine_version,
        prescription_id,
        side,
        routine.prescribed,
        sum(routine.cycles) if completed else completed_cycles(status, routine.cycles, progress),
        created_at,
        started_at,
        ended_at,
        _seconds(started_at, ended_at),
        round(planned_duration_s, 1),
        status,
        end_reason,
        pain_before,
        pain_after,
        holds,
        comfort_requests,
        *angles,
    ]


def keyed_texts(database: Database) -> bool:
    """Whether the pages carry hash keys of the routine and proof texts rather than the texts
    (PostgreSQL; SQLite hands over a text it holds about as cheaply as a key)."""
    return database.engine.dialect.name == "postgresql"


@dataclass
class SessionRows:
    """An iterator of the report's rows (lists of cells in `columns()` order), reading the
    database one page at a time in its own short transactions. `count` is how many rows have
    been produced so far."""

    database: Database
    scope: Scope
    pseudonym_key: bytes
    count: int = 0

    def __iter__(self) -> Iterator[list[Cell]]:
        for page in self.pages():
            yield from page

    def pages(self) -> Iterator[list[list[Cell]]]:
        """The rows, a page (at most PAGE_ROWS rows) at a time."""
        with self.database.unit_of_work() as db:
            last = db.scalar(select(func.max(TherapySession.id))) or 0
        after = 0
        deidentified = self.scope.filters.deidentified
        # On PostgreSQL the page carries hash keys of the routine and proof texts, and each
        # distinct text is read once per export (the sessions of one program share them):
        # for the year's 50,000 rows about 0.3 s less wall and 0.2 s less CPU of 3.6 and 2.7.
        keyed = keyed_texts(self.database)
        known: dict[int, str] = {}
        query = _page_query(self.scope, last, keyed)
        while True:
            with self.database.unit_of_work() as db:
                # Core rows straight from the connection: the ORM's row handling would cost
                # more than building the rows does.
                rows = db.connection().execute(query, {"after": after}).all()
                if not rows:
                    return
                if keyed:
                    _texts(db, rows, known)
                page = []
                for r in rows:
                    stored = r[-4:]
                    extremes = (
                        Extremes._make(stored)
                        if None not in stored
                        else _trace_extremes(db, r[0]) if r.sample_count  # kept since 0009
                        else None
                    )  # fmt: skip
                    who: list[Cell] = (
                        [pseudonym(self.pseudonym_key, r[2])] if deidentified else [r[2], r[3]]
                    )
                    page.append(_row(r, extremes, who, known if keyed else None))
            self.count += len(page)
            after = rows[-1].id
            yield page
            if len(rows) < PAGE_ROWS:
                return


def count_rows(db: Session, scope: Scope) -> int:
    """How many sessions the report covers (for formats that must know before they start)."""
    return int(
        db.scalar(
            select(func.count())
            .select_from(TherapySession)
            .join(Patient, Patient.id == TherapySession.patient_id)
            .where(*scope.conditions)
        )
        or 0
    )
