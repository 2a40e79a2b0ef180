"""What must stay bit for bit across a refactor (bench/behaviour/check.sh), as JSON on
stdout: per study step its key (the folder name), the SHA-256 of its weights and
``policy.json``, of its datasets' arrays (HDF5 attributes and timestamps aside), its
record's outcomes (``done.json``: an evaluation's seeds, successes, lengths, failure reasons
and actions' hashes, its ``outputs_sha256``; a training's steps and losses) and per
evaluation shard every episode's seed, outcome, length, failure and actions' hash.

    python bench/behaviour/fingerprint.py DIR > DIR.fingerprint
"""

from __future__ import annotations

import hashlib
import json
import sys
from pathlib import Path

import h5py

EPISODE_KEYS = ("task", "seeds", "success", "lengths", "failures", "actions_sha256",
                "outputs_sha256", "steps", "final_loss", "final_ema_loss", "kept", "tried")
"""What a record (an evaluation's or a step's ``done.json``) holds that must not change."""
ROW_KEYS = ("seed", "success", "length", "failure", "actions_sha256")
"""What an evaluation journal's row (one episode) holds that must not change."""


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


def shard(record: dict) -> list[dict]:
    """An evaluation journal's shard (``{"job", "rows", "timing"}``): its episodes."""
    return [{k: row.get(k) for k in ROW_KEYS} for row in record["rows"]]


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
            entry[str(f.relative_to(step))] = shard(json.loads(f.read_text()))
        if (step / "done.json").is_file():
            entry["done.json"] = episodes(json.loads((step / "done.json").read_text()))
        out[step.name] = entry
    for f in sorted(root.glob("*.eval.json")):
        out[f.name] = episodes(json.loads(f.read_text()))
    for pattern in ("*/model.safetensors", "*/ema.safetensors", "*/policy.json"):
        for f in sorted(root.glob(pattern)):
            out[str(f.relative_to(root))] = file_sha(f)
    return out


if __name__ == "__main__":
    print(json.dumps(fingerprint(Path(sys.argv[1])), indent=1, sort_keys=True))
