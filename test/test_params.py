"""The one parameter schema: validation with reasons, YAML round trip, generated docs in sync."""
from pathlib import Path

import pytest
import yaml

from energy_safety_controller.params import (BY_NAME, COMPOSED, CONTROLLER, OBSTACLE, SCHEMA, SIM, Config,
                                             ParameterError, README_BEGIN, README_END,
                                             config_from_yaml, defaults_yaml, markdown_table,
                                             specs_for)

ROOT = Path(__file__).resolve().parents[1]


def test_every_default_is_valid_for_every_node():
    for node in (CONTROLLER, SIM, OBSTACLE):
        Config(node)


def test_every_spec_has_unit_description_and_a_known_type():
    for p in SCHEMA:
        assert p.unit and p.description
        assert p.type in ("double", "int", "bool", "string", "double_array", "int_array", "string_array")
        if p.type == "double":
            assert isinstance(p.default, float), p.name


@pytest.mark.parametrize("name,value,reason", [
    ("safety.E_safe_J", -0.1, "outside the range"),
    ("safety.k_N", 0.0, "outside the range"),
    ("safety.d_safe_m", 2.0, "must be < safety.d_max_m"),
    ("safety.indicator", "squared", "not one of"),
    ("task.kp_position", "fast", "expected a number"),
    ("regularization.torque_weights", [1.0] * 6, "needs 7 elements"),
    ("trajectory.waypoints_m", [0.1, 0.2], "multiple of 3"),
    ("obstacles.radii_m", [0.1, 0.2], "one entry per obstacle"),
    ("safety.d_max_m", float("nan"), "finite"),
])
def test_invalid_values_are_rejected_with_the_parameter_and_the_rule(name, value, reason):
    with pytest.raises(ParameterError) as e:
        Config(CONTROLLER).replace({name: value})
    assert reason in str(e.value)
    assert name.split(".")[0] in str(e.value)


def test_cross_field_change_is_checked_against_current_plus_candidates():
    c = Config(CONTROLLER)
    with pytest.raises(ParameterError):
        c.replace({"safety.d_safe_m": 1.6})          # alone it crosses d_max = 1.5
    moved = c.replace({"safety.d_safe_m": 1.6, "safety.d_max_m": 2.5})  # together it is fine
    assert moved["safety.d_safe_m"] == 1.6 and c["safety.d_safe_m"] == 0.8  # original untouched


def test_read_only_parameters_are_refused_at_runtime():
    with pytest.raises(ParameterError, match="read-only"):
        Config(CONTROLLER).replace({"control_period_s": 0.002})


def test_unknown_parameter_is_refused():
    with pytest.raises(ParameterError, match="not a parameter"):
        Config(CONTROLLER).replace({"safety.E_max": 1.0})


def test_scenario_yaml_files_load_for_every_node():
    files = sorted((ROOT / "config").glob("*.yaml"))
    assert len(files) >= 6
    for f in files:
        for node in (CONTROLLER, SIM, OBSTACLE):
            config_from_yaml([f], node)


def test_floats_in_yaml_have_a_decimal_point():
    """rclpy refuses an integer for a double parameter: every double in config/ is written as such."""
    for f in sorted((ROOT / "config").glob("*.yaml")):
        data = yaml.safe_load(f.read_text())
        for node, sec in data.items():
            flat = _flatten(sec["ros__parameters"])
            for k, v in flat.items():
                spec = BY_NAME.get(k)
                if spec is None:
                    continue
                if spec.type == "double":
                    assert isinstance(v, float), f"{f.name}: {k} = {v!r}"
                if spec.type == "double_array":
                    assert all(isinstance(x, float) for x in v), f"{f.name}: {k} = {v!r}"


def _flatten(d, prefix=""):
    out = {}
    for k, v in d.items():
        if isinstance(v, dict):
            out.update(_flatten(v, f"{prefix}{k}."))
        else:
            out[f"{prefix}{k}"] = v
    return out


def test_defaults_yaml_and_readme_table_are_generated_from_the_schema():
    assert (ROOT / "config" / "defaults.yaml").read_text() == defaults_yaml(), "run `make docs`"
    readme = (ROOT / "README.md").read_text()
    table = readme[readme.index(README_BEGIN) + len(README_BEGIN):readme.index(README_END)].strip()
    assert table == markdown_table().strip(), "run `make docs`"
    for p in SCHEMA:
        assert f"`{p.name}`" in table


