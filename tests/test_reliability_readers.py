"""Bad point files and scenes: the readers refuse them with a one-line error naming the file."""

import warnings

import numpy as np
import pytest

from graspmatch.exceptions import FileFormatError, InputError, brief
from graspmatch.pointio import read_npz, read_points


# --------------------------------------------------------------------- brief


def test_brief_cuts_long_values():
    huge = int("7" * 400)
    text = brief(huge)
    assert len(text) == 60 and text.endswith("...") and text.startswith("777")
    assert brief("abc") == "'abc'"
    assert brief(1.5) == "1.5"
    assert len(brief("x" * 1000, limit=20)) == 20
    arr = brief(np.zeros((100000, 3)))
    assert arr.startswith("array(") and len(arr) <= 60 and "\n" not in arr
    assert brief(10 ** 5000) == "<int>"  # too long for repr: the type, never a traceback


# --------------------------------------------------------------------- helpers


def _cloud(rng, n=40):
    positions = rng.uniform(-0.1, 0.1, (n, 3))
    normals = rng.standard_normal((n, 3))
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    return positions, normals


def _open3d_file(tmp_path, rng, ext, ascii_, compressed=False, n=40):
    import open3d as o3d

    positions, normals = _cloud(rng, n)
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(positions))
    pcd.normals = o3d.utility.Vector3dVector(normals)
    path = tmp_path / f"cloud_{'ascii' if ascii_ else 'binary'}{'_c' if compressed else ''}{ext}"
    assert o3d.io.write_point_cloud(str(path), pcd, write_ascii=ascii_, compressed=compressed)
    return path, positions, normals


def _ascii_pcd(path, rows, viewpoint="0 0 0 1 0 0 0", points=None, width=None):
    k = rows.shape[1]
    fields = "x y z normal_x normal_y normal_z"[: len("x y z") if k == 3 else None]
    n = len(rows) if points is None else points
    header = (f"VERSION 0.7\nFIELDS {fields}\nSIZE {' '.join(['8'] * k)}\n"
              f"TYPE {' '.join(['F'] * k)}\nCOUNT {' '.join(['1'] * k)}\n"
              f"WIDTH {n if width is None else width}\nHEIGHT 1\nVIEWPOINT {viewpoint}\n"
              f"POINTS {n}\nDATA ascii\n")
    path.write_text(header + "\n".join(" ".join(repr(float(v)) for v in r) for r in rows) + "\n")
    return path


def _claim(path, old: bytes, new: bytes):
    data = path.read_bytes()
    assert old in data
    path.write_bytes(data.replace(old, new, 1))


@pytest.fixture
def no_open3d_read(monkeypatch):
    """Fail the test if Open3D is asked to read: the header check must refuse first."""
    import open3d as o3d

    def refuse(*args, **kwargs):
        raise AssertionError("Open3D read a file whose header disagrees with its data")

    monkeypatch.setattr(o3d.io, "read_point_cloud", refuse)


# --------------------------------------------------------------------- headers that claim too much


@pytest.mark.parametrize("ascii_, compressed", [(True, False), (False, False), (False, True)])
def test_pcd_claiming_more_points_than_it_holds(tmp_path, rng, no_open3d_read, ascii_, compressed):
    path, _, _ = _open3d_file(tmp_path, rng, ".pcd", ascii_, compressed)
    _claim(path, b"WIDTH 40", b"WIDTH 99999999")
    _claim(path, b"POINTS 40", b"POINTS 99999999")
    with pytest.raises(FileFormatError, match=rf"{path.name}: the header claims 99999999 points .*"
                                              r"holds 40\b"):
        read_points(path)


@pytest.mark.parametrize("ascii_", [True, False])
def test_ply_claiming_more_vertices_than_it_holds(tmp_path, rng, no_open3d_read, ascii_):
    path, _, _ = _open3d_file(tmp_path, rng, ".ply", ascii_)
    _claim(path, b"element vertex 40", b"element vertex 100000000")
    with pytest.raises(FileFormatError, match=rf"{path.name}: the header claims 100000000 points .*"
                                              r"holds 40\b"):
        read_points(path)


