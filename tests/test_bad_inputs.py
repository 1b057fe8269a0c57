"""A corpus of bad inputs and clumsy calls over every `pt` command.

Each case runs the command in-process (``ptcore.cli.main``) on copies of the sample episodes and
asserts: a non-zero exit, exactly one error line on stderr that names the file or option at fault,
no traceback, no new file anywhere under the work folder, and every input byte-identical.
"""

from __future__ import annotations

import hashlib
import io
import json
import shutil
from collections.abc import Callable
from contextlib import redirect_stderr, redirect_stdout
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pytest

from ptcore import cli

DATA = Path(__file__).resolve().parents[1] / "data"


@dataclass
class Case:
    id: str
    argv: Callable[[dict], list[str]]  # paths -> argv
    names: Callable[[dict], list[str]]  # substrings the error line must contain (any one)
    setup: Callable[[dict], None] | None = None  # make extra inputs / outputs before the run
    env: dict = field(default_factory=dict)
    report: bool = False  # pt episode validate: the verdict is its report on stdout


def _corrupt_digit(p: dict) -> None:
    """An uncompressed copy of the demonstration with one digit changed inside a pose message."""
    from ptcore.episodes import read_episode, write_episode

    out = p["work"] / "in" / "plain.mcap"
    write_episode(out, read_episode(p["demo"]), compression="none")
    raw = bytearray(out.read_bytes())
    at = raw.find(b'"position":{"x":')
    k = at + len(b'"position":{"x":') + 2
    while not chr(raw[k]).isdigit():
        k += 1
    raw[k] = ord("7") if raw[k] != ord("7") else ord("3")
    out.write_bytes(bytes(raw))
    p["plain"] = out


def _pose_without(field_path: tuple[str, ...]):
    def setup(p: dict) -> None:
        from mcap.reader import make_reader
        from mcap.writer import Writer

        src = p["demo"]
        out = p["work"] / "in" / f"no_{'_'.join(field_path)}.mcap"
        with open(src, "rb") as f, open(out, "wb") as g:
            reader = make_reader(f)
            w = Writer(g)
            w.start()
            schemas, channels = {}, {}
            summary = reader.get_summary()
            for sid, s in summary.schemas.items():
                schemas[sid] = w.register_schema(s.name, s.encoding, s.data)
            for cid, c in summary.channels.items():
                channels[cid] = w.register_channel(c.topic, c.message_encoding, schemas.get(c.schema_id, 0))
            n_pose = 0
            for _schema, channel, msg in reader.iter_messages():
                data = msg.data
                if channel.topic == "/ee/pose":
                    n_pose += 1
                    if n_pose == 5:
                        m = json.loads(data)
                        node = m
                        for k in field_path[:-1]:
                            node = node[k]
                        del node[field_path[-1]]
                        data = json.dumps(m).encode()
                w.add_message(channels[channel.id], msg.log_time, data, msg.publish_time, msg.sequence)
            for rec in reader.iter_metadata():
                w.add_metadata(rec.name, rec.metadata)
            w.finish()
        p["broken"] = out

    return setup


def _collinear_cloud(p: dict) -> None:
    from ptcore.episodes import read_episode, write_episode

    ep = read_episode(DATA / "cleaning" / "scene_0.mcap")
    pc = ep.point_clouds[0]
    t = np.linspace(0.0, 1.0, len(pc.points))[:, None]
    pc.points = (np.array([0.4, 0.0, 0.1]) + t * np.array([0.3, 0.2, 0.0])).astype(pc.points.dtype)
    ep.path = None
    p["collinear"] = write_episode(p["work"] / "in" / "collinear.mcap", ep)


def _asymmetric_stiffness(p: dict) -> None:
    from ptcore.episodes import read_episode, write_episode

    ep = read_episode(p["demo"])
    K = np.array(ep.stiffness, copy=True)
    K[:, 0, 1] += 500.0
    ep.stiffness = K
    ep.path = None
    try:
        p["asym"] = write_episode(p["work"] / "in" / "asym.mcap", ep)
    except ValueError:  # the writer already refuses it: write it by hand through the validator-free path
        pytest.skip("the episode writer refuses a non-symmetric stiffness itself")


def _existing(name: str, content: bytes = b"earlier"):
    def setup(p: dict) -> None:
        f = p["work"] / "out" / name
        f.write_bytes(content)
        p[name] = f

    return setup


def _folder(name: str):
    def setup(p: dict) -> None:
        (p["work"] / "out" / name).mkdir()
        p[name] = p["work"] / "out" / name

    return setup


def _s(x) -> str:
    return str(x)


