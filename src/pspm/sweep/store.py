"""A sweep directory: the resolved SPEC and the rows, as Parquet chunks written as runs finish.

Layout of ``DIR``:

- ``spec.json``: ``{"pspm", "spec": <the resolved SPEC>, "base_config": <the scenario resolved
  with the SPEC's [set]>}`` (``SweepSpec.to_dict``, ``SweepSpec.base_config``);
- ``rows/part-NNNNNN.parquet``: one chunk per finished batch of runs, each written to a temporary
  name and renamed, so a killed sweep leaves whole chunks only (``--resume`` reads them and runs
  the rest).  Columns: ``point, seed_index, seed, method``, one per axis, one per kept metric,
  ``wall_s``.

pyarrow is the ``sweep`` extra, imported here lazily.
"""
import json
import os
from pathlib import Path

from pspm.extras import MissingExtra


class DependencyNotInstalled(MissingExtra):
    """A package of the ``sweep`` extra (dask.distributed, pyarrow, tqdm) is not installed
    (``pspm.extras.MissingExtra`` under its old name)."""

    extra = "sweep"


EXTRA_MESSAGE = "pspm sweep needs the 'sweep' extra ({}): pip install 'pspm[sweep]'"
ROWS = "rows"
SPEC_FILE = "spec.json"


def require(*modules):
    """Import the sweep extra's ``modules`` or raise ``DependencyNotInstalled`` naming the extra."""
    import importlib

    out = []
    for m in modules:
        try:
            out.append(importlib.import_module(m))
        except ImportError:
            raise DependencyNotInstalled(EXTRA_MESSAGE.format(f"{m} is missing")) from None
    return out


def _pa():
    pa, pq = require("pyarrow", "pyarrow.parquet")
    return pa, pq


def schema(spec):
    """The Arrow schema of a sweep's rows."""
    from pspm.sweep.points import ROW_METRICS

    pa, _ = _pa()
    types = {"bool": pa.bool_(), "int": pa.int64(), "float": pa.float64(), "str": pa.string()}
    fields = [("point", pa.int64()), ("seed_index", pa.int64()), ("seed", pa.int64()), ("method", pa.string())]
    fields += [(a.name, types[a.dtype]) for a in spec.axes]
    fields += [(m, types[ROW_METRICS[m].dtype]) for m in spec.metrics]
    fields.append(("wall_s", pa.float64()))
    return pa.schema(fields)


def chunk_paths(out):
    """The finished chunks of ``out``, in the order written."""
    d = Path(out) / ROWS
    return sorted(d.glob("part-*.parquet")) if d.is_dir() else []


def write_chunk(out, rows, spec, index):
    """Write ``rows`` (a list of dicts) as chunk ``index`` of ``out`` atomically; returns its path."""
    pa, pq = _pa()
    d = Path(out) / ROWS
    path = d / f"part-{index:06d}.parquet"
    tmp = d / f".part-{index:06d}.parquet.tmp"
    pq.write_table(pa.Table.from_pylist(rows, schema=schema(spec)), tmp)
    os.replace(tmp, path)
    return path


def read_rows(out, columns=None):
    """All the rows of a sweep directory as a ``pyarrow.Table`` sorted by (point, seed_index,
    method); empty (with no columns) when there is none."""
    pa, pq = _pa()
    paths = chunk_paths(out)
    if not paths:
        return pa.table({})
    t = pa.concat_tables([pq.read_table(p, columns=columns) for p in paths])
    keys = [k for k in ("point", "seed_index", "method") if k in t.column_names]
    return t.sort_by([(k, "ascending") for k in keys]) if keys else t


def done_keys(out):
    """The (point, seed_index, method) of every run recorded in ``out``, with their counts."""
    from collections import Counter

    t = read_rows(out, columns=["point", "seed_index", "method"])
    if t.num_rows == 0:
        return Counter()
    return Counter(zip(*(t.column(c).to_pylist() for c in ("point", "seed_index", "method")), strict=True))


def next_chunk_index(out):
    paths = chunk_paths(out)
    return int(paths[-1].stem.split("-")[1]) + 1 if paths else 0


def write_spec(out, spec, base):
    """Write ``spec.json`` (atomically): the resolved SPEC and its base config."""
    from pspm._version import __version__

    path = Path(out) / SPEC_FILE
    tmp = path.with_suffix(".json.tmp")
    tmp.write_text(json.dumps({"pspm": __version__, "spec": spec.to_dict(), "base_config": base},
                              indent=2) + "\n")
    os.replace(tmp, path)


def read_spec(out):
    """The contents of ``spec.json`` in ``out`` (None if there is none)."""
    path = Path(out) / SPEC_FILE
    if not path.is_file():
        return None
    return json.loads(path.read_text())


def remove_partial(out):
    """Delete the temporary chunk files a killed sweep may have left."""
    d = Path(out) / ROWS
    for p in d.glob(".part-*.tmp") if d.is_dir() else ():
        p.unlink()
