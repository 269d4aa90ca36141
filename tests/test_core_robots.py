"""Robot models: the ERRATA reference values, the appendix vs the fast FK, the DH chain vs the appendix."""

import math

import numpy as np
import pytest

from rakcd.robots import RobotError, load_robot, robot_names
from rakcd.robots.dh import dh_from_dict
from rakcd.robots.puma562 import appendix_fk
from rakcd.rotations import equivalent_axis


def test_example1_start_tip_matches_errata():
    r = load_robot("puma562_extra_link")
    kin = r.kinematics(np.radians([-45, -20, -5, 0, 50]))
    np.testing.assert_allclose(kin.point("tip") * 1e3, [342.17, -131.31, 809.12], atol=0.01)
    assert kin.point("elbow")[2] * 1e3 == pytest.approx(147.75, abs=0.01)
    assert np.linalg.norm(np.array([500, 500, 500]) - kin.point("tip") * 1e3) == pytest.approx(720.4, abs=0.05)


def test_example2_start_plate_matches_errata():
    r = load_robot("puma562")
    kin = r.kinematics(np.radians([0, 0, 0, 0, 30, 0]))
    np.testing.assert_allclose(kin.point("plate") * 1e3, [440.30, 149.10, 481.54], atol=0.01)
    np.testing.assert_allclose(np.degrees(equivalent_axis(kin.rotation)), [0, 30, 0], atol=0.01)


def test_eq49_correction_matters():
    """As printed (without -l3 c23 s1) the start tip would be ~14 mm off: our model carries the term."""
    q = np.radians([-45, -20, -5, 0, 50])
    a = appendix_fk(q)
    s1, c23 = math.sin(q[0]), math.cos(q[1] + q[2])
    printed_y = a["tip"][1] + 0.0203 * c23 * s1   # drop the restored term again
    assert abs(printed_y - a["tip"][1]) * 1e3 > 10


def test_fast_fk_equals_appendix_equations():
    r6, r5 = load_robot("puma562"), load_robot("puma562_extra_link")
    rng = np.random.default_rng(1)
    for _ in range(100):
        q = rng.uniform(-3, 3, 6)
        a = appendix_fk(q)
        k = r6.kinematics(q)
        np.testing.assert_allclose(k.point("plate"), a["p_e"], atol=1e-12)
        np.testing.assert_allclose(k.rotation, a["R"], atol=1e-12)
        np.testing.assert_allclose(k.axes[4], a["a5"], atol=1e-12)
        k5 = r5.kinematics(q[:5])
        a5 = appendix_fk(q[:5])
        np.testing.assert_allclose(k5.point("tip"), a5["tip"], atol=1e-12)
        assert k5.point("elbow")[2] == pytest.approx(-0.432 * math.sin(q[1]), abs=1e-12)


def test_dh_file_reproduces_appendix_to_a_micrometre():
    app, dh = load_robot("puma562"), load_robot("puma562_dh")
    rng = np.random.default_rng(2)
    worst = 0.0
    for _ in range(500):
        q = rng.uniform(app.q_min, app.q_max)
        ka, kd = app.kinematics(q), dh.kinematics(q)
        for p in ("shoulder", "elbow", "wrist", "plate"):
            worst = max(worst, float(np.max(np.abs(ka.point(p) - kd.point(p)))))
        assert np.max(np.abs(ka.rotation - kd.rotation)) < 1e-9
    assert worst < 1e-6


def test_seven_joint_arm_ships_and_loads():
    r = load_robot("iiwa14")
    assert r.n == 7 and "flange" in r.point_names
    kin = r.kinematics(np.zeros(7))
    np.testing.assert_allclose(kin.point("flange"), [0, 0, 0.36 + 0.42 + 0.4 + 0.126], atol=1e-12)
    assert {"puma562", "puma562_extra_link", "puma562_dh", "iiwa14"} <= set(robot_names())


def test_limits_of_section_4_1_1():
    r = load_robot("puma562_extra_link")
    np.testing.assert_allclose(np.degrees(r.q_min), [-160, -223, -48, -110, -100])
    np.testing.assert_allclose(np.degrees(r.q_max), [160, 43, 236, 170, 100])
    assert r.servo_joints == 6


@pytest.mark.parametrize("doc, words", [
    ({"joints": []}, "non-empty"),
    ({"joints": [{"a": 0, "alpha": 0, "d": 0, "min": -1}]}, "missing max"),
    ({"joints": [{"a": 0, "alpha": 0, "d": float("nan"), "min": -1, "max": 1}]}, "finite"),
    ({"joints": [{"a": 0, "alpha": 0, "d": 0, "min": -1, "max": 1, "mass": 3}]}, "unknown key"),
    ({"joints": [{"a": 0, "alpha": 0, "d": 0, "min": 1, "max": -1}]}, "q_min < q_max"),
    ({"joints": [{"a": 0, "alpha": 0, "d": 0, "min": -1, "max": 1}], "points": {"p": {"frame": 5}}}, "frame 5"),
])
def test_bad_dh_descriptions_are_refused_with_the_field(doc, words):
    with pytest.raises(RobotError, match=words):
        dh_from_dict(doc, "arm.yaml")


def test_unknown_robot_names_the_choices():
    with pytest.raises(RobotError, match="puma562"):
        load_robot("puma999")
