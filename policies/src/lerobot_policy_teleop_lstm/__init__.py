"""LeRobot policy plugin ``teleop_lstm``: the LSTM teleoperation policy for the G1 arms.

LeRobot (0.6.1) imports this package because its distribution name starts with
``lerobot_policy_``; importing the configuration module registers the policy type, and the factory
then finds ``modeling_teleop_lstm.TeleopLSTMPolicy`` and
``processor_teleop_lstm.make_teleop_lstm_pre_post_processors`` by name.
"""

from .configuration_teleop_lstm import TeleopLSTMConfig

__all__ = ["TeleopLSTMConfig"]
