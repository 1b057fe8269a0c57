"""MuJoCo simulation: task scenes (scenes.py), the Panda arm (panda.py), controller and replay."""
