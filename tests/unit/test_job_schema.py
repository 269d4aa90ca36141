"""The job file's schema: declared once in rakcd/core/job, refusals with the file, line
and field in our words, the published JSON Schema equal to the generated one, the examples valid
against it, and its controller defaults and ranges the same as ControllerParams'."""

from __future__ import annotations

import ast
import copy
import dataclasses
import importlib.util
import json
import math
from pathlib import Path

import pytest
import yaml

from rakcd.core.controller.params import ControllerError, ControllerParams
from rakcd.core.job.errors import JobError
from rakcd.core.job.parse import parse_job, parse_samples_job
from rakcd.core.job.schema import JobFile, json_schema
from rakcd.core.job.schema import Controller

REPO = Path(__file__).resolve().parents[2]
SCHEMA_FILE = REPO / "docs" / "job.schema.json"
EXAMPLES = sorted((REPO / "examples").glob("ex*.yaml")) + sorted((REPO / "examples").glob("iiwa*.yaml"))

JOB = """\
name: t
robot: puma562_extra_link
start_deg: [-45, -20, -5, 0, 50]
tasks:
  - {type: position, point: tip}
  - type: elbow_height
    point: elbow
criterion: joint_limits
controller:
  alpha: 1e9
  kp: [1, 2, 3, 4]
  jacobian_period_ms: never
trajectory:
  type: cycloidal
  rows: [x, y, z]
  by: [10, 0, 0]
  duration_s: 2
duration_s: 3
"""


def refusal(text: str) -> str:
    with pytest.raises(JobError) as info:
        parse_job(text, source="job.yaml")
    return str(info.value)


def test_the_good_job_keeps_its_shorthands() -> None:
    """1e9 as text is a number, 'never' is no T_J, one mapping is one segment, a criterion name."""
    job = parse_job(JOB, "job.yaml")
    assert job.params.alpha == 1e9 and job.params.jacobian_period is None
    assert job.params.kp == [1.0, 2.0, 3.0, 4.0]
    assert job.criterion_spec.type == "joint_limits" and job.criterion_spec.gamma == 1.0
    assert len(job.segment_specs) == 1 and job.segment_specs[0].goal == pytest.approx((0.01, 0.0, 0.0))
    assert job.segment_specs[0].rows == (0, 1, 2) and job.segment_specs[0].absolute is False


@pytest.mark.parametrize("old, new, expected", [
    # top level
    ("duration_s: 3", "duration_s: -3", "job.yaml:18: duration_s: must be positive, got -3"),
    ("duration_s: 3", "duration_s: true", "job.yaml:18: duration_s: must be a number, got True"),
    ("name: t", "name: t\ncolour: red", "job.yaml:2: colour: unknown key (allowed: controller, criterion, "),
    ("name: t", "name: ''", "job.yaml:1: name: must be a non-empty text, got ''"),
    # a task
    ("point: elbow", "point: 7", "job.yaml:7: tasks[1].point: must be a text, got 7"),
    ("{type: position, point: tip}", "{type: knee}", "job.yaml:5: tasks[0].type: unknown task 'knee' (known: "),
    ("{type: position, point: tip}", "{point: tip}", "job.yaml:5: tasks[0]: each task needs a type ("),
    ("{type: position, point: tip}", "{type: joint, joint: 0}", "job.yaml:5: tasks[0].joint: must be a whole number >= 1, got 0"),
    # a segment
    ("  duration_s: 2", "  duration_s: .inf", "job.yaml:17: trajectory[0].duration_s: must be a finite number, got inf"),
    ("  duration_s: 2\n", "", "job.yaml:13: trajectory[0]: missing duration_s"),
    ("  by: [10, 0, 0]", "  by: [10, 0]", "job.yaml:16: trajectory[0].by: must have 3 entries, got 2"),
    ("  by: [10, 0, 0]", "  by: [10, 0, 0]\n  to: [1, 2, 3]", "job.yaml:13: trajectory[0]: give exactly one of to"),
    ("  type: cycloidal", "  type: zigzag", "job.yaml:14: trajectory[0].type: each segment needs a type: cycloidal, "),
    # a controller list entry, and the controller's own checks
    ("kp: [1, 2, 3, 4]", "kp: [1, 2, -3, 4]", "job.yaml:11: controller.kp[2]: must not be negative, got -3"),
    ("kp: [1, 2, 3, 4]", "kp: [1, 2, 3]", "job.yaml:11: controller.kp: must have 4 entries, got 3"),
    ("jacobian_period_ms: never", "jacobian_period_ms: 3", "job.yaml:12: controller.jacobian_period_ms: "
     "jacobian_period (3 ms) must be a whole multiple of the period (2 ms)"),
    ("alpha: 1e9", "alpha: -1", "job.yaml:10: controller.alpha: must be positive, got -1"),
    ("alpha: 1e9", "alpha: -1e9", "job.yaml:10: controller.alpha: must be positive, got -1000000000.0"),
    ("alpha: 1e9", "alpha: yes", "job.yaml:10: controller.alpha: must be a number, got True"),
    ("alpha: 1e9", "delay: 1", "job.yaml:10: controller.delay: must be true or false, got 1"),
    ("alpha: 1e9", "damping: soft", "job.yaml:10: controller.damping: must be manipulability, singular_value or none, got 'soft'"),
    # the criterion, the robot's checks after the schema's
    ("criterion: joint_limits", "criterion: {type: joint_limits, gamma: -1}", "job.yaml:8: criterion.gamma: must not be negative"),
    ("criterion: joint_limits", "criterion: calm", "job.yaml:8: criterion.type: unknown criterion 'calm' (known: "),
    ("[-45, -20, -5, 0, 50]", "[-45, -20, -5, 0, 150]", "job.yaml:3: start_deg[4]: joint 5 at 150 deg is outside"),
    ("rows: [x, y, z]", "rows: [x, y, q]", "job.yaml:15: trajectory[0].rows[2]: unknown posture row 'q' (rows are x, y, z, h)"),
])
def test_each_kind_of_field_is_refused_with_its_line(old: str, new: str, expected: str) -> None:
    assert old in JOB
    assert refusal(JOB.replace(old, new, 1)).startswith(expected)


