"""The DMC2610 driver's ctypes binding against the emulated vendor library, built here with gcc.

The card is served by this process (tests.dmc2610_lockstep.EmulatedCard, lockstep: each edge
of the driver's watchdog feed steps it one sample); the driver is the unchanged one. Expected
values are computed in the tests from the vendor header (transcribed below) and from the
config's wiring numbers, never taken from the driver.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import logging
import math
import re
from pathlib import Path

import pytest

from drivers.dmc2610 import driver
from drivers.dmc2610.api import SIGNATURES
from railc_hil.app.assemble import hardware_info
from railc_hil.app.config import Config, load_config
from railc_hil.hal.axes import AxisFault, LifecycleError
from railc_hil.hal.registry import BackendError
from sim_backend.dmc2610.control import ENV_PATH, connect
from sim_backend.dmc2610.host import SOURCE_DIR, build_library
from tests.conftest import CONFIGS
from tests.dmc2610_lockstep import card_for, with_library

# From the vendor's DMC2610.h (the functions the driver or these tests use), exactly as declared
# there; DMC2610_API and __stdcall dropped.
VENDOR_HEADER = """
WORD d2610_board_init(void);
void d2610_board_close(void);
void d2610_write_SEVON_PIN(WORD axis, WORD on_off);
int d2610_read_SEVON_PIN(WORD axis);
int d2610_read_inbit(WORD cardno, WORD bitno);
void d2610_write_outbit(WORD cardno, WORD bitno,WORD on_off);
void d2610_decel_stop(WORD axis,double Tdec);
void d2610_imd_stop(WORD axis);
void d2610_emg_stop(void) ;
long d2610_get_position(WORD axis);
WORD d2610_check_done(WORD axis) ;
WORD d2610_axis_io_status(WORD axis);
void d2610_variety_speed_range(WORD axis,WORD chg_enable ,double Max_Vel);
double d2610_read_current_speed(WORD axis);
void d2610_change_speed(WORD axis,double Curr_Vel);
void d2610_set_profile(WORD axis,double Min_Vel,double Max_Vel,double Tacc,double Tdec);
void d2610_t_vmove(WORD axis,WORD dir);
long d2610_get_encoder(WORD axis);
void d2610_set_encoder(WORD axis,long encoder_value);
"""
# The DLL is 32-bit Windows code: long is 32 bits there.
C_TYPES = {"WORD": ctypes.c_uint16, "long": ctypes.c_int32, "LONG32": ctypes.c_int32, "double": ctypes.c_double,
           "int": ctypes.c_int, "void": None}
PROTOTYPE = re.compile(r"(\w+)\s+(?:CALL\s+)?(d2610_\w+)\s*\(([^)]*)\)")


def create_for(config):
    """The DMC2610 factory on the config's robot description."""
    return driver.create(hardware_info(config))


def prototypes(text: str) -> dict[str, tuple[object, tuple[object, ...]]]:
    found = {}
    for ret, name, args in PROTOTYPE.findall(text):
        params = [a.split()[0] for a in args.split(",") if a.strip() and a.strip() != "void"]
        found[name] = (C_TYPES[ret], tuple(C_TYPES[p] for p in params))
    return found


@pytest.fixture(scope="module")
def library(tmp_path_factory) -> Path:
    return build_library(tmp_path_factory.mktemp("dmc2610"))


@pytest.fixture
def config(library) -> Config:
    return with_library(load_config(CONFIGS / "dmc2610.toml"), library)


@pytest.fixture
def card(library, config):
    with card_for(config, library) as served:
        yield served


@pytest.fixture
def ctl(card):
    return card.control


@pytest.fixture
def axes(card, config):
    group = create_for(config)
    yield group
    group.close()


def vendor(library: Path, name: str):
    """A vendor function declared by the test itself, from the header text."""
    restype, argtypes = prototypes(VENDOR_HEADER)[name]
    function = getattr(ctypes.CDLL(str(library)), name)
    function.restype, function.argtypes = restype, argtypes
    return function


def options(config: Config, **changes) -> Config:
    data = config.model_dump()
    data["backend"]["options"].update(changes)
    return Config.model_validate(data)


