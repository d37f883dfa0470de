"""Sweep records from ``payload-mpc sweep`` / ``payload-mpc merge`` (NDJSON), as Python lists, numpy arrays or a pandas DataFrame.

::

    from payload_mpc_client.sweeps import read_sweep

    sweep = read_sweep("merged.ndjson")            # or one shard's file
    sweep.header["missions"], len(sweep)           # the whole sweep, the records in this file
    alpha = sweep.column("max_swing.alpha")        # numpy array, NaN where there is no number
    df = sweep.to_pandas()                         # one row per record (pandas needed)

The first line of a file is the header (format, version, sweep digest, number of missions,
shard ``I/N``, whether solve times are kept); each further line is one mission's record:
``index``, ``controller``, ``estimator``, ``termination`` (``kind``, ``message``), ``end_time``
and ``metrics``, or ``index`` and ``error`` (``field``, ``message``) for a mission that could
not fly. Columns are named as ``payload-mpc sweep --format csv`` names them: metrics by dotted
path, array entries as ``[i]`` (``peaks.torque_max[2]``).
"""

from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass, field
from typing import Any, Dict, Iterable, Iterator, List, Optional, Tuple, Union

import numpy as np

#: The record format this module reads (the header's ``payload_mpc_sweep``).
SWEEP_FORMAT = 1

_TOP = ("index", "controller", "estimator", "end_time")


def _leaves(prefix: str, value: Any) -> Iterator[Tuple[str, Any]]:
    if isinstance(value, dict):
        for k, v in value.items():
            yield from _leaves(f"{prefix}.{k}" if prefix else k, v)
    elif isinstance(value, list):
        for i, v in enumerate(value):
            yield from _leaves(f"{prefix}[{i}]", v)
    else:
        yield prefix, value


def flatten_record(record: Dict[str, Any]) -> Dict[str, Any]:
    """One record as a flat dict: the top-level fields, ``termination`` and
    ``termination_message``, every metric by its dotted name, ``error_field`` and
    ``error_message``."""
    flat: Dict[str, Any] = {k: record.get(k) for k in _TOP}
    termination = record.get("termination") or {}
    flat["termination"] = termination.get("kind")
    flat["termination_message"] = termination.get("message")
    flat.update(_leaves("", record.get("metrics") or {}))
    error = record.get("error") or {}
    flat["error_field"] = error.get("field")
    flat["error_message"] = error.get("message")
    return flat


@dataclass
class SweepRecords:
    """A file of sweep records: its header and its records, in file order."""

    header: Dict[str, Any]
    records: List[Dict[str, Any]] = field(default_factory=list)

    def __len__(self) -> int:
        return len(self.records)

    def __iter__(self) -> Iterator[Dict[str, Any]]:
        return iter(self.records)

    @property
    def failed(self) -> List[Dict[str, Any]]:
        """The records of missions that could not fly."""
        return [r for r in self.records if "error" in r]

    def column(self, name: str) -> np.ndarray:
        """One column over every record (a metric's dotted name, ``end_time``, ``index``…) as a
        float array, NaN where a record has no number (a failed mission, a ``null``)."""
        out = np.full(len(self.records), math.nan)
        for i, r in enumerate(self.records):
            v = flatten_record(r).get(name)
            if isinstance(v, (int, float)) and not isinstance(v, bool):
                out[i] = float(v)
        return out

    def to_pandas(self) -> Any:
        """The records as a pandas DataFrame, one row per record, indexed by mission index
        (needs pandas, imported on first use)."""
        try:
            import pandas as pd
        except ImportError as e:  # pragma: no cover - depends on the environment
            raise ImportError("SweepRecords.to_pandas needs pandas: pip install pandas") from e
        frame = pd.DataFrame([flatten_record(r) for r in self.records])
        return frame.set_index("index") if "index" in frame else frame


def _lines(source: Union[str, "os.PathLike[str]", Iterable[str]]) -> Iterator[str]:
    if isinstance(source, (str, os.PathLike)):
        with open(source, encoding="utf-8") as f:
            yield from f
    else:
        yield from source


def read_sweep(source: Union[str, "os.PathLike[str]", Iterable[str]]) -> SweepRecords:
    """Reads sweep records from a path or an iterable of lines (an open file).

    Raises ValueError naming the line when the header is missing or of another format, or a
    line is not a JSON record."""
    lines = (line for line in _lines(source) if line.strip())
    first: Optional[str] = next(lines, None)
    if first is None:
        raise ValueError("expected a payload-mpc sweep header on line 1, got an empty file")
    try:
        header = json.loads(first)
    except json.JSONDecodeError as e:
        raise ValueError(f"line 1: expected a payload-mpc sweep header, got invalid JSON ({e})") from None
    if not isinstance(header, dict) or "payload_mpc_sweep" not in header:
        raise ValueError("line 1: expected a payload-mpc sweep header (payload_mpc_sweep, version, digest, …)")
    if header["payload_mpc_sweep"] != SWEEP_FORMAT:
        raise ValueError(f"line 1: expected records of format {SWEEP_FORMAT}, got {header['payload_mpc_sweep']}")
    out = SweepRecords(header=header)
    for n, line in enumerate(lines, start=2):
        try:
            record = json.loads(line)
        except json.JSONDecodeError as e:
            raise ValueError(f"line {n}: expected a JSON record, got invalid JSON ({e})") from None
        if not isinstance(record, dict) or "index" not in record:
            raise ValueError(f"line {n}: expected a record with an index")
        out.records.append(record)
    return out


__all__ = ["SWEEP_FORMAT", "SweepRecords", "flatten_record", "read_sweep"]
