"""The run descriptor: built once when a run is created, kept in the store (schema 6, an additive
migration; older stores still read, their runs' descriptors recovered), read back one way, and
read from JSON only after it is checked (a message may come from any peer)."""

from __future__ import annotations

import json
import sqlite3

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from railc_hil.app.assemble import create_backend, make_law, make_reference
from railc_hil.app.config import effective_toml, load_config
from railc_hil.app.run_descriptor import describe_run
from railc_hil.data.descriptor import FORMAT, DescriptorError, RunDescriptor, reference_digest
from railc_hil.data.store import MIGRATIONS, SCHEMA_V1, SCHEMA_VERSION, Store, StoreError
from tests.conftest import CONFIGS
from tests.descriptors import descriptor

SHIPPED = ("sim.toml", "planar-2link.toml", "scara-4joint.toml", "dmc2610.toml")


@pytest.mark.parametrize("name", SHIPPED)
def test_a_shipped_configs_descriptor_names_its_joints_units_law_and_model(name) -> None:
    config = load_config(CONFIGS / name)
    reference = make_reference(config)
    law = make_law(config, reference.n_samples, reference=reference)
    axes = create_backend(config) if config.backend.name == "sim" else None
    mode = axes.command_mode if axes is not None else None
    if mode is None:  # the card's driver needs its library to be made: its mode is the config's
        from railc_hil.hal.axes import CommandMode

        mode = CommandMode(config.learning.command_mode)
    d = describe_run(config, reference, law, mode)
    assert d.joint_names == tuple(j.name for j in config.joints)
    assert d.position_units == tuple("m" if j.kind == "prismatic" else "rad" for j in config.joints)
    assert d.command_mode == config.learning.command_mode == mode.value
    assert (d.sample_time, d.n_samples, d.backend) == (config.timing.sample_time, reference.n_samples,
                                                      config.backend.name)
    assert (d.law.name, d.law.initial) == (config.learning.law, config.learning.initial)
    assert d.law.learning_gain == law.learning_gain and set(d.law.settings) == set(config.learning.spec.settings
                                                                                   .model_fields)
    assert d.model.name == config.model.kind and d.model.parameters == config.model.parameters()
    assert d.reference.sha256 == reference_digest(reference.q, reference.qdot, reference.qddot)
    assert RunDescriptor.from_json(json.loads(json.dumps(d.to_json()))) == d


def test_units_follow_the_kind_and_the_command_mode() -> None:
    d = descriptor(command_mode="velocity")
    joints = d.to_json()["joints"]
    assert [j["units"] for j in joints] == [{"position": "rad", "velocity": "rad/s", "command": "rad/s"}] * 2 + [
        {"position": "m", "velocity": "m/s", "command": "m/s"}]
    assert descriptor(command_mode="torque").command_units == ("N·m", "N·m", "N")


@pytest.mark.parametrize("change, problem", [
    ({"format": "railc-hil-run/0"}, "format 'railc-hil-run/0'"),
    ({"joints": []}, "joints must be a list of 1 to 64"),
    ({"joints": [{"name": "a", "kind": "revolute"}] * 2}, "joint names must be distinct"),
    ({"joints": [{"name": "a", "kind": "helical"}]}, "joints.0.kind"),
    ({"command_mode": "current"}, "command_mode 'current'"),
    ({"sample_time": -1.0}, "sample_time and n_samples must be > 0"),
    ({"law": "railc"}, "law"),
])
def test_a_malformed_descriptor_is_refused_by_name(change, problem) -> None:
    with pytest.raises(DescriptorError, match=problem):
        RunDescriptor.from_json({**descriptor().to_json(), **change})


json_values = st.recursive(st.none() | st.booleans() | st.floats() | st.integers() | st.text(max_size=8),
                           lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=8), inner,
                                                                                       max_size=4), max_leaves=20)


@settings(max_examples=300, deadline=None)
@given(st.dictionaries(st.sampled_from(["format", "joints", "command_mode", "sample_time", "n_samples", "backend",
                                        "law", "model", "reference", "other"]), json_values))