def test_yaml_1_1_off_is_the_word_off() -> None:
    """PyYAML reads an unquoted ``off`` as false (YAML 1.1); editors (1.2) read the word: both mean off."""
    assert parse_job(JOB.replace("alpha: 1e9", "diagnostics: off"), "job.yaml").params.diagnostics == "off"
    assert "must be full, basic or off, got True" in refusal(JOB.replace("alpha: 1e9", "diagnostics: on"))


def test_one_refusal_the_first_in_document_order() -> None:
    text = JOB.replace("alpha: 1e9", "alpha: -1").replace("duration_s: 3", "duration_s: soon")
    assert refusal(text).startswith("job.yaml:10: controller.alpha:")
    text = JOB.replace("name: t", "name: t\nlimits: {max_error_mm: 0}").replace("point: elbow", "point: [1]")
    assert refusal(text).startswith("job.yaml:2: limits.max_error_mm: must be positive, got 0")


def test_a_robot_mapping_is_declared_too() -> None:
    text = JOB.replace("robot: puma562_extra_link", "robot:\n  name: puma562_extra_link\n  tool: {xyz_mm: [0, 1]}")
    assert refusal(text).startswith("job.yaml:4: robot.tool.xyz_mm: must be a list of 3 finite numbers, got [0, 1]")
    text = JOB.replace("robot: puma562_extra_link", "robot: {name: puma562_extra_link, tip: plate}")
    assert refusal(text).startswith("job.yaml:2: robot.tip: applies to a urdf robot only")


def test_the_specs_are_typed_frozen_and_build_fresh_run_objects() -> None:
    job = parse_job(JOB, "job.yaml")
    with pytest.raises(dataclasses.FrozenInstanceError):
        job.segment_specs[0].duration = 5.0  # type: ignore[misc]
    assert job.task_specs[0].point == "tip" and job.task_specs[1].type == "elbow_height"
    assert job.posture() is not job.posture()
    assert job.make_trajectory() is not job.make_trajectory()
    assert job.make_criterion() is not job.make_criterion()


def test_a_samples_job_is_validated_as_a_document_without_yaml(monkeypatch: pytest.MonkeyPatch) -> None:
    def no_yaml(*_a, **_k):
        raise AssertionError("a CSV job went through YAML")
    monkeypatch.setattr(yaml, "safe_load", no_yaml)
    monkeypatch.setattr(yaml, "compose", no_yaml)
    job = parse_samples_job("t_s,x_mm,y_mm,z_mm\n0,0,0,0\n1,10,0,0\n", "line.csv")
    assert job.segment_specs[0].values[1] == pytest.approx([0.01, 0.0, 0.0])
    with pytest.raises(JobError, match="line.csv: controller.sigma: must not be negative"):
        parse_samples_job("t_s,x_mm,y_mm,z_mm\n0,0,0,0\n1,10,0,0\n", "line.csv",
                          defaults={"controller": {"sigma": -1}})


