"""LeRobot policy plugin ``teleop_lstm``: the LSTM teleoperation policy for the G1 arms.

LeRobot (0.6.1) imports this package because its distribution name starts with
``lerobot_policy_``; importing the configuration module registers the policy type, and the factory
then finds ``modeling_teleop_lstm.TeleopLSTMPolicy`` and
``processor_teleop_lstm.make_teleop_lstm_pre_post_processors`` by name.

Importing it also registers the preprocessor's training-window step (``teleop_lstm_windows``,
:mod:`.windows`), so that a saved pipeline that names it loads before the processor module is
imported, and turns LeRobot's video-decoder probe tracebacks (a machine without FFmpeg
libraries; these datasets hold no video) into one log line: see :mod:`.video_probe`.
"""

from . import video_probe
from . import windows as _windows  # noqa: F401  (registers the teleop_lstm_windows step)
from .configuration_teleop_lstm import TeleopLSTMConfig

video_probe.quiet()

__all__ = ["TeleopLSTMConfig"]