# -- signatures ---------------------------------------------------------------------------------
def test_driver_declares_the_vendor_signatures() -> None:
    header = prototypes(VENDOR_HEADER)
    assert set(SIGNATURES) <= set(header)
    for name, signature in SIGNATURES.items():
        assert signature == header[name], name


def test_emulator_exports_the_vendor_signatures() -> None:
    emulated = prototypes((SOURCE_DIR / "emu.c").read_text())
    assert prototypes(VENDOR_HEADER) == {name: emulated[name] for name in prototypes(VENDOR_HEADER)}


def test_arguments_and_results_cross_the_abi_intact(axes, ctl, library) -> None:
    """Every declared function called with distinctive values; the library saw exactly those."""
    lib = axes.lib
    assert lib.d2610_board_init() == 1
    calls = {
        "d2610_write_SEVON_PIN": (5, 1),
        "d2610_read_SEVON_PIN": (5,),
        "d2610_set_profile": (4, 1234.5, 98765.25, 0.125, 0.375),
        "d2610_t_vmove": (4, 1),
        "d2610_variety_speed_range": (4, 1, 150000.5),
        "d2610_change_speed": (4, 4321.75),
        "d2610_check_done": (4,),
        "d2610_axis_io_status": (3,),
        "d2610_get_encoder": (2,),
        "d2610_decel_stop": (4, 0.0625),
        "d2610_imd_stop": (3,),
        "d2610_get_position": (4,),
        "d2610_write_outbit": (0, 17, 1),
        "d2610_read_inbit": (0, 9),
    }
    for name, args in calls.items():
        getattr(lib, name)(*args)
        assert ctl.last_args(name, len(args)) == pytest.approx(list(args), abs=0), name
    assert ctl.calls("d2610_board_init") == 1
    lib.d2610_emg_stop()
    assert ctl.calls("d2610_emg_stop") == 1
    assert lib.d2610_read_SEVON_PIN(5) == 1
    vendor(library, "d2610_set_encoder")(2, -123456789)
    assert lib.d2610_get_encoder(2) == -123456789  # a signed 32-bit long both ways
    ctl.set_alarm(3, True)
    assert lib.d2610_axis_io_status(3) == 1 << 11
    lib.d2610_set_profile(1, 500.0, 500.0, 0.1, 0.1)
    lib.d2610_t_vmove(1, 0)
    assert lib.d2610_check_done(1) == 0
    assert vendor(library, "d2610_read_current_speed")(1) == 500.0
    lib.d2610_imd_stop(1)
    assert lib.d2610_check_done(1) == 1
    lib.d2610_board_close()
    assert ctl.api_errors() == 0, ctl.last_error()


# -- unit conversions ---------------------------------------------------------------------------
def test_encoder_counts_to_rad_and_m(axes, config, library) -> None:
    """One output revolution of counts reads 2 pi rad on q1 and one pinion travel on d3."""
    o = config.backend.options
    one_rev = [o["counts_per_rev"][j] * o["quadrature"][j] * o["gear_ratio"][j] for j in range(3)]
    vendor(library, "d2610_board_init")()  # the registers exist once the card is initialised
    set_encoder = vendor(library, "d2610_set_encoder")
    for j in range(3):
        set_encoder(j, int(one_rev[j]) * (-1 if j == 1 else 1))
    axes.open()
    q = axes.read().q
    assert q == pytest.approx([2 * math.pi, -2 * math.pi, 0.1], rel=1e-12)


def test_velocity_to_pulse_rate_both_directions(axes, card, ctl, config) -> None:
    o = config.backend.options
    per_unit = [o["pulses_per_rev"][j] * o["gear_ratio"][j] / o["travel_per_rev"][j] for j in range(3)]
    axes.open()
    axes.enable()
    axes.write((1.0, -0.5, 0.25))
    expected = [per_unit[0], -0.5 * per_unit[1], 0.25 * per_unit[2]]
    assert [ctl.pulse_rate(a) for a in range(3)] == pytest.approx(expected)
    assert ctl.last_args("d2610_t_vmove", 2) == [2, 1]
    axes.write((1.0, 0.5, 0.25))  # q2 reverses: stop, then a move the other way
    assert ctl.pulse_rate(1) == pytest.approx(0.5 * per_unit[1])
    assert ctl.calls("d2610_imd_stop") == 1
    axes.write((2.0, 0.5, 0.25))  # same directions: a speed change, q2 and d3 untouched
    card.advance(1e-3)  # the new rate takes effect in the next period of the pulse generator
    assert ctl.pulse_rate(0) == pytest.approx(2 * per_unit[0])
    assert ctl.calls("d2610_change_speed") == 1
    assert ctl.calls("d2610_t_vmove") == 5  # four on the joints, one starting the timer axis at open
    assert ctl.api_errors() == 0, ctl.last_error()


