"""``pt keypoints EPISODE.mcap --method apriltag|grid|dino|points``: extract keypoints (in base) from an episode.

``pt keypoints suggest DEMO.mcap SCENE.mcap --budget K``: which keypoints to observe next
(:meth:`ptcore.PolicyTransport.suggest_keypoints`). ``suggest`` is a first positional word, not a file:
``pt keypoints EPISODE ...`` parses exactly as before (a file named ``suggest`` in the working folder
is still read as an episode)."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from ptcore import tasks
from ptcore.episodes import read_episode
from ptcore.keypoints import METHODS, default_method, extract, extract_pair
from ptcore.keypoints.dino import FACETS

NAME = "keypoints"
SUGGEST = "suggest"


def _floats(n: int, what: str):
    def parse(text: str):
        vals = [float(v) for v in text.replace(",", " ").split()]
        if len(vals) != n:
            raise argparse.ArgumentTypeError(f"{what}: expected {n} numbers, got {len(vals)}")
        return vals

    return parse


def _tag_size(text: str):
    """``0.056`` or ``0=0.056,1=0.04``."""
    try:
        if "=" not in text:
            return float(text)
        out = {}
        for item in text.replace(" ", ",").split(","):
            if item:
                k, v = item.split("=")
                out[str(int(k))] = float(v)
        return out
    except ValueError:
        raise argparse.ArgumentTypeError(f"--tag-size: {text!r} is not METRES or ID=METRES,ID=METRES") from None


def add_parser(subparsers):
    p = subparsers.add_parser(
        NAME,
        help="extract keypoints (AprilTags, gridded cloud, DINO matches, recorded points) from an episode; "
        "'pt keypoints suggest DEMO SCENE --budget K': which to observe next",
        description="Print the keypoints of EPISODE (ids, x y z in base) and optionally write them as JSON "
        "{ids, points, frame_id, source}. With --target, the keypoints of both episodes, paired "
        "(same count and order). See docs/keypoints.md. "
        "'pt keypoints suggest DEMO SCENE --budget K': the keypoints that most lower the transported "
        "policy's uncertainty (see pt keypoints suggest --help, docs/selection.md).",
    )
    p.add_argument("episode", type=Path, metavar="EPISODE.mcap")
    p.add_argument(
        "--method",
        choices=sorted(METHODS),
        default=None,
        help="extractor (default: the task's recipe, ptcore.tasks; else by what the episode observed)",
    )
    p.add_argument(
        "--task", metavar="NAME_OR_FILE.toml", help="the task whose keypoint recipe applies (default: the episode's)"
    )
    p.add_argument(
        "--profile", metavar="FILE.toml", help="recording profile: which topics hold what (docs/episodes.md)"
    )
    p.add_argument(
        "--target",
        type=Path,
        metavar="TARGET.mcap",
        help="second episode: extract both and pair them (required for dino)",
    )
    p.add_argument("--json", type=Path, metavar="FILE", help="write the (source) keypoints as JSON")
    p.add_argument("--target-json", type=Path, metavar="FILE", help="write the target keypoints as JSON")
    p.add_argument("--quiet", action="store_true", help="do not print the table")
    p.add_argument("--overwrite", action="store_true", help="replace --json / --target-json files that exist")
    _add_extractor_arguments(p)
    p.set_defaults(func=run)
    _add_suggest(p)
    return p


def _add_extractor_arguments(p) -> None:
    """The extractors' options, one group each (apriltag, grid, dino)."""
    g = p.add_argument_group("apriltag")
    g.add_argument(
        "--tag-size",
        type=_tag_size,
        metavar="METRES",
        help=(
            "edge of the black square (or ID=METRES,...); default: metadata tag_size, "
            "else the scene's ground-truth sizes"
        ),
    )
    g.add_argument(
        "--cube-side",
        type=float,
        default=None,
        metavar="METRES",
        help="side of the cube around each tag (default 0.05)",
    )
    g.add_argument("--center-only", action="store_true", default=None, help="only the tag centres (no cube corners)")
    g.add_argument("--min-tags", type=int, default=None, help="fewer tags (after pairing) is an error (default 1)")
    g.add_argument(
        "--frame", default=None, help="camera frame index, or 'all' to average each tag over every frame (default 0)"
    )
    g.add_argument(
        "--refine",
        choices=("ecc", "apriltag", "subpix", "contour", "none"),
        default=None,
        help="corner refinement (default ecc: the whole marker pattern aligned by an ECC homography)",
    )
    g = p.add_argument_group("grid")
    g.add_argument("--grid-size", type=int, default=None, metavar="N", help="N x N nodes (default 20)")
    g.add_argument(
        "--roi",
        type=_floats(12, "--roi"),
        metavar="'x0 y0 z0 ... x3 y3 z3'",
        help="4 ROI corners in base, c0 c1 c2 c3 around the region; c0->c1 runs along a grid row",
    )
    g.add_argument(
        "--box", type=_floats(6, "--box"), metavar="'xmin ymin zmin xmax ymax zmax'", help="axis-aligned crop in base"
    )
    g.add_argument("--smoothing", type=float, default=None, help="smoothing kernel width in grid spacings (default 1)")
    g.add_argument("--min-points", type=int, default=None, help="fewest cloud points accepted (default N*N)")
    g.add_argument(
        "--axis",
        choices=("plane", "z"),
        default=None,
        help="grid in the ROI/cloud plane with heights along its normal (default), or in base x-y with z heights",
    )
    g.add_argument("--cloud", default=None, help="/scene/points message index or 'all' (grid, points; default 0)")
    g = p.add_argument_group("dino")
    g.add_argument(
        "--dino-weights",
        type=Path,
        metavar="FILE",
        help="DINOv2 checkpoint (.pth / .safetensors), e.g. dinov2_vits14_pretrain.pth",
    )
    g.add_argument("--saliency-threshold", type=float, default=None, help="minimum normalised saliency (default 0.2)")
    g.add_argument("--max-count", type=int, default=None, help="at most this many matches (default 7)")
    g.add_argument(
        "--load-size", type=int, default=None, help="shorter image side fed to the ViT, pixels (default 224)"
    )
    g.add_argument("--stride", type=int, default=None, help="patch stride (default: the patch size)")
    g.add_argument("--layer", type=int, default=None, help="ViT block whose features are used (default -1 = last)")
    g.add_argument(
        "--facet",
        choices=FACETS,
        default=None,
        help="(default key; token = the block's output, normed_token = DINOv2's x_norm_patchtokens)",
    )


