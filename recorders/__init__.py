"""Recording teleoperation sessions to MCAP: ``record-session``, ``recover-session``,
``replay-session`` (docs/design.md § Recording, docs/recording.md).

Kept import-light: the writer process starts with ``spawn`` and imports only what it needs.
"""
