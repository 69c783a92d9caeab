"""Hypothesis strategies for the input files and command lines of tests/test_properties.py.

Point files are written here byte by byte (text tables, .npy, PLY, PCD), so a
header can say something other than what the data holds. JSON documents are
mutated here at a random JSON path (deleted, retyped, grown, pointed outside
their folder) and then, sometimes, damaged as text (truncated, deeply nested,
numbers of thousands of digits, bytes that are not UTF-8).
"""

from __future__ import annotations

import copy
import io
import json
import math

import numpy as np
from hypothesis import strategies as st

# --------------------------------------------------------------------------- numbers

#: finite values that survive a trip through float32 (PLY/PCD "float" properties)
finite32 = st.floats(-1e4, 1e4, allow_nan=False, allow_infinity=False, width=32)
finite64 = st.floats(-1e6, 1e6, allow_nan=False, allow_infinity=False)
nonfinite = st.sampled_from([math.nan, math.inf, -math.inf])
any_float = st.one_of(finite64, nonfinite, st.sampled_from([1e308, -1e308, 5e-324, -0.0]))


def rows(n_rows, n_cols, elements=finite64):
    """An (n_rows, n_cols) float64 array drawn from ``elements``."""
    return st.lists(st.lists(elements, min_size=n_cols, max_size=n_cols),
                    min_size=n_rows, max_size=n_rows).map(lambda r: np.array(r, dtype=np.float64)
                                                          .reshape(n_rows, n_cols))


@st.composite
def tables(draw, n_cols=st.sampled_from([3, 4, 6, 7]), max_rows=12, elements=finite64):
    """A point table: (N, C) float64, C among the column counts the readers accept."""
    c = draw(n_cols)
    n = draw(st.integers(1, max_rows))
    return draw(rows(n, c, elements))


