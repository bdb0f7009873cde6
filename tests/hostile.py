"""Hostile inputs for the loader tests: hypothesis strategies that take a VALID file and
break it (bytes truncated / flipped / inserted, a field of its JSON / TOML / YAML tree
replaced by a wrong type, NaN, inf, a huge number or a wrong shape, a key deleted), and the
check every loader must pass: it returns, or raises the project's user error
(:class:`tofcal.errors.TofcalError`) with a one-line message naming the file.
"""

from __future__ import annotations

import copy
import json
import math
from pathlib import Path
from typing import Any, Callable

from hypothesis import strategies as st

from tofcal.errors import TofcalError

#: values a hand edit, a bad writer or a flipped bit puts where a field was
HOSTILE_VALUES = st.sampled_from([
    None, True, False, 0, -1, 1, 2 ** 63, -(2 ** 70), 1e308, -1e308, float("nan"), float("inf"),
    float("-inf"), 1e-320, "", "abc", "1.5", "\u00e9\u4e2d", [], [0], [1, 2], [[1, 2], [3]],
    [[1, 2, 3], [4, 5, 6]], [float("nan")] * 3, [[0] * 3] * 3, [[float("inf")] * 3] * 3, ["a", "b", "c"],
    {}, {"a": 1}, [None, None], [1e308] * 9, list(range(20)),
])


# --- bytes -----------------------------------------------------------------------------------

@st.composite
def mutated_bytes(draw, data: bytes) -> bytes:
    """``data`` truncated at a random offset, with bytes flipped, inserted or deleted, or
    emptied / prefixed with non-UTF-8 bytes (one or a few of these at once)."""
    out = bytearray(data)
    for _ in range(draw(st.integers(1, 3))):
        op = draw(st.sampled_from(["truncate", "flip", "insert", "delete", "empty", "non_utf8", "zero_run"]))
        n = len(out)
        if op == "truncate":
            out = out[:draw(st.integers(0, max(n - 1, 0)))]
        elif op == "flip" and n:
            for _ in range(draw(st.integers(1, 8))):
                i = draw(st.integers(0, n - 1))
                out[i] ^= 1 << draw(st.integers(0, 7))
        elif op == "insert":
            i = draw(st.integers(0, n))
            out[i:i] = draw(st.binary(min_size=1, max_size=16))
        elif op == "delete" and n:
            i = draw(st.integers(0, n - 1))
            del out[i:i + draw(st.integers(1, 64))]
        elif op == "empty":
            out = bytearray()
        elif op == "non_utf8":
            i = draw(st.integers(0, n))
            out[i:i] = b"\xff\xfe\xc3\x28"
        elif op == "zero_run" and n:
            i = draw(st.integers(0, n - 1))
            k = draw(st.integers(1, 256))
            out[i:i + k] = bytes(len(out[i:i + k]))
    return bytes(out)


# --- trees (JSON / TOML / YAML) ------------------------------------------------------------------

def _paths(tree: Any, prefix: tuple = ()) -> list[tuple]:
    """Every path (tuple of keys / indices) into ``tree``, the root excluded; long lists
    contribute their first three items only (the rest are like them)."""
    out = []
    if isinstance(tree, dict):
        items = list(tree.items())
    elif isinstance(tree, list):
        items = list(enumerate(tree))[:3]
    else:
        return out
    for k, v in items:
        p = prefix + (k,)
        out.append(p)
        out += _paths(v, p)
    return out


def _get(tree: Any, path: tuple) -> Any:
    for k in path:
        tree = tree[k]
    return tree


@st.composite
def mutated_tree(draw, tree: Any, *, focus: tuple[str, ...] = ()) -> Any:
    """A deep copy of ``tree`` with one to three fields replaced by a hostile value or deleted.

    focus : top-level keys to draw paths under more often (the fields the loader checks),
    so that a few examples do not spend themselves on free-form notes."""
    t = json.loads(json.dumps(tree))
    for _ in range(draw(st.integers(1, 3))):
        paths = _paths(t)
        if not paths:
            break
        hot = [p for p in paths if p[0] in focus]
        pool = hot if hot and draw(st.booleans()) else paths
        path = draw(st.sampled_from(pool))
        parent = _get(t, path[:-1])
        if draw(st.integers(0, 4)) == 0:  # delete the key / item
            del parent[path[-1]]
        else:
            parent[path[-1]] = copy.deepcopy(draw(HOSTILE_VALUES))  # never share the constant
    return t


def dumps_json(tree: Any) -> str:
    """JSON as Python writes it, NaN and Infinity included (what a loader may meet)."""
    return json.dumps(tree, allow_nan=True)


def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v) if -(2 ** 63) <= v < 2 ** 63 else repr(float(v))
    if isinstance(v, float):
        return "nan" if math.isnan(v) else ("inf" if v > 0 else "-inf") if math.isinf(v) else repr(v)
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, list):
        return "[" + ", ".join(_toml_value(x) for x in v if x is not None) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{json.dumps(str(k))} = {_toml_value(x)}" for k, x in v.items()
                               if x is not None) + "}"
    raise TypeError(type(v))


def dumps_toml(tree: dict[str, Any]) -> str:
    """A minimal TOML writer (TOML has no null: None values are left out)."""
    lines = []
    tables = {}
    for k, v in tree.items():
        if isinstance(v, dict) and v and all(not isinstance(x, dict) for x in v.values()):
            tables[k] = v
        elif v is not None:
            lines.append(f"{json.dumps(str(k))} = {_toml_value(v)}")
    for k, t in tables.items():
        lines.append(f"[{json.dumps(str(k))}]")
        lines += [f"{json.dumps(str(a))} = {_toml_value(b)}" for a, b in t.items() if b is not None]
    return "\n".join(lines) + "\n"


# --- the check ------------------------------------------------------------------------------

def returns_or_user_error(fn: Callable[[], Any], path: str | Path) -> Any:
    """Call ``fn``: it returns (the mutation left a valid file), or raises a TofcalError
    with a one-line message that names ``path``. Anything else fails the test."""
    try:
        return fn()
    except TofcalError as e:
        msg = str(e)
        assert "\n" not in msg, f"multi-line error: {msg!r}"
        assert str(path) in msg, f"error does not name {path}: {msg!r}"
        return e


# --- text formats whose structure is hard to rebuild (OpenCV FileStorage, .cameramodel, .m) --------

_NUMBER = r"-?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?"
HOSTILE_TOKENS = st.sampled_from(["nan", ".nan", "NaN", "inf", ".inf", "-.inf", "1e999", "-1e999", "-1", "0",
                                  "1e308", "abc", "[]", "[ 1, 2 ]", "", "null", "~", "{}", "'x'", "1e-320"])


@st.composite
def mutated_text(draw, text: str) -> str:
    """``text`` with one to three numbers replaced by a hostile token (NaN, inf, a huge
    number, a word, an empty list), or a line deleted or repeated."""
    import re

    out = text
    for _ in range(draw(st.integers(1, 3))):
        op = draw(st.sampled_from(["number", "number", "delete_line", "repeat_line"]))
        if op == "number":
            spans = [m.span() for m in re.finditer(_NUMBER, out)]
            if not spans:
                continue
            a, b = draw(st.sampled_from(spans))
            out = out[:a] + draw(HOSTILE_TOKENS) + out[b:]
        else:
            lines = out.splitlines(keepends=True)
            if not lines:
                continue
            i = draw(st.integers(0, len(lines) - 1))
            lines[i:i + 1] = [] if op == "delete_line" else [lines[i], lines[i]]
            out = "".join(lines)
    return out
