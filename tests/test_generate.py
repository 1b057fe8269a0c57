"""pt generate: scene distributions as task data, the MimicGen-style baseline, bad input, a small run read
back with h5py / pyarrow / mcap, its first frames against fresh renders, and resume after a kill."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from ptcore import tasks
from ptcore.tasks.generate import GenerateConfig, SceneDistribution

REPO = Path(__file__).resolve().parents[1]
DEMO = REPO / "data" / "reshelving" / "demonstration.mcap"
PT = [sys.executable, "-m", "ptcore.cli"]
# small and quick: 32 px, 5 Hz, 4 s of replay (too short to place the box: failures, in DATASET/failed/)
SMALL = [
    "--image-size",
    "32",
    "--rate",
    "5",
    "--replay.duration",
    "4",
    "--no-prefect",
    "--workers",
    "1",
    "--no-gate",
    "--rerun",
    "",
]


# ----------------------------------------------------------------------------- the scene distribution


def test_distribution_is_seeded_validated_and_in_the_task():
    from ptcore.sim import scenes

    task = tasks.resolve("reshelving")
    dist = task.generate.scenes
    defaults = scenes.default_scene_params("reshelving")
    a, b, c = dist.sample(5, defaults), dist.sample(5, defaults), dist.sample(6, defaults)
    assert a == b and a != c
    for key, (lo, hi) in dist.ranges.items():
        node = a
        for part in key.split("."):
            node = node[int(part)] if isinstance(node, list) else node[part]
        assert lo <= node <= hi, key
    assert defaults == scenes.default_scene_params("reshelving")  # not changed by sampling
    with pytest.raises(ValueError, match=r"'box.yaw_deg': empty range \[10, -10\]"):
        SceneDistribution({"box.yaw_deg": [10, -10]})
    with pytest.raises(ValueError, match="no scene parameter 'crate'"):
        SceneDistribution({"crate.yaw_deg": [0, 1]}).check_against(defaults)
    with pytest.raises(ValueError, match="gate_std"):
        GenerateConfig(gate_std=-1.0)


def test_task_file_overrides_the_distribution(tmp_path):
    path = tmp_path / "narrow.toml"
    path.write_text(
        'name = "narrow"\nsimulator = "reshelving"\n[generate]\ngate_std = 0.05\n'
        '[generate.scenes]\n"box.yaw_deg" = [0, 5]\n'
    )
    t = tasks.resolve(str(path))
    base = tasks.resolve("reshelving").generate
    assert t.generate.gate_std == 0.05
    assert t.generate.scenes.ranges["box.yaw_deg"] == (0.0, 5.0)
    assert (
        t.generate.scenes.ranges["shelf.height"] == base.scenes.ranges["shelf.height"]
    )  # the rest from the simulator's task
    back = tasks.Task.from_json(
        t.to_json(), simulators=tasks.simulators(), generate_defaults=tasks.registry.generate_defaults()
    )
    assert back.generate == t.generate
    text = tasks.task_to_toml(t)
    assert '"box.yaw_deg" = [0.0, 5.0]' in text


def test_scene_seeds_are_stable_and_distinct():
    from ptcore.generate.run import scene_seed

    seeds = [scene_seed(0, i) for i in range(1000)]
    assert len(set(seeds)) == 1000
    assert seeds[:3] == [scene_seed(0, 0), scene_seed(0, 1), scene_seed(0, 2)]
    assert scene_seed(1, 0) != scene_seed(0, 0)


# ----------------------------------------------------------------------------- rigid-per-object


def test_rigid_per_object_moves_each_segment_with_its_object():
    from ptcore.baselines import RigidPerObject

    rng = np.random.default_rng(0)
    box = rng.normal(0, 0.02, (9, 3)) + [0.45, -0.18, 0.04]
    slot = rng.normal(0, 0.02, (9, 3)) + [0.55, 0.2, 0.15]
    R1, t1 = Rotation.from_euler("z", 20, degrees=True).as_matrix(), np.array([0.03, 0.05, 0.0])
    R2, t2 = Rotation.from_euler("z", -15, degrees=True).as_matrix(), np.array([-0.02, 0.04, 0.01])
    source = np.vstack([box, slot])
    target = np.vstack([box @ R1.T + t1, slot @ R2.T + t2])
    groups = ["0"] * 9 + ["1"] * 9
    t = np.linspace(0, 6, 121)
    x = np.column_stack(
        [
            np.interp(t, [0, 2, 4, 6], [0.35, 0.45, 0.55, 0.5]),
            np.interp(t, [0, 2, 4, 6], [0.0, -0.18, 0.2, 0.1]),
            np.full_like(t, 0.2),
        ]
    )
    g = np.where((t >= 2) & (t < 4), 0.0, 0.08)  # closes at the box, opens at the slot
    q = np.tile(Rotation.from_euler("x", 180, degrees=True).as_quat(), (len(t), 1))
    K = np.tile(np.diag([400.0, 800.0, 400.0]), (len(t), 1, 1))
    out = (
        RigidPerObject(blend_time=0.5)
        .fit(source, target, groups)
        .transport(t, x, q, np.gradient(x, t, axis=0), None, K, K, g)
    )
    assert out.cut_by == "gripper" and out.objects == ["0", "1", "1"]
    assert out.boundaries == [int(np.argmax(t >= 2)), int(np.argmax(t >= 4))]
    before = t < 2
    np.testing.assert_allclose(out.positions[before], x[before] @ R1.T + t1, atol=1e-9)
    after = t >= 2.5  # past the blend: the slot's transform
    np.testing.assert_allclose(out.positions[after], x[after] @ R2.T + t2, atol=1e-9)
    np.testing.assert_allclose(out.stiffness[0], R1 @ K[0] @ R1.T, atol=1e-9)
    # across the grasp the transform is blended: no step takes the jump between the two objects' transforms at once
    b = out.boundaries[0]
    jump = np.linalg.norm((R1 @ x[b] + t1) - (R2 @ x[b] + t2))
    steps = np.linalg.norm(np.diff(out.positions[b - 1 : b + 12], axis=0), axis=1)
    assert jump > 0.1 and steps.max() < jump / 4, (jump, steps.max())
    assert np.all(out.position_std == 0)


# ----------------------------------------------------------------------------- bad input, one line, before any work


@pytest.mark.parametrize(
    "args, message",
    [
        (["--n", "0"], "--n: must be a positive number of attempts, got 0"),
        (["--n", "2", "--cameras", "scene,wrist"], "--cameras: unknown camera 'wrist'"),
        (["--n", "2", "--task", "NOSIM"], "has no simulator to draw and replay scenes in"),
        (["--n", "2", "--task", "EMPTY"], "empty range [10, -10]"),
        (["--n", "2"], "MINE"),  # a folder of the user's own: never written into
    ],
)
def test_bad_input_is_one_line_before_any_work(tmp_path, capsys, args, message):
    from ptcore.cli import main

    (tmp_path / "nosim.toml").write_text('name = "nosim"\n[keypoints]\nmethod = "apriltag"\n')
    (tmp_path / "empty.toml").write_text(
        'name = "e"\nsimulator = "reshelving"\n[generate.scenes]\n"box.yaw_deg" = [10, -10]\n'
    )
    (tmp_path / "mine").mkdir()
    (tmp_path / "mine" / "stats.json").write_text("{}")
    args = [
        str(tmp_path / "nosim.toml") if a == "NOSIM" else str(tmp_path / "empty.toml") if a == "EMPTY" else a
        for a in args
    ]
    out = tmp_path / ("mine" if message == "MINE" else "DATASET")
    assert main(["generate", str(DEMO), "-o", str(out), *args, "--no-prefect"]) == 1
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and (message if message != "MINE" else "is not a pt generate dataset") in err, err
    if message == "MINE":
        assert sorted(p.name for p in out.iterdir()) == ["stats.json"] and (out / "stats.json").read_text() == "{}"
    else:
        assert not out.exists()


# holds the dataset folder's lock as a running pt generate does, says so, and waits to be killed
_HOLD = """
import sys, time
from ptcore.locks import folder_lock
with folder_lock(sys.argv[1], command="pt generate (2 into DATASET)"):
    print("held", flush=True)
    time.sleep(120)
