"""Errors and warnings raised by the data layer.

Every message names the file, the field and (where it applies) the trial, so that a
user can find the bad record without a debugger.
"""
from __future__ import annotations


class DataError(ValueError):
    """A recording or data file is malformed.

    Parameters
    ----------
    message:
        What is wrong.
    source:
        The file (or folder) the data came from, if known.
    field:
        The key, column or argument that is wrong, if known.
    trial:
        The trial (index or name) concerned, if known.
    """

    def __init__(self, message: str, *, source: str | None = None,
                 field: str | None = None, trial: int | str | None = None):
        self.source = source
        self.field = field
        self.trial = trial
        where = []
        if source is not None:
            where.append(f"file {source}")
        if field is not None:
            where.append(f"field '{field}'")
        if trial is not None:
            where.append(f"trial {trial}")
        prefix = (", ".join(where) + ": ") if where else ""
        super().__init__(prefix + message)


class DataWarning(UserWarning):
    """A recoverable data problem (e.g. a short gap of missing frames was interpolated)."""
