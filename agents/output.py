"""Everything the tools write: the output directory, CSV tables, JSON summaries."""

from __future__ import annotations

import csv
import json
import math
import os
import tempfile
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from agents.errors import InputError


def prepare_out_dir(path: str | os.PathLike[str]) -> Path:
    """Create ``path`` if needed and check that files can be written in it.

    Raises:
        InputError: the directory cannot be created or written to.
    """
    out = Path(path)
    try:
        out.mkdir(parents=True, exist_ok=True)
        with tempfile.NamedTemporaryFile(dir=out, prefix=".hri-write-test-"):
            pass
    except OSError as exc:
        reason = exc.strerror or type(exc).__name__
        raise InputError(f"cannot write to --out {str(out)!r}: {reason}") from exc
    return out


def new_directories(path: str | os.PathLike[str]) -> list[Path]:
    """The directories that creating ``path`` would make, outermost first."""
    missing = []
    for d in (Path(path), *Path(path).parents):
        if d.exists():
            break
        missing.append(d)
    return missing[::-1]


def remove_empty_directories(dirs: Sequence[Path]) -> None:
    """Remove ``dirs`` (outermost first, as :func:`new_directories`) that are empty,
    innermost first; a directory with anything in it stays, with its parents."""
    for d in reversed(dirs):
        try:
            d.rmdir()
        except FileNotFoundError:  # never made: its parent may still be
            continue
        except OSError:  # not empty: keep it and its parents
            return


CSV_SIGNIFICANT_DIGITS = 8  # far below float64, far above what the simulation resolves


def _csv_cell(value: Any) -> Any:
    if isinstance(value, float | np.floating):
        return f"{float(value):.{CSV_SIGNIFICANT_DIGITS}g}"
    return value


def write_csv(path: Path, rows: Sequence[Mapping[str, Any]], columns: Sequence[str]) -> Path:
    """Write ``rows`` (dicts keyed by ``columns``) as CSV with a header line.

    Floats keep CSV_SIGNIFICANT_DIGITS significant digits; NaN is written as ``nan``.
    """
    with path.open("w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=list(columns), extrasaction="ignore")
        writer.writeheader()
        for row in rows:
            writer.writerow({k: _csv_cell(v) for k, v in row.items()})
    return path


def _json_ready(value: Any) -> Any:
    """NaN and inf become null (strict JSON); numpy scalars become Python numbers."""
    if isinstance(value, Mapping):
        return {str(k): _json_ready(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_json_ready(v) for v in value]
    if hasattr(value, "item"):  # numpy scalar
        value = value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def write_json(path: Path, data: Mapping[str, Any]) -> Path:
    """Write ``data`` as indented, strict JSON (NaN -> null)."""
    path.write_text(json.dumps(_json_ready(data), indent=2) + "\n")
    return path
