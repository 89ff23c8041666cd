"""The three teleoperation tasks, by name."""

from __future__ import annotations

from teleop_data.contract import TASKS, validate_task
from teleop_data.tasks.base import TABLE_TOP_Z, ObjectView, Task
from teleop_data.tasks.bimanual_insert import BimanualInsert
from teleop_data.tasks.door import Door
from teleop_data.tasks.pick_place import PickPlace

_REGISTRY: dict[str, type[Task]] = {
    "pick_place": PickPlace,
    "door": Door,
    "bimanual_insert": BimanualInsert,
}
assert tuple(_REGISTRY) == TASKS


def make_task(name: str) -> Task:
    """A fresh task instance; raises ValueError listing the valid names for an unknown one."""
    return _REGISTRY[validate_task(name)]()


__all__ = ["TABLE_TOP_Z", "TASKS", "ObjectView", "Task", "make_task"]
