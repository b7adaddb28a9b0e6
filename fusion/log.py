"""The measurement log (docs/CONTRACTS.md "Measurement log"): a header line, then one JSON record per input.

:class:`MeasurementLog` is what the engine records into (``conf record: true``); :func:`read_log` is what
``pureacl smooth`` and the service's offline tools read back.
"""

from __future__ import annotations

import copy
import json
from pathlib import Path

__all__ = ["MeasurementLog", "read_log", "write_log", "LOG_VERSION"]

LOG_VERSION = 1


class MeasurementLog:
    """Header (version, map origin, the engine's full config) and the records in arrival order."""

    def __init__(self, origin: dict, conf: dict):
        self._records: list[dict] = [{"type": "header", "version": LOG_VERSION, "origin": dict(origin),
                                      "conf": copy.deepcopy(conf)}]

    def append(self, rec: dict) -> None:
        self._records.append(rec)

    def records(self) -> list[dict]:
        """Header first, then every record (a copy of the list; the records themselves are shared)."""
        return list(self._records)


def write_log(path: str | Path, records: list[dict]) -> None:
    """JSON lines, one record each."""
    with open(path, "w") as f:
        for rec in records:
            f.write(json.dumps(rec) + "\n")


def read_log(path: str | Path) -> tuple[dict, list[dict]]:
    """(header, measurement records) of a JSON-lines log."""
    header, records = None, []
    with open(path) as f:
        for line in f:
            if not line.strip():
                continue
            rec = json.loads(line)
            if rec["type"] == "header":
                header = rec
            else:
                records.append(rec)
    if header is None:
        raise ValueError(f"{path}: no header line")
    return header, records
