"""The compiled plant: Plant.step in C (sim_backend/native/arm_plant.c), loaded with ctypes.

The Python Plant stays the reference; NativePlant is the same Plant (state, disturbance
switching, set_state) whose ``step`` hands the arithmetic to C, which rounds exactly as the
Python code does (tests/test_native_plant.py compares whole passes). A step costs about
0.9 us here, most of it the ctypes call, against 11-19 us in Python.

``[plant] integrator`` picks it: "native" requires it, "python" never builds it, "auto" uses
it when the library can be built and otherwise falls back to the Python plant with one warning
per process.
"""

from __future__ import annotations

import ctypes
import functools
import logging
import struct
from collections.abc import Callable

from mypy_extensions import mypyc_attr

from railc_hil import compiled
from railc_hil.model.deicing_arm import DeicingArm
from railc_hil.model.disturbance import MAX_TERMS, Disturbance, Sinusoid
from railc_hil.model.friction import ViscousCoulombFriction
from railc_hil.model.manipulator import Manipulator, Vector
from railc_hil.model.plant_spec import PlantSpec
from sim_backend import native_build
from sim_backend.plant import Plant

log = logging.getLogger(__name__)

ABI = 5  # ARM_PLANT_ABI of arm_plant.c
N = 3
STATE_LEN = 3 * N + 1  # q, qdot, t, tau
# struct formats of the state array (native doubles): the torque at its end, q qdot t
_TAU, _OUT = f"{N}d", f"{2 * N + 1}d"
_pack_into, _unpack_from = struct.pack_into, struct.unpack_from
_D3 = ctypes.c_double * N
_TERMS_D3 = _D3 * MAX_TERMS
TERM_SINUSOID, TERM_STEP = 0, 1  # the term kinds of arm_plant.c


class ArmPlantParams(ctypes.Structure):
    """ArmPlantParams of arm_plant.c, field for field."""

    _fields_ = [
        *((name, ctypes.c_double) for name in ("d11_m1", "m2", "m3", "l1", "l2", "m3l2", "d22", "g2", "g3")),
        ("viscous", _D3),
        ("coulomb", _D3),
        ("amplitude", _TERMS_D3),
        ("omega", _TERMS_D3),
        ("phase", _TERMS_D3),
        ("time", ctypes.c_double * MAX_TERMS),
        ("kind", ctypes.c_int * MAX_TERMS),
        ("n_terms", ctypes.c_int),
        ("friction_on", ctypes.c_int),
    ]


class ArmPlant(ctypes.Structure):
    """ArmPlant of arm_plant.c: the parameters, the state array, dt and substeps, so a step is a
    call with one argument (a plain address, not an argtypes pointer: cheaper still)."""

    _fields_ = [("params", ArmPlantParams), ("state", ctypes.c_double * STATE_LEN), ("dt", ctypes.c_double),
                ("substeps", ctypes.c_int)]


_ADVANCE = ctypes.CFUNCTYPE(ctypes.c_int, ctypes.c_void_p)
_STATE_OFFSET = ArmPlant.state.offset
_TAU_OFFSET = _STATE_OFFSET + (2 * N + 1) * ctypes.sizeof(ctypes.c_double)
# arm_plant.c's error codes as the exceptions the Python plant raises for the same state.
_ERRORS: dict[int, Callable[[], Exception]] = {
    1: lambda: ValueError("math domain error"),
    2: lambda: ZeroDivisionError("float division by zero"),
    3: lambda: ValueError("substeps must be >= 1"),
}
# A step's result through the compiled build's extension: (q, qdot, t), or an error code.
Stepped = tuple[tuple[float, ...], tuple[float, ...], float]
Advance = Callable[[int, Vector], "Stepped | int"]


@functools.cache
def fast_advance() -> Advance | None:
    """arm_plant.c's step without ctypes (sim_backend/native/arm_plant_step.c, built with the wheel),
    for the compiled tick path only: the interpreted build keeps the ctypes call, so the two
    builds can be measured side by side. None where it is not built or does not match."""
    if not compiled.build().compiled:
        return None
    try:
        from sim_backend import _arm_plant_step  # type: ignore[attr-defined]
    except ImportError:
        return None
    if tuple(_arm_plant_step.layout()) != (ABI, ctypes.sizeof(ArmPlant), STATE_LEN):
        log.warning("sim_backend._arm_plant_step does not match this module's ABI; stepping through ctypes")
        return None
    advance: Advance = _arm_plant_step.advance
    return advance


@functools.cache
def _loaded() -> ctypes.CDLL | native_build.NativeBuildError:
    """Build and load once per process; a failure is kept too, so it is not retried per plant."""
    try:
        path = native_build.build("arm_plant", native_build.package_source("sim_backend", "native/arm_plant.c"))
        lib = ctypes.PyDLL(str(path))  # holds the GIL: a step is 0.2 us, less than releasing and retaking it
    except OSError as exc:
        return native_build.NativeBuildError(f"cannot load the compiled plant: {exc}")
    except native_build.NativeBuildError as exc:
        return exc
    found = lib.arm_plant_abi(), lib.arm_plant_size(), lib.arm_plant_state_len(), lib.arm_plant_max_terms()
    expected = ABI, ctypes.sizeof(ArmPlant), STATE_LEN, MAX_TERMS
    if found != expected:
        return native_build.NativeBuildError(
            f"{path}: ABI {found[0]}, plant {found[1]} B, state {found[2]}, {found[3]} disturbance terms do not "
            f"match this module's ({expected[0]}, {expected[1]} B, {expected[2]}, {expected[3]})")
    return lib


