"""API shapes of patient records."""

from __future__ import annotations

from datetime import date, datetime
from typing import Annotated, Self

from pydantic import BaseModel, ConfigDict, StringConstraints, field_validator, model_validator

from opencpm.core.validation import FreeText, RecordId, SingleLine
from opencpm.motion.geometry import MachineKind, Side

from .models import DIAGNOSIS_MAX, NAME_MAX, NOTES_MAX, Sex

PatientName = Annotated[
    str, StringConstraints(strip_whitespace=True, min_length=1, max_length=NAME_MAX), SingleLine
]
Diagnosis = Annotated[str, StringConstraints(max_length=DIAGNOSIS_MAX), FreeText]
Notes = Annotated[str, StringConstraints(max_length=NOTES_MAX), FreeText]


def _plausible_birth_date(value: date | None) -> date | None:
    if value is not None and not (date(1900, 1, 1) <= value <= date.today()):
        raise ValueError("must be between 1900-01-01 and today")
    return value


class PatientCreate(BaseModel):
    model_config = ConfigDict(extra="forbid")

    name: PatientName
    date_of_birth: date | None = None
    sex: Sex = Sex.UNKNOWN
    treated_side: Side
    joint: MachineKind
    diagnosis: Diagnosis = ""
    notes: Notes = ""
    # A therapist's new patient is theirs; an admin may assign any therapist (or none yet).
    therapist_id: RecordId | None = None
    user_id: RecordId | None = None

    _dob = field_validator("date_of_birth")(_plausible_birth_date)


class PatientUpdate(BaseModel):
    """Only the fields present are changed; `null` clears the nullable ones."""

    model_config = ConfigDict(extra="forbid")

    name: PatientName | None = None
    date_of_birth: date | None = None
    sex: Sex | None = None
    treated_side: Side | None = None
    joint: MachineKind | None = None
    diagnosis: Diagnosis | None = None
    notes: Notes | None = None
    therapist_id: RecordId | None = None
    user_id: RecordId | None = None

    _dob = field_validator("date_of_birth")(_plausible_birth_date)

    @model_validator(mode="after")
    def _required_stay_required(self) -> Self:
        for name in ("name", "sex", "treated_side", "joint", "diagnosis", "notes"):
            if name in self.model_fields_set and getattr(self, name) is None:
                raise ValueError(f"{name} cannot be null")
        return self


class PatientOut(BaseModel):
    model_config = ConfigDict(from_attributes=True)

    id: int
    name: str
    date_of_birth: date | None
    sex: Sex
    treated_side: Side
    joint: MachineKind
    diagnosis: str
    notes: str
    therapist_id: int | None
    user_id: int | None
    created_at: datetime
    updated_at: datetime
    archived_at: datetime | None


class PatientPage(BaseModel):
    items: list[PatientOut]
    total: int
    limit: int
    offset: int
