"""graspmatch.pointio: point files (.xyz/.txt, .npy, .ply, .pcd), .npz and .json, units."""

import dataclasses
import json

import numpy as np
import pytest

from graspmatch.exceptions import FileFormatError
from graspmatch.pointio import (
    POINT_FORMATS,
    PointFile,
    read_json,
    read_npz,
    read_points,
    unit_scale,
    write_npz,
)


def _cloud(rng, n=50):
    positions = rng.uniform(-0.5, 0.5, (n, 3))
    normals = rng.standard_normal((n, 3))
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    quats = rng.standard_normal((n, 4))
    quats /= np.linalg.norm(quats, axis=1, keepdims=True)
    return positions, normals, quats


def _write_ascii_pcd(path, positions, normals=None, viewpoint="0 0 0 1 0 0 0"):
    fields = "x y z" + (" normal_x normal_y normal_z" if normals is not None else "")
    k = len(fields.split())
    rows = positions if normals is None else np.c_[positions, normals]
    header = (f"# .PCD v0.7 - Point Cloud Data file format\nVERSION 0.7\nFIELDS {fields}\n"
              f"SIZE {' '.join(['8'] * k)}\nTYPE {' '.join(['F'] * k)}\n"
              f"COUNT {' '.join(['1'] * k)}\nWIDTH {len(rows)}\nHEIGHT 1\n"
              f"VIEWPOINT {viewpoint}\nPOINTS {len(rows)}\nDATA ascii\n")
    body = "\n".join(" ".join(repr(float(v)) for v in row) for row in rows)
    path.write_text(header + body + "\n")


# --------------------------------------------------------------------- text and .npy


@pytest.mark.parametrize("ext", [".xyz", ".txt"])
def test_text_three_columns(tmp_path, rng, ext):
    positions, _, _ = _cloud(rng)
    path = tmp_path / f"cloud{ext}"
    np.savetxt(path, positions, fmt="%.17g", header="x y z")
    pf = read_points(path)
    assert isinstance(pf, PointFile)
    np.testing.assert_array_equal(pf.positions, positions)
    assert pf.positions.dtype == np.float64 and pf.positions.flags.c_contiguous
    assert pf.normals is None and pf.quaternions is None and pf.viewpoint is None


@pytest.mark.parametrize("ext", [".xyz", ".txt"])
def test_text_six_columns_are_normals(tmp_path, rng, ext):
    positions, normals, _ = _cloud(rng)
    path = tmp_path / f"cloud{ext}"
    np.savetxt(path, np.c_[positions, normals], fmt="%.17g")
    pf = read_points(path)
    np.testing.assert_array_equal(pf.positions, positions)
    np.testing.assert_array_equal(pf.normals, normals)
    assert pf.quaternions is None


def test_text_seven_columns_are_quaternions_wxyz(tmp_path, rng):
    positions, _, quats = _cloud(rng)
    path = tmp_path / "se3.txt"
    np.savetxt(path, np.c_[positions, quats], fmt="%.17g")
    pf = read_points(path)
    np.testing.assert_array_equal(pf.positions, positions)
    np.testing.assert_array_equal(pf.quaternions, quats)
    assert pf.normals is None


def test_text_single_row_and_scalar_column(tmp_path, rng):
    path = tmp_path / "one.xyz"
    path.write_text("1 2 3\n")
    pf = read_points(path)
    np.testing.assert_array_equal(pf.positions, [[1.0, 2.0, 3.0]])
    # x y z plus one scalar (intensity): positions only
    positions, _, _ = _cloud(rng, 10)
    path = tmp_path / "intensity.xyz"
    np.savetxt(path, np.c_[positions, rng.uniform(0, 1, 10)], fmt="%.17g")
    pf = read_points(path)
    np.testing.assert_array_equal(pf.positions, positions)
    assert pf.normals is None and pf.quaternions is None


@pytest.mark.parametrize("columns", [3, 6, 7])
def test_npy_round_trip(tmp_path, rng, columns):
    positions, normals, quats = _cloud(rng)
    arr = {3: positions, 6: np.c_[positions, normals], 7: np.c_[positions, quats]}[columns]
    path = tmp_path / "cloud.npy"
    np.save(path, arr.astype(np.float32))
    pf = read_points(path)
    assert pf.positions.dtype == np.float64
    np.testing.assert_array_equal(pf.positions, positions.astype(np.float32))
    if columns == 6:
        np.testing.assert_array_equal(pf.normals, normals.astype(np.float32))
    else:
        assert pf.normals is None
    if columns == 7:
        np.testing.assert_array_equal(pf.quaternions, quats.astype(np.float32))
    else:
        assert pf.quaternions is None


