"""IMU orientation files (OpenSim quaternion .sto) and motion (.mot) writing: round trips
through our reader and writer and through OpenSim's, and one-line messages for bad files.
"""

from __future__ import annotations

import importlib.util
import json
import math
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from emsmpc.errors import ConfigError
from emsmpc.io import (
    OrientationTable,
    load_reference,
    read_orientations,
    read_storage,
    write_motion,
    write_orientations,
)
from emsmpc.io.orientation_files import QUATERNION_NORM_TOLERANCE

LABELS = ("pelvis_imu", "femur_r_imu", "tibia_r_imu")


def _unit_quaternions(rng: np.random.Generator, k: int, m: int) -> np.ndarray:
    q = rng.normal(size=(k, m, 4))
    return q / np.linalg.norm(q, axis=2, keepdims=True)


def _sample(seed: int = 0, k: int = 50) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    t = np.arange(k) / 100.0 + rng.uniform(0, 1e-3)  # times that are not round
    return t, _unit_quaternions(rng, k, len(LABELS))


def _write(path: Path, text: str) -> Path:
    path.write_text(text, encoding="utf-8")
    return path


HEAD = "DataRate=100.000000\nDataType=Quaternion\nversion=3\nOpenSimVersion=4.1\nendheader\n"
GOOD_ROW = "0\t1,0,0,0\t0.5,0.5,0.5,0.5"


def _file(tmp_path: Path, body: str, head: str = HEAD, name: str = "bad.sto") -> Path:
    return _write(tmp_path / name, head + "time\tpelvis_imu\tfemur_r_imu\n" + body)


# -- our writer and reader -----------------------------------------------------------------


@pytest.mark.parametrize("rate", [None, 100.0, 1.0 / 3.0])
def test_round_trip_is_exact(tmp_path, rate):
    t, q = _sample()
    path = write_orientations(tmp_path / "sub" / "imu.sto", t, LABELS, q, data_rate=rate,
                              name="walk")
    table = read_orientations(path)
    assert table.path == path
    np.testing.assert_array_equal(table.time, t)
    np.testing.assert_array_equal(table.quaternions, q)
    assert table.labels == LABELS
    assert table.data_rate == rate
    assert table.header["DataType"] == "Quaternion"
    assert table.header["OpenSimVersion"] == "4.6"
    np.testing.assert_array_equal(table.lines, np.arange(50) + (8 if rate else 7))
    text = path.read_text().splitlines()
    assert text[0] == "walk"
    assert ("DataRate=100.000000" in text) == (rate == 100.0)


def test_rotations_and_columns(tmp_path):
    t, q = _sample(1, 5)
    table = read_orientations(write_orientations(tmp_path / "a.sto", t, LABELS, q))
    r = table.rotations()
    assert r.shape == (5, 3, 3, 3)
    expected = Rotation.from_quat(q[2, 1][[1, 2, 3, 0]]).as_matrix()  # scalar last
    np.testing.assert_allclose(r[2, 1], expected, atol=1e-14)
    np.testing.assert_allclose(np.einsum("kmij,kmil->kmjl", r, r),
                               np.broadcast_to(np.eye(3), r.shape), atol=1e-14)
    np.testing.assert_array_equal(table.column("tibia_r_imu"), q[:, 2])
    # w = cos(angle/2) about z: a rotation of 90 deg about z
    half = math.pi / 4
    one = OrientationTable(None, np.array([0.0]), ("a",),
                           np.array([[[math.cos(half), 0.0, 0.0, math.sin(half)]]]))
    np.testing.assert_allclose(one.rotations()[0, 0] @ [1.0, 0.0, 0.0], [0.0, 1.0, 0.0],
                               atol=1e-15)


def test_require_names_file_missing_and_present(tmp_path):
    t, q = _sample(2, 3)
    path = write_orientations(tmp_path / "a.sto", t, LABELS[:2], q[:, :2])
    table = read_orientations(path)
    table.require(LABELS[:2])
    with pytest.raises(ConfigError) as exc:
        table.require(LABELS, what="IMU inverse kinematics")
    assert str(exc.value) == (
        f"file {path} has no column tibia_r_imu (it has pelvis_imu, femur_r_imu); IMU "
        "inverse kinematics needs pelvis_imu, femur_r_imu, tibia_r_imu"
    )
    with pytest.raises(ConfigError, match=r"no columns calcn_r_imu, tibia_r_imu"):
        table.require(("calcn_r_imu", "tibia_r_imu", "pelvis_imu"))
    with pytest.raises(ConfigError, match="no column calcn_r_imu"):
        table.column("calcn_r_imu")