def test_positions_follow_the_emulated_arm(axes, card, config) -> None:
    """Commanded velocity -> pulses -> servo -> arm -> encoder -> q, within one count."""
    counts_per_unit = axes.options.counts_per_unit()
    axes.open()
    axes.enable()
    for _ in range(200):  # the loop's tick: read, write, cycle (whose watchdog edge steps the card a sample)
        state = axes.read()
        axes.write((0.5, -0.5, 0.2))
        axes.cycle()
    state = axes.read()
    assert state.q[0] > 0.08 and state.q[1] < -0.08 and state.q[2] > 0.03
    assert state.q == pytest.approx(card.plant.q, abs=max(1 / c for c in counts_per_unit))
    assert state.qdot == pytest.approx((0.5, -0.5, 0.2), abs=0.05)


# -- faults -------------------------------------------------------------------------------------
def test_no_card_is_a_clear_error(axes, card, ctl) -> None:
    ctl.set_cards(0)
    with pytest.raises(BackendError, match="d2610_board_init found no card"):
        axes.open()


def test_axes_beyond_the_card_are_refused(card, config, ctl) -> None:
    group = create_for(options(config, axes=[0, 1, 7]))
    with pytest.raises(BackendError, match=r"backend.options.axes: card axes \[7\] do not exist"):
        group.open()
    assert ctl.calls("d2610_board_close") == 1


def test_alarm_pin_is_an_alarm_fault_on_its_axis(axes, card, ctl) -> None:
    axes.open()
    assert axes.read().faults == (AxisFault.NONE,) * 3
    ctl.set_alarm(1, True)
    assert axes.read().faults == (AxisFault.NONE, AxisFault.ALARM, AxisFault.NONE)
    ctl.set_alarm(1, False)
    assert axes.read().faults == (AxisFault.NONE,) * 3


def test_encoder_glitch_latches_a_feedback_fault(axes, card, caplog, ctl) -> None:
    axes.open()
    card.advance(1e-3)
    axes.read()
    ctl.glitch(2, 5000)
    card.advance(1e-3)
    with caplog.at_level(logging.ERROR):
        assert axes.read().faults == (AxisFault.NONE, AxisFault.NONE, AxisFault.COMMUNICATION)
    assert re.search(r"card axis 2 jumped (4999|5000|5001) counts", caplog.text)  # 5000, give or take the falling arm
    card.advance(1e-3)
    assert axes.read().faults[2] == AxisFault.COMMUNICATION  # latched: the position is lost


def test_pulse_rate_is_clamped_and_counted(axes, card, config, ctl) -> None:
    limit = config.backend.options["max_pulse_rate"]
    axes.open()
    axes.enable()
    axes.write((100.0, -100.0, 0.1))
    assert ctl.pulse_rate(0) == limit[0] and ctl.pulse_rate(1) == -limit[1]
    axes.write((100.0, 0.1, 0.1))
    assert axes.pulse_rate_clamps == [2, 1, 0]


def test_encoder_register_wraps_around_without_a_jump(axes, card, library) -> None:
    vendor(library, "d2610_board_init")()
    vendor(library, "d2610_set_encoder")(0, 2**31 - 40)
    axes.open()
    axes.enable()
    q0 = axes.read().q[0]
    axes.write((0.1, 0.0, 0.0))  # about 4800 counts/s on q1
    for _ in range(50):
        axes.cycle()
        axes.read()
    raw = axes.lib.d2610_get_encoder(0)
    assert raw < 0  # the register wrapped
    moved = card.plant.q[0]
    assert axes.read().q[0] - q0 == pytest.approx(moved, abs=2 / axes.options.counts_per_unit()[0])
    assert axes.read().faults[0] == AxisFault.NONE


