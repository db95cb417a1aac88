"""Profile files: bit-exact round trip, atomic writes, and a named refusal for every bad file."""

from __future__ import annotations

import os

import numpy as np
import pytest

from railc_hil.data.profile_file import FORMAT, ProfileError, check_profile_fits, read_profile, write_profile
from railc_hil.data.store import StoredProfile, array_checksum

N, NAX, TS = 40, 3, 0.002


@pytest.fixture
def prof() -> StoredProfile:
    rng = np.random.default_rng(20)
    return StoredProfile(4, 7, (30.0, 31.5, 1e-300), (1.0, 2.0, 3.0), TS, rng.normal(size=(N, NAX)) * 1e3)


def fields(path) -> dict[str, np.ndarray]:
    with np.load(path, allow_pickle=False) as npz:
        return {k: npz[k] for k in npz.files}


def rewrite(path, arrays: dict[str, np.ndarray]) -> None:
    with open(path, "wb") as f:
        np.savez(f, **arrays)


def test_round_trip_is_bit_exact(tmp_path, prof) -> None:
    path = tmp_path / "p.npz"
    write_profile(path, prof)
    back = read_profile(path)
    assert back.feedforward.dtype == np.float64 and back.feedforward.tobytes() == prof.feedforward.tobytes()
    assert (back.run_id, back.iteration, back.kp, back.kd, back.sample_time) == (4, 7, prof.kp, prof.kd, TS)
    raw = fields(path)
    assert str(raw["format"]) == FORMAT and str(raw["sha256"]) == array_checksum(prof.feedforward)
    assert raw["kp"].shape == (NAX,) and raw["iteration"].shape == ()
    assert [p.name for p in tmp_path.iterdir()] == ["p.npz"]  # no temp file left, no ".npz" appended
    check_profile_fits(back, NAX, N, TS)


def test_file_written_by_another_tool_without_run_id(tmp_path, prof) -> None:
    path = tmp_path / "other.profile"  # any name: the format is in the content
    ff = prof.feedforward
    rewrite(path, {"format": np.array(FORMAT), "feedforward": ff, "kp": np.array([1, 2, 3]),
                   "kd": np.zeros(3), "sample_time": np.array(TS), "iteration": np.array(0),
                   "sha256": np.array(array_checksum(ff))})
    back = read_profile(path)
    assert back.run_id == 0 and back.kp == (1.0, 2.0, 3.0) and np.array_equal(back.feedforward, ff)


def test_write_is_atomic_on_failure(tmp_path, prof, monkeypatch) -> None:
    path = tmp_path / "p.npz"
    write_profile(path, prof)
    before = path.read_bytes()

    def crash(*args: object, **kw: object) -> None:
        raise OSError("disk full")

    monkeypatch.setattr(os, "replace", crash)
    changed = StoredProfile(4, 8, prof.kp, prof.kd, TS, prof.feedforward + 1)
    with pytest.raises(OSError, match="disk full"):
        write_profile(path, changed)
    assert path.read_bytes() == before and [p.name for p in tmp_path.iterdir()] == ["p.npz"]


def test_writer_refuses_non_finite(tmp_path, prof) -> None:
    prof.feedforward[0, 0] = np.inf
    with pytest.raises(ProfileError, match="non-finite"):
        write_profile(tmp_path / "p.npz", prof)
    assert not (tmp_path / "p.npz").exists()


@pytest.mark.parametrize(
    ("n_axes", "n_samples", "ts", "words"),
    [
        (NAX, N + 10, TS, ["shape does not match", f"expected {N + 10} samples", f"found ({N}, {NAX})"]),
        (2, N, TS, ["axis count does not match", "expected 2 axes, found 3"]),
        (NAX, N, 0.001, ["sample time does not match", "expected 0.001 s, found 0.002 s"]),
    ],
)
def test_profile_that_does_not_fit(prof, n_axes, n_samples, ts, words) -> None:
    with pytest.raises(ProfileError) as err:
        check_profile_fits(prof, n_axes, n_samples, ts)
    message = str(err.value)
    assert message.startswith("profile of run 4 iteration 7: ")
    for w in words:
        assert w in message
    others = {"shape does not match", "axis count does not match", "sample time does not match"} - {words[0]}
    assert not any(o in message for o in others)


def test_all_mismatches_are_named_and_source_prefixes(prof) -> None:
    with pytest.raises(ProfileError) as err:
        check_profile_fits(prof, 2, 10, 0.01, source="cell.npz")
    m = str(err.value)
    assert m.startswith("cell.npz: ")
    assert "shape does not match" in m and "axis count does not match" in m and "sample time does not match" in m


def test_edited_feedforward_fails_checksum(tmp_path, prof) -> None:
    path = tmp_path / "p.npz"
    write_profile(path, prof)
    arrays = fields(path)
    arrays["feedforward"] = arrays["feedforward"].copy()
    arrays["feedforward"][5, 2] += 1e-9
    rewrite(path, arrays)
    with pytest.raises(ProfileError, match=f"{path}: feedforward fails its checksum"):
        read_profile(path)