def test_reader_normalises_within_the_tolerance(tmp_path):
    path = _file(tmp_path, "0\t1.005,0,0,0\t0.5,0.5,0.5,0.5\n0.01\t0,0,0,-0.996\t0,1,0,0\n")
    table = read_orientations(path)
    np.testing.assert_allclose(np.linalg.norm(table.quaternions, axis=2), 1.0, atol=1e-15)
    np.testing.assert_array_equal(table.quaternions[:, 0], [[1, 0, 0, 0], [0, 0, 0, -1]])
    assert table.data_rate == 100.0
    np.testing.assert_array_equal(table.lines, [7, 8])
    # spaces after the commas are accepted
    spaced = _file(tmp_path, "0\t1, 0, 0, 0\t0.5, 0.5, 0.5, 0.5\n", head=HEAD.replace(
        "DataRate=100.000000\n", ""), name="spaced.sto")
    table = read_orientations(spaced)
    assert table.data_rate is None
    np.testing.assert_array_equal(table.quaternions[0, 1], [0.5] * 4)


# -- OpenSim's reader and writer -----------------------------------------------------------
#
# opensim cannot be imported into the process that runs these tests: its wheel bundles
# its own libcasadi with the same soname (libcasadi.so.3.7) as the casadi emsmpc imports,
# and whichever loads second fails ("undefined symbol"). So OpenSim runs in a fresh
# interpreter; numbers travel as JSON (repr of each double: exact).


def _opensim(cwd: Path, script: str, **args: object) -> dict:
    """Run ``script`` with ``opensim`` imported and ``args`` (JSON values) in a fresh
    interpreter in ``cwd`` (where OpenSim writes its opensim.log); the script sets ``out``
    (a dict of JSON values), which is returned."""
    if importlib.util.find_spec("opensim") is None:
        pytest.skip("opensim is not installed (the opensim extra)")
    code = ("import json, sys\nimport opensim\nargs = json.loads(sys.stdin.read())\n"
            + textwrap.dedent(script) + "\nprint(json.dumps(out))\n")
    proc = subprocess.run([sys.executable, "-c", code], input=json.dumps(args),
                          capture_output=True, text=True, timeout=120, check=False,
                          cwd=cwd)
    if proc.returncode != 0:
        pytest.fail(f"the OpenSim script failed:\n{proc.stderr}")
    return json.loads(proc.stdout.splitlines()[-1])


def test_our_file_reads_in_opensim(tmp_path):
    t, q = _sample(3)
    path = write_orientations(tmp_path / "imu.sto", t, LABELS, q, data_rate=100.0)
    out = _opensim(tmp_path, """
        table = opensim.TimeSeriesTableQuaternion(args["path"])
        n = table.getNumColumns()
        out = dict(
            rows=table.getNumRows(),
            labels=list(table.getColumnLabels()),
            time=list(table.getIndependentColumn()),
            rate=table.getTableMetaDataAsString("DataRate"),
            q=[[[table.getRowAtIndex(k).getElt(0, j).get(i) for i in range(4)]
                for j in range(n)] for k in range(table.getNumRows())],
        )
    """, path=str(path))
    assert out["rows"] == 50
    assert tuple(out["labels"]) == LABELS
    assert out["rate"] == "100.000000"
    np.testing.assert_allclose(out["time"], t, rtol=0, atol=1e-12)
    np.testing.assert_allclose(np.array(out["q"]), q, rtol=0, atol=1e-12)


def test_opensim_file_reads_in_ours(tmp_path):
    t, q = _sample(4)
    path = tmp_path / "opensim.sto"
    _opensim(tmp_path, """
        table = opensim.TimeSeriesTableQuaternion()
        table.setColumnLabels(args["labels"])
        for time, cells in zip(args["time"], args["q"]):
            row = opensim.RowVectorQuaternion(len(cells), opensim.Quaternion())
            for j, cell in enumerate(cells):
                element = row.updElt(0, j)  # a reference into the row
                for i, value in enumerate(cell):
                    element.set(i, value)
            table.appendRow(time, row)
        table.addTableMetaDataString("DataRate", "100.000000")
        opensim.STOFileAdapterQuaternion.write(table, args["path"])
        out = {}
    """, labels=list(LABELS), time=t.tolist(), q=q.tolist(), path=str(path))
    head = path.read_text().splitlines()[:6]
    assert head[:3] == ["DataRate=100.000000", "DataType=Quaternion", "version=3"]
    assert head[3].startswith("OpenSimVersion=4.6")
    assert head[4:] == ["endheader", "time\t" + "\t".join(LABELS)]
    ours = read_orientations(path)
    assert ours.labels == LABELS
    assert ours.data_rate == 100.0
    np.testing.assert_allclose(ours.time, t, rtol=0, atol=1e-12)
    np.testing.assert_allclose(ours.quaternions, q, rtol=0, atol=1e-12)