def test_defaults_yaml_round_trips_to_the_defaults():
    for node in (CONTROLLER, SIM, OBSTACLE):
        c = config_from_yaml([ROOT / "config" / "defaults.yaml"], node)
        assert c.as_dict() == Config(node).as_dict()
        assert set(c.as_dict()) == {p.name for p in specs_for(node)}


def test_switching_safety_off_live_is_refused_unless_allowed_at_start_up():
    from energy_safety_controller.params import runtime_change_refused
    cfg = Config(CONTROLLER)
    why = runtime_change_refused(cfg, cfg.replace({"safety.enabled": False}))
    assert why and "allow_runtime_disable" in why
    allowed = Config(CONTROLLER, {"safety.allow_runtime_disable": True})
    assert runtime_change_refused(allowed, allowed.replace({"safety.enabled": False})) is None
    assert runtime_change_refused(cfg, cfg.replace({"safety.E_safe_J": 0.05})) is None
    why = runtime_change_refused(cfg, cfg.replace({"contact.enabled": False}))
    assert why and why.startswith("contact.enabled") and "allow_runtime_disable" in why
    assert runtime_change_refused(allowed, allowed.replace({"contact.enabled": False})) is None


def test_loosening_is_named_in_words_with_units():
    from energy_safety_controller.params import safety_loosening
    cfg = Config(CONTROLLER)
    assert safety_loosening(cfg, cfg) == []
    loose = safety_loosening(cfg, cfg.replace({"safety.E_safe_J": 0.05, "safety.d_max_m": 1.2,
                                                "safety.k_N": 0.2}))
    assert len(loose) == 2 and "E_safe_J: 0.01 → 0.05 [J]" in loose[0] and "d_max_m" in loose[1]
    allowed = Config(CONTROLLER, {"safety.allow_runtime_disable": True})
    assert safety_loosening(allowed, allowed.replace({"safety.enabled": False})) == ["safety.enabled: true → false"]


def test_a_commands_answer_label_reads_back_as_the_states_stamp():
    from types import SimpleNamespace
    from energy_safety_controller.params import answer_label, answered_stamp_ns
    stamp = SimpleNamespace(sec=12, nanosec=345_000_001)
    dims = [SimpleNamespace(label="other"), SimpleNamespace(label=answer_label(stamp))]
    assert answered_stamp_ns(dims) == 12_345_000_001
    assert answered_stamp_ns([SimpleNamespace(label="other")]) is None
    assert answered_stamp_ns([SimpleNamespace(label=answer_label(stamp) + "x")]) is None


def test_contact_and_mismatch_parameters_are_checked_together():
    with pytest.raises(ParameterError, match="observer_gain_1_s"):
        Config(CONTROLLER, {"contact.observer_gain_1_s": 2500.0})        # K_O·δt = 2.5: unstable
    with pytest.raises(ParameterError, match="one entry per unseen body"):
        Config(SIM, {"sim.unseen_names": ["hand"], "sim.unseen_positions_m": [0.5, 0.0, 0.3, 0.5, 0.0, 0.3],
                     "sim.unseen_radii_m": [0.04], "sim.unseen_regions": ["hand_fingers"]})
    with pytest.raises(ParameterError, match="sim.unseen_regions"):
        Config(SIM, {"sim.unseen_names": ["hand"], "sim.unseen_positions_m": [0.5, 0.0, 0.3],
                     "sim.unseen_radii_m": [0.04], "sim.unseen_regions": ["paw"]})
    with pytest.raises(ParameterError, match="sim.coulomb_friction_N_m"):
        Config(SIM, {"sim.coulomb_friction_N_m": [0.5, 0.5]})


def test_a_wake_spin_as_long_as_the_period_is_refused_with_the_reason():
    c = Config(COMPOSED)
    assert c.replace({"loop.wake_spin_s": 9e-4}, allow_read_only=True)["loop.wake_spin_s"] == 9e-4
    with pytest.raises(ParameterError, match="loop.wake_spin_s .* must be < control_period_s"):
        c.replace({"loop.wake_spin_s": 1e-3}, allow_read_only=True)
