"""Gain schedules (eq. 4 with caps) and actuator limits: hand values, because a wrong factor
or a missing cap is only visible many passes later, as divergence."""

from __future__ import annotations

import math

import pytest

from railc_hil.control import GainSchedule
from railc_hil.runtime.safety import ActuatorLimits, PassAborted

ARM_JOINTS = ("q1", "q2", "d3")  # the names the de-icing arm's [[joints]] give


# ------------------------------------------------------------------------------ factors
def test_default_schedule_keeps_gains() -> None:
    s = GainSchedule()
    assert [s.factor(i) for i in range(4)] == [1.0, 1.0, 1.0, 1.0]
    assert s.next_gains(7, (1.0, 2.0), (3.0, 4.0)) == ((1.0, 2.0), (3.0, 4.0))


def test_constant_factor() -> None:
    s = GainSchedule("constant", beta=1.5, slope=9.0, ratio=9.0)  # slope and ratio are ignored
    assert [s.factor(i) for i in (0, 1, 10)] == [1.5, 1.5, 1.5]


def test_affine_factor() -> None:
    s = GainSchedule("affine", beta=1.0, slope=0.5)
    assert [s.factor(i) for i in range(4)] == pytest.approx([1.0, 1.5, 2.0, 2.5])


def test_geometric_factor() -> None:
    s = GainSchedule("geometric", beta=2.0, ratio=3.0)
    assert [s.factor(i) for i in range(4)] == pytest.approx([2.0, 6.0, 18.0, 54.0])


def test_next_gains_hand_values_with_caps() -> None:
    s = GainSchedule("affine", beta=1.0, slope=1.0, kp_max=(100.0, 50.0, 1000.0), kd_max=(5.0, 5.0, 5.0))
    # iteration 2: factor 3
    kp, kd = s.next_gains(2, (10.0, 20.0, 30.0), (1.0, 2.0, 3.0))
    assert kp == pytest.approx((30.0, 50.0, 90.0))  # 60 capped at 50
    assert kd == pytest.approx((3.0, 5.0, 5.0))  # 6 and 9 capped at 5
    assert isinstance(kp, tuple) and isinstance(kd, tuple)


def test_only_kp_capped() -> None:
    s = GainSchedule("constant", beta=4.0, kp_max=(10.0, 10.0))
    assert s.next_gains(0, (2.0, 3.0), (2.0, 3.0)) == ((8.0, 10.0), (8.0, 12.0))


def test_repeated_switching_reaches_cap_and_stays() -> None:
    """Gains grow geometrically pass after pass and then sit on the cap."""
    s = GainSchedule("constant", beta=2.0, kp_max=(40.0,), kd_max=(25.0,))
    kp, kd = (5.0,), (5.0,)
    history = []
    for i in range(5):
        kp, kd = s.next_gains(i, kp, kd)
        history.append((kp[0], kd[0]))
    assert history == [(10.0, 10.0), (20.0, 20.0), (40.0, 25.0), (40.0, 25.0), (40.0, 25.0)]


def test_shrinking_schedule() -> None:
    """beta = 0.75, as the paper also prints, shrinks the gains; the cap does not interfere."""
    s = GainSchedule("constant", beta=0.75, kp_max=(100.0,), kd_max=(100.0,))
    assert s.next_gains(0, (40.0,), (8.0,)) == ((30.0,), (6.0,))


# ------------------------------------------------------------------------------ actuator limits
def test_clamp_hand_values_and_counts() -> None:
    lim = ActuatorLimits((10.0, 5.0, 1.0), ARM_JOINTS)
    assert tuple(lim.clamp([3.0, -7.0, 1.0])) == (3.0, -5.0, 1.0)  # exactly at the limit is not saturated
    assert lim.saturated == [0, 1, 0]
    assert tuple(lim.clamp([12.0, 2.0, -1.5])) == (10.0, 2.0, -1.0)
    assert lim.saturated == [1, 1, 1]
    assert tuple(lim.clamp([-10.0, 5.0, -1.0])) == (-10.0, 5.0, -1.0)
    assert lim.saturated == [1, 1, 1]
    assert tuple(lim.clamp([-1e9, 1e9, 0.0])) == (-10.0, 5.0, 0.0)
    assert lim.saturated == [2, 2, 1]
    with pytest.raises(PassAborted, match="non-finite command on d3: inf"):  # a trip, never a clamp
        lim.clamp([0.0, 0.0, math.inf])


def test_clamp_leaves_input_alone() -> None:
    """The loop logs the law's command next to the clamped value: clamping must not mutate it."""
    lim = ActuatorLimits((1.0, 1.0))
    u = [2.0, -2.0]
    out = lim.clamp(u)
    assert list(out) == [1.0, -1.0]
    assert u == [2.0, -2.0]
    inside = [0.5, -0.5]
    assert list(lim.clamp(inside)) == [0.5, -0.5]
    assert inside == [0.5, -0.5]


def test_reset_counts() -> None:
    lim = ActuatorLimits((1.0, 1.0))
    lim.clamp([2.0, 0.0])
    lim.clamp([2.0, -3.0])
    assert lim.saturated == [2, 1]
    lim.reset_counts()
    assert lim.saturated == [0, 0]
    lim.clamp([0.0, -3.0])
    assert lim.saturated == [0, 1]


@pytest.mark.parametrize("maximum", [(0.0, 1.0), (1.0, -2.0), (math.nan, 1.0)])
def test_limits_must_be_positive(maximum: tuple[float, ...]) -> None:
    with pytest.raises(ValueError, match="> 0"):
        ActuatorLimits(maximum)


def test_limits_store_floats() -> None:
    assert ActuatorLimits((1, 2)).maximum == (1.0, 2.0)