@pytest.mark.parametrize("ext", [".ply", ".pcd"])
def test_fewer_claimed_than_held_is_refused(tmp_path, rng, ext):
    path, _, _ = _open3d_file(tmp_path, rng, ext, True)
    if ext == ".pcd":
        _claim(path, b"WIDTH 40", b"WIDTH 30")
        _claim(path, b"POINTS 40", b"POINTS 30")
    else:
        _claim(path, b"element vertex 40", b"element vertex 30")
    with pytest.raises(FileFormatError, match=rf"{path.name}: the header claims 30 points but the "
                                              r"file holds 40"):
        read_points(path)


def test_pcd_compressed_sizes_checked(tmp_path, rng, no_open3d_read):
    import struct

    path, _, _ = _open3d_file(tmp_path, rng, ".pcd", False, compressed=True)
    data = path.read_bytes()
    at = data.index(b"DATA binary_compressed\n") + len(b"DATA binary_compressed\n")
    packed, unpacked = struct.unpack("<II", data[at:at + 8])
    bigger = data[:at] + struct.pack("<II", packed, 10 ** 9) + data[at + 8:]
    path.write_bytes(bigger)
    with pytest.raises(FileFormatError, match=rf"{path.name}: the header claims 40 points .*"
                                              "compressed block"):
        read_points(path)


def test_open3d_short_read_is_an_error(tmp_path, rng, monkeypatch):
    import open3d as o3d

    path, positions, _ = _open3d_file(tmp_path, rng, ".ply", False)
    real = o3d.io.read_point_cloud

    def short(*args, **kwargs):
        pcd = real(*args, **kwargs)
        return pcd.select_by_index(list(range(10)))

    monkeypatch.setattr(o3d.io, "read_point_cloud", short)
    with pytest.raises(FileFormatError, match=rf"{path.name}: Open3D read 10 points, the header "
                                              r"claims 40"):
        read_points(path)


def test_good_files_still_read(tmp_path, rng):
    """Organised PCDs, big-endian PLYs, and meshes saved as PLY pass the header check."""
    import open3d as o3d
    import trimesh

    positions, normals = _cloud(rng, 50)
    pcd = _ascii_pcd(tmp_path / "organised.pcd", np.c_[positions, normals], points=50, width=50)
    _claim(pcd, b"WIDTH 50\nHEIGHT 1", b"WIDTH 10\nHEIGHT 5")
    np.testing.assert_allclose(read_points(pcd).positions, positions, atol=1e-12)
    be = tmp_path / "big_endian.ply"
    be.write_bytes(b"ply\nformat binary_big_endian 1.0\ncomment made by hand\nelement vertex 50\n"
                   b"property float x\nproperty float y\nproperty float z\nend_header\n"
                   + positions.astype(">f4").tobytes())
    np.testing.assert_allclose(read_points(be).positions, positions.astype(np.float32), atol=0)
    mesh = trimesh.creation.icosphere()
    for encoding in ("binary", "ascii"):
        path = tmp_path / f"mesh_{encoding}.ply"
        path.write_bytes(trimesh.exchange.ply.export_ply(mesh, encoding=encoding))
        np.testing.assert_allclose(read_points(path).positions, mesh.vertices, atol=1e-6)
    box = o3d.geometry.TriangleMesh.create_box()
    box.compute_vertex_normals()
    path = tmp_path / "box.ply"
    assert o3d.io.write_triangle_mesh(str(path), box, write_ascii=True)
    assert read_points(path).positions.shape == (8, 3)


# --------------------------------------------------------------------- truncated files


@pytest.mark.parametrize("ext, ascii_, compressed", [(".ply", True, False), (".ply", False, False),
                                                     (".pcd", True, False), (".pcd", False, False),
                                                     (".pcd", False, True)])
def test_truncated_files_are_errors(tmp_path, rng, ext, ascii_, compressed):
    path, _, _ = _open3d_file(tmp_path, rng, ext, ascii_, compressed)
    data = path.read_bytes()
    path.write_bytes(data[: len(data) - 300])
    with pytest.raises(FileFormatError, match=rf"{path.name}: the header claims 40 points .*"
                                              r"(holds \d+|truncated)") as info:
        read_points(path)
    assert "\n" not in str(info.value)