def _add_suggest(p) -> None:
    """``suggest`` as a first positional word: a parser of its own, dispatched to before ``EPISODE`` is read."""
    sp = type(p)(
        prog=f"{p.prog} {SUGGEST}",
        description=(
            "Fit the map on START well-spread keypoints of the pair (as if only those had been observed in the "
            "scene), then choose the BUDGET other keypoints that most lower the map's expected uncertainty along "
            "the demonstration's positions, greedily, the map's hyperparameters fixed. Prints the order (ids) "
            "and the expected std after each addition. See docs/selection.md."
        ),
    )
    sp.add_argument("demo", type=Path, metavar="DEMO.mcap", help="demonstration episode")
    sp.add_argument("scene", type=Path, metavar="SCENE.mcap", help="scene episode")
    sp.add_argument("--budget", type=int, required=True, metavar="K", help="how many keypoints to choose")
    sp.add_argument(
        "--start",
        type=int,
        default=16,
        metavar="N",
        help="keypoints observed already: the N best spread of the pair (farthest points; default 16)",
    )
    sp.add_argument(
        "--observed",
        default=None,
        metavar="ID,ID,...",
        help="the ids of the keypoints observed already (instead of --start)",
    )
    sp.add_argument(
        "--criterion",
        choices=("position", "jacobian"),
        default="position",
        help="lower the transported positions' variance (default) or the Jacobian's (orientation, "
        "stiffness and damping follow J)",
    )
    sp.add_argument(
        "--gamma-uncertainty",
        action="store_true",
        help="also count how much the map's affine part gamma would still move (its parameters as the GP's "
        "linear mean with a vague prior): spreads the keypoints to pin gamma down too (criterion position)",
    )
    sp.add_argument("--task", metavar="NAME_OR_FILE.toml", help="the task whose keypoint recipe and map apply")
    sp.add_argument(
        "--profile", metavar="FILE.toml", help="recording profile: which topics hold what (docs/episodes.md)"
    )
    sp.add_argument("--keypoints", default="auto", help="keypoint extractor (default auto: the task's recipe)")
    sp.add_argument(
        "--keypoint-option", "-K", action="append", default=[], metavar="KEY=VALUE", help="extractor option"
    )
    sp.add_argument("--method", default=None, help="transport map: gp or auto (default: the task's)")
    sp.add_argument("--map-option", "-M", action="append", default=[], metavar="KEY=VALUE", help="map option")
    sp.add_argument("--json", type=Path, metavar="FILE", help="write the suggestion as JSON")
    sp.add_argument(
        "--rerun",
        type=Path,
        metavar="FILE.rrd",
        help="write a Rerun view: candidates coloured by their expected reduction, the chosen ones "
        "numbered, the std band before and after",
    )
    sp.add_argument("--quiet", action="store_true", help="do not print the table")
    sp.add_argument("--overwrite", action="store_true", help="replace --json / --rerun files that exist")
    sp.set_defaults(func=run_suggest)
    base = type(p)

    class _KeypointsParser(base):
        def parse_known_args(self, args=None, namespace=None):
            args = list(sys.argv[1:] if args is None else args)
            if args and args[0] == SUGGEST and not Path(SUGGEST).exists():
                return sp.parse_known_args(args[1:], namespace)
            return super().parse_known_args(args, namespace)

    p.__class__ = _KeypointsParser