def test_opensim_normalises_quaternions_silently(tmp_path):
    """Why the test above fills cells with set(): opensim.Quaternion(w, x, y, z) divides
    by the norm; and OpenSim's reader normalises every cell, whatever its norm (ours
    refuses one off by more than QUATERNION_NORM_TOLERANCE). Rows are views into the
    table: one taken from a table that is gone reads freed memory."""
    path = _file(tmp_path, "0\t2,0,0,0\t0,0,3,4\n", name="far.sto")
    out = _opensim(tmp_path, """
        q = opensim.Quaternion(2.0, 0.0, 0.0, 0.0)
        table = opensim.TimeSeriesTableQuaternion(args["path"])
        row = table.getRowAtIndex(0)  # a view: the table must outlive it
        out = dict(made=[q.get(i) for i in range(4)],
                   read=[[row.getElt(0, j).get(i) for i in range(4)] for j in range(2)])
    """, path=str(path))
    assert out["made"] == [1.0, 0.0, 0.0, 0.0]
    np.testing.assert_allclose(out["read"], [[1, 0, 0, 0], [0, 0, 0.6, 0.8]], atol=1e-15)
    with pytest.raises(ConfigError, match="has norm 2;"):
        read_orientations(path)


# -- motion files --------------------------------------------------------------------------


def _motion() -> tuple[np.ndarray, dict[str, np.ndarray]]:
    t = np.linspace(0.0, 2.0, 41)
    return t, {
        "hip_flexion_r": np.radians(90.0) + 0.2 * np.sin(np.pi * t),
        "hip_adduction_r": 0.05 * np.sin(np.pi * t),
        "knee_angle_r": np.radians(60.0) * (1.0 - np.cos(np.pi * t)) / 2.0 + 0.1,
        "ankle_angle_r": -0.1 * t,
    }


@pytest.mark.parametrize("in_degrees", [True, False])
def test_motion_reads_in_ours(tmp_path, in_degrees):
    t, cols = _motion()
    path = write_motion(tmp_path / "out" / "leg.mot", t, cols, in_degrees=in_degrees,
                        name="seated_leg")
    storage = read_storage(path)
    assert storage.name == "seated_leg"
    assert storage.in_degrees is in_degrees
    assert storage.version == 1
    assert storage.labels == ("time", *cols)
    unit = 180.0 / math.pi if in_degrees else 1.0
    np.testing.assert_array_equal(storage.column("time"), t)
    for label, values in cols.items():
        np.testing.assert_allclose(storage.column(label), unit * values, rtol=1e-15, atol=0)
    ref = load_reference(path, ("hip_abduction", "hip_flexion", "knee_flexion",
                                "ankle_dorsiflexion"))
    np.testing.assert_array_equal(ref.t, t)
    np.testing.assert_allclose(ref.q, np.column_stack([
        -cols["hip_adduction_r"], cols["hip_flexion_r"], cols["knee_angle_r"],
        cols["ankle_angle_r"]]), rtol=0, atol=1e-13)


def test_motion_reads_in_opensim(tmp_path):
    t, cols = _motion()
    path = write_motion(tmp_path / "leg.mot", t, cols)
    out = _opensim(tmp_path, """
        table = opensim.TimeSeriesTable(args["path"])
        storage = opensim.Storage(args["path"])
        out = dict(
            labels=list(table.getColumnLabels()),
            degrees=table.getTableMetaDataAsString("inDegrees"),
            time=list(table.getIndependentColumn()),
            values={c: table.getDependentColumn(c).to_numpy().tolist()
                    for c in table.getColumnLabels()},
            size=storage.getSize(),
            in_degrees=storage.isInDegrees(),
            name=storage.getName(),
        )
    """, path=str(path))
    assert tuple(out["labels"]) == tuple(cols)
    assert out["degrees"] == "yes"
    np.testing.assert_allclose(out["time"], t, rtol=0, atol=1e-12)
    for label, values in cols.items():
        np.testing.assert_allclose(out["values"][label], np.degrees(values), rtol=0,
                                   atol=1e-12)
    assert (out["size"], out["in_degrees"], out["name"]) == (t.size, True, "coordinates")


