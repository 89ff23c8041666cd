"""The force curriculum's rule: zero stage, start level, moves by tracking error, floor."""

from __future__ import annotations

import numpy as np
import pytest

from finetune.config import CurriculumConfig
from finetune.curriculum import Curriculum, floor, update_level

CFG = CurriculumConfig(
    zero_stage_frac=0.1,
    alpha_start=0.1,
    step_up=0.05,
    step_down=0.1,
    error_up_m=0.03,
    error_down_m=0.06,
    floor_full_frac=0.7,
)


def test_zero_stage_holds_alpha_at_zero() -> None:
    assert update_level(CFG, 0.5, 0.001, progress=0.05) == 0.0
    c = Curriculum(CFG, 3)
    np.testing.assert_array_equal(c.begin_iteration(0.05), 0.0)
    assert not c.started


def test_levels_start_near_0_1_after_the_zero_stage() -> None:
    c = Curriculum(CFG, 3)
    c.begin_iteration(0.05)
    np.testing.assert_allclose(c.begin_iteration(0.1), 0.1)
    assert c.started


@pytest.mark.parametrize(
    ("error", "expected"), [(0.01, 0.45), (0.045, 0.4), (0.08, 0.3), (float("nan"), 0.4)]
)
def test_level_moves_by_the_episode_tracking_error(error: float, expected: float) -> None:
    # progress 0.1: floor 0; below 3 cm up 0.05, above 6 cm down 0.1, between or NaN: stays
    assert update_level(CFG, 0.4, error, progress=0.1) == pytest.approx(expected)


def test_levels_are_clipped_to_floor_and_one() -> None:
    assert update_level(CFG, 0.98, 0.0, progress=0.2) == 1.0
    # floor at progress 0.4: (0.4 − 0.1) / (0.7 − 0.1) = 0.5
    assert floor(CFG, 0.4) == pytest.approx(0.5)
    assert update_level(CFG, 0.5, 0.2, progress=0.4) == pytest.approx(0.5)
    assert floor(CFG, 0.7) == 1.0 and floor(CFG, 0.9) == 1.0
    assert update_level(CFG, 0.2, 0.2, progress=0.7) == 1.0


def test_begin_iteration_raises_levels_to_the_floor_and_round_trips() -> None:
    c = Curriculum(CFG, 2)
    c.begin_iteration(0.1)
    c.levels = np.array([0.2, 0.9])
    np.testing.assert_allclose(c.begin_iteration(0.4), [0.5, 0.9])
    d = Curriculum(CFG, 2)
    d.load_state_dict(c.state_dict())
    np.testing.assert_array_equal(d.levels, c.levels)
    with pytest.raises(ValueError, match="2 slots, this run 3"):
        Curriculum(CFG, 3).load_state_dict(c.state_dict())


def test_floor_max_caps_the_floor_and_zero_turns_it_off() -> None:
    """floor_max = 0.4: the floor ends at 0.4 (not 1); floor_max = 0 with α_start = 0.3 and no
    steps is a fixed-α run."""
    c = CurriculumConfig(floor_max=0.4)
    assert floor(c, 1.0) == pytest.approx(0.4, abs=1e-12)
    mid = (c.zero_stage_frac + c.floor_full_frac) / 2
    assert floor(c, mid) == pytest.approx(0.2, abs=1e-12)
    fixed = CurriculumConfig(
        zero_stage_frac=0.0, alpha_start=0.3, step_up=0.0, step_down=0.0, floor_max=0.0
    )
    cur = Curriculum(fixed, 2)
    for p in (0.0, 0.5, 0.99):
        assert cur.begin_iteration(p).tolist() == [0.3, 0.3]
        assert update_level(fixed, 0.3, 0.2, p) == pytest.approx(0.3, abs=1e-12)
    with pytest.raises(ValueError, match="CurriculumConfig.floor_max"):
        CurriculumConfig(floor_max=1.5)