def _index(text: str):
    return "all" if str(text) == "all" else int(text)


# config field <- flag (only the flags given override the recipe; unset ones keep the config's defaults)
_FLAGS = {
    "apriltag": {
        "tag_size": "tag_size",
        "cube_side": "cube_side",
        "center_only": "center_only",
        "min_tags": "min_tags",
        "frame": "frame",
        "refine": "refine",
    },
    "grid": {
        "n": "grid_size",
        "roi": "roi",
        "box": "box",
        "smoothing": "smoothing",
        "min_points": "min_points",
        "cloud": "cloud",
        "axis": "axis",
    },
    "points": {"cloud": "cloud"},
    "dino": {
        "weights": "dino_weights",
        "load_size": "load_size",
        "stride": "stride",
        "layer": "layer",
        "facet": "facet",
        "threshold": "saliency_threshold",
        "max_count": "max_count",
    },
}


def _flag_value(field: str, value):
    if field in ("frame", "cloud"):
        return _index(value)
    if field == "roi":
        return np.asarray(value).reshape(4, 3)
    if field == "box":
        return (value[:3], value[3:])
    return value


def _config(method: str, args, task_opts: dict):
    opts = dict(task_opts)
    given = {f: _flag_value(f, getattr(args, a)) for f, a in _FLAGS[method].items() if getattr(args, a) is not None}
    if method == "apriltag" and given.get("center_only"):
        # the tag centres only: the task's segment points (dressing) are dropped too
        opts.pop("chain", None)
        opts.pop("chain_points", None)
    return METHODS[method](**{**opts, **given})


def _write_json(outputs, path: Path, kp, episode_path, option: str) -> None:
    data = kp.to_json()
    data["episode"] = str(episode_path)
    with outputs.file(path, option=option) as tmp:
        tmp.write_text(json.dumps(data, indent=1) + "\n")


def _print(kp, title: str) -> None:
    print(f"# {title}: {len(kp)} keypoints ({kp.source}, frame {kp.frame_id})")
    print(f"{'id':>8}  {'x':>10} {'y':>10} {'z':>10}")
    for i, p in zip(kp.ids, kp.points, strict=False):
        print(f"{str(i):>8}  {p[0]:10.5f} {p[1]:10.5f} {p[2]:10.5f}")


def _read(path, profile):
    return read_episode(path, profile=profile) if profile else read_episode(path)


