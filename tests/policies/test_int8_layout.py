"""The ctypes mirrors of ``int8_step.c``'s structs are checked against the compiled library's own
layout (``teleop_int8_layout``) whenever it is loaded; a mirror that disagrees is refused, naming
the struct and the field."""

from __future__ import annotations

import ctypes
import re
from ctypes import c_int32, c_int64

import pytest
from lerobot_policy_teleop_lstm import int8_kernel
from lerobot_policy_teleop_lstm.int8_kernel import (
    MIRRORS,
    SOURCE,
    c_layout,
    check_layout,
    layout_mismatches,
    load_library,
)

P = ctypes.sizeof(ctypes.c_void_p)  # pointer size, B


def _mirror(base: type[ctypes.Structure], fields: list[tuple]) -> type[ctypes.Structure]:
    """A stand-in mirror named like ``base`` with other ``_fields_``."""
    return type(base.__name__, (ctypes.Structure,), {"_fields_": fields})


def _fields(base: type[ctypes.Structure]) -> list[tuple]:
    return list(base._fields_)


def _c_struct_fields(src: str) -> dict[str, list[str]]:
    """Field names of every ``typedef struct {…} Name;`` in C source, in declaration order."""
    src = re.sub(r"/\*.*?\*/", "", src, flags=re.S)
    out: dict[str, list[str]] = {}
    for body, name in re.findall(r"typedef struct \{(.*?)\}\s*(\w+);", src, flags=re.S):
        names: list[str] = []
        for decl in filter(None, (d.strip() for d in body.split(";"))):
            head, *more = decl.split(",")
            names.append(re.findall(r"\w+", head)[-1])
            names += [m.strip().lstrip("*").strip() for m in more]
        out[name] = names
    return out


def test_the_library_reports_the_c_layout() -> None:
    """Offsets and sizes (B) of ``Linear`` as a C compiler lays it out: four pointers, then
    four int32; and ``Mlp``'s float after three pointers."""
    layout = c_layout(load_library())
    assert list(layout) == ["Linear", "Mlp", "Model"]
    assert layout["Linear"] == {
        None: (0, 4 * P + 16),
        "w8": (0, P),
        "wscale": (P, P),
        "wt": (2 * P, P),
        "bias": (3 * P, P),
        "n": (4 * P, 4),
        "k": (4 * P + 4, 4),
        "kp": (4 * P + 8, 4),
        "unused": (4 * P + 12, 4),
    }
    assert layout["Mlp"]["ln_eps"] == (3 * P, 4)
    assert layout["Model"]["out"][1] == layout["Linear"][None][1]


def test_every_mirror_matches_the_compiled_structs() -> None:
    lib = load_library()
    assert layout_mismatches(lib) == []
    check_layout(lib)  # does not raise
    layout = c_layout(lib)
    for name, mirror in MIRRORS.items():
        assert layout[name][None][1] == ctypes.sizeof(mirror), name
        assert [f for f in layout[name] if f is not None] == [f[0] for f in mirror._fields_]


def test_every_field_of_the_c_structs_is_in_the_layout_table() -> None:
    """A field added to a struct of int8_step.c without its LAYOUT_FIELD row would go
    unchecked: the table lists every field of every struct, in declaration order."""
    declared = _c_struct_fields(SOURCE.read_text())
    assert set(declared) == {"Linear", "Mlp", "Model"}, declared
    reported = {t: [f for f in fs if f is not None] for t, fs in c_layout(load_library()).items()}
    assert reported == declared


def test_the_source_parser_reads_every_kind_of_declaration() -> None:
    src = "typedef struct {\n const float *a; /* x; y */\n int32_t b, c;\n float *d, *e;\n} S;"
    assert _c_struct_fields(src) == {"S": ["a", "b", "c", "d", "e"]}


def _linear_n_int64() -> type[ctypes.Structure]:
    fields = [(n, c_int64 if n == "n" else t) for n, t in _fields(int8_kernel._Linear)]
    return _mirror(int8_kernel._Linear, fields)


@pytest.mark.parametrize(
    ("name", "mirror", "expected"),
    [
        (
            "Linear",
            _linear_n_int64(),
            [
                f"Linear: sizeof {4 * P + 16} B in C, {4 * P + 24} B in _Linear",
                f"Linear.n: offset {4 * P}, 4 B in C; {4 * P}, 8 B in _Linear",
                f"Linear.k: offset {4 * P + 4}, 4 B in C; {4 * P + 8}, 4 B in _Linear",
                f"Linear.kp: offset {4 * P + 8}, 4 B in C; {4 * P + 12}, 4 B in _Linear",
                f"Linear.unused: offset {4 * P + 12}, 4 B in C; {4 * P + 16}, 4 B in _Linear",
            ],
        ),
        (  # the padding hides it from sizeof: only the field check sees it
            "Linear",
            _mirror(int8_kernel._Linear, _fields(int8_kernel._Linear)[:-1]),
            [f"Linear.unused: offset {4 * P + 12}, 4 B in C; missing from _Linear"],
        ),
        (
            "Linear",
            _mirror(int8_kernel._Linear, [*_fields(int8_kernel._Linear), ("extra", c_int32)]),
            [
                f"Linear: sizeof {4 * P + 16} B in C, {4 * P + 24} B in _Linear",
                "Linear.extra: in _Linear, not in the C struct",
            ],
        ),
        (
            "Mlp",
            _mirror(
                int8_kernel._Mlp,
                [
                    (("ln_b" if n == "ln_w" else "ln_w" if n == "ln_b" else n), t)
                    for n, t in _fields(int8_kernel._Mlp)
                ],
            ),
            [
                f"Mlp.ln_w: offset {P}, {P} B in C; {2 * P}, {P} B in _Mlp",
                f"Mlp.ln_b: offset {2 * P}, {P} B in C; {P}, {P} B in _Mlp",
            ],
        ),
        (
            "Linaer",
            int8_kernel._Linear,
            ["Linaer: no such struct in the library (it has Linear, Mlp, Model)"],
        ),
    ],
    ids=["int64-field", "missing-field", "extra-field", "swapped-fields", "unknown-struct"],
)
def test_a_mismatched_mirror_is_refused(
    name: str, mirror: type[ctypes.Structure], expected: list[str]
) -> None:
    lib = load_library()
    assert layout_mismatches(lib, {name: mirror}) == expected
    with pytest.raises(RuntimeError, match="disagree with the structs of int8_step.c") as e:
        check_layout(lib, {**MIRRORS, name: mirror})
    assert all(line in str(e.value) for line in expected)


def test_loading_the_library_refuses_a_mismatched_mirror(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """The check runs where the library is loaded, so a bad mirror never reaches the C call
    (an automatic int8 choice then falls back to float32, saying why)."""
    bad = {**MIRRORS, "Model": _mirror(int8_kernel._Model, _fields(int8_kernel._Model)[:-1])}
    monkeypatch.setattr(int8_kernel, "MIRRORS", bad)
    load_library.cache_clear()
    try:
        with pytest.raises(RuntimeError, match=r"Model\.vr_dim: .* missing from _Model"):
            load_library()
    finally:
        monkeypatch.undo()
        load_library.cache_clear()
    check_layout(load_library())
