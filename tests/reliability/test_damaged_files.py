"""The bad-input battery, part two: damaged datasets and checkpoints. Every reader answers
with one line and a non-zero status, and leaves the files as they were."""

import json
import shutil

import h5py
import pytest
from collection_faults import interrupt_collection
from test_outputs_and_arguments import _snapshot

from kinbi.cli import main
from kinbi.viewer.server import free_port

READERS = {
    "info": ["dataset", "info", "{d}"],
    "verify": ["dataset", "verify", "{d}"],
    "extract": ["dataset", "extract", "{d}", "--out", "{t}/poses.hdf5"],
    "export": ["dataset", "export", "{d}", "--format", "lerobot", "--out", "{t}/lerobot"],
    "train": ["train", "--dataset", "{d}", "--out", "{t}/run", "--epochs", "1",
              "--batch-size", "32", "--quiet"],
    "collect": ["collect", "--task", "lift", "--episodes", "3", "--out", "{d}", "--quiet"],
    "view": ["view", "--dataset", "{d}", "--port", "{p}"],  # refused before it serves
}


def _bad_env_args(path):
    with h5py.File(path, "r+") as f:
        f["data"].attrs["env_args"] = "{not json"


def _other_env_args(path):
    with h5py.File(path, "r+") as f:
        f["data"].attrs["env_args"] = json.dumps([1, 2, 3])


def _flipped_group_header(path):
    """Bytes flipped inside the first demo's object header (HDF5 metadata)."""
    with h5py.File(path, "r") as f:
        name = sorted(f["data"])[0]
        addr = h5py.h5o.get_info(f["data"][name].id).addr
    data = bytearray(path.read_bytes())
    for i in range(addr, addr + 64):
        data[i] ^= 0xFF
    path.write_bytes(bytes(data))