"""


def test_a_second_generation_into_one_dataset_is_refused_and_a_killed_ones_lock_is_not(tmp_path, capsys):
    from ptcore.cli import main
    from ptcore.generate.run import GenerateSpec, plan

    out = tmp_path / "DATASET"
    holder = subprocess.Popen(
        [sys.executable, "-c", _HOLD, str(out)], cwd=REPO, stdout=subprocess.PIPE, text=True, start_new_session=True
    )
    try:
        assert holder.stdout.readline().strip() == "held"
        assert main(["generate", str(DEMO), "-o", str(out), "--n", "2", *SMALL]) == 1
        err = capsys.readouterr().err.strip()
        assert err.count("\n") == 0, err
        assert err.startswith(f"pt generate: error: {out}: in use by pt generate (2 into DATASET) (pid {holder.pid}")
        assert sorted(p.name for p in out.iterdir()) == [".pt-lock"]  # nothing written beside the holder's lock
        holder.kill()  # the lock file stays with the dead holder's pid; the kernel freed its flock
        holder.wait(timeout=30)
        p = plan(GenerateSpec(demos=[str(DEMO)], out=str(out), n=2))  # a stale lock file is not "a folder of yours"
        assert len(p.todo) == 2
    finally:
        if holder.poll() is None:
            holder.kill()
            holder.wait(timeout=30)


# ----------------------------------------------------------------------------- a run, read back, resumed


def _generate(out, n, *extra, timeout=600):
    env = dict(os.environ, MUJOCO_GL=os.environ.get("MUJOCO_GL", "egl"))
    return subprocess.run(
        [*PT, "generate", str(DEMO), "-o", str(out), "--n", str(n), *SMALL, *extra],
        cwd=REPO,
        env=env,
        capture_output=True,
        text=True,
        timeout=timeout,
    )


def test_generate_writes_reads_back_and_first_frames_are_fresh_renders(tmp_path):
    import h5py

    from ptcore.datasets import existing_episodes
    from ptcore.generate.episode import scene_params
    from ptcore.generate.run import scene_seed
    from ptcore.sim.observation import render_cameras
    from ptcore.sim.replay import task_model

    out = tmp_path / "DATASET"
    rrd = tmp_path / "g.rrd"
    r = _generate(out, 2, "--seed", "3", "--rerun", str(rrd))
    assert r.returncode == 0, r.stderr
    from ptcore.viz.rerun_log import rerun_executable

    assert subprocess.run([*rerun_executable(), "rrd", "verify", str(rrd)], capture_output=True).returncode == 0
    stats = json.loads((out / "stats.json").read_text())
    for key in (
        "attempts",
        "gated",
        "simulated",
        "successes",
        "success_rate",
        "failure_reasons",
        "wall_s",
        "episodes_per_hour",
        "seed",
    ):
        assert key in stats
    assert stats["attempts"] == 2 and stats["simulated"] == 2 and stats["seed"] == 3
    assert sum(stats["failure_reasons"].values()) == stats["attempts"] - stats["successes"]
    assert "gate_evaluation" in stats and stats["gate_evaluation"]["simulated"] == 2
    eps = existing_episodes(out)
    assert sorted(e.index for e in eps) == [0, 1]
    assert {e.seed for e in eps} == {scene_seed(3, 0), scene_seed(3, 1)}

    # the LeRobot side, read with pyarrow: fps, the cameras as video features, frames per episode
    import pyarrow.parquet as pq

    for split in {out if e.success else out / "failed" for e in eps}:
        info = json.loads((split / "lerobot" / "meta" / "info.json").read_text())
        assert info["codebase_version"] == "v3.0" and info["fps"] == 5
        assert {"observation.images.scene", "observation.images.hand", "observation.state", "action"} <= set(
            info["features"]
        )
        table = pq.read_table(next((split / "lerobot" / "data").rglob("*.parquet")))
        assert table.num_rows == info["total_frames"] and set(table["episode_index"].to_pylist()) == set(
            range(info["total_episodes"])
        )

    # every episode's first frame is a fresh render of its seed's scene at the recorded state
    task = tasks.resolve("reshelving")
    for e in eps:
        split = out if e.success else out / "failed"
        with h5py.File(split / "robomimic" / "dataset.hdf5", "r") as f:
            demo = f[f"data/demo_{e.dataset_index}"]
            state0 = demo["states"][0]
            frames = {c: demo[f"obs/{c}_image"][0] for c in ("scene", "hand")}
            assert demo.attrs["seed"] == e.seed
        model, data, robot = task_model("reshelving", scene_params(task, e.seed))
        data.qpos[:], data.qvel[:] = state0[: model.nq], state0[model.nq :]
        import mujoco

        mujoco.mj_forward(model, data)
        fresh = render_cameras(model, data, ("scene", "hand"), 32, depth=False)
        for c in ("scene", "hand"):
            diff = np.abs(fresh[c][0].astype(int) - frames[c].astype(int))
            # the same renderer, state and scene: equal up to a rounding level or two at a few pixels
            assert diff.max() <= 2 and np.mean(diff > 0) < 0.01, (c, diff.max(), np.mean(diff > 0))


def test_the_generate_section_on_the_command_line_gates_the_run(tmp_path):
    """--generate.gate_std changes what pt generate does: a threshold below any transported std gates every
    attempt before simulation, and it wins over --gate-std (a section flag wins over the named flag)."""
    out = tmp_path / "DATASET"
    gated = [a for a in SMALL if a != "--no-gate"] + ["--gate-std", "inf", "--generate.gate_std", "1e-9"]
    r = subprocess.run(
        [*PT, "generate", str(DEMO), "-o", str(out), "--n", "1", *gated],
        cwd=REPO,
        env=dict(os.environ, MUJOCO_GL=os.environ.get("MUJOCO_GL", "egl")),
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert r.returncode == 0, r.stderr
    stats = json.loads((out / "stats.json").read_text())
    assert stats["gate"]["std"] == 1e-9 and stats["gate"]["applied"] is True
    assert (stats["attempts"], stats["gated"], stats["simulated"]) == (1, 1, 0), stats
    row = json.loads((out / "generate.json").read_text())["attempts"]["0"]
    assert row["status"] == "gated", row


def test_killed_run_resumes_without_losing_or_duplicating(tmp_path):
    from ptcore.datasets import existing_episodes
    from ptcore.generate.run import scene_seed

    out = tmp_path / "DATASET"
    env = dict(os.environ, MUJOCO_GL=os.environ.get("MUJOCO_GL", "egl"))
    n = 5
    proc = subprocess.Popen(
        [
            *PT,
            "generate",
            str(DEMO),
            "-o",
            str(out),
            "--n",
            str(n),
            *SMALL,
            "--commit-every",
            "2",
            "--format",
            "robomimic,mcap",
        ],
        cwd=REPO,
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        start_new_session=True,
    )
    seen = 0
    deadline = time.time() + 300
    for line in proc.stdout:  # kill it after the third attempt: one commit of two is done, one attempt is not
        if "] " in line and "episode" in line:
            seen += 1
        if seen == 3 or time.time() > deadline:
            break
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait(timeout=60)
    assert seen == 3, "the run did not get to its third attempt"
    before = existing_episodes(out, ("robomimic", "mcap"))
    assert 2 <= len(before) < n
    r = _generate(out, n, "--format", "robomimic,mcap", "--commit-every", "2")
    assert r.returncode == 0, r.stderr
    assert f"{n - len(before)} of {n} attempt(s) to do" in r.stdout
    after = existing_episodes(out, ("robomimic", "mcap"))
    assert sorted(e.index for e in after) == list(range(n))  # none lost, none twice
    assert {e.seed for e in after} == {scene_seed(0, i) for i in range(n)}
    kept = {e.index: e.seed for e in before}
    assert all({e.index: e.seed for e in after}[i] == s for i, s in kept.items())
    stats = json.loads((out / "stats.json").read_text())
    assert stats["attempts"] == n and stats["simulated"] == n


def test_a_committed_episode_the_ledger_lost_is_kept_and_counted(tmp_path):
    """A kill between the writers' commit and the ledger's write leaves an episode in the dataset that
    generate.json does not name: the resume keeps it (not made again) and the ledger and statistics name it."""
    out = tmp_path / "DATASET"
    n = 2
    r = _generate(out, n, "--format", "mcap")
    assert r.returncode == 0, r.stderr
    ledger = json.loads((out / "generate.json").read_text())
    lost = ledger["attempts"].pop("1")
    (out / "generate.json").write_text(json.dumps(ledger))
    r = _generate(out, n, "--format", "mcap")
    assert r.returncode == 0, r.stderr
    assert f"0 of {n} attempt(s) to do" in r.stdout
    ledger = json.loads((out / "generate.json").read_text())
    assert sorted(ledger["attempts"]) == ["0", "1"]
    assert ledger["attempts"]["1"]["status"] == lost["status"]
    stats = json.loads((out / "stats.json").read_text())
    assert stats["attempts"] == n
