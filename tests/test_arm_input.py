"""The ``[arm]`` table's discretisation keys and ``flexopt model --arm FILE``."""

import json

import numpy as np
import pytest

from flexopt import FlexibleArm, IST_ARM, InvalidInputError
from flexopt.cli import main
from flexopt.io.problem import ARM_KEYS, TableReader, read_arm, read_arm_model


def _model_json(capsys, *argv):
    assert main(["model", *argv, "--json"]) == 0
    return json.loads(capsys.readouterr().out)


def test_arm_table_builds_the_discretised_model():
    arm = read_arm_model(TableReader({"elements": 3, "modes": 4, "damping_ratio": [0.01, 0.02, 0.03, 0.04],
                                      "ei_factor": 1.1}, "arm"))
    assert (arm.elements, arm.modes, arm.n_x) == (3, 4, 10)
    np.testing.assert_array_equal(arm.damping_ratio, [0.01, 0.02, 0.03, 0.04])
    assert arm.params.ei == pytest.approx(1.1 * IST_ARM.ei, rel=1e-15)
    assert read_arm(TableReader({"elements": 3}, "arm")) == IST_ARM  # the physical parameters only
    assert set(ARM_KEYS) >= {"elements", "modes", "damping_ratio", "preset", "ei_factor"}


@pytest.mark.parametrize("table, key", [
    ({"elements": 0}, "arm.elements"),
    ({"elements": 2.0}, "arm.elements"),
    ({"elements": 2, "modes": 5}, "arm.modes"),
    ({"damping_ratio": 1.0}, "arm.damping_ratio"),
    ({"damping_ratio": -0.1}, "arm.damping_ratio"),
    ({"damping_ratio": [0.01]}, "arm.damping_ratio"),
    ({"damping_ratio": [0.01, "x"]}, "arm.damping_ratio[1]"),
    ({"element": 2}, "arm.element"),
])
def test_bad_arm_keys_name_the_dotted_key(table, key):
    with pytest.raises(InvalidInputError) as exc:
        read_arm_model(TableReader(table, "arm"))
    assert exc.value.field == key


def test_model_command_prints_the_arm_of_a_problem_file(tmp_path, capsys):
    f = tmp_path / "p.toml"
    f.write_text("[arm]\nelements = 4\nmodes = 5\ndamping_ratio = 0.01\n[inversion]\ntf = 2.0\n")
    rep = _model_json(capsys, "--arm", str(f))
    arm = FlexibleArm(IST_ARM, elements=4, modes=5, damping_ratio=0.01)
    assert (rep["elements"], rep["modes"], rep["damping_ratio"]) == (4, 5, 0.01)
    freqs = rep["natural_frequencies_rad_s"]
    assert len(freqs) == 5 and freqs == sorted(freqs)
    # the Ritz reduction keeps the element model's frequencies from above (Rayleigh-Ritz)
    full = FlexibleArm(IST_ARM, elements=4).natural_frequencies()[:5]
    assert np.all(np.array(freqs) >= full * (1 - 1e-12))
    assert rep["state_order"] == list(arm.state_names) and len(rep["state_order"]) == 12
    # damped poles: -zeta w +- j w sqrt(1 - zeta^2) for every elastic mode
    poles = np.array([complex(re, im) for re, im in rep["poles"]])
    upper = np.sort(poles[poles.imag > 0].imag)
    np.testing.assert_allclose(upper, np.array(freqs) * np.sqrt(1 - 0.01**2), rtol=1e-9)
    assert rep["warnings"] == [] and rep["transfer_function"]["relative_accuracy"] < 1e-8


def test_model_command_default_arm_is_the_preset(tmp_path, capsys):
    f = tmp_path / "p.toml"
    f.write_text("[inversion]\ntf = 2.0\n")
    assert _model_json(capsys, "--arm", str(f)) == _model_json(capsys)


def test_model_command_refuses_bad_arm_with_exit_2(tmp_path, capsys):
    f = tmp_path / "p.toml"
    f.write_text("[arm]\nelements = 4\nmodes = 9\n")
    assert main(["model", "--arm", str(f)]) == 2
    assert "arm.modes" in capsys.readouterr().err


def test_large_model_reports_poles_not_unusable_coefficients(tmp_path, capsys):
    """16 full elements: the monomial transfer function overflows; the report says so and keeps
    the frequencies (the continuum beam's, docs/design-notes.md)."""
    f = tmp_path / "p.toml"
    f.write_text("[arm]\nelements = 16\n")
    rep = _model_json(capsys, "--arm", str(f))
    assert rep["transfer_function"]["num"] is None and rep["warnings"]
    np.testing.assert_allclose(rep["natural_frequencies_rad_s"][:4], [48.866, 152.507, 381.026, 731.216], rtol=2e-5)