# -- lifecycle and stops ------------------------------------------------------------------------
def test_servo_on_only_while_enabled(axes, card, ctl) -> None:
    level = ctl.servo_level
    with pytest.raises(LifecycleError):
        axes.write((0.0, 0.0, 0.0))
    axes.open()
    assert [level(a) for a in range(3)] == [1, 1, 1]
    axes.enable()
    assert [level(a) for a in range(3)] == [0, 0, 0]  # servo_on_level = 0
    axes.close()
    assert [level(a) for a in range(3)] == [1, 1, 1]
    assert ctl.calls("d2610_board_close") == 1


def test_normal_stop_decelerates_then_switches_the_servos_off(axes, card, ctl) -> None:
    axes.open()
    axes.enable()
    axes.write((1.0, -1.0, 0.5))
    card.advance(0.05)
    axes.close()
    assert ctl.calls("d2610_decel_stop") == 3
    assert ctl.last_args("d2610_decel_stop", 2)[1] == axes.options.stop_time
    assert ctl.calls("d2610_emg_stop") == 0
    assert [ctl.pulse_rate(a) for a in range(3)] == [0.0, 0.0, 0.0]
    assert [ctl.servo_level(a) for a in range(3)] == [1, 1, 1]
    assert ctl.api_errors() == 0, ctl.last_error()


def test_abort_stops_every_pulse_output_at_once(axes, card, ctl) -> None:
    axes.open()
    axes.enable()
    axes.write((1.0, -1.0, 0.5))
    card.advance(0.05)
    axes.disable()
    assert ctl.calls("d2610_emg_stop") == 1
    assert ctl.calls("d2610_decel_stop") == 0
    assert [ctl.pulse_rate(a) for a in range(3)] == [0.0, 0.0, 0.0]
    assert [ctl.servo_level(a) for a in range(3)] == [1, 1, 1]


# -- the card's clock and the watchdog relay ------------------------------------------------------
def test_samples_are_stamped_with_the_card_clock(axes, ctl) -> None:
    """The time stamp is the timer axis's pulse count over its rate: the card's time since open."""
    axes.open()
    opened = ctl.time()
    axes.enable()
    for _ in range(25):
        state = axes.read()
        axes.cycle()
    state = axes.read()
    assert state.t == pytest.approx(ctl.time() - opened, abs=1e-9)
    assert state.t >= 25e-3 and state.fresh


def test_a_tick_whose_card_clock_stood_still_is_stale(axes, library, caplog) -> None:
    axes.open()
    axes.enable()
    axes.read()
    axes.cycle()
    assert axes.read().fresh
    vendor(library, "d2610_imd_stop")(axes.options.timer_axis)  # the card's clock stops
    axes.cycle()
    assert not axes.read().fresh
    assert axes.stale_samples == 1
    with caplog.at_level(logging.WARNING):
        axes.hold()
    assert "1 tick(s) since the last report found the card's clock standing" in caplog.text


def test_the_relay_drops_servo_on_when_the_feed_stops(axes, card, ctl) -> None:
    """The controller stops ticking mid-motion (killed, hung): the card keeps pulsing, the relay
    drops servo-on after its time, the driver's next read sees it, and the arm comes to rest:
    q1 coasts against its friction, the brakes hold q2 and d3."""
    relay_time = 0.1  # CardModel's
    axes.open()
    axes.enable()
    for _ in range(100):
        axes.read()
        axes.write((0.5, -0.5, 0.2))
        axes.cycle()
    card.advance(relay_time - 0.002)
    assert all(ctl.drive_on(a) for a in range(3)) and ctl.relay().closed
    card.advance(0.003)
    relay = ctl.relay()
    assert not relay.closed and relay.trips == 1
    assert relay_time <= relay.opened_at - relay.last_edge <= relay_time + 1e-3 + 1e-9  # within a drive period
    assert not any(ctl.drive_on(a) for a in range(3))
    assert ctl.pulse_rate(0) > 0  # the card itself knows nothing: it pulses on
    assert axes.read().faults == (AxisFault.DRIVE,) * 3
    dropped = [ctl.joint(j)[0] for j in range(3)]
    card.advance(1.0)
    settled = [ctl.joint(j)[0] for j in range(3)]
    card.advance(0.5)
    later = [ctl.joint(j)[0] for j in range(3)]
    one_count = [1 / c for c in axes.options.counts_per_unit()]
    assert all(abs(a - b) < c for a, b, c in zip(later, settled, one_count)), (settled, later)  # at rest
    assert settled[1:] == pytest.approx(dropped[1:], abs=5e-3)  # braked under the arm's weight, not fallen


