"""Compare two directories of bench/reference_runs.sh outputs bit for bit.

Every HDF5 dataset and attribute, every CSV byte and every JSON value must be equal,
except what records when and where a run was made (wall-clock times, absolute paths,
run ids, the step at which a killed run was resumed). Prints one line per difference; exit 1 when
there is any.

    python bench/compare_runs.py BEFORE AFTER
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import h5py
import numpy as np

#: attributes and JSON keys that record the machine or the clock, not the physics
VOLATILE = {
    "written",
    "run_id",
    "source",
    "input",
    "created",
    "wall_time",
    "wall_s",
    "elapsed",
    "elapsed_s",
    "seconds",
    "time_s",
    "setup_s",
    "solve_s",
    "hostname",
    "path",
    "state",
    "file",
    "platform_properties",
    "resumed_at_step",
}


def _h5_items(path):
    items = {}

    def visit(name, obj):
        for k, v in obj.attrs.items():
            if k not in VOLATILE:
                items[f"{name}@{k}"] = np.asarray(v)
        if isinstance(obj, h5py.Dataset):
            items[name] = obj[()]

    with h5py.File(path, "r") as f:
        for k, v in f.attrs.items():
            if k not in VOLATILE:
                items[f"/@{k}"] = np.asarray(v)
        f.visititems(visit)
    return items


def _same(a, b) -> bool:
    a, b = np.asarray(a), np.asarray(b)
    if a.shape != b.shape or a.dtype != b.dtype:
        return False
    if a.dtype.kind in "fc":
        return a.tobytes() == b.tobytes()
    return bool(np.all(a == b))


def _json_strip(v):
    if isinstance(v, dict):
        return {
            k: _json_strip(x)
            for k, x in v.items()
            if k not in VOLATILE and not k.endswith("seconds")
        }
    if isinstance(v, list):
        return [_json_strip(x) for x in v]
    return v


def compare(a: Path, b: Path) -> list[str]:
    out = []
    for fa in sorted(a.iterdir()):
        fb = b / fa.name
        if not fb.exists():
            out.append(f"{fa.name}: missing in {b}")
            continue
        if fa.suffix == ".h5":
            ia, ib = _h5_items(fa), _h5_items(fb)
            for k in sorted(set(ia) | set(ib)):
                if k not in ia or k not in ib:
                    out.append(f"{fa.name}:{k}: only in {'the first' if k in ia else 'the second'}")
                elif not _same(ia[k], ib[k]):
                    out.append(f"{fa.name}:{k}: differs")
        elif fa.suffix == ".json":
            ja = _json_strip(json.loads(fa.read_text()))
            jb = _json_strip(json.loads(fb.read_text()))
            if ja != jb:
                out.append(f"{fa.name}: differs")
        elif fa.suffix == ".csv":
            if fa.read_bytes() != fb.read_bytes():
                out.append(f"{fa.name}: differs")
    return out


if __name__ == "__main__":
    diffs = compare(Path(sys.argv[1]), Path(sys.argv[2]))
    print("\n".join(diffs) if diffs else "identical")
    sys.exit(1 if diffs else 0)
