"""Every CSV the tool writes and reads back: `write_csv` (the outputs' and the checkpoints' one format: floats
with 17 significant digits, which read back exactly) and `write_frame` / `read_frame` (a table with the dtypes
and missing text cells that a CSV alone loses, for the checkpoints)."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np
import pandas as pd

# pandas >= 3 parses floats exactly by default (and deprecates the option); before, round_trip is needed
_EXACT = {"float_precision": "round_trip"} if int(pd.__version__.split(".")[0]) < 3 else {}


def sha256(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def write_csv(df: pd.DataFrame, path: Path) -> None:
    """The one CSV format of every output and checkpoint: no index, floats that read back exactly."""
    df.to_csv(path, index=False, float_format="%.17g", lineterminator="\n")


def _is_text(dtype) -> bool:
    return isinstance(dtype, pd.StringDtype)


def _plain(v):
    """A cell of an object column as a JSON value (numpy scalars as Python ones)."""
    return v.item() if isinstance(v, np.generic) else v


def write_frame(df: pd.DataFrame, path: Path) -> dict:
    """Write `df` as CSV; returns what `read_frame` needs to rebuild it exactly (dtypes, missing cells, hash)."""
    spec = {"columns": [str(c) for c in df.columns], "dtypes": [str(t) for t in df.dtypes], "missing": {},
            "json": []}
    out = df.reset_index(drop=True).copy()
    for c, t in zip(df.columns, df.dtypes, strict=True):
        if _is_text(t):
            missing = np.flatnonzero(out[c].isna().to_numpy()).tolist()
            if missing:
                spec["missing"][str(c)] = missing
        elif pd.api.types.is_object_dtype(t):      # mixed cells (e.g. booleans and NaN): one JSON value each
            out[c] = [json.dumps(_plain(v)) for v in out[c]]
            spec["json"].append(str(c))
    write_csv(out, path)
    spec["sha256"] = sha256(path.read_bytes())
    return spec


def read_frame(path: Path, spec: dict) -> pd.DataFrame:
    """The table `write_frame` wrote to `path`; ValueError if the file does not match its hash."""
    data = path.read_bytes()
    if sha256(data) != spec["sha256"]:
        raise ValueError(f"{path.name}: content does not match its hash")
    columns, dtypes = spec["columns"], spec["dtypes"]
    text = {c for c, t in zip(columns, dtypes, strict=True) if t in ("str", "string") or c in spec["json"]}
    read_as = {c: ("str" if c in text else t) for c, t in zip(columns, dtypes, strict=True) if t != "object"}
    read_as.update({c: "str" for c in spec["json"]})
    df = pd.read_csv(path, dtype=read_as, keep_default_na=False, na_values={c: [""] for c in columns if c not in text},
                     **_EXACT)
    if list(df.columns) != columns:
        raise ValueError(f"{path.name}: columns differ from the manifest")
    for c in spec["json"]:
        df[c] = pd.Series([json.loads(v) for v in df[c]], index=df.index, dtype=object)
    for c, rows in spec["missing"].items():
        df.loc[rows, c] = np.nan
    for c, t in zip(columns, dtypes, strict=True):
        if str(df[c].dtype) != t:
            df[c] = df[c].astype(t)
    return df
