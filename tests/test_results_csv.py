"""results.csv is written by a faster formatter than pandas' ``to_csv``: the same bytes, on every kind of value a
run writes, and pandas' own writer for anything else."""

from __future__ import annotations

import io
import math

import numpy as np
import pandas as pd
import pytest

from cosim.results import _write_csv

EDGE = [
    0.0,
    -0.0,
    1.0,
    1200.0,
    0.1 + 0.2,
    1.0 / 3.0,
    123456.789,
    1e15 + 0.3,
    9999999999999998.0,
    1e16,
    1.2345678901234567e17,
    1e-4,
    9.999999999999999e-05,
    1e-5,
    -2.5e-300,
    5e-324,
    1.7976931348623157e308,
    math.inf,
    -math.inf,
    math.nan,
    -612.3456789,
]


def _both(df: pd.DataFrame) -> tuple[str, str]:
    ours, ref = io.StringIO(), io.StringIO()
    _write_csv(df, ours)
    df.to_csv(ref, index=False)
    return ours.getvalue(), ref.getvalue()


def test_float_table_same_bytes_as_pandas():
    rng = np.random.default_rng(0)
    n = len(EDGE)
    df = pd.DataFrame(
        {
            "controller": ["fusion"] * n,
            "time": np.arange(n, dtype=float),
            "edge": EDGE,
            "q[1]": rng.standard_normal(n) * 10.0 ** rng.integers(-8, 9, n),
            "ctrl.mpc.u_m[1]": rng.random(n),
        }
    )
    df["controller"] = df["controller"].astype("string")  # a run's text column, as pandas makes it
    ours, ref = _both(df)
    assert ours == ref
    back = pd.read_csv(io.StringIO(ours))
    np.testing.assert_array_equal(back["edge"].to_numpy(), np.array(EDGE))  # NaN equal to NaN here


@pytest.mark.parametrize(
    "df",
    [
        pd.DataFrame({"controller": ["a,b", "c"], "x": [1.0, 2.0]}),  # a value that needs quoting
        pd.DataFrame({"controller": ['say "hi"', "c"], "x": [1.0, 2.0]}),
        pd.DataFrame({"controller": pd.array(["a", None], dtype="string"), "x": [1.0, 2.0]}),  # a missing text
        pd.DataFrame({"n": [1, 2], "x": [1.0, 2.0]}),  # an integer column
        pd.DataFrame({"ok": [True, False], "x": [1.0, 2.0]}),
        pd.DataFrame({"a,b": [1.0, 2.0]}),  # a name that needs quoting
        pd.DataFrame({"x": [math.nan, 1.0]}),  # one empty field alone on a row
        pd.DataFrame({"x": np.array([1.5, 2.5], dtype=np.float32)}),
        pd.DataFrame({"x": []}, dtype=float),  # no rows
    ],
    ids=["comma", "quote", "missing-text", "int", "bool", "name-comma", "lone-nan", "float32", "empty"],
)
def test_anything_else_same_bytes_as_pandas(df):
    ours, ref = _both(df)
    assert ours == ref
