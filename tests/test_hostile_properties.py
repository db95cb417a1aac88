"""Issue 12, where the inputs are many: any config, CSV reference or profile file is either
accepted within the limits or refused with the module's own error, never another exception
(which would be a traceback at the command line), and what is accepted is usable."""

from __future__ import annotations

import contextlib
import io
import json
import math
import zipfile
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, event, given, settings
from hypothesis import strategies as st

from railc_hil.app import limits_check
from railc_hil.app.assemble import make_law, make_reference
from railc_hil.app.cli import main
from railc_hil.app.config import ConfigError, parse_config
from railc_hil.control.trajectory import TrajectoryError, from_csv
from railc_hil.data.profile_file import ProfileError, read_profile, write_profile
from railc_hil.data.store import StoredProfile

FUZZ = settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])


# -- configs -----------------------------------------------------------------------------------

def toml_value(value) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        return "nan" if math.isnan(value) else ("inf" if value == math.inf else "-inf" if value == -math.inf
                                                 else repr(value))
    if isinstance(value, str):
        return json.dumps(value)
    return "[" + ", ".join(toml_value(v) for v in value) + "]"


def to_toml(sections: dict[str, dict[str, object]]) -> str:
    return "".join(f"[{name}]\n" + "".join(f"{k} = {toml_value(v)}\n" for k, v in body.items())
                   for name, body in sections.items())


numbers = st.one_of(
    st.integers(min_value=-(10**30), max_value=10**30),
    st.floats(allow_nan=True, allow_infinity=True),
    st.sampled_from([0, 1, -1, 1e-300, 1e-12, 1e-9, 1e-3, 0.5, 2.0, 1e3, 1e9, 1e300]),
)
scalars = st.one_of(numbers, st.booleans(), st.text(max_size=8))
per_axis = st.lists(numbers, min_size=0, max_size=5)
FIELDS = {
    "run": {"iterations": numbers},
    "timing": {"sample_time": numbers, "duration": numbers},
    "schedule": {"kind": st.sampled_from(["constant", "affine", "geometric", "other"]), "beta": numbers,
                 "slope": numbers, "ratio": numbers, "kp_max": per_axis},
    "gains": {"kp": per_axis, "kd": per_axis},
    "reference": {"amplitude": per_axis, "omega": per_axis, "offset": per_axis},
    "reset": {"settle_time": numbers, "max_velocity": per_axis, "mode": st.sampled_from(["auto", "move", "x"])},
    "safety": {"position_min": per_axis, "position_max": per_axis, "velocity_max": per_axis},
    "limits": {"command": per_axis},
    "learning": {"law": st.sampled_from(["railc", "railc-lead", "railc-q", "pd", "nope"]), "lead": numbers,
                 "q_cutoff": numbers, "alpha": numbers},
    "service": {"passes": numbers, "period": numbers},
    "plant": {"substeps": numbers},
    "telemetry": {"enabled": scalars, "sample_rate": numbers},
}


@st.composite
def configs(draw) -> dict[str, dict[str, object]]:
    sections = {}
    for section in draw(st.sets(st.sampled_from(sorted(FIELDS)), min_size=1, max_size=5)):
        keys = draw(st.sets(st.sampled_from(sorted(FIELDS[section])), min_size=1))
        sections[section] = {k: draw(FIELDS[section][k]) for k in keys}
        if draw(st.integers(0, 9)) == 0:
            sections[section]["bogus"] = draw(scalars)
    return sections