def test_missing_key(tmp_path, prof) -> None:
    path = tmp_path / "p.npz"
    write_profile(path, prof)
    arrays = fields(path)
    del arrays["kd"], arrays["sha256"]
    rewrite(path, arrays)
    with pytest.raises(ProfileError, match="missing kd, sha256"):
        read_profile(path)


def test_wrong_format_tag(tmp_path, prof) -> None:
    path = tmp_path / "p.npz"
    write_profile(path, prof)
    rewrite(path, fields(path) | {"format": np.array("railc-hil-profile/9")})
    with pytest.raises(ProfileError, match="format is railc-hil-profile/9, expected railc-hil-profile/1"):
        read_profile(path)


def test_nan_inside_with_a_matching_checksum(tmp_path, prof) -> None:
    """A producer that checksummed a NaN profile: the checksum passes, finiteness does not."""
    path = tmp_path / "p.npz"
    write_profile(path, prof)
    ff = prof.feedforward.copy()
    ff[[1, 9], 0] = np.nan
    rewrite(path, fields(path) | {"feedforward": ff, "sha256": np.array(array_checksum(ff))})
    with pytest.raises(ProfileError, match="2 non-finite values"):
        read_profile(path)


def test_nan_gain(tmp_path, prof) -> None:
    path = tmp_path / "p.npz"
    write_profile(path, prof)
    rewrite(path, fields(path) | {"kp": np.array([1.0, np.nan, 2.0])})
    with pytest.raises(ProfileError, match="kp or kd has non-finite"):
        read_profile(path)


def test_not_an_npz(tmp_path) -> None:
    text = tmp_path / "notes.txt"
    text.write_text("feedforward = 1, 2, 3\n")
    with pytest.raises(ProfileError, match=f"{text}: not an npz file"):
        read_profile(text)
    single = tmp_path / "ff.npy"
    np.save(single, np.zeros((N, NAX)))
    with pytest.raises(ProfileError, match="not an npz file"):
        read_profile(single)


def test_truncated_npz(tmp_path, prof) -> None:
    path = tmp_path / "p.npz"
    write_profile(path, prof)
    path.write_bytes(path.read_bytes()[:300])
    with pytest.raises(ProfileError, match=f"{path}: damaged npz file"):
        read_profile(path)


def test_unreadable_file(tmp_path, prof, monkeypatch) -> None:
    """(chmod 000 does not stop root, so the refusal is simulated where numpy opens the file.)"""
    path = tmp_path / "p.npz"
    write_profile(path, prof)

    def denied(*args: object, **kw: object) -> None:
        raise PermissionError(13, "Permission denied", str(path))

    monkeypatch.setattr(np, "load", denied)
    with pytest.raises(ProfileError, match=f"{path}: unreadable \\(Permission denied\\)"):
        read_profile(path)


def test_pickled_object_array_is_not_loaded(tmp_path) -> None:
    path = tmp_path / "p.npz"
    with open(path, "wb") as f:
        np.savez(f, feedforward=np.array([{"a": 1}], dtype=object))
    with pytest.raises(ProfileError, match="pickled"):
        read_profile(path)


def test_missing_file_and_folder(tmp_path) -> None:
    with pytest.raises(ProfileError, match="no such file"):
        read_profile(tmp_path / "absent.npz")
    with pytest.raises(ProfileError, match="not a file"):
        read_profile(tmp_path)


def test_wrong_kinds_of_arrays(tmp_path, prof) -> None:
    path = tmp_path / "p.npz"
    write_profile(path, prof)
    good = fields(path)
    ff32 = prof.feedforward.astype(np.float32)
    rewrite(path, good | {"feedforward": ff32, "sha256": np.array(array_checksum(ff32))})
    with pytest.raises(ProfileError, match="float64"):
        read_profile(path)
    rewrite(path, good | {"iteration": np.array([1, 2])})
    with pytest.raises(ProfileError, match="iteration must be a scalar"):
        read_profile(path)
    rewrite(path, good | {"kp": np.ones(2)})
    with pytest.raises(ProfileError, match="kp has 2 gains, feedforward 3 axes"):
        read_profile(path)
    rewrite(path, good | {"sample_time": np.array(-1.0)})
    with pytest.raises(ProfileError, match="sample_time must be"):
        read_profile(path)


def test_learning_gain_round_trips_and_is_optional(tmp_path, prof) -> None:
    from dataclasses import replace

    path = tmp_path / "p.npz"
    write_profile(path, replace(prof, learning_gain=0.375))
    assert read_profile(path).learning_gain == 0.375
    write_profile(path, prof)
    assert "learning_gain" not in fields(path) and read_profile(path).learning_gain is None
    with pytest.raises(ProfileError, match="learning_gain must be a finite value > 0"):
        write_profile(path, replace(prof, learning_gain=-1.0))
