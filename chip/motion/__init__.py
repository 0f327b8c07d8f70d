"""Motion data: clip format, importers, resampling, forward kinematics and the batched motion library.

- ``clip``: ``MotionClip`` (one self-describing ``.npz`` per clip), ``MotionFormatError``.
- ``categories``: the one category table (object asset, scene, source weight, expert) and the views derived from it.
- ``importers``: ``import_file`` / ``import_path`` for beyondmimic, omniretarget, gmr and unitree_csv files
  (CLI: ``scripts/import_motion.py``).
- ``resample``: ``resample_clip`` to 50 Hz (lerp / slerp).
- ``kinematics``: FK of the G1 (batched torch, checked against C MuJoCo) and finite-difference velocities.
- ``library``: ``MotionLibrary`` (packed device tensors, ``sample``, ``query`` -> ``MotionFrame``).
- ``synthetic``: random-but-valid clips for benchmarks and tests.
"""
