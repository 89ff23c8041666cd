"""Conversion stage: recorded MCAP episodes → LeRobot v3 dataset, and episodes → Rerun.

- :mod:`conversions.recording`: read one episode file into arrays (with :mod:`.mcap_scan`).
- :mod:`conversions.resample`: the dataset grid and the resampling policies.
- :mod:`conversions.frames`: one recording → the frames of one or more dataset episodes.
- :mod:`conversions.features`: the dataset's LeRobot features and task strings.
- :mod:`conversions.dataset`: ``convert-sessions`` (temporary root, finalize, append,
  provenance).
- :mod:`conversions.rerun_view`: ``inspect-episode`` (the episode's sources; the body poses and
  the Rerun logging are the core's :mod:`teleop_data.kinematics` and
  :mod:`teleop_data.episode_view`).

Only :mod:`teleop_data` is shared with the recorder; nothing here imports ``recorders``.
See docs/conversion.md.
"""