G = ["generalize"]
NOP = ["--no-prefect", "--cache", "none"]

CASES = [
    # ---------------------------------------------------------------- inputs never overwritten
    Case(
        "generalize --json onto the demonstration",
        lambda p: G + [_s(p["demo"]), _s(p["scene"]), "-o", _s(p["out"] / "o.mcap"), "--json", _s(p["demo"])] + NOP,
        lambda p: [p["demo"].name],
    ),
    Case(
        "generalize --rerun onto the demonstration",
        lambda p: G + [_s(p["demo"]), _s(p["scene"]), "-o", _s(p["out"] / "o.mcap"), "--rerun", _s(p["demo"])] + NOP,
        lambda p: [p["demo"].name],
    ),
    Case(
        "generalize -o onto the scene with --overwrite",
        lambda p: G + [_s(p["demo"]), _s(p["scene"]), "-o", _s(p["scene"]), "--overwrite"] + NOP,
        lambda p: [p["scene"].name],
    ),
    Case(
        "generalize -o an existing file without --overwrite",
        lambda p: G + [_s(p["demo"]), _s(p["scene"]), "-o", _s(p["o.mcap"])] + NOP,
        lambda p: ["o.mcap"],
        setup=_existing("o.mcap"),
    ),
    Case(
        "generalize --rerun over an earlier recording without --overwrite",
        lambda p: G + [_s(p["demo"]), _s(p["scene"]), "-o", _s(p["out"] / "o.mcap"), "--rerun", _s(p["r.rrd"])] + NOP,
        lambda p: ["r.rrd"],
        setup=_existing("r.rrd"),
    ),
    Case(
        "generalize --json the same path as -o",
        lambda p: (
            G + [_s(p["demo"]), _s(p["scene"]), "-o", _s(p["out"] / "o.mcap"), "--json", _s(p["out"] / "o.mcap")] + NOP
        ),
        lambda p: ["o.mcap"],
    ),
    Case(
        "keypoints --json onto the episode",
        lambda p: ["keypoints", _s(p["scene"]), "--json", _s(p["scene"]), "--quiet"],
        lambda p: [p["scene"].name],
    ),
    Case(
        "keypoints --target-json onto the demonstration",
        lambda p: ["keypoints", _s(p["demo"]), "--target", _s(p["scene"]), "--target-json", _s(p["demo"]), "--quiet"],
        lambda p: [p["demo"].name],
    ),
    Case(
        "replay --json onto the demonstration",
        lambda p: ["replay", _s(p["demo"]), _s(p["scene"]), "--json", _s(p["demo"])],
        lambda p: [p["demo"].name],
    ),
    Case(
        "replay --trajectory onto the scene",
        lambda p: ["replay", _s(p["demo"]), _s(p["scene"]), "--trajectory", _s(p["scene"])],
        lambda p: [p["scene"].name],
    ),
    Case(
        "replay --json over an earlier result without --overwrite",
        lambda p: ["replay", _s(p["demo"]), _s(p["scene"]), "--json", _s(p["m.json"])],
        lambda p: ["m.json"],
        setup=_existing("m.json"),
    ),
    Case(
        "batch --rerun onto the demonstration",
        lambda p: [
            "batch",
            _s(p["demo"]),
            "--scenes",
            _s(p["scene"]),
            "-o",
            _s(p["out"] / "b"),
            "--rerun",
            _s(p["demo"]),
            "--cache",
            "none",
        ],
        lambda p: [p["demo"].name],
    ),
    # ---------------------------------------------------------------- one line, not a traceback
    Case(
        "generalize -o a folder with --overwrite",
        lambda p: G + [_s(p["demo"]), _s(p["scene"]), "-o", _s(p["dir"]), "--overwrite"] + NOP,
        lambda p: ["dir"],
        setup=_folder("dir"),
    ),
    Case(
        "batch -o an existing file",
        lambda p: ["batch", _s(p["demo"]), "--scenes", _s(p["scene"]), "-o", _s(p["f.txt"]), "--cache", "none"],
        lambda p: ["f.txt"],
        setup=_existing("f.txt"),
    ),
    Case(
        "generalize -o inside a file",
        lambda p: G + [_s(p["demo"]), _s(p["scene"]), "-o", _s(p["f.txt"] / "o.mcap")] + NOP,
        lambda p: ["f.txt"],
        setup=_existing("f.txt"),
    ),
    Case(
        "unknown map option",
        lambda p: G + [_s(p["demo"]), _s(p["scene"]), "-o", _s(p["out"] / "o.mcap"), "-M", "bogus=1"] + NOP,
        lambda p: ["bogus"],
    ),
    Case(
        "unknown keypoint option",
        lambda p: G + [_s(p["demo"]), _s(p["scene"]), "-o", _s(p["out"] / "o.mcap"), "-K", "bogus=1"] + NOP,
        lambda p: ["bogus"],
    ),
    Case(
        "ill-typed map option",
        lambda p: G + [_s(p["demo"]), _s(p["scene"]), "-o", _s(p["out"] / "o.mcap"), "-M", "lengthscale=abc"] + NOP,
        lambda p: ["lengthscale"],
    ),
    Case(
        "unknown map method",
        lambda p: G + [_s(p["demo"]), _s(p["scene"]), "-o", _s(p["out"] / "o.mcap"), "--method", "nope"] + NOP,
        lambda p: ["nope"],
    ),
    Case(
        "--spawn without a viewer on PATH",
        lambda p: G + [_s(p["demo"]), _s(p["scene"]), "-o", _s(p["out"] / "o.mcap"), "--spawn"] + NOP,
        lambda p: ["spawn", "viewer", "rerun"],
        env={"PATH": "/nonexistent"},
    ),
    Case(
        "--connect with no viewer listening",
        lambda p: (
            G
            + [
                _s(p["demo"]),
                _s(p["scene"]),
                "-o",
                _s(p["out"] / "o.mcap"),
                "--connect",
                "rerun+http://127.0.0.1:9/proxy",
            ]
            + NOP
        ),
        lambda p: ["127.0.0.1:9", "connect"],
    ),
    Case(
        "missing demonstration file",
        lambda p: G + [_s(p["work"] / "in" / "nope.mcap"), _s(p["scene"]), "-o", _s(p["out"] / "o.mcap")] + NOP,
        lambda p: ["nope.mcap"],
    ),
    # ---------------------------------------------------------------- errors that say where
    Case(
        "negative --duration",
        lambda p: ["replay", _s(p["demo"]), _s(p["scene"]), "--duration", "-1"],
        lambda p: ["--duration"],
    ),
    Case(
        "negative tag size",
        lambda p: ["keypoints", _s(p["scene"]), "--tag-size", "-0.05", "--quiet"],
        lambda p: ["tag"],
    ),
    Case(
        "degenerate grid ROI",
        lambda p: [
            "keypoints",
            _s(DATA / "cleaning" / "scene_0.mcap"),
            "--method",
            "grid",
            "--quiet",
            "--roi",
            "0.5 0 0.1 0.5 0 0.1 0.5 0 0.1 0.5 0 0.1",
        ],
        lambda p: ["--roi", "roi", "ROI"],
    ),
    Case(
        "non-symmetric stiffness in the demonstration",
        lambda p: G + [_s(p["asym"]), _s(p["scene"]), "-o", _s(p["out"] / "o.mcap")] + NOP,
        lambda p: ["asym.mcap"],
        setup=_asymmetric_stiffness,
    ),
    # ---------------------------------------------------------------- corrupt data never read silently
    Case(
        "a digit changed inside an uncompressed chunk (validate)",
        lambda p: ["episode", "validate", _s(p["plain"])],
        lambda p: ["plain.mcap"],
        setup=_corrupt_digit,
        report=True,
    ),
    Case(
        "a digit changed inside an uncompressed chunk (generalize)",
        lambda p: G + [_s(p["plain"]), _s(p["scene"]), "-o", _s(p["out"] / "o.mcap")] + NOP,
        lambda p: ["plain.mcap"],
        setup=_corrupt_digit,
    ),
    Case(
        "pose message without position (validate)",
        lambda p: ["episode", "validate", _s(p["broken"])],
        lambda p: ["position"],
        setup=_pose_without(("pose", "position")),
        report=True,
    ),
    Case(
        "pose message without position.z (generalize)",
        lambda p: G + [_s(p["broken"]), _s(p["scene"]), "-o", _s(p["out"] / "o.mcap")] + NOP,
        lambda p: ["z"],
        setup=_pose_without(("pose", "position", "z")),
    ),
    Case(
        "pose message without orientation (validate)",
        lambda p: ["episode", "validate", _s(p["broken"])],
        lambda p: ["orientation"],
        setup=_pose_without(("pose", "orientation")),
        report=True,
    ),
    Case(
        "collinear cloud through grid extraction",
        lambda p: ["keypoints", _s(p["collinear"]), "--method", "grid", "--quiet"],
        lambda p: ["collinear", "degenerate"],
        setup=_collinear_cloud,
    ),
    # ---------------------------------------------------------------- unbounded work
    Case(
        "recorded points of raw clouds of different sizes",
        lambda p: (
            G
            + [
                _s(DATA / "cleaning" / "demonstration.mcap"),
                _s(DATA / "cleaning" / "scene_0.mcap"),
                "-o",
                _s(p["out"] / "o.mcap"),
                "--keypoints",
                "points",
            ]
            + NOP
        ),
        lambda p: ["scene_0.mcap"],
    ),
    # ---------------------------------------------------------------- silent no-ops
    Case(
        "--scenes glob that matches nothing",
        lambda p: [
            "batch",
            _s(p["demo"]),
            "--scenes",
            _s(p["work"] / "in" / "nomatch*.mcap"),
            "-o",
            _s(p["out"] / "b"),
            "--cache",
            "none",
            "--no-rerun",
        ],
        lambda p: ["nomatch"],
    ),
]