def load_library() -> ctypes.CDLL:
    """The compiled plant's library; NativeBuildError if it cannot be built or loaded here."""
    found = _loaded()
    if isinstance(found, native_build.NativeBuildError):
        raise found
    return found


@mypyc_attr(allow_interpreted_subclasses=True)
class NativePlant(Plant):
    """Plant with ``step`` in C. Only the de-icing arm (its constants are the C code's)."""

    def __init__(
        self,
        lib: ctypes.CDLL,
        model: DeicingArm,
        friction: ViscousCoulombFriction | None,
        disturbance: Disturbance | None,
    ) -> None:
        if model.n != N:
            raise ValueError(f"the compiled plant models {N} axes, the arm has {model.n}")
        super().__init__(model, friction, disturbance)
        self._plant = ArmPlant(ArmPlantParams(*model.integration_constants()))
        self._params = self._plant.params  # a view into _plant
        if friction is not None:
            self._params.viscous, self._params.coulomb = _D3(*friction.viscous), _D3(*friction.coulomb)
            self._params.friction_on = 1
        self._advance = functools.partial(_ADVANCE(("arm_plant_advance", lib)), ctypes.addressof(self._plant))
        self._address = ctypes.addressof(self._plant)
        self._fast = fast_advance()
        self._dt, self._substeps = 0.0, 0  # what _plant holds (0: nothing yet)
        self._loaded_terms: Disturbance | None = None  # the terms _params holds now
        # what the last step left in _plant.state
        self._out_q: tuple[float, ...] | None = None
        self._out_qdot: tuple[float, ...] | None = None
        self._out_t: float | None = None

    def _load_disturbance(self, d: Disturbance | None) -> None:
        """The emulator switches the disturbance's terms per pass (on, off, a new phase): copy
        the acting ones in, in their order."""
        p = self._params
        terms = d.terms if d is not None else ()
        for k, term in enumerate(terms):
            p.amplitude[k] = _D3(*term.amplitude)
            if isinstance(term, Sinusoid):
                p.kind[k], p.omega[k], p.phase[k] = TERM_SINUSOID, _D3(*term.omega), _D3(*term.phase)
            else:
                p.kind[k], p.time[k] = TERM_STEP, term.time
        p.n_terms = len(terms)
        self._loaded_terms = d

    def step(self, tau: Vector, dt: float, substeps: int) -> None:
        """The state stays in the C array between steps: only the torque is copied in, unless
        someone set q, qdot or t since the last step (set_state, a new pass's t = 0), which the
        identity of the tuples read out last and the value of t tell (compiled, t is a C double,
        which has no identity)."""
        if self.acting is not self._loaded_terms:
            self._load_disturbance(self.acting)
        if dt != self._dt or substeps != self._substeps:
            self._dt, self._substeps = self._plant.dt, self._plant.substeps = dt, substeps
        s = self._plant
        if not (self.q is self._out_q and self.qdot is self._out_qdot and self.t == self._out_t):
            _pack_into(_OUT, s, _STATE_OFFSET, *self.q, *self.qdot, self.t)
        fast = self._fast
        if fast is not None:
            out = fast(self._address, tau)
            if isinstance(out, int):
                raise _ERRORS[out]()
            q, qdot, t = out
        else:
            _pack_into(_TAU, s, _TAU_OFFSET, *tau)
            rc = self._advance()
            if rc:
                raise _ERRORS[rc]()
            x = _unpack_from(_OUT, s, _STATE_OFFSET)
            q, qdot, t = x[0:3], x[3:6], x[6]
        self.q = self._out_q = q
        self.qdot = self._out_qdot = qdot
        self.t = self._out_t = t


def make_plant(
    integrator: str,
    model: Manipulator,
    friction: ViscousCoulombFriction | None,
    disturbance: Disturbance | None,
) -> Plant:
    """The plant ``[plant] integrator`` asks for: python, native (NativeBuildError if it cannot
    be built), or auto (native if it can be built, else Python after one warning per process).
    The C code is the de-icing arm's: another model is always integrated in Python."""
    if integrator == "python" or (integrator == "auto" and not isinstance(model, DeicingArm)):
        return Plant(model, friction, disturbance)
    if not isinstance(model, DeicingArm):
        raise native_build.NativeBuildError(f"the compiled plant models the de-icing arm, not {type(model).__name__}")
    try:
        lib = load_library()
    except native_build.NativeBuildError as exc:
        if integrator == "native":
            raise
        _warn_once(str(exc).splitlines()[0])
        return Plant(model, friction, disturbance)
    return NativePlant(lib, model, friction, disturbance)


def plant_for(spec: PlantSpec) -> Plant:
    """The plant of an emulator's PlantSpec, integrated as its ``integrator`` asks (make_plant):
    the in-process ``sim`` and the emulators behind the CAN, Modbus and DMC2610 wires alike."""
    return make_plant(spec.integrator, spec.arm, spec.friction, spec.disturbance)


@functools.cache
def _warn_once(reason: str) -> None:
    log.warning("compiled plant unavailable (%s); using the Python plant, about 10x slower", reason)
