"""Reading point files: .xyz/.txt, .ply, .pcd, .npy.

Columns of text and .npy files: 3 (x y z), 6 (x y z nx ny nz) or 7
(x y z qw qx qy qz, Nuklei's SE(3) points). .ply and .pcd are read with
Open3D (positions, and normals where the file has them); mesh .ply/.stl/.obj
files are read by :meth:`SurfaceDistribution.from_mesh`.

Every header is checked against its file before anything is allocated for
it: a .ply or .pcd whose header claims more (or fewer) points than its data
holds, a truncated file, an ascii value that is no number, a malformed
VIEWPOINT, an .npy or .npz array whose header claims more than its bytes, and
complex, object or structured arrays are FileFormatErrors naming the file.

Open3D is imported only for the .ply and .pcd files not read here, and then
without its plotting front end (:func:`open3d_without_plotting`), which
graspmatch never uses.
"""

from __future__ import annotations

import contextlib
import io
import os
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from graspmatch.files import write_file_atomic
from graspmatch.exceptions import FileFormatError, brief

POINT_FORMATS = (".xyz", ".txt", ".ply", ".pcd", ".npy")

#: metres per unit, for the ``units=`` options
UNITS = {"m": 1.0, "cm": 0.01, "mm": 0.001}


def unit_scale(units: str) -> float:
    """Metres per unit of a units name ("m", "cm", "mm")."""
    try:
        return UNITS[units]
    except KeyError:
        raise FileFormatError(f"Unknown units {units!r}; use one of {sorted(UNITS)}") from None


@dataclass(frozen=True)
class PointFile:
    """The raw contents of a point file, in the file's own units."""

    positions: np.ndarray  # (N, 3)
    normals: np.ndarray | None  # (N, 3) or None
    quaternions: np.ndarray | None  # (N, 4) wxyz or None
    viewpoint: np.ndarray | None  # (3,) sensor origin, where the file records one


def _from_columns(arr: np.ndarray, path: Path) -> PointFile:
    if arr.ndim == 1 and arr.size in (3, 6, 7):
        arr = arr[None]
    if arr.ndim != 2 or arr.shape[1] not in (3, 4, 6, 7):
        raise FileFormatError(f"{path}: expected 3 (x y z), 6 (x y z nx ny nz) or 7 "
                              f"(x y z qw qx qy qz) columns, got shape {arr.shape}")
    if arr.shape[1] == 4:  # x y z + one scalar (intensity, rgb): positions only
        arr = arr[:, :3]
    pos = arr[:, :3]
    normals = arr[:, 3:6] if arr.shape[1] == 6 else None
    quats = arr[:, 3:7] if arr.shape[1] == 7 else None
    return PointFile(np.ascontiguousarray(pos), normals, quats, None)


#: the largest |value| a file's VIEWPOINT may hold, in the file's units: beyond it
#: the sensor is no sensor of the cloud and downstream geometry overflows
VIEWPOINT_LIMIT = 1e9

_HEADER_BYTES = 1 << 20  # a PCD or PLY header longer than this is not one
_BATCH_BYTES = 1 << 22  # ascii data is checked this many bytes at a time

_PCD_SIZES = {"I": (1, 2, 4, 8), "U": (1, 2, 4, 8), "F": (4, 8)}
_PLY_SIZES = {"char": 1, "int8": 1, "uchar": 1, "uint8": 1, "short": 2, "int16": 2,
              "ushort": 2, "uint16": 2, "int": 4, "int32": 4, "uint": 4, "uint32": 4,
              "float": 4, "float32": 4, "double": 8, "float64": 8}
_PLY_STRUCT = {"char": "b", "int8": "b", "uchar": "B", "uint8": "B", "short": "h", "int16": "h",
               "ushort": "H", "uint16": "H", "int": "i", "int32": "i", "uint": "I", "uint32": "I"}
_LZF_RATIO = 88  # LZF expands 3 bytes to at most 264: no block unpacks to more than 88x its size


def _cut(exc) -> str:
    """An exception's text for a message, cut as every graspmatch message cuts values."""
    return brief(str(exc), 120)