def test_truncated_ply_never_returns_uninitialised_rows(tmp_path, rng):
    path, positions, _ = _open3d_file(tmp_path, rng, ".ply", False)
    row = 6 * 8  # x y z nx ny nz as double
    data = path.read_bytes()
    path.write_bytes(data[: len(data) - 5 * row])
    with pytest.raises(FileFormatError, match=rf"{path.name}: the header claims 40 points .* "
                                              r"holds 35 "):
        read_points(path)


def test_ascii_values_that_are_not_numbers(tmp_path, rng):
    positions, normals = _cloud(rng, 10)
    for ext in (".pcd", ".ply"):
        path, _, _ = _open3d_file(tmp_path, rng, ext, True, n=10)
        lines = path.read_text().splitlines()
        end = next(i for i, line in enumerate(lines) if line.startswith(("DATA", "end_header")))
        words = lines[end + 3].split()
        words[1] = "abc"
        lines[end + 3] = " ".join(words)
        path.write_text("\n".join(lines) + "\n")
        with pytest.raises(FileFormatError, match=rf"{path.name}: line {end + 4}: 'abc' is not a "
                                                  "number"):
            read_points(path)


# ----------------------------------------------------------- NaN rows keep the file's normals


def test_nan_row_in_six_columns_keeps_the_file_normals(tmp_path, rng):
    from graspmatch.core.surface import SurfaceDistribution

    positions, normals = _cloud(rng, 40)
    arr = np.c_[positions, normals]
    arr[7, 0] = np.nan  # a position
    arr[12, 4] = np.nan  # a normal only
    arr[20, 5] = np.inf
    path = tmp_path / "holes.xyz"
    np.savetxt(path, arr, fmt="%.17g")
    surface = SurfaceDistribution.from_file(path, h=0.05)
    assert surface.cleaning.nonfinite == 3
    keep = np.setdiff1d(np.arange(40), [7, 12, 20])
    np.testing.assert_allclose(surface.positions, positions[keep], atol=1e-12)
    np.testing.assert_allclose(surface.orientations, normals[keep], atol=1e-12)


def test_nan_row_in_pcd_keeps_the_file_normals(tmp_path, rng):
    from graspmatch.core.surface import SurfaceDistribution

    positions, normals = _cloud(rng, 30)
    normals[4] = np.nan
    path = _ascii_pcd(tmp_path / "holes.pcd", np.c_[positions, normals])
    surface = SurfaceDistribution.from_file(path, h=0.05, viewpoint=False)
    assert surface.cleaning.nonfinite == 1
    keep = np.setdiff1d(np.arange(30), [4])
    np.testing.assert_allclose(surface.orientations, normals[keep], atol=1e-12)


# --------------------------------------------------------------------- dtypes


@pytest.mark.parametrize("dtype, why", [(np.complex128, "complex dtype complex128"),
                                        ([("x", "f8"), ("y", "f8"), ("z", "f8")], "numeric array"),
                                        (np.bool_, "numeric array")])
def test_npy_refuses_complex_structured_and_boolean(tmp_path, dtype, why):
    path = tmp_path / "odd.npy"
    np.save(path, np.zeros((5, 3) if not isinstance(dtype, list) else 5, dtype=dtype))
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # refused, not cast with a ComplexWarning
        with pytest.raises(FileFormatError, match=rf"odd\.npy: expected .*{why}"):
            read_points(path)


def test_npy_object_arrays_are_refused_before_loading(tmp_path):
    path = tmp_path / "objects.npy"
    np.save(path, np.array([[1.0, 2.0, None]], dtype=object), allow_pickle=True)
    with pytest.raises(FileFormatError, match=r"objects\.npy: holds Python objects"):
        read_points(path)


def test_npy_header_claiming_more_than_the_file_holds(tmp_path, rng):
    path = tmp_path / "short.npy"
    np.save(path, rng.standard_normal((100, 3)))
    path.write_bytes(path.read_bytes()[:-800])
    with pytest.raises(FileFormatError, match=r"short\.npy: the header claims shape \(100, 3\) "
                                              r"\(2400 bytes\) but the file holds 1600 bytes"):
        read_points(path)