def test_npy_refuses_pickles_and_non_numbers(tmp_path):
    path = tmp_path / "objects.npy"
    np.save(path, np.array([{"x": 1}, None], dtype=object), allow_pickle=True)
    with pytest.raises(FileFormatError, match=r"objects\.npy"):
        read_points(path)
    path = tmp_path / "strings.npy"
    np.save(path, np.array([["a", "b", "c"]]))
    with pytest.raises(FileFormatError, match=r"strings\.npy: expected a numeric array"):
        read_points(path)


# --------------------------------------------------------------------- .ply and .pcd


@pytest.mark.parametrize("ext", [".ply", ".pcd"])
@pytest.mark.parametrize("with_normals", [False, True])
def test_open3d_round_trip(tmp_path, rng, ext, with_normals):
    import open3d as o3d

    positions, normals, _ = _cloud(rng)
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(positions))
    if with_normals:
        pcd.normals = o3d.utility.Vector3dVector(normals)
    path = tmp_path / f"cloud{ext}"
    assert o3d.io.write_point_cloud(str(path), pcd)
    pf = read_points(path)
    np.testing.assert_allclose(pf.positions, positions, rtol=0, atol=1e-6)
    if with_normals:
        np.testing.assert_allclose(pf.normals, normals, rtol=0, atol=1e-6)
    else:
        assert pf.normals is None
    assert pf.quaternions is None
    if ext == ".ply":
        assert pf.viewpoint is None


def test_pcd_viewpoint(tmp_path, rng):
    positions, normals, _ = _cloud(rng, 20)
    path = tmp_path / "view.pcd"
    _write_ascii_pcd(path, positions, normals, viewpoint="0.5 -1 2.25 1 0 0 0")
    pf = read_points(path)
    np.testing.assert_allclose(pf.positions, positions, atol=1e-12)
    np.testing.assert_allclose(pf.normals, normals, atol=1e-12)
    np.testing.assert_array_equal(pf.viewpoint, [0.5, -1.0, 2.25])


def test_open3d_formats_keep_nan_rows(tmp_path, rng):
    positions, _, _ = _cloud(rng, 20)
    positions[[3, 11]] = np.nan
    path = tmp_path / "holes.pcd"
    _write_ascii_pcd(path, positions)
    pf = read_points(path)
    assert pf.positions.shape == (20, 3)
    np.testing.assert_array_equal(np.flatnonzero(~np.isfinite(pf.positions).all(1)), [3, 11])


def test_empty_ply_is_an_error(tmp_path):
    path = tmp_path / "empty.ply"
    path.write_text("ply\nformat ascii 1.0\nelement vertex 0\nproperty float x\n"
                    "property float y\nproperty float z\nend_header\n")
    with pytest.raises(FileFormatError, match=r"empty\.ply: no points"):
        read_points(path)


# --------------------------------------------------------------------- NaN / inf rows


def test_read_points_keeps_non_finite_rows_raw(tmp_path, rng):
    positions, normals, _ = _cloud(rng, 30)
    positions[4, 0] = np.nan
    positions[9, 2] = np.inf
    normals[17, 1] = -np.inf
    path = tmp_path / "holes.xyz"
    np.savetxt(path, np.c_[positions, normals], fmt="%.17g")
    pf = read_points(path)
    assert pf.positions.shape == (30, 3)
    bad = ~(np.isfinite(pf.positions).all(1) & np.isfinite(pf.normals).all(1))
    np.testing.assert_array_equal(np.flatnonzero(bad), [4, 9, 17])


@pytest.mark.parametrize("columns", [3, 6])
def test_non_finite_rows_dropped_and_counted_when_loaded(tmp_path, rng, columns):
    from graspmatch.core.surface import SurfaceDistribution

    positions, normals, _ = _cloud(rng, 60)
    positions[[5, 20]] = np.nan
    positions[33, 1] = np.inf
    arr = positions if columns == 3 else np.c_[positions, normals]
    path = tmp_path / "holes.xyz"
    np.savetxt(path, arr, fmt="%.17g")
    surface = SurfaceDistribution.from_file(path, h=0.05)
    assert surface.cleaning.nonfinite == 3
    assert len(surface.positions) == 57
    keep = np.setdiff1d(np.arange(60), [5, 20, 33])
    np.testing.assert_allclose(surface.positions, positions[keep], atol=1e-12)


# --------------------------------------------------------------------- units


def test_unit_scale():
    assert unit_scale("m") == 1.0
    assert unit_scale("cm") == pytest.approx(0.01)
    assert unit_scale("mm") == pytest.approx(0.001)
    with pytest.raises(FileFormatError, match=r"Unknown units 'inch'.*\['cm', 'm', 'mm'\]"):
        unit_scale("inch")


@pytest.mark.parametrize("units, scale", [("m", 1.0), ("cm", 0.01), ("mm", 0.001)])
def test_units_scale_a_file_to_metres(tmp_path, rng, units, scale):
    from graspmatch.core.surface import SurfaceDistribution

    positions, normals, _ = _cloud(rng, 40)
    in_units = positions / scale
    path = tmp_path / "cloud.txt"
    np.savetxt(path, np.c_[in_units, normals], fmt="%.17g")
    np.testing.assert_array_equal(read_points(path).positions, in_units)  # raw, file units
    surface = SurfaceDistribution.from_file(path, units=units, h=0.05)
    np.testing.assert_allclose(surface.positions, positions, atol=1e-12)