# -- bad input -----------------------------------------------------------------------------


def _one_line_error(path: Path, match: str) -> str:
    with pytest.raises(ConfigError, match=match) as exc:
        read_orientations(path)
    text = str(exc.value)
    assert "\n" not in text
    assert f"file {path}" in text
    return text


@pytest.mark.parametrize(("body", "match"), [
    (f"{GOOD_ROW}\n0.01\t1,0,0\t1,0,0,0\n",
     r"line 8, column pelvis_imu: '1,0,0' is not a quaternion \(4 comma-separated"),
    (f"{GOOD_ROW}\n0.01\t1,0,0,0\t1,0,x,0\n",
     r"line 8, column femur_r_imu: '1,0,x,0' is not a quaternion"),
    (f"{GOOD_ROW}\n0.01\t1,0,0,0\t1;0;0;0\n", r"line 8, column femur_r_imu: '1;0;0;0'"),
    (f"{GOOD_ROW}\n0.01\tnan,nan,nan,nan\t1,0,0,0\n",
     r"line 8, column pelvis_imu: the quaternion nan,nan,nan,nan is not finite; NaN rows"),
    (f"{GOOD_ROW}\n0.01\t1,0,0,0\t1,inf,0,0\n",
     r"line 8, column femur_r_imu: the quaternion 1,inf,0,0 is not finite; NaN rows"),
    (f"{GOOD_ROW}\n0.01\t1,0,0,0\t0.5,0.5,0.5,0.4\n",
     r"line 8, column femur_r_imu: the quaternion 0.5,0.5,0.5,0.4 has norm 0.953939; a unit "
     r"quaternion's norm must be 1 within 0.01"),
    (f"{GOOD_ROW}\n0.01\t1,0,0,0\n",
     r"line 8 has 2 cells for the 3 columns \(time and 2 orientations\) of line 6: no "
     r"cell for column femur_r_imu"),
    (f"{GOOD_ROW}\n0.01\t1,0,0,0\t1,0,0,0\t1,0,0,0\n",
     r"line 8 has 4 cells for the 3 .*: cells after the last column, femur_r_imu"),
    (f"{GOOD_ROW}\n0\t1,0,0,0\t1,0,0,0\n",
     r"time in file .* must be strictly increasing: 0 s at line 8 \(sample 1\) is not after "
     r"0 s at line 7"),
    (f"{GOOD_ROW}\nnan\t1,0,0,0\t1,0,0,0\n", r"time in file .* is nan at line 8"),
    (f"{GOOD_ROW}\n1 s\t1,0,0,0\t1,0,0,0\n", r"line 8, column time: '1 s' is not a number"),
    ("", r"has no data rows after its column labels \(line 6\)"),
])
def test_bad_cells_and_rows(tmp_path, body, match):
    _one_line_error(_file(tmp_path, body), match)


def test_norm_tolerance_is_the_documented_constant(tmp_path):
    assert QUATERNION_NORM_TOLERANCE == 1e-2
    inside = _file(tmp_path, "0\t1.0099,0,0,0\t0,0.9901,0,0\n", name="in.sto")
    np.testing.assert_array_equal(read_orientations(inside).quaternions[0],
                                  [[1, 0, 0, 0], [0, 1, 0, 0]])
    outside = _file(tmp_path, "0\t1.0101,0,0,0\t1,0,0,0\n", name="out.sto")
    _one_line_error(outside, r"line 7, column pelvis_imu: .* has norm 1.0101")


@pytest.mark.parametrize(("head", "labels", "match"), [
    (HEAD.replace("Quaternion", "Vec3"), "time\tpelvis_imu\tfemur_r_imu",
     r"line 2: DataType is 'Vec3'; orientation files hold DataType=Quaternion"),
    (HEAD.replace("DataType=Quaternion\n", ""), "time\tpelvis_imu\tfemur_r_imu",
     r"has no DataType line before 'endheader' \(line 4\)"),
    (HEAD.replace("100.000000", "0"), "time\tpelvis_imu\tfemur_r_imu",
     r"line 1: DataRate must be a positive number of samples per second \(Hz\), got '0'"),
    (HEAD.replace("100.000000", "-100"), "time\tpelvis_imu\tfemur_r_imu",
     r"line 1: DataRate must be a positive .* got '-100'"),
    (HEAD.replace("100.000000", "fast"), "time\tpelvis_imu\tfemur_r_imu",
     r"line 1: DataRate must be a positive .* got 'fast'"),
    (HEAD, "time\tpelvis_imu\tpelvis_imu",
     r"line 6 names the column\(s\) \['pelvis_imu'\] twice"),
    (HEAD, "t\tpelvis_imu\tfemur_r_imu", r"line 6: the first column must be time, got 't'"),
    (HEAD, "time", r"line 6 has only the time column; no orientation columns"),
])
def test_bad_headers(tmp_path, head, labels, match):
    path = _write(tmp_path / "bad.sto", f"{head}{labels}\n{GOOD_ROW}\n")
    _one_line_error(path, match)