@st.composite
def with_nonfinite(draw, table):
    """``table`` with a few entries replaced by NaN or +-inf."""
    t = table.copy()
    k = draw(st.integers(1, max(1, t.size // 3)))
    for _ in range(k):
        i = draw(st.integers(0, t.shape[0] - 1))
        j = draw(st.integers(0, t.shape[1] - 1))
        t[i, j] = draw(nonfinite)
    return t


# --------------------------------------------------------------------------- text tables

def text_table(table, sep=" ", newline="\n", comment=False) -> bytes:
    """A whitespace table of ``table``'s rows, every value in its shortest exact form."""
    lines = ["# x y z" if comment else None]
    lines += [sep.join(repr(float(v)) for v in row) for row in table]
    return (newline.join(x for x in lines if x is not None) + newline).encode()


text_layouts = st.fixed_dictionaries({
    "sep": st.sampled_from([" ", "\t", "  ", " \t "]),
    "newline": st.sampled_from(["\n", "\r\n"]),
    "comment": st.booleans(),
})


# --------------------------------------------------------------------------- .npy

def npy_bytes(arr, claimed_shape=None) -> bytes:
    """The .npy file of ``arr``; ``claimed_shape`` replaces the shape its header states."""
    if claimed_shape is None:
        buf = io.BytesIO()
        np.save(buf, arr, allow_pickle=True)
        return buf.getvalue()
    arr = np.ascontiguousarray(arr)
    header = repr({"descr": np.lib.format.dtype_to_descr(arr.dtype), "fortran_order": False,
                   "shape": tuple(claimed_shape)}).encode("latin1")
    header += b" " * ((64 - (10 + len(header) + 1) % 64) % 64) + b"\n"
    return b"\x93NUMPY\x01\x00" + len(header).to_bytes(2, "little") + header + arr.tobytes()


npy_dtypes = st.sampled_from(["<f8", "<f4", ">f8", "<i8", "<i4", "<i2", "|u1"])
npy_bad_dtypes = st.sampled_from(["complex128", "complex64", "bool", "<U3", "|S3", "object",
                                  "structured", "datetime64[s]"])


def odd_array(dtype, shape):
    """An array of a dtype no point reader should take (complex, bool, text, object, ...)."""
    n = int(np.prod(shape))
    if dtype == "structured":
        return np.zeros(shape, dtype=[("x", "<f8"), ("y", "<f8"), ("z", "<f8")])
    if dtype == "object":
        a = np.empty(n, dtype=object)
        a[:] = [float(i) for i in range(n)]
        return a.reshape(shape)
    if dtype.startswith("complex"):
        return (np.arange(n) + 1j).astype(dtype).reshape(shape)
    if dtype.startswith("datetime"):
        return np.arange(n).astype(dtype).reshape(shape)
    return np.arange(n).astype(dtype).reshape(shape)


# --------------------------------------------------------------------------- PLY

def ply_bytes(table, encoding="ascii", scalar="double", claimed=None) -> bytes:
    """A PLY point cloud of ``table`` (3 columns x y z, 6 with nx ny nz).

    ``claimed`` is the ``element vertex`` count the header states (default the
    number of rows).
    """
    n, c = table.shape
    names = ["x", "y", "z", "nx", "ny", "nz"][:c]
    head = ["ply", f"format {encoding} 1.0", f"element vertex {n if claimed is None else claimed}"]
    head += [f"property {scalar} {name}" for name in names]
    head.append("end_header")
    out = ("\n".join(head) + "\n").encode()
    if encoding == "ascii":
        out += "".join(" ".join(repr(float(v)) for v in row) + "\n" for row in table).encode()
    else:
        order = "<" if encoding == "binary_little_endian" else ">"
        dt = np.dtype(order + ("f8" if scalar == "double" else "f4"))
        out += np.ascontiguousarray(table, dtype=dt).tobytes()
    return out


ply_formats = st.fixed_dictionaries({
    "encoding": st.sampled_from(["ascii", "binary_little_endian", "binary_big_endian"]),
    "scalar": st.sampled_from(["float", "double"]),
})


# --------------------------------------------------------------------------- PCD

def pcd_bytes(table, encoding="ascii", size=4, claimed=None, width=None, height=1,
              viewpoint="0 0 0 1 0 0 0") -> bytes:
    """A PCD v0.7 cloud of ``table`` (x y z, and normal_x/y/z for 6 columns).

    ``claimed`` is the POINTS count and ``width``/``height`` the header's
    WIDTH/HEIGHT (default: the number of rows, and 1); ``viewpoint`` is the
    VIEWPOINT line's text (None: no such line).
    """
    n, c = table.shape
    fields = ["x", "y", "z", "normal_x", "normal_y", "normal_z"][:c]
    points = n if claimed is None else claimed
    head = ["# .PCD v0.7 - Point Cloud Data file format", "VERSION 0.7",
            "FIELDS " + " ".join(fields), "SIZE " + " ".join([str(size)] * c),
            "TYPE " + " ".join(["F"] * c), "COUNT " + " ".join(["1"] * c),
            f"WIDTH {points if width is None else width}", f"HEIGHT {height}"]
    if viewpoint is not None:
        head.append(f"VIEWPOINT {viewpoint}")
    head += [f"POINTS {points}", f"DATA {encoding}"]
    out = ("\n".join(head) + "\n").encode()
    if encoding == "ascii":
        out += "".join(" ".join(repr(float(v)) for v in row) + "\n" for row in table).encode()
    else:
        out += np.ascontiguousarray(table, dtype="<f8" if size == 8 else "<f4").tobytes()
    return out


pcd_formats = st.fixed_dictionaries({
    "encoding": st.sampled_from(["ascii", "binary"]),
    "size": st.sampled_from([4, 8]),
})

#: VIEWPOINT lines as files have them, and as they should not
pcd_viewpoints = st.one_of(
    st.lists(finite32, min_size=3, max_size=3).map(lambda t: " ".join(map(repr, t)) + " 1 0 0 0"),
    st.sampled_from(["abc", "0 0", "", "1e999 0 0 1 0 0 0", "nan nan nan 1 0 0 0", "0,0,0",
                     "1 2 3 4 5 6 7 8 9", "\x00\x01"]),
)


# --------------------------------------------------------------------------- counts that lie

def lying_counts(n):
    """Counts a header may state for ``n`` rows of data, every one of them wrong."""
    return st.one_of(
        st.integers(0, 2 * n + 2).filter(lambda k: k != n),
        st.sampled_from([n + 1, max(n - 1, 0), 10 ** 6, 99_999_999, 100_000_000, 2 ** 31 - 1,
                         -1, -n]),
    )


# --------------------------------------------------------------------------- byte damage

@st.composite
def damaged(draw, data: bytes):
    """``data`` cut short, or with a few bytes overwritten, inserted or deleted."""
    kind = draw(st.sampled_from(["truncate", "overwrite", "insert", "delete", "empty"]))
    if kind == "empty" or not data:
        return b""
    if kind == "truncate":
        return data[: draw(st.integers(0, len(data) - 1))]
    out = bytearray(data)
    for _ in range(draw(st.integers(1, 4))):
        i = draw(st.integers(0, max(len(out) - 1, 0)))
        if kind == "overwrite" and out:
            out[i] = draw(st.integers(0, 255))
        elif kind == "insert":
            out[i:i] = draw(st.binary(min_size=1, max_size=8))
        elif kind == "delete" and out:
            del out[i:i + draw(st.integers(1, 8))]
    return bytes(out)


# --------------------------------------------------------------------------- JSON values

_MARK = "@@gm:"  # placeholders that only the text form can hold, expanded by json_text

#: JSON texts that json.dumps cannot write: nesting deeper than any recursion limit,
#: integers of thousands of digits, a float literal that overflows
special_values = st.sampled_from([
    f"{_MARK}deep:40@@", f"{_MARK}deep:5000@@", f"{_MARK}deep:200000@@",
    f"{_MARK}digits:400@@", f"{_MARK}digits:5000@@", f"{_MARK}float:1e999@@",
    f"{_MARK}float:-1e999@@", f"{_MARK}float:1e-999@@",
])

#: strings a manifest might hold in place of a file name
path_like = st.sampled_from(["", ".", "..", "../", "/", "/etc/passwd", "../../../../../etc/passwd",
                             "~/x", "C:\\x", "a\\..\\..\\x", "nul\x00byte", "x" * 300,
                             "package://", "package://nope/x.urdf", "arrays/", "arrays"])

json_scalars = st.one_of(
    st.none(), st.booleans(),
    st.integers(-(10 ** 6), 10 ** 6), st.integers(-(2 ** 70), 2 ** 70),
    st.sampled_from([10 ** 400, -(10 ** 400), 2 ** 63, -(2 ** 63) - 1]),
    any_float, st.text(max_size=8), path_like, special_values,
)

json_values = st.recursive(
    json_scalars,
    lambda inner: st.one_of(st.lists(inner, max_size=4),
                            st.dictionaries(st.text(max_size=6), inner, max_size=3)),
    max_leaves=8,
)


def json_paths(doc, prefix=()):
    """Every JSON path in ``doc`` (tuples of keys and indices), the root first."""
    out = [prefix]
    if isinstance(doc, dict):
        for k, v in doc.items():
            out += json_paths(v, prefix + (k,))
    elif isinstance(doc, list):
        for i, v in enumerate(doc):
            out += json_paths(v, prefix + (i,))
    return out


def _get(doc, path):
    for k in path:
        doc = doc[k]
    return doc


def _set(doc, path, value):
    if not path:
        return value
    _get(doc, path[:-1])[path[-1]] = value
    return doc


@st.composite
def mutated_json(draw, doc, escapes=(), keys=()):
    """``doc`` with one to three mutations at random JSON paths.

    ``escapes`` are file names that leave the document's folder (they replace a
    string), ``keys`` are names the format knows (an added key may take one).
    Returns the mutated document, possibly no longer a dict, with the
    placeholders of :data:`special_values` that :func:`json_text` expands.
    """
    doc = copy.deepcopy(doc)
    for _ in range(draw(st.integers(1, 3))):
        paths = json_paths(doc)
        path = draw(st.sampled_from(paths))
        node = _get(doc, path)
        ops = ["replace", "wrap"]
        if path:
            ops.append("delete")
        if isinstance(node, dict):
            ops.append("add")
        if isinstance(node, str) and escapes:
            ops += ["escape", "escape"]
        if isinstance(node, (int, float)) and not isinstance(node, bool):
            ops.append("scale")
        op = draw(st.sampled_from(ops))
        if op == "delete":
            parent = _get(doc, path[:-1])
            del parent[path[-1]]
        elif op == "replace":
            doc = _set(doc, path, draw(json_values))
        elif op == "wrap":
            doc = _set(doc, path, draw(st.sampled_from([[node], {"value": node}, [node, node]])))
        elif op == "add":
            key = draw(st.one_of(st.sampled_from(list(keys) or ["extra"]), st.text(max_size=6)))
            node[key] = draw(json_values)
        elif op == "escape":
            doc = _set(doc, path, draw(st.sampled_from(list(escapes))))
        elif op == "scale":
            factor = draw(st.sampled_from([-1, 0, 1e300, -1e300, 1e-300, math.nan, math.inf,
                                           10 ** 30]))
            try:
                doc = _set(doc, path, node * factor)
            except OverflowError:
                doc = _set(doc, path, math.inf)
    return doc


def json_text(doc) -> str:
    """``doc`` as JSON text (NaN and Infinity as Python writes them), placeholders expanded."""
    text = json.dumps(doc, allow_nan=True)
    while _MARK in text:
        start = text.index('"' + _MARK)
        end = text.index('@@"', start) + 3
        kind, _, arg = text[start + 1 + len(_MARK):end - 3].partition(":")
        if kind == "deep":
            rep = "[" * int(arg) + "]" * int(arg)
        elif kind == "digits":
            rep = "9" * int(arg)
        else:
            rep = arg
        text = text[:start] + rep + text[end:]
    return text


@st.composite
def json_files(draw, doc, escapes=(), keys=()):
    """The bytes of a JSON file: a mutated ``doc``, sometimes also damaged as text."""
    text = json_text(draw(mutated_json(doc, escapes, keys))).encode("utf-8")
    damage = draw(st.sampled_from(["none", "none", "none", "bytes", "bom", "latin1"]))
    if damage == "bytes":
        text = draw(damaged(text))
    elif damage == "bom":
        text = b"\xef\xbb\xbf" + text
    elif damage == "latin1":
        text = text + b" \xff\xfe"
    return text


# --------------------------------------------------------------------------- arrays in .npz files

def npz_values():
    """Arrays an .npz member may hold: numbers of any shape, text, complex, objects, NaN."""
    shapes = st.lists(st.integers(0, 5), min_size=0, max_size=3).map(tuple)
    numeric = st.tuples(st.sampled_from(["<f8", "<f4", "<i8", "<i2", "|u1", "bool", "complex128"]),
                        shapes, st.booleans()).map(_numeric_array)
    text = st.lists(st.text(max_size=6), max_size=4).map(lambda x: np.array(x, dtype=str))
    obj = st.just(np.array([{"a": 1}, None], dtype=object))
    return st.one_of(numeric, text, obj, st.just(np.array(1e308 * 10)), st.just(np.array("")))


def _numeric_array(spec):
    dtype, shape, with_nan = spec
    n = int(np.prod(shape)) if shape else 1
    a = (np.arange(n, dtype=np.float64) - n / 2).reshape(shape)
    if with_nan and a.size and np.dtype(dtype).kind in "fc":
        a = a.copy()
        a.flat[0] = np.nan
    return a.astype(dtype)


@st.composite
def mutated_arrays(draw, arrays: dict, keys=()):
    """``arrays`` (name -> ndarray) with members deleted, replaced or added."""
    out = dict(arrays)
    for _ in range(draw(st.integers(1, 3))):
        op = draw(st.sampled_from(["delete", "replace", "replace", "add", "nan"]))
        name = draw(st.sampled_from(sorted(out) or ["x"]))
        if op == "delete":
            out.pop(name, None)
        elif op == "replace":
            out[name] = draw(npz_values())
        elif op == "add":
            out[draw(st.one_of(st.sampled_from(list(keys) or ["extra"]),
                               st.text("abcxyz_", min_size=1, max_size=5)))] = draw(npz_values())
        elif op == "nan" and name in out and out[name].dtype.kind == "f" and out[name].size:
            a = out[name].copy()
            a.flat[draw(st.integers(0, a.size - 1))] = draw(nonfinite)
            out[name] = a
    return out


def npz_bytes(arrays: dict, compressed=False) -> bytes:
    """The .npz file of ``arrays`` (pickled members allowed, to see the reader refuse them)."""
    buf = io.BytesIO()
    (np.savez_compressed if compressed else np.savez)(buf, **arrays)
    return buf.getvalue()


# --------------------------------------------------------------------------- command lines

#: numbers as a user might type them, and as they should not
number_text = st.one_of(
    st.integers(-(10 ** 6), 10 ** 6).map(str),
    st.sampled_from(["0", "-1", "1", "nan", "inf", "-inf", "1e308", "-1e308", "1e999", "9" * 400,
                     "-" + "9" * 30, "0x10", "1_000", "", " ", "abc", "1.5", "-0.0", "+3"]),
    any_float.map(repr),
)


@st.composite
def coordinate_text(draw, n=st.integers(1, 5)):
    """``x,y,z``-like text: a few numbers joined by commas (sometimes spaces)."""
    k = draw(n)
    values = [draw(number_text) for _ in range(k)]
    return draw(st.sampled_from([",", ", ", " "])).join(values)


@st.composite
def argv_from(draw, head, options, max_odd=1, extra_tokens=False):
    """An argv list: ``head`` then options drawn from ``options``.

    ``options`` maps a flag to None (it takes no value) or to a pair of
    strategies, (valid values, odd values). At most ``max_odd`` of the drawn
    flags take an odd value, so most command lines get past the parser. A
    value is joined as ``--flag=value`` now and then; with ``extra_tokens``
    a stray token is added now and then.
    """
    names = draw(st.lists(st.sampled_from(sorted(options)), max_size=len(options), unique=True))
    valued = [n for n in names if options[n] is not None]
    odd = set(draw(st.lists(st.sampled_from(valued), max_size=max_odd, unique=True))) \
        if valued and max_odd else set()
    argv = list(head)
    for name in names:
        if options[name] is None:
            argv.append(name)
            continue
        valid, strange = options[name]
        text = draw(strange if name in odd else valid)
        if isinstance(text, (list, tuple)):
            argv += [name, *text]
        elif draw(st.integers(0, 4)) == 0:
            argv.append(f"{name}={text}")
        else:
            argv += [name, text]
    if extra_tokens and draw(st.integers(0, 5)) == 0:
        argv.insert(draw(st.integers(1, len(argv))),
                    draw(st.sampled_from(["--", "-", "--nope", "-x", "extra", "--k"])))
    return argv