# --------------------------------------------------------------------- errors


@pytest.mark.parametrize("name", ["missing.xyz", "missing.npy", "missing.ply", "missing.pcd"])
def test_missing_file(tmp_path, name):
    with pytest.raises(FileFormatError, match=rf"{name}: no such file"):
        read_points(tmp_path / name)


@pytest.mark.parametrize("name", ["cloud.csv", "cloud.obj", "cloud"])
def test_unknown_extension(tmp_path, name):
    path = tmp_path / name
    path.write_text("0 0 0\n")
    with pytest.raises(FileFormatError, match=rf"{name}: unknown point format") as info:
        read_points(path)
    for ext in POINT_FORMATS:
        assert ext in str(info.value)


@pytest.mark.parametrize("columns", [2, 5, 8])
def test_wrong_column_count(tmp_path, rng, columns):
    path = tmp_path / f"c{columns}.xyz"
    np.savetxt(path, rng.standard_normal((6, columns)))
    with pytest.raises(FileFormatError, match=rf"c{columns}\.xyz: expected 3 .* got shape \(6, "
                                              rf"{columns}\)"):
        read_points(path)
    npy = tmp_path / f"c{columns}.npy"
    np.save(npy, rng.standard_normal((6, columns)))
    with pytest.raises(FileFormatError, match=rf"c{columns}\.npy: expected 3"):
        read_points(npy)


def test_wrong_dimensions_npy(tmp_path, rng):
    path = tmp_path / "cube.npy"
    np.save(path, rng.standard_normal((2, 3, 3)))
    with pytest.raises(FileFormatError, match=r"cube\.npy: expected .* got shape \(2, 3, 3\)"):
        read_points(path)


def test_text_not_numbers(tmp_path):
    path = tmp_path / "words.txt"
    path.write_text("x y z\n1 2 three\n")
    with pytest.raises(FileFormatError, match=r"words\.txt: not a whitespace-separated table"):
        read_points(path)


def test_file_format_error_is_a_value_error(tmp_path):
    with pytest.raises(ValueError):
        read_points(tmp_path / "nothing.xyz")


# --------------------------------------------------------------------- .npz and .json


@pytest.mark.parametrize("compressed", [False, True])
def test_npz_round_trip(tmp_path, rng, compressed):
    arrays = {"points": rng.standard_normal((30, 3)), "labels": rng.integers(0, 5, 30),
              "T_world_camera": np.eye(4), "name": np.array("scene")}
    path = tmp_path / "sub" / "dir" / "data.npz"
    assert write_npz(path, arrays, compressed=compressed) == path
    assert sorted(p.name for p in path.parent.iterdir()) == ["data.npz"]  # no temporary left
    back = read_npz(path)
    assert sorted(back) == sorted(arrays)
    for key, value in arrays.items():
        np.testing.assert_array_equal(back[key], value)
        assert back[key].dtype == value.dtype


def test_npz_overwrite(tmp_path, rng):
    path = tmp_path / "data.npz"
    write_npz(path, {"a": np.zeros(3)})
    write_npz(path, {"b": np.ones(2)})
    back = read_npz(path)
    assert list(back) == ["b"]
    np.testing.assert_array_equal(back["b"], np.ones(2))


def test_npz_errors(tmp_path):
    with pytest.raises(FileFormatError, match=r"absent\.npz: no such file"):
        read_npz(tmp_path / "absent.npz")
    garbage = tmp_path / "garbage.npz"
    garbage.write_bytes(b"not a zip file at all")
    with pytest.raises(FileFormatError, match=r"garbage\.npz: not a readable \.npz"):
        read_npz(garbage)
    pickled = tmp_path / "pickled.npz"
    np.savez(pickled, obj=np.array([{"a": 1}], dtype=object))
    with pytest.raises(FileFormatError, match=r"pickled\.npz: not a readable \.npz without pickle"):
        read_npz(pickled)


def test_read_json(tmp_path):
    path = tmp_path / "box.json"
    doc = {"center": [0.1, 0.2, 0.3], "units": "mm"}
    path.write_text(json.dumps(doc))
    assert read_json(path) == doc
    with pytest.raises(FileFormatError, match=r"absent\.json: cannot read"):
        read_json(tmp_path / "absent.json")
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    with pytest.raises(FileFormatError, match=r"bad\.json: not valid JSON"):
        read_json(bad)


def test_point_file_is_frozen(tmp_path):
    path = tmp_path / "one.xyz"
    path.write_text("1 2 3\n")
    pf = read_points(path)
    with pytest.raises(dataclasses.FrozenInstanceError):
        pf.positions = np.zeros((1, 3))
