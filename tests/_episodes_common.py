"""A fully populated Episode for the episode tests."""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from ptcore.episodes import CameraFrame, Episode, PointCloud
from ptcore.types import Keypoints


def make_episode(m: int = 41, with_camera: bool = True) -> Episode:
    rng = np.random.default_rng(0)
    t = 0.1 + np.arange(m) * 0.05
    pos = np.column_stack([0.5 + 0.1 * np.sin(t), 0.2 * t, 0.3 + 0.01 * t**2])
    q = Rotation.from_euler("ZX", np.column_stack([0.3 * t, np.full(m, np.pi)])).as_quat()
    K3 = rng.uniform(100, 900, (m, 3, 3))
    stiffness = K3 @ np.transpose(K3, (0, 2, 1)) / 1000
    K = np.array([[927.05, 0, 511.5], [0, 927.05, 383.5], [0, 0, 1]])
    T = np.eye(4)
    T[:3, :3] = Rotation.from_euler("xyz", [2.2, 0.1, 1.5]).as_matrix()
    T[:3, 3] = [1.1, 0.05, 0.7]
    cams = []
    if with_camera:
        cams = [
            CameraFrame(
                stamp=0.0,
                color=rng.integers(0, 256, (24, 32, 3), dtype=np.uint8),
                depth=rng.uniform(0.5, 2, (24, 32)).astype(np.float32),
                K=K,
                distortion=np.array([0.01, -0.02, 0.0, 0.0, 0.003]),
                T_base_camera=T,
            )
        ]
    return Episode(
        path=None,
        role="demonstration",
        task="reshelving",
        metadata={
            "scene_params": {"box": {"position": [0.4, -0.1]}},
            "note": "3",
            "flag": True,
            "n": 7,
            "ratio": 0.25,
            "list": [1, "a"],
            "plain": "hello",
            "quoted": "true",
        },
        stamps=t,
        positions=pos,
        orientations=q,
        velocities=rng.normal(size=(m, 3)),
        angular_velocities=rng.normal(size=(m, 3)),
        stiffness=stiffness,
        damping=2 * np.sqrt(stiffness),
        gripper=np.linspace(0.08, 0.0, m),
        position_std=rng.uniform(0, 0.01, (m, 3)),
        velocity_var=rng.uniform(0, 0.001, (m, 3)),
        cameras=cams,
        point_clouds=[PointCloud(stamp=0.0, points=rng.uniform(-1, 1, (500, 3)))],
        keypoints=[Keypoints(ids=[0, 1, "c"], points=rng.normal(size=(3, 3)), source="apriltag", stamp=0.0)],
    )


def rewrite_mcap(src, dst, topic: str, edit) -> None:
    """Copy the MCAP file ``src`` to ``dst`` message by message (schemas, channels, metadata kept, CRCs
    recomputed by the writer), with ``edit(k, payload) -> payload`` applied to the k-th message of ``topic``."""
    import io
    from pathlib import Path

    from mcap.reader import make_reader
    from mcap.writer import Writer

    r, out = make_reader(io.BytesIO(Path(src).read_bytes())), io.BytesIO()
    w = Writer(out)
    w.start(profile="", library="test")
    ids, sids, k = {}, {}, 0
    for s, c, m in r.iter_messages():
        if s.id not in sids:
            sids[s.id] = w.register_schema(name=s.name, encoding=s.encoding, data=s.data)
        if c.id not in ids:
            ids[c.id] = w.register_channel(topic=c.topic, message_encoding=c.message_encoding, schema_id=sids[s.id])
        payload = m.data
        if c.topic == topic:
            payload = edit(k, payload)
            k += 1
        w.add_message(channel_id=ids[c.id], log_time=m.log_time, publish_time=m.publish_time, data=payload)
    for rec in r.iter_metadata():
        w.add_metadata(rec.name, rec.metadata)
    w.finish()
    Path(dst).write_bytes(out.getvalue())
