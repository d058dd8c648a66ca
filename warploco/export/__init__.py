"""Rollout export: what users look at and take away.

- :mod:`~warploco.export.rollout`: the rollout file (``write_rollout`` / ``load_rollout``), written by
  ``warploco eval --record``;
- :mod:`~warploco.export.usd`: ``export_usd(rollout, out)``, an animated USD stage (``warploco export-usd``);
- :mod:`~warploco.export.video`: ``render_video(rollout, out)``, an offscreen MuJoCo MP4/GIF (``warploco video``);
- :mod:`~warploco.export.policy`: ``export_policy(checkpoint, out)``, ONNX + TorchScript + JSON sidecar
  (``warploco export-policy``).

Each function takes typed arguments and returns the path(s) it wrote; heavy imports (pxr, torch, mujoco)
happen inside them.
"""