def _header_int(path: Path, key: str, text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        value = -1
    if not 0 <= value < 2 ** 63:  # a larger count is no file's: refuse it before any arithmetic
        raise FileFormatError(f"{path}: {key} expects an integer from 0 to 2**63 - 1, got "
                              f"{brief(text)}")
    return value


def _read_header(f, path: Path, kind: str, last) -> tuple[list[tuple[int, str]], int]:
    """The header lines (number, text) up to the one ``last(words)`` accepts, and the offset
    of the data after it."""
    lines = []
    number = 0
    while f.tell() < _HEADER_BYTES:
        raw = f.readline(_HEADER_BYTES)
        if not raw:
            break
        number += 1
        text = raw.decode("latin-1").strip()
        lines.append((number, text))
        if last(text.split()):
            return lines, f.tell()
    raise FileFormatError(f"{path}: not a {kind} file: its header has no end "
                          f"(no {'DATA' if kind == 'PCD' else 'end_header'} line)")


def _first_bad_row(lines, width):
    """(index, why) of the first row of ``lines`` (bytes) that is not ``width`` numbers."""
    for i, raw in enumerate(lines):
        words = raw.split()
        for word in words:
            try:
                float(word)
            except ValueError:
                return i, f"{brief(word.decode('latin-1'))} is not a number"
        if width is not None and len(words) != width:
            return i, f"holds {len(words)} values, the header's fields give {width}"
    return None


def _scan_ascii(f, path: Path, first_line: int, blocks: list[tuple[str, int, int | None]],
                keep=None):
    """Check the ascii data after a header against the rows it claims, streaming.

    ``blocks`` lists (label, rows, values per row or None when rows vary) in file
    order. Raises FileFormatError naming the file when a block has fewer rows than
    claimed or the file more, else when a row holds the wrong number of values or a
    value that is no number. Memory stays bounded by one batch, whatever the header
    claims. With ``keep`` (column indices of the first block) the values of those
    columns are returned as they were parsed, float64 (rows, len(keep)): they grow
    with the rows the file holds, never with what its header claims.
    """
    kept = []
    claimed = sum(rows for _, rows, _ in blocks)
    found = 0  # non-blank rows seen
    block, left = 0, 0
    while block < len(blocks) and blocks[block][1] == 0:
        block += 1
    if block < len(blocks):
        left = blocks[block][1]
    line_no = first_line - 1
    bad = None  # (line number, why) of the first malformed row
    while True:
        batch = f.readlines(_BATCH_BYTES)
        if not batch:
            break
        rows = [raw for raw in batch if not raw.isspace()]
        numbers = [no for no, raw in enumerate(batch, line_no + 1) if not raw.isspace()] \
            if bad is None else None
        line_no += len(batch)
        pos = 0
        while pos < len(rows) and block < len(blocks):
            take = min(left, len(rows) - pos)
            width = blocks[block][2]
            if bad is None and width is not None:
                segment = rows[pos:pos + take]
                try:
                    table = np.loadtxt(segment, dtype=np.float64, comments=None, ndmin=2)
                    ok = table.shape[1] == width
                    if ok and keep is not None and block == 0:
                        kept.append(table[:, keep])
                except ValueError:
                    ok = False
                if not ok:
                    i, why = _first_bad_row(segment, width) or (0, f"does not hold {width} numbers")
                    bad = (numbers[pos + i], why)
            pos += take
            left -= take
            while left == 0 and block < len(blocks):
                block += 1
                left = blocks[block][1] if block < len(blocks) else 0
        found += len(rows)
    start = 0
    for label, rows, _ in blocks:
        there = min(max(found - start, 0), rows)
        if there < rows:
            raise FileFormatError(f"{path}: the header claims {rows} {label} but the file holds "
                                  f"{there}; the file is truncated or its header is wrong")
        start += rows
    if found > claimed:
        what = blocks[0][0] if len(blocks) == 1 else "data lines"
        raise FileFormatError(f"{path}: the header claims {claimed} {what} but the file holds "
                              f"{found}; its header is wrong")
    if bad is not None:
        raise FileFormatError(f"{path}: line {bad[0]}: {bad[1]}")
    if keep is not None:
        return np.concatenate(kept) if kept else np.zeros((0, len(keep)))
    return None


def _pcd_header(path: Path):
    """(points, viewpoint) of a .pcd file, once its header agrees with its data."""
    import struct

    with open(path, "rb") as f:
        lines, offset = _read_header(f, path, "PCD",
                                     lambda w: bool(w) and w[0].upper() == "DATA")
        header = {}
        for _, text in lines:
            words = text.split()
            if not words or words[0].startswith("#"):
                continue
            key = words[0].upper()
            header["FIELDS" if key == "COLUMNS" else key] = words[1:]
        fields = header.get("FIELDS", [])
        if not fields:
            raise FileFormatError(f"{path}: not a PCD file: its header has no FIELDS line")
        for key in ("SIZE", "TYPE"):
            if key not in header:
                raise FileFormatError(f"{path}: the PCD header has no {key} line")
        counts = header.get("COUNT", ["1"] * len(fields))
        for key, values in (("SIZE", header["SIZE"]), ("TYPE", header["TYPE"]), ("COUNT", counts)):
            if len(values) != len(fields):
                raise FileFormatError(f"{path}: {key} expects {len(fields)} values (one per field "
                                      f"of FIELDS), got {len(values)}")
        sizes = [_header_int(path, "SIZE", v) for v in header["SIZE"]]
        counts = [_header_int(path, "COUNT", v) for v in counts]
        for name, size, typ in zip(fields, sizes, header["TYPE"]):
            if size not in _PCD_SIZES.get(typ.upper(), ()):
                raise FileFormatError(f"{path}: field {brief(name)} has TYPE {brief(typ)} and "
                                      f"SIZE {size}; expected TYPE I or U with SIZE 1, 2, 4 or 8, "
                                      "or F with SIZE 4 or 8")
        if not {"x", "y", "z"} <= set(fields):
            raise FileFormatError(f"{path}: FIELDS has no x, y and z "
                                  f"(got {brief(' '.join(fields))})")
        width = header.get("WIDTH")
        height = header.get("HEIGHT", ["1"])
        w = _header_int(path, "WIDTH", width[0] if width else "") if width is not None else None
        h = _header_int(path, "HEIGHT", height[0] if height else "")
        points = header.get("POINTS")
        if points is None and w is None:
            raise FileFormatError(f"{path}: the PCD header has neither POINTS nor WIDTH")
        if points is None:
            n = w * h
        else:
            n = _header_int(path, "POINTS", points[0] if points else "")
        if w is not None and w * h != n:
            raise FileFormatError(f"{path}: WIDTH x HEIGHT ({w} x {h}) disagrees with POINTS {n}")
        viewpoint = None
        if "VIEWPOINT" in header:
            words = header["VIEWPOINT"]
            try:
                values = np.array([float(v) for v in words])
            except ValueError:
                values = np.array([])
            if values.shape != (7,) or not (np.abs(values) <= VIEWPOINT_LIMIT).all():
                raise FileFormatError(f"{path}: VIEWPOINT expects 7 finite numbers (tx ty tz qw "
                                      f"qx qy qz) within +-{VIEWPOINT_LIMIT:g}, "
                                      f"got {brief(' '.join(words))}")
            viewpoint = values[:3]
        data = header["DATA"]
        mode = data[0].lower() if data else ""
        if mode not in ("ascii", "binary", "binary_compressed"):
            raise FileFormatError(f"{path}: DATA expects ascii, binary or binary_compressed, got "
                                  f"{brief(' '.join(data))}")
        row = sum(s * c for s, c in zip(sizes, counts))
        if mode == "ascii":
            # read here as Open3D reads it (every value as a double), without its import,
            # by the same pass that checks the rows
            use = _pcd_ascii_use(fields, counts)
            rows = _scan_ascii(f, path, len(lines) + 1, [("points", n, sum(counts))], use)
            return n, viewpoint, _split_columns(rows, use)
        available = path.stat().st_size - offset
        if mode == "binary":
            there = available // row if row else n
            if there != n or available != n * row:
                raise FileFormatError(f"{path}: the header claims {n} points ({n * row} bytes) but "
                                      f"the file holds {there} ({available} bytes); the file is "
                                      "truncated or its header is wrong")
            # read here, not by Open3D, which reads 8-byte (double) fields as zeros
            layout = np.dtype([(f"f{i}_{name}", f"<{typ.lower()}{size}", (c,) if c > 1 else ())
                               for i, (name, size, typ, c)
                               in enumerate(zip(fields, sizes, header["TYPE"], counts))])
            rows = np.fromfile(path, dtype=layout, count=n, offset=offset)
            return n, viewpoint, _pcd_columns(rows, fields, layout)
        if available < 8:
            raise FileFormatError(f"{path}: the header claims {n} binary_compressed points but the "
                                  "file ends before its block sizes; the file is truncated")
        packed, unpacked = struct.unpack("<II", f.read(8))
        if packed > available - 8:
            raise FileFormatError(f"{path}: the header claims {n} points in a compressed block of "
                                  f"{packed} bytes but the file holds {available - 8} of those "
                                  "bytes; the file is truncated")
        if unpacked != n * row or unpacked > _LZF_RATIO * packed + 64:
            there = min(unpacked, _LZF_RATIO * packed + 64) // row if row else n
            raise FileFormatError(f"{path}: the header claims {n} points ({n * row} bytes) but the "
                                  f"compressed block holds {there} ({unpacked} bytes unpacked from "
                                  f"{packed}); the file is corrupt or its header is wrong")
        return n, viewpoint, None


def _pcd_ascii_use(fields: list, counts: list) -> list:
    """The ascii PCD columns of x, y, z (and normal_x, _y, _z where all are fields)."""
    start = dict(zip(fields, np.cumsum([0] + list(counts[:-1])).tolist()))
    normal = ("normal_x", "normal_y", "normal_z")
    return [start[a] for a in "xyz"] + ([start[a] for a in normal]
                                         if set(normal) <= set(start) else [])


def _pcd_columns(rows, fields, layout):
    """(positions, normals or None) as float64 from binary PCD rows."""
    names = dict(zip(fields, layout.names))

    def column(name):
        col = rows[names[name]]
        return np.asarray(col if col.ndim == 1 else col[:, 0], dtype=np.float64)

    positions = np.stack([column(a) for a in "xyz"], axis=1)
    normal_fields = ("normal_x", "normal_y", "normal_z")
    normals = (np.stack([column(a) for a in normal_fields], axis=1)
               if set(normal_fields) <= set(fields) else None)
    return positions, normals


def _ply_header(path: Path):
    """(vertex count, columns or None) of a .ply file, once its header agrees with its data.

    ``columns`` is (positions, normals or None) read here for an ascii file whose
    vertices come first with scalar properties: Open3D's ascii reader (RPly) fails on
    ``inf`` and ``nan`` tokens and then returns unread memory.
    """
    import struct

    with open(path, "rb") as f:
        if f.read(4).rstrip(b"\r\n") != b"ply":
            raise FileFormatError(f"{path}: not a PLY file (it does not start with 'ply')")
        f.seek(0)
        lines, offset = _read_header(f, path, "PLY", lambda w: w == ["end_header"])
        fmt = None
        elements = []  # [name, count, [(kind, name, size or (count size, item size, code))]]
        for no, text in lines[1:-1]:
            words = text.split()
            if not words or words[0] in ("comment", "obj_info"):
                continue
            if words[0] == "format":
                fmt = words[1] if len(words) > 1 else ""
                if fmt not in ("ascii", "binary_little_endian", "binary_big_endian"):
                    raise FileFormatError(f"{path}: format expects ascii, binary_little_endian or "
                                          f"binary_big_endian, got {brief(fmt)}")
            elif words[0] == "element":
                if len(words) != 3:
                    raise FileFormatError(f"{path}: line {no}: element expects a name and a count, "
                                          f"got {brief(text)}")
                count = _header_int(path, f"element {brief(words[1])}", words[2])
                elements.append([words[1], count, []])
            elif words[0] == "property":
                if not elements:
                    raise FileFormatError(f"{path}: line {no}: a property before any element")
                if len(words) == 5 and words[1] == "list" and words[2] in _PLY_STRUCT \
                        and words[3] in _PLY_SIZES:
                    elements[-1][2].append(("list", words[4], (words[2], _PLY_SIZES[words[3]])))
                elif len(words) == 3 and words[1] in _PLY_SIZES:
                    elements[-1][2].append(("scalar", words[2], _PLY_SIZES[words[1]]))
                else:
                    raise FileFormatError(f"{path}: line {no}: property expects a type "
                                          f"({', '.join(_PLY_SIZES)}) or 'list COUNT_TYPE TYPE' "
                                          f"and a name, got {brief(text)}")
            else:
                raise FileFormatError(f"{path}: line {no}: unknown PLY header line {brief(text)}")
        if fmt is None:
            raise FileFormatError(f"{path}: the PLY header has no format line")
        names = [e[0] for e in elements]
        if "vertex" not in names:
            raise FileFormatError(f"{path}: the PLY header has no 'element vertex'")
        vertex = names.index("vertex")
        n = elements[vertex][1]
        if not {"x", "y", "z"} <= {p[1] for p in elements[vertex][2]}:
            raise FileFormatError(f"{path}: the vertex element has no x, y and z properties")
        if fmt == "ascii":
            blocks = [("points" if name == "vertex" else f"{brief(name)} rows", count,
                       None if any(p[0] == "list" for p in props) else len(props))
                      for name, count, props in elements]
            props = elements[vertex][2]
            if vertex != 0 or any(p[0] == "list" for p in props):
                _scan_ascii(f, path, len(lines) + 1, blocks)
                return n, None
            # the vertices come first, one scalar per property: kept by the checking pass
            cols = {p[1]: i for i, p in enumerate(props)}
            normal = ("nx", "ny", "nz")
            use = [cols[a] for a in "xyz"] + ([cols[a] for a in normal]
                                               if set(normal) <= set(cols) else [])
            return n, _split_columns(_scan_ascii(f, path, len(lines) + 1, blocks, use), use)
        end = "<" if fmt == "binary_little_endian" else ">"
        size = path.stat().st_size
        at = offset
        for name, count, props in elements[:vertex]:  # skip what comes before the vertices
            fixed = sum(p[2] for p in props if p[0] == "scalar")
            lists = [p[2] for p in props if p[0] == "list"]
            least = fixed + sum(_PLY_SIZES[c] for c, _ in lists)
            if at + count * least > size:
                raise FileFormatError(f"{path}: the header claims {count} {brief(name)} rows but "
                                      "the file ends before them; the file is truncated")
            if not lists:
                at += count * fixed
                continue
            f.seek(at)
            for _ in range(count):
                for kind, _, spec in props:
                    if kind == "scalar":
                        f.seek(spec, 1)
                        continue
                    raw = f.read(_PLY_SIZES[spec[0]])
                    if len(raw) < _PLY_SIZES[spec[0]]:
                        raise FileFormatError(f"{path}: the file ends inside its {brief(name)} "
                                              "rows; the file is truncated")
                    f.seek(max(struct.unpack(end + _PLY_STRUCT[spec[0]], raw)[0], 0) * spec[1], 1)
            at = f.tell()
        props = elements[vertex][2]
        row = sum(p[2] for p in props if p[0] == "scalar")
        if any(p[0] == "list" for p in props) or row == 0:
            return n, None  # rows of varying size: Open3D's count is checked after the read
        available = max(size - at, 0)
        there = min(available // row, n)
        last = vertex == len(elements) - 1
        if last and not any(p[0] == "list" for e in elements for p in e[2]):
            there = available // row
        if there != n:
            raise FileFormatError(f"{path}: the header claims {n} points ({n * row} bytes) but the "
                                  f"file holds {there} ({available} bytes); the file is truncated "
                                  "or its header is wrong")
        return n, None


def _split_columns(rows, use):
    """(positions, normals or None) of ascii rows read with the columns ``use``."""
    return np.ascontiguousarray(rows[:, :3]), (rows[:, 3:6].copy() if len(use) == 6 else None)


def _npy_header(f, where: str, size: int):
    """The dtype of an .npy header, once the data holds the shape it claims (None: a newer header).

    Read before numpy allocates what the header claims; ``size`` is the file's bytes.
    """
    import math

    try:
        version = np.lib.format.read_magic(f)
        if version == (1, 0):
            shape, _, dtype = np.lib.format.read_array_header_1_0(f)
        elif version == (2, 0):
            shape, _, dtype = np.lib.format.read_array_header_2_0(f)
        else:
            return None  # numpy's own load checks it
    except Exception as exc:  # numpy parses the header with tokenize/ast: any error there
        raise FileFormatError(f"{where}: not a readable .npy file ({_cut(exc)})") from None
    if not dtype.hasobject:
        there = size - f.tell()
        need = math.prod(shape) * dtype.itemsize
        if there != need:
            raise FileFormatError(f"{where}: the header claims shape {brief(shape)} ({need} "
                                  f"bytes) but the file holds {max(there, 0)} bytes; the file is "
                                  "truncated or its header is wrong")
    return dtype


def _check_point_dtype(dtype, path: Path) -> None:
    if dtype.hasobject:
        raise FileFormatError(f"{path}: holds Python objects (dtype {brief(str(dtype))}), which "
                              "are not read; save numbers instead")
    if dtype.kind == "c":
        raise FileFormatError(f"{path}: expected real numbers, got complex dtype {dtype}; "
                              "save the real part (np.real) or the magnitude (np.abs)")
    if dtype.kind not in "iuf":
        raise FileFormatError(f"{path}: expected a numeric array, got dtype {brief(str(dtype))}")


def read_npz(path) -> dict:
    """Every array of an .npz file (no pickles), or FileFormatError saying why not."""
    import zipfile

    path = Path(path)
    if not path.is_file():
        raise FileFormatError(f"{path}: no such file")
    try:
        with zipfile.ZipFile(path) as archive:  # each array's header against its member's size
            for info in archive.infolist():
                if info.filename.endswith(".npy"):
                    with archive.open(info) as member:
                        name = brief(info.filename[:-4])
                        dtype = _npy_header(member, f"{path}: array {name}", info.file_size)
                    if dtype is not None and dtype.hasobject:
                        raise FileFormatError(f"{path}: not a readable .npz without pickle (array "
                                              f"{name} holds Python objects)")
        with np.load(path, allow_pickle=False) as z:
            return {k: z[k] for k in z.files}
    except (ValueError, OSError, EOFError, zipfile.BadZipFile) as exc:
        if isinstance(exc, FileFormatError):
            raise
        raise FileFormatError(f"{path}: not a readable .npz without pickle ({_cut(exc)})") from None


def write_npz(path, arrays: dict, compressed: bool = False) -> Path:
    """Write arrays to an .npz file through a temporary file: never half-written."""
    buffer = io.BytesIO()
    (np.savez_compressed if compressed else np.savez)(buffer, **arrays)
    return write_file_atomic(path, buffer.getvalue())


def read_json(path):
    """Parse a JSON file; FileFormatError names the file when it cannot be read or parsed."""
    import json

    path = Path(path)
    try:
        return json.loads(path.read_text())
    except OSError as exc:
        raise FileFormatError(f"{path}: cannot read ({exc.strerror})") from None
    except UnicodeDecodeError as exc:
        raise FileFormatError(f"{path}: not UTF-8 text, so not JSON ({_cut(exc)})") from None
    except (json.JSONDecodeError, RecursionError) as exc:
        raise FileFormatError(f"{path}: not valid JSON ({_cut(exc)})") from None


@contextlib.contextmanager
def _native_output():
    """Capture what native code prints on stdout and stderr (file descriptors 1 and 2).

    Yields a function returning the captured lines, once the block has ended. A pipe
    drained by a thread, so nothing is written to disk and no amount of output blocks.
    """
    import threading

    chunks: list[bytes] = []
    read_end, write_end = os.pipe()
    drain = threading.Thread(target=lambda: chunks.extend(iter(lambda: os.read(read_end, 65536),
                                                               b"")), daemon=True)
    drain.start()
    sys.stdout.flush()
    sys.stderr.flush()
    saved = [os.dup(1), os.dup(2)]
    try:
        os.dup2(write_end, 1)
        os.dup2(write_end, 2)
        yield lambda: b"".join(chunks).decode("utf-8", "replace").splitlines()
    finally:
        os.dup2(saved[0], 1)
        os.dup2(saved[1], 2)
        for fd in (*saved, write_end):
            os.close(fd)
        drain.join()
        os.close(read_end)


#: The module of Open3D's plotting front end: ``import open3d`` imports it, and with it
#: dash and plotly (about 0.3 s of a 0.7 s import), which graspmatch never uses
OPEN3D_PLOTTING = "open3d.visualization"


class _DeferOpen3dPlotting:
    """An import finder that gives :data:`OPEN3D_PLOTTING` a lazy loader.

    The module is then executed on its first attribute access instead of
    during ``import open3d``: ``open3d.visualization.draw_geometries``,
    ``from open3d.visualization import draw_plotly`` and ``import
    open3d.visualization.rendering`` all still work, each loading it then.
    Any other name, or a loader that cannot be made lazy, is left to the
    finders after it.
    """

    def find_spec(self, name, path=None, target=None):
        """The lazy spec of :data:`OPEN3D_PLOTTING`; None for any other module."""
        if name != OPEN3D_PLOTTING:
            return None
        import importlib.machinery
        import importlib.util

        spec = importlib.machinery.PathFinder.find_spec(name, path)
        if spec is None or not hasattr(spec.loader, "exec_module"):
            return None
        spec.loader = importlib.util.LazyLoader(spec.loader)
        return spec


@contextlib.contextmanager
def open3d_without_plotting():
    """Within the block, ``import open3d`` leaves its plotting front end for first use.

    Open3D's own ``__init__`` imports ``open3d.visualization`` and with it
    dash and plotly; graspmatch uses Open3D only for IO, normals and
    registration. Inside this block that module gets a lazy loader
    (:class:`importlib.util.LazyLoader`): it is executed on its first
    attribute access, so nothing that uses it changes but the moment it is
    imported. Outside the block, and where Open3D is already imported, imports
    are as usual. Nothing is computed differently. (Before Python 3.12 a lazy
    module's first load takes no lock: let one thread touch
    ``open3d.visualization`` first.)
    """
    if "open3d" in sys.modules:
        yield
        return
    finder = _DeferOpen3dPlotting()
    sys.meta_path.insert(0, finder)
    try:
        yield
    finally:
        with contextlib.suppress(ValueError):
            sys.meta_path.remove(finder)


def read_points(path) -> PointFile:
    """Read a point file. Raises FileFormatError on an unknown or unreadable file."""
    path = Path(path)
    if not path.is_file():
        raise FileFormatError(f"{path}: no such file")
    ext = path.suffix.lower()
    if ext in (".xyz", ".txt"):
        try:
            arr = np.loadtxt(path, dtype=np.float64, comments="#", ndmin=2)
        except (ValueError, OSError) as exc:
            raise FileFormatError(f"{path}: not a whitespace-separated table of numbers "
                                  f"({_cut(exc)})") from None
        return _from_columns(arr, path)
    if ext == ".npy":
        with open(path, "rb") as f:
            dtype = _npy_header(f, str(path), path.stat().st_size)
        if dtype is not None:
            _check_point_dtype(dtype, path)
        try:
            arr = np.load(path, allow_pickle=False)
        except (ValueError, OSError, EOFError) as exc:
            raise FileFormatError(f"{path}: unreadable .npy file ({_cut(exc)})") from None
        _check_point_dtype(arr.dtype, path)
        return _from_columns(np.asarray(arr, dtype=np.float64), path)
    if ext in (".ply", ".pcd"):
        # the header is checked against the data first: Open3D allocates what a header
        # claims, and returns uninitialised or zero rows for what a file lacks
        if ext == ".pcd":
            claimed, vp, columns = _pcd_header(path)
        else:
            (claimed, columns), vp = _ply_header(path), None
        if claimed == 0:
            raise FileFormatError(f"{path}: no points (its header claims 0): an empty file")
        if columns is not None:  # read here: see _pcd_header and _ply_header
            return PointFile(np.ascontiguousarray(columns[0]), columns[1], None, vp)
        with open3d_without_plotting():
            import open3d as o3d

        with _native_output() as said:
            pcd = o3d.io.read_point_cloud(str(path), remove_nan_points=False,
                                          remove_infinite_points=False)
        failure = [line for line in said() if "fail" in line.lower() or "error" in line.lower()]
        if failure:  # Open3D reports a failed read on stdout and still returns a cloud
            raise FileFormatError(f"{path}: Open3D could not read it ({brief(failure[0], 120)})")
        pos = np.asarray(pcd.points, dtype=np.float64)
        if pos.shape[0] == 0:
            raise FileFormatError(f"{path}: Open3D read no points (unreadable or empty file)")
        if pos.shape[0] != claimed:
            raise FileFormatError(f"{path}: Open3D read {pos.shape[0]} points, the header claims "
                                  f"{claimed}; the file is unreadable")
        normals = np.asarray(pcd.normals, dtype=np.float64) if pcd.has_normals() else None
        if normals is not None and normals.shape != pos.shape:
            raise FileFormatError(f"{path}: Open3D read {len(normals)} normals for {len(pos)} "
                                  "points; the file is unreadable")
        return PointFile(pos.copy(), None if normals is None else normals.copy(), None, vp)
    raise FileFormatError(f"{path}: unknown point format {brief(ext)}; use one of "
                          f"{', '.join(POINT_FORMATS)}")
