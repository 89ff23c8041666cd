"""The G1 over DDS: Unitree's ``unitree_hg`` messages on ``rt/arm_sdk`` / ``rt/lowstate``.

One concept per module: :mod:`.idl` (the wire types), :mod:`.crc` (Unitree's CRC32),
:mod:`.joints` (motor slots), :mod:`.transport` (CycloneDDS participant, topics, loopback),
:mod:`.guard` (limits, weight ramp and watchdog before anything is published),
:mod:`.backend` (the robot behind :class:`teleop_data.loop.TeleopLoop`'s sim seam) and
:mod:`.sim_robot` (the MuJoCo G1 served as a DDS node, the ``sim-robot`` command),
:mod:`.sim_topics` (the sim-only topics between the loop and the sim robot: its scene, the
grippers; never on a G1).
"""