def _recipe(episode, args) -> tuple[str, dict]:
    """(method, options): the task's recipe (``--task`` or the episode's own task) for the method."""
    task = tasks.resolve(args.task, episode.task)
    recipe = task.keypoints
    if args.method:
        return args.method, dict(recipe.options) if recipe.method == args.method else {}
    if recipe.method in METHODS:
        return recipe.method, dict(recipe.options)
    return default_method(episode)


def run(args) -> int:
    from ptcore.commands._outputs import guard, run_inputs

    profile = str(Path(args.profile).resolve()) if args.profile else None
    outputs = guard(
        [args.episode, args.target, *run_inputs(args)],
        [(args.json, "file", "--json"), (args.target_json, "file", "--target-json")],
        args.overwrite,
    )
    source = _read(args.episode, profile)
    method, task_opts = _recipe(source, args)
    if method == "dino" and args.target is None:
        raise ValueError("--method dino needs --target TARGET.mcap (DINO keypoints are matches between two images)")
    if args.target_json and args.target is None:
        raise ValueError("--target-json needs --target TARGET.mcap")
    config = _config(method, args, task_opts)
    if args.target is not None:
        target = _read(args.target, profile)
        a, b = extract_pair(source, target, method, config)
        if not args.quiet:
            _print(a, str(args.episode))
            print()
            _print(b, str(args.target))
        with outputs.all_or_nothing():  # both files or neither
            if args.json:
                _write_json(outputs, args.json, a, args.episode, "--json")
            if args.target_json:
                _write_json(outputs, args.target_json, b, args.target, "--target-json")
        return 0
    kp = extract(source, method, config)
    if not args.quiet:
        _print(kp, str(args.episode))
    if args.json:
        _write_json(outputs, args.json, kp, args.episode, "--json")
    return 0


def run_suggest(args) -> int:
    """``pt keypoints suggest DEMO SCENE --budget K``."""
    from ptcore import tasks
    from ptcore.commands._outputs import guard, run_inputs
    from ptcore.commands._pipeline_args import _kv
    from ptcore.pipeline import PipelineConfig, stages

    for path in (args.demo, args.scene):
        if not path.exists():
            raise FileNotFoundError(f"{path}: no such episode file")
    if args.budget < 1:
        raise ValueError(f"--budget: expected an integer >= 1, got {args.budget}")
    if args.observed is None and args.start < 1:
        raise ValueError(f"--start: expected an integer >= 1, got {args.start}")
    outputs = guard(
        [args.demo, args.scene, *run_inputs(args)],
        [(args.json, "file", "--json"), (args.rerun, "file", "--rerun")],
        args.overwrite,
    )
    config = PipelineConfig(
        keypoints=args.keypoints,
        keypoint_options=dict(_kv(t) for t in args.keypoint_option),
        method=args.method,
        map_options=dict(_kv(t) for t in args.map_option),
        task=args.task,
        profile=str(Path(args.profile).resolve()) if args.profile else None,
    )
    d_ep, s_ep = stages.ingest(args.demo, config), stages.ingest(args.scene, config)
    task = tasks.resolve(config.task, d_ep.task if d_ep.task not in ("", tasks.UNKNOWN) else s_ep.task)
    config = config.for_task(task)
    if d_ep.positions is None:
        raise ValueError(f"{args.demo}: /ee/pose: the demonstration has no positions to lower the uncertainty along")
    paired = stages.pair(stages.keypoints(d_ep, config, task), stages.keypoints(s_ep, config, task), config)
    S, T, ids = paired.source.points, paired.target.points, list(paired.source.ids)
    start = _observed(args, S, ids)
    rest = np.setdiff1d(np.arange(len(S)), start)
    if args.budget > len(rest):
        raise ValueError(f"--budget: {args.budget} keypoints asked for, but there are only {len(rest)} candidates")
    tp, out = _suggestion(args, config, S, T, start, rest, d_ep.positions)
    chosen = [ids[rest[i]] for i in out.order]
    unit, scale = (" mm", 1e3) if args.criterion == "position" else ("", 1.0)
    if not args.quiet:
        print(
            f"# {len(start)} keypoints observed, {len(rest)} candidates, {len(d_ep.positions)} demonstration "
            f"positions; criterion {args.criterion}, expected RMS std {scale * out.std[0]:.4g}{unit} before"
        )
        _print_chosen(chosen, out, scale, unit)
    if args.json:
        data = {
            "demo": str(args.demo),
            "scene": str(args.scene),
            "task": task.name,
            **_suggestion_json(args, tp, out, ids, start, rest, chosen),
        }
        with outputs.file(args.json, option="--json") as tmp:
            tmp.write_text(json.dumps(_jsonable(data), indent=1) + "\n")
    if args.rerun:
        from ptcore.viz.rerun_log import RerunSink, recording
        from ptcore.viz.suggestion import log_suggestion

        with recording(RerunSink.from_args(path=args.rerun)) as rec:
            log_suggestion(
                rec, out, S[rest], S[start], d_ep.positions, unit="mm" if args.criterion == "position" else ""
            )
    return 0