@FUZZ
@given(sections=configs())
def test_any_config_is_accepted_within_budget_or_refused_as_config_error(sections) -> None:
    text = to_toml(sections)
    try:
        config = parse_config(text, "fuzz.toml")
    except ConfigError as exc:
        assert exc.lines and all(line.startswith("fuzz.toml: ") for line in exc.lines)
        event("refused by the config")
        return
    try:
        reference = make_reference(config)
    except TrajectoryError:
        event("refused as a reference")
        return
    event("accepted")
    assert reference.n_samples <= limits_check.max_samples(reference.n_axes, limits_check.law_bytes(config))
    with contextlib.suppress(ConfigError):  # a lead longer than the pass, say
        make_law(config, reference.n_samples)


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(sections=configs(), raw=st.binary(max_size=40))
def test_the_cli_on_any_config_exits_0_or_2_with_lines_naming_it(tmp_path_factory, capsys, sections, raw) -> None:
    folder = tmp_path_factory.mktemp("cfg")
    sections.setdefault("store", {})["path"] = str(folder / "s.sqlite")
    path = folder / "c.toml"
    path.write_bytes(to_toml(sections).encode() + raw)
    try:
        code = main(["runs", "--config", str(path)])
    except SystemExit as exc:
        code = exc.code
    err = capsys.readouterr().err
    assert code in (0, 2), err
    assert code == 0 or all(line.startswith(("config error: ", "error: ")) for line in err.strip().splitlines())


# -- CSV references ------------------------------------------------------------------------------

TS = 0.01
COLUMNS = ["t", "q1", "q2", "q3", "qdot1", "qdot2", "qdot3", "qddot1", "qddot2", "qddot3"]
cells = st.one_of(st.floats(allow_nan=True, allow_infinity=True).map(repr), st.sampled_from(["", "nan", "x", " 1 "]),
                  st.integers(-5, 5).map(str))


@st.composite
def csv_files(draw) -> bytes:
    header = draw(st.lists(st.one_of(st.sampled_from(COLUMNS), st.text(max_size=4)), max_size=11))
    rows = draw(st.integers(0, 6))
    lines = [",".join(header)]
    for k in range(rows):
        lines.append(",".join(repr(k * TS) if h == "t" and draw(st.booleans()) else draw(cells) for h in header))
    body = "\n".join(lines).encode()
    if draw(st.booleans()):
        body = b"\xef\xbb\xbf" + body
    if draw(st.integers(0, 4)) == 0:
        cut = draw(st.integers(0, len(body)))
        body = body[:cut] + draw(st.binary(max_size=8)) + body[cut:]
    return body


@FUZZ
@given(body=csv_files())
def test_any_csv_file_is_a_reference_or_a_reference_error(tmp_path_factory, body) -> None:
    path = tmp_path_factory.mktemp("csv") / "r.csv"
    path.write_bytes(body)
    try:
        ref = from_csv(path, TS, 3, max_samples=1000)
    except TrajectoryError as exc:
        assert str(path) in str(exc)
        event("refused")
        return
    event("accepted")
    assert ref.n_axes == 3 and 3 <= ref.n_samples <= 1000
    assert all(np.isfinite(a).all() for a in (ref.q, ref.qdot, ref.qddot))


@FUZZ
@given(amplitude=st.floats(0.01, 3.0), omega=st.floats(0.1, 20.0), digits=st.integers(6, 17),
       rows=st.integers(3, 400), accelerations=st.booleans())
def test_exact_derivatives_rounded_to_six_digits_or_more_are_accepted(tmp_path_factory, amplitude, omega, digits,
                                                                      rows, accelerations) -> None:
    """No false refusals: a planner's own exact derivatives, printed with limited precision."""
    t = np.arange(rows) * TS
    arg = omega * t
    q = amplitude * np.sin(arg)
    qd = amplitude * omega * np.cos(arg)
    qdd = -amplitude * omega**2 * np.sin(arg)
    columns = {"t": t, **{f"q{j}": q for j in (1, 2, 3)}, **{f"qdot{j}": qd for j in (1, 2, 3)}}
    if accelerations:
        columns |= {f"qddot{j}": qdd for j in (1, 2, 3)}
    assume(np.ptp(q) > 1e-3 and (not accelerations or np.ptp(qd) > 1e-3))
    lines = [",".join(columns)] + [",".join(f"{columns[c][k]:.{digits}g}" for c in columns) for k in range(rows)]
    path = tmp_path_factory.mktemp("csv") / "r.csv"
    path.write_text("\n".join(lines) + "\n")
    ref = from_csv(path, TS, 3)
    assert ref.n_samples == rows


# -- profile files -------------------------------------------------------------------------------

N = 40