def test_a_pause_at_rest_drops_the_relay_and_the_next_ticks_close_it(axes, card, ctl) -> None:
    """Between passes the session learns and commits without ticking: if that outlasts the relay's
    time, the drives drop onto their brakes at rest, and the next ticks feed the relay closed
    again without a fault."""
    axes.open()
    axes.enable()
    for _ in range(50):
        axes.read()
        axes.write((0.5, -0.5, 0.2))
        axes.cycle()
    axes.hold()  # decelerate to rest
    before = [ctl.joint(j)[0] for j in range(3)]
    card.advance(0.3)  # the pause
    assert not ctl.relay().closed and not any(ctl.drive_on(a) for a in range(3))
    for _ in range(3):
        state = axes.read()
        assert state.faults == (AxisFault.NONE,) * 3
        axes.write((0.0, 0.0, 0.0))
        axes.cycle()
    assert ctl.relay().closed and all(ctl.drive_on(a) for a in range(3))
    assert [ctl.joint(j)[0] for j in range(3)] == pytest.approx(before, abs=5e-3)  # held (the brakes give 4 mrad)


def test_enable_fails_when_the_relay_does_not_close(card, config) -> None:
    """The driver reads the relay's contact on an input the relay is not wired to: it never closes."""
    group = create_for(options(config, relay_input=2))
    group.open()
    with pytest.raises(BackendError, match="watchdog relay fed by output 1 did not close within 0.1 s"):
        group.enable()
    group.close()


def test_the_side_channel_is_found_from_the_options_only_for_the_emulator(card, config, tmp_path,
                                                                          monkeypatch) -> None:
    """A run finds the emulator's controls from the backend's options: the card this process
    serves, or the one at the library's path; none for another library or where nothing serves."""
    with connect(config.backend.options) as found:
        assert found.path == card.path
    card.close()
    monkeypatch.setenv(ENV_PATH, str(tmp_path / "nobody-serves-this"))
    assert connect(config.backend.options) is None
    assert connect({**config.backend.options, "library": "DMC2610.dll"}) is None


# -- configuration errors -----------------------------------------------------------------------
def test_missing_library_names_the_option(config, tmp_path) -> None:
    with pytest.raises(BackendError, match="backend.options.library: cannot load"):
        create_for(options(config, library=str(tmp_path / "nope.so")))


def test_stdcall_needs_windows(config) -> None:
    if hasattr(ctypes, "WinDLL"):
        pytest.skip("Windows has WinDLL")
    with pytest.raises(BackendError, match="backend.options.calling_convention: 'stdcall'"):
        create_for(options(config, calling_convention="stdcall"))


def test_a_library_without_the_functions_is_refused(config) -> None:
    libm = ctypes.util.find_library("m")
    if libm is None:
        pytest.skip("no libm to load")
    with pytest.raises(BackendError, match="has no function d2610_board_init"):
        create_for(options(config, library=libm))


@pytest.mark.parametrize(
    ("change", "message"),
    [
        ({"gear_ratio": [30.0, 30.0]}, "backend.options.gear_ratio: expected 3 values"),
        ({"axes": [0, 0, 2]}, "backend.options.axes: each joint needs its own card axis"),
        ({"min_pulse_rate": [1.0, 1e6, 1.0]}, "backend.options.min_pulse_rate: 1e\\+06 on axis 2"),
        ({"quadrature": [3, 4, 4]}, "backend.options.quadrature.0"),
        ({"encoder_lines": 5}, "backend.options.encoder_lines: unknown key"),
        ({"timer_axis": 2}, "backend.options.timer_axis: card axis 2 drives a joint"),
    ],
)
def test_bad_options_name_their_path(config, change, message) -> None:
    with pytest.raises(BackendError, match=message):
        create_for(options(config, **change))
