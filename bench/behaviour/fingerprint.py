"""What must stay bit for bit across a refactor (bench/behaviour/check.sh), as JSON on
stdout: per study step its key (the folder name), the SHA-256 of its weights and
``policy.json``, of its datasets' arrays (HDF5 attributes and timestamps aside), and per
evaluation shard the seeds, outcomes, lengths, failure reasons and the actions' hashes.

    python bench/behaviour/fingerprint.py DIR > DIR.fingerprint
"""

from __future__ import annotations

import hashlib
import json
import sys
from pathlib import Path

import h5py

EPISODE_KEYS = ("task", "seeds", "success", "lengths", "failures", "actions_sha256")


def file_sha(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()[:16]


def arrays_sha(path: Path) -> str:
    """SHA-256 of every dataset's name and bytes in an HDF5 file, in visiting order."""
    h = hashlib.sha256()

    def visit(name: str, obj) -> None:
        if isinstance(obj, h5py.Dataset):
            h.update(name.encode())
            h.update(obj[()].tobytes())

    with h5py.File(path, "r") as f:
        f.visititems(visit)
    return h.hexdigest()[:16]


def episodes(record: dict) -> dict:
    return {k: record[k] for k in EPISODE_KEYS if k in record}


def fingerprint(root: Path) -> dict:
    out: dict = {}
    steps = sorted((root / "steps").glob("*")) if (root / "steps").exists() else []
    for step in steps:
        entry: dict = {}
        for f in sorted(step.rglob("*.safetensors")) + sorted(step.rglob("policy.json")):
            entry[str(f.relative_to(step))] = file_sha(f)
        for f in sorted(step.rglob("*.hdf5")):
            entry[str(f.relative_to(step))] = arrays_sha(f)
        for f in sorted(step.rglob("shard-*.json")):
            entry[str(f.relative_to(step))] = episodes(json.loads(f.read_text()))
        out[step.name] = entry
    for f in sorted(root.glob("*.eval.json")):
        out[f.name] = episodes(json.loads(f.read_text()))
    for pattern in ("*/model.safetensors", "*/ema.safetensors", "*/policy.json"):
        for f in sorted(root.glob(pattern)):
            out[str(f.relative_to(root))] = file_sha(f)
    return out


if __name__ == "__main__":
    print(json.dumps(fingerprint(Path(sys.argv[1])), indent=1, sort_keys=True))