def _suggestion(args, config, S, T, start, rest, along):
    """(the map fitted on the observed keypoints, its suggestion of ``--budget`` more among the rest)."""
    from ptcore.transport import PolicyTransport

    mc = config.map_config()
    tp = PolicyTransport(
        method=mc["method"], scale=mc["scale"], rotation=mc["rotation"], seed=mc["seed"], **mc["options"]
    ).fit(S[start], T[start])
    try:
        out = tp.suggest_keypoints(
            S[rest], args.budget, along=along, criterion=args.criterion, gamma_uncertainty=args.gamma_uncertainty
        )
    except ValueError as exc:
        if str(exc).startswith("method:"):
            raise ValueError(f"--method: {str(exc)[len('method: ') :]}") from None
        if str(exc).startswith("gamma_uncertainty:"):
            raise ValueError(f"--gamma-uncertainty: {str(exc)[len('gamma_uncertainty: ') :]}") from None
        raise
    return tp, out


def _suggestion_json(args, tp, out, ids, start, rest, chosen) -> dict:
    """The suggestion's keys of ``--json`` (after demo, scene and task)."""
    return {
        "criterion": args.criterion,
        "gamma_uncertainty": out.gamma_uncertainty,
        "observed": [ids[i] for i in start],
        "chosen": chosen,
        "points": out.points.tolist(),
        "expected_std": out.std.tolist(),
        "expected_std_unit": "m" if args.criterion == "position" else "1",
        "candidates": [ids[i] for i in rest],
        "gain": out.gain.tolist(),
        "lengthscale": _lengthscale(tp),
    }


def _observed(args, S: np.ndarray, ids: list) -> np.ndarray:
    """The indices of the keypoints observed already: ``--observed`` ids, else ``--start`` spread ones."""
    from ptcore.maps.selection import farthest_points

    if args.observed is not None:
        names = [v.strip() for v in args.observed.split(",") if v.strip()]
        by_id = {str(i): j for j, i in enumerate(ids)}
        missing = [v for v in names if v not in by_id]
        if missing or not names:
            raise ValueError(
                f"--observed: {', '.join(missing) or 'no ids'}: not keypoint ids of the pair "
                f"({len(ids)} keypoints, ids {ids[0]} .. {ids[-1]})"
            )
        return np.array(sorted({by_id[v] for v in names}))
    if args.start >= len(S):
        raise ValueError(f"--start: {args.start} keypoints observed leaves no candidates (the pair has {len(S)})")
    return farthest_points(S, args.start)


def _print_chosen(chosen: list, out, scale: float, unit: str) -> None:
    print(f"{'#':>3}  {'id':>8}  {'x':>9} {'y':>9} {'z':>9}  {'expected std':>12}")
    for i, (kid, p) in enumerate(zip(chosen, out.points, strict=False)):
        print(f"{i + 1:>3}  {str(kid):>8}  {p[0]:9.4f} {p[1]:9.4f} {p[2]:9.4f}  {scale * out.std[i + 1]:10.4g}{unit}")


def _lengthscale(tp) -> list[float]:
    from ptcore.maps.selection import exact_gp

    return exact_gp(tp.residual_).lengthscale_.tolist()


def _jsonable(v):
    from ptcore.io import jsonable

    return jsonable(v)