def test_whatever_a_peer_sends_is_a_descriptor_or_a_descriptor_error(fields) -> None:
    data = {**descriptor().to_json(), **fields}
    try:
        found = RunDescriptor.from_json(data)
    except DescriptorError:
        return
    assert 1 <= found.n_joints <= 64 and len(set(found.joint_names)) == found.n_joints


def test_the_store_keeps_the_descriptor_a_run_was_created_with(tmp_path) -> None:
    d = descriptor("arimoto-p", n_axes=4, n_samples=77, command_mode="velocity")
    with Store(tmp_path / "s.sqlite") as store:
        run = store.create_run(d, "[run]\n")
        assert store.run_info(run).descriptor == d and store.runs()[0].descriptor == d
        info = store.run_info(run)
        assert (info.law, info.n_axes, info.n_samples) == ("arimoto-p", 4, 77)
    with Store(tmp_path / "s.sqlite", read_only=True) as store:
        assert store.run_info(run).to_json()["descriptor"] == d.to_json()


def v5_store(path, config_toml: str) -> None:
    """A store as railc-hil wrote it at schema version 5 (before the descriptor), one finished run."""
    db = sqlite3.connect(path, isolation_level=None)
    for statement in SCHEMA_V1:
        db.execute(statement)
    db.execute("INSERT INTO schema_version VALUES (1)")
    for version in range(2, 6):
        for statement in MIGRATIONS[version]:
            db.execute(statement)
    db.execute("UPDATE schema_version SET version = 5")
    db.execute("PRAGMA application_id = 1380010316")
    db.execute("PRAGMA user_version = 5")
    db.execute("INSERT INTO runs (created_at, law, backend, n_axes, sample_time, n_samples, config_toml, status)"
               " VALUES ('2026-01-01T00:00:00+00:00', 'railc', 'sim', 2, 0.001, 500, ?, 'completed')",
               (config_toml,))
    db.close()


def test_an_old_store_is_read_as_it_is_and_migrated_by_a_writer(tmp_path) -> None:
    path = tmp_path / "old.sqlite"
    v5_store(path, effective_toml(load_config(CONFIGS / "planar-2link.toml")))
    with Store(path, read_only=True) as store:  # read-only: nothing migrated, the run still read
        assert store.schema_version() == 5
        (run,) = store.runs()
        d = run.descriptor
        assert d.joint_names == ("shoulder", "elbow") and d.position_units == ("rad", "rad")
        assert d.command_mode is None and d.command_units == ("N·m or rad/s",) * 2  # not recorded
        assert (d.model.name, d.law.name, d.n_samples) == ("planar-2link", "railc", 500)
        assert d.model.parameters["l1"] == 0.5 and d.reference.sha256 == "not recorded"
    with Store(path) as store:  # a writer migrates (additive: the old run keeps what it had)
        assert store.schema_version() == SCHEMA_VERSION == 6
        assert store.run_info(1).descriptor == d
        new = store.create_run(descriptor(), "")
        assert store.run_info(new).descriptor == descriptor()


def test_an_old_run_without_stored_joints_gets_generic_ones(tmp_path) -> None:
    path = tmp_path / "old.sqlite"
    v5_store(path, 'extends = "sim.toml"\n')  # a sweep kept its base file's text, whose joints are its base's
    with Store(path, read_only=True) as store:
        assert store.run_info(1).descriptor.joint_names == ("joint1", "joint2")


def test_a_descriptor_the_store_cannot_read_is_an_error_naming_the_run(tmp_path) -> None:
    with Store(tmp_path / "s.sqlite") as store:
        store.create_run(descriptor(), "")
        store.db.execute("UPDATE runs SET descriptor_json = ?", (json.dumps({"format": FORMAT}),))
        with pytest.raises(StoreError, match="run 1.s descriptor cannot be read: run descriptor: joints"):
            store.runs()