def test_missing_file_and_plain_storage(tmp_path):
    with pytest.raises(ConfigError, match=r"orientation file .*none.sto does not exist"):
        read_orientations(tmp_path / "none.sto")
    plain = _write(tmp_path / "plain.sto", "x\nendheader\ntime\ta\n0\t1\n")
    _one_line_error(plain, r"has no DataType line")
    rows = _write(tmp_path / "rows.sto", HEAD.replace("version=3", "version=3\nnRows=5")
                  + f"time\tpelvis_imu\tfemur_r_imu\n{GOOD_ROW}\n")
    _one_line_error(rows, r"the header says nRows=5 but the table has 1 rows")


def test_read_storage_is_unchanged_by_the_shared_header(tmp_path):
    path = _write(tmp_path / "old.mot", "legacy\nAngles are in degrees.\nendheader\n"
                  "time knee_angle_r\n0 10\n0.1 20\n")
    table = read_storage(path)
    assert (table.name, table.in_degrees, table.version) == ("legacy", True, 0)
    np.testing.assert_array_equal(table.data, [[0, 10], [0.1, 20]])
    with pytest.raises(ConfigError, match=r"reference file .* does not exist"):
        read_storage(tmp_path / "none.mot")


# -- bad arguments to the writers ----------------------------------------------------------


@pytest.mark.parametrize(("change", "match"), [
    (dict(time=np.zeros((2, 2))), r"time must have shape \(K,\)"),
    (dict(time=np.array([0.0, np.nan, 0.2])), r"time must be finite, got time\[1\] = nan"),
    (dict(time=np.array([0.0, 0.2, 0.1])), r"time must be strictly increasing"),
    (dict(labels=("a", "a")), r"labels must be distinct, got \['a'\] twice"),
    (dict(labels=("a", "b c")), r"labels must be non-empty texts .* got 'b c'"),
    (dict(labels="ab"), r"labels must be a sequence of column labels"),
    (dict(quaternions=np.ones((3, 2, 3))), r"quaternions must have shape \(K, m, 4\)"),
    (dict(quaternions=np.full((3, 2, 4), np.nan)),
     r"quaternions must be finite, got \[nan, nan, nan, nan\] at time\[0\] for a"),
    (dict(quaternions=np.ones((3, 2, 4))), r"quaternions must be unit .* got norm 2"),
    (dict(data_rate=0.0), r"data_rate must be a positive number \(Hz\), got 0.0"),
    (dict(name="two words"), r"name must be one word"),
])
def test_write_orientations_checks_its_arguments(tmp_path, change, match):
    args = dict(time=np.array([0.0, 0.1, 0.2]), labels=("a", "b"),
                quaternions=np.tile([1.0, 0.0, 0.0, 0.0], (3, 2, 1)), data_rate=None,
                name=None)
    args.update(change)
    with pytest.raises(ConfigError, match=match) as exc:
        write_orientations(tmp_path / "x.sto", **args)
    assert "\n" not in str(exc.value)
    assert not (tmp_path / "x.sto").exists()


@pytest.mark.parametrize(("columns", "match"), [
    ({"knee_angle_r": np.zeros(2)}, r"columns\['knee_angle_r'\] must have shape \(K,\)"),
    ({"knee_angle_r": np.array([0.0, np.inf, 0.0])},
     r"columns\['knee_angle_r'\] must be finite, got inf at time\[1\]"),
    ({}, r"columns must name at least one column"),
    ({"time": np.zeros(3)}, r"columns must be non-empty texts .* got 'time'"),
    ([("knee_angle_r", np.zeros(3))], r"columns must be a mapping"),
])
def test_write_motion_checks_its_arguments(tmp_path, columns, match):
    with pytest.raises(ConfigError, match=match):
        write_motion(tmp_path / "x.mot", np.array([0.0, 0.1, 0.2]), columns)
    assert not (tmp_path / "x.mot").exists()