def test_npz_member_claiming_more_than_it_holds(tmp_path, rng):
    import zipfile

    from graspmatch.files import npy_bytes

    member = npy_bytes(rng.standard_normal((10, 3)))
    header_end = member.index(b"\n") + 1
    big = member[:header_end].replace(b"(10, 3)", b"(99, 3)") + member[header_end:]
    path = tmp_path / "scene.npz"
    with zipfile.ZipFile(path, "w") as z:
        z.writestr("points.npy", big)
    with pytest.raises(FileFormatError, match=r"scene\.npz: .*array 'points': the header claims "
                                              r"shape \(99, 3\)"):
        read_npz(path)


# --------------------------------------------------------------------- unclear errors


@pytest.mark.parametrize("viewpoint", ["abc", "0 0", "1e308", "1e308 0 0 1 0 0 0",
                                       "nan 0 0 1 0 0 0", "0 0 0 1 0 0 0 0"])
def test_pcd_viewpoint_refused_at_read(tmp_path, rng, viewpoint):
    positions, normals = _cloud(rng, 20)
    path = _ascii_pcd(tmp_path / "x.pcd", np.c_[positions, normals], viewpoint=viewpoint)
    with pytest.raises(FileFormatError) as info:
        read_points(path)
    message = str(info.value)
    assert message.startswith(f"{path}: VIEWPOINT expects 7 finite numbers (tx ty tz qw qx qy qz)")
    assert message.endswith(f"got {viewpoint!r}") and "\n" not in message


def test_a_400_digit_number_is_not_echoed_whole(tmp_path, rng):
    positions, _ = _cloud(rng, 20)
    digits = "9" * 400
    for field in ("WIDTH", "VIEWPOINT"):
        path = _ascii_pcd(tmp_path / f"{field}.pcd", positions,
                          **({"width": digits} if field == "WIDTH" else {"viewpoint": digits}))
        with pytest.raises(FileFormatError, match=rf"{field}\.pcd: {field} expects") as info:
            read_points(path)
        assert len(str(info.value)) < 250 and "..." in str(info.value)
    ply = tmp_path / "count.ply"
    ply.write_text(f"ply\nformat ascii 1.0\nelement vertex {digits}\nproperty float x\n"
                   "property float y\nproperty float z\nend_header\n0 0 0\n")
    with pytest.raises(FileFormatError, match=r"count\.ply: element 'vertex' expects an integer") \
            as info:
        read_points(ply)
    assert len(str(info.value)) < 250


def test_surface_viewpoint_of_the_wrong_shape_is_named(rng):
    from graspmatch.core.surface import SurfaceDistribution

    positions, _ = _cloud(rng, 30)
    for bad in ([0.0, 0.0], [1e308, 0.0, 0.0], "abc"):
        with pytest.raises(InputError, match=r"^viewpoint expects 3 finite numbers \(x y z\)"):
            SurfaceDistribution.from_arrays(positions, viewpoint=bad)


def _scene_file(tmp_path, rng, **changes):
    arrays = dict(points=rng.uniform(-0.1, 0.1, (20, 3)).astype(np.float32),
                  labels=np.zeros(20, np.int16), label_names=np.array(["box/body"]),
                  viewpoint=np.array([0.3, -0.4, 0.6]), T_world_base=np.eye(4),
                  target=np.array("box"))
    arrays.update(changes)
    path = tmp_path / "scene.npz"
    np.savez(path, **{k: v for k, v in arrays.items() if v is not None})
    return path


def test_labelled_scene_good_file_loads(tmp_path, rng):
    from graspmatch.sim.labelled import LabelledCloud

    cloud = LabelledCloud.load(_scene_file(tmp_path, rng))
    assert cloud.points.shape == (20, 3) and cloud.target == "box"
    np.testing.assert_array_equal(cloud.T_world_base, np.eye(4))