def _snapshot(root: Path) -> dict[str, str]:
    return {
        str(f.relative_to(root)): hashlib.sha256(f.read_bytes()).hexdigest()
        for f in sorted(root.rglob("*"))
        if f.is_file()
    }


@pytest.fixture
def paths(tmp_path):
    work = tmp_path / "work"
    (work / "in").mkdir(parents=True)
    (work / "out").mkdir()
    demo = work / "in" / "demonstration.mcap"
    scene = work / "in" / "scene_0.mcap"
    shutil.copy(DATA / "reshelving" / "demonstration.mcap", demo)
    shutil.copy(DATA / "reshelving" / "scene_0.mcap", scene)
    return {"work": work, "demo": demo, "scene": scene, "out": work / "out"}


def _run(argv: list[str]) -> tuple[int, str, str]:
    err, out = io.StringIO(), io.StringIO()
    with redirect_stderr(err), redirect_stdout(out):
        try:
            rc = cli.main(argv)
        except SystemExit as exc:  # argparse
            rc = exc.code if isinstance(exc.code, int) else 2
    return rc, out.getvalue(), err.getvalue()


@pytest.mark.parametrize("case", CASES, ids=[c.id for c in CASES])
def test_bad_input(case: Case, paths, monkeypatch):
    if case.setup is not None:
        case.setup(paths)
    for k, v in case.env.items():
        monkeypatch.setenv(k, v)
    monkeypatch.chdir(paths["work"])
    before = _snapshot(paths["work"])
    rc, out, err = _run(case.argv(paths))
    lines = [ln for ln in err.splitlines() if ln.strip() and not _is_warning(ln)]
    assert rc != 0, f"exit 0; stderr: {err!r}"
    assert "Traceback" not in err + out, err
    if case.report:  # the report names the file INVALID and, on the next line, what is wrong
        verdict = [ln for ln in out.splitlines() if "INVALID" in ln]
        assert len(verdict) == 1, out
        assert any(n in out for n in case.names(paths)), f"the report does not name {case.names(paths)}: {out!r}"
    else:
        assert len(lines) == 1, f"expected one error line, got {len(lines)}: {err!r}"
        assert any(n in lines[0] for n in case.names(paths)), (
            f"the error does not name {case.names(paths)}: {lines[0]!r}"
        )
    after = _snapshot(paths["work"])
    assert {k: v for k, v in after.items() if k in before} == before, "an input or earlier output changed"
    assert sorted(set(after) - set(before)) == [], "a new file was left behind"


