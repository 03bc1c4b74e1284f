"""Parameter groups (embrun.param_groups): a kernel that names a group once gets one plain
top-level parameter per field, in declaration order (nested groups expanded), reads the fields
as attributes, and passes the group whole to a @wp.func; pack and instances give the launch
values in that order and refuse missing or unknown fields."""

from __future__ import annotations

import numpy as np
import pytest
import warp as wp

from embrun.param_groups import ParamGroup, flatten_groups


class _Rows(ParamGroup):
    count: wp.array(dtype=wp.int32)
    cap: int


class _Solve(ParamGroup):
    rows: _Rows
    dt: float


@wp.func
@flatten_groups
def _scaled_count(rows: _Rows, i: int) -> float:
    return float(rows.count[i] * rows.cap)


@wp.kernel
@flatten_groups
def _grouped(start: int, s: _Solve, out: wp.array(dtype=float)):
    i = wp.tid() + start
    out[i] = _scaled_count(s.rows, i) * s.dt + float(s.rows.cap)


def test_groups_flatten_into_top_level_parameters():
    assert [a.label for a in _grouped.adj.args] == ["start", "s_rows_count", "s_rows_cap", "s_dt", "out"]
    count = wp.array(np.arange(4, dtype=np.int32), device="cpu")
    out = wp.zeros(4, dtype=float, device="cpu")
    args = _Solve(rows=_Rows(count=count, cap=3), dt=0.5).args()
    assert args == _Solve.pack(rows=_Rows.pack(count=count, cap=3), dt=0.5)
    wp.launch(_grouped, 4, [0, *args, out], device="cpu")
    np.testing.assert_array_equal(out.numpy(), np.arange(4) * 3 * 0.5 + 3)


def test_pack_refuses_missing_and_unknown_fields():
    with pytest.raises(TypeError, match="missing \\['cap'\\]"):
        _Rows.pack(count=None)
    with pytest.raises(TypeError, match="unknown \\['size'\\]"):
        _Rows(count=None, cap=1, size=2)