def valid_profile_bytes(tmp: Path) -> bytes:
    ff = np.random.default_rng(0).normal(size=(N, 3))
    write_profile(tmp / "p.npz", StoredProfile(0, 3, (30.0,) * 3, (30.0,) * 3, TS, ff))
    return (tmp / "p.npz").read_bytes()


def rebuilt(members: dict[str, bytes]) -> bytes:
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w") as z:
        for name, data in members.items():
            z.writestr(name, data)
    return buf.getvalue()


arrays = st.one_of(
    st.just(np.zeros((N, 3))), st.just(np.zeros((N + 1, 3))), st.just(np.zeros((N, 3), dtype=np.float32)),
    st.just(np.array([1, "x"], dtype=object)), st.just(np.array("text")), st.just(np.array(1e300)),
    st.just(np.full((N, 3), np.inf)), st.just(np.zeros((2, 2, 2))), st.just(np.array([-1.0, 2.0, 3.0])),
    st.just(np.array(-5)), st.just(np.zeros(0)),
)


@st.composite
def profile_files(draw, tmp: Path) -> bytes:
    raw = valid_profile_bytes(tmp)
    how = draw(st.sampled_from(["flip", "truncate", "member", "header", "drop"]))
    if how == "flip":
        data = bytearray(raw)
        for _ in range(draw(st.integers(1, 8))):
            data[draw(st.integers(0, len(data) - 1))] = draw(st.integers(0, 255))
        return bytes(data)
    if how == "truncate":
        return raw[:draw(st.integers(0, len(raw) - 1))]
    with zipfile.ZipFile(io.BytesIO(raw)) as z:
        members = {i.filename: z.read(i) for i in z.infolist()}
    name = draw(st.sampled_from(sorted(members)))
    if how == "drop":
        del members[name]
    elif how == "member":
        out = io.BytesIO()
        np.lib.format.write_array(out, draw(arrays), allow_pickle=True)
        members[name] = out.getvalue()
    else:  # a header that declares another shape, the data unchanged
        shape = draw(st.sampled_from([(10**9, 3), (N, 3), (N - 1, 3), (N, 2), (), (2**62, 2**62)]))
        header = io.BytesIO()
        np.lib.format.write_array_header_1_0(header, {"descr": "<f8", "fortran_order": False, "shape": shape})
        old = members[name]
        members[name] = header.getvalue() + old[old.index(b"\n") + 1:]
    return rebuilt(members)


@FUZZ
@given(data=st.data())
def test_any_damaged_profile_file_is_a_profile_error(tmp_path_factory, data) -> None:
    tmp = tmp_path_factory.mktemp("npz")
    body = data.draw(profile_files(tmp))
    path = tmp / "fuzzed.npz"
    path.write_bytes(body)
    try:
        profile = read_profile(path, (N, 3))
    except ProfileError as exc:
        assert str(path) in str(exc)
        event(f"refused: {str(exc).removeprefix(str(path) + ': ').split(' ')[0]}")
        return
    event("accepted")
    assert profile.feedforward.shape == (N, 3) and np.isfinite(profile.feedforward).all()


def test_an_untouched_profile_file_is_read(tmp_path) -> None:
    """The strategy's starting point is valid, so what the fuzz refuses is what it changed."""
    (tmp_path / "ok.npz").write_bytes(valid_profile_bytes(tmp_path))
    assert read_profile(tmp_path / "ok.npz", (N, 3)).feedforward.shape == (N, 3)


@pytest.mark.parametrize("shape", [(10**9, 3), (N, 2)])
def test_a_header_lie_is_refused_before_loading(tmp_path, shape) -> None:
    raw = valid_profile_bytes(tmp_path)
    with zipfile.ZipFile(io.BytesIO(raw)) as z:
        members = {i.filename: z.read(i) for i in z.infolist()}
    header = io.BytesIO()
    np.lib.format.write_array_header_1_0(header, {"descr": "<f8", "fortran_order": False, "shape": shape})
    old = members["feedforward.npy"]
    members["feedforward.npy"] = header.getvalue() + old[old.index(b"\n") + 1:]
    (tmp_path / "lie.npz").write_bytes(rebuilt(members))
    with pytest.raises(ProfileError, match="does not match"):
        read_profile(tmp_path / "lie.npz", (N, 3))
