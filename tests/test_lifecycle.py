"""The axis lifecycle (railc_hil/hal/axes.py) on the built-in emulator, found through the
`railc_hil.hal.registry` entry point: open -> enable -> read / write / cycle -> disable -> close,
enforced by the base class for every backend."""

from __future__ import annotations

import pytest

from railc_hil.app.assemble import create_backend
from railc_hil.app.config import Config
from railc_hil.hal.axes import AxisFault, AxisGroup, AxisStatus, CommandMode, LifecycleError, Phase
from railc_hil.hal.registry import BackendError, backends
from sim_backend.plant import Plant, PlantEmulator
from tests.test_cli import railc
from tests.test_session import experiment, experiment_text, fault

PUSH = (5.0, -3.0, 10.0)
ZERO = (0.0, 0.0, 0.0)


@pytest.fixture
def axes() -> PlantEmulator:
    group = create_backend(experiment(0.3))
    assert type(group) is PlantEmulator  # the entry point `sim`, not an import of sim_backend
    return group


def test_sim_backend_comes_from_the_entry_point(axes) -> None:
    assert {"sim", "can", "modbus", "dmc2610"} <= set(backends())
    assert axes.n_axes == 3 and axes.command_mode is CommandMode.TORQUE
    assert axes.phase is Phase.CLOSED


def test_write_before_enable_is_refused(axes) -> None:
    with pytest.raises(LifecycleError, match="write\\(\\) refused in phase closed: enable\\(\\) first"):
        axes.write(PUSH)
    axes.open()
    with pytest.raises(LifecycleError, match="write\\(\\) refused in phase open: enable\\(\\) first"):
        axes.write(PUSH)
    assert axes.torque == ZERO and axes._tau == ZERO  # nothing reached the drive


def test_read_before_open_is_refused(axes) -> None:
    with pytest.raises(LifecycleError, match="read\\(\\) before open\\(\\)"):
        axes.read()
    axes.open()
    state = axes.read()
    assert state.status == (AxisStatus.READY,) * 3  # readable, not powered
    assert state.faults == (AxisFault.NONE,) * 3 and state.fresh


def test_order_of_open_and_enable_is_enforced(axes) -> None:
    with pytest.raises(LifecycleError, match="enable\\(\\) in phase closed; open\\(\\) first"):
        axes.enable()
    axes.open()
    with pytest.raises(LifecycleError, match="open\\(\\) in phase open"):
        axes.open()
    axes.enable()
    with pytest.raises(LifecycleError, match="enable\\(\\) in phase enabled"):
        axes.enable()
    with pytest.raises(LifecycleError, match="open\\(\\) in phase enabled"):
        axes.open()
    assert axes.phase is Phase.ENABLED and axes.read().status == (AxisStatus.READY | AxisStatus.ENABLED,) * 3


def test_disable_zeroes_the_command_and_is_idempotent(axes) -> None:
    axes.open()
    axes.enable()
    axes.write(PUSH)
    assert axes.torque == PUSH
    axes.disable()
    assert axes.phase is Phase.OPEN and not axes.enabled and axes.torque == ZERO
    axes.disable()
    assert axes.phase is Phase.OPEN and not axes.enabled
    axes.enable()  # powered again: the old command is gone, not merely masked
    assert axes.torque == ZERO


def test_disabled_plant_receives_zero_torque(axes) -> None:
    """After disable, cycling moves the plant exactly as an unpowered one (tau = 0) would."""
    axes.open()
    axes.enable()
    axes.write(PUSH)
    axes.cycle()
    axes.disable()
    start = axes.read()
    twin = Plant(axes.plant.model, axes.plant.friction, None)
    twin.set_state(start.q, start.qdot, start.t)
    for _ in range(20):
        axes.cycle()
        twin.step(ZERO, axes.sample_time, axes.substeps)
    assert axes.read().q == twin.q and axes.read().qdot == twin.qdot
    with pytest.raises(LifecycleError):
        axes.write(PUSH)


@pytest.mark.parametrize("phase", ["closed", "open", "enabled"])
def test_close_from_any_phase(axes, phase) -> None:
    if phase != "closed":
        axes.open()
    if phase == "enabled":
        axes.enable()
        axes.write(PUSH)
    axes.close()
    assert axes.phase is Phase.CLOSED and not axes.enabled and axes.torque == ZERO
    with pytest.raises(LifecycleError):
        axes.read()
    axes.close()  # again: still fine
    axes.open()  # and the group can be opened again
    assert axes.read().status == (AxisStatus.READY,) * 3


def test_context_manager_closes(axes) -> None:
    with axes:
        axes.open()
        axes.enable()
        axes.write(PUSH)
    assert axes.phase is Phase.CLOSED and axes.torque == ZERO


class BrokenWrite(AxisGroup):
    """A group whose command channel fails: disable must still remove power."""

    command_mode = CommandMode.TORQUE

    def __init__(self) -> None:
        super().__init__()
        self.n_axes = 3  # on the instance, as AxisGroup asks
        self.calls: list[str] = []

    def _open(self) -> None:
        self.calls.append("open")

    def _enable(self) -> None:
        self.calls.append("enable")

    def _disable(self) -> None:
        self.calls.append("disable")

    def _close(self) -> None:
        self.calls.append("close")

    def _read(self):
        raise NotImplementedError

    def _write(self, command) -> None:
        raise OSError("bus off")

    def _cycle(self) -> None:
        pass

    def _hold(self) -> None:
        pass


def test_disable_removes_power_even_when_the_zero_write_fails() -> None:
    group = BrokenWrite()
    group.open()
    group.enable()
    with pytest.raises(OSError, match="bus off"):
        group.close()
    assert group.calls == ["open", "enable", "disable", "close"]
    assert group.phase is Phase.CLOSED


def test_bad_emulator_settings_are_a_backend_error_with_the_path() -> None:
    config = experiment(0.3, fault("bogus", 0, 0))
    with pytest.raises(BackendError, match=r"^emulator\.faults\.0\.kind: Input should be 'nan-feedback'"):
        create_backend(config)
    unknown_key = Config.model_validate({**experiment(0.3).model_dump(), "emulator": {"fault": []}})
    with pytest.raises(BackendError, match=r"^emulator\.fault: unknown key$"):
        create_backend(unknown_key)
    options = Config.model_validate({**experiment(0.3).model_dump(),
                                     "backend": {"name": "sim", "options": {"faults": []}}})
    with pytest.raises(BackendError, match=r"^backend\.options: the sim backend takes none \(its faults are "
                                           r"\[emulator\]'s\), got faults$"):
        create_backend(options)


def test_fault_on_a_missing_axis_is_refused_with_exit_2(tmp_path) -> None:
    cfg = tmp_path / "c.toml"
    cfg.write_text(experiment_text(0.3, fault("push", 0, 0, axis=7)))
    done = railc("run", "--config", str(cfg), cwd=tmp_path)
    assert done.returncode == 2, done.stderr
    assert "emulator.faults: axis 7 does not exist" in done.stderr
    assert "Traceback" not in done.stderr