def _truncated(path):
    data = path.read_bytes()
    path.write_bytes(data[:len(data) // 2])


def _flipped_header(path, which):
    """64 bytes of the object header of ``which`` (an HDF5 path) set to 0xFF."""
    with h5py.File(path, "r") as f:
        addr = h5py.h5o.get_info(f[which].id).addr
    data = bytearray(path.read_bytes())
    data[addr:addr + 64] = b"\xff" * 64
    path.write_bytes(bytes(data))


DAMAGE = {"env_args not JSON": _bad_env_args, "env_args not an object": _other_env_args,
          "flipped metadata": _flipped_group_header, "truncated": _truncated,
          "data group header": lambda p: _flipped_header(p, "data"),
          "a dataset's header": lambda p: _flipped_header(p, "data/demo_0/actions")}


@pytest.mark.parametrize("damage", sorted(DAMAGE))
@pytest.mark.parametrize("reader", sorted(READERS))
def test_damaged_datasets_are_one_line_errors(world, tmp_path, capsys, damage, reader):
    dataset = tmp_path / "lift.hdf5"
    shutil.copy(world / "lift.hdf5", dataset)
    DAMAGE[damage](dataset)
    before = _snapshot(tmp_path)
    argv = [a.replace("{d}", str(dataset)).replace("{t}", str(tmp_path))
            .replace("{p}", str(free_port())) for a in READERS[reader]]
    capsys.readouterr()
    code = main(argv)
    captured = capsys.readouterr()
    err = captured.err.strip()
    assert code in (1, 2), f"{reader} on {damage}: exit {code}"
    if reader == "verify" and code == 1 and not err:  # its report names the damaged demo
        assert "cannot be replayed" in captured.out and "Traceback" not in captured.out
    else:
        assert err and err.count("\n") == 0 and "Traceback" not in err, f"{reader}: {err}"
        assert str(dataset.name) in err, err
    assert _snapshot(tmp_path) == before, f"{reader} changed files on {damage}"


@pytest.mark.parametrize("damage", ["truncated", "missing"])
def test_collect_resume_skips_a_damaged_part_and_reruns_its_seed(tmp_path, capsys,
                                                                 monkeypatch, damage):
    """A collection interrupted with its episodes in part files, one part then truncated
    or deleted: the rerun reports it, runs that seed again, and ends with the same
    demonstrations as an undamaged run (bit for bit)."""
    import numpy as np

    from kinbi.data.collect import CollectConfig, collect
    from kinbi.data.store import parts_dir

    reference = tmp_path / "ref.hdf5"
    collect(CollectConfig("lift", 3, reference), progress=False)
    out = tmp_path / "lift.hdf5"
    interrupt_collection(monkeypatch, out)
    parts = parts_dir(out)
    victim = sorted(parts.glob("seed_*.hdf5"))[-1]
    if damage == "missing":
        victim.unlink()
    else:
        victim.write_bytes(victim.read_bytes()[:100])
    assert main(["collect", "--task", "lift", "--episodes", "3", "--out", str(out),
                 "--quiet"]) == 0
    err = capsys.readouterr().err
    assert f"damaged part {parts.name}/{victim.name}" in err, err
    with h5py.File(out) as a, h5py.File(reference) as b:
        assert sorted(a["data"]) == sorted(b["data"])
        for name in sorted(b["data"]):
            assert np.array_equal(a["data"][name]["states"][()], b["data"][name]["states"][()])


def _edit_action_pose(f):
    f["data"]["demo_1"]["action_poses"][4, 0, 2] += 1e-6


def _edit_seed(f):
    f["data"]["demo_0"].attrs["seed"] = int(f["data"]["demo_0"].attrs["seed"]) + 7


def _delete_demo(f):
    del f["data"]["demo_0"]


def _wrong_total(f):
    f["data"].attrs["total"] = int(f["data"].attrs["total"]) + 3


def _mask_names_ghost(f):
    del f["mask"]["train"]
    f["mask"].create_dataset("train", data=[b"demo_0", b"demo_99"])


def _edit_reward(f):
    f["data"]["demo_0"]["rewards"][0] = 1.0


def _wrong_num_samples(f):
    f["data"]["demo_1"].attrs["num_samples"] = 3


def _drop_an_observation(f):
    obs = f["data"]["demo_0"]["obs"]
    del obs[sorted(obs)[0]]


def _shorten_actions(f):
    group = f["data"]["demo_0"]
    actions = group["actions"][()]
    del group["actions"]
    group.create_dataset("actions", data=actions[:-3])


def _nan_action(f):
    f["data"]["demo_0"]["actions"][2, 2] = float("nan")


def _mask_names_a_demo_twice(f):
    del f["mask"]["train"]
    f["mask"].create_dataset("train", data=[b"demo_0", b"demo_0"])


def _env_args_of_another_task(f):
    args = json.loads(f["data"].attrs["env_args"])
    f["data"].attrs["env_args"] = json.dumps(args | {"task": "place_ball"})


def _replace_model_file(f):
    xml = f["data"]["demo_0"].attrs["model_file"]
    f["data"]["demo_0"].attrs["model_file"] = xml.replace("<worldbody>",
                                                          '<worldbody><light pos="0 0 3"/>', 1)


def _edit_state_layout(f):
    layout = json.loads(f["data"]["demo_1"].attrs["state_layout"])
    key = sorted(layout)[0]
    layout[key] = [v + 1 for v in layout[key]]
    f["data"]["demo_1"].attrs["state_layout"] = json.dumps(layout)


EDITS = {"an action pose": (_edit_action_pose, "demo_1: action_poses differ"),
         "a replaced MJCF model_file": (_replace_model_file,
                                        "model_file is not the scene its seed builds"),
         "an edited state_layout": (_edit_state_layout, "state_layout is not the layout"),
         "a seed attribute": (_edit_seed, "does not give the first state"),
         "a deleted demo group": (_delete_demo, "missing demo_0"),
         "a wrong total": (_wrong_total, "total says"),
         "a mask naming a missing demo": (_mask_names_ghost, "names missing demos demo_99"),
         "a reward": (_edit_reward, "rewards differ"),
         "num_samples": (_wrong_num_samples, "num_samples 3"),
         # a demo that cannot be replayed at all is reported, and the others still checked
         "a dropped observation": (_drop_an_observation, "demo_0: cannot be replayed "
                                                         "(stored observation keys"),
         "shortened actions": (_shorten_actions, "demo_0: cannot be replayed (states, "
                                                 "actions and observations differ"),
         "a NaN action": (_nan_action, "demo_0: cannot be replayed (delta action contains"),
         "a mask naming a demo twice": (_mask_names_a_demo_twice,
                                        "mask train names demo_0 more than once"),
         "env_args of another task": (_env_args_of_another_task,
                                      "demo_1: cannot be replayed")}


@pytest.mark.parametrize("edit", sorted(EDITS))
def test_verify_catches_edits_to_anything_a_consumer_reads(world, tmp_path, capsys, edit):
    dataset = tmp_path / "lift.hdf5"
    shutil.copy(world / "lift.hdf5", dataset)
    change, message = EDITS[edit]
    with h5py.File(dataset, "r+") as f:
        change(f)
    before = _snapshot(tmp_path)
    capsys.readouterr()
    assert main(["dataset", "verify", str(dataset)]) == 1
    out = capsys.readouterr().out
    assert message in out, out
    assert out.strip().splitlines()[-1].count("demos replay exactly") == 1, out  # all seen
    assert _snapshot(tmp_path) == before


def test_verify_passes_an_untouched_dataset(world, capsys):
    assert main(["dataset", "verify", str(world / "lift.hdf5")]) == 0
    assert "2 of 2 demos replay exactly" in capsys.readouterr().out