@pytest.mark.parametrize("changes, message", [
    (dict(viewpoint=np.zeros(2)), r"scene\.npz: viewpoint expects 3 numbers, got shape \(2,\)$"),
    (dict(viewpoint=np.array([np.nan, 0, 0])), r"scene\.npz: viewpoint expects 3 finite numbers"),
    (dict(viewpoint=np.array([1e308, 0, 0])), r"scene\.npz: viewpoint expects 3 finite numbers"),
    (dict(T_world_base=np.eye(3)),
     r"scene\.npz: T_world_base expects a \(4, 4\) rigid transform, got shape \(3, 3\)$"),
    (dict(T_world_base=2 * np.eye(4)), r"scene\.npz: .*T_world_base.*rigid"),
    (dict(T_world_base=np.full((4, 4), np.nan)), r"scene\.npz: .*T_world_base.*(NaN|finite)"),
    (dict(points=np.zeros((20, 3), np.complex128)),
     r"scene\.npz: points expects real numbers, got dtype 'complex128'"),
    (dict(labels=np.zeros(20, np.float64)), r"scene\.npz: labels expects integers"),
    (dict(label_names=np.array([1, 2])), r"scene\.npz: label_names expects a 1-D array of strings"),
    (dict(target=np.array(["a", "b"])), r"scene\.npz: target expects one string"),
])
def test_labelled_scene_bad_arrays_are_named(tmp_path, rng, changes, message):
    from graspmatch.sim.labelled import LabelledCloud

    with pytest.raises(FileFormatError, match=message) as info:
        LabelledCloud.load(_scene_file(tmp_path, rng, **changes))
    assert "\n" not in str(info.value)


# --------------------------------------------------------------------- malformed headers


@pytest.mark.parametrize("old, new, message", [
    (b"SIZE 8 8 8", b"SIZE 8 8", r"SIZE expects 3 values \(one per field of FIELDS\), got 2"),
    (b"TYPE F F F", b"TYPE F F Q", r"field 'z' has TYPE 'Q' and SIZE 8"),
    (b"FIELDS x y z", b"FIELDS a b c", r"FIELDS has no x, y and z"),
    (b"DATA ascii", b"DATA zip", r"DATA expects ascii, binary or binary_compressed, got 'zip'"),
    (b"DATA ascii", b"DATUM ascii", r"not a PCD file: its header has no end"),
    (b"WIDTH 20", b"WIDTH 7", r"WIDTH x HEIGHT \(7 x 1\) disagrees with POINTS 20"),
    (b"POINTS 20", b"POINTS -1", r"POINTS expects an integer from 0"),
])
def test_pcd_header_errors(tmp_path, rng, old, new, message):
    positions, _ = _cloud(rng, 20)
    path = _ascii_pcd(tmp_path / "h.pcd", positions)
    _claim(path, old, new)
    with pytest.raises(FileFormatError, match=rf"h\.pcd: {message}"):
        read_points(path)


@pytest.mark.parametrize("header, message", [
    ("ply\nformat zip 1.0\nelement vertex 1\nproperty float x\nend_header\n",
     r"format expects ascii, binary_little_endian or binary_big_endian, got 'zip'"),
    ("ply\nformat ascii 1.0\nelement face 1\nproperty list uchar int vertex_indices\nend_header\n",
     r"the PLY header has no 'element vertex'"),
    ("ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nend_header\n",
     r"the vertex element has no x, y and z properties"),
    ("ply\nformat ascii 1.0\nelement vertex 1\nproperty quaternion x\nend_header\n",
     r"line 4: property expects a type"),
    ("ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\n",
     r"not a PLY file: its header has no end"),
    ("solid cube\nendsolid\n", r"not a PLY file"),
])
def test_ply_header_errors(tmp_path, header, message):
    path = tmp_path / "h.ply"
    path.write_text(header + "0 0 0\n")
    with pytest.raises(FileFormatError, match=rf"h\.ply: {message}"):
        read_points(path)


def test_ascii_row_of_the_wrong_width(tmp_path, rng):
    positions, _ = _cloud(rng, 5)
    path = _ascii_pcd(tmp_path / "w.pcd", positions)
    lines = path.read_text().splitlines()
    lines[-2] += " 7"
    path.write_text("\n".join(lines) + "\n")
    with pytest.raises(FileFormatError, match=rf"w\.pcd: line {len(lines) - 1}: holds 4 values, "
                                              r"the header's fields give 3"):
        read_points(path)
