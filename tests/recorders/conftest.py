"""Shared recordings for the recorder tests (built once per test session: scenes take ~1 s)."""

from __future__ import annotations

import io
import logging
from dataclasses import dataclass
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]


@dataclass
class DirectRecording:
    """A file written through :class:`recorders.recorder.Recorder` from a real loop, with the
    TickRecords that went in."""

    path: Path
    records: list
    raws: list
    model_hash: str
    body_names: tuple[str, ...]
    n_states: int


@dataclass
class Scene:
    sim: object
    ctrl: object
    loop: object


@pytest.fixture(scope="session")
def scene() -> Scene:
    """One pick_place scene with IK+PD and the scripted operator (shared: it takes ~1 s)."""
    from recorders.session import RecordingController
    from teleop_data.controllers import make_controller
    from teleop_data.loop import TeleopLoop
    from teleop_data.operators import make_operator
    from teleop_data.sim import TeleopSim

    logging.getLogger("teleop_data.safety").setLevel(logging.ERROR)
    sim = TeleopSim("pick_place")
    ctrl = RecordingController(make_controller("ik"))
    return Scene(sim, ctrl, TeleopLoop(sim, ctrl, make_operator("pick_place")))


@pytest.fixture(scope="session")
def direct_recording(tmp_path_factory, scene: Scene) -> DirectRecording:
    from recorders.recorder import Recorder, RecorderConfig, tf_bodies
    from recorders.session import session_metadata
    from teleop_data.robot import model_hash

    out = tmp_path_factory.mktemp("direct")
    sim, ctrl, loop = scene.sim, scene.ctrl, scene.loop
    records, raws = [], []
    with Recorder(RecorderConfig(flush_interval_s=0.5)) as rec:
        loop.reset(3)
        mh = model_hash(sim.model)
        rec.begin_episode(
            out / "episode_000000.mcap.part",
            0,
            sim.model,
            sim.data,
            "ik",
            session_metadata(),
            {"task": "pick_place", "seed": "3", "model_hash": mh},
            sim.t,
        )
        rec.event("start", sim.t)
        n_states = 1
        for i in range(150):
            r = loop.tick()
            assert rec.tick(r, ctrl.last)
            records.append(r)
            raws.append(ctrl.last)
            if (i + 1) % 50 == 0:
                assert rec.state(sim.t)
                n_states += 1
        rec.log("info", "a log line", sim.t)
        rec.event("save", sim.t, source="operator")
        rec.event("end", sim.t, detail="save")
        res = rec.end_episode({"outcome": "save", "ticks": "150"})
    return DirectRecording(Path(res["path"]), records, raws, mh, tf_bodies(sim.model)[0], n_states)


def mark_and_discard_operator():
    """The pick-place operator, except that its second episode ends with X (mark success) and
    then B (discard) instead of A."""
    from teleop_data.operators.pick_place import PickPlaceOperator

    class Op(PickPlaceOperator):
        resets = 0

        def reset(self, scene, rng) -> None:
            self.resets += 1
            super().reset(scene, rng)

        def finish(self, button: str = "A"):
            if self.resets >= 2:
                yield from self.press("X")
                yield from self.press("B")
            else:
                yield from self.press(button)

    return Op()


@dataclass
class SessionRun:
    folder: Path
    result: object
    log: str


@pytest.fixture(scope="session")
def session_run(tmp_path_factory) -> SessionRun:
    """A two-episode record-session run in-process: episode 0 saved, episode 1 marked success
    and discarded."""
    import dataclasses

    import recorders.session as session_mod
    from recorders.inputs import InputBinding
    from recorders.session import RecordSession, SessionConfig

    folder = tmp_path_factory.mktemp("session")
    op = mark_and_discard_operator()
    binding = InputBinding("scripted", op, human=False, config=dataclasses.asdict(op.config))
    orig = session_mod.make_input
    session_mod.make_input = lambda spec, task: binding
    stream = io.StringIO()
    try:
        result = RecordSession(
            SessionConfig(episodes=2, out=folder, seed=7, status_interval_s=0.5), stream=stream
        ).run()
    finally:
        session_mod.make_input = orig
    return SessionRun(folder, result, stream.getvalue())
