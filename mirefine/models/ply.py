"""A PLY file's header checked against its body before a mesh library reads it.

trimesh reads a truncated ASCII PLY without complaint (a file whose header declares 11,678 faces
and holds 8,678 loads as 8,678 faces), and some damage surfaces only as a numpy message ("setting
an array element with a sequence"). :func:`check_ply` reads the header (format, elements and their
properties) and walks the body: every declared vertex and face must be there, each face's index
count must match its list, and the file must end where the last element does. Errors name the
file and say what is wrong in words.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from mirefine.core.errors import InputError

_TYPES = {"char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1", "short": "i2", "int16": "i2",
          "ushort": "u2", "uint16": "u2", "int": "i4", "int32": "i4", "uint": "u4", "uint32": "u4",
          "float": "f4", "float32": "f4", "double": "f8", "float64": "f8"}
_MAX_HEADER = 1 << 16


def _header(data: bytes, path: Path):
    if not data.startswith(b"ply"):
        raise InputError(f"{path}: not a PLY file (it does not start with 'ply')")
    end = data.find(b"end_header", 0, _MAX_HEADER)
    if end < 0:
        raise InputError(f"{path}: PLY header without 'end_header' in its first {_MAX_HEADER} bytes")
    nl = data.find(b"\n", end)
    body = nl + 1 if nl >= 0 else len(data)
    fmt, elements = None, []
    for lineno, raw in enumerate(data[:end].decode("ascii", errors="replace").splitlines(), start=1):
        words = raw.split()
        if not words or words[0] in ("ply", "comment", "obj_info"):
            continue
        if words[0] == "format":
            fmt = words[1] if len(words) > 1 else None
        elif words[0] == "element":
            if len(words) != 3 or not words[2].isdigit():
                raise InputError(f"{path}, header line {lineno}: expected 'element NAME COUNT', got {raw.strip()!r}")
            elements.append((words[1], int(words[2]), []))
        elif words[0] == "property":
            if not elements:
                raise InputError(f"{path}, header line {lineno}: a property before any element")
            if len(words) == 5 and words[1] == "list" and words[2] in _TYPES and words[3] in _TYPES:
                elements[-1][2].append(("list", _TYPES[words[2]], _TYPES[words[3]]))
            elif len(words) == 3 and words[1] in _TYPES:
                elements[-1][2].append(("scalar", _TYPES[words[1]], None))
            else:
                raise InputError(f"{path}, header line {lineno}: unknown property {raw.strip()!r}")
    if fmt not in ("ascii", "binary_little_endian", "binary_big_endian"):
        raise InputError(f"{path}: unknown PLY format {fmt!r} (expected ascii, binary_little_endian or binary_big_endian)")
    return fmt, elements, body


def _counts_text(elements) -> str:
    return ", ".join(f"{n} {name}{'s' if n != 1 else ''}" if name not in ("vertex", "face") else
                     f"{n} {'vertices' if name == 'vertex' else 'faces'}" for name, n, _ in elements)


def _ascii_lines(body: bytes):
    """Per non-blank line of an ASCII body: its token count and the value of its first token."""
    arr = np.frombuffer(body, np.uint8)
    space = (arr == 32) | (arr == 9) | (arr == 13) | (arr == 10)
    starts = np.flatnonzero(~space & np.r_[True, space[:-1]])            # each token's first byte
    line = np.r_[0, np.cumsum(arr == 10)[:-1]]                            # line number of each byte
    tokens = np.bincount(line[starts], minlength=int(line[-1]) + 1 if len(line) else 0)
    first = np.full(len(tokens), -1)
    firsts = starts[np.r_[True, np.diff(line[starts]) > 0]] if len(starts) else starts
    digit = arr[firsts].astype(np.int64) - 48
    after = firsts + 1                                                     # the byte after a first token's first
    single = (digit >= 0) & (digit <= 9) & ((after >= len(arr)) | space[np.minimum(after, len(arr) - 1)])
    first[line[firsts]] = np.where(single, digit, -1)
    keep = tokens > 0
    return tokens[keep], first[keep]


def _check_ascii(data: bytes, path: Path, elements, body: int) -> None:
    tokens, first = _ascii_lines(data[body:])
    need = sum(n for _, n, _ in elements)
    if len(tokens) < need:
        raise InputError(f"{path}: truncated PLY: the header declares {_counts_text(elements)} ({need} data lines), "
                         f"the file holds {len(tokens)} ({need - len(tokens)} missing)")
    if len(tokens) > need:
        raise InputError(f"{path}: PLY with {len(tokens) - need} data lines more than its header declares "
                         f"({_counts_text(elements)})")
    row = 0
    for name, n, props in elements:
        got = tokens[row:row + n]
        if all(p[0] == "scalar" for p in props):
            expected = np.full(n, len(props))
        elif len(props) == 1:                                             # one list: its count, then the items
            expected = np.where(first[row:row + n] >= 0, 1 + first[row:row + n], -1)
            if (expected < 0).any():                                      # a count of 10 or more: read it as text
                text = data[body:].decode("ascii", errors="replace").split("\n")
                rows = [ln for ln in text if ln.strip()][row:row + n]
                expected = np.array([1 + int(ln.split()[0]) if ln.split()[0].isdigit() else -1 for ln in rows])
        else:
            row += n
            continue
        bad = np.flatnonzero(got != expected)
        if len(bad):
            i = int(bad[0])
            raise InputError(f"{path}: PLY {name} {i} (data line {row + i + 1}) has {int(got[i])} numbers, its "
                             f"properties take {int(expected[i]) if expected[i] >= 0 else 'a count, then that many'}"
                             + (f" ({len(bad)} such lines)" if len(bad) > 1 else ""))
        row += n


def _check_binary(data: bytes, path: Path, fmt: str, elements, body: int) -> None:
    order = "<" if fmt == "binary_little_endian" else ">"
    pos = body
    for name, n, props in elements:
        if all(p[0] == "scalar" for p in props):
            size = sum(np.dtype(p[1]).itemsize for p in props) * n
            if pos + size > len(data):
                raise InputError(f"{path}: truncated PLY: the header declares {_counts_text(elements)}; the file ends "
                                 f"inside the {name} data ({len(data) - pos} of {size} bytes)")
            pos += size
            continue
        for i in range(n):
            for kind, count_type, item_type in props:
                if kind == "scalar":
                    pos += np.dtype(count_type).itemsize
                    continue
                c = np.dtype(order + count_type)
                if pos + c.itemsize > len(data):
                    raise InputError(f"{path}: truncated PLY: the header declares {_counts_text(elements)}; the file "
                                     f"ends at {name} {i}")
                m = int(np.frombuffer(data, c, 1, pos)[0])
                pos += c.itemsize + m * np.dtype(item_type).itemsize
            if pos > len(data):
                raise InputError(f"{path}: truncated PLY: the header declares {_counts_text(elements)}; the file ends "
                                 f"at {name} {i}")
    if pos < len(data) and data[pos:].strip():
        raise InputError(f"{path}: PLY with {len(data) - pos} bytes after the elements its header declares")


def check_ply(path) -> None:
    """Raise :class:`InputError` naming ``path`` when its body does not hold what its header declares."""
    path = Path(path)
    data = path.read_bytes()
    fmt, elements, body = _header(data, path)
    if fmt == "ascii":
        _check_ascii(data, path, elements, body)
    else:
        _check_binary(data, path, fmt, elements, body)