# ----------------------------------------------------------------------------- the JSON Schema
def test_the_published_json_schema_is_the_generated_one() -> None:
    from rakcd.cli.schema import schema_text

    assert SCHEMA_FILE.read_text() == schema_text(), "regenerate it: rakc schema --out docs/job.schema.json"
    assert json.loads(SCHEMA_FILE.read_text()) == json_schema()


def test_rakc_schema_prints_and_writes_it(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from rakcd.cli.main import main

    assert main(["schema"]) == 0
    assert capsys.readouterr().out == SCHEMA_FILE.read_text()
    assert main(["schema", "--out", str(tmp_path / "s.json")]) == 0
    assert (tmp_path / "s.json").read_text() == SCHEMA_FILE.read_text()


def test_every_field_has_a_description() -> None:
    def walk(node: object, where: str) -> None:
        if isinstance(node, dict):
            for name, prop in node.get("properties", {}).items():
                assert name == "type" or prop.get("description"), f"{where}.{name}"
            for k, v in node.items():
                walk(v, f"{where}.{k}")
    walk(json_schema(), "")


def test_every_example_job_validates_against_the_schema() -> None:
    assert len(EXAMPLES) >= 5
    schema = json.loads(SCHEMA_FILE.read_text())
    docs = {p.name: yaml.safe_load(p.read_text()) for p in EXAMPLES}
    if importlib.util.find_spec("jsonschema") is not None:
        import jsonschema

        validator = jsonschema.Draft202012Validator(schema)
        jsonschema.Draft202012Validator.check_schema(schema)
        for name, doc in docs.items():
            assert not list(validator.iter_errors(doc)), name
        bad = dict(docs["ex1_case_a_100ms.yaml"], colour="red")
        assert list(validator.iter_errors(bad))          # the schema does refuse
    for name, doc in docs.items():
        JobFile.model_validate(doc)


#: every bounded number of a job file (dotted path, ``[*]`` for list items) -> (low, high), both
#: inclusive, file units: what the upload check refused before the bounds moved onto the schema
JOB_RANGES: dict[str, tuple[float, float]] = {
    "duration_s": (0.01, 3600.0), "start_deg[*]": (-720.0, 720.0), "criterion.gamma": (0.0, 1e6),
    "controller.period_ms": (0.5, 100.0), "controller.jacobian_period_ms": (0.5, 3.6e6),
    "controller.alpha": (1e-9, 1e15), "controller.sigma": (0.0, 1e6), "controller.kp": (0.0, 1e9),
    "controller.kp[*]": (0.0, 1e9), "controller.k0": (0.0, 1e9), "controller.k0[*]": (0.0, 1e9),
    "controller.beta0": (0.0, 1e3), "controller.w0": (1e-12, 1e3), "controller.sv0": (1e-12, 1e3),
    "controller.baseline_k": (1e-9, 1e9), "controller.event_threshold_mm_s": (1e-9, 1e9),
    "controller.event_threshold_deg_s": (1e-9, 1e9), "controller.event_min_cycles": (1, 1e6),
    "limits.max_error_mm": (1e-6, 1e5), "limits.max_error_deg": (1e-6, 360.0),
    "trajectory[*].start_s": (0.0, 3600.0), "trajectory[*].duration_s": (0.001, 3600.0),
    "trajectory[*].to[*]": (-1e5, 1e5), "trajectory[*].by[*]": (-1e5, 1e5),
    "trajectory[*].radius_mm": (1e-3, 1e5), "trajectory[*].period_s": (0.01, 3600.0),
    "trajectory[*].phi1_deg": (-360.0, 360.0), "trajectory[*].phi2_deg": (-360.0, 360.0),
    "trajectory[*].spiral_speed": (1e-6, 1e3), "trajectory[*].orientation_to_deg[*]": (-360.0, 360.0),
    "trajectory[*].samples[*][*]": (-1e5, 1e5),
    "trajectory[*].points[*].position_mm[*]": (-1e5, 1e5), "trajectory[*].points[*].rotvec_deg[*]": (-1e5, 1e5),
    "trajectory[*].points[*].deg": (-3600.0, 3600.0), "trajectory[*].points[*].blend_mm": (0.0, 1e5),
    "trajectory[*].blend_mm": (0.0, 1e5), "trajectory[*].speed_mm_s": (0.01, 5000.0),
    "trajectory[*].accel_mm_s2": (0.01, 1e5), "trajectory[*].angular_speed_deg_s": (0.01, 2000.0),
    "trajectory[*].angular_accel_deg_s2": (0.01, 1e5),
}


def _alternatives(node: dict, defs: dict) -> list[dict]:
    """``node`` with its ``$ref`` followed and its ``anyOf``/``oneOf``/``allOf`` spread out."""
    if "$ref" in node:
        return _alternatives(defs[node["$ref"].rsplit("/", 1)[1]], defs)
    out = [node]
    for key in ("anyOf", "oneOf", "allOf"):
        for alt in node.get(key, ()):
            out += _alternatives(alt, defs)
    return out


def _numbers_at(schema: dict, pattern: str) -> list[dict]:
    """The numeric schemas (``type`` number or integer) a dotted ``pattern`` reaches in ``schema``."""
    defs = schema.get("$defs", {})
    nodes = [schema]
    for step in [p for p in pattern.replace("[*]", ".*").split(".") if p]:
        nodes = [alt["items"] if step == "*" else alt["properties"][step]
                 for node in nodes for alt in _alternatives(node, defs)
                 if (step == "*" and isinstance(alt.get("items"), dict)) or step in alt.get("properties", {})]
    leaves = [alt for node in nodes for alt in _alternatives(node, defs) if alt.get("type") in ("number", "integer")]
    return list({id(x): x for x in leaves}.values())


def test_the_bounds_are_declared_on_the_schema_and_published_as_minimum_maximum() -> None:
    """Each bounded number is a minimum/maximum in the JSON Schema, as tight as ever; and a
    number past a bound is refused by the parser (the daemon's upload check) and by the JSON
    Schema alike (an editor flags what the daemon would refuse)."""
    schema = json.loads(SCHEMA_FILE.read_text())
    for pattern, (lo, hi) in JOB_RANGES.items():
        leaves = _numbers_at(schema, pattern)
        assert leaves, f"{pattern} names no number of the schema"
        for leaf in leaves:
            assert leaf["minimum"] >= lo and leaf["maximum"] <= hi, (pattern, leaf)
    base = yaml.safe_load((EXAMPLES[0].parent / "ex1_case_a_100ms.yaml").read_text())
    parse_job(yaml.safe_dump(base), "base.yaml")
    cases = [(("controller", "alpha"), 1e16, "between 1e-09 and 1e+15"), (("duration_s",), 4000.0, "3600 s"),
             (("controller", "event_min_cycles"), 2_000_000, "between 1 and 1e+06 cycles"),
             (("trajectory", 0, "to", 0), 2e5, "mm or deg"), (("start_deg", 0), 800.0, "between -720 and 720 deg")]
    validator = None
    if importlib.util.find_spec("jsonschema") is not None:
        import jsonschema
        validator = jsonschema.Draft202012Validator(schema)
    for path, value, words in cases:
        doc = copy.deepcopy(base)
        node = doc
        for key in path[:-1]:
            node = node.setdefault(key, {}) if isinstance(key, str) else node[key]
        if path[0] == "start_deg":
            doc["start_deg"] = [0.0] * 6
            node = doc["start_deg"]
        node[path[-1]] = value
        field = ".".join(str(k) for k in path).replace(".0", "[0]")
        message = refusal(yaml.safe_dump(doc, sort_keys=False))
        assert f": {field}: must be " in message and words in message, (path, message)
        if validator is not None:
            assert list(validator.iter_errors(doc)), path


# ----------------------------------------------------------------------------- ControllerParams
#: schema key -> (ControllerParams field, file unit -> SI)
SI = {"period_ms": ("period", 1e-3), "jacobian_period_ms": ("jacobian_period", 1e-3),
      "event_threshold_mm_s": ("event_threshold_m_s", 1e-3),
      "event_threshold_deg_s": ("event_threshold_rad_s", math.pi / 180.0)}


def test_the_schema_defaults_are_controller_params_defaults() -> None:
    file_defaults, core = Controller(), ControllerParams()
    for key in Controller.model_fields:
        field, k = SI.get(key, (key, 1.0))
        v = getattr(file_defaults, key)
        assert (v * k if isinstance(v, float) and k != 1.0 else v) == pytest.approx(getattr(core, field)), key
    parsed = dataclasses.asdict(parse_job("robot: puma562\ntasks: [{type: position}]\n").params)
    assert parsed == pytest.approx(dataclasses.asdict(ControllerParams()))


@pytest.mark.parametrize("key, value", [
    ("period_ms", 0), ("jacobian_period_ms", 0), ("alpha", 0), ("sigma", -1), ("kp", -1), ("k0", -1),
    ("beta0", -1), ("w0", 0), ("sv0", 0), ("baseline_k", 0), ("event_threshold_mm_s", 0),
    ("event_threshold_deg_s", 0), ("event_min_cycles", 0), ("damping", "soft"), ("diagnostics", "all"),
    ("jacobian_update", "sometimes")])
def test_the_schema_and_controller_params_refuse_alike(key: str, value: object) -> None:
    assert key in refusal(f"robot: puma562\ntasks: [{{type: position}}]\ncontroller: {{{key}: {value}}}\n")
    field, k = SI.get(key, (key, 1.0))
    with pytest.raises(ControllerError):
        ControllerParams(**{field: value * k if isinstance(value, (int, float)) else value}).validate()


# ----------------------------------------------------------------------------- sizes
@pytest.mark.parametrize("path", ["rakcd/core/job/parse.py", *sorted(str(p.relative_to(REPO))
                                                         for p in (REPO / "rakcd" / "core" / "job").glob("*.py"))])
def test_no_module_over_500_lines_no_function_over_80(path: str) -> None:
    text = (REPO / path).read_text()
    assert len(text.splitlines()) <= 500, path
    for node in ast.walk(ast.parse(text)):
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
            assert node.end_lineno - node.lineno + 1 <= 80, f"{path}: {node.name}"


def test_the_schemas_words_are_the_cores_registries() -> None:
    from rakcd.core.criteria import CRITERIA
    from rakcd.core.job import schema
    from rakcd.core.tasks import ORIENTATION_REPRESENTATIONS, TASK_TYPES

    assert set(schema.CRITERION_KINDS) == set(CRITERIA)
    assert set(schema.TASK_KINDS) == set(TASK_TYPES)
    assert set(schema.OrientationTask.model_json_schema()["properties"]["representation"]["enum"]) == \
        set(ORIENTATION_REPRESENTATIONS)


NUMERIC = ["period_ms", "alpha", "sigma", "kp", "k0", "beta0", "w0", "sv0", "baseline_k",
           "event_threshold_mm_s", "event_threshold_deg_s", "event_min_cycles"]


@pytest.mark.parametrize("key", NUMERIC)
@pytest.mark.parametrize("value", [-1e9, -1, -1e-9, 0, 1e-9, 1, 2, 2.5, 1e9, math.nan, math.inf, True])
def test_the_schema_accepts_what_controller_params_accepts(key: str, value: float) -> None:
    """Over a spread of values, a job's controller key is accepted exactly when ControllerParams
    (SI) is (period_ms with its T_J: 'never', so the whole-multiple rule stays out of it), but for
    the job file's magnitude bounds (JOB_RANGES), which parameters set in code do not have."""
    from rakcd.core.job.parse import JobLines, parse_document

    doc = {"robot": "puma562", "tasks": [{"type": "position"}],
           "controller": {key: value, "jacobian_period_ms": "never"}}
    message = ""
    try:
        parse_document(doc, JobLines("t.yaml", ""))
        schema_ok = True
    except JobError as exc:
        assert f"controller.{key}" in str(exc)
        schema_ok, message = False, exc.message
    field, k = SI.get(key, (key, 1.0))
    si = value * k if k != 1.0 and not isinstance(value, bool) else value
    try:
        ControllerParams(**{field: si, "jacobian_period": None}).validate()
        core_ok = True
    except ControllerError:
        core_ok = False
    if not schema_ok and core_ok:                      # refused by the job file's bound only
        lo, hi = JOB_RANGES[f"controller.{key}"]
        assert message.startswith("must be between") and not lo <= value <= hi, (key, value, message)
    else:
        assert schema_ok == core_ok, (key, value)
