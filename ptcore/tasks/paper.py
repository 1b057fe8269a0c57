"""The authors' configurations of the two tag tasks, as task variants (``--task reshelving-paper``).

They reproduce the plans in the public robot data (docs/benchmarks.md): no rotation in gamma, the
authors' kernels (:data:`ptcore.transport.PRESETS`), and their keypoints: reshelving each tag's
centre + 12 points of a square of twice its side (``recipe="paper"``), dressing the tag centres.
They replay in the same simulated scenes as the tasks they vary.
"""

from ptcore.configs import KeypointConfig, MapConfig
from ptcore.tasks import dressing, reshelving
from ptcore.tasks.registry import register
from ptcore.tasks.task import Task
from ptcore.transport import preset


def _variant(base: Task, name: str, preset_name: str, keypoint_options: dict) -> Task:
    t = preset(preset_name)["transport"]
    method, scale, rotation = t.pop("method"), t.pop("scale"), t.pop("rotation")
    return register(
        Task(
            name=name,
            description=f"{base.description} The authors' configuration (preset {preset_name!r}).",
            keypoints=KeypointConfig("apriltag", keypoint_options),
            map=MapConfig(
                method,
                scale=scale,
                rotation=rotation,
                options={k: list(v) if isinstance(v, tuple) else v for k, v in t.items()},
            ),
            policy=base.policy,
            replay=base.replay,
            simulator=base.simulator,
            generate=base.generate,
        )
    )


RESHELVING = _variant(
    reshelving.TASK, "reshelving-paper", "paper-reshelving", {"recipe": "paper", "square_factor": 2.0}
)
DRESSING = _variant(dressing.TASK, "dressing-paper", "paper-dressing", {"center_only": True})
