"""The summary JSON and the results folder.

Owns: ``SUMMARY_FIELDS`` (per-sample fields with units), the ``summary.json`` writer with its
check (atomic, through ``taichidem.record.files``), ``read_summary``, and ``output_dir``
(creates a results folder, never deleting what is in it). No Taichi.
"""
from __future__ import annotations

import json
import math
import os
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

from taichidem.record.files import read_json, write_text

#: Per-sample fields of ``summary.json`` (docs/physics.md); a dimensional field carries its unit
#: in its name, the others are dimensionless: id, edges (polygon edge count n, 0 for discs),
#: particles, discs, alpha (particle area over circumscribed-circle area), porosity_generated,
#: porosity_consolidated, peak_q_Pa, peak_phi_deg, eps_a_at_peak, max_contraction, final_eps_v,
#: inertial_number (the largest in the history), steps, wall_time_s.
SUMMARY_FIELDS = (
    "id", "edges", "particles", "discs", "alpha", "porosity_generated",
    "porosity_consolidated", "peak_q_Pa", "peak_phi_deg", "eps_a_at_peak", "max_contraction",
    "final_eps_v", "inertial_number", "steps", "wall_time_s",
)



#: summary fields that may be undefined (NaN, written as null): those measured from the history
#: columns that may be (``taichidem.protocol.measure.UNDEFINED_COLUMNS``)
UNDEFINED_FIELDS = ("peak_phi_deg", "inertial_number")


def to_json(value, where: str, undefined=(), *, nan_ok: bool = False):
    """Plain-Python, strict-JSON form of ``value``: numpy -> Python; NaN -> None under a key in
    ``undefined`` (at any depth); any other NaN or an infinity is a ValueError naming ``where``
    and the key: a record holds no value that is not a number."""
    if isinstance(value, Mapping):
        out = {}
        for key, item in value.items():
            if isinstance(key, (np.integer, np.floating)):
                key = key.item()
            if not isinstance(key, (str, int, float, bool)) and key is not None:
                raise ValueError(f"{where}: key {key!r} cannot be a JSON object key")
            out[str(key) if not isinstance(key, str) else key] = to_json(
                item, f"{where}.{key}", undefined, nan_ok=key in undefined)
        return out
    if isinstance(value, np.ndarray):
        value = value.tolist()
    if isinstance(value, (list, tuple)):
        return [to_json(v, f"{where}[{i}]", undefined, nan_ok=nan_ok) for i, v in enumerate(value)]
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, float):
        if math.isfinite(value):
            return value
        if nan_ok and math.isnan(value):
            return None
        raise ValueError(f"{where} is {value!r}: not a number that can be recorded (only "
                         f"{', '.join(undefined) or 'no field'} may be undefined here); nothing was written")
    if value is None or isinstance(value, (str, int, bool)):
        return value
    if isinstance(value, os.PathLike):
        return os.fspath(value)
    raise ValueError(f"{where}: {value!r} (type {type(value).__name__}) does not serialise "
                     "to JSON")


def validate_summary(samples) -> None:
    """Check that every sample is a mapping holding every name in ``SUMMARY_FIELDS``.

    Raises ValueError naming the sample (index and id) and the missing fields. Extra fields are
    allowed.
    """
    if isinstance(samples, Mapping) or not isinstance(samples, Sequence):
        raise ValueError("samples must be a list of per-sample dicts")
    for index, sample in enumerate(samples):
        if not isinstance(sample, Mapping):
            raise ValueError(f"summary sample {index} is a {type(sample).__name__}, not a dict")
        missing = [name for name in SUMMARY_FIELDS if name not in sample]
        if missing:
            label = f"sample {index}" + (f" (id={sample['id']!r})" if "id" in sample else "")
            raise ValueError(f"summary {label} is missing field(s) {', '.join(missing)}; "
                             f"required: {', '.join(SUMMARY_FIELDS)}")


def write_summary(path, samples: list[dict], meta: dict) -> Path:
    """Write {"meta": meta, "samples": samples} as JSON to ``path`` atomically; return the path.

    samples are checked with ``validate_summary``. numpy scalars and arrays become Python
    numbers and lists; NaN in a sample's ``UNDEFINED_FIELDS`` becomes null; any other NaN or
    infinity is refused with ValueError, nothing written (strict JSON has no such numbers). The text
    goes to a temporary file in the same folder, is fsynced, then ``os.replace``d over
    ``path``: a reader sees the old file or the new one, never half of one, and no temporary
    file is left behind, even on error.
    """
    validate_summary(samples)
    if not isinstance(meta, Mapping):
        raise ValueError(f"meta must be a dict, got {type(meta).__name__}")
    document = {"meta": to_json(meta, "meta"),
                "samples": [to_json(s, f"samples[{i}]", UNDEFINED_FIELDS) for i, s in enumerate(samples)]}
    text = json.dumps(document, indent=2, allow_nan=False) + "\n"
    return write_text(path, text)


def read_summary(path) -> dict:
    """Read a ``summary.json``: {"meta": dict, "samples": list of dicts} (nulls stay None). A
    missing or damaged file is a ValueError naming it."""
    document = read_json(path, what="summary")
    if not isinstance(document.get("samples"), list):
        raise ValueError(f"summary {path} is damaged (no list of samples)")
    return document


def output_dir(path, *, exist_ok: bool = True) -> Path:
    """Create the results folder ``path`` (and its parents) and return it as a Path.

    Never deletes or empties anything: an existing folder is kept as it is (an error when
    exist_ok is False); an existing non-folder at ``path`` is an error.
    """
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise ValueError(f"output_dir: {path} exists and is not a folder")
    path.mkdir(parents=True, exist_ok=exist_ok)
    return path