def _is_warning(line: str) -> bool:
    # Python warnings (UserWarning lines and their source line) are not the error line
    return "Warning:" in line or line.startswith("  ")


def test_corpus_covers_every_command():
    commands = {
        c.argv(
            {
                k: Path("x")
                for k in (
                    "work",
                    "demo",
                    "scene",
                    "out",
                    "plain",
                    "broken",
                    "collinear",
                    "asym",
                    "o.mcap",
                    "r.rrd",
                    "m.json",
                    "dir",
                    "f.txt",
                )
            }
        )[0]
        for c in CASES
    }
    assert {"generalize", "batch", "replay", "keypoints", "episode"} <= commands
    assert len(CASES) >= 30


def test_tags_with_no_common_id_name_both_files():
    from ptcore.pipeline.keypoints import pair_keypoints
    from ptcore.types import Keypoints

    a = Keypoints(ids=["1", "1/c0"], points=np.zeros((2, 3)))
    b = Keypoints(ids=["2", "2/c0"], points=np.ones((2, 3)))
    with (
        pytest.warns(UserWarning),
        pytest.raises(ValueError, match=r"^scene.mcap: 0 tag\(s\) common.*demonstration demo.mcap"),
    ):
        pair_keypoints(a, b, "apriltag", names=("demo.mcap", "scene.mcap"))
