"""Scripted human-like operators, one per task."""

from __future__ import annotations

from teleop_data.contract import validate_task
from teleop_data.operators.base import OperatorConfig, ScriptedOperator
from teleop_data.operators.bimanual_insert import BimanualInsertOperator
from teleop_data.operators.door import DoorOperator
from teleop_data.operators.pick_place import PickPlaceOperator


def make_operator(task: str, config: OperatorConfig | None = None) -> ScriptedOperator:
    """The scripted operator for ``task``; raises ValueError listing the valid tasks."""
    validate_task(task)
    if task == "pick_place":
        return PickPlaceOperator(config)
    if task == "door":
        return DoorOperator(config)
    return BimanualInsertOperator(config)


__all__ = ["OperatorConfig", "ScriptedOperator", "make_operator"]
