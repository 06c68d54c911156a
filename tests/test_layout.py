"""The one layout table (safeshare_env/law/layout.py): every offset the kernels read, against it.

The kernels read a store's columns through compiled accessors (``col(ZF_E, n, R, n_obs)``), the
law objects through Python slices (``layout("ZF", n=n, R=R)``): both come from ``STORES``. Here
every column of every store, for n = 1..6, 0..40 rows and 0..3 obstacles, is read through the
compiled accessor and compared with the table's own cumulative widths.
"""

from __future__ import annotations

import numpy as np
import pytest
from numba import njit

from safeshare_env.law import layout as lay


@njit(cache=False)
def _compiled_offsets(offs, n, R, n_obs, out):
    for k in range(offs.shape[0]):
        out[k] = lay.col((offs[k, 0], offs[k, 1], offs[k, 2], offs[k, 3]), n, R, n_obs)


def _widths(store: str, dims: dict[str, int], output: bool = True) -> dict[str, tuple[int, int]]:
    """The table read by hand: each column's (start, width), summed in order."""
    env = {"n": 0, "R": 0, "n_obs": 0, "m": 0, **dims}
    out, k = {}, 0
    for name, width, *flags in {**lay.STORES, **lay.STAGE_TABLES}[store]:
        if "output" in flags and not output:
            continue
        w = eval(width, {}, env)
        out[name] = (k, w)
        k += w
    return out


@pytest.mark.parametrize("store", sorted(lay.STORES))
def test_every_compiled_offset_matches_the_table(store):
    names = list(lay.OFFSETS[store])
    offs = np.array([lay.OFFSETS[store][k] for k in names], dtype=np.int64)
    out = np.zeros(len(names), dtype=np.int64)
    for n in range(1, 7):
        for R in range(0, 41):
            for n_obs in range(0, 4):
                want = _widths(store, {"n": n, "R": R, "n_obs": n_obs})
                _compiled_offsets(offs, n, R, n_obs, out)
                py = lay.layout(store, n=n, R=R, n_obs=n_obs)
                for name, got in zip(names, out):
                    if name == "_width":
                        assert got == sum(w for _, w in want.values()) == py["_width"].start
                        continue
                    start, width = want[name]
                    assert got == start, (store, name, n, R, n_obs)
                    assert py[name] == slice(start, start + width)


@pytest.mark.parametrize("store", sorted(lay.STAGE_TABLES))
def test_the_stages_tables_are_gap_free(store):
    for n in range(1, 7):
        for R in (0, 1, 4, 12):
            for m in (1, 4, 12):
                want = _widths(store, {"n": n, "R": R, "m": m})
                got = lay.starts(store, n=n, R=R, m=m)
                assert {k: v for k, v in got.items() if k != "_width"} == {k: s for k, (s, _) in want.items()}
                assert got["_width"] == sum(w for _, w in want.values())


def test_the_state_feedback_store_drops_the_output_columns():
    full, state = lay.layout("ZF", n=2, R=4), lay.layout("ZF", output=False, n=2, R=4)
    assert set(state) == {"p_d", "v_d", "_width"} and state["_width"].start == 4
    assert full["_width"].start == 4 + 2 + 1 + 2 + 4 + 4


def test_the_constant_slots_and_codes_are_generated_from_the_table():
    slots = [slot for slot, _, _ in lay.SHAPES.values()]
    assert slots == list(range(len(lay.CONSTANTS) + len(lay.INT_CONSTANTS)))
    assert lay.F_S == 0 and lay.F_e_pos == lay.NF - 1 and lay.I_groups == lay.NF
    assert [lay.GENERATED[f"D_{d}"] for d in lay.DIMS] == list(range(len(lay.DIMS)))
    assert [lay.GENERATED[f"P_{p.upper()}"] for p in lay.PARAMS] == list(range(lay.N_PAR))
    assert lay.RELEASE_RULES[lay.REL_DWELL] == "dwell" and lay.MODES[lay.MODE_OUTPUT] == "output"


def test_unknown_store_is_refused():
    with pytest.raises(ValueError, match="unknown store 'ZQ'"):
        lay.layout("ZQ", n=2)
